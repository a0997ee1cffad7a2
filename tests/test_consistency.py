"""The consistency of completions across views (harness.protocols.consistency, scripts/consistency.py): cases
whose answer is known exactly."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from harness.geometry.yaw_icp import yaw_rotation
from harness.protocols.consistency import chamfer_l1, pair_consistency

from .conftest import box_car_points


def _car(seed: int = 0, n: int = 800) -> np.ndarray:
    """Points on a 4.2 x 1.8 x 1.5 m box with a lower front, at 12 m from the sensor."""
    return box_car_points(seed, n, half_length=2.1) + np.array([12.0, 3.0, -1.7])


def test_chamfer_hand_worked():
    a = np.array([[0.0, 0.0, 0.0]])
    b = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    assert chamfer_l1(a, b) == pytest.approx(0.5 * (1.0 + 1.5))


def test_one_shape_under_the_true_motion_has_no_bias():
    a = _car()
    R, t = yaw_rotation(4.0), np.array([1.5, -0.4, 0.02])
    b = a @ R.T + t
    c = pair_consistency(a, b, R, t)
    assert c["cd_truth"] < 1e-12 and c["bias_deg"] < 1e-6 and c["bias_m"] < 1e-6


def test_a_shape_turned_about_itself_pulls_the_solver_by_that_turn():
    """Cloud b is cloud a under the motion and then turned by 3 deg about its own centre: the ICP started at the
    truth turns by the 3 deg, and the CD under the truth is that of the turn."""
    a = _car(1)
    R, t = yaw_rotation(-2.0), np.array([0.8, 0.3, 0.0])
    moved = a @ R.T + t
    c0 = moved.mean(axis=0)
    b = (moved - c0) @ yaw_rotation(3.0).T + c0
    c = pair_consistency(a, b, R, t)
    assert c["bias_deg"] == pytest.approx(3.0, abs=0.05)
    assert c["cd_truth"] == pytest.approx(chamfer_l1(moved, b))


def test_summary_differences_against_the_partial_crops():
    import consistency

    rows = []
    for tid in range(10):
        for fa in range(3):
            base = {"seq": "s", "track_id": tid, "frame_a": fa, "frame_b": fa + 1, "cd_truth": 0.1, "bias_m": 0.1}
            rows.append({**base, "model": "partial", "bias_deg": 2.0 + tid})
            rows.append({**base, "model": "m", "bias_deg": 1.0 + tid})
    s = consistency.summarize(pd.DataFrame(rows, columns=consistency.COLUMNS))
    assert s["partial"]["bias_deg"]["mean"]["estimate"] == pytest.approx(6.5)
    d = s["m"]["bias_deg_minus_partial"]["mean"]
    assert d["estimate"] == pytest.approx(-1.0) and d["lo"] == pytest.approx(-1.0) and d["hi"] == pytest.approx(-1.0)
    assert "bias_deg_minus_partial" not in s["partial"]
