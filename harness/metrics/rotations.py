"""Registration error metrics and the ground-truth motion between two boxes (docs/design.md, Registration).

All rotations are (3, 3) proper rotation matrices, all translations (3,) vectors, in metres. A rigid
motion ``(R, t)`` maps a point ``p`` of frame a's sensor (velodyne) coordinates onto ``R @ p + t`` in
frame b's sensor coordinates.

- :func:`rotation_error_deg`: the geodesic angle between two rotations, from unit quaternions
  (``scipy.spatial.transform.Rotation.as_quat``): ``E_R = 2 arccos(|<q_est, q_gt>|)``, degrees, in
  [0, 180]. The absolute value makes ``q`` and ``-q`` (the same rotation) agree.
- :func:`rotation_error_trace_deg`: the same angle from ``arccos((trace(R_est R_gt^T) - 1) / 2)``, an
  independent route kept for checks.
- :func:`rotation_error_paper_form_deg`: the form printed in the VPC-Net paper,
  ``2 arccos(2 <q1, q2>^2 - 1)``; since ``2 d^2 - 1 = cos(theta)`` for ``d = cos(theta / 2)``, it equals
  twice the geodesic angle (range [0, 360]). Reported only as the labelled extra column
  ``rot_err_paper_form``.
- :func:`translation_error`: ``E_T = ||t_est - t_gt||_2``, metres.
- :func:`gt_motion`: ``R_gt = R_j @ R_i.T``, ``t_gt = c_j - R_gt @ c_i`` from the boxes of the same
  vehicle in frames i and j (c: box centre, R: yaw rotation, each in its own frame's sensor coordinates).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from kitti_io.boxes import Box

__all__ = ["quat_dot", "rotation_error_deg", "rotation_error_trace_deg", "rotation_error_paper_form_deg",
           "translation_error", "gt_motion"]


def _as_matrix(R) -> np.ndarray:
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"rotation must be (3, 3), got shape {R.shape}")
    return R


def quat_dot(R_est, R_gt) -> float:
    """``|<q_est, q_gt>|`` of the unit quaternions (x, y, z, w) of two rotations, clipped to [0, 1]."""
    q1 = Rotation.from_matrix(_as_matrix(R_est)).as_quat()
    q2 = Rotation.from_matrix(_as_matrix(R_gt)).as_quat()
    q1 = q1 / np.linalg.norm(q1)
    q2 = q2 / np.linalg.norm(q2)
    return float(min(1.0, abs(float(np.dot(q1, q2)))))


def rotation_error_deg(R_est, R_gt) -> float:
    """Geodesic angle between two rotations, ``2 arccos(|<q_est, q_gt>|)``, in degrees [0, 180]."""
    return float(np.degrees(2.0 * np.arccos(quat_dot(R_est, R_gt))))


def rotation_error_trace_deg(R_est, R_gt) -> float:
    """``arccos((trace(R_est R_gt^T) - 1) / 2)`` in degrees (the same angle by the trace route)."""
    c = (np.trace(_as_matrix(R_est) @ _as_matrix(R_gt).T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def rotation_error_paper_form_deg(R_est, R_gt) -> float:
    """The paper's printed form ``2 arccos(2 <q1, q2>^2 - 1)`` in degrees: twice the geodesic angle."""
    d = quat_dot(R_est, R_gt)
    return float(np.degrees(2.0 * np.arccos(np.clip(2.0 * d * d - 1.0, -1.0, 1.0))))


def translation_error(t_est, t_gt) -> float:
    """``||t_est - t_gt||_2`` in metres; both (3,)."""
    return float(np.linalg.norm(np.asarray(t_est, dtype=np.float64).reshape(3)
                                - np.asarray(t_gt, dtype=np.float64).reshape(3)))


def gt_motion(box_i: Box, box_j: Box) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth motion of a vehicle from its box in frame i to its box in frame j.

    Args:
        box_i: the vehicle's box in frame i (velodyne coordinates of frame i).
        box_j: its box in frame j (velodyne coordinates of frame j).

    Returns:
        ``(R_gt (3, 3), t_gt (3,))`` with ``R_gt = R_j @ R_i.T`` and ``t_gt = c_j - R_gt @ c_i``, so that
        ``R_gt @ p + t_gt`` takes a point ``p`` on the car in frame i to the same point in frame j
        (c: the box's geometric centre, R: its yaw rotation).
    """
    R = box_j.rotation @ box_i.rotation.T
    return R, box_j.center - R @ box_i.center
