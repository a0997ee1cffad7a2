"""One pair registered on partial and completed crops: the ICP worker's entry point.

Kept apart from :mod:`harness.protocols.registration` so that a spawned ICP worker imports only what ICP needs
(numpy, scipy, Open3D or small_gicp and :mod:`harness.protocols.icp` / :mod:`harness.metrics.rotations`), not the
completion code and the network behind it: a worker starts faster and holds less memory.

Unless ``stability=False`` (``--no-stability``), every registered pair is registered a second time per input with
the frame_a clouds (the source crop and, where the protocol uses it, its completion; velodyne frame of frame_a)
moved by a seeded micrometre (:func:`perturbation`, :data:`STABILITY_PERTURBATION_M`): the same solver, the same
frame_b clouds. The rotation error of that rerun is the pair's stability figure (:data:`STABILITY_COLUMNS`); a
pair whose rotation error moves by more than :data:`UNSTABLE_DEG` under it is *unstable* (chaotic: an equivalent
input, e.g. a completion that differs by 7e-15 m, can give a very different error).
"""
from __future__ import annotations

import numpy as np

from harness.metrics.registration_robust import (  # the stability rerun's settings and columns
    STABILITY_COLUMNS,
    STABILITY_PERTURBATION_M,
    STABILITY_SEED,
    STABILITY_SETTINGS,
    UNSTABLE_DEG,
)
from harness.metrics.registration_stats import still_note
from harness.metrics.rotations import rotation_error_deg, rotation_error_paper_form_deg, translation_error
from harness.protocols.icp import GLOBAL_MAX_TURN_DEG, register_icp
from harness.runs.timing import peak_rss_mb

__all__ = ["register_pair", "S2M_COLUMNS", "TWO_STAGE_COLUMNS", "FINE_GATES", "STABILITY_COLUMNS",
           "STABILITY_PERTURBATION_M", "UNSTABLE_DEG", "STABILITY_SEED", "STABILITY_SETTINGS", "perturbation",
           "EXTRA_ESTIMATES", "pair_task", "still_row"]


def _transform_list(R: np.ndarray, t: np.ndarray) -> list[float]:
    return [float(v) for v in np.concatenate([np.asarray(R).ravel(), np.asarray(t).ravel()])]


# Extra pairs.csv columns of the scan-to-model protocol (after harness.protocols.registration.PAIR_COLUMNS).
S2M_COLUMNS = ["rot_err_partial_4dof", "trans_err_partial_4dof", "rot_err_s2m_ab", "trans_err_s2m_ab",
               "rot_err_s2m_ba", "trans_err_s2m_ba", "direction_s2m_best"]


# Extra pairs.csv columns of the two-stage protocol: its coarse stage (completion onto completion, global solver).
TWO_STAGE_COLUMNS = ["rot_err_coarse", "trans_err_coarse", "fitness_coarse"]
FINE_GATES = (0.1,)  # the two-stage protocol's fine stage: these gates (m), then the run's max distance

# Estimates (12 numbers, R row-major then t, frame_a -> frame_b) a protocol logs beside est_partial / est_complete;
# pairs.csv holds each as the 4x4 column T_<name>.
EXTRA_ESTIMATES = {"completed": (), "scan-to-model": ("partial_4dof", "s2m_ab", "s2m_ba"), "two-stage": ("coarse",)}


def perturbation(xyz: np.ndarray, seed: int = STABILITY_SEED, size: float = STABILITY_PERTURBATION_M) -> np.ndarray:
    """(N, 3) float64 offsets of length exactly ``size`` metres (up to rounding) for the points ``xyz`` (N, 3).

    Each point's direction is a function of the point itself (a hash of its coordinates: the fractional parts
    of scaled sines of fixed random projections drawn from ``np.random.default_rng(seed)``), so the same points get
    the same offsets in any order (a crop re-cut from another layout of the same scan keeps its rerun) and in
    every worker; the directions spread over the sphere, so centred ICP cannot remove them as one shift.
    """
    p = np.asarray(xyz, dtype=np.float64)[:, :3]
    proj = np.random.default_rng(seed).uniform(-1.0, 1.0, (3, 3)) * 1.0e4
    # hashed on a 0.1 mm grid, so a point moved by rounding (a float32 round trip, another batch) keeps its offset
    h = np.sin(np.round(p * 1.0e4) @ proj * 1.0e-4) * 43758.5453
    v = h - np.floor(h) - 0.5  # uniform in the cube (-0.5, 0.5)^3, point by point
    v = np.where(np.linalg.norm(v, axis=1, keepdims=True) > 1e-9, v, np.array([1.0, 0.0, 0.0]))
    return v / np.linalg.norm(v, axis=1, keepdims=True) * float(size)


