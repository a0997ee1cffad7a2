"""The canonical vehicle frame (PCN / VPC-Net protocol, docs/design.md).

Forward: centre on the box centre ``c`` (bottom centre + h/2 up), rotate by ``-yaw`` so x runs along the
length, divide by the box length ``l``, then swap y and z with ``S = [[1,0,0],[0,0,1],[0,1,0]]`` (y up).
``S`` is a reflection and its own inverse, so mapping back is ``p = (q @ S) * l @ R.T + c`` with ``R``
the yaw rotation. A car of length l spans x in [-0.5, 0.5] in this frame.
"""
from __future__ import annotations

import numpy as np

from .boxes import Box

SWAP_YZ = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])


def to_canonical(points: np.ndarray, box: Box) -> np.ndarray:
    """Velodyne-frame points to the box's canonical frame.

    Args:
        points: (N, >=3) velodyne frame; extra columns (intensity) are dropped.
        box: the vehicle's box.

    Returns:
        (N, 3) float64 in the canonical frame (x along the length, y up, z across; car length 1).
    """
    p = np.asarray(points, dtype=np.float64)[:, :3]
    return ((p - box.center) @ box.rotation) / box.l @ SWAP_YZ


def from_canonical(q: np.ndarray, box: Box) -> np.ndarray:
    """Canonical-frame points back to the velodyne frame of ``box``.

    Args:
        q: (N, 3) canonical frame.
        box: the box the canonical frame belongs to.

    Returns:
        (N, 3) float64, velodyne frame.
    """
    q = np.asarray(q, dtype=np.float64)[:, :3]
    return (q @ SWAP_YZ) * box.l @ box.rotation.T + box.center


def yaw_matrix_canonical(dyaw: float) -> np.ndarray:
    """(3, 3) the turn by ``dyaw`` about +z of the velodyne frame, written in the canonical frame (a turn
    about the canonical y axis): ``S @ yaw_matrix(dyaw) @ S``."""
    from .boxes import yaw_matrix

    return SWAP_YZ @ yaw_matrix(dyaw) @ SWAP_YZ


def box_change(label: Box, box: Box) -> tuple[float, float, np.ndarray]:
    """How a vehicle sits in the canonical frame of ``box`` when it sits at the origin of ``label``'s.

    For every point, ``to_canonical(p, box) == apply_box_change(to_canonical(p, label), *box_change(label, box))``.

    Returns:
        ``(dyaw, scale, shift)``: the turn ``label.yaw - box.yaw`` in (-pi, pi], the length ratio
        ``label.l / box.l``, and the (3,) canonical-frame position of the label's centre in ``box``'s frame
        (in ``box`` lengths; x along the length, y up, z across).
    """
    dyaw = float(np.mod(label.yaw - box.yaw + np.pi, 2 * np.pi) - np.pi)
    if dyaw == -np.pi:
        dyaw = np.pi
    return dyaw, float(label.l / box.l), to_canonical(label.center[None], box)[0]


def box_with_change(box: Box, dyaw: float, scale: float, shift: np.ndarray) -> Box:
    """The inverse of :func:`box_change`: the box a vehicle sits at the origin of when, in the canonical frame of
    ``box``, it sits moved by ``(dyaw, scale, shift)``; so ``box_change(box_with_change(box, *c), box) == c``.

    Yaw ``box.yaw + dyaw`` wrapped to [-pi, pi), every size times ``scale``, centre at ``shift`` (3,) (canonical
    frame of ``box``, box lengths) and the bottom half the new height below it.
    """
    c = from_canonical(np.asarray(shift, dtype=np.float64).reshape(1, 3), box)[0]
    h = box.h * float(scale)
    yaw = float(np.mod(box.yaw + float(dyaw) + np.pi, 2 * np.pi) - np.pi)
    return Box(float(c[0]), float(c[1]), float(c[2] - h / 2.0), box.l * float(scale), box.w * float(scale), h, yaw)


def apply_box_change(q: np.ndarray, dyaw: float, scale: float, shift: np.ndarray) -> np.ndarray:
    """Canonical-frame points moved as :func:`box_change` says: ``scale * R q + shift``, R the turn by
    ``dyaw`` about the canonical y axis.

    Args:
        q: (N, 3) canonical frame of the label's box.

    Returns:
        (N, 3) float64, canonical frame of the other box.
    """
    q = np.asarray(q, dtype=np.float64)[:, :3]
    return scale * q @ yaw_matrix_canonical(dyaw).T + np.asarray(shift, dtype=np.float64)


def undo_box_change(q: np.ndarray, dyaw: float, scale: float, shift: np.ndarray) -> np.ndarray:
    """The inverse of :func:`apply_box_change`: ``R(-dyaw) (q - shift) / scale`` ((N, 3) float64 in and out), the
    points as they would sit in the box the change was measured from."""
    q = np.asarray(q, dtype=np.float64)[:, :3]
    return (q - np.asarray(shift, dtype=np.float64)) @ yaw_matrix_canonical(dyaw) / scale
