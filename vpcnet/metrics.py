"""Evaluation metrics on numpy arrays: Chamfer on a KD-tree, EMD exact and approximate.

Inputs are single clouds (N, 3) in the canonical frame (car length 1, docs/design.md); results are plain
floats, unscaled (tables multiply CD by 1e3 and EMD by 1e2). Definitions as `vpcnet.losses`:

- CD-L1 = (mean_x d(x, Y) + mean_y d(y, X)) / 2  (PCN / VPC-Net code),
- CD-L2 = mean_x d(x, Y)^2 + mean_y d(y, X)^2    (paper equation, each sum per point, not halved),
- EMD   = min over bijections sigma of mean_i ||x_i - y_sigma(i)||  (equal-size sets).

Chamfer uses scipy's cKDTree (~30 ms for 16k x 16k points). EMD is exact (linear_sum_assignment on the
dense N x N distance matrix) up to ``exact_max`` points and otherwise `emd_approx`: a bijection built
from exact assignments on matched blocks, an upper bound on EMD whose measured error is in its docstring.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

__all__ = ["ChamferResult", "chamfer", "chamfer_from_distances", "chamfer_l1", "chamfer_l2", "emd", "emd_exact",
           "emd_approx",
           "emd_exact_max"]

# Above this many points `emd` switches to `emd_approx`: exact assignment of 2048 points takes ~1 s and
# 32 MB here, and grows as N^2 in memory and up to N^3 in time.
emd_exact_max = 2048


def _as_cloud(a, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {arr.shape}")
    if arr.shape[0] == 0:
        raise ValueError(f"{name} is empty")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} holds NaN or inf coordinates")
    return arr


class ChamferResult(NamedTuple):
    """Both Chamfer forms of one pair (unscaled)."""

    l1: float
    l2: float


def chamfer(x, y, workers: int = 1) -> ChamferResult:
    """CD-L1 and CD-L2 of clouds x (N, 3) and y (M, 3) from one pair of KD-tree queries."""
    x, y = _as_cloud(x, "x"), _as_cloud(y, "y")
    d_xy = cKDTree(y).query(x, k=1, workers=workers)[0]
    d_yx = cKDTree(x).query(y, k=1, workers=workers)[0]
    return chamfer_from_distances(d_xy, d_yx)


def chamfer_from_distances(d_xy, d_yx) -> ChamferResult:
    """Both Chamfer forms from the nearest-neighbour distances x -> Y (N,) and y -> X (M,), for callers
    that query KD-trees they already hold."""
    d_xy, d_yx = np.asarray(d_xy, dtype=np.float64), np.asarray(d_yx, dtype=np.float64)
    return ChamferResult(l1=float((d_xy.mean() + d_yx.mean()) / 2),
                         l2=float((d_xy ** 2).mean() + (d_yx ** 2).mean()))


def chamfer_l1(x, y, workers: int = 1) -> float:
    """CD-L1 = (mean_x d(x, Y) + mean_y d(y, X)) / 2 of x (N, 3) and y (M, 3)."""
    return chamfer(x, y, workers).l1


def chamfer_l2(x, y, workers: int = 1) -> float:
    """CD-L2 = mean_x d(x, Y)^2 + mean_y d(y, X)^2 of x (N, 3) and y (M, 3)."""
    return chamfer(x, y, workers).l2


def _check_equal(x: np.ndarray, y: np.ndarray) -> None:
    if x.shape[0] != y.shape[0]:
        raise ValueError(f"EMD needs sets of equal size, got {x.shape[0]} and {y.shape[0]} points")


def emd_exact(x, y) -> float:
    """Exact EMD of equal-size clouds x, y (N, 3): mean distance under the optimal bijection.

    Dense linear assignment: N^2 memory, up to N^3 time (256 points ~3 ms, 1024 ~90 ms here).
    """
    x, y = _as_cloud(x, "x"), _as_cloud(y, "y")
    _check_equal(x, y)
    cost = cdist(x, y)
    rows, cols = linear_sum_assignment(cost)
    return float(cost[rows, cols].mean())


def _split_groups(pts_a: np.ndarray, pts_b: np.ndarray | None, leaf_size: int
                  ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Recursive median bisection into equal-count blocks.

    With ``pts_b`` given, both sets are split together: at each node, along the axis of largest extent of
    their union, each set is cut at its own median, so the two halves hold the same number of points of
    each set (what 1-D optimal transport along that axis would pair). Without ``pts_b`` the groups of
    ``pts_a`` are returned twice. Returns (indices into a, indices into b) per leaf of <= leaf_size.
    """
    n = pts_a.shape[0]
    stack = [(np.arange(n), np.arange(n))]
    leaves = []
    while stack:
        ia, ib = stack.pop()
        if len(ia) <= leaf_size:
            leaves.append((ia, ib))
            continue
        pa = pts_a[ia]
        pb = pts_b[ib] if pts_b is not None else pa
        both = np.vstack([pa, pb])
        axis = int(np.argmax(both.max(0) - both.min(0)))
        half = len(ia) // 2
        oa = np.argsort(pa[:, axis], kind="stable")
        ob = np.argsort(pb[:, axis], kind="stable") if pts_b is not None else oa
        stack.append((ia[oa[:half]], ib[ob[:half]]))
        stack.append((ia[oa[half:]], ib[ob[half:]]))
    return leaves


