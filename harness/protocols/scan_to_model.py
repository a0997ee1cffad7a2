"""Scan-to-model registration: a raw partial crop registered onto the completion of the same vehicle.

The completed-to-completed protocol (:mod:`harness.protocols.icp`) registers two completions, each made in a box;
both sides carry a box pose. Here the source is the raw partial crop of frame a (frame-a velodyne
coordinates, sensor at the origin) and the target is the completion of the same vehicle at frame b
(frame-b velodyne coordinates, sensor at the origin), so the source side carries no box at all. The
result is the motion source -> target in sensor coordinates, an :class:`harness.protocols.icp.IcpResult`.

Why centring fails: a partial scan covers the side of the car that faces the sensor, a completion covers
the whole car, so their centroids differ by construction (by up to half the car's width or length).
Centred ICP starts that far off and, with a 0.05 m gate, stays there or slides along the body. The
protocol below instead compares the partial with the part of the model the sensor can see.

The protocol (:func:`register_scan_to_model`, every number a field of :class:`ScanToModelParams`):

1. **Visible part.** Hidden point removal (Katz et al. 2007, Open3D
   ``PointCloud.hidden_point_removal``) of the model from the viewpoint ``V``, the target frame's sensor
   origin ``(0, 0, 0)``; the HPR radius is ``hpr_radius_factor`` times the largest distance of a model
   point from ``V``. When HPR fails (a degenerate hull) or keeps fewer than ``MIN_POINTS`` points the
   whole model is used.
2. **Start.** ``R0 = Rz(yaw)`` for each yaw of ``yaw_hypotheses_deg`` (a rotation about the vertical
   axis through the partial's centroid ``c_s``), ``t0 = c_v - R0 @ c_s`` with ``c_v`` the centroid of
   the visible part (``start='visible'``) or of the whole model (``start='centroid'``, the naive
   version).
3. **ICP.** From the start, once per correspondence gate of ``gates`` (coarse to fine, metres), each
   stage starting from the previous one's estimate, at most ``max_iter`` iterations per stage. With
   ``dof='4'`` (the default) the motion is yaw-only (x, y, z and a rotation about the vertical axis:
   adjacent frames of a ground vehicle and an upright sensor; the labelled motion is yaw-only too), solved
   by the project's one Gauss-Newton / IRLS yaw ICP, :func:`harness.geometry.yaw_icp.yaw_icp`; with ``dof='6'`` it
   is a full rigid motion, Open3D ``registration_icp`` (its relative fitness / RMSE thresholds 1e-6). A source
   with fewer than ``min_points_rotation`` points gets the translation only (the start's rotation is kept). The target
   is the visible part (``icp_target='visible'``) or the whole model (``'full'``); with
   ``refine_view`` the visible part is recomputed before every stage after the first from the source
   sensor's estimated position in the target frame (``t`` of the current estimate, where the source's
   origin lands), as HPR from that point. ``method='point_to_plane'`` uses
   ``TransformationEstimationPointToPlane`` on the target's normals (Open3D ``estimate_normals`` with
   ``KDTreeSearchParamKNN(normal_knn)`` on the whole model, then restricted to the target), with the
   robust kernel ``kernel`` ('none', 'tukey', 'huber'; its scale ``kernel_scale`` times the stage's
   gate; with ``dof='4'`` the same residuals and IRLS weights in :func:`harness.geometry.yaw_icp.yaw_icp`);
   ``'point_to_point'`` uses ``TransformationEstimationPointToPoint`` (no kernel).
   Point-to-plane falls back to point-to-point when the source has fewer than ``min_points_plane``
   points (its normal equations need well-spread constraints).
4. **Choice among hypotheses.** Each hypothesis's final estimate is scored against the *whole* model at
   the last gate ``g``: ``fitness`` = share of source points with a model point within ``g``;
   ``inlier_rmse`` = RMSE of those distances (nearest-neighbour distances from a scipy ``cKDTree``). With
   ``criterion='fitness'`` the highest fitness wins, ties (within 1e-9) broken by the lower RMSE, then
   by the smaller ``|yaw|`` (then the negative one); with ``criterion='cost'`` the lowest truncated
   cost ``mean(min(d, g)^2)`` over all source points (``d``: distance to the nearest model point) wins,
   the same tie rules. No label, box or ground truth enters; only the two clouds.

The returned :class:`IcpResult` carries the chosen estimate and its fitness / RMSE from step 4.

Determinism: Open3D runs on one thread for the call (``open3d.utility.set_max_threads(1)``, restored
after), as in :mod:`harness.protocols.icp`; qhull (HPR) and the k-d trees are deterministic, so two calls with the
same inputs return bit-identical results.

:func:`register_pair_scan_to_model` is the per-pair worker, analogous to
:func:`harness.protocols.pair_task.register_pair`: both directions, ``ab`` (partial a onto completion b) and
``ba`` (partial b onto completion a, inverted to a -> b), each measured against the ground truth.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from harness.geometry.yaw_icp import yaw_icp, yaw_rotation
from harness.metrics.rotations import rotation_error_deg, rotation_error_paper_form_deg, translation_error
from harness.protocols.icp_result import IcpResult
from kitti_io.crops import MIN_POINTS

__all__ = ["ScanToModelParams", "NAIVE_PARAMS", "register_scan_to_model", "refine_from", "register_pair_scan_to_model",
           "visible_part", "invert", "DIRECTIONS"]

DIRECTIONS = ("ab", "ba")


@dataclass(frozen=True)
class ScanToModelParams:
    """Every setting of :func:`register_scan_to_model` (the protocol in the module docstring).

    The defaults are the variant ``bench/scan_to_model.py`` chose on simulated data (``sim_00`` with a
    simulated ego turn; ``results/bench/scan_to_model.md``): visible-part start, yaw-only point-to-plane
    ICP onto the whole model, gates 0.5 / 0.2 / 0.1 / 0.05 m, no kernel, one start yaw, translation only
    below 100 source points. The HPR radius is 100 times the farthest model point's distance from the
    viewpoint.

    Attributes:
        dof: '6': full rigid motion, Open3D ``registration_icp``; '4': yaw-only motion (x, y, z and a
            rotation about the vertical axis), the yaw ICP
            :func:`harness.geometry.yaw_icp.yaw_icp`.
        start: 'visible': the start translation aligns the partial's centroid with the centroid of the
            model's visible part; 'centroid': with the whole model's centroid (the naive version).
        hpr_radius_factor: HPR radius = this times the largest distance of a model point from the
            viewpoint (Open3D's tutorial uses 100 times the cloud's diameter; relative to the distance
            this is the same order).
        icp_target: 'visible' (the visible part) or 'full' (the whole model) as the ICP target.
        refine_view: recompute the visible part before each stage after the first, from the source
            sensor's estimated position in the target frame (else always from the target's origin).
        method: 'point_to_plane' or 'point_to_point'.
        kernel: robust kernel of point-to-plane: 'none', 'tukey' or 'huber'.
        kernel_scale: the kernel's parameter k = kernel_scale * the stage's gate (metres).
        normal_knn: neighbours for the model's normals.
        min_points_plane: fewer source points than this and point-to-plane falls back to point-to-point.
        min_points_rotation: fewer source points than this and only the translation is estimated (the
            start's rotation is kept; yaw-only solver in translation-only mode, whatever ``dof``): a
            handful of points does not determine a rotation, and coarse gates let it swing.
        yaw_hypotheses_deg: start yaws about the vertical axis through the partial's centroid, degrees.
        gates: maximum correspondence distances of the coarse-to-fine stages, metres, coarse first.
        max_iter: maximum iterations per stage.
        criterion: 'fitness' (highest fitness, then lowest RMSE) or 'cost' (lowest truncated cost).
        max_turn_deg: hypotheses whose final estimate turns the source by more than this about the vertical
            axis are dropped (a vehicle does not turn that far between the frames of a pair: two completions
            whose boxes disagree about the vehicle's axis fit each other at any turn); with none left, the
            start of the first hypothesis, without ICP, is the estimate. None: no bound.
    """

    dof: str = "4"
    start: str = "visible"
    hpr_radius_factor: float = 100.0
    icp_target: str = "full"
    refine_view: bool = False
    method: str = "point_to_plane"
    kernel: str = "none"
    kernel_scale: float = 1.0
    normal_knn: int = 20
    min_points_plane: int = 10
    min_points_rotation: int = 100
    yaw_hypotheses_deg: tuple[float, ...] = (0.0,)
    gates: tuple[float, ...] = (0.5, 0.2, 0.1, 0.05)
    max_iter: int = 100
    criterion: str = "fitness"
    max_turn_deg: float | None = None

    def __post_init__(self) -> None:
        choices = {"dof": ("6", "4"), "start": ("visible", "centroid"), "icp_target": ("visible", "full"),
                   "method": ("point_to_plane", "point_to_point"), "kernel": ("none", "tukey", "huber"),
                   "criterion": ("fitness", "cost")}
        for k, allowed in choices.items():
            if getattr(self, k) not in allowed:
                raise ValueError(f"{k} must be one of {', '.join(allowed)}, got {getattr(self, k)!r}")
        if not self.gates or any(not g > 0 for g in self.gates):
            raise ValueError(f"gates must be a non-empty tuple of positive distances, got {self.gates!r}")
        if not self.yaw_hypotheses_deg:
            raise ValueError("yaw_hypotheses_deg must hold at least one yaw")
        if self.max_iter < 1 or self.normal_knn < 3 or not self.hpr_radius_factor > 1 or not self.kernel_scale > 0:
            raise ValueError("max_iter >= 1, normal_knn >= 3, hpr_radius_factor > 1 and kernel_scale > 0 are required")
        # Tuples, so that the dataclass hashes and pickles the same whatever sequence was given.
        object.__setattr__(self, "gates", tuple(float(g) for g in self.gates))
        object.__setattr__(self, "yaw_hypotheses_deg", tuple(float(y) for y in self.yaw_hypotheses_deg))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["gates"] = list(self.gates)
        d["yaw_hypotheses_deg"] = list(self.yaw_hypotheses_deg)
        return d


# The naive version: centre each cloud (whole model), point-to-point, 0.05 m, one start; this equals
# harness.protocols.icp.register_icp(partial, model).
NAIVE_PARAMS = ScanToModelParams(dof="6", start="centroid", icp_target="full", method="point_to_point", kernel="none",
                                 gates=(0.05,), min_points_rotation=0)


def _cloud(points: np.ndarray):
    import open3d as o3d

    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64)))


def visible_part(points: np.ndarray, viewpoint=(0.0, 0.0, 0.0), radius_factor: float = 100.0) -> np.ndarray:
    """Indices (sorted, int64) of the points of ``points`` visible from ``viewpoint`` by hidden point removal.

    Open3D ``hidden_point_removal(viewpoint, radius)`` with ``radius = radius_factor * max ||p - viewpoint||``.
    Returns all indices when the hull is degenerate (fewer than 4 points, or all in a plane) or fewer
    than :data:`MIN_POINTS` points are kept. Call under one Open3D thread for bit-identical results
    (:func:`register_scan_to_model` does).
    """
    p = np.asarray(points, dtype=np.float64)[:, :3]
    v = np.asarray(viewpoint, dtype=np.float64).reshape(3)
    every = np.arange(len(p), dtype=np.int64)
    if len(p) < 4:
        return every
    radius = float(radius_factor) * float(np.linalg.norm(p - v, axis=1).max())
    if not radius > 0:
        return every
    try:
        _, idx = _cloud(p).hidden_point_removal(v, radius)
    except RuntimeError:  # qhull: a flat or otherwise degenerate set
        return every
    idx = np.unique(np.asarray(idx, dtype=np.int64))
    return idx if len(idx) >= MIN_POINTS else every


def invert(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The inverse rigid motion: ``(R.T, -R.T @ t)``."""
    R = np.asarray(R, dtype=np.float64)
    return R.T.copy(), -R.T @ np.asarray(t, dtype=np.float64)


def _check(points: np.ndarray, what: str) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 3:
        raise ValueError(f"{what} must be (N, >=3), got shape {p.shape}")
    p = p[:, :3]
    if len(p) < MIN_POINTS:
        raise ValueError(f"scan-to-model needs at least {MIN_POINTS} points per cloud, {what} has {len(p)}")
    if not np.isfinite(p).all():
        raise ValueError(f"{what} holds NaN or infinite coordinates")
    return p


def _score(src, tree_dists_fn, T, gate):
    """(fitness, inlier_rmse, truncated cost) of ``src`` under ``T`` against the whole model."""
    moved = src @ T[:3, :3].T + T[:3, 3]
    d = tree_dists_fn(moved)
    inl = d <= gate
    fitness = float(inl.mean())
    rmse = float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else 0.0
    cost = float(np.mean(np.minimum(d, gate) ** 2))
    return fitness, rmse, cost


def register_scan_to_model(partial_src: np.ndarray, model_tgt: np.ndarray,
                           params: ScanToModelParams = ScanToModelParams()) -> IcpResult:
    """Register a raw partial scan (source) onto a complete model of the same vehicle (target).

    Args:
        partial_src: (N, >=3) the partial crop, source frame's sensor coordinates (sensor at the origin;
            extra columns ignored).
        model_tgt: (M, >=3) the completion, target frame's sensor coordinates (sensor at the origin).
        params: the protocol's settings (:class:`ScanToModelParams`).

    Returns:
        :class:`harness.protocols.icp.IcpResult`: the motion source -> target in sensor coordinates, with the
        chosen hypothesis's fitness and inlier RMSE against the whole model at the last gate.

    Raises:
        ValueError: a cloud with fewer than :data:`MIN_POINTS` points, or non-finite coordinates.
    """
    from open3d import utility

    src = _check(partial_src, "partial_src")
    model = _check(model_tgt, "model_tgt")
    threads = utility.get_max_threads()
    utility.set_max_threads(1)
    try:
        cands = _hypotheses(src, model, params)
    finally:
        utility.set_max_threads(threads)
    if params.max_turn_deg is not None:
        kept = [c for c in cands if abs(np.degrees(np.arctan2(c[3][1, 0], c[3][0, 0]))) <= params.max_turn_deg]
        if not kept:
            from scipy.spatial import cKDTree

            T = _start(src.mean(axis=0), _start_centre(model, params), params.yaw_hypotheses_deg[0])
            tree = cKDTree(model)
            fit, rmse, _ = _score(src, lambda x: tree.query(x, k=1)[0], T, params.gates[-1])
            return IcpResult(T[:3, :3].copy(), T[:3, 3].copy(), fit, rmse)
        cands = kept
    _, _, _, T, fit, rmse = min(cands, key=_order)
    return IcpResult(T[:3, :3].copy(), T[:3, 3].copy(), fit, rmse)


def _start_centre(model: np.ndarray, p: ScanToModelParams, vis0: np.ndarray | None = None) -> np.ndarray:
    """(3,) where the starts put the source centroid: the centroid of the model's visible part
    (``start='visible'``; ``vis0``: its indices when known) or of the whole model."""
    if p.start != "visible":
        return model.mean(axis=0)
    vis0 = visible_part(model, (0.0, 0.0, 0.0), p.hpr_radius_factor) if vis0 is None else vis0
    return model[vis0].mean(axis=0)


def _start(c_s: np.ndarray, c_v: np.ndarray, yaw: float) -> np.ndarray:
    """(4, 4) the start of the hypothesis ``yaw`` (step 2): a turn by ``yaw`` about the source centroid
    ``c_s`` that puts it on ``c_v``."""
    R0 = yaw_rotation(yaw)
    T = np.eye(4)
    T[:3, :3] = R0
    T[:3, 3] = c_v - R0 @ c_s
    return T


def refine_from(src_points: np.ndarray, tgt_points: np.ndarray, T0: np.ndarray, gates: tuple[float, ...],
                max_iter: int = 100, method: str = "point_to_point") -> IcpResult:
    """Yaw-only ICP of ``src_points`` onto ``tgt_points`` from the (4, 4) start ``T0``, one stage per gate
    (coarse to fine, metres), translation only below ``ScanToModelParams.min_points_rotation`` source points;
    fitness and inlier RMSE at the last gate (the fine stage of the two-stage protocol)."""
    from open3d import utility
    from open3d.pipelines import registration as reg
    from scipy.spatial import cKDTree

    src, tgt = _check(src_points, "source"), _check(tgt_points, "target")
    p = ScanToModelParams(start="centroid", icp_target="full", method=method, gates=tuple(gates),
                          max_iter=int(max_iter))
    threads = utility.get_max_threads()
    utility.set_max_threads(1)
    try:
        normals = _model_normals(tgt, p)
        T = _icp_stages(src, _cloud(src), tgt, normals, np.arange(len(tgt)), np.asarray(T0, dtype=np.float64), p,
                        reg.ICPConvergenceCriteria(max_iteration=int(max_iter)))
    finally:
        utility.set_max_threads(threads)
    tree = cKDTree(tgt)
    fit, rmse, _ = _score(src, lambda x: tree.query(x, k=1)[0], T, p.gates[-1])
    return IcpResult(T[:3, :3].copy(), T[:3, 3].copy(), fit, rmse)


def _hypotheses(src: np.ndarray, model: np.ndarray, p: ScanToModelParams) -> list[tuple]:
    """Steps 1-4 of the protocol for every start yaw: one ``(key, |yaw|, yaw, T, fitness, rmse)`` per
    hypothesis, ``T`` the (4, 4) final estimate, ``key`` the criterion's score (smaller is better). Run
    under one Open3D thread."""
    from open3d.pipelines import registration as reg
    from scipy.spatial import cKDTree

    normals = _model_normals(model, p)
    tree = cKDTree(model)

    def dists(x):
        return tree.query(x, k=1)[0]

    vis0 = visible_part(model, (0.0, 0.0, 0.0), p.hpr_radius_factor)
    c_s, c_v = src.mean(axis=0), _start_centre(model, p, vis0)
    src_cloud = _cloud(src)
    crit = reg.ICPConvergenceCriteria(max_iteration=int(p.max_iter))
    cands = []
    for yaw in p.yaw_hypotheses_deg:
        T = _icp_stages(src, src_cloud, model, normals, vis0, _start(c_s, c_v, yaw), p, crit)
        fit, rmse, cost = _score(src, dists, T, p.gates[-1])
        key = (-fit, rmse) if p.criterion == "fitness" else (cost,)
        cands.append((key, abs(yaw), yaw, T, fit, rmse))
    return cands


def _order(c: tuple) -> tuple:
    """Sort key of a hypothesis of :func:`_hypotheses`: ties within 1e-9 count as equal (the score is
    rounded), then the smallest |yaw| wins, then the negative yaw."""
    key = c[0]
    return (tuple(round(k, 9) for k in key), c[1], c[2])


def _model_normals(model: np.ndarray, p: ScanToModelParams) -> np.ndarray | None:
    """(M, 3) normals of the whole model for point-to-plane (Open3D ``estimate_normals``, ``normal_knn``
    neighbours), else None."""
    from open3d import geometry

    if p.method != "point_to_plane":
        return None
    model_cloud = _cloud(model)
    model_cloud.estimate_normals(geometry.KDTreeSearchParamKNN(int(p.normal_knn)))
    return np.asarray(model_cloud.normals).copy()


def _target_cloud(model: np.ndarray, normals: np.ndarray | None, idx: np.ndarray):
    """The Open3D cloud of the model points ``idx`` (with their normals when there are any)."""
    from open3d import utility

    c = _cloud(model[idx])
    if normals is not None:
        c.normals = utility.Vector3dVector(normals[idx])
    return c


def _estimator(p: ScanToModelParams, n_src: int, gate: float):
    """Open3D's transformation estimation of a full-rigid stage at ``gate`` for a source of ``n_src`` points."""
    from open3d.pipelines import registration as reg

    if p.method == "point_to_point" or n_src < p.min_points_plane:
        return reg.TransformationEstimationPointToPoint(with_scaling=False)
    if p.kernel == "none":
        return reg.TransformationEstimationPointToPlane()
    k = float(p.kernel_scale) * float(gate)
    return reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k) if p.kernel == "tukey" else reg.HuberLoss(k))


