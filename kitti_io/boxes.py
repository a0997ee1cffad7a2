"""Oriented 3D boxes in the velodyne frame, shared by KITTI raw tracklets, tracking labels and the simulator.

Convention (KITTI raw tracklets, docs/design.md): ``(x, y, z)`` is the *bottom* centre of the box in the
velodyne frame (x forward, y left, z up, metres), ``yaw`` the rotation about +z, sizes ``l`` (along the
heading), ``w``, ``h``. A point is inside when, rotated by ``-yaw`` about the box, ``|x| <= l/2``,
``|y| <= w/2`` and ``0 <= z <= h``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Box:
    """One oriented box; all values in the velodyne frame, metres and radians."""

    x: float
    y: float
    z: float  # bottom of the box
    l: float
    w: float
    h: float
    yaw: float

    @property
    def bottom(self) -> np.ndarray:
        """(3,) float64: bottom centre."""
        return np.array([self.x, self.y, self.z], dtype=np.float64)

    @property
    def center(self) -> np.ndarray:
        """(3,) float64: geometric centre (bottom centre + h/2 up), the canonical-frame origin."""
        return np.array([self.x, self.y, self.z + self.h / 2.0], dtype=np.float64)

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) float64: rotation about +z by yaw (box frame -> velodyne frame)."""
        return yaw_matrix(self.yaw)

    def as_array(self) -> np.ndarray:
        """(7,) float64: x, y, z (bottom), l, w, h, yaw."""
        return np.array([self.x, self.y, self.z, self.l, self.w, self.h, self.yaw], dtype=np.float64)

    @classmethod
    def from_array(cls, a) -> "Box":
        a = np.asarray(a, dtype=np.float64).reshape(7)
        return cls(*(float(v) for v in a))

    @classmethod
    def from_center(cls, center, l: float, w: float, h: float, yaw: float) -> "Box":
        """Build from the geometric centre instead of the bottom centre."""
        c = np.asarray(center, dtype=np.float64).reshape(3)
        return cls(float(c[0]), float(c[1]), float(c[2] - h / 2.0), float(l), float(w), float(h), float(yaw))

    def corners(self) -> np.ndarray:
        """(8, 3) float64: the box corners, bottom four first, counter-clockwise from front-left."""
        sx = np.array([1, -1, -1, 1, 1, -1, -1, 1]) * self.l / 2.0
        sy = np.array([1, 1, -1, -1, 1, 1, -1, -1]) * self.w / 2.0
        sz = np.array([0, 0, 0, 0, 1, 1, 1, 1]) * self.h
        local = np.stack([sx, sy, sz], axis=1)
        return local @ self.rotation.T + self.bottom


def yaw_matrix(yaw: float) -> np.ndarray:
    """(3, 3) float64 rotation about +z by ``yaw`` radians."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def boxes_to_array(boxes) -> np.ndarray:
    """(B, 7) float64 from a sequence of :class:`Box` (or an array already of that shape)."""
    if isinstance(boxes, np.ndarray):
        return np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    return np.array([b.as_array() for b in boxes], dtype=np.float64).reshape(-1, 7)


def points_in_boxes(points: np.ndarray, boxes) -> np.ndarray:
    """Membership of every point in every box, in one vectorised pass.

    Args:
        points: (N, >=3) array, velodyne frame; only the first three columns are used.
        boxes: B boxes, as a sequence of :class:`Box` or a (B, 7) array (x, y, z bottom, l, w, h, yaw).

    Returns:
        (B, N) bool: ``mask[b, n]`` is True when point n lies inside box b (boundaries included).
    """
    arr = boxes_to_array(boxes)
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"points must be (N, >=3), got shape {pts.shape}")
    B, N = arr.shape[0], pts.shape[0]
    if B == 0 or N == 0:
        return np.zeros((B, N), dtype=bool)
    # float32 over (B, N) halves the memory traffic; box-local coordinates of KITTI scans stay well
    # inside float32's exact range at centimetre resolution. Positions are taken relative to the box
    # first, so no precision is lost to large absolute coordinates.
    xyz = pts[:, :3].astype(np.float32, copy=False)
    bx, by, bz, l, w, h, yaw = (arr[:, i, None].astype(np.float32) for i in range(7))
    # Cheap rejection by height first: most of a frame is ground and clutter at other heights.
    dz = xyz[None, :, 2] - bz
    mask = (dz >= 0) & (dz <= h)
    dx = xyz[None, :, 0] - bx
    dy = xyz[None, :, 1] - by
    c, s = np.cos(yaw), np.sin(yaw)
    # Rotation by -yaw: local_x = c*dx + s*dy, local_y = -s*dx + c*dy.
    mask &= np.abs(c * dx + s * dy) <= l / 2
    mask &= np.abs(c * dy - s * dx) <= w / 2
    return mask
