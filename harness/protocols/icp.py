"""ICP under the published protocol (docs/design.md, Registration protocol), with two back-ends.

Each cloud is first moved to its own centroid; ICP then runs from the identity with a maximum
correspondence distance (default 0.05 m) and at most ``max_iter`` iterations (default 100). The
estimate ``(R, t_icp)`` between the centred clouds is expressed back in sensor coordinates:
``t = t_icp + mean_target - R @ mean_source``.

Back-ends (``backend``) and methods (``method``):

- ``open3d`` (the default, the published protocol): ``open3d.pipelines.registration.registration_icp``
  with ``TransformationEstimationPointToPoint`` (no scaling) or ``TransformationEstimationPointToPlane``.
  Open3D's default relative fitness / RMSE stopping thresholds of 1e-6 are kept.
- ``small_gicp``: ``small_gicp.align`` with ``registration_type="ICP"`` (point-to-point) or
  ``"PLANE_ICP"`` (point-to-plane) on ``small_gicp.PointCloud`` inputs, without downsampling, with
  small_gicp's own stopping rule (rotation step < 0.1 deg and translation step < 1 mm).

- ``yaw``: the yaw-only solver of :mod:`harness.protocols.scan_to_model` (x, y, z and a rotation about the
  vertical axis; the labelled motion of a ground vehicle between adjacent frames is yaw-only) on the
  centred clouds from the identity, through the correspondence gates 0.5 / 0.2 / 0.1 m down to
  ``max_dist`` (those above it), at most ``max_iter`` iterations each, translation only below 100 source
  points: the scan-to-model protocol's solver, offered to the partial and completed inputs alike.
- ``global``: the same yaw-only solver from several start yaws (:data:`GLOBAL_YAWS_DEG`, a turn of up to 15 deg
  either way about the vertical axis through the source's centroid), through the gates 0.5 / 0.2 / 0.1 m down
  to ``max_dist``, the start whose final truncated cost ``mean(min(d, max_dist)^2)`` against the whole target
  is lowest kept (no label used): a coarse-to-fine, multi-start solver that a turn of 5-15 deg between the
  clouds does not trap. An estimate that turns by more than :data:`GLOBAL_MAX_TURN_DEG` is dropped (two
  completions whose boxes disagree about the vehicle's axis fit each other at any turn, and a vehicle does not
  turn that far between the frames of a pair, 1 s apart at ``--interval 10``; ``--icp-max-turn``); with none left the estimate is
  the centroid shift without rotation (the still baseline). No start turns the source by 180 deg: a vehicle does not turn round between the frames of a
  pair, so a flipped box shows as a shape that does not fit, not as a motion to look for.

Point-to-plane needs target normals: each back-end estimates them on the centred target from its
:data:`NORMAL_NEIGHBORS` nearest neighbours (Open3D ``estimate_normals`` with
``KDTreeSearchParamKNN(NORMAL_NEIGHBORS)``; small_gicp ``estimate_normals(num_neighbors=NORMAL_NEIGHBORS)``,
which sets a zero normal, i.e. no constraint, where fewer than 5 neighbours exist).

``fitness`` and ``inlier_rmse`` mean the same for every back-end and method: Open3D's definition, point
distances (not point-to-plane ones) after the final transform. Open3D reports them itself; for
small_gicp they are computed the same way with a scipy ``cKDTree`` (:func:`fitness_rmse`).

Everything runs on one thread (``open3d.utility.set_max_threads(1)`` for the Open3D call, restored after;
``num_threads=1`` for small_gicp): Open3D's multi-threaded reductions change the last bits of fitness /
RMSE / the estimate from run to run, and a resumed run must reproduce an uninterrupted one exactly.
Parallelism comes from running pairs in several processes (``harness registration --workers``).
"""  # noqa: E501
from __future__ import annotations

import os
import sys
from contextlib import contextmanager, nullcontext

import numpy as np

from harness.protocols.icp_result import IcpResult
from kitti_io.crops import MIN_POINTS  # fewer points than this and a rigid motion is not determined

__all__ = ["IcpResult", "register_icp", "fitness_rmse", "MIN_POINTS", "BACKENDS", "METHODS", "NORMAL_NEIGHBORS",
           "describe_icp"]

BACKENDS = ("open3d", "small_gicp", "yaw", "global")
GLOBAL_YAWS_DEG = (0.0, -5.0, 5.0, -10.0, 10.0, -15.0, 15.0)  # the starts of the global back-end
GLOBAL_MAX_TURN_DEG = 30.0  # the global back-end drops estimates that turn further (ScanToModelParams.max_turn_deg)
METHODS = ("point_to_point", "point_to_plane")
NORMAL_NEIGHBORS = 20  # k of the k-nearest-neighbour normal estimate on the target (point-to-plane only)


