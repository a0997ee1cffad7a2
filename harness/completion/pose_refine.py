"""Box refinement from a completion: the per-box numbers of ``harness pose`` (:mod:`harness.protocols.pose` runs them).

A box first estimated from the partial points alone is refined with a completion (:func:`refine_box`):

1. complete the crop in the current box (the caller's ``complete_fn``; :mod:`harness.protocols.pose` uses
   :func:`harness.completion.completer.complete_cached`, whose cache key holds the box, so every iteration's box has
   its own entry);
2. align the completion to the partial points (:func:`align_completion`): from each of a few starting
   yaw offsets about the box's vertical axis (``yaw_offsets_deg``, each also turned by 180 deg when
   ``flip``), a 4-DoF point-to-point ICP (rotation about z, translation in x and y, and in z when
   ``z_dof``) that moves the completion onto the partial points: the project's one yaw-constrained ICP,
   :func:`harness.geometry.yaw_icp.yaw_icp`, registers the partial points onto the completion from every start
   at once (each partial point matched to its nearest completion point, matches longer than ``max_corr``
   metres ignored, the Gauss-Newton step solved again, ``icp_iterations`` times at most, a start stopping when
   its step is below ``tol``), and the inverse of its estimate moves the completion;
3. score every start's result by a criterion that uses no label:
   ``mean_i min(d_i, cap) + free_space_weight * s_free``, where ``d_i`` is the distance from partial
   point i to the moved completion (the one-sided fit) and ``s_free`` is the share of moved completion
   points that lie in **observed free space**: in front of a return of the crop (more than
   ``free_space_margin`` metres nearer the sensor than every return in the 3 x 3 angular cells of
   ``free_space_cell_deg`` degrees around it), i.e. where the laser saw through it. The
   one-sided fit alone cannot tell a car that stands behind its returns from one that stands in front
   of them; the free-space term does. The lowest score wins (ties: the first start);
4. move the box by the winning rigid motion (sizes unchanged), and repeat from 1, ``iterations`` times.

Crops with fewer than ``min_align_points`` points keep the starting box (noted). Every length is in
metres, every frame the velodyne frame (the sensor at the origin). Nothing here reads a drive or writes
a file.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from harness.geometry.yaw_icp import yaw_icp
from kitti_io.boxes import Box, yaw_matrix
from kitti_io.errors import SettingError

__all__ = ["ALIGN_SOLVER", "RefineParams", "align_completion", "move_about", "free_space_share", "refine_step",
           "refine_box"]


#: The solver behind :func:`align_completion`, in every fitted method's fingerprint, so that a completion cache made
#: by another solver is not reused: ``yaw_icp`` since 2026-12-25 (before it, a closed-form point-to-point step).
ALIGN_SOLVER = "harness.geometry.yaw_icp"


@dataclass(frozen=True)
class RefineParams:
    """Settings of the refinement (:func:`refine_box`); lengths in metres, angles in degrees.

    Chosen on ``sim_00`` only (docs: the summary of a run states them).

    Attributes:
        iterations: complete-align-update rounds.
        yaw_offsets_deg: the starting yaw offsets of the search, about the box's vertical axis.
        flip: also start from every offset + 180 deg (the front/back ambiguity of a fitted box).
        icp_iterations: at most this many ICP steps per start.
        max_corr: matches (partial point -> nearest completion point) longer than this are left out of
            the fit.
        cap: each partial point's distance is capped at this in the criterion (outliers count as cap).
        z_dof: let the alignment move the box vertically too (else x, y and yaw only).
        free_space_weight: metres of criterion per unit of free-space share.
        free_space_cell_deg: angular cell of the free-space test (azimuth and elevation).
        free_space_margin: a completion point counts as seen-through when it lies more than this nearer
            the sensor than every return of its 3 x 3 cells.
        max_points: partial points used in the ICP fit (a fixed random subset, seed 0, when more).
        min_align_points: crops with fewer points keep the starting box.
        tol: an ICP start stops when its step moves it less than this (metres, and radians of yaw).
    """

    iterations: int = 2
    yaw_offsets_deg: tuple[float, ...] = (-10.0, -5.0, 0.0, 5.0, 10.0)
    flip: bool = True
    icp_iterations: int = 20
    max_corr: float = 0.5
    cap: float = 0.5
    z_dof: bool = False
    free_space_weight: float = 1.0
    free_space_cell_deg: float = 0.5
    free_space_margin: float = 0.2
    max_points: int = 512
    min_align_points: int = 10
    tol: float = 1e-4

    def __post_init__(self) -> None:
        """Raises :class:`kitti_io.errors.SettingError` naming the bad setting as ``harness pose`` spells it
        (``--iterations``, ``--yaw-offsets``, ``--free-space-cell``, ...)."""
        for name in ("iterations", "icp_iterations"):
            v = getattr(self, name)
            if v < 1:
                raise SettingError(f"{{}} must be >= 1, got {v}", name)
        if not self.yaw_offsets_deg:
            raise SettingError("{} is empty: give one or more starting offsets", "yaw_offsets_deg=yaw_offsets")
        for name in ("max_corr", "cap", "free_space_cell_deg=free_space_cell"):
            v = getattr(self, name.split("=")[0])
            if not v > 0:
                raise SettingError(f"{{}} must be > 0, got {v}", name)
        for name in ("free_space_weight", "free_space_margin"):
            v = getattr(self, name)
            if not v >= 0:
                raise SettingError(f"{{}} must be >= 0, got {v}", name)
        for name in ("max_points", "min_align_points"):
            v = getattr(self, name)
            if v < 3:
                raise SettingError(f"{{}} must be >= 3, got {v}", name)

    def starts_deg(self) -> np.ndarray:
        """(K,) the starting yaw offsets in degrees: the offsets, then (``flip``) each + 180."""
        base = np.asarray(self.yaw_offsets_deg, dtype=np.float64)
        return np.concatenate([base, base + 180.0]) if self.flip else base

    def describe(self) -> str:
        """One sentence for the summary."""
        offs = ", ".join(f"{v:g}" for v in self.yaw_offsets_deg)
        return (f"{self.iterations} rounds of complete-align-update; starts at yaw offsets {{{offs}}} deg"
                + (" and each + 180 deg" if self.flip else "")
                + f"; 4-DoF point-to-point ICP (yaw, x, y{', z' if self.z_dof else ''}), at most "
                  f"{self.icp_iterations} steps, matches > {self.max_corr:g} m ignored, at most "
                  f"{self.max_points} partial points; criterion = mean partial-to-completion distance capped at "
                  f"{self.cap:g} m + {self.free_space_weight:g} m x share of completion points in observed free "
                  f"space ({self.free_space_cell_deg:g} deg cells, margin {self.free_space_margin:g} m); crops with "
                  f"< {self.min_align_points} points keep the start box; sizes never change")


# ------------------------------------------------------------------------------------ the alignment


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


class _FreeSpace:
    """The nearest return over the 3 x 3 angular cells around each cell of a crop, for the free-space test."""

    def __init__(self, points: np.ndarray, cell_deg: float):
        p = np.asarray(points, dtype=np.float64)[:, :3]
        self.cell = np.radians(cell_deg)
        self.az0 = float(np.arctan2(p[:, 1].mean(), p[:, 0].mean()))  # azimuths relative to the crop's mean
        r, ia, ie = self._cells(p)
        keys, rr = [], []
        for da in (-1, 0, 1):
            for de in (-1, 0, 1):
                keys.append(self._key(ia + da, ie + de))
                rr.append(r)
        keys, rr = np.concatenate(keys), np.concatenate(rr)
        order = np.lexsort((rr, keys))
        keys, rr = keys[order], rr[order]
        first = np.r_[True, keys[1:] != keys[:-1]]
        self.keys, self.min_range = keys[first], rr[first]  # sorted unique keys, the smallest range of each

    @staticmethod
    def _key(ia, ie):
        return (ia.astype(np.int64) + (1 << 20)) * (1 << 21) + (ie.astype(np.int64) + (1 << 20))

    def _cells(self, p):
        r = np.linalg.norm(p, axis=1)
        az = _wrap(np.arctan2(p[:, 1], p[:, 0]) - self.az0)
        el = np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1]))
        return r, np.floor(az / self.cell), np.floor(el / self.cell)

    def share(self, q: np.ndarray, margin: float) -> float:
        """Share of the points ``q`` (M, 3) lying more than ``margin`` nearer the sensor than every return
        of the 3 x 3 cells around theirs (0 when ``q`` is empty; points of cells without returns never count)."""
        if len(q) == 0:
            return 0.0
        r, ia, ie = self._cells(q)
        k = self._key(ia, ie)
        i = np.clip(np.searchsorted(self.keys, k), 0, len(self.keys) - 1)
        hit = self.keys[i] == k
        return float(np.mean(hit & (r < self.min_range[i] - margin)))


def free_space_share(points: np.ndarray, completion: np.ndarray, cell_deg: float = 0.5, margin: float = 0.2) -> float:
    """Share of ``completion`` points (M, 3) that the crop's returns ``points`` (N, >=3) show to be free
    space: more than ``margin`` metres nearer the sensor (the origin) than every return in the 3 x 3
    angular cells (``cell_deg`` degrees of azimuth and elevation) around theirs, so that each of those
    laser rays passed through the completion before it hit anything. Velodyne frame."""
    return _FreeSpace(points, cell_deg).share(np.asarray(completion, dtype=np.float64)[:, :3], margin)


def _subset(p: np.ndarray, n: int) -> np.ndarray:
    if len(p) <= n:
        return p
    idx = np.sort(np.random.default_rng(0).choice(len(p), n, replace=False))
    return p[idx]


def move_about(c: np.ndarray, pivot: np.ndarray, theta: float, t: np.ndarray) -> np.ndarray:
    """``R(theta) (c - pivot) + pivot + t`` for points ``c`` (M, 3)."""
    return (c - pivot) @ yaw_matrix(theta).T + pivot + t


def align_completion(points: np.ndarray, completion: np.ndarray, pivot: np.ndarray, params: RefineParams) -> dict:
    """The rigid 4-DoF motion that best puts ``completion`` onto ``points`` by :class:`RefineParams`' search.

    The motion is ``x -> R_z(theta) (x - pivot) + pivot + t``.

    Args:
        points: (N >= 3, >=3) the partial points, velodyne frame.
        completion: (M, 3) the completion, velodyne frame.
        pivot: (3,) the point the yaw turns about (the box's geometric centre).

    Returns:
        ``{"theta": radians, "t": (3,), "criterion", "fit": the capped mean distance, "free_space": share,
        "start_deg": the winning start offset, "criteria": (K,) every start's criterion}``.
    """
    p_all = np.asarray(points, dtype=np.float64)[:, :3]
    p = _subset(p_all, params.max_points)
    comp = np.asarray(completion, dtype=np.float64)[:, :3]
    pivot = np.asarray(pivot, dtype=np.float64).reshape(3)
    # The partial points are registered onto the completion (one tree of the completion, every start at once):
    # start k takes the points back into the completion's frame by -theta_k about the pivot.
    starts = np.radians(params.starts_deg())
    K = len(starts)
    T0 = np.tile(np.eye(4), (K, 1, 1))
    for k, th in enumerate(starts):
        R0 = yaw_matrix(-th)
        T0[k, :3, :3] = R0
        T0[k, :3, 3] = pivot - R0 @ pivot
    T = yaw_icp(p, comp, T0, params.max_corr, params.icp_iterations, z=params.z_dof, tol=params.tol,
                tree=cKDTree(comp))
    # The completion's motion is the inverse, x -> R(theta) (x - t_T): theta = -yaw of T and
    # t = R(theta) pivot - pivot - R(theta) t_T.
    theta = -np.arctan2(T[:, 1, 0], T[:, 0, 0])
    t = np.empty((K, 3))
    for k in range(K):
        Rk = yaw_matrix(theta[k])
        t[k] = Rk @ pivot - pivot - Rk @ T[k, :3, 3]
    fs = _FreeSpace(p_all, params.free_space_cell_deg)
    fit = np.empty(K)
    free = np.empty(K)
    for k in range(K):
        moved = move_about(comp, pivot, theta[k], t[k])
        fit[k] = float(np.minimum(cKDTree(moved).query(p_all, k=1)[0], params.cap).mean())
        free[k] = fs.share(moved, params.free_space_margin)
    crit = fit + params.free_space_weight * free
    best = int(np.argmin(crit))
    return {"theta": float(theta[best]), "t": t[best].copy(), "criterion": float(crit[best]), "fit": float(fit[best]),
            "free_space": float(free[best]), "start_deg": float(params.starts_deg()[best]), "criteria": crit}


def refine_step(points: np.ndarray, completion: np.ndarray, box: Box, params: RefineParams) -> tuple[Box, dict]:
    """One round: align ``completion`` (made in ``box``) to ``points`` and move ``box`` by the same motion.

    The yaw turns about the box's vertical axis, so the new box is
    ``(x + t_x, y + t_y, z + t_z, l, w, h, yaw + theta)`` (sizes unchanged; yaw wrapped to [-pi, pi)).
    Returns the new box and :func:`align_completion`'s dict.
    """
    res = align_completion(points, completion, box.center, params)
    th, t = res["theta"], res["t"]
    new = Box(box.x + float(t[0]), box.y + float(t[1]), box.z + float(t[2]), box.l, box.w, box.h,
              float(_wrap(box.yaw + th)))
    return new, res


def refine_box(points: np.ndarray, start: Box, complete_fn: Callable[[np.ndarray, Box], np.ndarray],
               params: RefineParams | None = None) -> tuple[Box, dict]:
    """Refine ``start`` with completions (the module doc, steps 1-4).

    Args:
        points: (N, >=3) the crop's partial points, velodyne frame.
        start: the starting box (velodyne frame; its sizes are kept).
        complete_fn: ``(points (N, 3), box) -> (M, 3)`` the completion made in ``box``, velodyne frame.
        params: :class:`RefineParams` (default settings when None).

    Returns:
        ``(box, diagnostics)``: diagnostics ``{"iterations", "criterion", "fit", "free_space", "history":
        [per round: box as 7 numbers, criterion, start_deg], "note"}``; with fewer than
        ``params.min_align_points`` points the start box comes back with 0 iterations and a note.
    """
    params = params or RefineParams()
    p = np.asarray(points, dtype=np.float64)[:, :3]
    if len(p) < params.min_align_points:
        return start, {"iterations": 0, "criterion": float("nan"), "fit": float("nan"), "free_space": float("nan"),
                       "history": [], "note": f"{len(p)} points < {params.min_align_points}: start box kept"}
    box, hist, res = start, [], {}
    for _ in range(params.iterations):
        box, res = refine_step(p, complete_fn(p, box), box, params)
        hist.append({"box": box.as_array().tolist(), "criterion": res["criterion"], "start_deg": res["start_deg"]})
    return box, {"iterations": len(hist), "criterion": res["criterion"], "fit": res["fit"],
                 "free_space": res["free_space"], "history": hist, "note": ""}
