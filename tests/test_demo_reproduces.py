"""The committed demo results reproduce: the first frames of `make demo` (sim_00, shipped VPC-Net) give
the pairs of results/sim_00/registration/pairs.csv.

sim_00 is made in the simulation cache on first use (about 2-3 min, ~220 MB), as `make demo` does; the
test then registers frames 0-4 only. Tolerances: point counts exactly; the partial errors (ICP on the
simulated crops, no network) to 1e-9; the completed errors to 1e-3 deg and 1e-4 m. The completions of a
5-frame run are batched with other crops than in the whole run, and a padded float32 batch rounds a
little differently (measured: at most 2.3e-6 deg against the committed run).

Across CPUs the drive itself differs (results/bench/raycast_cpus.md: Embree's and numpy's kernels move
each return by up to ~2e-5 m, with the same returns and the same labels), and ICP on partial crops is
chaotic for some pairs: moving the points of sim_00's first 10 frames by up to 1.55e-5 m changed 40 of 176
pairs by more than 1e-3 deg or 1e-4 m, 3 of them by more than 90 deg (the same file). So the errors are compared only when
the cache's frames 0-4 are the committed results' frames (their sha256 below, of the drive the results
were made from); on another CPU the point counts are checked and the error comparison is skipped with
that reason.
"""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from .conftest import REPO

COMMITTED = REPO / "results" / "sim_00" / "registration"
KEY = ["track_id", "frame_a", "frame_b"]
# sha256 of frames 0-4 of the sim_00 drive the committed results were made from (x86-64 with AVX-512; the
# numbers of results/bench/raycast_cpus.md say why another CPU's drive differs).
REFERENCE_FRAMES = ("04f07c1019fdd00f0e58ec5b504de8fa177380d91fea1d54ff7578eb4a03648e",
                    "2bae78532eacec3f0a7a125bf4b35caaed41bd02a5fcf6c33652fc93c48c477f",
                    "c55ce0e38c22aad141f961ef4b4a54b041f405afe80ba776b203cfb9c0c6d96d",
                    "dad0c3533afd7eaca6e8777299f9d16fca017e7c60c625152d61484504927fd9",
                    "e4dad6fa96d54c8d45ed7da87ec64d3a42471218eb027d748a7c5b0f6a9755af")


def _same_drive() -> bool:
    import hashlib

    from kitti_io.sequences import open_sequence
    from kitti_io.sim import ensure_sim_drive

    drive = open_sequence("sim_00", None, make_sim=ensure_sim_drive)
    return tuple(hashlib.sha256(drive.scan_path(f).read_bytes()).hexdigest() for f in range(5)) == REFERENCE_FRAMES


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
    assert len(mine) == len(committed) > 10
    both = mine.merge(committed, on=KEY, suffixes=("", "_committed"), validate="one_to_one")
    assert len(both) == len(mine)
    for c in ("n_points_a", "n_points_b"):
        assert (both[c] == both[f"{c}_committed"]).all(), c
    if not _same_drive():
        pytest.skip("this CPU's sim_00 differs from the committed results' drive (ray casting and numpy kernels, "
                    "results/bench/raycast_cpus.md): point counts agree; per-pair errors are not comparable")
    for c, tol in (("rot_err_partial", 1e-9), ("trans_err_partial", 1e-9),
                   ("rot_err_complete", 1e-3), ("trans_err_complete", 1e-4)):
        a, b = both[c].to_numpy(float), both[f"{c}_committed"].to_numpy(float)
        assert np.array_equal(np.isnan(a), np.isnan(b)), c
        ok = ~np.isnan(a)
        assert np.abs(a[ok] - b[ok]).max(initial=0.0) <= tol, c
