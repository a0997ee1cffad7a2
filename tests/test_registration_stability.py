"""The transforms saved with every pair, the stability rerun and the numbers without flips (issue 33: "the
registration transforms saved with every pair", "a per-pair stability figure", "robust headline statistics").
"""
import json

import numpy as np
import pandas as pd
import pytest

from harness.cli import main
from harness.metrics.registration_robust import FLIP_DEG, stability_counts
from harness.metrics.rotations import rotation_error_deg, translation_error
from harness.metrics.stats import bootstrap_ci
from harness.protocols.pair_task import (
    STABILITY_COLUMNS,
    STABILITY_PERTURBATION_M,
    STABILITY_SETTINGS,
    UNSTABLE_DEG,
    perturbation,
    register_pair,
)
from harness.protocols.registration import (
    PAIR_COLUMNS,
    TRANSFORM_COLUMNS,
    read_pairs,
    summarize,
    transform_from_text,
    transform_text,
)
from harness.reports.report import statistics_section
from kitti_io.boxes import yaw_matrix
from kitti_io.errors import DataError

NAN = float("nan")
R_STEP = yaw_matrix(np.radians(2.0))
T_STEP = np.array([0.8, 0.1, 0.0])


def _box_surface(n: int, seed: int = 1) -> np.ndarray:
    """(n, 3) points on the faces of a 4 x 1.8 x 1.5 m box 12 m ahead: a car-sized, well-conditioned cloud."""
    rng = np.random.default_rng(seed)
    ext = np.array([4.0, 1.8, 1.5])
    pts = rng.uniform(-0.5, 0.5, (n, 3)) * ext
    axis = rng.integers(0, 3, n)
    pts[np.arange(n), axis] = rng.choice([-0.5, 0.5], n) * ext[axis]
    return pts + np.array([12.0, 4.0, -0.9])


# ------------------------------------------------------------------------------------------- the rerun


def test_the_perturbation_is_deterministic_and_of_the_stated_size():
    pts = _box_surface(500)
    d = perturbation(pts)
    assert d.shape == (500, 3) and d.dtype == np.float64
    assert np.array_equal(d, perturbation(pts))  # the same offsets every call, in every worker
    order = np.random.default_rng(4).permutation(500)
    assert np.array_equal(perturbation(pts[order]), d[order])  # each point's own offset, in any order
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), STABILITY_PERTURBATION_M, rtol=1e-12)
    assert STABILITY_PERTURBATION_M == 1e-6 and UNSTABLE_DEG == 1.0
    assert STABILITY_SETTINGS == {"perturbation_m": 1e-6, "threshold_deg": 1.0, "seed": 0}
    assert not np.array_equal(d, perturbation(pts, seed=1))
    # Directions spread over the sphere, not one shift of the whole cloud (which centred ICP would remove).
    assert np.abs((d / STABILITY_PERTURBATION_M).mean(axis=0)).max() < 0.1


def test_the_rerun_is_the_same_solver_on_the_source_moved_by_the_perturbation(monkeypatch):
    import harness.protocols.pair_task as pt

    calls = []
    real = pt.register_icp

    def spy(src, tgt, *args, **kwargs):
        calls.append((np.array(src, dtype=np.float64), np.array(tgt, dtype=np.float64), args, kwargs))
        return real(src, tgt, *args, **kwargs)

    monkeypatch.setattr(pt, "register_icp", spy)
    a = _box_surface(300)
    pa, pb = a[:200].astype(np.float32), (a[:200] @ R_STEP.T + T_STEP).astype(np.float32)
    ca, cb = a, a @ R_STEP.T + T_STEP
    register_pair(pa, pb, ca, cb, R_STEP, T_STEP, 0.05, 100)
    assert len(calls) == 4  # partial, complete, then both again perturbed
    (s0, t0, a0, k0), (s1, t1, a1, k1), (s2, t2, a2, k2), (s3, t3, a3, k3) = calls
    np.testing.assert_array_equal(s2, pa.astype(np.float64) + perturbation(pa))
    np.testing.assert_array_equal(s3, ca + perturbation(ca))
    np.testing.assert_array_equal(t2, t0)  # the target is not moved
    np.testing.assert_array_equal(t3, t1)
    assert (a2, k2) == (a0, k0) and (a3, k3) == (a1, k1)  # the same solver settings


@pytest.mark.parametrize("protocol,icp", [("completed", "open3d"), ("completed", "small_gicp"),
                                          ("two-stage", "open3d"), ("scan-to-model", "open3d")])
