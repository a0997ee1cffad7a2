"""The committed demo results reproduce: the first frames of `make demo` (sim_00, shipped VPC-Net) give
the pairs of results/sim_00/registration/pairs.csv.

sim_00 is made in the simulation cache on first use (about 2-3 min, ~220 MB), as `make demo` does; the
test then registers frames 0-4 only. Tolerances: point counts exactly; the partial errors (ICP on the
simulated crops, no network) to 1e-9; the completed errors to 1e-3 deg and 1e-4 m. The completions of a
5-frame run are batched with other crops than in the whole run, and a padded float32 batch rounds a
little differently (measured: at most 2.3e-6 deg against the committed run). Across CPUs Open3D's ray
casting (Embree) may place returns differently; this test is where that would show.
"""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from .conftest import REPO

COMMITTED = REPO / "results" / "sim_00" / "registration"
KEY = ["track_id", "frame_a", "frame_b"]


def test_the_first_frames_of_the_demo_give_the_committed_pairs(tmp_path):
    from harness.cli import main

    if not (COMMITTED / "pairs.csv").is_file():
        pytest.skip("no committed results/sim_00/registration/pairs.csv")
    out = tmp_path / "demo"
    assert main(["registration", "--seq", "sim_00", "--frames", "0-4", "--quiet", "--no-figures",
                 "--out", str(out)]) == 0
    mine = pd.read_csv(out / "pairs.csv")
    committed = pd.read_csv(COMMITTED / "pairs.csv")
    committed = committed[committed.frame_b <= 4]
    assert len(mine) == len(committed) > 20
    both = mine.merge(committed, on=KEY, suffixes=("", "_committed"), validate="one_to_one")
    assert len(both) == len(mine)
    for c in ("n_points_a", "n_points_b"):
        assert (both[c] == both[f"{c}_committed"]).all(), c
    for c, tol in (("rot_err_partial", 1e-9), ("trans_err_partial", 1e-9),
                   ("rot_err_complete", 1e-3), ("trans_err_complete", 1e-4)):
        a, b = both[c].to_numpy(float), both[f"{c}_committed"].to_numpy(float)
        assert np.array_equal(np.isnan(a), np.isnan(b)), c
        ok = ~np.isnan(a)
        assert np.abs(a[ok] - b[ok]).max(initial=0.0) <= tol, c