def _perturbed(points: np.ndarray) -> np.ndarray:
    """(N, 3) float64: the xyz of ``points`` (N, >=3) plus :func:`perturbation` (in float64: a float32 crop 10 m
    away cannot hold a micrometre)."""
    xyz = np.asarray(points, dtype=np.float64)[:, :3]
    return xyz + perturbation(xyz)


def register_pair(partial_a: np.ndarray, partial_b: np.ndarray, complete_a: np.ndarray, complete_b: np.ndarray,
                  R_gt: np.ndarray, t_gt: np.ndarray, max_dist: float = 0.05, max_iter: int = 100,
                  icp: str = "open3d", icp_method: str = "point_to_point", protocol: str = "completed",
                  max_turn_deg: float = GLOBAL_MAX_TURN_DEG, stability: bool = True, still_below: int = 0) -> dict:
    """Register one pair on both inputs and measure both against the ground truth.

    Args:
        partial_a, partial_b: (N_a, >=3), (N_b, >=3) crops at frame_a (source) and frame_b (target),
            each in its own frame's velodyne coordinates; at least 3 points each.
        complete_a, complete_b: (M, 3) their completions, same frames.
        R_gt, t_gt: (3, 3), (3,) ground-truth motion frame_a -> frame_b (:func:`gt_motion`).
        max_dist, max_iter: ICP maximum correspondence distance (m) and iterations.
        icp, icp_method: the ICP back-end and method (:func:`harness.protocols.icp.register_icp`), the same for both
        inputs.
        max_turn_deg: the global back-end's bound on the turn (:data:`harness.protocols.icp.GLOBAL_MAX_TURN_DEG`).
        protocol: 'completed' (completion a onto completion b with the same ICP, the paper's protocol),
            'scan-to-model' (:func:`harness.protocols.scan_to_model.register_pair_scan_to_model` with its default
            parameters: each partial onto the other frame's completion, the better-fitting direction kept) or
            'two-stage' (coarse: completion a onto completion b with the ``global`` back-end; fine: partial a
            onto partial b with the yaw-only solver from the coarse estimate, gates :data:`FINE_GATES` then
            ``max_dist``; the ``complete`` keys hold the fine estimate, :data:`TWO_STAGE_COLUMNS` the coarse one).
        stability: also run each input's registration again with the frame_a clouds (``partial_a`` and
            ``complete_a``, velodyne frame of frame_a) moved by :func:`perturbation` and add
            :data:`STABILITY_COLUMNS` (False: those keys are left out).
        still_below: when the sparser partial crop has fewer points than this, nothing is registered: every
            estimate of the row (both inputs, and the protocol's own) is the still estimate (:func:`still_row`).
            0: off.

    Returns:
        dict with, for ``x`` in partial / complete: ``rot_err_x`` (deg), ``trans_err_x`` (m),
        ``rot_err_paper_form_x`` (deg), ``fitness_x``, ``inlier_rmse_x``, ``est_x`` (the estimate as 12
        numbers: R row-major then t, mapping frame_a's velodyne coordinates onto frame_b's), and ``note``
        ('' or warnings). With 'scan-to-model' the ``complete`` keys hold its chosen direction, and the row adds
        :data:`S2M_COLUMNS`: both directions' errors, the chosen direction, and ``*_partial_4dof``, the partial
        crops registered with the same yaw-only solver and start (partial a onto partial b as the "model"), the
        like-for-like baseline; and the estimates ``est_partial_4dof``, ``est_s2m_ab``, ``est_s2m_ba``
        (:data:`EXTRA_ESTIMATES`; with 'two-stage': ``est_coarse``). With ``stability``: ``rot_err_x_perturbed``
        (deg) and ``unstable_x`` (1 when ``|rot_err_x - rot_err_x_perturbed| >`` :data:`UNSTABLE_DEG`, else 0).
    """
    if protocol not in ("completed", "scan-to-model", "two-stage"):
        raise ValueError(f"unknown protocol {protocol!r}")
    if min(len(partial_a), len(partial_b)) < still_below:
        return still_row(partial_a, partial_b, R_gt, t_gt, protocol, stability, still_below)
    solve = _Solver(partial_b, complete_b, R_gt, t_gt, max_dist, max_iter, icp, icp_method, protocol, max_turn_deg)
    row: dict = {}
    notes = []
    inputs = ["partial"] if protocol == "scan-to-model" else ["partial", "complete"]
    for name in inputs:
        est, extra = solve(name, partial_a, complete_a)
        row.update(extra)
        row[f"rot_err_{name}"] = rotation_error_deg(est.R, R_gt)
        row[f"trans_err_{name}"] = translation_error(est.t, t_gt)
        row[f"rot_err_paper_form_{name}"] = rotation_error_paper_form_deg(est.R, R_gt)
        row[f"fitness_{name}"] = est.fitness
        row[f"inlier_rmse_{name}"] = est.inlier_rmse
        row[f"est_{name}"] = _transform_list(est.R, est.t)
        if est.fitness == 0.0:
            notes.append(f"{name}: no ICP correspondence within {max_dist:g} m (estimate = centroid alignment)")
    if protocol == "scan-to-model":
        from harness.protocols.scan_to_model import ScanToModelParams, register_scan_to_model

        _, s = solve("complete", partial_a, complete_a)
        for k in ("rot_err", "trans_err", "rot_err_paper_form", "fitness", "inlier_rmse", "est"):
            row[f"{k}_complete"] = s[f"{k}_s2m_best"]
        for k in S2M_COLUMNS[2:]:
            row[k] = s[k]
        row["est_s2m_ab"], row["est_s2m_ba"] = s["est_s2m_ab"], s["est_s2m_ba"]
        p4 = register_scan_to_model(partial_a[:, :3], partial_b[:, :3], ScanToModelParams())
        row["rot_err_partial_4dof"] = rotation_error_deg(p4.R, R_gt)
        row["trans_err_partial_4dof"] = translation_error(p4.t, t_gt)
        row["est_partial_4dof"] = _transform_list(p4.R, p4.t)
        if s["note"]:
            notes.append(s["note"])
    row["note"] = "; ".join(notes)
    if stability:
        pa, ca = _perturbed(partial_a), _perturbed(complete_a)
        for name in ("partial", "complete"):
            est, _ = solve(name, pa, ca)
            row[f"rot_err_{name}_perturbed"] = rotation_error_deg(est.R, R_gt)
        for name in ("partial", "complete"):
            row[f"unstable_{name}"] = int(abs(row[f"rot_err_{name}"] - row[f"rot_err_{name}_perturbed"]) > UNSTABLE_DEG)
    return row


