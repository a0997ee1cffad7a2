"""A box fitted to a crop's points alone (:func:`estimate_box`), with its two ways to find the vehicle's axis:
the minimum-area rectangle of the footprint (:func:`min_area_rectangle`, box source ``estimated``) and the
L-shape fit (:func:`lshape_angle`, box source ``detected``).

Used by :mod:`harness.inputs.box_sources` and :mod:`harness.inputs.detection` (both import it; every name is
importable from
:mod:`harness.inputs.box_sources` too).
"""
from __future__ import annotations

import numpy as np

from kitti_io.boxes import Box

__all__ = ["LENGTH_SLACK_M", "min_area_rectangle", "lshape_angle", "estimate_box"]

# lshape orientation: an extent longer than the prior width by this much can only be the length.
LENGTH_SLACK_M = 0.2


def min_area_rectangle(xy: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Minimum-area enclosing rectangle of 2-D points (rotating calipers over the convex hull).

    Args:
        xy: (N, 2) points, N >= 1.

    Returns:
        ``(angle, lo, hi)``: the rectangle's first axis is at ``angle`` radians in [0, pi/2) from +x;
        ``lo``, ``hi`` (2,) the extents of the points along (first axis, second axis). Degenerate inputs
        (fewer than three points not on one line) fall back to the principal axis of the points.
    """
    from scipy.spatial import ConvexHull, QhullError

    xy = np.asarray(xy, dtype=np.float64)[:, :2]
    candidates: np.ndarray
    try:
        hull = xy[ConvexHull(xy).vertices]
        edges = np.roll(hull, -1, axis=0) - hull
        candidates = np.mod(np.arctan2(edges[:, 1], edges[:, 0]), np.pi / 2)
    except (QhullError, ValueError):
        d = xy - xy.mean(axis=0)
        if len(xy) >= 2 and np.abs(d).max() > 0:
            _, _, vt = np.linalg.svd(d, full_matrices=False)
            candidates = np.array([np.mod(np.arctan2(vt[0, 1], vt[0, 0]), np.pi / 2)])
        else:
            candidates = np.array([0.0])
    best = None
    for a in candidates:
        u = np.array([np.cos(a), np.sin(a)])
        v = np.array([-u[1], u[0]])
        p = np.stack([xy @ u, xy @ v], axis=1)
        lo, hi = p.min(axis=0), p.max(axis=0)
        area = float(np.prod(hi - lo))
        if best is None or area < best[0] - 1e-12:
            best = (area, float(a), lo, hi)
    return best[1], best[2], best[3]


def lshape_angle(xy: np.ndarray, step_deg: float = 0.5, d0: float = 0.01) -> float:
    """Axis of a vehicle's footprint by the closeness criterion of L-shape fitting.

    Zhang, Xu, Wang, Dolan, Mertz, "Efficient L-Shape Fitting for Vehicle Detection Using Laser
    Scanners" (IV 2017), closeness criterion: for each candidate angle ``theta`` in
    ``[0, 90)`` degrees (step ``step_deg``) the points are projected on the axis ``theta`` and the
    perpendicular one; each point's distance ``d`` to the nearer of the four rectangle edges (the
    extremes of the projections) scores ``1 / max(d, d0)``, and the angle with the highest total wins
    (first on ties). Unlike the minimum-area rectangle, which only the hull decides, every point
    votes; points beyond the car's extremes (clutter left by the clustering) still move it.

    Args:
        xy: (N, 2) footprint points, metres, N >= 1.

    Returns:
        The angle, radians in [0, pi/2).
    """
    p = np.asarray(xy, dtype=np.float64)[:, :2]
    theta = np.radians(np.arange(0.0, 90.0, step_deg))
    c, s = np.cos(theta), np.sin(theta)
    a = p[:, :1] * c + p[:, 1:2] * s  # (N, T) along each candidate axis
    b = -p[:, :1] * s + p[:, 1:2] * c
    da = np.minimum(a.max(axis=0) - a, a - a.min(axis=0))
    db = np.minimum(b.max(axis=0) - b, b - b.min(axis=0))
    score = (1.0 / np.maximum(np.minimum(da, db), d0)).sum(axis=0)
    return float(theta[int(np.argmax(score))])


def estimate_box(points: np.ndarray, prior: Box, heading_prior: bool = False, orientation: str = "min_area") -> Box:
    """A box fitted to a crop's points alone, with the labelled sizes as prior.

    What it does, exactly:

    1. Orientation: the minimum-area rectangle of the xy footprint of the points
       (:func:`min_area_rectangle`; ``orientation='lshape'``: the L-shape fit :func:`lshape_angle`).
       Its longer side (by the extent of the points) is taken as the vehicle's length axis.
    2. Heading: the length axis gives the yaw up to 180 degrees. Without ``heading_prior`` the ambiguity
       is kept: the yaw is taken in [-pi/2, pi/2), i.e. the box's +x axis points into the sensor's forward
       half-plane (x >= 0), whatever the car's real heading (so a completion can come out back to front, and two
       frames of a pair can disagree when the axis crosses +-90 deg). With ``heading_prior`` the yaw is
       flipped by 180 deg when that brings it closer to the labelled yaw (a use of the label, stated in
       the summary).
    3. Sizes: ``l, w, h`` of ``prior`` (the labelled box): a track's size does not change from frame to
       frame and carries no pose.
    4. Centre: along each rectangle axis, the points show the side of the car that faces the sensor. When
       the points span less than the prior size on that axis and the sensor lies beyond their extreme
       on one side, the box is placed flush with that extreme and extends away from the sensor;
       otherwise (they span at least the prior size, or the sensor is level with them on that axis) it
       is centred on their extent. The bottom is the lowest point (z = min z).

    Args:
        points: (N, >=3) the crop's points, velodyne frame, N >= 1.
        prior: the labelled box (only its sizes, and with ``heading_prior`` its yaw, are used).
        heading_prior: resolve the 180-degree ambiguity towards ``prior.yaw``.
        orientation: 'min_area' (the ``estimated`` source) or 'lshape' (the ``detected`` source).

    Returns:
        The fitted :class:`~kitti_io.boxes.Box`, velodyne frame.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 3 or len(p) == 0:
        raise ValueError(f"points must be (N >= 1, >=3), got shape {p.shape}")
    if orientation == "min_area":
        angle, lo, hi = min_area_rectangle(p[:, :2])
    elif orientation == "lshape":
        angle = lshape_angle(p[:, :2])
        u0 = np.array([np.cos(angle), np.sin(angle)])
        uv0 = np.stack([p[:, :2] @ u0, p[:, :2] @ np.array([-u0[1], u0[0]])], axis=1)
        lo, hi = uv0.min(axis=0), uv0.max(axis=0)
    else:
        raise ValueError(f"orientation must be 'min_area' or 'lshape', got {orientation!r}")
    ext = hi - lo
    if orientation == "lshape" and max(ext) <= prior.w + LENGTH_SLACK_M:
        # No extent is longer than a car is wide: the points show one face, or a short corner. The face
        # seen across is the rear or front, and the car runs away from it along the other axis.
        if ext[0] > ext[1]:
            angle += np.pi / 2
    elif ext[1] > ext[0]:  # the second axis is the longer one: it is the length axis
        angle += np.pi / 2
    yaw = float((angle + np.pi / 2) % np.pi - np.pi / 2)  # [-pi/2, pi/2)
    if heading_prior and abs(np.mod(yaw - prior.yaw + np.pi, 2 * np.pi) - np.pi) > np.pi / 2:
        yaw += np.pi
    u = np.array([np.cos(yaw), np.sin(yaw)])
    v = np.array([-u[1], u[0]])
    uv = np.stack([p[:, :2] @ u, p[:, :2] @ v], axis=1)
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    # The sensor is at the origin, at 0 along u and v.
    size = np.array([prior.l, prior.w])
    centre_uv = (lo + hi) / 2
    for k in range(2):
        if hi[k] - lo[k] >= size[k] or lo[k] <= 0.0 <= hi[k]:
            continue  # spans the whole size, or the sensor is level with the points: centred
        centre_uv[k] = lo[k] + size[k] / 2 if lo[k] > 0.0 else hi[k] - size[k] / 2
    cxy = centre_uv[0] * u + centre_uv[1] * v
    return Box(float(cxy[0]), float(cxy[1]), float(p[:, 2].min()), prior.l, prior.w, prior.h, float(yaw))