def _icp_stages(src: np.ndarray, src_cloud, model: np.ndarray, normals: np.ndarray | None, vis0: np.ndarray,
                T: np.ndarray, p: ScanToModelParams, crit) -> np.ndarray:
    """Step 3: ICP of ``src`` (N, 3) onto the model (M, 3) from the (4, 4) start ``T``, one stage per gate
    (coarse to fine), yaw-only (:func:`harness.geometry.yaw_icp.yaw_icp`) or Open3D ``registration_icp``; ``vis0``:
    indices of the
    part visible from the target's origin. Returns the (4, 4) estimate."""
    from open3d.pipelines import registration as reg

    idx = vis0 if p.icp_target == "visible" else np.arange(len(model), dtype=np.int64)
    tgt = _target_cloud(model, normals, idx)
    for stage, gate in enumerate(p.gates):
        if stage > 0 and p.refine_view and p.icp_target == "visible":
            new = visible_part(model, T[:3, 3], p.hpr_radius_factor)
            if not np.array_equal(new, idx):
                idx, tgt = new, _target_cloud(model, normals, new)
        if p.dof == "4" or len(src) < p.min_points_rotation:
            plane = p.method == "point_to_plane" and len(src) >= p.min_points_plane
            kern = p.kernel if plane else "none"
            T = yaw_icp(src, model[idx], T, float(gate), p.max_iter, tgt_normals=normals[idx] if plane else None,
                        kernel=kern, k=float(p.kernel_scale) * float(gate), yaw=len(src) >= p.min_points_rotation)
        else:
            res = reg.registration_icp(src_cloud, tgt, float(gate), T, _estimator(p, len(src), gate), crit)
            T = np.asarray(res.transformation, dtype=np.float64).copy()
    return T


