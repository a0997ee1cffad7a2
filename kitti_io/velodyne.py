"""Velodyne scans as KITTI stores them: little-endian float32 x, y, z, reflectance per point."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .atomic import atomic_write_bytes
from .errors import DataError

POINT_BYTES = 16  # four float32 per point


def read_bin(path: str | Path) -> np.ndarray:
    """Read one KITTI ``.bin`` scan.

    Returns:
        (N, 4) float32: x, y, z (velodyne frame, metres), reflectance.

    Raises:
        DataError: the file is missing, or its size is not a multiple of 16 bytes.
    """
    path = Path(path)
    try:
        size = os.path.getsize(path)
    except OSError:
        raise DataError(path, "velodyne scan not found") from None
    if size % POINT_BYTES:
        raise DataError(path, f"size {size} bytes is not a multiple of {POINT_BYTES} (N x 4 float32)")
    return np.fromfile(path, dtype="<f4").reshape(-1, 4)


def write_bin(path: str | Path, points: np.ndarray) -> None:
    """Write (N, 4) points as a KITTI ``.bin`` scan (float32, little-endian), atomically (OSError on failure)."""
    pts = np.ascontiguousarray(np.asarray(points, dtype="<f4").reshape(-1, 4))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, pts.tobytes())