def test_a_well_conditioned_toy_pair_is_stable(protocol, icp):
    pytest.importorskip("small_gicp") if icp == "small_gicp" else None
    a = _box_surface(800)
    b = a @ R_STEP.T + T_STEP
    row = register_pair(a.astype(np.float32), b.astype(np.float32), a, b, R_STEP, T_STEP, protocol=protocol, icp=icp)
    for inp in ("partial", "complete"):
        assert row[f"unstable_{inp}"] == 0
        assert row[f"rot_err_{inp}_perturbed"] == pytest.approx(row[f"rot_err_{inp}"], abs=1e-3)
        assert row[f"rot_err_{inp}"] < 0.01


def test_without_the_rerun_the_row_has_no_stability_keys():
    a = _box_surface(300)
    b = a @ R_STEP.T + T_STEP
    row = register_pair(a, b, a, b, R_STEP, T_STEP, stability=False)
    assert not set(STABILITY_COLUMNS) & set(row)
    assert row["rot_err_partial"] < 0.01


# ------------------------------------------------------------------------------------------- transforms


def test_a_transform_cell_reads_back_exactly():
    R = yaw_matrix(0.3) @ np.array([[1.0, 0, 0], [0, np.cos(0.1), -np.sin(0.1)], [0, np.sin(0.1), np.cos(0.1)]])
    t = np.array([1 / 3, -2e-17, 12.345678901234567])
    text = transform_text(R, t)
    assert len(text.split(" ")) == 16 and text.endswith(" 0.0 0.0 0.0 1.0")
    T = transform_from_text(text)
    assert T.shape == (4, 4) and np.array_equal(T[:3, :3], R) and np.array_equal(T[:3, 3], t)
    for bad in ("", "1 2 3", float("nan"), None):
        with pytest.raises(ValueError, match="16 numbers"):
            transform_from_text(bad)


@pytest.fixture(scope="module")
def sample_run(kitti_sample, tmp_path_factory):
    """A default template run on frames 131-134 of the real sample (track 10 has too few points in 133-134)."""
    out = tmp_path_factory.mktemp("stab") / "r"
    assert main(["registration", "--seq", "tracking_0000", "--kitti-root", str(kitti_sample), "--frames", "131-134",
                 "--model", "template", "--out", str(out), "--no-figures", "--quiet"]) == 0
    return out


def test_the_saved_transforms_recompute_the_errors(sample_run):
    pairs = pd.read_csv(sample_run / "pairs.csv")
    assert list(pairs.columns[-3:]) == TRANSFORM_COLUMNS
    reg = pairs[pairs["rot_err_partial"].notna()]
    skipped = pairs[pairs["rot_err_partial"].isna()]
    assert len(reg) >= 10 and len(skipped) >= 1
    assert skipped[TRANSFORM_COLUMNS + STABILITY_COLUMNS].isna().all().all()  # not registered: empty cells
    for r in reg.itertuples():
        T_gt, T_p, T_c = (transform_from_text(getattr(r, c)) for c in TRANSFORM_COLUMNS)
        for T in (T_gt, T_p, T_c):
            assert np.array_equal(T[3], [0.0, 0.0, 0.0, 1.0])
            assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
        assert r.rot_err_partial == pytest.approx(rotation_error_deg(T_p[:3, :3], T_gt[:3, :3]), abs=1e-9)
        assert r.rot_err_complete == pytest.approx(rotation_error_deg(T_c[:3, :3], T_gt[:3, :3]), abs=1e-9)
        assert r.trans_err_partial == pytest.approx(translation_error(T_p[:3, 3], T_gt[:3, 3]), abs=1e-9)
        assert r.trans_err_complete == pytest.approx(translation_error(T_c[:3, 3], T_gt[:3, 3]), abs=1e-9)
    # The logged estimates are the same numbers (the pairs.csv cells are written from them).
    log = {(r["track_id"], r["frame_a"], r["frame_b"]): r
           for r in map(json.loads, (sample_run / ".progress.jsonl").read_text().splitlines())}
    for r in reg.itertuples():
        est = np.asarray(log[(r.track_id, r.frame_a, r.frame_b)]["est_partial"])
        T = transform_from_text(r.T_partial)
        assert np.array_equal(T[:3, :3].ravel(), est[:9]) and np.array_equal(T[:3, 3], est[9:])


