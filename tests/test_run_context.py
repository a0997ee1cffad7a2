"""The run context, the settings errors (of every harness configuration) and the pair plan of a registration run."""
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from harness.cli import main
from harness.protocols.registration import RegistrationConfig, plan_pairs
from harness.runs.run_context import RunContext
from harness.runs.timing import StageTimer
from kitti_io.errors import DataError, SettingError


def test_a_path_is_the_default_context_of_that_folder(tmp_path):
    ctx = RunContext.of(tmp_path / "r")
    assert ctx == RunContext(out=tmp_path / "r")
    assert ctx.cache == tmp_path / "r" / "completions"
    assert (ctx.progress, ctx.figures, ctx.workers, ctx.executor) == (None, True, 1, None)
    assert RunContext.of(ctx) is ctx
    assert RunContext(out=str(tmp_path), cache_dir=str(tmp_path / "c")).cache == tmp_path / "c"


def test_a_sub_run_keeps_the_settings_in_another_folder_with_its_own_timer(tmp_path):
    timer = StageTimer()
    ctx = RunContext(out=tmp_path, progress=False, figures=False, argv=["harness", "x"], workers=3, timer=timer,
                     kitti_root="data/kitti/")
    sub = ctx.sub(tmp_path / "seq")
    assert sub.out == tmp_path / "seq" and sub.timer is not timer
    assert (sub.progress, sub.figures, sub.argv, sub.workers, sub.kitti_root) == (False, False, ("harness", "x"), 3,
                                                                                   "data/kitti/")
    assert sub.cache == tmp_path / "seq" / "completions"  # no shared cache given: each sub-run its own
    shared = RunContext(out=tmp_path, cache_dir=tmp_path / "c").sub(tmp_path / "seq")
    assert shared.cache == tmp_path / "c"
    # What the provenance records: the root as typed, the pool as the summaries state it.
    assert ctx.record() == {"kitti_root": "data/kitti/", "workers": 3, "executor": ctx.describe_executor(),
                            "cache_dir": str(tmp_path / "completions")}


def test_workers_below_one_are_refused(tmp_path):
    with pytest.raises(DataError, match="--workers must be >= 1, got 0"):
        RunContext(out=tmp_path, workers=0)


@pytest.mark.parametrize("kwargs, field_text, option_text", [
    ({"interval": 0}, "interval must be >= 1, got 0", "--interval must be >= 1, got 0"),
    ({"icp_max_dist": 0.0}, "icp_max_dist must be > 0 and icp_max_iter >= 1",
     "--icp-max-dist must be > 0 and --icp-max-iter >= 1"),
    ({"pairs": "first", "interval": 2}, "pairs first takes no interval (got 2)",
     "--pairs first takes no --interval (got 2)"),
    ({"protocol": "magic"}, "unknown protocol 'magic'", "unknown --protocol 'magic'"),
])
def test_a_bad_setting_names_the_field_in_the_library_and_the_option_on_the_command_line(kwargs, field_text,
                                                                                         option_text):
    with pytest.raises(SettingError) as e:
        RegistrationConfig(**kwargs)
    assert str(e.value).startswith(field_text)
    assert e.value.as_options().startswith(option_text)
    assert isinstance(e.value, ValueError)  # callers that catch ValueError keep working


def test_the_cli_reports_a_setting_error_as_one_line_naming_the_option(tmp_path, capsys):
    rc = main(["registration", "--seq", "sim_00", "--model", "template", "--interval", "0",
               "--out", str(tmp_path / "o")])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: --interval must be >= 1, got 0"]
    assert not (tmp_path / "o").exists()


def _configurations():
    from harness.inputs.box_sources import BoxSource
    from harness.inputs.detection import DetectionParams
    from harness.metrics.overlap import VisibleParams
    from harness.protocols.completeness import CompletenessConfig
    from harness.protocols.pose import PoseConfig, RefineParams
    from harness.protocols.robustness import RobustnessConfig
    from harness.protocols.shape import ShapeConfig

    return {"CompletenessConfig": CompletenessConfig, "VisibleParams": VisibleParams, "ShapeConfig": ShapeConfig,
            "PoseConfig": PoseConfig, "RefineParams": RefineParams, "RobustnessConfig": RobustnessConfig,
            "DetectionParams": DetectionParams, "BoxSource": BoxSource}


