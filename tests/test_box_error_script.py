"""scripts/box_error_distribution.py: the summary of a measured table, and the refusal of a real drive."""
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from box_error_distribution import COLUMNS, measure, summary  # noqa: E402
from kitti_io.errors import DataError  # noqa: E402


def test_summary_of_a_hand_made_table():
    # Four crops of two tracks: turns of 2 and -4 deg, one flipped box (178 deg: 2 deg mod 180), one of 95 deg
    # (an axis swap: 85 deg mod 180); shifts of 0.03, 0.04, 0 and 0.1 car lengths; lengths 1.0-1.3.
    rows = [["sim_01", 0, 1, "Car", 50, 10.0, np.radians(2.0), 1.0, 0.03, 0.0, 0.0],
            ["sim_01", 1, 1, "Car", 50, 10.0, np.radians(-4.0), 1.1, 0.0, 0.0, 0.04],
            ["sim_01", 0, 2, "Car", 50, 10.0, np.radians(178.0), 1.2, 0.0, 0.0, 0.0],
            ["sim_01", 1, 2, "Car", 50, 10.0, np.radians(95.0), 1.3, 0.06, 0.0, 0.08]]
    s = summary(pd.DataFrame(rows, columns=COLUMNS))
    assert s["crops"] == 4 and s["tracks"] == 2
    assert s["flipped_share"] == pytest.approx(0.5)  # 178 and 95 deg are beyond 90
    assert s["yaw_mod180_deg_quantiles"][0.5] == pytest.approx(np.median([2.0, 4.0, 2.0, 85.0]))
    assert s["shift_xz_quantiles"][0.5] == pytest.approx(np.median([0.03, 0.04, 0.0, 0.1]))
    assert s["scale_quantiles"][0.5] == pytest.approx(1.15)


def test_the_draw_is_never_measured_on_a_real_drive():
    with pytest.raises(DataError, match="simulated drives only"):
        measure("tracking_0000", ("Car",), 20)
