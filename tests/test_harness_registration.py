"""End-to-end registration and completeness on a tiny synthetic KITTI tracking sequence.

The sequence (tracking 0004, frames 0-3, identity rectification, standard axes as tests/conftest.py's
``tiny_tracking``) holds:

- Car track 1: a partial scan of a procedural car. From frame k to k+1 the car moves rigidly by
  ``R = Rz(3 deg)``, ``t = (0.8, 0.1, 0)`` in sensor coordinates (points and box alike), so every pair's
  ground truth is exactly (R, t). Frame 3 keeps only 2 of its points.
- Car track 2: 5 points in frame 0, none in frame 1.

Pairs: track 1 (0,1), (1,2), (2,3) and track 2 (0,1); the last two cannot be registered (< 3 points).
"""
import json

import numpy as np
import pandas as pd
import pytest
import torch

from harness.cli import main
from harness.inputs.box_sources import BoxSource
from harness.metrics.rotations import rotation_error_deg, translation_error
from harness.protocols.completeness import CompletenessConfig, overlap_ratio, run_completeness
from harness.protocols.registration import (
    PAIR_COLUMNS,
    PROGRESS,
    STABILITY_COLUMNS,
    STILL_COLUMNS,
    TRANSFORM_COLUMNS,
    RegistrationConfig,
    run_registration,
    transform_columns,
)
from harness.runs.run_context import RunContext
from kitti_io.boxes import Box, yaw_matrix
from kitti_io.errors import DataError
from kitti_io.sequences import open_sequence

from .conftest import VELO_TO_CAM_ROT, write_tracking_calib

STEP_R = yaw_matrix(np.radians(3.0))
STEP_T = np.array([0.8, 0.1, 0.0])
SEQ = "tracking_0004"


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def model():
    """An untrained cpu-preset VPC-Net (eval mode), fixed seed."""
    from vpcnet.zoo import build_model, config_for

    torch.manual_seed(0)
    return build_model(config_for("vpcnet", "cpu")).eval()


def _label(frame: int, track: int, box: Box) -> str:
    # velodyne (x, y, z) -> camera (-y, -z, x); rotation_y = -yaw - pi/2; dimensions h w l
    ry = -box.yaw - np.pi / 2
    return (f"{frame} {track} Car 0 0 0.0 100 100 200 200 {box.h:.9f} {box.w:.9f} {box.l:.9f} "
            f"{-box.y:.9f} {-box.z:.9f} {box.x:.9f} {ry:.12f}")


def _move(box: Box) -> Box:
    c = STEP_R @ box.center + STEP_T
    return Box.from_center(c, box.l, box.w, box.h, box.yaw + np.radians(3.0))


@pytest.fixture(scope="module")
def drive_root(tmp_path_factory):
    from kitti_io.sim.sampling import sample_surface
    from kitti_io.sim.vehicles import make_vehicle

    root = tmp_path_factory.mktemp("harness") / "kitti"
    tr = root / "tracking" / "training"
    write_tracking_calib(tr / "calib" / "0004.txt", np.eye(3), np.hstack([VELO_TO_CAM_ROT, np.zeros((3, 1))]))
    mesh = make_vehicle(0, "sedan")
    box = mesh.box(12.0, 4.0, -1.7, 0.2)
    pts = sample_surface(mesh.placed_vertices(12.0, 4.0, -1.7, 0.2), mesh.triangles, 3000, seed=0)
    local = (pts - box.center) @ box.rotation
    inside = np.all(np.abs(local) < np.array([box.l, box.w, box.h]) / 2 - 0.02, axis=1)
    facing = (pts[:, :2] - box.center[:2]) @ box.center[:2] < 0  # the half facing the sensor
    car = pts[inside & facing][:600]
    other = Box(-15.0, -6.0, -1.7, 4.0, 1.8, 1.5, 0.0)
    other_pts = other.center + np.array([[0.5, 0.2, 0.1], [-0.5, 0.3, -0.2], [1.0, -0.4, 0.3], [-1.2, 0.1, 0.0],
                                         [0.0, 0.0, 0.5]])
    clutter = np.array([[30.0, 0.0, 0.0], [5.0, -20.0, 1.0], [-3.0, 8.0, -1.5]])
    labels = []
    for f in range(4):
        scan = [clutter]
        labels.append(_label(f, 1, box))
        scan.append(car if f < 3 else car[:2])
        if f == 0:
            scan.append(other_pts)
        if f < 2:
            labels.append(_label(f, 2, other))
        arr = np.hstack([np.vstack(scan), np.full((sum(len(s) for s in scan), 1), 0.3)]).astype(np.float32)
        p = tr / "velodyne" / "0004" / f"{f:06d}.bin"
        p.parent.mkdir(parents=True, exist_ok=True)
        arr.tofile(p)
        car = car @ STEP_R.T + STEP_T
        box = _move(box)
    (tr / "label_02").mkdir(parents=True)
    (tr / "label_02" / "0004.txt").write_text("\n".join(labels) + "\n")
    return root


