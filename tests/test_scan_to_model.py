"""Scan-to-model registration (harness/protocols/scan_to_model.py) against independent analytic truth.

The model is a convex, front-back asymmetric car-like solid (a hull of 12 vertices: long bonnet, short
boot), so its visible part from a viewpoint is exactly the set of faces whose outward normal faces it
(back-face culling, no self-occlusion). The partial is the sensor-facing part of one sampling of the
solid at pose a; the target model is an independent sampling of the whole solid at pose b; the truth is
the motion pose_a -> pose_b, computed from the poses, not by any code under test.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from harness.metrics.rotations import rotation_error_deg, translation_error
from harness.protocols.icp import IcpResult, register_icp
from harness.protocols.scan_to_model import (
    NAIVE_PARAMS,
    ScanToModelParams,
    invert,
    register_pair_scan_to_model,
    register_scan_to_model,
    visible_part,
)

# Car-like convex solid in its own frame (x forward, bottom at z = 0): a 4.4 x 1.8 m footprint, bonnet
# at 0.9 m in front, roof 1.45 m high between x = -1.3 and 0.5, boot at 1.0 m at the back.
_X = [(-2.2, 0.0), (-2.2, 0.95), (-1.7, 1.0), (-1.3, 1.45), (0.5, 1.45), (1.4, 0.95), (2.2, 0.85), (2.2, 0.0)]
_VERTS = np.array([(x, y * s, z) for x, z in _X for y, s in ((0.9, 1), (0.9, -1))])


def _solid():
    hull = ConvexHull(_VERTS)
    tris = _VERTS[hull.simplices]
    normals = hull.equations[:, :3]  # outward unit normals
    return tris, normals


def _sample(n: int, seed: int):
    """n points uniformly on the solid's surface (own frame) and their outward normals."""
    tris, normals = _solid()
    area = 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
    rng = np.random.default_rng(seed)
    f = rng.choice(len(tris), n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tris[f]
    pts = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    return pts, normals[f]


def _yaw(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _place(pts, normals, pose):
    x, y, z, yaw = pose
    R = _yaw(yaw)
    return pts @ R.T + np.array([x, y, z]), normals @ R.T


# Pose a in frame a, pose b in frame b (sensor at the origin of each): the car 12 m ahead-left, turning.
POSE_A = (11.0, 4.0, -1.7, np.radians(35.0))
POSE_B = (11.8, 4.7, -1.7, np.radians(37.5))


def _truth():
    Ra, Rb = _yaw(POSE_A[3]), _yaw(POSE_B[3])
    R = Rb @ Ra.T
    return R, np.array(POSE_B[:3]) - R @ np.array(POSE_A[:3])


def _partial(n: int = 6000, seed: int = 1, pose=POSE_A):
    """The sensor-facing part (outward normal towards the origin) of a sampling at ``pose``."""
    p, nrm = _place(*_sample(n, seed), pose)
    return p[np.einsum("ij,ij->i", nrm, -p) > 0]


def _model(n: int = 1024, seed: int = 2, pose=POSE_B):
    return _place(*_sample(n, seed), pose)[0]


def _errors(est: IcpResult):
    R, t = _truth()
    return rotation_error_deg(est.R, R), translation_error(est.t, t)


def test_the_partial_and_model_centroids_differ_by_construction():
    # The premise: a sensor-facing part's centroid is far from the whole solid's centroid.
    part, model = _partial(), _model(pose=POSE_A)
    assert np.linalg.norm(part.mean(axis=0) - model.mean(axis=0)) > 0.4


def test_recovers_the_motion_where_naive_centring_does_not():
    part, model = _partial(), _model()
    rot, trans = _errors(register_scan_to_model(part, model))
    assert rot < 0.3 and trans < 0.05, (rot, trans)
    naive_rot, naive_trans = _errors(register_scan_to_model(part, model, NAIVE_PARAMS))
    assert naive_trans > 0.3, (naive_rot, naive_trans)
    # NAIVE_PARAMS is the harness's centred point-to-point ICP.
    ref = register_icp(part, model)
    assert np.allclose(ref.R, register_scan_to_model(part, model, NAIVE_PARAMS).R, atol=1e-9)


def test_full_rigid_open3d_path_also_recovers_the_motion():
    part, model = _partial(), _model()
    rot, trans = _errors(register_scan_to_model(part, model, ScanToModelParams(dof="6")))
    assert rot < 1.0 and trans < 0.1, (rot, trans)


def test_yaw_hypotheses_recover_a_larger_rotation():
    # frame b rotated by 8 deg about the sensor (an ego turn): one start yaw alone may not reach it.
    Rz = _yaw(np.radians(8.0))
    part, model = _partial(), _model() @ Rz.T
    est = register_scan_to_model(part, model, ScanToModelParams(yaw_hypotheses_deg=(-10, -5, 0, 5, 10)))
    R, t = _truth()
    assert rotation_error_deg(est.R, Rz @ R) < 0.3
    assert translation_error(est.t, Rz @ t) < 0.05


def test_visible_part_of_a_sphere_matches_the_analytic_cap():
    # Fibonacci sphere, radius r, centre at distance D from the viewpoint (the origin). A point with
    # outward normal n is visible iff n . (V - p) > 0, i.e. cos(angle(n, V - c)) > r / D.
    n, r, D = 4000, 1.0, 8.0
    k = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * k / n)
    theta = np.pi * (1 + 5 ** 0.5) * k
    nrm = np.column_stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)])
    c = np.array([D / np.sqrt(2), D / np.sqrt(2), 0.0])
    pts = c + r * nrm
    cosang = nrm @ (-c / D)
    truth = cosang > r / D
    got = np.zeros(n, bool)
    got[visible_part(pts, (0.0, 0.0, 0.0), 100.0)] = True
    band = np.abs(cosang - r / D) < 0.05  # points at the rim: either answer is fine
    agree = (got == truth)[~band].mean()
    assert agree > 0.99, agree
    assert not got[cosang < 0].any()  # nothing of the far hemisphere


