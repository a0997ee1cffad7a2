"""Point-to-point ICP under the published protocol (docs/design.md, Registration protocol).

Each cloud is first moved to its own centroid; Open3D's point-to-point ICP
(``open3d.pipelines.registration.registration_icp`` with ``TransformationEstimationPointToPoint``)
then runs from the identity with a maximum correspondence distance (default 0.05 m) and at most
``max_iter`` iterations (default 100; Open3D's default relative fitness / RMSE stopping thresholds of
1e-6 are kept). The estimate ``(R, t_icp)`` between the centred clouds is expressed back in sensor
coordinates: ``t = t_icp + mean_target - R @ mean_source``.

ICP runs on one Open3D thread (``open3d.utility.set_max_threads(1)`` for the call, restored after):
Open3D's multi-threaded reductions change the last bits of fitness / RMSE / the estimate from run to
run, and a resumed run must reproduce an uninterrupted one exactly. Parallelism comes from running
pairs in several processes (``harness registration --workers``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["IcpResult", "register_icp", "MIN_POINTS"]

MIN_POINTS = 3  # fewer points than this and a rigid motion is not determined


@dataclass(frozen=True)
class IcpResult:
    """One ICP estimate, in sensor coordinates.

    Attributes:
        R: (3, 3) rotation, source frame -> target frame.
        t: (3,) translation, metres: a source point p maps to ``R @ p + t``.
        fitness: Open3D's fitness, the share of source points with a target point within the max
            correspondence distance after the last iteration (0 when none).
        inlier_rmse: RMSE of those correspondences, metres (0 when none).
    """

    R: np.ndarray
    t: np.ndarray
    fitness: float
    inlier_rmse: float

    @property
    def matrix(self) -> np.ndarray:
        """(4, 4) homogeneous transform."""
        T = np.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.t
        return T


def _cloud(points: np.ndarray):
    import open3d as o3d

    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64)))


def register_icp(source: np.ndarray, target: np.ndarray, max_dist: float = 0.05, max_iter: int = 100) -> IcpResult:
    """Register ``source`` onto ``target`` with centred point-to-point ICP from the identity.

    Args:
        source: (N, >=3) points in the source frame's sensor coordinates (extra columns ignored).
        target: (M, >=3) points in the target frame's sensor coordinates.
        max_dist: maximum correspondence distance, metres.
        max_iter: maximum number of ICP iterations.

    Returns:
        :class:`IcpResult` with the motion source -> target in sensor coordinates.

    Raises:
        ValueError: a cloud with fewer than :data:`MIN_POINTS` points, or non-finite coordinates.
    """
    from open3d.pipelines import registration as reg

    src = np.asarray(source, dtype=np.float64)[:, :3]
    tgt = np.asarray(target, dtype=np.float64)[:, :3]
    if len(src) < MIN_POINTS or len(tgt) < MIN_POINTS:
        raise ValueError(f"ICP needs at least {MIN_POINTS} points per cloud, got {len(src)} and {len(tgt)}")
    if not (np.isfinite(src).all() and np.isfinite(tgt).all()):
        raise ValueError("ICP input holds NaN or infinite coordinates")
    from open3d import utility

    mu_s, mu_t = src.mean(axis=0), tgt.mean(axis=0)
    threads = utility.get_max_threads()
    utility.set_max_threads(1)
    try:
        res = reg.registration_icp(
            _cloud(src - mu_s), _cloud(tgt - mu_t), float(max_dist), np.eye(4),
            reg.TransformationEstimationPointToPoint(with_scaling=False),
            reg.ICPConvergenceCriteria(max_iteration=int(max_iter)))
    finally:
        utility.set_max_threads(threads)
    T = np.asarray(res.transformation, dtype=np.float64)
    R = T[:3, :3].copy()
    t = T[:3, 3] + mu_t - R @ mu_s
    return IcpResult(R, t, float(res.fitness), float(res.inlier_rmse))
