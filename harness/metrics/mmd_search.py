"""The search of the exact MMD for one completion (:mod:`harness.metrics.mmd`, whose docstring gives the four steps
and why the pruning is exact): bounds pass by pass, pruning after each, then exact evaluations.
"""
from __future__ import annotations

import time

import numpy as np
from scipy.spatial import cKDTree

from harness.metrics.mmd_bounds import EPS_REL, SHRINK, as_soa, candidate_table, dist, finish, round_up32, work
from harness.metrics.mmd_index import ReferenceIndex, chunks


def _suffix(parts: np.ndarray) -> np.ndarray:
    """(R, C) chunk sums -> (R, C + 1): column c holds the sum of chunks c.. (0 in the last column)."""
    out = np.zeros((parts.shape[0], parts.shape[1] + 1))
    out[:, :-1] = np.cumsum(parts[:, ::-1], axis=1)[:, ::-1]
    return out


class _Search:
    """The search state of one completion ``x`` (N, 3) float64 against the index: the running bounds, the
    best exact value and its reference, per-stage seconds and counts.

    Running bounds: forward = (tight sums of the chunks done + cheap sums of the chunks to come) / N,
    reverse likewise over each reference's P_r points (0 until the reverse pass starts). ``A`` in the
    steps is the (m,) int array of the references still in the running.
    """

    def __init__(self, ix: ReferenceIndex, x: np.ndarray, form: str, forward_chunk: int):
        self.ix, self.x, self.w = ix, x, work()
        self.tm = dict.fromkeys(("forward_cheap_s", "forward_s", "reverse_table_s", "reverse_cheap_s",
                                 "reverse_s", "exact_s"), 0.0)
        self.sq = form == "l2"
        N, R = len(x), ix.R
        self.N = N
        self.eps = EPS_REL * max(ix.scale, float(np.abs(x).max()))
        xs = x[np.random.default_rng(N).permutation(N)]   # chunks of a shuffled order cover the shape evenly
        ids, delta = ix.grid.nearest(xs)
        self.rows = ix._row_of_node[ids]
        self.dl = round_up32(delta)
        self.xq = as_soa(xs)
        self.x_tree = cKDTree(x)
        self.fch = chunks(N, forward_chunk)
        self.done = np.zeros(R, dtype=bool)       # evaluated exactly (or abandoned)
        self.best, self.best_i = np.inf, -1
        self.counts = {"evaluated": 0, "abandoned": 0}
        self.f_tight = np.zeros(R)
        self.r_tight = np.zeros(R)
        self.f_rest = np.zeros((R, 1))
        self.r_rest = np.zeros((R, 1))
        self.fc = self.rc = 0                     # forward / reverse chunks whose tight bound is summed

    def lower(self, A: np.ndarray) -> np.ndarray:
        f = (self.f_tight[A] + self.f_rest[A, self.fc]) / self.N
        r = (self.r_tight[A] + self.r_rest[A, self.rc]) / self.ix.sizes[A]
        return (f + r if self.sq else (f + r) / 2) * SHRINK

    def evaluate(self, r: int) -> None:
        """Exact CD of reference r (the brute-force formula); abandoned once its exact forward term plus
        its reverse bound exceeds the best value."""
        te = time.perf_counter()
        sq, ix = self.sq, self.ix
        self.counts["evaluated"] += 1
        d_f = ix.trees[r].query(self.x, k=1)[0]
        f = (d_f ** 2).mean() if sq else d_f.mean()
        rb = (self.r_tight[r] + self.r_rest[r, self.rc]) / ix.sizes[r]
        self.done[r] = True
        if (f + rb if sq else (f + rb) / 2) * SHRINK > self.best:
            self.counts["abandoned"] += 1
        else:
            d_r = self.x_tree.query(ix.refs[r], k=1)[0]
            v = float((d_f ** 2).mean() + (d_r ** 2).mean()) if sq else float((d_f.mean() + d_r.mean()) / 2)
            if v < self.best or (v == self.best and r < self.best_i):
                self.best, self.best_i = v, r
        self.tm["exact_s"] += time.perf_counter() - te

    def seed(self, A: np.ndarray) -> None:
        """Evaluate the reference of ``A`` with the smallest bound (to tighten ``best``)."""
        if len(A):
            r = int(A[int(np.argmin(self.lower(A)))])
            if not self.done[r]:
                self.evaluate(r)

    def keep(self, A: np.ndarray) -> np.ndarray:
        """``A`` less the references whose bound exceeds ``best`` and those already evaluated."""
        A = A[self.lower(A) <= self.best]
        return A[~self.done[A]]

    def forward_cheap(self) -> np.ndarray:
        """Step 1: the cheap forward bound D1 - delta of every pair, by chunks of the completion's points.
        Returns every reference index, (R,)."""
        t0 = time.perf_counter()
        ix, w, rows, dl = self.ix, self.w, self.rows, self.dl
        R = ix.R
        A = np.arange(R)
        cheap = np.empty((R, len(self.fch)))
        for c, (a, b) in enumerate(self.fch):
            d = np.take(ix._tab_D1, rows[a:b], axis=0, out=w.get("rowsf", (b - a, R), np.float32), mode="clip")
            d -= dl[a:b, None]
            cheap[:, c] = finish(d, self.eps, self.sq).sum(axis=0, dtype=np.float64)
        self.f_rest = _suffix(cheap)
        self.tm["forward_cheap_s"] += time.perf_counter() - t0
        return A

    def reverse_table(self, A: np.ndarray) -> None:
        """Step 2a: a candidate table of the completion at the grid nodes that the points of the references
        ``A`` touch, in work buffers indexed by the index's compact reverse node numbers."""
        t0 = time.perf_counter()
        ix, w, k = self.ix, self.w, self.ix.k
        nU = len(ix.rev_nodes)
        mask = np.zeros(nU, dtype=bool)
        for ch in ix.rev_chunks:
            mask[ch["pos"][A].ravel()] = True
        need = np.flatnonzero(mask)
        cidx, cL, cD1 = candidate_table(self.x_tree, ix.rev_node_xyz[need], k, ix.cap)
        self.xi = w.get("xi", (k, nU), np.int64)          # read only at the entries in `need`
        self.xL, self.xD1 = w.get("xL", (nU,), np.float32), w.get("xD1", (nU,), np.float32)
        self.xi[:, need], self.xL[need], self.xD1[need] = cidx.T, cL, cD1
        self.x_soa = as_soa(self.x)
        self.tm["reverse_table_s"] += time.perf_counter() - t0

    def reverse_cheap(self, A: np.ndarray) -> np.ndarray:
        """Step 2b: the cheap reverse bound of every pair of ``A``; returns the references kept."""
        t0 = time.perf_counter()
        ix, w, R = self.ix, self.w, self.ix.R
        rcheap = np.zeros((R, len(ix.rev_chunks)))
        for c, ch in enumerate(ix.rev_chunks):
            shape = (len(A), ch["pos"].shape[1])
            g = np.take(ch["pos"], A, axis=0, out=w.get("g", shape, np.int64), mode="clip")
            d = np.take(self.xD1, g, out=w.get("m", shape, np.float32), mode="clip")
            d -= np.take(ch["delta"], A, axis=0, out=w.get("t", shape, np.float32), mode="clip")
            finish(d, self.eps, self.sq)
            if ch["valid"] is not None:
                d *= ch["valid"][A]
            rcheap[A, c] = d.sum(axis=1, dtype=np.float64)
        self.r_rest = _suffix(rcheap)
        A = self.keep(A)
        self.tm["reverse_cheap_s"] += time.perf_counter() - t0
        return A

    def reverse_tight(self, A: np.ndarray) -> np.ndarray:
        """Step 2c: the tight reverse bound chunk by chunk, pruning after each; returns the references kept."""
        t0 = time.perf_counter()
        ix, w, k, xi, xL = self.ix, self.w, self.ix.k, self.xi, self.xL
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
                dist(self.x_soa, fl, q, m if j == 0 else t, tmp)
                if j:
                    np.minimum(m, t, out=m)
            np.take(xL, g, out=t, mode="clip")
            t -= np.take(ch["delta"], A, axis=0, out=tmp, mode="clip")
            np.minimum(m, t, out=m)
            finish(m, self.eps, self.sq)
            if ch["valid"] is not None:
                m *= ch["valid"][A]
            self.r_tight[A] += m.sum(axis=1, dtype=np.float64)
            self.rc = c + 1
            A = self.keep(A)
        self.tm["reverse_s"] += time.perf_counter() - t0
        return A

    def forward_tight(self, A: np.ndarray) -> np.ndarray:
        """Step 3: the tight forward bound chunk by chunk, pruning after each; returns the references kept."""
        t0 = time.perf_counter()
        ix, w, k, R, dl = self.ix, self.w, self.ix.k, self.ix.R, self.dl
        for c, (a, b) in enumerate(self.fch):
            if len(A) == 0:
                break
            # Table rows of the chunk's nodes (contiguous), then the remaining references' columns,
            # reference-major so that the coordinate gathers stay inside one reference's points.
            shape = (len(A), b - a)
            rc = self.rows[a:b]
            off = ix.offsets[A][:, None]
            q = tuple(v[None, a:b] for v in self.xq)
            m, t, tmp = (w.get(n, shape, np.float32) for n in ("m", "t", "tmp"))
            fl = w.get("fl", shape, np.int64)
            rb = w.get("rowsi", (b - a, R), ix.idx_dtype)
            for j in range(k):
                np.take(ix._tab_idx[j], rc, axis=0, out=rb, mode="clip")
                np.add(rb.T[A], off, out=fl)
                dist(ix.soa, fl, q, m if j == 0 else t, tmp)
                if j:
                    np.minimum(m, t, out=m)
            rl = np.take(ix._tab_L, rc, axis=0, out=w.get("rowsf", (b - a, R), np.float32), mode="clip")
            np.subtract(rl.T[A], dl[None, a:b], out=t)
            np.minimum(m, t, out=m)
            self.f_tight[A] += finish(m, self.eps, self.sq).sum(axis=1, dtype=np.float64)
            self.fc = c + 1
            A = self.keep(A)
        self.tm["forward_s"] += time.perf_counter() - t0
        return A

    def exact_in_order(self, A: np.ndarray) -> None:
        """Step 4: exact evaluations in increasing bound order while the bound does not exceed ``best``."""
        if len(A):
            lb = self.lower(A)
            for i in np.argsort(lb, kind="stable"):
                if lb[i] > self.best:
                    break
                if not self.done[A[i]]:
                    self.evaluate(int(A[i]))


def one(ix: ReferenceIndex, x: np.ndarray, form: str, forward_chunk: int) -> tuple[float, int, dict]:
    """Exact MMD of one completion ``x`` (N, 3) float64 against the index (:mod:`harness.metrics.mmd` docstring):
    (value, nearest reference, seconds per stage and counts)."""
    t_start = time.perf_counter()
    s = _Search(ix, x, form, forward_chunk)
    A = s.forward_cheap()
    s.seed(A)
    A = s.keep(A)
    if len(A):
        s.reverse_table(A)
        A = s.reverse_cheap(A)
        A = s.reverse_tight(A)
    s.seed(A)
    A = s.keep(A)
    A = s.forward_tight(A)
    s.seed(A)
    A = s.keep(A)
    s.exact_in_order(A)
    tm = s.tm
    tm["total_s"] = time.perf_counter() - t_start
    tm.update(s.counts)
    return s.best, s.best_i, tm
