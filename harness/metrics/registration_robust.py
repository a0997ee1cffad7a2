"""Robust headline numbers of a registration ``pairs.csv``: the means without the pairs that flipped, and the
counts of the stability rerun (docs/design.md, Registration; Statistics).

Pure functions of the pairs table, called by :func:`harness.metrics.registration_stats.registration_statistics` (which
passes its draws and level). A few chaotic pairs can carry a mean: on the mirror example of issue 33 completions
that differ by 7e-15 m gave 3.28 and 6.37 deg mean rotation error, because 4 of 232 pairs flipped by 180 deg.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = ["FLIP_DEG", "stability_counts", "without_flips", "STABILITY_COLUMNS", "STABILITY_PERTURBATION_M",
           "UNSTABLE_DEG", "STABILITY_SEED", "STABILITY_SETTINGS"]

INPUTS = ("partial", "complete")
METRICS = ("rot_err", "trans_err")

# The stability rerun (made by harness.protocols.pair_task): every frame_a point moved by a seeded unit vector
# times this many metres (a micrometre, far below a scanner's precision, so the two inputs are equivalent), and a
# pair is unstable on an input when its rotation error moves by more than UNSTABLE_DEG under it.
STABILITY_PERTURBATION_M = 1e-6
UNSTABLE_DEG = 1.0
STABILITY_SEED = 0
# As registration.json records them (harness.protocols.registration.run_settings).
STABILITY_SETTINGS = {"perturbation_m": STABILITY_PERTURBATION_M, "threshold_deg": UNSTABLE_DEG,
                      "seed": STABILITY_SEED}
# pairs.csv columns of the stability rerun (every protocol), after the protocol's own columns: the rotation error
# (deg) with the frame_a inputs perturbed, and 1 when |rot_err_x - rot_err_x_perturbed| > UNSTABLE_DEG, else 0.
STABILITY_COLUMNS = ["rot_err_partial_perturbed", "rot_err_complete_perturbed", "unstable_partial",
                     "unstable_complete"]
# A pair whose rotation error on an input exceeds this has flipped there (ICP turned the car round); the
# "without flips" numbers leave such pairs out of that input's mean and median, and count them.
FLIP_DEG = 90.0


def stability_counts(reg: pd.DataFrame) -> dict | None:
    """The stability rerun's counts over the registered rows of a pairs table (:data:`STABILITY_COLUMNS`).

    Args:
        reg: registered rows (``rot_err_*`` and ``rot_err_*_perturbed`` in degrees, ``unstable_*``: 1, 0 or empty).

    Returns:
        None when the table has no stability columns (a run from before them); else ``perturbation_m``,
        ``threshold_deg``, ``seed`` (:data:`STABILITY_SETTINGS`), ``rule``, ``pairs`` (rows
        measured on both inputs), ``not_measured`` (registered rows without the rerun: ``--no-stability``),
        ``unstable`` ({partial, complete} -> the number of 1s in ``unstable_<input>``), ``unstable_either``
        (rows unstable on at least one input) and ``max_change_deg`` ({partial, complete} -> the largest
        ``|rot_err - rot_err_perturbed|``, None when nothing was measured).
    """
    if not all(c in reg for c in STABILITY_COLUMNS):
        return None
    flag = {inp: pd.to_numeric(reg[f"unstable_{inp}"], errors="coerce").to_numpy(dtype=float) for inp in INPUTS}
    measured = np.isfinite(flag["partial"]) & np.isfinite(flag["complete"])
    change = {}
    for inp in INPUTS:
        d = np.abs(pd.to_numeric(reg[f"rot_err_{inp}"], errors="coerce").to_numpy(dtype=float)
                   - pd.to_numeric(reg[f"rot_err_{inp}_perturbed"], errors="coerce").to_numpy(dtype=float))
        change[inp] = float(np.nanmax(d)) if np.isfinite(d).any() else None
    size, threshold = STABILITY_SETTINGS["perturbation_m"], STABILITY_SETTINGS["threshold_deg"]
    return {**STABILITY_SETTINGS,
            "rule": (f"each pair registered again with every frame_a point moved by {size:g} m along a seeded "
                     f"direction; unstable when the rotation error moves by more than {threshold:g} deg"),
            "pairs": int(measured.sum()), "not_measured": int((~measured).sum()),
            "unstable": {inp: int((flag[inp] == 1).sum()) for inp in INPUTS},
            "unstable_either": int(((flag["partial"] == 1) | (flag["complete"] == 1)).sum()),
            "max_change_deg": change}


def without_flips(reg: pd.DataFrame, g: np.ndarray, n_boot: int, level: float, flip_deg: float = FLIP_DEG) -> dict:
    """Means and medians of each input without the pairs that flipped on that input (``rot_err_<input> >
    flip_deg``), with the same track intervals as the other headline numbers.

    Args:
        reg: registered rows of a pairs table.
        g: (len(reg),) their group labels (tracks).
        n_boot, level: the intervals' draws and coverage (:func:`harness.metrics.stats.bootstrap_ci`, seed 0).
        flip_deg: the flip threshold in degrees (:data:`FLIP_DEG`).

    Returns:
        ``rule``, ``threshold_deg``; ``dropped``, ``pairs`` (kept), ``tracks`` (among the kept): {partial,
        complete} -> count; ``errors``: {partial, complete} x {rot_err, trans_err} -> {mean, median} ->
        :meth:`harness.metrics.stats.Interval.to_dict` (:func:`harness.metrics.stats.describe`) over that input's kept
        pairs.
    """
    from harness.metrics.stats import describe

    out: dict = {"rule": f"pairs with rot_err > {flip_deg:g} deg on an input left out of that input's numbers",
                 "threshold_deg": float(flip_deg), "dropped": {}, "pairs": {}, "tracks": {}, "errors": {}}
    g = np.asarray(g, dtype=object)
    for inp in INPUTS:
        flipped = reg[f"rot_err_{inp}"].to_numpy(dtype=float) > flip_deg
        keep = ~flipped
        out["dropped"][inp], out["pairs"][inp] = int(flipped.sum()), int(keep.sum())
        out["tracks"][inp] = int(len(set(g[keep])))
        out["errors"][inp] = {m: describe(reg[f"{m}_{inp}"].to_numpy(dtype=float)[keep], g[keep], n_boot, level)
                              for m in METRICS}
    return out