def emd_approx(x, y, leaf_size: int = 512, passes: int = 2, seed: int = 0) -> float:
    """EMD of large equal-size clouds by blockwise exact assignment; an upper bound on the exact EMD.

    1. Both clouds are bisected together at their medians (`_split_groups`) into blocks of at most
       ``leaf_size`` points holding equally many points of each; an exact assignment inside every block
       gives a bijection of the whole sets.
    2. ``passes`` times, x is re-partitioned into blocks of a randomly rotated bisection and each block
       is re-assigned exactly to the points it is currently matched to. This never increases the cost
       and repairs pairs cut apart by the first partition.
    The result is the mean distance of a true bijection, so it is >= the exact EMD.

    Measured error against exact linear assignment, relative, passes=4, as mean / max over 8 pairs per
    row (box surfaces of unit length; "same": two samplings of one box, "near": a 5%-resized box with
    0.005 noise, "far": a 15%-resized, shifted box with 0.01 noise; EMD 0.04-0.12):

    =====  =====  ======  ==========  ==========  ==========
    N      leaf   blocks  same        near        far
    =====  =====  ======  ==========  ==========  ==========
    256    64     4       1.1 / 2.1%  0.8 / 1.3%  1.5 / 4.1%
    256    128    2       0.2 / 0.5%  0.4 / 1.1%  0.3 / 0.8%
    512    64     8       3.1 / 5.7%  3.6 / 4.8%  2.3 / 4.0%
    512    128    4       0.5 / 1.2%  0.6 / 1.4%  0.7 / 1.3%
    1024   64     16      6.8 / 9.3%  4.8 / 6.1%  2.0 / 4.0%
    1024   128    8       2.3 / 2.8%  2.3 / 5.7%  1.1 / 1.6%
    4096   128    32      6.5%        6.3%        1.3%        (one pair each)
    4096   256    16      3.9%        3.0%        0.7%
    4096   512    8       2.0%        1.4%        0.5%
    8192   256    32                  3.8%        1.1%        (one pair each)
    8192   512    16                  2.0%        0.7%
    =====  =====  ======  ==========  ==========  ==========

    The error grows with the number of blocks and shrinks with the block size at a given count, and is
    smallest when the shapes differ (the case of a completion against its ground truth). The table was
    measured with 4 passes; the default is 2 passes (leaf 512), which split 16,384 points into 32 blocks
    of 512; from the table expect an overestimate of about 1-4% (under 1.5% for clearly different shapes,
    up to ~4% for near-identical clouds), and bench/kernels.py measures the default against exact
    assignment on car shapes (results/bench/kernels.md: +0.3 to +1% at 1024 points). Without passes
    (passes=0) the errors are several times larger (N 1024, leaf 128: 7-15% instead of 1-2.3%).

    Args:
        x, y: (N, 3) clouds of the same size.
        leaf_size: block size (exact assignment cost ~ N * leaf_size^2).
        passes: improvement passes after the initial bijection.
        seed: seeds the rotations of the improvement passes (the result is deterministic).

    Returns:
        The mean matched distance, float.
    """
    x, y = _as_cloud(x, "x"), _as_cloud(y, "y")
    _check_equal(x, y)
    if leaf_size < 1:
        raise ValueError(f"leaf_size must be >= 1, got {leaf_size}")
    n = x.shape[0]
    match = np.empty(n, dtype=np.int64)  # x index -> y index
    for ia, ib in _split_groups(x, y, leaf_size):
        rows, cols = linear_sum_assignment(cdist(x[ia], y[ib]))
        match[ia[rows]] = ib[cols]
    rng = np.random.default_rng(seed)
    for _ in range(passes):
        q, _r = np.linalg.qr(rng.normal(size=(3, 3)))
        for ia, _ in _split_groups(x @ q, None, leaf_size):
            ib = match[ia]
            rows, cols = linear_sum_assignment(cdist(x[ia], y[ib]))
            match[ia[rows]] = ib[cols]
    return float(np.linalg.norm(x - y[match], axis=1).mean())


def emd(x, y, exact_max: int | None = None, **approx_kwargs) -> float:
    """EMD of equal-size clouds: `emd_exact` up to ``exact_max`` points (default `emd_exact_max`),
    `emd_approx` (with ``approx_kwargs``) above."""
    limit = emd_exact_max if exact_max is None else exact_max
    n = np.asarray(x).shape[0]
    return emd_exact(x, y) if n <= limit else emd_approx(x, y, **approx_kwargs)
