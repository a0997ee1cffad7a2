"""The reference set of the exact MMD prepared once (:class:`ReferenceIndex`, :mod:`harness.metrics.mmd`): KD-trees,
the grid, the reverse-term chunks and the forward candidate tables, which grow with the nodes completions touch.
"""
from __future__ import annotations

import time

import numpy as np
from scipy.spatial import cKDTree

from harness.metrics.mmd_bounds import EPS_REL, Grid, as_soa, candidate_table, clouds, dist, finish, round_up32

__all__ = ["ReferenceIndex", "chunks"]


def chunks(n: int, size: int) -> list[tuple[int, int]]:
    return [(a, min(n, a + size)) for a in range(0, n, max(1, size))]


class ReferenceIndex:
    """The reference shapes, prepared once for :func:`harness.metrics.mmd.mmd`: KD-trees, the grids, the forward
    tables.

    Args:
        references: (R, P, 3) array or list of (P_i, 3) clouds, canonical frame (car length 1).
        spacing: grid spacing h in car lengths (default 0.02, about the point spacing of 2,048-point cars;
            results/bench/mmd.md has the measured trade-off).
        k: candidates per table entry (default 4).
        cap: query radius of the tables (beyond it a bound is at most ``cap``; 0.25 car lengths).
        margin: grid margin around the references' bounding box.
        workers: cKDTree query threads used when forward tables are built.
        reverse_chunk: reference points per reverse pass between prunings (speed only).
        reverse_spacing: spacing of the grid of the reverse tables (default ``spacing``; coarser grids
            made the search no faster in results/bench/mmd.md's setting: fewer table queries, weaker bounds).

    Attributes:
        refs: the R (P_i, 3) float64 clouds; trees: their cKDTrees; grid: the :class:`Grid`.
        Forward tables (candidates of every reference at a grid node) are built lazily for the nodes that
        completions touch (:meth:`ensure_nodes`, run by :func:`harness.metrics.mmd.mmd`) and kept for later calls;
        ``nbytes`` is their memory: T nodes x R references x (2k + 8) bytes (P <= 32767).
    """

    def __init__(self, references, spacing: float = 0.02, k: int = 4, cap: float = 0.1,
                 margin: float = 0.05, workers: int = 1, reverse_chunk: int = 256,
                 reverse_spacing: float | None = None):
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        reverse_spacing = spacing if reverse_spacing is None else reverse_spacing
        if not (spacing > 0 and reverse_spacing > 0 and cap > 0 and margin >= 0):
            raise ValueError("spacing and cap must be > 0 and margin >= 0")
        self.refs = clouds(references, "references")
        self.k, self.cap, self.workers = int(k), float(cap), int(workers)
        self.R = len(self.refs)
        self.sizes = np.array([len(r) for r in self.refs], dtype=np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(self.sizes)]).astype(np.int64)
        allpts = np.concatenate(self.refs)
        self.trees = [cKDTree(r) for r in self.refs]
        self.grid = Grid.covering(allpts, spacing, margin)
        self.rev_grid = Grid.covering(allpts, reverse_spacing, margin)
        self.scale = max(1.0, float(np.abs(allpts).max()),
                         *(float(np.abs(g.coords([0, g.size - 1])).max()) for g in (self.grid, self.rev_grid)))
        self.soa = as_soa(allpts)                # forward candidates: table indices are in tree order
        self.equal_sizes = bool((self.sizes == self.sizes[0]).all())
        # Reverse term: each reference's points in a fixed shuffled order (a chunk of positions covers
        # the shape evenly), padded to the largest P, cut into chunks stored (R, c) each: the points'
        # coordinates, their nearest grid nodes (numbered compactly over the nodes any reference touches),
        # distances to those nodes, and a 0/1 weight for padding (None when all sizes are equal).
        maxP = int(self.sizes.max())
        ids, delta = self.rev_grid.nearest(allpts)
        self.rev_nodes, pos = np.unique(ids, return_inverse=True)
        self.rev_node_xyz = self.rev_grid.coords(self.rev_nodes)
        pos = pos.astype(np.int64).ravel()
        pad = np.zeros((self.R, maxP), dtype=np.int64)          # index into allpts per (reference, slot)
        valid = np.zeros((self.R, maxP), dtype=bool)
        for r in range(self.R):
            p = self.offsets[r] + np.random.default_rng(r).permutation(self.sizes[r])
            pad[r, :len(p)], valid[r, :len(p)] = p, True
        self.rev_chunks = []
        for a, b in chunks(maxP, reverse_chunk):
            sl = pad[:, a:b]
            self.rev_chunks.append({
                "pos": np.ascontiguousarray(pos[sl]),
                "delta": np.ascontiguousarray(round_up32(delta[sl])),
                "q": tuple(np.ascontiguousarray(np.asarray(allpts[sl][..., i], dtype=np.float32)) for i in range(3)),
                "valid": None if self.equal_sizes else valid[:, a:b].astype(np.float32)})
        self.idx_dtype = np.int16 if self.sizes.max() <= np.iinfo(np.int16).max else np.int32
        self._row_of_node = np.full(self.grid.size, -1, dtype=np.int64)
        # (T, R) each: row t holds every reference's entry at the t-th node built (a row is what one
        # completion point reads, contiguous).
        self._tab_idx = [np.zeros((0, self.R), dtype=self.idx_dtype) for _ in range(self.k)]
        self._tab_L = np.zeros((0, self.R), dtype=np.float32)
        self._tab_D1 = np.zeros((0, self.R), dtype=np.float32)
        self.table_seconds = 0.0

    @property
    def nbytes(self) -> int:
        """Memory of the forward tables, bytes."""
        return int(sum(t.nbytes for t in self._tab_idx) + self._tab_L.nbytes + self._tab_D1.nbytes)

    @property
    def table_nodes(self) -> int:
        """Number of grid nodes with forward tables."""
        return int(self._tab_L.shape[0])

    def ensure_nodes(self, node_ids) -> int:
        """Build the forward tables (every reference's :func:`candidate_table`) at the given grid node ids
        that have none yet. Returns the number of nodes added."""
        ids = np.unique(np.asarray(node_ids, dtype=np.int64))
        new = ids[self._row_of_node[ids] < 0]
        if len(new) == 0:
            return 0
        t0 = time.perf_counter()
        nodes = self.grid.coords(new)
        idx = [np.empty((len(new), self.R), dtype=self.idx_dtype) for _ in range(self.k)]
        L = np.empty((len(new), self.R), dtype=np.float32)
        D1 = np.empty((len(new), self.R), dtype=np.float32)
        for r, tree in enumerate(self.trees):
            ci, L[:, r], D1[:, r] = candidate_table(tree, nodes, self.k, self.cap, self.workers)
            for j in range(self.k):
                idx[j][:, r] = ci[:, j]
        base = self.table_nodes
        self._tab_idx = [np.concatenate([a, b], axis=0) for a, b in zip(self._tab_idx, idx)]
        self._tab_L = np.concatenate([self._tab_L, L], axis=0)
        self._tab_D1 = np.concatenate([self._tab_D1, D1], axis=0)
        self._row_of_node[new] = base + np.arange(len(new))
        self.table_seconds += time.perf_counter() - t0
        return len(new)

    def forward_lower_bounds(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(tight, cheap): (R, M) float64 lower bounds on d(p, Y_r) for ``points`` (M, 3) from the forward
        tables (built as needed), by the kernels of :func:`harness.metrics.mmd.mmd` (exposed for tests)."""
        pts = np.ascontiguousarray(points, dtype=np.float64)
        ids, delta = self.grid.nearest(pts)
        self.ensure_nodes(ids)
        rows = self._row_of_node[ids]
        eps = EPS_REL * max(self.scale, float(np.abs(pts).max()))
        dl = round_up32(delta)
        q = tuple(c[None, :] for c in as_soa(pts))
        shape = (self.R, len(pts))
        off = self.offsets[:-1, None]
        m, t, tmp = (np.empty(shape, np.float32) for _ in range(3))
        for j in range(self.k):
            f = self._tab_idx[j][rows].T + off
            dist(self.soa, f, q, m if j == 0 else t, tmp)
            if j:
                np.minimum(m, t, out=m)
        np.minimum(m, self._tab_L[rows].T - dl[None, :], out=m)
        cheap = self._tab_D1[rows].T - dl[None, :]
        return (finish(m, eps, False).astype(np.float64), finish(cheap, eps, False).astype(np.float64))
