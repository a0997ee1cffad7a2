"""The one yaw-constrained ICP of the project: a turn about the vertical axis and a translation, from many starts.

Every solver that must not tilt a vehicle uses it: the scan-to-model and ``--icp yaw`` / ``global`` registration
(:mod:`harness.protocols.scan_to_model`, one start per call and a schedule of gates there) and the fit of a
completion to its crop's points (:func:`harness.completion.pose_refine.align_completion`: ``template_fit``,
``NAME+fit``, ``NAME+align`` and ``harness pose``'s refinement, many starts at once). A ground vehicle seen by an
upright sensor turns about the vertical axis only, and a full rigid ICP on a partial scan is free to tilt it.

Written by hand, not taken from Open3D: ``registration_icp`` estimates six degrees of freedom (or a full
rotation with point-to-plane) and has no way to hold the roll and pitch at zero; the constrained least squares is a
few lines of numpy.
"""
from __future__ import annotations

import numpy as np

__all__ = ["yaw_icp", "robust_weights", "yaw_rotation"]


def yaw_rotation(deg: float) -> np.ndarray:
    """(3, 3) rotation by ``deg`` degrees about the vertical (z) axis."""
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def robust_weights(r: np.ndarray, kernel: str, k: float) -> np.ndarray:
    """IRLS weights of residuals ``r`` (metres): Tukey ``(1 - (r/k)^2)^2`` inside k, Huber ``min(1, k/|r|)``,
    else (``'none'``) ones."""
    a = np.abs(r)
    if kernel == "tukey":
        return np.where(a < k, (1.0 - (a / k) ** 2) ** 2, 0.0)
    if kernel == "huber":
        return np.where(a <= k, 1.0, k / np.maximum(a, 1e-300))
    return np.ones_like(a)


def yaw_icp(src: np.ndarray, tgt: np.ndarray, T0: np.ndarray, gate: float, max_iter: int, *,
            tgt_normals: np.ndarray | None = None, kernel: str = "none", k: float = 1.0, yaw: bool = True,
            z: bool = True, tol: float = 1e-9, tree=None) -> np.ndarray:
    """Yaw-constrained ICP of ``src`` (N, 3) onto ``tgt`` (M, 3), Gauss-Newton / IRLS, from each start of ``T0``.

    Each iteration, for every start still running: the nearest target point of every moved source point (scipy
    ``cKDTree``; one query for all starts), pairs within ``gate`` kept; residuals point-to-plane ``n . (p - q)``
    when ``tgt_normals`` (M, 3) is given, else the point-to-point vector ``p - q``; robust weights of ``kernel``
    with parameter ``k`` (:func:`robust_weights`; the vector norm for point-to-point); the increment
    ``(dx, dy, dz, dyaw)`` about the moved source's centroid solved by least squares (``numpy.linalg.lstsq`` with
    ``rcond=1e-6``, minimum norm: no motion along directions the data leave free), the whole increment scaled down
    so that its translation is at most ``gate``. A start stops after ``max_iter`` iterations, when fewer than 3
    pairs remain, when every weight is 0, or when the increment is below ``tol`` (metres in every axis, and
    radians). ``yaw=False`` estimates the translation only (the start's rotation is kept); ``z=False`` holds the
    height (no vertical translation). Each start runs exactly as it would alone.

    Args:
        T0: (4, 4) one start, or (K, 4, 4) K starts.
        tree: a ``cKDTree`` of ``tgt`` to reuse (built here when None).

    Returns:
        The estimate(s), the shape of ``T0``: the motion taking ``src`` onto ``tgt``.
    """
    from scipy.spatial import cKDTree

    src = np.asarray(src, dtype=np.float64)
    tgt = np.asarray(tgt, dtype=np.float64)
    T0 = np.asarray(T0, dtype=np.float64)
    single = T0.ndim == 2
    starts = T0[None] if single else T0
    tree = cKDTree(tgt) if tree is None else tree
    R = starts[:, :3, :3].copy()
    t = starts[:, :3, 3].copy()
    K, n = len(starts), len(src)
    if yaw:
        cols = slice(0, 4) if z else np.array([0, 1, 3])
    else:
        cols = slice(0, 3) if z else np.array([0, 1])
    running = np.ones(K, dtype=bool)
    for _ in range(int(max_iter)):
        ks = np.flatnonzero(running)
        if len(ks) == 0:
            break
        moved_all = np.concatenate([src @ R[j].T + t[j] for j in ks])
        d_all, j_all = tree.query(moved_all, k=1, distance_upper_bound=gate)
        for i, j in enumerate(ks):
            moved, d, jj = moved_all[i * n:(i + 1) * n], d_all[i * n:(i + 1) * n], j_all[i * n:(i + 1) * n]
            ok = np.isfinite(d)
            if ok.sum() < 3:
                running[j] = False
                continue
            p, q = moved[ok], tgt[jj[ok]]
            c = p.mean(axis=0)
            v = p - c
            if tgt_normals is not None:
                nrm = tgt_normals[jj[ok]]
                r = np.einsum("ij,ij->i", nrm, p - q)
                J = np.column_stack([nrm, nrm[:, 1] * v[:, 0] - nrm[:, 0] * v[:, 1]])
                w = robust_weights(r, kernel, k)
            else:
                e = p - q
                r = e.reshape(-1)
                m = len(p)
                J = np.zeros((3 * m, 4))
                J[0::3, 0] = J[1::3, 1] = J[2::3, 2] = 1.0
                J[0::3, 3] = -v[:, 1]
                J[1::3, 3] = v[:, 0]
                w = np.repeat(robust_weights(np.linalg.norm(e, axis=1), kernel, k), 3)
            sw = np.sqrt(w)
            if not (sw > 0).any():
                running[j] = False
                continue
            delta = np.zeros(4)
            delta[cols] = np.linalg.lstsq(J[:, cols] * sw[:, None], -r * sw, rcond=1e-6)[0]
            step = np.linalg.norm(delta[:3])
            if step > gate:  # no pair lies farther than the gate: a longer step is an ill-posed direction
                delta *= gate / step
            dR = yaw_rotation(np.degrees(delta[3]))
            R[j] = dR @ R[j]
            t[j] = dR @ (t[j] - c) + c + delta[:3]
            if np.abs(delta[:3]).max() < tol and abs(delta[3]) < tol:
                running[j] = False
    T = np.tile(np.eye(4), (K, 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = t
    return T[0] if single else T