@pytest.mark.parametrize("config, kwargs, field_text, option_text", [
    ("CompletenessConfig", {"estimator": "points"}, "unknown estimator 'points'; choose one of visible, coverage",
     "unknown --estimator 'points'; choose one of visible, coverage"),
    ("CompletenessConfig", {"radius_factor": 0.0}, "radius_factor must be > 0, got 0.0",
     "--radius-factor must be > 0, got 0.0"),
    ("CompletenessConfig", {"weight_k": -1}, "weight_k must be >= 0, got -1", "--weight-k must be >= 0, got -1"),
    ("VisibleParams", {"depth_factor": -0.1}, "depth_factor must be a finite number >= 0, got -0.1",
     "--depth-factor must be a finite number >= 0, got -0.1"),
    ("ShapeConfig", {"models": ("template", "template")}, "models 'template,template': give each model once",
     "--model 'template,template': give each model once"),
    ("ShapeConfig", {"taus": (0.0, 0.05)}, "taus must each be > 0, got 0,0.05", "--taus must each be > 0, got 0,0.05"),
    ("ShapeConfig", {"mmd_refs": 0}, "mmd_refs must be >= 1, got 0", "--mmd-refs must be >= 1, got 0"),
    ("ShapeConfig", {"mmd_forms": ("l3",)}, "mmd_forms 'l3': give l1, l2 or l1,l2",
     "--mmd-forms 'l3': give l1, l2 or l1,l2"),
    ("PoseConfig", {"models": ("template", "partial")},
     "models 'template,partial': partial and truth are the run's own rows, not models",
     "--model 'template,partial': partial and truth are the run's own rows, not models"),
    ("PoseConfig", {"batch": 0}, "batch must be >= 1, got 0", "--batch must be >= 1, got 0"),
    ("RefineParams", {"iterations": 0}, "iterations must be >= 1, got 0", "--iterations must be >= 1, got 0"),
    ("RefineParams", {"yaw_offsets_deg": ()}, "yaw_offsets_deg is empty: give one or more starting offsets",
     "--yaw-offsets is empty: give one or more starting offsets"),
    ("RefineParams", {"free_space_cell_deg": 0.0}, "free_space_cell_deg must be > 0, got 0.0",
     "--free-space-cell must be > 0, got 0.0"),
    ("RobustnessConfig", {"ratios": (0.5, 1.5)}, "ratios '0.5,1.5': each visible ratio must lie in (0, 1]",
     "--ratios '0.5,1.5': each visible ratio must lie in (0, 1]"),
    ("RobustnessConfig", {"n_points": 0}, "n_points must be >= 1 (or none: every visible point), got 0",
     "--points must be >= 1 (or none: every visible point), got 0"),
    ("RobustnessConfig", {"elevation_deg": (10.0, 0.0)}, "elevation_deg '10,0': need -90 <= lo <= hi <= 90",
     "--elevation '10,0': need -90 <= lo <= hi <= 90"),
    ("DetectionParams", {"offset_m": -1.0}, "offset_m must be >= 0, got -1.0",
     "--detect-offset must be >= 0, got -1.0"),
    ("DetectionParams", {"yaw_offset_deg": -5.0}, "yaw_offset_deg must be >= 0, got -5.0",
     "--detect-yaw must be >= 0, got -5.0"),
    ("DetectionParams", {"seed": -1}, "seed must be >= 0, got -1", "--detect-seed must be >= 0, got -1"),
    ("BoxSource", {"name": "lidar"}, "unknown name 'lidar'; choose one of gt, noisy, estimated, detected, tracked",
     "unknown --box-source 'lidar'; choose one of gt, noisy, estimated, detected, tracked"),
    ("BoxSource", {"name": "noisy", "sigma_yaw_deg": -1.0}, "sigma_xy and sigma_yaw_deg must be >= 0",
     "--noise-xy and --noise-yaw must be >= 0"),
])
def test_every_configuration_names_the_field_in_the_library_and_the_option_on_the_command_line(
        config, kwargs, field_text, option_text):
    with pytest.raises(SettingError) as e:
        _configurations()[config](**kwargs)
    assert str(e.value) == field_text
    assert e.value.as_options() == option_text
    assert isinstance(e.value, ValueError)


