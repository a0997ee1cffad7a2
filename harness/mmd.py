"""Minimal Matching Distance (MMD), exact, with vectorised lower bounds that prune most Chamfer pairs.

Why one module of ~730 lines: the bounds, the reference index and the search are one algorithm. They
share private work buffers, the float32 array layout and the rounding margins that make the pruning
exact (below); split apart, those internals would have to become public API of several modules.

MMD is the shape metric of PCN and PoinTr on KITTI, where no ground truth exists: the Chamfer distance of
a completion to the nearest of a set of reference car shapes (PoinTr's ``KITTI_metric.py``)::

    MMD(X) = min_r CD(Y_r, X),                    reported for a set: the mean over its completions
    CD-L2  = mean_x d(x, Y)^2 + mean_y d(y, X)^2   (form 'l2', PoinTr's ChamferDistanceL2, not halved)
    CD-L1  = (mean_x d(x, Y) + mean_y d(y, X)) / 2 (form 'l1', PCN's code: sqrt of the squared nn distances)

with d(p, S) = min_s |p - s|; exactly :func:`vpcnet.metrics.chamfer` (``l2`` / ``l1``). Clouds are (N, 3)
in the canonical vehicle frame (kitti_io/canonical.py: box centre at the origin, x along the length, y up,
z across, car length 1); nothing here depends on the frame except the default grid spacing, which is in
car lengths. :func:`mmd_brute_force` evaluates every pair (the reference implementation); :func:`mmd`
returns the same values and nearest references while evaluating only a few pairs exactly.

Why the pruning is exact
------------------------
Every pair gets a lower bound ``LB <= CD``; a pair is evaluated exactly (two cKDTree queries, the
brute-force formula) unless its bound exceeds, strictly, the exact value of a pair already evaluated for
that completion. A pruned pair therefore has ``CD >= LB > best`` and cannot be the minimum, nor tie with
it; candidates are evaluated in increasing ``LB`` order and ties of exact values go to the lowest index,
as ``numpy.argmin`` over the brute-force values does. The returned value is the exact evaluation of the
returned pair, computed as :func:`vpcnet.metrics.chamfer` computes it.

The bounds (one-sided nearest-neighbour distances, from *candidate tables* on a grid)
-------------------------------------------------------------------------------------
A regular grid of spacing ``h`` covers the references' bounding box plus a margin. For a cloud S and a
grid node g, a table stores the indices C(g) of the ``k`` points of S nearest g, the nearest distance
D1(g), and L(g), no larger than the distance from g to any point of S outside C(g) (the (k+1)-th nearest
distance; ``cap`` when fewer than k+1 points lie within ``cap`` of g). For a point p with nearest node g
and delta = |p - g|, the triangle inequality gives |p - s| >= |g - s| - delta for every s, hence::

    cheap:  d(p, S) >= D1(g) - delta
    tight:  d(p, S) >= min( min_{c in C(g)} |p - c| ,  L(g) - delta )

The tight bound equals d(p, S) whenever the nearest point is in C(g) and L(g) - delta is not smaller,
which holds for most points near a surface (k = 4, h = 0.02: ~80-95% of the points). Points outside the
grid use its nearest node: delta is large and the bound weak, never wrong. Adding any real point of S to
C(g) keeps the bound valid, which is how slots without a point within ``cap`` are filled.

- forward term d(x, Y_r), x in the completion: tables of every reference at the nodes the completions
  touch, built once and kept in the :class:`ReferenceIndex` (k + 2 arrays of shape (T, R));
- reverse term d(y, X), y in a reference: a table of the completion at the nodes the remaining
  references' points touch, built per completion.

Per point ``max(0, b - eps)`` (squared for 'l2': 0 <= a <= d implies a^2 <= d^2), summed over the points
and divided by their count, bounds each term from below; so does a sum over a subset of the points
divided by the full count, plus the cheap bound for the rest. The search for one completion:
(1) cheap forward bounds of all pairs; (2) the completion's reverse table, cheap reverse bounds, then
tight reverse bounds chunk by chunk; (3) tight forward bounds chunk by chunk; after every pass the
references whose bound exceeds the best exact value so far are dropped, and the one with the smallest
bound is evaluated exactly to tighten ``best`` (an evaluation is abandoned once its exact forward term
plus the reverse bound exceeds ``best``); (4) the survivors are evaluated in increasing bound order
until the next bound exceeds ``best``.

Rounding: bounds are computed in float32 from float32 copies of the coordinates. ``eps = 1e-5 *
max(1, max |coordinate|)`` exceeds the worst float32 error of one bound term (coordinate rounding
2^-24 relative, and a few operations: under 1.5e-6 of the coordinate scale); D1 and L are rounded down
and delta up when stored; the float32 terms are summed in float64 and the bound scaled by (1 - 1e-6),
which covers the rounding of the squares and the float64 rounding of the exact values (~1e-15). A pair
is pruned only when this bound exceeds the best float64 value, so its own float64 value (as brute force
computes it) is strictly larger: the minimum, and the lowest index among exact ties, are those of
brute force.

Cost (results/bench/mmd.md, 2,500 x 1,000 pairs of 1,024 x 2,048 points): building the forward tables
(~1 us per node and reference, cKDTree) and ~50 ms of bounds per completion, with ~2.6 exact evaluations
per completion instead of 1,000.
"""
from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["MMDResult", "Grid", "ReferenceIndex", "mmd", "mmd_brute_force", "chamfer_pair",
           "candidate_table", "one_sided_lower_bounds", "FORMS"]

