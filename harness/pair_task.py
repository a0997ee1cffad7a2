"""One pair registered on partial and completed crops: the ICP worker's entry point.

Kept apart from :mod:`harness.registration` so that a spawned ICP worker imports only what ICP needs
(numpy, scipy, Open3D or small_gicp and :mod:`harness.icp` / :mod:`harness.rotations`), not the
completion code and the network behind it: a worker starts faster and holds less memory.
"""
from __future__ import annotations

import numpy as np

from .icp import register_icp
from .rotations import rotation_error_deg, rotation_error_paper_form_deg, translation_error
from .timing import peak_rss_mb

__all__ = ["register_pair"]


def _transform_list(R: np.ndarray, t: np.ndarray) -> list[float]:
    return [float(v) for v in np.concatenate([np.asarray(R).ravel(), np.asarray(t).ravel()])]


def register_pair(partial_a: np.ndarray, partial_b: np.ndarray, complete_a: np.ndarray, complete_b: np.ndarray,
                  R_gt: np.ndarray, t_gt: np.ndarray, max_dist: float = 0.05, max_iter: int = 100,
                  icp: str = "open3d", icp_method: str = "point_to_point") -> dict:
    """Register one pair on both inputs and measure both against the ground truth.

    Args:
        partial_a, partial_b: (N_a, >=3), (N_b, >=3) crops at frame_a (source) and frame_b (target),
            each in its own frame's velodyne coordinates; at least 3 points each.
        complete_a, complete_b: (M, 3) their completions, same frames.
        R_gt, t_gt: (3, 3), (3,) ground-truth motion frame_a -> frame_b (:func:`gt_motion`).
        max_dist, max_iter: ICP maximum correspondence distance (m) and iterations.
        icp, icp_method: the ICP back-end and method (:func:`harness.icp.register_icp`), the same for both inputs.

    Returns:
        dict with, for ``x`` in partial / complete: ``rot_err_x`` (deg), ``trans_err_x`` (m),
        ``rot_err_paper_form_x`` (deg), ``fitness_x``, ``inlier_rmse_x``, ``est_x`` (the estimate as 12
        numbers: R row-major then t), and ``note`` ('' or warnings).
    """
    row: dict = {}
    notes = []
    for name, (src, tgt) in (("partial", (partial_a, partial_b)), ("complete", (complete_a, complete_b))):
        est = register_icp(src, tgt, max_dist, max_iter, backend=icp, method=icp_method)
        row[f"rot_err_{name}"] = rotation_error_deg(est.R, R_gt)
        row[f"trans_err_{name}"] = translation_error(est.t, t_gt)
        row[f"rot_err_paper_form_{name}"] = rotation_error_paper_form_deg(est.R, R_gt)
        row[f"fitness_{name}"] = est.fitness
        row[f"inlier_rmse_{name}"] = est.inlier_rmse
        row[f"est_{name}"] = _transform_list(est.R, est.t)
        if est.fitness == 0.0:
            notes.append(f"{name}: no ICP correspondence within {max_dist:g} m (estimate = centroid alignment)")
    row["note"] = "; ".join(notes)
    return row


def _pair_task(key: tuple[int, int, int], pa, pb, ca, cb, R_gt, t_gt, max_dist, max_iter, icp: str = "open3d",
               icp_method: str = "point_to_point") -> tuple[tuple, dict, float]:
    """Worker entry point (top level, so that it pickles): (key, row, the process's peak RSS in MiB)."""
    row = register_pair(pa, pb, ca, cb, R_gt, t_gt, max_dist, max_iter, icp, icp_method)
    return key, row, peak_rss_mb()