@pytest.fixture(scope="module")
def drive(drive_root):
    return open_sequence(SEQ, drive_root)


def _run(drive, out, model, config=None, figures=False, **context):
    ctx = RunContext(out, progress=False, figures=figures, **context)
    return run_registration(drive, ctx, config or RegistrationConfig(), model=model)


# ------------------------------------------------------------------------------------ registration


def test_pairs_errors_and_notes(drive, model, tmp_path):
    res = _run(drive, tmp_path / "r", model)
    pairs = pd.read_csv(tmp_path / "r" / "pairs.csv", keep_default_na=True)
    assert list(pairs.columns) == PAIR_COLUMNS + STABILITY_COLUMNS + STILL_COLUMNS + TRANSFORM_COLUMNS
    assert ([tuple(r) for r in pairs[["track_id", "frame_a", "frame_b"]].to_numpy()]
            == [(1, 0, 1), (1, 1, 2), (1, 2, 3), (2, 0, 1)])
    n = pairs.set_index(["track_id", "frame_a"])
    assert n.loc[(1, 0), "n_points_a"] == n.loc[(1, 0), "n_points_b"] == 600
    assert n.loc[(1, 2), "n_points_b"] == 2 and n.loc[(2, 0), "n_points_a"] == 5 and n.loc[(2, 0), "n_points_b"] == 0
    for key, frame, count in (((1, 2), 3, 2), ((2, 0), 1, 0)):
        row = n.loc[key]
        assert row[[c for c in PAIR_COLUMNS if "err" in c or "fitness" in c or "rmse" in c]].isna().all()
        assert (row["note"].startswith("not registered: fewer than 3 points")
                and f"frame {frame} has {count}" in row["note"])
    # The rigid motion is recovered exactly from the exactly moved points, partial and completed (the
    # completions are made in boxes that move with the car, so they move rigidly too).
    for key in ((1, 0), (1, 1)):
        row = n.loc[key]
        assert row["rot_err_partial"] < 0.01 and row["trans_err_partial"] < 0.002
        assert row["rot_err_complete"] < 0.01 and row["trans_err_complete"] < 0.002
        assert row["fitness_partial"] > 0.99 and pd.isna(row["note"])
    # The errors are against the motion put into the data, read back from the logged estimates.
    log = [json.loads(line) for line in (tmp_path / "r" / PROGRESS).read_text().splitlines()]
    assert len(log) == 2
    for rec in log:
        est = np.asarray(rec["est_partial"])
        R, t = est[:9].reshape(3, 3), est[9:]
        assert rec["rot_err_partial"] == pytest.approx(rotation_error_deg(R, STEP_R), abs=1e-9)
        assert rec["trans_err_partial"] == pytest.approx(translation_error(t, STEP_T), abs=1e-9)
        assert rec["rot_err_paper_form_partial"] == pytest.approx(2 * rec["rot_err_partial"], abs=1e-6)
    # The still baseline: no rotation (the car turns 3 deg per frame) and the shift of the crop centroids.
    for key in ((1, 0), (1, 1)):
        row = n.loc[key]
        assert row["rot_err_still"] == pytest.approx(3.0, abs=1e-9)
    a0 = drive.points(0)
    from harness.inputs.crops import load_crops
    from harness.metrics.rotations import gt_motion

    cs = load_crops(drive)
    ca, cb = cs.crops[(0, 1)], cs.crops[(1, 1)]
    _, t_gt = gt_motion(ca.box, cb.box)
    shift = cb.points[:, :3].astype(float).mean(axis=0) - ca.points[:, :3].astype(float).mean(axis=0)
    assert n.loc[(1, 0), "trans_err_still"] == pytest.approx(np.linalg.norm(shift - t_gt), abs=1e-9)
    assert n.loc[(1, 2), ["rot_err_still", "trans_err_still"]].isna().all()  # not registered
    assert len(a0) > 0
    s = res.summary
    assert s["still"]["rot_err"]["still"]["mean"]["estimate"] == pytest.approx(3.0)
    assert (s["pairs"], s["registered"], s["not_registered"]) == (4, 2, 2)
    assert sum(s["not_registered_reasons"].values()) == 2
    assert s["errors"]["partial"]["rot_err"]["mean"] == pytest.approx(n.loc[[(1, 0), (1, 1)], "rot_err_partial"].mean())
    saved = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert saved["weights"]["sha256"] == res.summary["weights"]["sha256"] and len(saved["weights"]["sha256"]) == 64
    assert len(list((tmp_path / "r" / "completions").glob("*.npy"))) == 3  # crops (0,1), (1,1), (2,1)


