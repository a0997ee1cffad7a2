"""Point-cloud files in and out: PCD and PLY through Open3D, NPY through numpy, KITTI ``.bin``."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import DataError
from .velodyne import read_bin

SUFFIXES = (".pcd", ".ply", ".npy", ".bin")


def read_points(path: str | Path) -> np.ndarray:
    """Read a point cloud as (N, 3) float64 (the xyz columns only).

    Raises:
        DataError: unsupported suffix, missing file, or content that is not an (N, >=3) cloud.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise DataError(path, f"unsupported point file type '{suffix}' (use {', '.join(SUFFIXES)})")
    if not path.is_file():
        raise DataError(path, "point file not found")
    if suffix == ".bin":
        return read_bin(path)[:, :3].astype(np.float64)
    if suffix == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except ValueError as e:
            raise DataError(path, f"not a numeric .npy array ({e})") from None
        if arr.ndim != 2 or arr.shape[1] < 3:
            raise DataError(path, f"expected an (N, 3) array, got shape {arr.shape}")
        return arr[:, :3].astype(np.float64)
    import open3d as o3d

    # Open3D returns an empty cloud (with a warning) for a file it cannot parse; callers that need
    # points check for emptiness and say so with the file's name.
    pcd = o3d.io.read_point_cloud(str(path), format="auto")
    return np.asarray(pcd.points, dtype=np.float64).reshape(-1, 3)


def write_points(path: str | Path, points: np.ndarray) -> None:
    """Write (N, 3) points as PCD/PLY (binary, via Open3D) or NPY (float32), by the suffix."""
    path = Path(path)
    suffix = path.suffix.lower()
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".npy":
        np.save(path, pts.astype(np.float32))
        return
    if suffix not in (".pcd", ".ply"):
        raise DataError(path, f"unsupported output type '{suffix}' (use .pcd, .ply or .npy)")
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    if not o3d.io.write_point_cloud(str(path), pcd, write_ascii=False, compressed=False):
        raise DataError(path, "could not write the point file")
