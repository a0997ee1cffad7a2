"""One pair registered on partial and completed crops: the ICP worker's entry point.

Kept apart from :mod:`harness.registration` so that a spawned ICP worker imports only what ICP needs
(numpy, scipy, Open3D or small_gicp and :mod:`harness.icp` / :mod:`harness.rotations`), not the
completion code and the network behind it: a worker starts faster and holds less memory.
"""
from __future__ import annotations

import numpy as np

from .icp import GLOBAL_MAX_TURN_DEG, register_icp
from .rotations import rotation_error_deg, rotation_error_paper_form_deg, translation_error
from .timing import peak_rss_mb

__all__ = ["register_pair", "S2M_COLUMNS", "TWO_STAGE_COLUMNS", "FINE_GATES"]


def _transform_list(R: np.ndarray, t: np.ndarray) -> list[float]:
    return [float(v) for v in np.concatenate([np.asarray(R).ravel(), np.asarray(t).ravel()])]


# Extra pairs.csv columns of the scan-to-model protocol (after harness.registration.PAIR_COLUMNS).
S2M_COLUMNS = ["rot_err_partial_4dof", "trans_err_partial_4dof", "rot_err_s2m_ab", "trans_err_s2m_ab",
               "rot_err_s2m_ba", "trans_err_s2m_ba", "direction_s2m_best"]


# Extra pairs.csv columns of the two-stage protocol: its coarse stage (completion onto completion, global solver).
TWO_STAGE_COLUMNS = ["rot_err_coarse", "trans_err_coarse", "fitness_coarse"]
FINE_GATES = (0.1,)  # the two-stage protocol's fine stage: these gates (m), then the run's max distance


def register_pair(partial_a: np.ndarray, partial_b: np.ndarray, complete_a: np.ndarray, complete_b: np.ndarray,
                  R_gt: np.ndarray, t_gt: np.ndarray, max_dist: float = 0.05, max_iter: int = 100,
                  icp: str = "open3d", icp_method: str = "point_to_point", protocol: str = "completed",
                  max_turn_deg: float = GLOBAL_MAX_TURN_DEG) -> dict:
    """Register one pair on both inputs and measure both against the ground truth.

    Args:
        partial_a, partial_b: (N_a, >=3), (N_b, >=3) crops at frame_a (source) and frame_b (target),
            each in its own frame's velodyne coordinates; at least 3 points each.
        complete_a, complete_b: (M, 3) their completions, same frames.
        R_gt, t_gt: (3, 3), (3,) ground-truth motion frame_a -> frame_b (:func:`gt_motion`).
        max_dist, max_iter: ICP maximum correspondence distance (m) and iterations.
        icp, icp_method: the ICP back-end and method (:func:`harness.icp.register_icp`), the same for both inputs.
        max_turn_deg: the global back-end's bound on the turn (:data:`harness.icp.GLOBAL_MAX_TURN_DEG`).
        protocol: 'completed' (completion a onto completion b with the same ICP, the paper's protocol),
            'scan-to-model' (:func:`harness.scan_to_model.register_pair_scan_to_model` with its default
            parameters: each partial onto the other frame's completion, the better-fitting direction kept) or
            'two-stage' (coarse: completion a onto completion b with the ``global`` back-end; fine: partial a
            onto partial b with the yaw-only solver from the coarse estimate, gates :data:`FINE_GATES` then
            ``max_dist``; the ``complete`` keys hold the fine estimate, :data:`TWO_STAGE_COLUMNS` the coarse one).

    Returns:
        dict with, for ``x`` in partial / complete: ``rot_err_x`` (deg), ``trans_err_x`` (m),
        ``rot_err_paper_form_x`` (deg), ``fitness_x``, ``inlier_rmse_x``, ``est_x`` (the estimate as 12
        numbers: R row-major then t), and ``note`` ('' or warnings). With 'scan-to-model' the ``complete``
        keys hold its chosen direction, and the row adds :data:`S2M_COLUMNS`: both directions' errors, the
        chosen direction, and ``*_partial_4dof``, the partial crops registered with the same yaw-only
        solver and start (partial a onto partial b as the "model"), the like-for-like baseline.
    """
    row: dict = {}
    notes = []
    inputs = [("partial", (partial_a, partial_b))]
    if protocol in ("completed", "two-stage"):
        inputs.append(("complete", (complete_a, complete_b)))
    elif protocol != "scan-to-model":
        raise ValueError(f"unknown protocol {protocol!r}")
    for name, (src, tgt) in inputs:
        if name == "complete" and protocol == "two-stage":
            from .scan_to_model import refine_from

            coarse = register_icp(src, tgt, max_dist, max_iter, backend="global", method=icp_method,
                                  max_turn_deg=max_turn_deg)
            row["rot_err_coarse"] = rotation_error_deg(coarse.R, R_gt)
            row["trans_err_coarse"] = translation_error(coarse.t, t_gt)
            row["fitness_coarse"] = coarse.fitness
            row["est_coarse"] = _transform_list(coarse.R, coarse.t)
            gates = tuple(g for g in FINE_GATES if g > max_dist) + (float(max_dist),)
            est = refine_from(partial_a, partial_b, coarse.matrix, gates, max_iter, icp_method)
        else:
            est = register_icp(src, tgt, max_dist, max_iter, backend=icp, method=icp_method,
                               max_turn_deg=max_turn_deg)
        row[f"rot_err_{name}"] = rotation_error_deg(est.R, R_gt)
        row[f"trans_err_{name}"] = translation_error(est.t, t_gt)
        row[f"rot_err_paper_form_{name}"] = rotation_error_paper_form_deg(est.R, R_gt)
        row[f"fitness_{name}"] = est.fitness
        row[f"inlier_rmse_{name}"] = est.inlier_rmse
        row[f"est_{name}"] = _transform_list(est.R, est.t)
        if est.fitness == 0.0:
            notes.append(f"{name}: no ICP correspondence within {max_dist:g} m (estimate = centroid alignment)")
    if protocol == "scan-to-model":
        from .scan_to_model import ScanToModelParams, register_pair_scan_to_model, register_scan_to_model

        s = register_pair_scan_to_model(partial_a[:, :3], partial_b[:, :3], complete_a, complete_b, R_gt, t_gt)
        for k in ("rot_err", "trans_err", "rot_err_paper_form", "fitness", "inlier_rmse", "est"):
            row[f"{k}_complete"] = s[f"{k}_s2m_best"]
        for k in S2M_COLUMNS[2:]:
            row[k] = s[k]
        p4 = register_scan_to_model(partial_a[:, :3], partial_b[:, :3], ScanToModelParams())
        row["rot_err_partial_4dof"] = rotation_error_deg(p4.R, R_gt)
        row["trans_err_partial_4dof"] = translation_error(p4.t, t_gt)
        if s["note"]:
            notes.append(s["note"])
    row["note"] = "; ".join(notes)
    return row


def _pair_task(key: tuple[int, int, int], pa, pb, ca, cb, R_gt, t_gt, max_dist, max_iter, icp: str = "open3d",
               icp_method: str = "point_to_point", protocol: str = "completed",
               max_turn_deg: float = GLOBAL_MAX_TURN_DEG) -> tuple[tuple, dict, float]:
    """Worker entry point (top level, so that it pickles): (key, row, the process's peak RSS in MiB)."""
    row = register_pair(pa, pb, ca, cb, R_gt, t_gt, max_dist, max_iter, icp, icp_method, protocol, max_turn_deg)
    return key, row, peak_rss_mb()
