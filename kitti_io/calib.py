"""Calibration files: KITTI tracking ``calib/SSSS.txt`` and the rigid transforms shared with KITTI raw.

The tracking format has lines ``P0: ...`` .. ``P3: ...``, ``R_rect ...`` (3x3), ``Tr_velo_cam ...`` and
``Tr_imu_velo ...`` (3x4), with or without a colon after the key. The object-detection spellings
``R0_rect`` and ``Tr_velo_to_cam`` are accepted too.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import DataError

_ALIASES = {"R0_rect": "R_rect", "Tr_velo_to_cam": "Tr_velo_cam", "Tr_imu_to_velo": "Tr_imu_velo"}


def _homogeneous(m34: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[: m34.shape[0], : m34.shape[1]] = m34
    return out


@dataclass(frozen=True)
class CameraCalib:
    """What is needed to take rectified camera-0 coordinates to the velodyne frame.

    Attributes:
        R_rect: (4, 4) float64, rectifying rotation of camera 0, homogeneous.
        T_velo_cam: (4, 4) float64, velodyne -> unrectified camera 0.
        P2: (3, 4) float64 projection of the left colour camera (kept for users; unused here).
    """

    R_rect: np.ndarray
    T_velo_cam: np.ndarray
    P2: np.ndarray | None = None

    @property
    def T_rect_to_velo(self) -> np.ndarray:
        """(4, 4) float64: ``inv(Tr_velo_to_cam) @ inv(R_rect_00)`` (docs/design.md)."""
        return np.linalg.inv(self.T_velo_cam) @ np.linalg.inv(self.R_rect)

    def rect_to_velo(self, p_rect: np.ndarray) -> np.ndarray:
        """(N, 3) rectified camera-0 points to (N, 3) velodyne-frame points, float64."""
        p = np.asarray(p_rect, dtype=np.float64).reshape(-1, 3)
        T = self.T_rect_to_velo
        return p @ T[:3, :3].T + T[:3, 3]

    def label_boxes(self, locations, sizes_hwl, rotations_y) -> list:
        """KITTI label boxes in the velodyne frame: ``locations`` (N, 3) bottom centres in rectified camera
        0, ``sizes_hwl`` (N, 3) height, width, length, ``rotations_y`` (N,) rotation_y about the camera's
        y axis; yaw = -rotation_y - pi/2 (the label's heading, x forward in the velodyne frame).

        Returns:
            N :class:`kitti_io.boxes.Box`.
        """
        from .boxes import Box

        velo = self.rect_to_velo(np.asarray(locations, dtype=np.float64).reshape(-1, 3))
        return [Box(float(p[0]), float(p[1]), float(p[2]), float(l), float(w), float(h), float(-ry - np.pi / 2))
                for p, (h, w, l), ry in zip(velo, sizes_hwl, rotations_y)]


def read_tracking_calib(path: str | Path) -> CameraCalib:
    """Parse a KITTI tracking calibration file.

    Raises:
        DataError: missing file, a line that is not ``key values...``, or missing R_rect / Tr_velo_cam.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError:
        raise DataError(path, "calibration file not found") from None
    values: dict[str, np.ndarray] = {}
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line:
            continue
        key, _, rest = line.partition(" ")
        key = _ALIASES.get(key.rstrip(":"), key.rstrip(":"))
        try:
            values[key] = np.array([float(v) for v in rest.split()], dtype=np.float64)
        except ValueError:
            raise DataError(path, f"line {lineno}: expected numbers after '{key}'") from None
    try:
        r = values["R_rect"].reshape(3, 3)
        t = values["Tr_velo_cam"].reshape(3, 4)
    except KeyError as e:
        raise DataError(path, f"missing calibration entry {e.args[0]}") from None
    except ValueError:
        raise DataError(path, "R_rect needs 9 numbers and Tr_velo_cam 12") from None
    p2 = values["P2"].reshape(3, 4) if "P2" in values and values["P2"].size == 12 else None
    return CameraCalib(R_rect=_homogeneous(r), T_velo_cam=_homogeneous(t), P2=p2)