@pytest.mark.parametrize("argv, line", [
    (["completeness", "--seq", "sim_00", "--model", "template", "--estimator", "coverage", "--radius", "-1"],
     "error: --radius must be > 0, got -1.0"),
    (["completeness", "--seq", "sim_00", "--model", "template", "--closing-factor", "-2"],
     "error: --closing-factor must be a finite number >= 0, got -2.0"),
    (["completeness", "--seq", "sim_00", "--model", "template", "--box-source", "detected", "--detect-offset", "-1"],
     "error: --detect-offset must be >= 0, got -1.0"),
    (["shape", "--seq", "sim_00", "--model", "template", "--taus", "0,0.05"],
     "error: --taus must each be > 0, got 0,0.05"),
    (["shape", "--seq", "sim_00", "--model", "template", "--mmd-forms", "l1,l3"],
     "error: --mmd-forms 'l1,l3': give l1, l2 or l1,l2"),
    (["shape", "--seq", "sim_00", "--model", "template,template"],
     "error: --model 'template,template': give each model once"),
    (["pose", "--seq", "sim_00", "--model", "template", "--iterations", "0"],
     "error: --iterations must be >= 1, got 0"),
    (["pose", "--seq", "sim_00", "--model", "template", "--max-corr", "0"], "error: --max-corr must be > 0, got 0.0"),
    (["robustness", "--elevation", "0,100"], "error: --elevation '0,100': need -90 <= lo <= hi <= 90"),
    (["robustness", "--points", "-1"], "error: --points must be >= 1 (or none: every visible point), got -1"),
    (["robustness", "--shapes", "0"], "error: --shapes must be >= 1, got 0"),
])
def test_each_cli_reports_a_bad_setting_once_naming_the_option_before_any_output(tmp_path, capsys, argv, line):
    rc = main([*argv, "--out", str(tmp_path / "o"), "--quiet"])
    assert rc == 2
    captured = capsys.readouterr()
    assert captured.err.strip().splitlines() == [line]
    assert captured.out == ""
    assert not (tmp_path / "o").exists()


def _crop_set(counts: dict[tuple[int, int], int], pairs: list[tuple[int, int, int]]):
    crops = {key: SimpleNamespace(points=np.zeros((n, 4))) for key, n in counts.items()}
    table = pd.DataFrame(pairs, columns=["track_id", "frame_a", "frame_b"])
    return SimpleNamespace(crops=crops, pairs=table)


def test_the_plan_keeps_every_pair_and_completes_only_the_crops_of_registrable_ones():
    # (frame, track) -> points; track 1 over frames 0-2, track 2 over frames 0-1.
    counts = {(0, 1): 50, (1, 1): 2, (2, 1): 40, (0, 2): 3, (1, 2): 30}
    cs = _crop_set(counts, [(1, 0, 1), (1, 1, 2), (2, 0, 1), (1, 0, 2)])
    plan = plan_pairs(cs, 3)
    assert plan.keys == [(1, 0, 1), (1, 1, 2), (2, 0, 1), (1, 0, 2)]
    assert plan.todo == [(2, 0, 1), (1, 0, 2)]
    assert sorted(plan.skipped) == [(1, 0, 1), (1, 1, 2)]
    assert plan.skipped[(1, 0, 1)]["note"] == "not registered: fewer than 3 points in a crop (frame 1 has 2)"
    assert plan.skipped[(1, 1, 2)]["n_points_a"] == 2 and plan.skipped[(1, 1, 2)]["n_points_b"] == 40
    assert plan.need == [(0, 1), (0, 2), (1, 2), (2, 1)]  # the crop with 2 points is never completed
    both_small = plan_pairs(_crop_set({(0, 5): 1, (1, 5): 2}, [(5, 0, 1)]), 3)
    assert both_small.skipped[(5, 0, 1)]["note"].endswith("(frame 0 has 1 and frame 1 has 2)")
    assert both_small.need == [] and both_small.todo == []
