"""Farthest point sampling (FPS): a fast CPU path on fpsample and a plain torch reference.

`farthest_point_sampling` is the one the model uses. It runs fpsample's bucket KD-tree FPS ("QuickFPS",
`fpsample.bucket_fps_kdline_sampling`), which picks 16,384 of ~17,000 points in a few tens of
milliseconds where a Python/numpy loop takes seconds. `fps_reference` is the textbook O(N * n) loop in
torch, the project's one FPS reference (the tests and bench/kernels.py check against it) and the
fallback for callers without fpsample.

FPS is not differentiable: both functions return indices, and callers gather coordinates with them so
gradients flow through the gathered points.

fpsample 1.0.2 quirk, measured here: its bucket variants read `start_idx` as a position in their internal
KD-tree order, so the first pick is generally not ``points[start_idx]``. The rest of the sequence is exact
FPS from whatever the first pick is (it equals `fps_reference` started there), and the result is
deterministic for a given input. `farthest_point_sampling` therefore documents its first pick as
"deterministic" rather than "start_idx".
"""
from __future__ import annotations

import math

import numpy as np
import torch

try:  # optional at import time so that the torch reference stays usable without the wheel
    import fpsample as _fpsample
except ImportError:  # pragma: no cover - exercised only on installs without fpsample
    _fpsample = None

__all__ = ["farthest_point_sampling", "fps_reference", "coverage_radius"]


def _bucket_height(n_points: int) -> int:
    """KD-tree height for fpsample's bucket FPS: bucket size 2**h.

    Measured here (17k -> 16k picks): h=7 ~36 ms, h=5 ~53 ms, h=3 ~59 ms, h=9 ~100 ms; for a few thousand
    points every h in 3-7 takes 1-3 ms. log2(n) - 7 gives 7 at 16k-32k points and small buckets below.
    """
    return int(min(9, max(1, math.floor(math.log2(max(n_points, 2))) - 7)))


def _fix_exhausted(idx: np.ndarray, n_points: int) -> np.ndarray:
    """Replace repeated picks, which fpsample emits once every point is at distance 0 of the picked set.

    From the first repeat on, all remaining points duplicate picked ones, so any not-yet-picked indices are
    valid FPS continuations; take them in ascending order so the result is a set of distinct indices.
    """
    _, first = np.unique(idx, return_index=True)
    if len(first) == len(idx):
        return idx
    keep = np.zeros(len(idx), dtype=bool)
    keep[first] = True
    cut = int(np.argmin(keep))  # the first position holding a repeat
    head = idx[:cut]
    unused = np.setdiff1d(np.arange(n_points, dtype=np.int64), head, assume_unique=False)
    return np.concatenate([head, unused[: len(idx) - cut]])


def farthest_point_sampling(points: np.ndarray, n_samples: int, start_idx: int = 0) -> np.ndarray:
    """Pick ``n_samples`` distinct indices of ``points`` by farthest point sampling.

    Args:
        points: (N, D) array (D = 3 for point clouds), any float dtype; computed in float32.
        n_samples: number of indices, 1 <= n_samples <= N.
        start_idx: passed to fpsample; see the module docstring for what it selects.

    Returns:
        (n_samples,) int64 indices into ``points`` in pick order: each is the point farthest from all
        earlier picks (ties and exact duplicates aside).
    """
    pts = np.asarray(points)
    if pts.ndim != 2:
        raise ValueError(f"farthest_point_sampling expects an (N, D) array, got shape {pts.shape}")
    n_points = pts.shape[0]
    if not 1 <= n_samples <= n_points:
        raise ValueError(f"cannot pick {n_samples} of {n_points} points")
    if not 0 <= start_idx < n_points:
        raise ValueError(f"start_idx {start_idx} is outside 0..{n_points - 1}")
    if _fpsample is None:
        return fps_reference(torch.from_numpy(np.asarray(pts, dtype=np.float32)), n_samples, start_idx).numpy()
    pts32 = np.ascontiguousarray(pts, dtype=np.float32)
    if n_points < 4:
        idx = _fpsample.fps_sampling(pts32, n_samples, start_idx=int(start_idx))
    else:
        h = min(_bucket_height(n_points), int(math.floor(math.log2(n_points))))
        idx = _fpsample.bucket_fps_kdline_sampling(pts32, n_samples, h=h, start_idx=int(start_idx))
    return _fix_exhausted(np.asarray(idx, dtype=np.int64), n_points)


def fps_reference(points: torch.Tensor, n_samples: int, start_idx: int = 0) -> torch.Tensor:
    """Textbook farthest point sampling, O(N * n_samples), for reference and tests.

    Args:
        points: (N, D) tensor.
        n_samples: number of indices, 1 <= n_samples <= N.
        start_idx: the first pick.

    Returns:
        (n_samples,) int64 tensor of indices in pick order; the first is ``start_idx`` and each next one
        maximises the distance to the points picked so far (lowest index on ties).
    """
    if points.dim() != 2:
        raise ValueError(f"fps_reference expects an (N, D) tensor, got shape {tuple(points.shape)}")
    n_points = points.shape[0]
    if not 1 <= n_samples <= n_points:
        raise ValueError(f"cannot pick {n_samples} of {n_points} points")
    pts = points.detach().to(torch.float64)
    idx = torch.empty(n_samples, dtype=torch.int64)
    idx[0] = start_idx
    dist = ((pts - pts[start_idx]) ** 2).sum(1)
    for k in range(1, n_samples):
        nxt = int(torch.argmax(dist))
        idx[k] = nxt
        dist = torch.minimum(dist, ((pts - pts[nxt]) ** 2).sum(1))
    return idx


def coverage_radius(points: np.ndarray, picked: np.ndarray) -> float:
    """Largest distance from any of ``points`` (N, D) to its nearest point among ``points[picked]``.

    FPS is a 2-approximation of the minimum of this radius over all subsets of the same size, so it is
    the quantity to compare between FPS implementations.
    """
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64)
    return float(cKDTree(pts[np.asarray(picked)]).query(pts)[0].max())