def test_the_stability_figures_are_counted_in_the_summary(sample_run):
    pairs = pd.read_csv(sample_run / "pairs.csv")
    reg = pairs[pairs["rot_err_partial"].notna()]
    s = json.loads((sample_run / "summary.json").read_text())
    st = s["statistics"]["stability"]
    for inp in ("partial", "complete"):
        assert set(reg[f"unstable_{inp}"].unique()) <= {0, 1}
        assert st["unstable"][inp] == int((reg[f"unstable_{inp}"] == 1).sum())
        diff = (reg[f"rot_err_{inp}"] - reg[f"rot_err_{inp}_perturbed"]).abs()
        assert ((diff > UNSTABLE_DEG).astype(int) == reg[f"unstable_{inp}"]).all()
    assert (st["pairs"], st["not_measured"]) == (len(reg), 0)
    assert (st["perturbation_m"], st["threshold_deg"]) == (1e-6, 1.0)
    manifest = json.loads((sample_run / "registration.json").read_text())
    assert manifest["stability"] == STABILITY_SETTINGS
    md = (sample_run / "summary.md").read_text()
    assert (f"Stability: with every frame_a point moved by 1e-06 m (seeded directions), {st['unstable']['partial']} "
            f"of {len(reg)} pairs change their partial rotation error by more than 1 deg") in md
    nf = s["statistics"]["without_flips"]
    assert nf["dropped"]["partial"] == int((reg["rot_err_partial"] > FLIP_DEG).sum())
    assert "Partial, without flips (" in md
    # read_pairs keeps the stability columns, so a pooled multi-sequence summary counts them too.
    assert list(read_pairs(sample_run / "pairs.csv").columns) == PAIR_COLUMNS + STABILITY_COLUMNS


def test_no_stability_leaves_the_cells_empty_and_an_older_folder_is_refused_by_a_default_run(kitti_sample, tmp_path):
    out = tmp_path / "n"
    base = ["registration", "--seq", "tracking_0000", "--kitti-root", str(kitti_sample), "--frames", "131-133",
            "--model", "template", "--out", str(out), "--no-figures", "--quiet"]
    assert main([*base, "--no-stability"]) == 0
    pairs = pd.read_csv(out / "pairs.csv")
    reg = pairs[pairs["rot_err_partial"].notna()]
    assert len(reg) and reg[STABILITY_COLUMNS].isna().all().all() and reg["T_partial"].notna().all()
    assert json.loads((out / "registration.json").read_text())["stability"] is False
    s = json.loads((out / "summary.json").read_text())["statistics"]["stability"]
    assert (s["pairs"], s["not_measured"], s["unstable"]) == (0, len(reg), {"partial": 0, "complete": 0})
    assert "Stability: not measured (--no-stability)" in (out / "summary.md").read_text()
    # A folder from before the stability rerun (no such setting) ran without it: --no-stability continues it,
    # the default run (which measures it) is refused naming the setting.
    man = json.loads((out / "registration.json").read_text())
    man.pop("stability")
    (out / "registration.json").write_text(json.dumps(man))
    from harness.protocols.registration import RegistrationConfig, run_registration
    from harness.runs.run_context import RunContext
    from kitti_io.sequences import open_sequence

    drive = open_sequence("tracking_0000", kitti_sample)
    with pytest.raises(DataError, match=r"other settings \(stability\)"):
        run_registration(drive, RunContext(out, progress=False, figures=False), RegistrationConfig(model="template"),
                         frames=list(range(131, 134)))
    again = run_registration(drive, RunContext(out, progress=False, figures=False),
                             RegistrationConfig(model="template", stability=False), frames=list(range(131, 134)))
    assert again.timings["pairs_registered_now"] == 0
    assert json.loads((out / "registration.json").read_text())["stability"] is False


# ------------------------------------------------------------------------------------------- by hand

# (track, rot_p, trans_p, rot_c, trans_c, unstable_p, unstable_c); None: not registered; NaN flags: not measured.
ROWS = [(1, 1.0, 0.2, 0.5, 0.1, 0, 0), (1, 179.0, 3.5, 0.4, 0.1, 1, 0), (2, 2.0, 0.3, 120.0, 2.0, 0, 1),
        (2, 0.5, 0.1, 0.3, 0.05, 0, 0), (3, 91.0, 1.5, 95.0, 1.8, 1, 1), (3, 1.5, 0.2, 0.6, 0.1, 0, 0),
        (4, 0.8, 0.1, 0.2, 0.04, NAN, NAN), (4, None, None, None, None, None, None)]


