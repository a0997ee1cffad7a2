"""The one yaw-constrained ICP (harness.geometry.yaw_icp) against motions whose answer is known exactly."""
from __future__ import annotations

import numpy as np
import pytest

from harness.completion.pose_refine import RefineParams, align_completion, move_about
from harness.geometry.yaw_icp import robust_weights, yaw_icp, yaw_rotation

from .conftest import box_car_points


def _cloud(seed: int, n: int = 600) -> np.ndarray:
    """A non-symmetric box-like cloud (4 x 1.8 x 1.5 m) with a lower bonnet, so that yaw and shifts are determined."""
    return box_car_points(seed, n)


def _motion(yaw_deg: float, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = yaw_rotation(yaw_deg)
    T[:3, 3] = t
    return T


@pytest.mark.parametrize("yaw_deg, t", [(4.0, (0.15, -0.1, 0.05)), (-7.0, (-0.2, 0.05, -0.03)), (0.0, (0.1, 0.1, 0.0))])
def test_recovers_a_known_yaw_motion_point_to_point_and_point_to_plane(yaw_deg, t):
    tgt = _cloud(0)
    truth = _motion(yaw_deg, t)
    # src = truth^-1 applied to the target, so the motion taking src onto tgt is truth itself
    src = (tgt[::2] - truth[:3, 3]) @ truth[:3, :3]
    est = yaw_icp(src, tgt, np.eye(4), gate=0.5, max_iter=100)
    np.testing.assert_allclose(est, truth, atol=1e-6)
    # the normals of the target's faces, exactly (the cloud lies on the box's faces)
    n = np.zeros_like(tgt)
    on_x = np.isclose(np.abs(tgt[:, 0]), 2.0)
    on_y = np.isclose(np.abs(tgt[:, 1]), 0.9) & ~on_x
    n[on_x, 0] = np.sign(tgt[on_x, 0])
    n[on_y, 1] = np.sign(tgt[on_y, 1])
    n[~on_x & ~on_y, 2] = 1.0
    est_pl = yaw_icp(src, tgt, np.eye(4), gate=0.5, max_iter=100, tgt_normals=n)
    np.testing.assert_allclose(est_pl[:3, :3], truth[:3, :3], atol=1e-4)


def test_never_tilts_and_holds_the_height_when_asked():
    tgt = _cloud(1)
    tilt = np.eye(4)
    c, s = np.cos(0.05), np.sin(0.05)
    tilt[:3, :3] = [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]  # a roll of 2.9 deg
    tilt[:3, 3] = (0.1, 0.0, 0.2)
    src = (tgt - tilt[:3, 3]) @ tilt[:3, :3]
    est = yaw_icp(src, tgt, np.eye(4), gate=0.5, max_iter=60)
    R = est[:3, :3]
    assert R[2, 2] == 1.0 and R[0, 2] == R[1, 2] == R[2, 0] == R[2, 1] == 0.0
    flat = yaw_icp(src, tgt, np.eye(4), gate=0.5, max_iter=60, z=False)
    assert flat[2, 3] == 0.0 and abs(est[2, 3] - 0.2) < 0.05  # the free solver finds the 0.2 m lift, z=False none
    only_t = yaw_icp(src, tgt, _motion(3.0, (0.0, 0.0, 0.0)), gate=0.5, max_iter=60, yaw=False)
    np.testing.assert_array_equal(only_t[:3, :3], yaw_rotation(3.0))


def test_many_starts_run_as_each_would_alone():
    tgt = _cloud(2)
    src = (tgt[::3] - (0.1, 0.2, 0.0)) @ yaw_rotation(8.0)
    starts = np.stack([_motion(d, (0.0, 0.0, 0.0)) for d in (-10.0, 0.0, 10.0, 180.0)])
    both = yaw_icp(src, tgt, starts, gate=0.3, max_iter=40, kernel="tukey", k=0.2)
    for k in range(len(starts)):
        np.testing.assert_array_equal(both[k], yaw_icp(src, tgt, starts[k], gate=0.3, max_iter=40, kernel="tukey",
                                                       k=0.2))


def test_robust_weights_hand_worked():
    r = np.array([0.0, 0.5, 1.0, 2.0])
    np.testing.assert_allclose(robust_weights(r, "tukey", 1.0), [1.0, 0.5625, 0.0, 0.0])
    np.testing.assert_allclose(robust_weights(r, "huber", 1.0), [1.0, 1.0, 1.0, 0.5])
    np.testing.assert_allclose(robust_weights(r, "none", 1.0), [1.0, 1.0, 1.0, 1.0])


def test_align_completion_undoes_a_known_motion_of_the_completion():
    """A completion moved by (theta, t) about a pivot: the alignment returns the inverse motion, from the start
    nearest it (the points are the completion's own points, so the answer is exact)."""
    body = _cloud(3)
    pivot = np.array([10.0, 3.0, -1.0])
    body = body + pivot
    points = body[::4]
    theta, t = np.radians(-6.0), np.array([0.12, -0.08, 0.0])
    # the completion made in a wrong box: the true points moved by the inverse of (theta, t)
    moved = move_about(body - t, pivot, -theta, np.zeros(3))
    res = align_completion(points, moved, pivot, RefineParams(flip=False))
    assert abs(res["theta"] - theta) < 1e-6
    np.testing.assert_allclose(res["t"], t, atol=1e-6)
    np.testing.assert_allclose(move_about(moved, pivot, res["theta"], res["t"]), body, atol=1e-5)
