"""Errors of an estimated vehicle box against the labelled one (``harness pose``).

Every box is a :class:`kitti_io.boxes.Box` in the velodyne frame (x forward, y left, z up, metres):
``(x, y, z)`` the **bottom** centre, ``l`` along the heading, ``w`` across, ``h`` up, ``yaw`` radians about
+z (docs/design.md section 3). All functions are pure; the ``*_many`` forms take two equal-length
sequences of boxes and return (n,) arrays.

- :func:`heading_error_deg`: the absolute yaw difference in degrees, wrapped to a period: 360 (a car
  facing backwards is 180 deg off) or 180 (the front/back ambiguity removed, so at most 90 deg).
- :func:`centre_errors`: the bottom-centre distance in the ground plane (xy) and the 3D distance of the
  geometric centres (bottom + h/2), metres.
- :func:`bev_iou`: intersection over union of the two rotated footprints (xy rectangles l x w), computed
  exactly with shapely polygons.
- :func:`iou_3d`: ``area(BEV intersection) * vertical overlap / (V_a + V_b - that)``, with the vertical
  overlap of the intervals ``[z, z + h]``; exact for boxes that rotate about z only.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from harness.metrics.stats import N_BOOT
from kitti_io.boxes import Box

__all__ = ["heading_error_deg", "centre_errors", "footprint", "bev_iou", "iou_3d", "bev_iou_many", "iou_3d_many",
           "box_errors", "ERROR_COLUMNS"]

#: the error columns :func:`box_errors` returns, in table order (degrees, metres, IoU in [0, 1]).
ERROR_COLUMNS = ("heading_err_360", "heading_err_180", "centre_err_xy", "centre_err_3d", "bev_iou", "iou_3d")


def heading_error_deg(yaw_est, yaw_gt, period: float = 360.0):
    """Absolute heading error in degrees, wrapped to ``period``.

    Args:
        yaw_est, yaw_gt: yaw angles in **radians** (scalars or broadcastable arrays), about +z.
        period: 360 (the full heading: an error in [0, 180]) or 180 (the 180-degree front/back ambiguity
            removed: an error in [0, 90]). Any period > 0 is accepted.

    Returns:
        ``|wrap(yaw_est - yaw_gt)|`` in degrees with ``wrap`` into ``[-period / 2, period / 2)``; a float for
        scalar input, else an array.
    """
    if not period > 0:
        raise ValueError(f"period must be > 0, got {period}")
    d = np.degrees(np.asarray(yaw_est, dtype=np.float64) - np.asarray(yaw_gt, dtype=np.float64))
    err = np.abs(np.mod(d + period / 2.0, period) - period / 2.0)
    return float(err) if np.ndim(err) == 0 else err


def centre_errors(est: Box, gt: Box) -> dict:
    """Centre errors of ``est`` against ``gt`` (velodyne frame, metres).

    Returns:
        ``{"xy": ||bottom_est[:2] - bottom_gt[:2]||, "3d": ||center_est - center_gt||, "dz": z_est - z_gt}``:
        the ground-plane distance of the bottom centres, the 3D distance of the geometric centres
        (bottom + h/2, so a height error counts), and the signed bottom offset.
    """
    return {"xy": float(np.hypot(est.x - gt.x, est.y - gt.y)),
            "3d": float(np.linalg.norm(est.center - gt.center)),
            "dz": float(est.z - gt.z)}


def footprint(box: Box):
    """The box's bird's-eye footprint: a shapely Polygon of its four bottom corners (xy, metres)."""
    from shapely.geometry import Polygon

    return Polygon(box.corners()[:4, :2])


def _inter_area(a: Box, b: Box) -> float:
    pa, pb = footprint(a), footprint(b)
    if not pa.intersects(pb):
        return 0.0
    return float(pa.intersection(pb).area)


def bev_iou(a: Box, b: Box) -> float:
    """Bird's-eye-view IoU of two boxes: the area of the intersection of the rotated l x w rectangles
    over the area of their union, in [0, 1] (identical boxes give 1, disjoint ones 0)."""
    inter = _inter_area(a, b)
    union = a.l * a.w + b.l * b.w - inter
    return float(inter / union) if union > 0 else 0.0


def iou_3d(a: Box, b: Box) -> float:
    """3D IoU of two boxes that rotate about z only: ``I = BEV intersection area x overlap of [z, z + h]``
    (metres^3), ``I / (l_a w_a h_a + l_b w_b h_b - I)``, in [0, 1]."""
    dz = max(0.0, min(a.z + a.h, b.z + b.h) - max(a.z, b.z))
    inter = _inter_area(a, b) * dz if dz > 0 else 0.0
    union = a.l * a.w * a.h + b.l * b.w * b.h - inter
    return float(inter / union) if union > 0 else 0.0


def box_errors(est: Box, gt: Box) -> dict:
    """Every error of :data:`ERROR_COLUMNS` (and ``dz``) of one estimate against its label, as a dict."""
    c = centre_errors(est, gt)
    return {"heading_err_360": heading_error_deg(est.yaw, gt.yaw, 360.0),
            "heading_err_180": heading_error_deg(est.yaw, gt.yaw, 180.0),
            "centre_err_xy": c["xy"], "centre_err_3d": c["3d"], "dz": c["dz"],
            "bev_iou": bev_iou(est, gt), "iou_3d": iou_3d(est, gt)}


def bev_iou_many(a: Sequence[Box], b: Sequence[Box]) -> np.ndarray:
    """(n,) :func:`bev_iou` of ``a[i]`` and ``b[i]``."""
    if len(a) != len(b):
        raise ValueError(f"a and b differ in length ({len(a)} and {len(b)})")
    return np.array([bev_iou(x, y) for x, y in zip(a, b)], dtype=np.float64)


def iou_3d_many(a: Sequence[Box], b: Sequence[Box]) -> np.ndarray:
    """(n,) :func:`iou_3d` of ``a[i]`` and ``b[i]``."""
    if len(a) != len(b):
        raise ValueError(f"a and b differ in length ({len(a)} and {len(b)})")
    return np.array([iou_3d(x, y) for x, y in zip(a, b)], dtype=np.float64)


def summarize_box_errors(est: Sequence[Box], gt: Sequence[Box], groups, n_boot: int = N_BOOT,
                         level: float = 0.95) -> dict:
    """How far a box source's boxes are from the labels: the numbers a summary states beside its results.

    Args:
        est, gt: equal-length boxes (velodyne frame): the boxes the completions were made in, the labels.
        groups: (n,) track labels; intervals resample whole tracks (:func:`harness.metrics.stats.describe`).

    Returns:
        ``{"boxes": n, "tracks", "flipped_share": share with heading error (mod 360) > 90 deg,
        <column>: describe() for every :data:`ERROR_COLUMNS` column and "size_err_l" / "_w" / "_h"
        (|est - label|, metres)}``.
    """
    from harness.metrics.stats import describe

    if len(est) != len(gt):
        raise ValueError(f"est and gt differ in length ({len(est)} and {len(gt)})")
    g = np.asarray(groups, dtype=object)
    rows = [box_errors(a, b) for a, b in zip(est, gt)]
    out: dict = {"boxes": len(rows), "tracks": int(len(set(g.tolist())))}
    h360 = np.array([r["heading_err_360"] for r in rows], dtype=np.float64)
    out["flipped_share"] = float((h360 > 90.0).mean()) if len(rows) else None
    cols = {c: np.array([r[c] for r in rows], dtype=np.float64) for c in ERROR_COLUMNS}
    for k in ("l", "w", "h"):
        cols[f"size_err_{k}"] = np.array([abs(getattr(a, k) - getattr(b, k)) for a, b in zip(est, gt)],
                                         dtype=np.float64)
    for c, v in cols.items():
        out[c] = describe(v, g, n_boot, level) if len(v) else None
    return out