FORMS = ("l1", "l2")
_SHRINK = 1.0 - 1e-6      # sums of bound terms are scaled by this before they are compared
_EPS_REL = 1e-5           # eps = _EPS_REL * max(1, max |coordinate|), subtracted from every bound term


def _check_form(form: str) -> str:
    if form not in FORMS:
        raise ValueError(f"form must be 'l1' or 'l2', got {form!r}")
    return form


def _clouds(a, name: str) -> list[np.ndarray]:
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


# ------------------------------------------------------------------------------------------------ results


@dataclass
class MMDResult:
    """MMD of a set of completions.

    Attributes:
        values: (n,) float64, per completion min_r CD(Y_r, X) in the chosen form (unscaled; tables
            usually multiply by 1e3).
        nearest: (n,) int64, index of the reference attaining it (lowest index on exact ties).
        pairs_evaluated: pairs whose exact Chamfer evaluation was started (brute force: all).
        pairs_total: n * R.
        form: 'l1' or 'l2'.
        stats: counts and seconds per stage (:func:`mmd`; summed over threads, so CPU-like seconds).
    """

    values: np.ndarray
    nearest: np.ndarray
    pairs_evaluated: int
    pairs_total: int
    form: str = "l2"
    stats: dict = field(default_factory=dict)

    @property
    def mmd(self) -> float:
        """The reported MMD of the set: the mean of ``values``."""
        return float(np.mean(self.values))

    @property
    def pruned_fraction(self) -> float:
        """Share of the pairs never evaluated exactly."""
        return 1.0 - self.pairs_evaluated / self.pairs_total if self.pairs_total else 0.0


def chamfer_pair(pred: np.ndarray, ref: np.ndarray, form: str = "l2", pred_tree: cKDTree | None = None,
                 ref_tree: cKDTree | None = None) -> float:
    """CD of one completion ``pred`` (N, 3) and reference ``ref`` (P, 3), float64, exactly as
    :func:`vpcnet.metrics.chamfer` computes it (same queries, same operations), optionally on trees
    already built from the same float64 arrays."""
    _check_form(form)
    from vpcnet.metrics import chamfer_from_distances

    d_f = (ref_tree or cKDTree(ref)).query(pred, k=1)[0]
    d_r = (pred_tree or cKDTree(pred)).query(ref, k=1)[0]
    cd = chamfer_from_distances(d_f, d_r)
    return cd.l1 if form == "l1" else cd.l2


def mmd_brute_force(completions, references, form: str = "l2", workers: int = 1,
                    return_matrix: bool = False):
    """MMD by evaluating every (completion, reference) pair with :func:`vpcnet.metrics.chamfer`.

    Args:
        completions: (n, N, 3) array or list of (N_i, 3) clouds, canonical frame.
        references: (R, P, 3) array or list of (P_i, 3) clouds, same frame.
        form: 'l2' (PoinTr) or 'l1' (PCN).
        workers: threads over completions (cKDTree releases the GIL).
        return_matrix: also return the (n, R) float64 matrix of all CD values.

    Returns:
        :class:`MMDResult` (nearest = ``argmin`` over the references, first index on ties), and the
        matrix when ``return_matrix``.
    """
    from vpcnet.metrics import chamfer

    _check_form(form)
    comps, refs = _clouds(completions, "completions"), _clouds(references, "references")

    def row(x):
        return [getattr(chamfer(x, y), form) for y in refs]

    if workers > 1:
        with ThreadPoolExecutor(workers) as ex:
            mat = np.array(list(ex.map(row, comps)), dtype=np.float64)
    else:
        mat = np.array([row(x) for x in comps], dtype=np.float64)
    nearest = np.argmin(mat, axis=1).astype(np.int64)
    res = MMDResult(mat[np.arange(len(comps)), nearest], nearest, mat.size, mat.size, form)
    return (res, mat) if return_matrix else res


