"""``harness pose`` (harness/protocols/pose.py, harness/completion/pose_refine.py): the alignment and the refinement
where the
truth is known, the free-space test by hand, and a tiny whole run on the first frames of the simulated
sequence sim_00."""
import json

import numpy as np
import pandas as pd
import pytest

from harness.completion.template import place_template, template_canonical
from harness.inputs.box_sources import BoxSource, estimate_box
from harness.protocols.pose import (
    PoseConfig,
    RefineParams,
    align_completion,
    free_space_share,
    pose_columns,
    refine_box,
    run_pose,
)
from harness.runs.run_context import RunContext
from kitti_io.boxes import Box, yaw_matrix
from kitti_io.errors import DataError, SettingError

TRUE_BOX = Box(10.0, 4.0, -1.7, 4.2, 1.8, 1.5, np.radians(30.0))


def _visible(p: np.ndarray, cell_deg: float = 1.0) -> np.ndarray:
    """The sensor-facing side of a dense cloud: the nearest point per angular cell (sensor at the origin)."""
    r = np.linalg.norm(p, axis=1)
    c = np.radians(cell_deg)
    az = np.floor(np.arctan2(p[:, 1], p[:, 0]) / c).astype(np.int64)
    el = np.floor(np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1])) / c).astype(np.int64)
    key = az * 100_000 + el
    order = np.lexsort((r, key))
    first = np.r_[True, key[order][1:] != key[order][:-1]]
    return p[order[first]]


@pytest.fixture(scope="module")
def car():
    """The template car (1,024 points) as the "true shape", and its sensor-facing side, sampled from a
    denser (4,096-point) template in the true box, as the partial."""
    shape = template_canonical(1024)
    partial = _visible(place_template(TRUE_BOX, template_canonical(4096)))
    return shape, partial


def _sphere(points, box):
    rng = np.random.default_rng(0)
    v = rng.normal(size=(1024, 3))
    return box.center + v / np.linalg.norm(v, axis=1)[:, None]


# ------------------------------------------------------------------------------------ pure parts


def test_free_space_share_by_hand():
    returns = np.array([[10.0, 0.0, 0.0], [10.0, 0.05, 0.0]])
    comp = np.array([[5.0, 0.0, 0.0],        # in front of the returns, same ray: seen through
                     [9.9, 0.0, 0.0],        # within the margin (0.2 m) of them: not counted
                     [15.0, 0.0, 0.0],       # behind them: hidden, not counted
                     [0.0, 10.0, 0.0]])      # in a cell with no return: not counted
    assert free_space_share(returns, comp, cell_deg=0.5, margin=0.2) == pytest.approx(0.25)
    assert free_space_share(returns, comp[:1], 0.5, 0.2) == 1.0
    assert free_space_share(returns, np.zeros((0, 3)), 0.5, 0.2) == 0.0


def test_align_recovers_a_known_motion_exactly():
    """The completion is the partial itself moved by a known 4-DoF motion: the search undoes it."""
    rng = np.random.default_rng(1)
    partial = rng.uniform([8, 2, -1.7], [12, 4, -0.2], (400, 3))
    pivot = np.array([10.0, 3.0, -1.0])
    th, t = np.radians(4.0), np.array([0.12, -0.08, 0.0])
    # completion = M^-1(partial), so that M(completion) = partial with M: x -> R (x - pivot) + pivot + t
    comp = (partial - pivot - t) @ yaw_matrix(th) + pivot
    res = align_completion(partial, comp, pivot, RefineParams(icp_iterations=50, tol=1e-10))
    assert res["theta"] == pytest.approx(th, abs=1e-6)
    np.testing.assert_allclose(res["t"], t, atol=1e-6)
    assert res["fit"] == pytest.approx(0.0, abs=1e-6) and res["free_space"] == 0.0
    assert len(res["criteria"]) == 10  # 5 offsets, each also flipped


