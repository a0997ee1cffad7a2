"""ICP back-ends (Open3D, small_gicp) and methods (point-to-point, point-to-plane), and the 'first' pairing.

Truth is put into the data: an analytic, non-symmetric closed surface (a triaxial ellipsoid with one
bump, Fibonacci-sampled, metres, sensor frame) moved by a known rigid motion; hand-built crop tables;
and a tiny KITTI tracking sequence whose car moves rigidly by a known step per frame.
"""
import json

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from harness.cli import main
from harness.metrics.rotations import rotation_error_deg, translation_error
from harness.protocols.icp import NORMAL_NEIGHBORS, fitness_rmse, register_icp
from harness.protocols.registration import PROGRESS, RegistrationConfig, run_registration
from harness.runs.run_context import RunContext
from kitti_io.boxes import Box, yaw_matrix
from kitti_io.crops import make_pairs
from kitti_io.errors import DataError
from kitti_io.sequences import open_sequence

from .conftest import VELO_TO_CAM_ROT, write_tracking_calib

AXIS = np.array([0.2, -0.3, 1.0]) / np.linalg.norm([0.2, -0.3, 1.0])
R_TRUE = Rotation.from_rotvec(np.radians(1.0) * AXIS).as_matrix()
T_TRUE = np.array([0.8, 0.1, 0.05])
COMBOS = [(b, m) for b in ("open3d", "small_gicp") for m in ("point_to_point", "point_to_plane")]


def blob(n: int) -> np.ndarray:
    """(n, 3) points on a 4 x 1.8 x 1.4 m ellipsoid with one bump (no symmetry), centred at (12, 4, -1)."""
    i = np.arange(n) + 0.5
    phi, th = np.arccos(1 - 2 * i / n), np.pi * (1 + 5 ** 0.5) * i
    u = np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], axis=1)
    bump = 1 + 0.25 * np.exp(-np.sum((u - np.array([0.6, 0.48, 0.64])) ** 2, axis=1) / 0.08)
    return u * np.array([2.0, 0.9, 0.7]) * bump[:, None] + np.array([12.0, 4.0, -1.0])


def brute_fitness(src, tgt, R, t, max_dist):
    """Open3D's fitness / inlier RMSE from the full distance matrix."""
    d = np.linalg.norm((src @ R.T + t)[:, None, :] - tgt[None, :, :], axis=2).min(axis=1)
    inl = d[d < max_dist]
    return len(inl) / len(src), float(np.sqrt(np.mean(inl ** 2))) if len(inl) else 0.0


# ------------------------------------------------------------------------------------ register_icp


@pytest.mark.parametrize("backend,method", COMBOS)
def test_every_backend_and_method_recovers_a_known_motion(backend, method):
    src = blob(3000)
    assert rotation_error_deg(np.eye(3), R_TRUE) == pytest.approx(1.0)  # the identity start is 1 deg off
    est = register_icp(src, src @ R_TRUE.T + T_TRUE, 0.05, 100, backend=backend, method=method)
    assert rotation_error_deg(est.R, R_TRUE) < 1e-6 and translation_error(est.t, T_TRUE) < 1e-6
    assert est.fitness == 1.0 and est.inlier_rmse < 1e-6
    # An independent sampling of the same surface: no exact partners, the motion still within 0.01 deg / 5 mm.
    est = register_icp(src, blob(3007) @ R_TRUE.T + T_TRUE, 0.05, 100, backend=backend, method=method)
    assert rotation_error_deg(est.R, R_TRUE) < 0.01 and translation_error(est.t, T_TRUE) < 0.005
    assert est.fitness > 0.99


@pytest.mark.parametrize("backend,method", COMBOS)
def test_fitness_and_rmse_are_open3d_s_definition_for_every_backend(backend, method):
    rng = np.random.default_rng(3)
    src = blob(1500)
    tgt = src @ R_TRUE.T + T_TRUE + rng.normal(0, 0.03, src.shape)  # noise of the order of max_dist
    est = register_icp(src, tgt, 0.05, 100, backend=backend, method=method)
    fit, rmse = brute_fitness(src, tgt, est.R, est.t, 0.05)
    assert 0.3 < fit < 0.9  # the count is not trivially all or none
    assert est.fitness == pytest.approx(fit, abs=1e-12)
    assert est.inlier_rmse == pytest.approx(rmse, rel=1e-9)


