"""``harness shape``: the pure shape scores against brute force and hand-worked cases, and a whole run on a
synthetic tracking sequence whose true shape is known.

The sequence (tracking 0006, frames 0-2, standard axes) holds one Car track: a procedural sedan's surface
(3,000 samples) moving rigidly by Rz(3 deg), t = (0.8, 0.1, 0) per frame. Frame k observes only the k-th
third of the car along its length (front, middle, rear), so each frame's hidden-but-seen set is the other
two thirds minus a band near its own points. The true shape (every sample, canonical frame) is written as
``gt/1.npy`` beside the sequence, as simulated drives keep it.
"""
import json

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.distance import cdist

from harness.cli import main
from harness.metrics.shape_metrics import (
    aggregate_track,
    f_score,
    fidelity,
    hidden_but_seen,
    precision,
    surface_recall,
    voxel_thin,
)
from harness.protocols.shape import ShapeConfig, run_shape
from harness.runs.run_context import RunContext
from kitti_io.boxes import Box, yaw_matrix
from kitti_io.errors import DataError
from kitti_io.sequences import open_sequence

from .conftest import VELO_TO_CAM_ROT, write_tracking_calib

STEP_R = yaw_matrix(np.radians(3.0))
STEP_T = np.array([0.8, 0.1, 0.0])
SEQ = "tracking_0006"


# ------------------------------------------------------------------------------------ pure scores


def _voxel_reference(p, voxel):
    groups = {}
    for q in p:
        groups.setdefault(tuple(np.floor(q / voxel).astype(int)), []).append(q)
    return np.array(sorted(np.mean(v, axis=0).tolist() for v in groups.values()))


def test_voxel_thin_is_the_centroid_of_each_occupied_cube():
    rng = np.random.default_rng(0)
    p = rng.uniform(-1, 1, (500, 3))
    got = np.array(sorted(voxel_thin(p, 0.3).tolist()))
    np.testing.assert_allclose(got, _voxel_reference(p, 0.3), atol=1e-12)


def test_hidden_but_seen_keeps_exactly_the_points_far_from_the_input():
    rng = np.random.default_rng(1)
    others, own = rng.uniform(0, 1, (400, 3)), rng.uniform(0, 1, (30, 3))
    far = others[cdist(others, own).min(axis=1) > 0.15]
    assert 0 < len(far) < len(others)
    got = np.array(sorted(hidden_but_seen(others, own, 0.15, 1e-9).tolist()))  # a tiny voxel thins nothing
    np.testing.assert_allclose(got, np.array(sorted(far.tolist())), atol=1e-12)
    assert len(hidden_but_seen(others, np.zeros((0, 3)), 0.15, 1e-9)) == len(others)


def test_surface_recall_fidelity_precision_hand_worked():
    comp = np.zeros((1, 3))
    targets = np.array([[0.01, 0, 0], [0, 0.03, 0], [0, 0, 0.1]])
    s = surface_recall(targets, comp, (0.02, 0.05))
    assert s.n == 3 and s.mean_dist == pytest.approx((0.01 + 0.03 + 0.1) / 3)
    assert s.recall == {0.02: pytest.approx(1 / 3), 0.05: pytest.approx(2 / 3)}
    l1, l2 = fidelity(np.array([[0.3, 0, 0], [0, -0.4, 0]]), comp)
    assert (l1, l2) == (pytest.approx(0.35), pytest.approx((0.09 + 0.16) / 2))
    p = precision(np.array([[0, 0, 0], [0.04, 0, 0], [1, 0, 0]]), comp, (0.02, 0.05))
    assert p == {0.02: pytest.approx(1 / 3), 0.05: pytest.approx(2 / 3)}
    assert f_score(0.5, 1.0) == pytest.approx(2 / 3) and f_score(0.0, 0.0) == 0.0
    empty = surface_recall(np.zeros((0, 3)), comp, (0.05,))
    assert empty.n == 0 and np.isnan(empty.mean_dist)


def test_aggregate_track_keeps_each_point_with_its_frame():
    agg = aggregate_track({5: np.ones((2, 3)), 3: np.zeros((1, 3))})
    assert agg.frames.tolist() == [3, 5, 5]
    assert agg.without([3]).tolist() == [[1, 1, 1]] * 2 and agg.of([3]).tolist() == [[0, 0, 0]]


# ------------------------------------------------------------------------------------ a whole run


def _label(frame: int, track: int, box: Box) -> str:
    ry = -box.yaw - np.pi / 2
    return (f"{frame} {track} Car 0 0 0.0 100 100 200 200 {box.h:.9f} {box.w:.9f} {box.l:.9f} "
            f"{-box.y:.9f} {-box.z:.9f} {box.x:.9f} {ry:.12f}")