def test_refinement_recovers_a_flipped_shifted_box(car):
    """Start 180 deg and 0.3 m off; a complete_fn that puts the true shape in the given box brings the
    box back; a sphere does not (and does worse)."""
    from harness.metrics.box_metrics import box_errors

    shape, partial = car
    start = Box(TRUE_BOX.x + 0.3, TRUE_BOX.y, TRUE_BOX.z, TRUE_BOX.l, TRUE_BOX.w, TRUE_BOX.h, TRUE_BOX.yaw + np.pi)
    params = RefineParams()
    box, diag = refine_box(partial, start, lambda p, b: place_template(b, shape), params)
    e = box_errors(box, TRUE_BOX)
    assert diag["iterations"] == 2 and len(diag["history"]) == 2
    assert e["heading_err_360"] < 2.0 and e["centre_err_xy"] < 0.1 and e["bev_iou"] > 0.9
    assert (box.l, box.w, box.h, box.z) == (start.l, start.w, start.h, start.z)  # sizes and z kept
    sbox, sdiag = refine_box(partial, start, _sphere, params)
    s = box_errors(sbox, TRUE_BOX)
    assert not (s["heading_err_360"] < 2.0 and s["centre_err_xy"] < 0.1)
    assert s["heading_err_360"] > e["heading_err_360"] and s["bev_iou"] < e["bev_iou"]
    assert sdiag["criterion"] > diag["criterion"]  # the criterion prefers the true shape


def test_refinement_keeps_the_start_box_of_a_sparse_crop():
    start = Box(10, 0, -1.7, 4, 2, 1.5, 0.0)
    box, diag = refine_box(np.zeros((5, 3)) + [9, 0, -1], start, None, RefineParams(min_align_points=10))
    assert box == start and diag["iterations"] == 0 and "start box kept" in diag["note"]


def test_params_are_checked():
    with pytest.raises(ValueError):
        RefineParams(iterations=0)
    with pytest.raises(ValueError):
        RefineParams(yaw_offsets_deg=())
    with pytest.raises(ValueError):
        PoseConfig(models=("partial",))
    assert list(RefineParams(yaw_offsets_deg=(0.0,), flip=True).starts_deg()) == [0.0, 180.0]


# ------------------------------------------------------------------------------------ a whole run


@pytest.fixture(scope="module")
def sim_root(tmp_path_factory):
    """The first 2 frames of sim_00 (seed 0), simulated into a temporary KITTI root."""
    from kitti_io.cli import main

    root = tmp_path_factory.mktemp("sim")
    assert main(["simulate", "--seq", "sim_00", "--out", str(root), "--scans", "2", "--seed", "0"]) == 0
    return root