def _transform_list(R: np.ndarray, t: np.ndarray) -> list[float]:
    return [float(v) for v in np.concatenate([np.asarray(R).ravel(), np.asarray(t).ravel()])]


def register_pair_scan_to_model(partial_a: np.ndarray, partial_b: np.ndarray, complete_a: np.ndarray,
                                complete_b: np.ndarray, R_gt: np.ndarray, t_gt: np.ndarray,
                                params: ScanToModelParams = ScanToModelParams()) -> dict:
    """One pair registered scan-to-model in both directions, measured against the ground truth.

    Args:
        partial_a, partial_b: (N_a, >=3), (N_b, >=3) the raw crops at frame_a and frame_b, each in its own
            frame's velodyne coordinates; at least 3 points each.
        complete_a, complete_b: (M, 3) their completions, same frames.
        R_gt, t_gt: (3, 3), (3,) ground-truth motion frame_a -> frame_b (:func:`harness.metrics.rotations.gt_motion`).
        params: the protocol (:class:`ScanToModelParams`).

    Returns:
        dict with, for ``d`` in ``ab`` (partial_a registered onto complete_b: the motion a -> b directly)
        and ``ba`` (partial_b onto complete_a, the estimate b -> a inverted to a -> b with :func:`invert`):
        ``rot_err_s2m_{d}`` (deg, :func:`rotation_error_deg`), ``trans_err_s2m_{d}`` (m,
        :func:`translation_error`), ``rot_err_paper_form_s2m_{d}`` (deg), ``fitness_s2m_{d}`` and
        ``inlier_rmse_s2m_{d}`` (of that direction's own registration, against the model it was
        registered onto, at the last gate), ``est_s2m_{d}`` (the a -> b estimate as 12 numbers: R
        row-major then t); the same keys for ``d = best``, the direction with the higher fitness (ties
        by the lower inlier RMSE, then ``ab``), chosen without the ground truth, with
        ``direction_s2m_best`` ('ab' or 'ba') saying which; and ``note`` ('' or warnings).
    """
    row: dict = {}
    notes = []
    for d, (src, tgt) in (("ab", (partial_a, complete_b)), ("ba", (partial_b, complete_a))):
        est = register_scan_to_model(src, tgt, params)
        R, t = (est.R, est.t) if d == "ab" else invert(est.R, est.t)
        row[f"rot_err_s2m_{d}"] = rotation_error_deg(R, R_gt)
        row[f"trans_err_s2m_{d}"] = translation_error(t, t_gt)
        row[f"rot_err_paper_form_s2m_{d}"] = rotation_error_paper_form_deg(R, R_gt)
        row[f"fitness_s2m_{d}"] = est.fitness
        row[f"inlier_rmse_s2m_{d}"] = est.inlier_rmse
        row[f"est_s2m_{d}"] = _transform_list(R, t)
        if est.fitness == 0.0:
            notes.append(f"s2m {d}: no source point within {params.gates[-1]:g} m of the model after ICP")
    fa, fb = (row["fitness_s2m_ab"], -row["inlier_rmse_s2m_ab"]), (row["fitness_s2m_ba"], -row["inlier_rmse_s2m_ba"])
    best = "ab" if fa >= fb else "ba"
    for k in ("rot_err", "trans_err", "rot_err_paper_form", "fitness", "inlier_rmse", "est"):
        row[f"{k}_s2m_best"] = row[f"{k}_s2m_{best}"]
    row["direction_s2m_best"] = best
    row["note"] = "; ".join(notes)
    return row