def _canonical(p, box):
    """The canonical frame written out by hand (centre, rotate by -yaw, / l, swap y and z)."""
    c, s = np.cos(box.yaw), np.sin(box.yaw)
    local = (np.asarray(p)[:, :3] - box.center) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return (local / box.l)[:, [0, 2, 1]]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from kitti_io.sim.sampling import sample_surface
    from kitti_io.sim.vehicles import make_vehicle

    root = tmp_path_factory.mktemp("shape") / "kitti"
    tr = root / "tracking" / "training"
    write_tracking_calib(tr / "calib" / "0006.txt", np.eye(3), np.hstack([VELO_TO_CAM_ROT, np.zeros((3, 1))]))
    mesh = make_vehicle(0, "sedan")
    box = mesh.box(12.0, 4.0, -1.7, 0.2)
    pts = sample_surface(mesh.placed_vertices(12.0, 4.0, -1.7, 0.2), mesh.triangles, 3000, seed=0)
    local = (pts - box.center) @ box.rotation
    pts = pts[np.all(np.abs(local) < np.array([box.l, box.w, box.h]) / 2 - 0.01, axis=1)]
    local = (pts - box.center) @ box.rotation
    third = np.digitize(local[:, 0], [-box.l / 6, box.l / 6])  # 0 rear, 1 middle, 2 front
    gt = tr / "gt"
    gt.mkdir(parents=True)
    np.save(gt / "1.npy", _canonical(pts, box).astype(np.float32))
    labels, boxes, seen = [], [], []
    for f in range(3):
        part = pts[third == 2 - f]
        arr = np.hstack([part, np.full((len(part), 1), 0.3)]).astype(np.float32)
        p = tr / "velodyne" / "0006" / f"{f:06d}.bin"
        p.parent.mkdir(parents=True, exist_ok=True)
        arr.tofile(p)
        labels.append(_label(f, 1, box))
        boxes.append(box)
        seen.append(arr[:, :3].astype(np.float64))  # as the scan holds them (float32)
        pts = pts @ STEP_R.T + STEP_T
        box = Box.from_center(STEP_R @ box.center + STEP_T, box.l, box.w, box.h, box.yaw + np.radians(3.0))
    (tr / "label_02").mkdir(parents=True)
    (tr / "label_02" / "0006.txt").write_text("\n".join(labels) + "\n")
    return {"root": root, "boxes": boxes, "seen": seen, "truth": np.load(gt / "1.npy").astype(np.float64)}


@pytest.fixture(scope="module")
def run(world, tmp_path_factory):
    drive = open_sequence(SEQ, world["root"])
    cfg = ShapeConfig(models=("template",), mmd=False)
    out = tmp_path_factory.mktemp("shape_out") / "run"
    return run_shape(drive, RunContext(out, progress=False, figures=False), cfg), cfg, drive


def _row(rows, model, frame):
    r = rows[(rows["model"] == model) & (rows["frame"] == frame)]
    assert len(r) == 1
    return r.iloc[0]


def _hidden_reference(world, frame, cfg):
    own = _canonical(world["seen"][frame], world["boxes"][frame])
    others = np.vstack([_canonical(world["seen"][g], world["boxes"][g]) for g in range(3) if g != frame])
    far = others[cdist(others, own).min(axis=1) > cfg.hidden_radius]
    return own, _voxel_reference(far, cfg.voxel)


def test_input_and_template_scores_equal_a_brute_force_recomputation(world, run):
    from harness.completion.template import place_template, template_canonical

    res, cfg, _ = run
    template = template_canonical(cfg.template_points)
    for f in range(3):
        own, hidden = _hidden_reference(world, f, cfg)
        d_in = cdist(hidden, own).min(axis=1)
        r = _row(res.rows, "input", f)
        assert r["n_hidden"] == len(hidden)
        assert r["hidden_mean_dist"] == pytest.approx(d_in.mean(), rel=1e-9)
        assert r["hidden_recall_0.05"] == 0.0  # H_t lies farther than the radius (0.05) from the input
        comp = _canonical(place_template(world["boxes"][f], template), world["boxes"][f])
        d = cdist(hidden, comp).min(axis=1)
        r = _row(res.rows, "template", f)
        assert r["hidden_mean_dist"] == pytest.approx(d.mean(), rel=1e-9)
        assert r["hidden_recall_0.02"] == pytest.approx(np.mean(d <= 0.02))
        assert r["fidelity_l1"] == pytest.approx(cdist(own, comp).min(axis=1).mean(), rel=1e-9)
        dt = cdist(comp, world["truth"])
        assert r["truth_cd_l1"] == pytest.approx((dt.min(axis=1).mean() + dt.min(axis=0).mean()) / 2, rel=1e-6)
        assert r["truth_precision_0.05"] == pytest.approx(np.mean(dt.min(axis=1) <= 0.05))
    # The same template in boxes of one size: consistency 0. The inputs' consistency: Chamfer of adjacent thirds.
    assert _row(res.rows, "template", 0)["consistency_l1"] == pytest.approx(0.0, abs=1e-12)
    a, b = (_canonical(world["seen"][f], world["boxes"][f]) for f in (0, 1))
    d = cdist(a, b)
    assert _row(res.rows, "input", 0)["consistency_l1"] == pytest.approx((d.min(1).mean() + d.min(0).mean()) / 2)
    assert np.isnan(_row(res.rows, "input", 2)["consistency_l1"])  # no next frame