def test_run_pose_on_sim_00(sim_root, tmp_path, one_torch_thread):
    from shapely.geometry import Polygon

    from kitti_io.crops import frame_crops
    from kitti_io.sequences import open_sequence

    drive = open_sequence("sim_00", sim_root)
    cfg = PoseConfig(models=("template", "pcn"), refine=RefineParams(icp_iterations=10))
    out = tmp_path / "pose"
    res = run_pose(drive, RunContext(out, progress=False), cfg, frames=[0, 1])
    rows = pd.read_csv(out / "pose.csv")
    assert list(rows.columns) == pose_columns()
    assert list(dict.fromkeys(rows["model"])) == ["partial", "template", "pcn", "truth"]
    for name in ("summary.json", "summary.md", "pose.json"):
        assert (out / name).is_file()
    text = (out / "summary.md").read_text()
    assert text.index("## Headline") < text.index("## Paired differences") and "better box" in text
    per_model = rows.groupby("model").size()
    assert per_model.nunique() == 1 and per_model["partial"] > 5

    # The partial rows are estimate_box's boxes, with errors computed here independently.
    part = rows[rows["model"] == "partial"].set_index(["frame", "track_id"])
    n = 0
    for f in (0, 1):
        for c in frame_crops(drive, f):
            if len(c.points) < 3:
                assert (f, c.track_id) not in part.index
                continue
            b, gt = estimate_box(c.points, c.box), c.box
            r = part.loc[(f, c.track_id)]
            np.testing.assert_allclose([r.box_x, r.box_y, r.box_z, r.box_yaw], [b.x, b.y, b.z, b.yaw], atol=1e-9)
            d = np.degrees(b.yaw - gt.yaw)
            assert r.heading_err_360 == pytest.approx(abs((d + 180) % 360 - 180), abs=1e-6)
            assert r.heading_err_180 == pytest.approx(abs((d + 90) % 180 - 90), abs=1e-6)
            assert r.centre_err_xy == pytest.approx(np.hypot(b.x - gt.x, b.y - gt.y), abs=1e-9)
            assert r.centre_err_3d == pytest.approx(np.linalg.norm(b.center - gt.center), abs=1e-9)
            pa, pb = Polygon(b.corners()[:4, :2]), Polygon(gt.corners()[:4, :2])
            inter = pa.intersection(pb).area
            assert r.bev_iou == pytest.approx(inter / (pa.area + pb.area - inter), abs=1e-9)
            dz = max(0.0, min(b.z + b.h, gt.z + gt.h) - max(b.z, gt.z))
            vol = b.l * b.w * b.h + gt.l * gt.w * gt.h
            assert r.iou_3d == pytest.approx(inter * dz / (vol - inter * dz), abs=1e-9)
            assert r.iterations == 0
            n += 1
    assert n == len(part)
    # Refined rows keep the sizes; crops with enough points were refined twice.
    tpl = rows[rows["model"] == "template"]
    np.testing.assert_allclose(tpl[["box_l", "box_w", "box_h"]].to_numpy(),
                               part[["box_l", "box_w", "box_h"]].to_numpy())
    assert set(tpl.loc[tpl["num_points"] >= cfg.refine.min_align_points, "iterations"]) == {2}

    summary = json.loads((out / "summary.json").read_text())
    assert summary["order"] == ["partial", "template", "pcn", "truth"]
    assert set(summary["paired"]["vs partial"]) == {"template", "pcn", "truth"}
    assert set(summary["paired"]["vs template"]) == {"pcn", "truth"}
    assert summary["models"]["partial"]["crops"] == len(part)

    # A re-run with the same settings reads the finished rows back; other settings are refused.
    again = run_pose(drive, RunContext(out, progress=False), cfg, frames=[0, 1])
    pd.testing.assert_frame_equal(again.rows, res.rows)
    with pytest.raises(DataError, match="other settings"):
        run_pose(drive, RunContext(out, progress=False), PoseConfig(models=("template",)), frames=[0, 1])


def _pose_args(argv):
    import argparse

    from harness.cli.pose import add_pose_parser

    p = argparse.ArgumentParser(prog="harness")
    add_pose_parser(p.add_subparsers(dest="command", required=True))
    return p.parse_args(argv)


@pytest.mark.parametrize("extra, match", [
    (["--model", "bogus"], "unknown --model 'bogus'"),
    (["--yaw-offsets", "a,b"], "expected comma-separated numbers"),
    (["--weights", "w.pt"], "does not apply")])
def test_cmd_pose_refuses_bad_options(tmp_path, extra, match):
    from harness.cli.pose import cmd_pose

    args = _pose_args(["pose", "--seq", "sim_00", "--out", str(tmp_path / "o"), *extra])
    assert args.box_source == "estimated" and args.model in (None, "bogus")
    with pytest.raises(DataError, match=match):
        cmd_pose(args, None)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("extra, text", [
    (["--model", "pcn,pcn"], "--model 'pcn,pcn': give each model once"),
    (["--iterations", "0"], "--iterations must be >= 1, got 0"),
    (["--free-space-cell", "0"], "--free-space-cell must be > 0, got 0.0"),
    (["--min-align-points", "2"], "--min-align-points must be >= 3, got 2"),
    (["--batch", "0"], "--batch must be >= 1, got 0"),
    (["--box-source", "nonsense"],
     "unknown --box-source 'nonsense'; choose one of gt, noisy, estimated, detected, tracked"),
    (["--noise-xy", "-1"], "--noise-xy and --noise-yaw must be >= 0"),
    (["--box-source", "detected", "--detect-yaw", "-5"], "--detect-yaw must be >= 0, got -5.0")])
def test_cmd_pose_leaves_the_values_to_the_configuration(tmp_path, extra, text):
    from harness.cli.pose import cmd_pose

    args = _pose_args(["pose", "--seq", "sim_00", "--out", str(tmp_path / "o"), *extra])
    with pytest.raises(SettingError) as e:
        cmd_pose(args, None)
    assert e.value.as_options() == text  # what run_command prints after "error: "
    assert not (tmp_path / "o").exists()