def test_fitness_rmse_on_a_hand_made_case():
    src = np.zeros((4, 3))
    tgt = np.array([[0.01, 0, 0], [0, 0.02, 0], [0, 0, 0.1], [0.03, 0, 0]])
    # every source point sits at the origin: its nearest target point is 0.01 m away
    assert fitness_rmse(src, tgt, np.eye(3), np.zeros(3), 0.05) == pytest.approx((1.0, 0.01))
    src = np.array([[0, 0, 0], [0, 10, 0], [0, 0, 10], [10, 0, 0]], float)
    tgt = np.array([[0.01, 0, 0], [0, 10.02, 0], [0, 0, 10.1], [10.03, 0, 0]])
    f, r = fitness_rmse(src, tgt, np.eye(3), np.zeros(3), 0.05)
    assert f == 0.75 and r == pytest.approx(np.sqrt((0.01 ** 2 + 0.02 ** 2 + 0.03 ** 2) / 3))
    assert fitness_rmse(src, tgt + 5.0, np.eye(3), np.zeros(3), 0.05) == (0.0, 0.0)


def test_default_is_the_published_open3d_protocol_bit_for_bit():
    import open3d as o3d
    from open3d.pipelines import registration as reg

    src, tgt = blob(1200), blob(1211) @ R_TRUE.T + T_TRUE
    mu_s, mu_t = src.mean(axis=0), tgt.mean(axis=0)
    threads = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)
    try:
        ref = reg.registration_icp(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src - mu_s)),
                                   o3d.geometry.PointCloud(o3d.utility.Vector3dVector(tgt - mu_t)), 0.05, np.eye(4),
                                   reg.TransformationEstimationPointToPoint(False),
                                   reg.ICPConvergenceCriteria(max_iteration=100))
    finally:
        o3d.utility.set_max_threads(threads)
    T = np.asarray(ref.transformation)
    R = T[:3, :3].copy()  # contiguous, as register_icp holds it (a strided view can round differently in R @ mu)
    for est in (register_icp(src, tgt, 0.05, 100), register_icp(src, tgt),
                register_icp(src, tgt, 0.05, 100, backend="open3d", method="point_to_point")):
        assert np.array_equal(est.R, R) and np.array_equal(est.t, T[:3, 3] + mu_t - R @ mu_s)
        assert est.fitness == ref.fitness and est.inlier_rmse == ref.inlier_rmse


@pytest.mark.parametrize("backend,method", COMBOS)
def test_results_are_deterministic(backend, method):
    src, tgt = blob(800), blob(811) @ R_TRUE.T + T_TRUE
    a = register_icp(src, tgt, 0.05, 100, backend, method)
    b = register_icp(src, tgt, 0.05, 100, backend, method)
    assert np.array_equal(a.R, b.R) and np.array_equal(a.t, b.t)
    assert a.fitness == b.fitness and a.inlier_rmse == b.inlier_rmse


def test_point_to_plane_uses_the_stated_neighbourhood_and_bad_names_raise():
    assert NORMAL_NEIGHBORS == 20
    with pytest.raises(ValueError, match="back-end 'foo'"):
        register_icp(blob(10), blob(10), backend="foo")
    with pytest.raises(ValueError, match="method 'plane'"):
        register_icp(blob(10), blob(10), method="plane")


@pytest.mark.parametrize("backend,method", COMBOS)
def test_tiny_and_disjoint_clouds_stay_finite(backend, method, capfd):
    src = blob(400)[:4]
    est = register_icp(src, src @ R_TRUE.T + T_TRUE, 0.05, 100, backend, method)
    assert np.isfinite(est.R).all() and np.isfinite(est.t).all()
    far = register_icp(blob(300), blob(300) * 3.0, 0.05, 100, backend, method)
    assert (far.fitness, far.inlier_rmse) == (0.0, 0.0)
    assert "too small" not in capfd.readouterr().err  # small_gicp's per-call warning is silenced


# -------------------------------------------------------------------------------------- make_pairs


def test_make_pairs_first_against_a_hand_built_table():
    crops = pd.DataFrame({"track_id": [1, 1, 1, 1, 2, 5, 5, 1, 9], "frame": [4, 3, 7, 5, 0, 6, 2, 4, 8]})
    first = make_pairs(crops, mode="first")
    assert list(first.columns) == ["track_id", "frame_a", "frame_b"]
    # track 1 starts at frame 3 (frames 3, 4, 5, 7; 4 listed twice); track 2 and 9 have one crop each.
    assert first.values.tolist() == [[1, 3, 4], [1, 3, 5], [1, 3, 7], [5, 2, 6]]
    assert make_pairs(crops).values.tolist() == [[1, 3, 4], [1, 4, 5]]
    assert make_pairs(crops, 1, "adjacent").values.tolist() == make_pairs(crops, 1).values.tolist()
    with pytest.raises(ValueError, match="takes no interval"):
        make_pairs(crops, 2, mode="first")
    with pytest.raises(ValueError, match="unknown pairing mode"):
        make_pairs(crops, mode="last")