def test_the_true_shape_recalls_the_hidden_surface_and_the_template_less(run):
    res, _, _ = run
    truth = res.rows[res.rows["model"] == "truth"]
    template = res.rows[res.rows["model"] == "template"]
    # The true shape, thinned to 1,024 points, covers H_t within 0.05 car lengths almost everywhere; a
    # generic template car, placed in the same box, less so; the input, by construction, not at all.
    assert truth["hidden_recall_0.05"].min() > 0.97
    assert template["hidden_recall_0.05"].mean() < truth["hidden_recall_0.05"].mean()
    assert truth["truth_cd_l1"].max() < template["truth_cd_l1"].min()
    s = res.summary["models"]
    assert s["truth"]["hidden_recall_0.05"]["mean"]["estimate"] == pytest.approx(truth["hidden_recall_0.05"].mean())
    assert s["input"]["tracks"] == 1 and s["input"]["hidden_mean_dist"]["mean"]["lo"] is None  # one track: no interval
    half = res.rows[res.rows["model"] == "other half"]
    # Each crop has two other frames, one per half. Here every frame sees a different third of the car, so
    # one half never covers the other's hidden set: the floor is low. (On real tracks the interleaved halves
    # see nearly the same sides, and the floor measures box noise and skew instead.)
    assert len(half) == 3 and (half["note"] == "").all()
    assert (half["hidden_recall_0.05"] < truth["hidden_recall_0.05"].to_numpy()).all()


def test_a_rerun_continues_and_other_settings_are_refused(world, run):
    res, cfg, drive = run
    (res.out / "shape.csv").unlink()
    again = run_shape(drive, RunContext(res.out, progress=False, figures=False), cfg)
    pd.testing.assert_frame_equal(again.rows, res.rows)
    with pytest.raises(DataError, match="other settings"):
        run_shape(drive, RunContext(res.out, progress=False, figures=False),
                  ShapeConfig(models=("template",), mmd=False, voxel=0.03))


def test_cli_writes_every_output_and_refuses_bad_options(world, tmp_path, capsys):
    out = tmp_path / "cli"
    rc = main(["shape", "--seq", SEQ, "--kitti-root", str(world["root"]), "--model", "template", "--no-mmd",
               "--out", str(out), "--quiet"])
    assert rc == 0
    for name in ("shape.csv", "summary.json", "summary.md", "shape.json", "hidden_recall.png"):
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["models"]) == {"input", "template", "other half", "truth"}
    assert "hidden recall @0.02" in capsys.readouterr().out  # the first tau, the number to read
    for bad in (["--taus", "0,0.05"], ["--model", "nope"], ["--model", "template,template"], ["--weights", "x.pt"]):
        rc = main(["shape", "--seq", SEQ, "--kitti-root", str(world["root"]), "--no-mmd", "--out",
                   str(tmp_path / "bad"), *(["--model", "template"] if "--model" not in bad else []), *bad])
        assert rc == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error:")


def test_harness_tables_recomputes_the_shape_table_from_shape_csv(run, tmp_path):
    import shutil

    from harness.reports.tables import make_tables

    res, _, _ = run
    results = tmp_path / "results"
    shutil.copytree(res.out, results / SEQ / "shape")
    made = make_tables(results, log=None)
    assert "shape" in made.tables
    t = pd.read_csv(results / "tables" / "shape.csv")
    rows = res.rows
    for m in ("input", "template", "truth"):
        got = t[t["model"] == m].iloc[0]
        assert got["hidden recall @0.05"] == pytest.approx(rows[rows["model"] == m]["hidden_recall_0.05"].mean())
        assert got["true CD-L1 x10^3"] == pytest.approx(1e3 * rows[rows["model"] == m]["truth_cd_l1"].mean())