def test_visible_part_of_the_solid_matches_back_face_culling():
    pts, nrm = _place(*_sample(3000, 5), POSE_B)
    facing = np.einsum("ij,ij->i", nrm, -pts) / np.linalg.norm(pts, axis=1)
    got = np.zeros(len(pts), bool)
    got[visible_part(pts)] = True
    clear = np.abs(facing) > 0.05  # away from faces seen edge-on
    assert (got == (facing > 0))[clear].mean() > 0.97


def test_visible_part_of_a_degenerate_set_is_everything():
    assert visible_part(np.zeros((3, 3))).tolist() == [0, 1, 2]
    flat = np.column_stack([np.arange(10.0), np.arange(10.0) % 3, np.zeros(10)])
    assert len(visible_part(flat)) == 10


@pytest.mark.parametrize("params", [ScanToModelParams(), ScanToModelParams(dof="6"),
                                    ScanToModelParams(yaw_hypotheses_deg=(-5, 0, 5), criterion="cost")])
def test_deterministic(params):
    part, model = _partial(1500), _model()
    a, b = register_scan_to_model(part, model, params), register_scan_to_model(part, model, params)
    assert np.array_equal(a.R, b.R) and np.array_equal(a.t, b.t)
    assert a.fitness == b.fitness and a.inlier_rmse == b.inlier_rmse


def test_pair_worker_both_directions():
    R, t = _truth()
    pa, pb = _partial(pose=POSE_A), _partial(seed=3, pose=POSE_B)
    ca, cb = _model(seed=4, pose=POSE_A), _model(seed=5, pose=POSE_B)
    row = register_pair_scan_to_model(pa, pb, ca, cb, R, t)
    for d in ("ab", "ba"):
        assert row[f"rot_err_s2m_{d}"] < 0.3 and row[f"trans_err_s2m_{d}"] < 0.05, row
        assert row[f"fitness_s2m_{d}"] > 0.15  # 1024 model points are ~0.17 m apart: few within 0.05 m
        assert len(row[f"est_s2m_{d}"]) == 12
        assert row[f"rot_err_paper_form_s2m_{d}"] == pytest.approx(2 * row[f"rot_err_s2m_{d}"], abs=1e-6)
    assert row["note"] == ""


def test_invert_is_the_inverse():
    R, t = _yaw(0.3) @ np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]), np.array([1.0, -2.0, 0.5])
    Ri, ti = invert(R, t)
    p = np.array([0.3, 4.0, -1.0])
    assert np.allclose(Ri @ (R @ p + t) + ti, p)


def test_few_points_estimate_translation_only():
    part, model = _partial()[:20], _model()
    est = register_scan_to_model(part, model, ScanToModelParams(min_points_rotation=50))
    assert np.array_equal(est.R, np.eye(3))


def test_rejects_bad_input():
    with pytest.raises(ValueError):
        register_scan_to_model(np.zeros((2, 3)), _model())
    with pytest.raises(ValueError):
        register_scan_to_model(_partial(), np.full((10, 3), np.nan))
    with pytest.raises(ValueError):
        ScanToModelParams(gates=())
    with pytest.raises(ValueError):
        ScanToModelParams(method="plane")