def test_registration_config_validates_the_new_settings():
    cfg = RegistrationConfig()
    assert (cfg.icp, cfg.icp_method, cfg.pairs) == ("open3d", "point_to_point", "adjacent")
    d = RegistrationConfig(icp="small_gicp", icp_method="point_to_plane", pairs="first").to_dict()
    assert (d["icp"], d["icp_method"], d["pairs"]) == ("small_gicp", "point_to_plane", "first")
    for bad in ({"icp": "foo"}, {"icp_method": "point-to-point"}, {"pairs": "last"}, {"pairs": "first", "interval": 2}):
        with pytest.raises(ValueError):
            RegistrationConfig(**bad)


# ------------------------------------------------------------------------- end to end, tiny sequence

SEQ = "tracking_0005"
STEP_YAW = np.radians(0.3)
STEP_R = yaw_matrix(STEP_YAW)
STEP_T = np.array([0.3, 0.05, 0.0])


def _label(frame: int, track: int, box: Box) -> str:
    ry = -box.yaw - np.pi / 2  # velodyne (x, y, z) -> camera (-y, -z, x); dimensions h w l
    return (f"{frame} {track} Car 0 0 0.0 100 100 200 200 {box.h:.9f} {box.w:.9f} {box.l:.9f} "
            f"{-box.y:.9f} {-box.z:.9f} {box.x:.9f} {ry:.12f}")


@pytest.fixture(scope="module")
def drive_root(tmp_path_factory):
    """Tracking 0005, frames 0-3. Car track 1: 600 points of the sensor-facing half of a procedural car,
    moved rigidly (points and box) by ``STEP_R``, ``STEP_T`` from each frame to the next, so the motion
    from frame 0 to frame k is ``STEP_R^k`` with ``t_k = STEP_R t_(k-1) + STEP_T``. Car track 2: 5 points
    in frame 0, none in frame 1."""
    from kitti_io.sim.sampling import sample_surface
    from kitti_io.sim.vehicles import make_vehicle

    root = tmp_path_factory.mktemp("icp_backends") / "kitti"
    tr = root / "tracking" / "training"
    write_tracking_calib(tr / "calib" / "0005.txt", np.eye(3), np.hstack([VELO_TO_CAM_ROT, np.zeros((3, 1))]))
    mesh = make_vehicle(1, "sedan")
    box = mesh.box(11.0, 3.0, -1.7, 0.3)
    pts = sample_surface(mesh.placed_vertices(11.0, 3.0, -1.7, 0.3), mesh.triangles, 3000, seed=4)
    local = (pts - box.center) @ box.rotation
    inside = np.all(np.abs(local) < np.array([box.l, box.w, box.h]) / 2 - 0.02, axis=1)
    facing = (pts[:, :2] - box.center[:2]) @ box.center[:2] < 0
    car = pts[inside & facing][:600]
    other = Box(-15.0, -6.0, -1.7, 4.0, 1.8, 1.5, 0.0)
    other_pts = other.center + np.array([[0.5, 0.2, 0.1], [-0.5, 0.3, -0.2], [1.0, -0.4, 0.3], [-1.2, 0.1, 0.0],
                                         [0.0, 0.0, 0.5]])
    clutter = np.array([[30.0, 0.0, 0.0], [5.0, -20.0, 1.0]])
    labels = []
    for f in range(4):
        scan = [clutter, car] + ([other_pts] if f == 0 else [])
        labels.append(_label(f, 1, box))
        if f < 2:
            labels.append(_label(f, 2, other))
        arr = np.hstack([np.vstack(scan), np.full((sum(len(s) for s in scan), 1), 0.3)]).astype(np.float32)
        p = tr / "velodyne" / "0005" / f"{f:06d}.bin"
        p.parent.mkdir(parents=True, exist_ok=True)
        arr.tofile(p)
        car = car @ STEP_R.T + STEP_T
        box = Box.from_center(STEP_R @ box.center + STEP_T, box.l, box.w, box.h, box.yaw + STEP_YAW)
    (tr / "label_02").mkdir(parents=True)
    (tr / "label_02" / "0005.txt").write_text("\n".join(labels) + "\n")
    return root


def _motion_from_frame_0(k: int):
    R, t = np.eye(3), np.zeros(3)
    for _ in range(k):
        R, t = STEP_R @ R, STEP_R @ t + STEP_T
    return R, t


