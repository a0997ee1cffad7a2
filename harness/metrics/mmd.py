"""Minimal Matching Distance (MMD), exact, with vectorised lower bounds that prune most Chamfer pairs.

Code: this module holds the API (:func:`mmd`, :func:`mmd_brute_force`, :func:`chamfer_pair`,
:class:`MMDResult`) and the derivation below; :mod:`harness.metrics.mmd_bounds` the grid, the candidate tables, the
float32 kernels and the rounding margins; :mod:`harness.metrics.mmd_index` the :class:`ReferenceIndex`;
:mod:`harness.metrics.mmd_search` the search for one completion. Every public name is importable from here. The
three share private work buffers, the float32 array layout and the rounding margins that make the pruning
exact (below): private names of the ``harness.metrics.mmd*`` modules, not API.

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

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from harness.metrics.mmd_bounds import Grid, candidate_table, clouds, one_sided_lower_bounds
from harness.metrics.mmd_index import ReferenceIndex
from harness.metrics.mmd_search import one

__all__ = ["MMDResult", "Grid", "ReferenceIndex", "mmd", "mmd_brute_force", "chamfer_pair",
           "candidate_table", "one_sided_lower_bounds", "FORMS"]

FORMS = ("l1", "l2")


def _check_form(form: str) -> str:
    if form not in FORMS:
        raise ValueError(f"form must be 'l1' or 'l2', got {form!r}")
    return form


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
    comps, refs = clouds(completions, "completions"), clouds(references, "references")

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


# -------------------------------------------------------------------------------------- the pruned search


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
    comps = clouds(completions, "completions")
    t0 = time.perf_counter()
    before = index.table_seconds
    added = index.ensure_nodes(np.concatenate([index.grid.nearest(c)[0] for c in comps]))
    t_table = time.perf_counter() - t0
    t1 = time.perf_counter()
    if workers > 1:
        with ThreadPoolExecutor(workers) as ex:
            out = list(ex.map(lambda c: one(index, c, form, forward_chunk), comps))
    else:
        out = [one(index, c, form, forward_chunk) for c in comps]
    t_search = time.perf_counter() - t1
    values = np.array([o[0] for o in out], dtype=np.float64)
    nearest = np.array([o[1] for o in out], dtype=np.int64)
    stats = {key: float(sum(o[2][key] for o in out)) for key in out[0][2]}
    stats.update({"forward_table_wall_s": t_table, "forward_table_kd_s": index.table_seconds - before,
                  "forward_table_nodes_added": added, "forward_table_nodes": index.table_nodes,
                  "forward_table_bytes": index.nbytes, "search_wall_s": t_search, "workers": workers})
    return MMDResult(values, nearest, int(stats["evaluated"]), len(comps) * index.R, form, stats)