def still_row(partial_a: np.ndarray, partial_b: np.ndarray, R_gt: np.ndarray, t_gt: np.ndarray, protocol: str,
              stability: bool, still_below: int) -> dict:
    """The row of :func:`register_pair` for a pair too sparse to register: every estimate is the still one.

    The still estimate is the identity rotation and the shift of the partial crops' centroids (``partial_b``'s
    mean minus ``partial_a``'s, (N, >=3) each in its own frame's velodyne coordinates), the motion the still
    baseline (:func:`harness.metrics.registration_stats.add_still_baseline`) assumes; so the row's errors are the
    still baseline's. Both inputs, the two-stage coarse stage and the scan-to-model estimates (direction
    ``"still"``) take it; fitness and inlier RMSE are empty (no ICP ran). With ``stability`` the perturbed rerun
    is the same estimate of the moved clouds: its rotation error is the same, ``unstable_*`` 0.
    """
    R = np.eye(3)
    t = (np.asarray(partial_b, dtype=np.float64)[:, :3].mean(axis=0)
         - np.asarray(partial_a, dtype=np.float64)[:, :3].mean(axis=0))
    errs = {"rot_err": rotation_error_deg(R, R_gt), "trans_err": translation_error(t, t_gt)}
    est = _transform_list(R, t)
    row: dict = {}
    for name in ("partial", "complete"):
        row.update({f"{k}_{name}": v for k, v in errs.items()})
        row[f"rot_err_paper_form_{name}"] = rotation_error_paper_form_deg(R, R_gt)
        row[f"fitness_{name}"] = row[f"inlier_rmse_{name}"] = float("nan")
        row[f"est_{name}"] = est
    if protocol == "two-stage":
        row.update({f"{k}_coarse": v for k, v in errs.items()}, fitness_coarse=float("nan"), est_coarse=est)
    if protocol == "scan-to-model":
        for name in ("partial_4dof", "s2m_ab", "s2m_ba"):
            row.update({f"{k}_{name}": v for k, v in errs.items()})
            row[f"est_{name}"] = est
        row["direction_s2m_best"] = "still"
    row["note"] = still_note(still_below)
    if stability:
        for name in ("partial", "complete"):
            row[f"rot_err_{name}_perturbed"] = row[f"rot_err_{name}"]
            row[f"unstable_{name}"] = 0
    return row