@pytest.mark.parametrize("method", ["point-to-point", "point-to-plane"])
def test_cli_pairs_first_with_small_gicp(drive_root, tmp_path, capsys, method):
    out = tmp_path / "first"
    rc = main(["registration", "--seq", SEQ, "--kitti-root", str(drive_root), "--model", "template",
               "--pairs", "first", "--icp", "small_gicp", "--icp-method", method, "--out", str(out), "--quiet",
               "--no-figures"])
    assert rc == 0
    pairs = pd.read_csv(out / "pairs.csv")
    assert [tuple(r) for r in pairs[["track_id", "frame_a", "frame_b"]].to_numpy()] == \
        [(1, 0, 1), (1, 0, 2), (1, 0, 3), (2, 0, 1)]
    assert pairs.set_index(["track_id", "frame_b"]).loc[(2, 1), "note"].startswith("not registered")
    # The logged estimates against the motion put into the data (frame 0 -> frame k), both inputs.
    log = {(r["track_id"], r["frame_a"], r["frame_b"]): r
           for r in map(json.loads, (out / PROGRESS).read_text().splitlines())}
    assert sorted(log) == [(1, 0, 1), (1, 0, 2), (1, 0, 3)]
    for (_, _, k), rec in log.items():
        R_k, t_k = _motion_from_frame_0(k)
        for inp in ("partial", "complete"):
            est = np.asarray(rec[f"est_{inp}"])
            assert rotation_error_deg(est[:9].reshape(3, 3), R_k) < 0.01, (k, inp)
            assert translation_error(est[9:], t_k) < 0.002, (k, inp)
            assert rec[f"rot_err_{inp}"] == pytest.approx(rotation_error_deg(est[:9].reshape(3, 3), R_k), abs=1e-6)
    manifest = json.loads((out / "registration.json").read_text())
    assert (manifest["icp"], manifest["icp_method"], manifest["pairs"]) == \
        ("small_gicp", method.replace("-", "_"), "first")
    s = json.loads((out / "summary.json").read_text())
    assert s["pairing"]["mode"] == "first" and s["icp"]["backend"] == "small_gicp"
    assert s["icp"]["normal_neighbors"] == (20 if method == "point-to-plane" else None)
    md = (out / "summary.md").read_text()
    assert "the published script's pairing: every crop paired with the track's first crop, not the paper's " \
           "adjacent-frame protocol" in md
    assert f"centred {method} ICP (small_gicp" in md
    assert "4 pairs (3 registered, 1 not)" in capsys.readouterr().out


def test_default_run_is_adjacent_open3d_and_resumes_a_manifest_from_before_the_settings(drive_root, tmp_path):
    drive = open_sequence(SEQ, drive_root)
    out = tmp_path / "adj"
    res = run_registration(drive, RunContext(out, progress=False, figures=False), RegistrationConfig(model="template"))
    assert [tuple(r) for r in res.pairs[["track_id", "frame_a", "frame_b"]].to_numpy()] == \
        [(1, 0, 1), (1, 1, 2), (1, 2, 3), (2, 0, 1)]
    assert res.summary["pairing"]["mode"] == "adjacent" and res.summary["icp"]["backend"] == "open3d"
    md = (out / "summary.md").read_text()
    assert "centred point-to-point ICP (Open3D) from the identity" in md and "published script" not in md
    R1, t1 = _motion_from_frame_0(1)
    assert (res.pairs["rot_err_partial"].dropna() < 0.01).all() and rotation_error_deg(R1, np.eye(3)) > 0.29
    # A folder written before icp / icp_method / pairs existed: the same run continues it, nothing re-run.
    man = json.loads((out / "registration.json").read_text())
    for k in ("icp", "icp_method", "pairs"):
        man.pop(k)
    (out / "registration.json").write_text(json.dumps(man))
    again = run_registration(drive, RunContext(out, progress=False, figures=False),
                             RegistrationConfig(model="template"))
    assert again.timings["pairs_registered_now"] == 0
    assert json.loads((out / "registration.json").read_text())["icp"] == "open3d"
    # Other settings into that folder are refused.
    with pytest.raises(DataError, match="other settings"):
        run_registration(drive, RunContext(out, progress=False, figures=False),
                         RegistrationConfig(model="template", icp="small_gicp"))


@pytest.mark.parametrize("extra,message", [
    (["--icp", "foo"], "unknown --icp 'foo'"),
    (["--icp-method", "plane"], "unknown --icp-method 'plane'"),
    (["--pairs", "last"], "unknown --pairs 'last'"),
    (["--pairs", "first", "--interval", "2"], "--pairs first takes no --interval"),
])
def test_cli_rejects_bad_icp_and_pairs_with_exit_2(extra, message, drive_root, tmp_path, capsys):
    out = tmp_path / "bad"
    rc = main(["registration", "--seq", SEQ, "--kitti-root", str(drive_root), "--model", "template",
               "--out", str(out), "--quiet", *extra])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and message in err[0]
    assert not out.exists()