def describe_icp(backend: str = "open3d", method: str = "point_to_point") -> str:
    """One phrase naming the ICP of ``backend`` / ``method``, for reports."""
    _check(backend, method)
    if backend == "yaw":
        return (f"centred yaw-only {method.replace('_', '-')} ICP (harness.protocols.scan_to_model's solver, gates "
                "0.5/0.2/0.1 m "
                "down to the max correspondence distance)")
    if backend == "global":
        return (f"centred yaw-only {method.replace('_', '-')} ICP from start yaws "
                f"{'/'.join(f'{y:+g}' for y in GLOBAL_YAWS_DEG)} deg, gates 0.5/0.2/0.1 m down to the max "
                "correspondence distance, the start with the lowest truncated cost kept (no label)")
    lib = {"open3d": "Open3D", "small_gicp": "small_gicp"}[backend]
    if method == "point_to_point":
        return f"centred point-to-point ICP ({lib})"
    return f"centred point-to-plane ICP ({lib}; target normals from {NORMAL_NEIGHBORS} nearest neighbours)"


def _check(backend: str, method: str) -> None:
    if backend not in BACKENDS:
        raise ValueError(f"unknown ICP back-end '{backend}'; choose one of {', '.join(BACKENDS)}")
    if method not in METHODS:
        raise ValueError(f"unknown ICP method '{method}'; choose one of {', '.join(METHODS)}")


def _cloud(points: np.ndarray):
    import open3d as o3d

    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64)))


def fitness_rmse(source: np.ndarray, target: np.ndarray, R: np.ndarray, t: np.ndarray,
                 max_dist: float) -> tuple[float, float]:
    """Open3D's fitness and inlier RMSE of the motion ``(R, t)``, computed with a scipy ``cKDTree``.

    Args:
        source: (N, 3) source points; target: (M, 3) target points, in the frames ``(R, t)`` connects.
        R, t: (3, 3), (3,) motion source -> target.
        max_dist: maximum correspondence distance, metres.

    Returns:
        ``(fitness, inlier_rmse)``: the share of the N moved source points whose nearest target point
        lies within ``max_dist``, and the RMSE of those nearest distances (both 0 when there is none).
    """
    from scipy.spatial import cKDTree

    src = np.asarray(source, dtype=np.float64)[:, :3]
    tree = cKDTree(np.asarray(target, dtype=np.float64)[:, :3])
    d, _ = tree.query(src @ np.asarray(R).T + np.asarray(t), k=1, distance_upper_bound=float(max_dist))
    inl = d[np.isfinite(d)]
    if len(src) == 0 or len(inl) == 0:
        return 0.0, 0.0
    return float(len(inl) / len(src)), float(np.sqrt(np.mean(inl ** 2)))


def _open3d(src: np.ndarray, tgt: np.ndarray, max_dist: float, max_iter: int, method: str):
    """(4, 4) estimate between the centred clouds, fitness, inlier RMSE."""
    from open3d import geometry, utility
    from open3d.pipelines import registration as reg

    threads = utility.get_max_threads()
    utility.set_max_threads(1)
    try:
        target = _cloud(tgt)
        if method == "point_to_point":
            est = reg.TransformationEstimationPointToPoint(with_scaling=False)
        else:
            target.estimate_normals(geometry.KDTreeSearchParamKNN(knn=NORMAL_NEIGHBORS))
            est = reg.TransformationEstimationPointToPlane()
        res = reg.registration_icp(_cloud(src), target, float(max_dist), np.eye(4), est,
                                   reg.ICPConvergenceCriteria(max_iteration=int(max_iter)))
    finally:
        utility.set_max_threads(threads)
    return np.asarray(res.transformation, dtype=np.float64), float(res.fitness), float(res.inlier_rmse)


SMALL_GICP_QUIET_BELOW = 11  # small_gicp writes a warning to stderr for every cloud of 10 points or fewer