def test_noisy_boxes_move_the_completions_off_the_ground_truth(drive, tmp_path):
    cfg = RegistrationConfig(model="template", box_source=BoxSource("noisy", 0.2, 5.0, seed=1))
    res = _run(drive, tmp_path / "noisy", None, config=cfg)
    reg = res.pairs.dropna(subset=["rot_err_complete"])
    # Template in boxes with 5 deg yaw noise each: the completed estimate follows the noisy boxes, and the
    # rotation between two noisy boxes is the labelled one plus the difference of two draws (a few degrees).
    assert (reg["rot_err_complete"] > 0.2).all()
    exact = _run(drive, tmp_path / "tgt", None, config=RegistrationConfig(model="template"))
    assert (exact.pairs["rot_err_complete"].dropna() < 0.01).all()


def test_resume_after_an_interruption_gives_the_same_pairs(drive, model, tmp_path):
    fresh = _run(drive, tmp_path / "fresh", model)

    def stop(n):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _run(drive, tmp_path / "cut", model, on_pair_done=stop)
    assert len((tmp_path / "cut" / PROGRESS).read_text().splitlines()) == 1
    assert not (tmp_path / "cut" / "pairs.csv").exists()
    calls = []
    _run(drive, tmp_path / "cut", model, on_pair_done=calls.append)
    assert calls == [1]  # only the missing pair was registered
    assert (tmp_path / "cut" / "pairs.csv").read_text() == (tmp_path / "fresh" / "pairs.csv").read_text()

    # A progress file cut in the middle of its last line (a kill while writing): that pair is redone.
    text = (tmp_path / "fresh" / PROGRESS).read_text()
    lines = text.splitlines(keepends=True)
    (tmp_path / "fresh" / PROGRESS).write_text(lines[0] + lines[1][: len(lines[1]) // 2])
    (tmp_path / "fresh" / "pairs.csv").unlink()
    calls = []
    again = _run(drive, tmp_path / "fresh", model, on_pair_done=calls.append)
    assert calls == [1]
    pd.testing.assert_frame_equal(again.pairs, fresh.pairs)
    assert (tmp_path / "fresh" / "pairs.csv").read_text() == (tmp_path / "cut" / "pairs.csv").read_text()

    # Other settings in the same folder are refused.
    with pytest.raises(DataError, match="other settings"):
        _run(drive, tmp_path / "fresh", model, config=RegistrationConfig(icp_max_dist=0.1))


def test_completions_are_cached_and_reused(drive, model, tmp_path):
    cache = tmp_path / "cache"
    _run(drive, tmp_path / "a", model, cache_dir=cache)
    files = sorted(cache.glob("*.npy"))
    stamps = [f.stat().st_mtime_ns for f in files]
    b = _run(drive, tmp_path / "b", model, cache_dir=cache)
    assert [f.stat().st_mtime_ns for f in sorted(cache.glob("*.npy"))] == stamps
    # a different box source makes different keys
    _run(drive, tmp_path / "c", model, cache_dir=cache, config=RegistrationConfig(box_source=BoxSource("estimated")))
    assert len(list(cache.glob("*.npy"))) == 2 * len(files)
    assert b.summary["registered"] == 2


# ------------------------------------------------------------------------------------------ CLI


def test_cli_template_run_writes_every_output(drive_root, tmp_path, capsys):
    out = tmp_path / "cli"
    rc = main(["registration", "--seq", SEQ, "--kitti-root", str(drive_root), "--model", "template",
               "--out", str(out), "--quiet", "--examples", "3"])
    assert rc == 0
    for name in ("pairs.csv", "summary.json", "summary.md", "examples.csv", "registration_examples.png",
                 "error_distributions.png", "registration.json"):
        assert (out / name).is_file(), name
    md = (out / "summary.md").read_text()
    assert "template baseline" in md and "Table 5" in md and "--model template" in md
    assert "rot_err_paper_form" in md and "not registered 2" in md
    # The headline comes first; reasons are grouped below it (two pairs, one reason, frames in pairs.csv).
    assert md.index("## Headline numbers") < md.index("## Pairs not registered")
    assert "- 2 x not registered: fewer than 3 points in a crop\n" in md
    s = json.loads((out / "summary.json").read_text())
    assert s["provenance"]["command"].startswith("harness registration --seq tracking_0004")
    assert s["provenance"]["config"]["icp_max_dist"] == 0.05 and "numpy" in s["provenance"]["versions"]
    assert len(pd.read_csv(out / "examples.csv")) == 2  # two registered pairs
    assert "4 pairs (2 registered, 2 not)" in capsys.readouterr().out


@pytest.mark.parametrize("case", ["unknown_seq", "missing_weights", "other_preset", "other_model", "out_is_file",
                                  "bad_box_source", "template_with_weights"])
def test_cli_bad_input_is_one_line_and_exit_2(case, drive_root, model, tmp_path, capsys):
    from vpcnet.weights import save_weights

    args = ["registration", "--seq", SEQ, "--kitti-root", str(drive_root), "--out", str(tmp_path / "o"), "--quiet"]
    if case == "unknown_seq":
        args[2] = "tracking_0099"
    elif case == "missing_weights":
        args += ["--weights", str(tmp_path / "nope.pt")]
    elif case == "other_preset":
        args += ["--weights", str(save_weights(model, tmp_path / "cpu.pt", "cpu")), "--preset", "paper"]
    elif case == "other_model":
        from vpcnet.zoo import build_model, config_for

        pcn = build_model(config_for("pcn", "cpu"))
        args += ["--weights", str(save_weights(pcn, tmp_path / "pcn.pt", "pcn"))]
    elif case == "out_is_file":
        (tmp_path / "o").write_text("x")
    elif case == "template_with_weights":
        args += ["--model", "template", "--weights", str(tmp_path / "w.pt")]
    else:
        args += ["--box-source", "lidar"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ")
    if case == "other_preset":
        assert "cpu.pt: weights of preset 'cpu', not 'paper'" in err[0]
    if case == "other_model":
        assert "weights of another model (pcn), not vpcnet" in err[0]
    if case == "out_is_file":
        assert "not a folder" in err[0]
    if case == "missing_weights":
        assert "nope.pt" in err[0]
    if case == "bad_box_source":  # a configuration's setting: SettingError, printed with the option's spelling
        assert "unknown --box-source 'lidar'; choose one of gt, noisy, estimated, detected, tracked" in err[0]
    from kitti_io.errors import SettingError

    with pytest.raises(SettingError if case == "bad_box_source" else DataError):
        main(args + ["--debug"])


def test_cli_accepts_the_weights_file_of_the_right_preset(drive_root, model, tmp_path):
    from vpcnet.weights import save_weights

    w = save_weights(model, tmp_path / "w.pt", "untrained")
    out = tmp_path / "o"
    assert main(["registration", "--seq", SEQ, "--kitti-root", str(drive_root), "--weights", str(w),
                 "--out", str(out), "--quiet", "--no-figures"]) == 0
    s = json.loads((out / "summary.json").read_text())
    from kitti_io.provenance import file_sha256

    assert s["weights"]["sha256"] == file_sha256(w)


# -------------------------------------------------------------------------------- completeness


def test_completeness_table_and_an_independent_recomputation(drive, tmp_path):
    from scipy.spatial.distance import cdist

    from harness.completion.template import place_template, template_canonical

    res = run_completeness(drive, RunContext(tmp_path / "c", progress=False), CompletenessConfig(model="template"))
    t = pd.read_csv(tmp_path / "c" / "completeness.csv")
    assert list(t.columns[:5]) == ["frame", "track_id", "num_points", "range", "overlap_ratio"]
    assert len(t) == 6  # track 1 in frames 0-3, track 2 in frames 0-1
    empty = t[(t.frame == 1) & (t.track_id == 2)].iloc[0]
    assert empty["num_points"] == 0 and pd.isna(empty["overlap_ratio"]) and "empty" in empty["note"]
    ok = t.dropna(subset=["overlap_ratio"])
    assert ok["overlap_ratio"].between(0, 1).all()
    # Frame 0, track 1, by brute force: the template in the labelled box, radius 2 x its median spacing.
    crop = next(c for c in res_crops(drive) if c.frame == 0 and c.track_id == 1)
    comp = place_template(crop.box, template_canonical(1024))
    d = cdist(comp, comp)
    np.fill_diagonal(d, np.inf)
    r = 2 * np.median(d.min(axis=1))
    expect = np.mean(cdist(comp, crop.points[:, :3]).min(axis=1) <= r)
    row = t[(t.frame == 0) & (t.track_id == 1)].iloc[0]
    assert row["coverage_ratio"] == pytest.approx(expect) and row["coverage_radius"] == pytest.approx(r)
    assert 0.05 < expect < 0.8  # a partial scan of one side of the car
    assert row["range"] == pytest.approx(np.hypot(*crop.box.center[:2]))
    assert overlap_ratio(crop.points, comp).ratio == pytest.approx(expect)
    for name in ("completeness.json", "summary.md", "completeness_hist.png", "completeness_vs_points_range.png"):
        assert (tmp_path / "c" / name).is_file()
    assert res.summary["measured"] == 5 and res.summary["empty"] == 1


def res_crops(drive):
    from kitti_io.crops import frame_crops

    return [c for f in drive.frames for c in frame_crops(drive, f)]


def test_completeness_cli(drive_root, tmp_path, capsys):
    out = tmp_path / "cc"
    assert main(["completeness", "--seq", SEQ, "--kitti-root", str(drive_root), "--model", "template",
                 "--out", str(out), "--quiet", "--radius", "0.1", "--no-figures"]) == 0
    t = pd.read_csv(out / "completeness.csv")
    assert (t["coverage_radius"].dropna() == 0.1).all()
    assert "5 crops measured (1 empty)" in capsys.readouterr().out


def test_workers_give_the_same_pairs(drive, model, tmp_path):
    one = _run(drive, tmp_path / "one", model)
    two = _run(drive, tmp_path / "two", model, workers=2)
    assert (tmp_path / "one" / "pairs.csv").read_text() == (tmp_path / "two" / "pairs.csv").read_text()
    assert one.summary["errors"] == two.summary["errors"]


@pytest.mark.parametrize("name", ["topnet", "3depn"])
def test_cli_runs_the_shipped_baselines(name, drive_root, tmp_path):
    """`--model topnet|3depn` loads the shipped weights, and its completions go through the same ICP."""
    from kitti_io.provenance import file_sha256
    from vpcnet.weights import shipped_path

    out = tmp_path / name
    assert main(["registration", "--seq", SEQ, "--kitti-root", str(drive_root), "--model", name,
                 "--out", str(out), "--quiet", "--no-figures"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["model"] == name and s["weights"]["sha256"] == file_sha256(shipped_path(name))
    pairs = pd.read_csv(out / "pairs.csv")
    assert pairs["rot_err_complete"].notna().sum() == s["registered"] == 2


def test_scan_to_model_protocol_columns_and_an_independent_recomputation(drive, tmp_path):
    from harness.completion.template import place_template, template_canonical
    from harness.inputs.crops import load_crops
    from harness.metrics.rotations import gt_motion
    from harness.protocols.pair_task import S2M_COLUMNS
    from harness.protocols.scan_to_model import ScanToModelParams, register_pair_scan_to_model, register_scan_to_model

    cfg = RegistrationConfig(model="template", protocol="scan-to-model")
    res = _run(drive, tmp_path / "s2m", None, config=cfg)
    pairs = pd.read_csv(tmp_path / "s2m" / "pairs.csv")
    assert list(pairs.columns) == PAIR_COLUMNS + S2M_COLUMNS + STABILITY_COLUMNS + STILL_COLUMNS + \
        transform_columns("scan-to-model")
    cs = load_crops(drive)
    for r in pairs[pairs["rot_err_partial"].notna()].itertuples():
        a, b = cs.crops[(r.frame_a, r.track_id)], cs.crops[(r.frame_b, r.track_id)]
        R_gt, t_gt = gt_motion(a.box, b.box)
        tpl = template_canonical(1024)
        want = register_pair_scan_to_model(a.points[:, :3], b.points[:, :3], place_template(a.box, tpl),
                                           place_template(b.box, tpl), R_gt, t_gt)
        assert r.rot_err_complete == pytest.approx(want["rot_err_s2m_best"], abs=1e-9)
        assert r.trans_err_complete == pytest.approx(want["trans_err_s2m_best"], abs=1e-9)
        assert r.direction_s2m_best == want["direction_s2m_best"]
        # The like-for-like baseline: the exactly moved partial crops under the same yaw-only solver.
        p4 = register_scan_to_model(a.points[:, :3], b.points[:, :3], ScanToModelParams())
        assert r.rot_err_partial_4dof == pytest.approx(rotation_error_deg(p4.R, R_gt), abs=1e-9)
        assert r.rot_err_partial_4dof < 0.05 and r.trans_err_partial_4dof < 0.01
    s = res.summary
    assert s["protocol"]["name"] == "scan-to-model"
    assert s["scan_to_model"]["partial_4dof"]["rot_err"]["mean"]["estimate"] == pytest.approx(
        pairs["rot_err_partial_4dof"].mean())
    md = (tmp_path / "s2m" / "summary.md").read_text()
    assert "Protocol: **scan-to-model" in md and "partial, same solver" in md
    with pytest.raises(ValueError, match="unknown protocol"):
        RegistrationConfig(protocol="magic")