def _table(rows=ROWS) -> pd.DataFrame:
    out = []
    for i, (tid, rp, tp, rc, tc, up, uc) in enumerate(rows):
        r = {c: NAN for c in PAIR_COLUMNS + STABILITY_COLUMNS}
        r.update(track_id=tid, frame_a=i, frame_b=i + 1, n_points_a=50, n_points_b=50, note="")
        if rp is None:
            r["note"] = "not registered: fewer than 3 points in a crop (frame 8 has 1)"
        else:
            r.update(rot_err_partial=rp, trans_err_partial=tp, rot_err_complete=rc, trans_err_complete=tc,
                     rot_err_paper_form_partial=2 * rp, rot_err_paper_form_complete=2 * rc,
                     fitness_partial=0.5, fitness_complete=0.5, unstable_partial=up, unstable_complete=uc,
                     rot_err_partial_perturbed=rp + (90.0 if up == 1 else 0.0) if up == up else NAN,
                     rot_err_complete_perturbed=rc + (90.0 if uc == 1 else 0.0) if uc == uc else NAN)
        out.append(r)
    return pd.DataFrame(out, columns=PAIR_COLUMNS + STABILITY_COLUMNS)


def test_without_flips_and_the_stability_counts_by_hand():
    pairs = _table()
    s = summarize(pairs)
    st = s["statistics"]
    nf = st["without_flips"]
    reg = pairs[pairs["rot_err_partial"].notna()]
    g = reg["track_id"].to_numpy(dtype=object)
    assert nf["threshold_deg"] == 90.0
    assert nf["dropped"] == {"partial": 2, "complete": 2} and nf["pairs"] == {"partial": 5, "complete": 5}
    for inp in ("partial", "complete"):
        keep = (reg[f"rot_err_{inp}"] <= 90.0).to_numpy()
        assert nf["tracks"][inp] == len(set(g[keep]))
        for m in ("rot_err", "trans_err"):
            v = reg[f"{m}_{inp}"].to_numpy(dtype=float)[keep]
            assert nf["errors"][inp][m]["mean"] == bootstrap_ci(v, g[keep], "mean", st["n_boot"], st["level"]).to_dict()
            assert nf["errors"][inp][m]["mean"]["estimate"] == pytest.approx(v.mean())
            assert nf["errors"][inp][m]["median"]["estimate"] == pytest.approx(np.median(v))
    # The headline means are unchanged: every registered pair, the flips included.
    assert st["errors"]["partial"]["rot_err"]["mean"]["estimate"] == pytest.approx(reg["rot_err_partial"].mean())
    stab = st["stability"]
    assert stab["unstable"] == {"partial": 2, "complete": 2} and stab["unstable_either"] == 3
    assert (stab["pairs"], stab["not_measured"]) == (6, 1)
    assert stab["max_change_deg"] == {"partial": 90.0, "complete": 90.0}
    assert stability_counts(reg.drop(columns=STABILITY_COLUMNS)) is None  # a table from before the rerun
    assert summarize(pairs.drop(columns=STABILITY_COLUMNS))["statistics"]["stability"] is None


def test_the_summary_rows_without_flips_come_after_the_existing_ones():
    pairs = _table()
    s = summarize(pairs)
    md = "\n".join(statistics_section(s))
    errors = next(b for b in md.split("\n\n") if b.startswith("| Inputs | pairs | tracks |"))
    rows = [line.split(" | ")[0].lstrip("| ") for line in errors.splitlines()[2:]]
    assert rows == ["Partial", "Complete", "Partial, with correspondences", "Complete, with correspondences",
                    "Partial, fitness >= 0.2", "Complete, fitness >= 0.2",
                    "Partial, without flips (2 pairs > 90 deg dropped)",
                    "Complete, without flips (2 pairs > 90 deg dropped)"]
    assert "Stability: with every frame_a point moved by 1e-06 m (seeded directions), 2 of 6 pairs change their " \
           "partial rotation error by more than 1 deg and 2 their complete one" in md
    assert "1 registered pairs were not measured" in md
    # Without the stability columns (an older table) there is no stability sentence and nothing breaks.
    md_old = "\n".join(statistics_section(summarize(pairs.drop(columns=STABILITY_COLUMNS))))
    assert "Stability:" not in md_old and "without flips" in md_old