def test_summary_gives_the_flipped_share_by_point_count():
    """Hand-made rows: in the 20-99 bin one crop of three is turned round (heading mod 360 > 90 deg)."""
    from harness.metrics.box_metrics import ERROR_COLUMNS
    from harness.reports.pose_report import summarize_pose

    n = [5, 30, 40, 60, 200, 700]
    h360 = [170.0, 2.0, 178.0, 3.0, 1.0, 91.0]
    rows = pd.DataFrame({"seq": "s", "frame": range(6), "track_id": [1, 1, 2, 2, 3, 3], "model": "partial",
                         "num_points": n, "iterations": 0,
                         **{c: 0.5 for c in ERROR_COLUMNS}})
    rows["heading_err_360"] = h360
    bins = summarize_pose(rows, ["partial"])["models"]["partial"]["by_points"]
    assert [bins[k]["flipped"] for k in ("3-19", "20-99", "100-499", ">=500")] == [1.0, pytest.approx(1 / 3), 0.0, 1.0]
    assert [bins[k]["crops"] for k in ("3-19", "20-99", "100-499", ">=500")] == [1, 3, 1, 1]
    rows["heading_err_180"] = [10.0, 46.0, 2.0, 89.0, 44.9, 0.0]  # axes swapped: beyond 45 deg mod 180
    summary = summarize_pose(rows, ["partial"])["models"]["partial"]
    bins = summary["by_points"]
    assert [bins[k]["swapped"] for k in ("3-19", "20-99", "100-499", ">=500")] == [0.0, pytest.approx(2 / 3), 0.0, 0.0]
    assert summary["success"]["axes swapped (mod 180 > 45 deg)"]["estimate"] == pytest.approx(2 / 6)


def test_the_track_heading_vote_turns_the_rows_boxes_its_tracks_say(sim_root, tmp_path, one_torch_thread,
                                                                     monkeypatch):
    """The same run with and without --track-heading: every row's boxes are the plain run's, turned by exactly the
    quarter turns track_heading_quarters of the plain boxes gives (an independent call on the plain rows), noted per
    row. The detected boxes of frame 1 are turned round first, so that its crops face against their tracks."""
    import dataclasses

    from harness.inputs.box_sources import DetectedSource
    from harness.inputs.track_heading import track_heading_quarters
    from kitti_io.sequences import open_sequence

    given = DetectedSource.completion_box

    def turned_in_frame_1(self, crop_set, key):
        b = given(self, crop_set, key)
        return dataclasses.replace(b, yaw=b.yaw + np.pi) if key[0] == 1 else b

    monkeypatch.setattr(DetectedSource, "completion_box", turned_in_frame_1)
    drive = open_sequence("sim_00", sim_root)
    base = dict(models=("template",), refine=RefineParams(icp_iterations=5, iterations=1), truth=False,
                box_source=BoxSource("detected"))
    plain = run_pose(drive, RunContext(tmp_path / "plain", progress=False), PoseConfig(**base), frames=[0, 1, 2]).rows
    voted = run_pose(drive, RunContext(tmp_path / "voted", progress=False), PoseConfig(**base, track_heading=2),
                     frames=[0, 1, 2]).rows
    assert "track_heading" not in json.loads((tmp_path / "plain/pose.json").read_text())
    assert json.loads((tmp_path / "voted/pose.json").read_text())["track_heading"] == 2
    n_turned = 0
    for m in ("partial", "template"):
        a, b = plain[plain.model == m].reset_index(drop=True), voted[voted.model == m].reset_index(drop=True)
        q = track_heading_quarters(a.frame, a.track_id, a.box_yaw, a.num_points, 2)
        d = np.degrees(b.box_yaw - a.box_yaw) - 90.0 * q
        np.testing.assert_allclose(np.abs((d + 180) % 360 - 180), 0.0, atol=1e-6)
        flipped = q == 2
        np.testing.assert_allclose(b.heading_err_360[flipped], 180.0 - a.heading_err_360[flipped], atol=1e-6)
        np.testing.assert_allclose(b.bev_iou[q == 0], a.bev_iou[q == 0], atol=1e-12)
        assert (b.note.fillna("").str.contains("by its track") == (q > 0)).all()
        n_turned += int((q > 0).sum())
    assert n_turned > 0
    with pytest.raises(SettingError):
        PoseConfig(track_heading=-1)
