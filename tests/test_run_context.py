"""The run context, the settings errors and the pair plan of a registration run."""
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from harness.cli import main
from harness.registration import RegistrationConfig, plan_pairs
from harness.run_context import RunContext
from harness.timing import StageTimer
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
    ({"pairs": "first", "interval": 2}, "pairs first takes no interval (got 2)", "--pairs first takes no --interval (got 2)"),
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