@contextmanager
def _stderr_silenced():
    """File descriptor 2 sent to /dev/null (small_gicp's C++ warnings bypass ``sys.stderr``)."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _small_gicp(src: np.ndarray, tgt: np.ndarray, max_dist: float, max_iter: int, method: str):
    """(4, 4) estimate between the centred clouds, fitness, inlier RMSE (Open3D's definitions)."""
    import small_gicp as sg

    pc_s, pc_t = sg.PointCloud(src), sg.PointCloud(tgt)
    tree_t = sg.KdTree(pc_t, num_threads=1)
    if method == "point_to_plane":
        sg.estimate_normals(pc_t, tree_t, num_neighbors=NORMAL_NEIGHBORS, num_threads=1)
    kind = "ICP" if method == "point_to_point" else "PLANE_ICP"
    # Crops of a handful of points are common on KITTI; their "too small" warnings would flood the log.
    quiet = min(len(src), len(tgt)) < SMALL_GICP_QUIET_BELOW
    with _stderr_silenced() if quiet else nullcontext():
        res = sg.align(pc_t, pc_s, tree_t, registration_type=kind, max_correspondence_distance=float(max_dist),
                       num_threads=1, max_iterations=int(max_iter))
    T = np.asarray(res.T_target_source, dtype=np.float64)
    if not np.isfinite(T).all():  # a degenerate system; fall back to the start, the centroid alignment
        T = np.eye(4)
    fit, rmse = fitness_rmse(src, tgt, T[:3, :3], T[:3, 3], max_dist)
    return T, fit, rmse


def _yaw_solver(src: np.ndarray, tgt: np.ndarray, max_dist: float, max_iter: int, method: str):
    """The yaw-only solver of harness.protocols.scan_to_model on centred clouds: (T (4, 4), fitness, inlier RMSE)."""
    from harness.protocols.scan_to_model import ScanToModelParams, register_scan_to_model

    gates = tuple(g for g in (0.5, 0.2, 0.1) if g > max_dist) + (float(max_dist),)
    params = ScanToModelParams(start="centroid", icp_target="full", method=method, gates=gates,
                               max_iter=int(max_iter))
    res = register_scan_to_model(src, tgt, params)
    return res.matrix, res.fitness, res.inlier_rmse


def _global_solver(src: np.ndarray, tgt: np.ndarray, max_dist: float, max_iter: int, method: str,
                   max_turn_deg: float = GLOBAL_MAX_TURN_DEG):
    """The yaw-only solver from the starts :data:`GLOBAL_YAWS_DEG`, lowest truncated cost kept:
    (T (4, 4), fitness, inlier RMSE)."""
    from harness.protocols.scan_to_model import ScanToModelParams, register_scan_to_model

    gates = tuple(g for g in (0.5, 0.2, 0.1) if g > max_dist) + (float(max_dist),)
    params = ScanToModelParams(start="centroid", icp_target="full", method=method, gates=gates,
                               max_iter=int(max_iter), yaw_hypotheses_deg=GLOBAL_YAWS_DEG, criterion="cost",
                               max_turn_deg=float(max_turn_deg))
    res = register_scan_to_model(src, tgt, params)
    return res.matrix, res.fitness, res.inlier_rmse


def register_icp(source: np.ndarray, target: np.ndarray, max_dist: float = 0.05, max_iter: int = 100,
                 backend: str = "open3d", method: str = "point_to_point",
                 max_turn_deg: float = GLOBAL_MAX_TURN_DEG) -> IcpResult:
    """Register ``source`` onto ``target`` with centred ICP from the identity.

    Args:
        source: (N, >=3) points in the source frame's sensor coordinates (extra columns ignored).
        target: (M, >=3) points in the target frame's sensor coordinates.
        max_dist: maximum correspondence distance, metres.
        max_iter: maximum number of ICP iterations.
        backend: 'open3d' (the published protocol), 'small_gicp', 'yaw' or 'global' (:data:`BACKENDS`).
        method: 'point_to_point' or 'point_to_plane' (:data:`METHODS`; normals on the target from
            :data:`NORMAL_NEIGHBORS` neighbours).
        max_turn_deg: ``global`` only: estimates that turn further are dropped.

    Returns:
        :class:`IcpResult` with the motion source -> target in sensor coordinates.

    Raises:
        ValueError: an unknown back-end or method, a cloud with fewer than :data:`MIN_POINTS` points, or
            non-finite coordinates.
    """
    _check(backend, method)
    src = np.asarray(source, dtype=np.float64)[:, :3]
    tgt = np.asarray(target, dtype=np.float64)[:, :3]
    if len(src) < MIN_POINTS or len(tgt) < MIN_POINTS:
        raise ValueError(f"ICP needs at least {MIN_POINTS} points per cloud, got {len(src)} and {len(tgt)}")
    if not (np.isfinite(src).all() and np.isfinite(tgt).all()):
        raise ValueError("ICP input holds NaN or infinite coordinates")
    mu_s, mu_t = src.mean(axis=0), tgt.mean(axis=0)
    if backend == "global":
        T, fitness, rmse = _global_solver(src - mu_s, tgt - mu_t, max_dist, max_iter, method, max_turn_deg)
    else:
        run = {"open3d": _open3d, "small_gicp": _small_gicp, "yaw": _yaw_solver}[backend]
        T, fitness, rmse = run(src - mu_s, tgt - mu_t, max_dist, max_iter, method)
    R = T[:3, :3].copy()
    t = T[:3, 3] + mu_t - R @ mu_s
    return IcpResult(R, t, fitness, rmse)