class _Solver:
    """One input's registration of a pair, the frame_b clouds fixed (``partial_b`` (N_b, >=3), ``complete_b`` (M, 3),
    velodyne frame of frame_b) and the frame_a clouds given per call: ``solver(name, partial_a (N_a, >=3),
    complete_a (M, 3), both in frame_a's velodyne frame) -> (estimate frame_a -> frame_b with R (3, 3), t (3,),
    fitness, inlier_rmse; the row keys the protocol adds)``, ``name`` 'partial' or 'complete'."""

    def __init__(self, partial_b, complete_b, R_gt, t_gt, max_dist, max_iter, icp, icp_method, protocol, max_turn_deg):
        self.partial_b, self.complete_b, self.R_gt, self.t_gt = partial_b, complete_b, R_gt, t_gt
        self.max_dist, self.max_iter, self.icp, self.icp_method = max_dist, max_iter, icp, icp_method
        self.protocol, self.max_turn_deg = protocol, max_turn_deg

    def __call__(self, name: str, partial_a: np.ndarray, complete_a: np.ndarray):
        if name == "partial":
            return self._icp(partial_a, self.partial_b, self.icp), {}
        if self.protocol == "completed":
            return self._icp(complete_a, self.complete_b, self.icp), {}
        if self.protocol == "two-stage":
            from harness.protocols.scan_to_model import refine_from

            coarse = self._icp(complete_a, self.complete_b, "global")
            extra = {"rot_err_coarse": rotation_error_deg(coarse.R, self.R_gt),
                     "trans_err_coarse": translation_error(coarse.t, self.t_gt), "fitness_coarse": coarse.fitness,
                     "est_coarse": _transform_list(coarse.R, coarse.t)}
            gates = tuple(g for g in FINE_GATES if g > self.max_dist) + (float(self.max_dist),)
            return refine_from(partial_a, self.partial_b, coarse.matrix, gates, self.max_iter, self.icp_method), extra
        from harness.protocols.icp import IcpResult
        from harness.protocols.scan_to_model import register_pair_scan_to_model

        s = register_pair_scan_to_model(partial_a[:, :3], self.partial_b[:, :3], complete_a, self.complete_b,
                                        self.R_gt, self.t_gt)
        est = np.asarray(s["est_s2m_best"], dtype=np.float64)
        return IcpResult(est[:9].reshape(3, 3), est[9:12], s["fitness_s2m_best"], s["inlier_rmse_s2m_best"]), s

    def _icp(self, src: np.ndarray, tgt: np.ndarray, backend: str):
        return register_icp(src, tgt, self.max_dist, self.max_iter, backend=backend, method=self.icp_method,
                            max_turn_deg=self.max_turn_deg)


def pair_task(key: tuple[int, int, int], pa, pb, ca, cb, R_gt, t_gt, max_dist, max_iter, icp: str = "open3d",
              icp_method: str = "point_to_point", protocol: str = "completed",
              max_turn_deg: float = GLOBAL_MAX_TURN_DEG, stability: bool = True,
              still_below: int = 0) -> tuple[tuple, dict, float]:
    """Worker entry point (top level, so that it pickles): (key, row, the process's peak RSS in MiB)."""
    row = register_pair(pa, pb, ca, cb, R_gt, t_gt, max_dist, max_iter, icp, icp_method, protocol, max_turn_deg,
                        stability, still_below)
    return key, row, peak_rss_mb()
