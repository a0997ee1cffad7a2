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