# ------------------------------------------------------------------------------------------- the bounds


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


def _round_up32(v) -> np.ndarray:
    """float32 values >= the float64 ``v`` (v >= 0)."""
    return (np.asarray(v, dtype=np.float64) * (1.0 + 1e-6)).astype(np.float32)


def _round_down32(v) -> np.ndarray:
    """float32 values <= the float64 ``v`` (v >= 0; +inf stays +inf)."""
    return (np.asarray(v, dtype=np.float64) * _SHRINK).astype(np.float32)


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


def _work() -> _Work:
    if not hasattr(_local, "work"):
        _local.work = _Work()
    return _local.work


def _dist(soa, flat: np.ndarray, q, out: np.ndarray, tmp: np.ndarray) -> np.ndarray:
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


def _finish(terms: np.ndarray, eps: float, square: bool) -> np.ndarray:
    """In place: max(0, terms - eps), squared when ``square``."""
    terms -= np.float32(eps)
    np.maximum(terms, 0, out=terms)
    if square:
        terms *= terms
    return terms


def _soa(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p = np.asarray(points, dtype=np.float32)
    return tuple(np.ascontiguousarray(p[:, a]) for a in range(3))


def one_sided_lower_bounds(points: np.ndarray, cloud: np.ndarray, grid: Grid, k: int = 4,
                           cap: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """The two per-point bounds of the module docstring for ``points`` (M, 3) against ``cloud`` (N, 3),
    from a candidate table of ``cloud`` on ``grid`` and the same kernels :func:`mmd` runs (exposed for
    tests). Returns (tight, cheap), each (M,) float64, already reduced by eps and clipped at 0; both are
    <= d(p, cloud)."""
    pts = np.ascontiguousarray(points, dtype=np.float64)
    cl = np.ascontiguousarray(cloud, dtype=np.float64)
    ids, delta = grid.nearest(pts)
    uniq, inv = np.unique(ids, return_inverse=True)
    inv = inv.ravel()
    nodes = grid.coords(uniq)
    idx, L, D1 = candidate_table(cKDTree(cl), nodes, k, cap)
    eps = _EPS_REL * max(1.0, float(np.abs(pts).max()), float(np.abs(cl).max()), float(np.abs(nodes).max()))
    dl = _round_up32(delta)
    q = _soa(pts)
    soa = _soa(cl)
    m, tmp, t = (np.empty(len(pts), np.float32) for _ in range(3))
    _dist(soa, idx[inv, 0], q, m, tmp)
    for j in range(1, k):
        np.minimum(m, _dist(soa, idx[inv, j], q, t, tmp), out=m)
    np.minimum(m, L[inv] - dl, out=m)
    cheap = D1[inv] - dl
    return (_finish(m, eps, False).astype(np.float64), _finish(cheap, eps, False).astype(np.float64))


# ----------------------------------------------------------------------------------------- the index


class ReferenceIndex:
    """The reference shapes, prepared once for :func:`mmd`: KD-trees, the grid, the forward tables.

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
        completions touch (:meth:`ensure_nodes`, run by :func:`mmd`) and kept for later calls; ``nbytes``
        is their memory: T nodes x R references x (2k + 8) bytes (P <= 32767).
    """

    def __init__(self, references, spacing: float = 0.02, k: int = 4, cap: float = 0.1,
                 margin: float = 0.05, workers: int = 1, reverse_chunk: int = 256,
                 reverse_spacing: float | None = None):
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        reverse_spacing = spacing if reverse_spacing is None else reverse_spacing
        if not (spacing > 0 and reverse_spacing > 0 and cap > 0 and margin >= 0):
            raise ValueError("spacing and cap must be > 0 and margin >= 0")
        self.refs = _clouds(references, "references")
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
        self.soa = _soa(allpts)                # forward candidates: table indices are in tree order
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
        for a, b in _chunks(maxP, reverse_chunk):
            sl = pad[:, a:b]
            self.rev_chunks.append({
                "pos": np.ascontiguousarray(pos[sl]),
                "delta": np.ascontiguousarray(_round_up32(delta[sl])),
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
        tables (built as needed), by the kernels of :func:`mmd` (exposed for tests)."""
        pts = np.ascontiguousarray(points, dtype=np.float64)
        ids, delta = self.grid.nearest(pts)
        self.ensure_nodes(ids)
        rows = self._row_of_node[ids]
        eps = _EPS_REL * max(self.scale, float(np.abs(pts).max()))
        dl = _round_up32(delta)
        q = tuple(c[None, :] for c in _soa(pts))
        shape = (self.R, len(pts))
        off = self.offsets[:-1, None]
        m, t, tmp = (np.empty(shape, np.float32) for _ in range(3))
        for j in range(self.k):
            f = self._tab_idx[j][rows].T + off
            _dist(self.soa, f, q, m if j == 0 else t, tmp)
            if j:
                np.minimum(m, t, out=m)
        np.minimum(m, self._tab_L[rows].T - dl[None, :], out=m)
        cheap = self._tab_D1[rows].T - dl[None, :]
        return (_finish(m, eps, False).astype(np.float64), _finish(cheap, eps, False).astype(np.float64))


# ------------------------------------------------------------------------------------------ the search


def _chunks(n: int, size: int) -> list[tuple[int, int]]:
    return [(a, min(n, a + size)) for a in range(0, n, max(1, size))]


def _suffix(parts: np.ndarray) -> np.ndarray:
    """(R, C) chunk sums -> (R, C + 1): column c holds the sum of chunks c.. (0 in the last column)."""
    out = np.zeros((parts.shape[0], parts.shape[1] + 1))
    out[:, :-1] = np.cumsum(parts[:, ::-1], axis=1)[:, ::-1]
    return out


def _one(ix: ReferenceIndex, x: np.ndarray, form: str, forward_chunk: int) -> tuple[float, int, dict]:
    """Exact MMD of one completion ``x`` (N, 3) float64 against the index (module docstring)."""
    w = _work()
    tm = dict.fromkeys(("forward_cheap_s", "forward_s", "reverse_table_s", "reverse_cheap_s", "reverse_s",
                        "exact_s"), 0.0)
    t_start = time.perf_counter()
    sq = form == "l2"
    N, R, k = len(x), ix.R, ix.k
    eps = _EPS_REL * max(ix.scale, float(np.abs(x).max()))
    xs = x[np.random.default_rng(N).permutation(N)]      # chunks of a shuffled order cover the shape evenly
    ids, delta = ix.grid.nearest(xs)
    rows = ix._row_of_node[ids]
    dl = _round_up32(delta)
    xq = _soa(xs)
    x_tree = cKDTree(x)
    tab_idx, tab_L, tab_D1 = ix._tab_idx, ix._tab_L, ix._tab_D1
    sizes, offsets = ix.sizes, ix.offsets

    done = np.zeros(R, dtype=bool)       # evaluated exactly (or abandoned)
    best, best_i = np.inf, -1
    counts = {"evaluated": 0, "abandoned": 0}
    # Running bounds: forward = (tight sums of the chunks done + cheap sums of the chunks to come) / N,
    # reverse likewise over each reference's P_r points (0 until the reverse pass starts).
    f_tight = np.zeros(R)
    r_tight = np.zeros(R)
    f_rest = np.zeros((R, 1))
    r_rest = np.zeros((R, 1))
    state = {"fc": 0, "rc": 0}

    def lower(A: np.ndarray) -> np.ndarray:
        f = (f_tight[A] + f_rest[A, state["fc"]]) / N
        r = (r_tight[A] + r_rest[A, state["rc"]]) / sizes[A]
        return (f + r if sq else (f + r) / 2) * _SHRINK

    def evaluate(r: int) -> None:
        """Exact CD of reference r (the brute-force formula); abandoned once its exact forward term plus
        its reverse bound exceeds the best value."""
        nonlocal best, best_i
        te = time.perf_counter()
        counts["evaluated"] += 1
        d_f = ix.trees[r].query(x, k=1)[0]
        f = (d_f ** 2).mean() if sq else d_f.mean()
        rb = (r_tight[r] + r_rest[r, state["rc"]]) / sizes[r]
        done[r] = True
        if (f + rb if sq else (f + rb) / 2) * _SHRINK > best:
            counts["abandoned"] += 1
        else:
            d_r = x_tree.query(ix.refs[r], k=1)[0]
            v = float((d_f ** 2).mean() + (d_r ** 2).mean()) if sq else float((d_f.mean() + d_r.mean()) / 2)
            if v < best or (v == best and r < best_i):
                best, best_i = v, r
        tm["exact_s"] += time.perf_counter() - te

    def seed(A: np.ndarray) -> None:
        if len(A):
            r = int(A[int(np.argmin(lower(A)))])
            if not done[r]:
                evaluate(r)

    def keep(A: np.ndarray) -> np.ndarray:
        A = A[lower(A) <= best]
        return A[~done[A]]

    # 1. forward, cheap bound D1 - delta for every pair, by chunks of the completion's points.
    t0 = time.perf_counter()
    fch = _chunks(N, forward_chunk)
    A = np.arange(R)
    cheap = np.empty((R, len(fch)))
    for c, (a, b) in enumerate(fch):
        d = np.take(tab_D1, rows[a:b], axis=0, out=w.get("rowsf", (b - a, R), np.float32), mode="clip")
        d -= dl[a:b, None]
        cheap[:, c] = _finish(d, eps, sq).sum(axis=0, dtype=np.float64)
    f_rest = _suffix(cheap)
    tm["forward_cheap_s"] += time.perf_counter() - t0
    seed(A)
    A = keep(A)

    # 2. reverse: a candidate table of the completion at the grid nodes that the remaining references'
    # points touch, then the cheap bound for every remaining pair and the tight bound chunk by chunk.
    if len(A):
        t0 = time.perf_counter()
        nU = len(ix.rev_nodes)
        mask = np.zeros(nU, dtype=bool)
        for ch in ix.rev_chunks:
            mask[ch["pos"][A].ravel()] = True
        need = np.flatnonzero(mask)
        cidx, cL, cD1 = candidate_table(x_tree, ix.rev_node_xyz[need], k, ix.cap)
        xi = w.get("xi", (k, nU), np.int64)          # read only at the entries in `need`
        xL, xD1 = w.get("xL", (nU,), np.float32), w.get("xD1", (nU,), np.float32)
        xi[:, need], xL[need], xD1[need] = cidx.T, cL, cD1
        x_soa = _soa(x)
        tm["reverse_table_s"] += time.perf_counter() - t0

        t0 = time.perf_counter()
        rcheap = np.zeros((R, len(ix.rev_chunks)))
        for c, ch in enumerate(ix.rev_chunks):
            shape = (len(A), ch["pos"].shape[1])
            g = np.take(ch["pos"], A, axis=0, out=w.get("g", shape, np.int64), mode="clip")
            d = np.take(xD1, g, out=w.get("m", shape, np.float32), mode="clip")
            d -= np.take(ch["delta"], A, axis=0, out=w.get("t", shape, np.float32), mode="clip")
            _finish(d, eps, sq)
            if ch["valid"] is not None:
                d *= ch["valid"][A]
            rcheap[A, c] = d.sum(axis=1, dtype=np.float64)
        r_rest = _suffix(rcheap)
        A = keep(A)
        tm["reverse_cheap_s"] += time.perf_counter() - t0

        t0 = time.perf_counter()
        for c, ch in enumerate(ix.rev_chunks):
            if len(A) == 0:
                break
            shape = (len(A), ch["pos"].shape[1])
            g = np.take(ch["pos"], A, axis=0, out=w.get("g", shape, np.int64), mode="clip")
            q = tuple(np.take(ch["q"][i], A, axis=0, out=w.get(f"q{i}", shape, np.float32), mode="clip")
                      for i in range(3))
            m, t, tmp = (w.get(n, shape, np.float32) for n in ("m", "t", "tmp"))
            fl = w.get("fl", shape, np.int64)
            for j in range(k):
                np.take(xi[j], g, out=fl, mode="clip")
                _dist(x_soa, fl, q, m if j == 0 else t, tmp)
                if j:
                    np.minimum(m, t, out=m)
            np.take(xL, g, out=t, mode="clip")
            t -= np.take(ch["delta"], A, axis=0, out=tmp, mode="clip")
            np.minimum(m, t, out=m)
            _finish(m, eps, sq)
            if ch["valid"] is not None:
                m *= ch["valid"][A]
            r_tight[A] += m.sum(axis=1, dtype=np.float64)
            state["rc"] = c + 1
            A = keep(A)
        tm["reverse_s"] += time.perf_counter() - t0
    seed(A)
    A = keep(A)

    # 3. forward, tight bound, chunk by chunk, dropping references whose bound exceeds the best value.
    t0 = time.perf_counter()
    for c, (a, b) in enumerate(fch):
        if len(A) == 0:
            break
        # Table rows of the chunk's nodes (contiguous), then the remaining references' columns,
        # reference-major so that the coordinate gathers stay inside one reference's points.
        shape = (len(A), b - a)
        rc = rows[a:b]
        off = offsets[A][:, None]
        q = tuple(v[None, a:b] for v in xq)
        m, t, tmp = (w.get(n, shape, np.float32) for n in ("m", "t", "tmp"))
        fl = w.get("fl", shape, np.int64)
        rb = w.get("rowsi", (b - a, R), ix.idx_dtype)
        for j in range(k):
            np.take(tab_idx[j], rc, axis=0, out=rb, mode="clip")
            np.add(rb.T[A], off, out=fl)
            _dist(ix.soa, fl, q, m if j == 0 else t, tmp)
            if j:
                np.minimum(m, t, out=m)
        rl = np.take(tab_L, rc, axis=0, out=w.get("rowsf", (b - a, R), np.float32), mode="clip")
        np.subtract(rl.T[A], dl[None, a:b], out=t)
        np.minimum(m, t, out=m)
        f_tight[A] += _finish(m, eps, sq).sum(axis=1, dtype=np.float64)
        state["fc"] = c + 1
        A = keep(A)
    tm["forward_s"] += time.perf_counter() - t0
    seed(A)
    A = keep(A)

    # 4. exact evaluations in increasing bound order while the bound does not exceed the best value.
    if len(A):
        lb = lower(A)
        for i in np.argsort(lb, kind="stable"):
            if lb[i] > best:
                break
            if not done[A[i]]:
                evaluate(int(A[i]))
    tm["total_s"] = time.perf_counter() - t_start
    tm.update(counts)
    return best, best_i, tm


def mmd(completions, index: ReferenceIndex, form: str = "l2", workers: int = 1,
        forward_chunk: int = 128) -> MMDResult:
    """Exact MMD of completions against the references of ``index`` (module docstring).

    Args:
        completions: (n, N, 3) array or list of (N_i, 3) clouds, canonical frame (car length 1).
        index: the :class:`ReferenceIndex` of the references (its forward tables grow to cover the grid
            nodes these completions touch and are kept for later calls).
        form: 'l2' (PoinTr's ChamferDistanceL2) or 'l1' (PCN's CD-L1).
        workers: threads over completions (the numpy kernels and cKDTree queries release the GIL);
            the result does not depend on it.
        forward_chunk: completion points per forward pass between prunings (speed only).

    Returns:
        :class:`MMDResult`: per-completion values and nearest-reference indices equal to
        :func:`mmd_brute_force` (lowest index on exact ties), the number of exact evaluations, and
        ``stats``: thread-seconds per stage summed over completions, wall seconds of the forward tables
        and of the search, table nodes and bytes.
    """
    _check_form(form)
    comps = _clouds(completions, "completions")
    t0 = time.perf_counter()
    before = index.table_seconds
    added = index.ensure_nodes(np.concatenate([index.grid.nearest(c)[0] for c in comps]))
    t_table = time.perf_counter() - t0
    t1 = time.perf_counter()
    if workers > 1:
        with ThreadPoolExecutor(workers) as ex:
            out = list(ex.map(lambda c: _one(index, c, form, forward_chunk), comps))
    else:
        out = [_one(index, c, form, forward_chunk) for c in comps]
    t_search = time.perf_counter() - t1
    values = np.array([o[0] for o in out], dtype=np.float64)
    nearest = np.array([o[1] for o in out], dtype=np.int64)
    stats = {key: float(sum(o[2][key] for o in out)) for key in out[0][2]}
    stats.update({"forward_table_wall_s": t_table, "forward_table_kd_s": index.table_seconds - before,
                  "forward_table_nodes_added": added, "forward_table_nodes": index.table_nodes,
                  "forward_table_bytes": index.nbytes, "search_wall_s": t_search, "workers": workers})
    return MMDResult(values, nearest, int(stats["evaluated"]), len(comps) * index.R, form, stats)
