"""The lower bounds of the exact MMD (:mod:`harness.metrics.mmd`, whose docstring derives them): the grid, the
candidate tables, the float32 kernels and the rounding margins that keep the bounds below the exact values.

Also the check of input clouds that every part of the MMD applies. Layout: float32 coordinates stored as
three contiguous arrays (x, y, z), so that one gather per axis feeds the distance kernel; per-thread
grow-only work buffers (:func:`work`) hold the temporaries of the search.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["Grid", "candidate_table", "one_sided_lower_bounds", "clouds", "EPS_REL", "SHRINK", "dist", "finish",
           "round_up32", "as_soa", "work"]

SHRINK = 1.0 - 1e-6      # sums of bound terms are scaled by this before they are compared
EPS_REL = 1e-5           # eps = EPS_REL * max(1, max |coordinate|), subtracted from every bound term


def clouds(a, name: str) -> list[np.ndarray]:
    """A list of (N_i, 3) float64 C-contiguous finite non-empty clouds from an (n, N, 3) array or a list."""
    if isinstance(a, np.ndarray) and a.ndim == 3:
        items = list(a)
    elif isinstance(a, np.ndarray) and a.ndim == 2:
        raise ValueError(f"{name} must be (n, N, 3) or a list of (N_i, 3) clouds, got one (N, 3) array")
    else:
        items = list(a)
    if not items:
        raise ValueError(f"{name} is empty")
    out = []
    for i, c in enumerate(items):
        c = np.ascontiguousarray(c, dtype=np.float64)
        if c.ndim != 2 or c.shape[1] != 3:
            raise ValueError(f"{name}[{i}] must have shape (N, 3), got {c.shape}")
        if len(c) == 0:
            raise ValueError(f"{name}[{i}] is empty")
        if not np.isfinite(c).all():
            raise ValueError(f"{name}[{i}] holds NaN or inf coordinates")
        out.append(c)
    return out


@dataclass(frozen=True)
class Grid:
    """Regular grid: node (i, j, l) at ``lo + h * (i, j, l)``, ``shape`` nodes per axis, id
    ``(i * shape[1] + j) * shape[2] + l``."""

    lo: np.ndarray
    h: float
    shape: tuple[int, int, int]

    @classmethod
    def covering(cls, points: np.ndarray, h: float, margin: float, max_nodes: int = 4_000_000) -> "Grid":
        """The grid of spacing ``h`` (enlarged by steps of 1.25 while it would exceed ``max_nodes``) over the
        bounding box of ``points`` (M, 3) grown by ``margin`` on every side."""
        lo = points.min(axis=0) - margin
        ext = points.max(axis=0) + margin - lo
        h = float(h)
        while True:
            shape = tuple(int(v) for v in np.ceil(ext / h).astype(np.int64) + 1)
            if np.prod(shape, dtype=np.int64) <= max_nodes:
                return cls(lo.astype(np.float64), h, shape)
            h *= 1.25

    @property
    def size(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))

    def nearest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M,) int64 ids of the node nearest each point of ``points`` (M, 3) (clipped to the grid for
        points outside it) and (M,) float64 distances |p - node|."""
        n = np.asarray(self.shape)
        ijk = np.clip(np.rint((points - self.lo) / self.h), 0, n - 1).astype(np.int64)
        ids = (ijk[:, 0] * n[1] + ijk[:, 1]) * n[2] + ijk[:, 2]
        delta = np.sqrt(((points - (self.lo + self.h * ijk)) ** 2).sum(axis=1))
        return ids, delta

    def coords(self, ids) -> np.ndarray:
        """(M, 3) float64 positions of the node ids (M,)."""
        ids = np.asarray(ids, dtype=np.int64)
        l = ids % self.shape[2]
        j = (ids // self.shape[2]) % self.shape[1]
        i = ids // (self.shape[1] * self.shape[2])
        return self.lo + self.h * np.stack([i, j, l], axis=1)


def round_up32(v) -> np.ndarray:
    """float32 values >= the float64 ``v`` (v >= 0)."""
    return (np.asarray(v, dtype=np.float64) * (1.0 + 1e-6)).astype(np.float32)


def _round_down32(v) -> np.ndarray:
    """float32 values <= the float64 ``v`` (v >= 0; +inf stays +inf)."""
    return (np.asarray(v, dtype=np.float64) * SHRINK).astype(np.float32)


def candidate_table(tree: cKDTree, nodes: np.ndarray, k: int, cap: float, workers: int = 1
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Candidate table of the cloud in ``tree`` at ``nodes`` (M, 3).

    Returns:
        idx: (M, k) int64 indices into the tree's points: the k nearest to each node (slots without a
            point within ``cap`` hold the first found index, or 0: any real point is a valid candidate);
        L: (M,) float32, rounded down: the (k+1)-th nearest distance; ``cap`` when fewer than k+1 points
            lie within ``cap``; +inf when the cloud has no more than k points, all within ``cap``. Every
            point of the cloud outside idx[m] is at distance >= L[m] from node m.
        D1: (M,) float32, rounded down: the nearest distance (``cap`` when none is within ``cap``), for the
            cheap bound d(p, S) >= D1 - delta.
    """
    n = tree.n
    kq = min(k + 1, n)
    d, i = tree.query(nodes, k=kq, distance_upper_bound=cap, workers=workers)
    d, i = d.reshape(len(nodes), kq), i.reshape(len(nodes), kq)
    take = min(k, kq)
    first = np.where(i[:, :1] < n, i[:, :1], 0)
    idx = np.empty((len(nodes), k), dtype=np.int64)
    idx[:, :take] = np.where(i[:, :take] < n, i[:, :take], first)
    idx[:, take:] = first
    if kq == k + 1:
        L = np.where(np.isfinite(d[:, k]), d[:, k], cap)
    else:  # n <= k: no point is left outside the candidates only when all n lie within cap
        L = np.where((i < n).all(axis=1), np.inf, cap)
    D1 = np.where(np.isfinite(d[:, 0]), d[:, 0], cap)
    return idx, _round_down32(L), _round_down32(D1)


class _Work:
    """Grow-only scratch buffers (one set per thread): reusing them avoids the page faults of fresh
    multi-megabyte temporaries, which cost more than the arithmetic here."""

    def __init__(self):
        self._bufs: dict[str, np.ndarray] = {}

    def get(self, name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
        n = int(np.prod(shape))
        b = self._bufs.get(name)
        if b is None or b.dtype != np.dtype(dtype) or b.size < n:
            b = np.empty(max(n, 1), dtype=dtype)
            self._bufs[name] = b
        return b[:n].reshape(shape)


_local = threading.local()


def work() -> _Work:
    if not hasattr(_local, "work"):
        _local.work = _Work()
    return _local.work


def dist(soa, flat: np.ndarray, q, out: np.ndarray, tmp: np.ndarray) -> np.ndarray:
    """out = float32 |soa[flat] - q|, q a tuple of 3 arrays broadcasting against ``flat``."""
    np.take(soa[0], flat, out=out, mode="clip")
    out -= q[0]
    out *= out
    for a in (1, 2):
        np.take(soa[a], flat, out=tmp, mode="clip")
        tmp -= q[a]
        tmp *= tmp
        out += tmp
    return np.sqrt(out, out=out)


def finish(terms: np.ndarray, eps: float, square: bool) -> np.ndarray:
    """In place: max(0, terms - eps), squared when ``square``."""
    terms -= np.float32(eps)
    np.maximum(terms, 0, out=terms)
    if square:
        terms *= terms
    return terms


def as_soa(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p = np.asarray(points, dtype=np.float32)
    return tuple(np.ascontiguousarray(p[:, a]) for a in range(3))


def one_sided_lower_bounds(points: np.ndarray, cloud: np.ndarray, grid: Grid, k: int = 4,
                           cap: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """The two per-point bounds of :mod:`harness.metrics.mmd`'s docstring for ``points`` (M, 3) against ``cloud``
    (N, 3), from a candidate table of ``cloud`` on ``grid`` and the same kernels :func:`harness.metrics.mmd.mmd` runs
    (exposed for tests). Returns (tight, cheap), each (M,) float64, already reduced by eps and clipped at 0;
    both are <= d(p, cloud)."""
    pts = np.ascontiguousarray(points, dtype=np.float64)
    cl = np.ascontiguousarray(cloud, dtype=np.float64)
    ids, delta = grid.nearest(pts)
    uniq, inv = np.unique(ids, return_inverse=True)
    inv = inv.ravel()
    nodes = grid.coords(uniq)
    idx, L, D1 = candidate_table(cKDTree(cl), nodes, k, cap)
    eps = EPS_REL * max(1.0, float(np.abs(pts).max()), float(np.abs(cl).max()), float(np.abs(nodes).max()))
    dl = round_up32(delta)
    q = as_soa(pts)
    soa = as_soa(cl)
    m, tmp, t = (np.empty(len(pts), np.float32) for _ in range(3))
    dist(soa, idx[inv, 0], q, m, tmp)
    for j in range(1, k):
        np.minimum(m, dist(soa, idx[inv, j], q, t, tmp), out=m)
    np.minimum(m, L[inv] - dl, out=m)
    cheap = D1[inv] - dl
    return (finish(m, eps, False).astype(np.float64), finish(cheap, eps, False).astype(np.float64))
