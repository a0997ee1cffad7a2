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
"""  # noqa: E501
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from .conftest import REPO

COMMITTED = REPO / "results" / "sim_00" / "registration"
KEY = ["track_id", "frame_a", "frame_b"]
# sha256 of frames 0-4 of the sim_00 drive the committed results were made from (x86-64, AMD EPYC with AVX2 and
# no AVX-512, since 2026-12-23; before, an Intel Xeon with AVX-512; results/bench/raycast_cpus.md says why
# another CPU's drive differs).
REFERENCE_FRAMES = ("c7a4af3f6cdebcf7791d4bb1e7ad87fbec0b62dbae2a2f15082d334591d50f2b",
                    "37e90c5a4686476e9bcc3df2c68e820cf1c2b2410bbf784d82104df4d7cf49f1",
                    "7e4ecc6c174e076fc868b7675f5feaf89d5f25601ab85d85c05aed2fc47b107f",
                    "faac8aa0ba28674d74a4060052f3cd07ed7b0f0058e652d59a539fd502ebf5ed",
                    "ba3ceaa764f3000b69aa665bdf4b154d911aad55a6ec95df432d0713eba58d08")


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
    # `make demo` prints line 3 of each summary.md as its headline: the verdict sentence
    assert (out / "summary.md").read_text().splitlines()[2].startswith("**Verdict")
    if not _same_drive():
        pytest.skip("this CPU's sim_00 differs from the committed results' drive (ray casting and numpy kernels, "
                    "results/bench/raycast_cpus.md): point counts agree; per-pair errors are not comparable")
    for c, tol in (("rot_err_partial", 1e-9), ("trans_err_partial", 1e-9),
                   ("rot_err_complete", 1e-3), ("trans_err_complete", 1e-4)):
        a, b = both[c].to_numpy(float), both[f"{c}_committed"].to_numpy(float)
        assert np.array_equal(np.isnan(a), np.isnan(b)), c
        ok = ~np.isnan(a)
        assert np.abs(a[ok] - b[ok]).max(initial=0.0) <= tol, c


def test_make_demo_prints_the_verdict_of_each_registration_it_runs():
    """Every `sed -n 3p DIR/summary.md` of the demo recipe names a folder a `harness registration` line of the
    recipe writes (line 3 is the verdict, checked above), and both box sources are there."""
    import re

    recipe = (REPO / "Makefile").read_text().split("\ndemo:", 1)[1].split("\n\n", 1)[0]
    outs = re.findall(r"harness registration .*--out (\S+)", recipe)
    shown = re.findall(r"sed -n 3p (\S+)/summary.md", recipe)
    assert shown and sorted(shown) == sorted(outs)
    assert any("--box-source detected" in ln for ln in recipe.splitlines() if "harness registration" in ln)
