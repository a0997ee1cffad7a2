"""How far a completion follows its points when they move inside the box: the pure numbers of ``harness follow``.

A crop's points are moved inside their box by a known amount ``a`` of one transformation family
(:data:`FAMILIES`), the crop is completed again in the same box, and the motion ``a_hat`` of the same family
that best takes the completion of the unmoved crop ``C0`` onto the completion of the moved crop ``C1`` is
found by a one-dimensional search (:func:`estimate_motion`): the value on a grid of ``[-2a, 2a]`` in steps of
``a/10`` (so ``0`` and ``a`` are on it) whose symmetric Chamfer distance (mean nearest-neighbour distance
both ways) ``CD(T(x) C0, C1)`` is smallest, then on a grid of steps ``a/100`` within one coarse step of it,
refined by the vertex of the parabola through the best fine value and its two neighbours. The follow ratio is ``a_hat / a``: 1 when the completion moves with the points, 0 when it
stays on the box. A completion that is the input itself scores exactly 1 (the Chamfer distance is 0 at
``a``), one that ignores its input exactly 0 (0 at 0). The 180-degree turn is scored as turned or not: the
completion turned when ``CD(R_180 C0, C1) < CD(C0, C1)``.

The estimate is exact when a completion moves rigidly with (or without) its points. A method that
samples its output afresh each time adds sampling noise: two independent samplings of one volume of 1,200
points give ratios within about +-0.2 of the truth (0.4 for the scale), so per-crop ratios are noisy
and the summaries average them over crops and tracks.

Everything is in the canonical frame of the box (x along the length, y up, z across; car length 1), the
box centre at the origin; turns are about the vertical (canonical y) axis.
"""  # noqa: E501
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["FAMILIES", "MOTIONS", "move", "chamfer", "estimate_motion", "follow_ratio", "turned_with_points"]

#: transformation family -> what its amount means (canonical frame)
FAMILIES = {"yaw": "turn about the vertical axis through the box centre, radians",
            "shift_length": "shift along the box length, car lengths",
            "shift_width": "shift across the box, car lengths",
            "scale": "log of the scale factor about the box centre"}
#: the motions of a follow run: (family, amount); the 180-degree turn is apart ("turn", pi)
MOTIONS = (("yaw", np.radians(-10.0)), ("yaw", np.radians(-5.0)), ("yaw", np.radians(5.0)), ("yaw", np.radians(10.0)),
           ("shift_length", -0.05), ("shift_length", 0.05), ("shift_width", -0.05), ("shift_width", 0.05),
           ("scale", np.log(0.9)), ("scale", np.log(1.1)), ("turn", np.pi))
EXACT = 1e-9  # a Chamfer distance this small (car lengths: nanometres) is a match up to rounding
COARSE, FINE = 10, 100  # grid steps per amount a: the coarse search over [-2a, 2a], the fine one around its best


def move(q: np.ndarray, family: str, amount: float) -> np.ndarray:
    """(N, 3) canonical points moved by ``amount`` of ``family`` (FAMILIES, or 'turn' for a turn by ``amount``)."""
    q = np.asarray(q, dtype=np.float64)[:, :3]
    if family in ("yaw", "turn"):
        c, s = np.cos(amount), np.sin(amount)
        # a turn by +amount about velodyne z, in canonical axes (x, y up, z across; y and z swapped)
        R = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])
        return q @ R.T
    if family == "shift_length":
        return q + np.array([amount, 0.0, 0.0])
    if family == "shift_width":
        return q + np.array([0.0, 0.0, amount])
    if family == "scale":
        return q * np.exp(amount)
    raise ValueError(f"unknown family {family!r}; choose one of {', '.join(FAMILIES)} or turn")


def chamfer(a: np.ndarray, b: np.ndarray, tree_b: cKDTree | None = None) -> float:
    """Symmetric Chamfer distance: mean nearest-neighbour distance a->b plus b->a, over 2 (canonical units)."""
    tree_b = tree_b if tree_b is not None else cKDTree(b)
    return 0.5 * (float(tree_b.query(a, k=1)[0].mean()) + float(cKDTree(a).query(b, k=1)[0].mean()))


def estimate_motion(c0: np.ndarray, c1: np.ndarray, family: str, amount: float) -> float:
    """The ``family`` motion that best takes ``c0`` onto ``c1`` (module docstring), in the units of ``amount``.

    Args:
        c0, c1: (M0, 3), (M1, 3) completions of the unmoved and the moved crop, canonical frame.
        amount: the amount the points were moved by (nonzero); sets the search grid [-2a, 2a].
    """
    if amount == 0:
        raise ValueError("amount must be nonzero")
    c0 = np.asarray(c0, dtype=np.float64)
    tree1 = cKDTree(np.asarray(c1, dtype=np.float64))

    def cd(x: float) -> float:
        return chamfer(move(c0, family, x), c1, tree1)

    coarse = amount * np.arange(-2 * COARSE, 2 * COARSE + 1) / COARSE
    vals = np.array([cd(x) for x in coarse])
    k = int(np.argmin(vals))
    if vals[k] <= EXACT:
        return float(coarse[k])
    fine = coarse[k] + amount * np.arange(-FINE // COARSE, FINE // COARSE + 1) / FINE
    fvals = np.array([cd(x) for x in fine])
    j = int(np.argmin(fvals))
    if j in (0, len(fine) - 1) or fvals[j] <= EXACT:
        return float(fine[j])
    y0, y1, y2 = fvals[j - 1], fvals[j], fvals[j + 1]
    denom = y0 - 2 * y1 + y2
    offset = 0.0 if denom <= 0 else 0.5 * (y0 - y2) / denom  # in fine steps, within [-0.5, 0.5]
    return float(fine[j] + offset * (fine[1] - fine[0]))


def follow_ratio(c0: np.ndarray, c1: np.ndarray, family: str, amount: float) -> float:
    """``estimate_motion / amount``: 1 follows the points, 0 stays on the box (range [-2, 2])."""
    return estimate_motion(c0, c1, family, amount) / amount


def turned_with_points(c0: np.ndarray, c1: np.ndarray) -> bool:
    """Whether ``c1`` (completion of the crop turned by 180 deg) is ``c0`` turned by 180 deg rather than ``c0``."""
    tree1 = cKDTree(np.asarray(c1, dtype=np.float64))
    return chamfer(move(c0, "turn", np.pi), c1, tree1) < chamfer(np.asarray(c0, np.float64), c1, tree1)