@pytest.mark.parametrize("method", ["point_to_point", "point_to_plane"])
def test_yaw_backend_recovers_a_yaw_motion_and_cannot_tilt(method):
    from kitti_io.boxes import yaw_matrix

    src = blob(3000)
    R = yaw_matrix(np.radians(2.0))
    t = np.array([0.8, 0.1, 0.02])
    est = register_icp(src, src @ R.T + t, 0.05, 100, backend="yaw", method=method)
    assert rotation_error_deg(est.R, R) < 1e-4 and translation_error(est.t, t) < 1e-4
    fit, rmse = brute_fitness(src, src @ R.T + t, est.R, est.t, 0.05)
    assert est.fitness == pytest.approx(fit) and est.fitness == 1.0
    # R_TRUE turns about a tilted axis: a yaw-only estimate keeps a rotation about the vertical axis only.
    est = register_icp(src, src @ R_TRUE.T + T_TRUE, 0.05, 100, backend="yaw", method=method)
    assert np.allclose(est.R[2], [0.0, 0.0, 1.0]) and np.allclose(est.R[:, 2], [0.0, 0.0, 1.0])


@pytest.mark.parametrize("method", ["point_to_point", "point_to_plane"])
def test_global_backend_recovers_a_12_degree_turn_that_traps_the_published_protocol(method):
    src = blob(2000)
    c = src.mean(axis=0)
    R = yaw_matrix(np.radians(12.0))
    t = np.array([0.4, -0.2, 0.0])
    tgt = (src - c) @ R.T + c + t
    est = register_icp(src, tgt, 0.05, 100, backend="global", method=method)
    assert rotation_error_deg(est.R, R) < 1e-4 and translation_error(est.t, c + t - R @ c) < 1e-4
    if method == "point_to_point":  # the published protocol (one 0.05 m gate from the identity) stays trapped
        published = register_icp(src, tgt, 0.05, 100, backend="open3d", method=method)
        assert rotation_error_deg(published.R, R) > 5.0


def test_two_stage_protocol_takes_the_fine_motion_from_the_partial_crops():
    from harness.protocols.pair_task import register_pair

    # Completions a and b each off their true pose by a different small turn (a box error), partials exact.
    full = blob(3000)
    c = full.mean(axis=0)
    R = yaw_matrix(np.radians(8.0))
    t = np.array([1.0, 0.3, 0.0])
    seen = full[full[:, 0] < c[0] + 0.5]  # the sensor-facing part both frames see
    pa, pb = seen, (seen - c) @ R.T + c + t
    ca = (full - c) @ yaw_matrix(np.radians(1.5)).T + c
    cb = (((full - c) @ yaw_matrix(np.radians(-1.0)).T + c) - c) @ R.T + c + t
    t_gt = c + t - R @ c
    row = register_pair(pa, pb, ca, cb, R, t_gt, 0.05, 100, icp="global", protocol="two-stage")
    # The coarse stage measures the difference of the two completions' errors (about 8 - 2.5 deg off the
    # truth's 8 deg: 2.5 deg); the fine stage on the exact partials removes it.
    assert row["rot_err_coarse"] == pytest.approx(2.5, abs=0.3)
    assert row["rot_err_complete"] < 1e-4 and row["trans_err_complete"] < 1e-4
    assert row["rot_err_partial"] < 1e-4  # the global solver on the partial crops alone finds it too here


def test_global_backend_drops_turns_beyond_the_bound_and_falls_back_to_the_centroid_shift():
    # Two copies of one cloud 60 deg apart (two completions whose boxes disagree about the axis): unbounded,
    # the global solver follows the fit to the 60-deg turn; bounded at 30 deg, every start that ends beyond
    # the bound is dropped, and with none left the estimate is the centroid shift without rotation.
    src = blob(1500)
    c = src.mean(axis=0)
    R = yaw_matrix(np.radians(60.0))
    tgt = (src - c) @ R.T + c + np.array([0.5, 0.0, 0.0])
    free = register_icp(src, tgt, 0.05, 100, backend="global", max_turn_deg=180.0)
    assert rotation_error_deg(free.R, R) < 1e-3
    bounded = register_icp(src, tgt, 0.05, 100, backend="global", max_turn_deg=30.0)
    np.testing.assert_allclose(bounded.R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(bounded.t, tgt.mean(axis=0) - src.mean(axis=0), atol=1e-9)