def test_mmd_column_is_the_chamfer_distance_to_the_nearest_reference(world, tmp_path):
    from harness.completion.template import place_template, template_canonical
    from harness.inputs.references import MMDReferences
    from harness.metrics.mmd import ReferenceIndex

    rng = np.random.default_rng(3)
    refs = [world["truth"][rng.choice(len(world["truth"]), 600, replace=False)],
            template_canonical(512) * np.array([1.0, 0.3, 0.45]),
            world["truth"][:400] * 1.1]
    drive = open_sequence(SEQ, world["root"])
    cfg = ShapeConfig(models=("template",))
    res = run_shape(drive, RunContext(tmp_path / "mmd", progress=False, figures=False), cfg,
                    references=MMDReferences(ReferenceIndex(refs), "three test references"))
    template = template_canonical(cfg.template_points)
    for f in range(3):
        comp = _canonical(place_template(world["boxes"][f], template), world["boxes"][f])
        want_l1, want_l2 = [], []
        for r in refs:
            d = cdist(comp, r)
            a, b = d.min(axis=1), d.min(axis=0)
            want_l1.append((a.mean() + b.mean()) / 2)
            want_l2.append((a ** 2).mean() + (b ** 2).mean())
        row = _row(res.rows, "template", f)
        assert row["mmd_l1"] == pytest.approx(min(want_l1), rel=1e-9)
        assert row["mmd_l2"] == pytest.approx(min(want_l2), rel=1e-9)
    assert res.rows[res.rows["model"] == "input"]["mmd_l2"].isna().all()  # no MMD of partial inputs
    assert res.summary["mmd_references"] == "three test references"


def test_vpcnet_is_paired_with_pcn_crop_by_crop():
    """summarize_shape pairs VPC-Net with PCN on the same crops: the mean difference is the hand-computed
    mean of the per-crop differences, over the crops both scored; the markdown table shows it."""
    import numpy as np
    import pandas as pd

    from harness.protocols.shape import ShapeConfig, shape_columns
    from harness.reports.shape_report import _paired_table, summarize_shape

    cfg = ShapeConfig()
    cols = shape_columns(cfg.taus)
    rng = np.random.default_rng(0)
    rows = []
    for track in range(4):
        for frame in range(3):
            for model, shift in (("input", -0.5), ("vpcnet", 0.1), ("pcn", 0.0), ("template", -0.1)):
                r = {c: np.nan for c in cols}
                r.update(seq="s", frame=frame, track_id=track, model=model, num_points=100, range=10.0, n_hidden=50,
                         note="")
                for c in [c for c in cols if c.startswith("hidden_")]:
                    r[c] = 0.5 + shift + 0.01 * track + rng.normal(0, 0.01)
                rows.append(r)
    df = pd.DataFrame(rows, columns=cols)
    s = summarize_shape(df, cfg, ["input", "vpcnet", "pcn", "template"])
    col = f"hidden_recall_{cfg.taus[0]:g}"
    got = s["paired"]["vs pcn"]["vpcnet"][col]["difference_mean"]["estimate"]
    want = (df[df.model == "vpcnet"][col].to_numpy() - df[df.model == "pcn"][col].to_numpy()).mean()
    assert got == pytest.approx(want, rel=1e-12) and got == pytest.approx(0.1, abs=0.02)
    assert set(s["paired"]["vs pcn"]) == {"vpcnet"}
    t = _paired_table(s, col)
    assert ((t["model"] == "vpcnet") & (t["against"] == "pcn")).sum() == 1


def test_own_weights_are_paired_with_the_shipped_network(world, tmp_path):
    """A copy of the shipped PCN given as pcn@COPY completes every crop as PCN does: its paired difference
    against the shipped pcn is exactly zero on every hidden-surface score, and it is scored like any model."""
    import shutil

    from vpcnet.weights import shipped_path

    copy = tmp_path / "copy.pt"
    shutil.copy(shipped_path("pcn", "cpu"), copy)
    out = tmp_path / "own"
    assert main(["shape", "--seq", SEQ, "--kitti-root", str(world["root"]), "--model", f"pcn,pcn@{copy},template",
                 "--no-mmd", "--no-figures", "--quiet", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    res = summary["paired"]["vs pcn"][f"pcn@{copy}"]
    assert "hidden_recall_0.05" in res
    assert all(v["difference_mean"]["estimate"] == 0.0 for v in res.values())
    mine, shipped = summary["models"][f"pcn@{copy}"], summary["models"]["pcn"]
    assert mine["hidden_scored"] == shipped["hidden_scored"] > 0
    assert mine["hidden_recall_0.05"]["mean"] == shipped["hidden_recall_0.05"]["mean"]
