"""Labels of simulated drives as KITTI's annotators made them: what the left colour camera sees.

KITTI's annotators labelled objects in the image of camera 2 (the left colour camera), with the point
cloud alongside. This module gives the pieces a simulated drive needs to label the same way; all are
pure functions of their arguments (the ray casting is a callable handed in, e.g.
:meth:`kitti_io.sim.scene.Scene.cast_rays`):

  * :func:`camera_truncation`: the object benchmark's truncation, the fraction of the projected 2D box
    outside the image, and :func:`truncation_level` for the integer levels of tracklets and tracking
    labels;
  * :func:`occlusions`: occlusion amount and level of every vehicle, from rays cast from the camera's
    centre (:func:`camera_origin`) at probe points on the vehicle's surface that face the camera
    (:func:`surface_probes`), weighted by their foreshortening so that the amount is the occluded share
    of the vehicle's silhouette, as an annotator judges it in the image;
  * :class:`LabelRule`: whether a vehicle is labelled in a frame at all (in the image, seen, with a few
    LiDAR points), and which frames make up its tracklets (short unseen spells bridged, as KITTI's
    interpolation between keyframes did); mode "all" is the older rule, every vehicle within 80 m.

Frames: *velodyne* (x forward, y left, z up, metres; :class:`~kitti_io.boxes.Box`), *rect* (rectified
camera 0: x right, y down, z forward; ``T_velo_to_rect`` takes velodyne to it, ``P`` projects it into an
image), *world* (the simulator's scene frame, ``T_w_velo`` the sensor pose). The defaults are the
simulator's idealised rig (:mod:`kitti_io.sim.kitti_layout`); real KITTI calibrations may be passed
instead (``R_rect @ Tr_velo_to_cam`` and ``P2``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from . import kitti_layout

__all__ = ["IMAGE_SIZE", "NEAR_PLANE", "P_RECT_02", "T_VELO_TO_RECT", "camera_projection", "camera_center_velo",
           "camera_origin", "in_image", "image_box", "camera_truncation", "truncation_level", "surface_probes",
           "facing_weights", "occlusions", "occlusion_level", "LabelRule", "LABEL_MODES", "KITTI_RULE",
           "ALL_RULE", "contiguous_runs"]

IMAGE_SIZE = (1242, 375)  # (width, height) of the rectified images, pixels (S_rect_02)
#: Distance in front of the camera (rect z, metres) at which a box is cut before it is projected: a
#: pinhole projection of points at or behind the camera plane is meaningless.
NEAR_PLANE = 0.1
T_VELO_TO_RECT = kitti_layout.T_VELO_TO_CAM  # R_rect_00 is the identity in the idealised rig


def camera_projection(camera: int = 2) -> np.ndarray:
    """(3, 4) float64 ``P_rect_0<camera>`` of the idealised rig, as :func:`kitti_layout.write_calibration`
    writes it: ``K [I | (-f b, 0, 0)]`` with b the camera's baseline (camera 2: b = -0.06 m, 6 cm left of
    camera 0)."""
    f, b = kitti_layout.FOCAL, kitti_layout.BASELINES[camera]
    K = np.array([[f, 0.0, kitti_layout.CU], [0.0, f, kitti_layout.CV], [0.0, 0.0, 1.0]])
    return np.hstack([K, [[-f * b], [0.0], [0.0]]])


P_RECT_02 = camera_projection(2)

# The 12 edges of a box as pairs of :meth:`Box.corners` indices (bottom loop, top loop, verticals).
_EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4],
                   [0, 4], [1, 5], [2, 6], [3, 7]])


def camera_center_velo(P: np.ndarray = P_RECT_02, T_velo_to_rect: np.ndarray = T_VELO_TO_RECT) -> np.ndarray:
    """(3,) float64: the optical centre of the camera of projection ``P`` (3, 4), velodyne frame.

    The centre C (rect frame) is the null vector of P: ``P @ [C, 1] = 0``. In the idealised rig camera 2
    sits at (0.27, 0.06, -0.08) m: ahead of, left of and below the velodyne.
    """
    P = np.asarray(P, dtype=np.float64)
    c_rect = -np.linalg.solve(P[:, :3], P[:, 3])
    return (np.linalg.inv(T_velo_to_rect) @ np.append(c_rect, 1.0))[:3]


def camera_origin(T_w_velo: np.ndarray, P: np.ndarray = P_RECT_02,
                  T_velo_to_rect: np.ndarray = T_VELO_TO_RECT) -> np.ndarray:
    """(3,) float64: the camera's optical centre in the world, from the (4, 4) world-from-velodyne pose."""
    T = np.asarray(T_w_velo, dtype=np.float64)
    return T[:3, :3] @ camera_center_velo(P, T_velo_to_rect) + T[:3, 3]


def in_image(points: np.ndarray, T_w_velo: np.ndarray, P: np.ndarray = P_RECT_02,
             T_velo_to_rect: np.ndarray = T_VELO_TO_RECT, image_size: tuple[int, int] = IMAGE_SIZE,
             near: float = NEAR_PLANE) -> np.ndarray:
    """(N,) bool: which of the (N, 3) world points project into the image (in front of the near plane,
    within ``[0, W] x [0, H]``) of the camera on the sensor at pose ``T_w_velo`` (4, 4)."""
    T = np.asarray(T_velo_to_rect, dtype=np.float64) @ np.linalg.inv(np.asarray(T_w_velo, dtype=np.float64))
    rect = np.asarray(points, dtype=np.float64).reshape(-1, 3) @ T[:3, :3].T + T[:3, 3]
    P = np.asarray(P, dtype=np.float64)
    uvw = rect @ P[:, :3].T + P[:, 3]
    front = rect[:, 2] >= near
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = uvw[:, 0] / uvw[:, 2], uvw[:, 1] / uvw[:, 2]
    W, H = image_size
    return front & (u >= 0) & (u <= W) & (v >= 0) & (v <= H)


def _clip_near(corners_rect: np.ndarray, near: float) -> np.ndarray:
    """(K, 3) vertices of the box (corners (8, 3), rect frame) cut by the half-space z >= near: the
    corners in front plus every edge's crossing of the plane (K = 0 when the box lies wholly behind)."""
    front = corners_rect[:, 2] >= near
    a, b = corners_rect[_EDGES[:, 0]], corners_rect[_EDGES[:, 1]]
    cross = front[_EDGES[:, 0]] != front[_EDGES[:, 1]]
    s = (near - a[cross, 2]) / (b[cross, 2] - a[cross, 2])
    return np.vstack([corners_rect[front], a[cross] + s[:, None] * (b[cross] - a[cross])])


def image_box(box, P: np.ndarray = P_RECT_02, T_velo_to_rect: np.ndarray = T_VELO_TO_RECT,
              near: float = NEAR_PLANE) -> np.ndarray | None:
    """The 2D box of the projected 3D box, not clipped to the image.

    Args:
        box: :class:`~kitti_io.boxes.Box`, velodyne frame.
        P: (3, 4) projection of the camera (rect frame to pixels).
        T_velo_to_rect: (4, 4) velodyne to rectified camera 0.
        near: rect z (metres) at which the box is cut first (see :data:`NEAR_PLANE`).

    Returns:
        (4,) float64 ``u0, v0, u1, v1`` (pixels), or None when the box lies wholly behind the near plane.
    """
    T = np.asarray(T_velo_to_rect, dtype=np.float64)
    corners = box.corners() @ T[:3, :3].T + T[:3, 3]
    pts = _clip_near(corners, near)
    if not len(pts):
        return None
    uvw = pts @ np.asarray(P, dtype=np.float64)[:, :3].T + np.asarray(P, dtype=np.float64)[:, 3]
    uv = uvw[:, :2] / uvw[:, 2:3]
    return np.concatenate([uv.min(axis=0), uv.max(axis=0)])


def camera_truncation(box, P: np.ndarray = P_RECT_02, T_velo_to_rect: np.ndarray = T_VELO_TO_RECT,
                      image_size: tuple[int, int] = IMAGE_SIZE, near: float = NEAR_PLANE) -> float:
    """KITTI object-benchmark truncation: the fraction of the object's 2D box outside the image.

    The box is cut at the near plane, its vertices projected, and the 2D box of those compared with the
    image ``[0, W] x [0, H]``: ``1 - area(2D box within the image) / area(2D box)``.

    Args:
        box: :class:`~kitti_io.boxes.Box`, velodyne frame.
        P, T_velo_to_rect, near: as :func:`image_box`.
        image_size: (W, H) pixels.

    Returns:
        Truncation in [0, 1]; 1 for a box wholly behind the camera or projecting beside the image.
        On the real object-benchmark sample, with each frame's calibration, it gives KITTI's own
        truncated values to within 0.005 (0.06, 0.62, 0.90, 0.91, 0.98, 1.0 and 1.0 for 0.057, 0.618,
        0.902, 0.914, 0.984, 0.997 and 1.000).
    """
    bb = image_box(box, P, T_velo_to_rect, near)
    if bb is None:
        return 1.0
    W, H = image_size
    area = (bb[2] - bb[0]) * (bb[3] - bb[1])
    inside = max(0.0, min(bb[2], W) - max(bb[0], 0.0)) * max(0.0, min(bb[3], H) - max(bb[1], 0.0))
    if not area > 0.0:  # a degenerate projection (a zero-size box): in or out by its point
        return 0.0 if 0.0 <= bb[0] <= W and 0.0 <= bb[1] <= H else 1.0
    return float(np.clip(1.0 - inside / area, 0.0, 1.0))


#: :func:`truncation_level` thresholds, from KITTI raw drive 2011_09_26_0001's Car and Van tracklets
#: (352 poses) against :func:`camera_truncation` with that drive's calibration: level 0 poses reach
#: 0.11, level 1 span 0.15-0.97, level 2 0.93-1.0 (median 1.0); these thresholds misplace 2 of the 352.
TRUNCATED, OUT_OF_IMAGE = 0.12, 0.95


def truncation_level(trunc: float, truncated: float = TRUNCATED, out_of_image: float = OUT_OF_IMAGE) -> int:
    """KITTI raw-tracklet / tracking truncation level of a :func:`camera_truncation` value.

    Returns:
        0 in image (``trunc < truncated``), 1 truncated, 2 out of image (``trunc >= out_of_image``).
    """
    return 0 if trunc < truncated else 1 if trunc < out_of_image else 2


def surface_probes(vertices: np.ndarray, triangles: np.ndarray, n: int = 512, seed: int = 0,
                   min_z: float = 0.08) -> tuple[np.ndarray, np.ndarray]:
    """Probe points for :func:`occlusions`, drawn uniformly by area on a vehicle's surface.

    Args:
        vertices: (V, 3) float, vehicle body frame (z up, z = 0 the ground).
        triangles: (F, 3) int, counter-clockwise seen from outside (:class:`VehicleMesh`'s convention).
        n: points drawn before those below ``min_z`` are dropped.
        seed: sampling seed (deterministic).
        min_z: the underside and the tyres' contact patches, hidden by the road itself, are left out.

    Returns:
        ``(points (P, 3) float64, normals (P, 3) float64)``: body frame, outward unit normals.
    """
    from .sampling import sample_surface

    V = np.asarray(vertices, dtype=np.float64)
    T = np.asarray(triangles)
    pts, tri = sample_surface(V, T, n, seed=seed, return_index=True)
    a, b, c = (V[T[tri, k]] for k in range(3))
    nrm = np.cross(b - a, c - a)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    keep = pts[:, 2] > min_z
    return pts[keep], nrm[keep]


def facing_weights(points: np.ndarray, normals: np.ndarray | None, origin: np.ndarray) -> np.ndarray:
    """(N,) float64 weight of each probe in the silhouette: the cosine between its outward normal and
    the direction to ``origin`` where positive, 0 for a probe facing away; all 1 without ``normals``.

    Probes drawn uniformly by area and weighted so sum, over the facing side of a convex surface, to its
    area projected across the line of sight: each part of the silhouette counts by its size in the
    image, however slanted the surface behind it.
    """
    if normals is None:
        return np.ones(len(points))
    to_cam = np.asarray(origin, dtype=np.float64) - points
    cos = np.einsum("ij,ij->i", normals, to_cam) / np.maximum(np.linalg.norm(to_cam, axis=1), 1e-12)
    return np.clip(cos, 0.0, None)


#: :func:`occlusion_level` thresholds on the occluded share: 0 fully visible below PARTLY, 1 partly
#: occluded below LARGELY, 2 largely occluded, 3 unknown from UNKNOWN on (next to nothing visible). From
#: the real sample's Car and Van labels against their occluded share measured in the scan (the returns
#: whose ray meets the box: those before it over those before or in it; in simulated drives this
#: measure follows :func:`occlusions` within 0.03 on average): level 0 has a median share of 0.003, level
#: 1 of 0.15 (tracking 0000) and 0.39 (object benchmark), level 2 of 0.59 and 0.70; the thresholds
#: that misplace the fewest labels are 0.07-0.08 / 0.30-0.34 in tracking 0000 (47 of 322) and
#: 0.17 / 0.58 in the object frames (2 of 32); 0.1 / 0.4 misplace 55 and 8.
PARTLY, LARGELY, UNKNOWN = 0.1, 0.4, 0.98


def occlusion_level(amount: float, partly: float = PARTLY, largely: float = LARGELY, unknown: float = UNKNOWN) -> int:
    """KITTI occlusion level (0 fully visible, 1 partly, 2 largely occluded, 3 unknown) of an occluded
    share in [0, 1] (NaN, nothing of the object could be probed: 3)."""
    if not np.isfinite(amount) or amount >= unknown:
        return 3
    return 0 if amount < partly else 1 if amount < largely else 2


def occlusions(cast_rays: Callable, points: np.ndarray, owners: np.ndarray, origin: np.ndarray,
               normals: np.ndarray | None = None, image_mask: np.ndarray | None = None,
               tol: float = 0.05) -> dict[int, tuple[int, float]]:
    """Occlusion level and amount of every vehicle, as seen from ``origin``, in one ray-casting call.

    A ray goes from ``origin`` to each probe. Its first hit decides: the probe's own object (at the probe,
    or in front of it: self-occlusion, which is not occlusion) counts as visible; another object more
    than ``tol`` before the probe counts as occluded; a miss or a hit beyond the probe (a ray slipping past
    the surface by rounding) counts neither way. The amount is the weighted occluded share, each probe
    weighted by :func:`facing_weights` (probes facing away weigh 0).

    Args:
        cast_rays: rays (R, 6) float32 (world origin, unit direction) -> hits with ``.hit`` (R,) bool,
            ``.t`` (R,) distance, ``.object_id`` (R,) int (:meth:`kitti_io.sim.scene.Scene.cast_rays`).
        points: (N, 3) probe points of all vehicles, world frame.
        owners: (N,) int, the scene object id of each probe's vehicle.
        origin: (3,) the camera's centre, world frame (:func:`camera_origin`).
        normals: (N, 3) outward unit normals of the probes, world frame (None: every probe counts 1, the
            rule of drives made before this module).
        image_mask: (N,) bool, probes that project into the image (:func:`in_image`; None: all); the
            part of a vehicle outside the image is truncation, not occlusion.
        tol: metres; hits closer to the probe than this are the probe's own surface.

    Returns:
        ``{owner: (level, amount)}`` in the order owners first appear; amount NaN and level 3 for a
        vehicle none of whose probes counted.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    owners = np.asarray(owners).reshape(-1)
    if len(owners) != len(pts):
        raise ValueError(f"owners must have one id per probe ({len(pts)}), got {len(owners)}")
    origin = np.asarray(origin, dtype=np.float64).reshape(3)
    w = facing_weights(pts, normals, origin)
    if image_mask is not None:
        w = w * np.asarray(image_mask, dtype=bool).reshape(-1)
    d = pts - origin
    dist = np.linalg.norm(d, axis=1)
    use = (w > 0) & (dist > 0)
    own = np.zeros(len(pts), dtype=bool)
    other = np.zeros(len(pts), dtype=bool)
    if use.any():
        rays = np.hstack([np.broadcast_to(origin, (int(use.sum()), 3)), d[use] / dist[use, None]])
        hits = cast_rays(rays.astype(np.float32))
        hit, t, oid = (np.asarray(a).reshape(-1) for a in (hits.hit, hits.t, hits.object_id))
        own[use] = hit & (oid == owners[use])
        other[use] = hit & (oid != owners[use]) & (t < dist[use] - tol)
    out: dict[int, tuple[int, float]] = {}
    ids, first = np.unique(owners, return_index=True)
    for oid in ids[np.argsort(first)]:
        m = owners == oid
        w_own, w_other = float(w[m & own].sum()), float(w[m & other].sum())
        amount = w_other / (w_own + w_other) if w_own + w_other > 0 else float("nan")
        out[int(oid)] = (occlusion_level(amount), amount)
    return out


LABEL_MODES = ("kitti", "all")


@dataclass(frozen=True)
class LabelRule:
    """Whether a vehicle is labelled in a frame, and which frames make up its tracklets.

    Mode ``"kitti"`` (the default) labels what KITTI's annotators labelled: a vehicle in the image (within
    ``max_range``, camera truncation below ``max_truncation``) that can be seen there (occluded share
    below ``max_occlusion``, at least ``min_points`` scan points in its box); and, as they interpolated
    tracks between keyframes, it keeps a vehicle labelled through a spell of at most ``max_gap`` frames
    in the image but unseen. Mode ``"all"`` is the rule of drives made before this one: every vehicle
    within ``max_range`` of the sensor, seen or not (:data:`ALL_RULE`).

    Attributes:
        max_range: 80 m horizontal from the sensor: KITTI labels cars out to 70-80 m, and it is the
            simulator's LABEL_RANGE, so that both modes cover the same distances.
        max_truncation: 1.0, i.e. labelled while any of the box's 2D box is in the image: KITTI labels
            cars until they leave the image (object-benchmark truncation up to 0.98-1.0; in tracking
            0000 a van beside the ego is labelled with a 61 px strip of it in the image).
        max_occlusion: 0.8 of the silhouette hidden;
        min_points: 8 scan points in the box;
        max_gap: 2 frames (0.2 s) in the image but unseen, between two labelled frames, are labelled all
            the same, as the annotators' interpolation between keyframes did (tracking 0000's track 10
            has crops of 1 and 4 points in mid-track).

    The last three were tuned, on the simulated drives sim_00 and sim_01 (100 frames each) and on crop
    point counts only, to bring the share of Car crops within 40 m with under 10 points (real sample:
    2 of 243 in tracking 0000, 0 of 17 in the object frames, 0.8% together) and over all ranges (object
    frames: 1 of 20) near the real ones: 0.6% (8 of 1,319) and 6.5% under this rule, against 8.7% and
    45% when every vehicle within 80 m is labelled.
    """

    mode: str = "kitti"
    max_range: float = 80.0
    max_truncation: float = 1.0
    max_occlusion: float = 0.8
    min_points: int = 8
    max_gap: int = 2

    def __post_init__(self):
        if self.mode not in LABEL_MODES:
            raise ValueError(f"unknown label mode '{self.mode}'; choose one of {', '.join(LABEL_MODES)}")
        if self.max_gap < 0:
            raise ValueError(f"max_gap must be >= 0, got {self.max_gap}")

    def in_view(self, range_m, truncation=0.0):
        """In range and (mode "kitti") in the image, elementwise: bool, or (K,) bool for arrays.

        Args:
            range_m: horizontal distance of the box centre from the sensor, metres (scalar or (K,)).
            truncation: :func:`camera_truncation` (scalar or (K,)); mode "all" ignores it.
        """
        ok = np.asarray(range_m, dtype=np.float64) <= self.max_range
        if self.mode == "kitti":
            ok = ok & (np.asarray(truncation, dtype=np.float64) < self.max_truncation)
        return bool(ok) if np.ndim(ok) == 0 else ok

    def decide(self, range_m, truncation=0.0, occlusion=0.0, points=0):
        """Labelled in this frame on its own (before :meth:`tracks` fills gaps), elementwise.

        Args:
            range_m, truncation: as :meth:`in_view`.
            occlusion: occluded share from :func:`occlusions` (NaN, nothing seen: not labelled).
            points: scan points inside the box (:func:`kitti_io.boxes.points_in_boxes`).

        Returns:
            bool, or (K,) bool for array arguments. Mode "all" looks at ``range_m`` only.
        """
        ok = self.in_view(range_m, truncation)
        if self.mode == "kitti":
            occ = np.nan_to_num(np.asarray(occlusion, dtype=np.float64), nan=1.0)
            ok = ok & (occ < self.max_occlusion) & (np.asarray(points) >= self.min_points)
        return bool(ok) if np.ndim(ok) == 0 else ok

    def tracks(self, frames, labelled, in_view=None) -> list[list[int]]:
        """The frames of one vehicle's tracklets.

        Args:
            frames: (T,) int, ascending frame numbers where the vehicle was considered.
            labelled: (T,) bool, :meth:`decide` in those frames.
            in_view: (T,) bool, :meth:`in_view` in those frames (None: all True).

        Returns:
            Runs of consecutive frames, ascending: the labelled frames plus every gap of at most
            ``max_gap`` frames between two labelled ones whose frames are all considered and in view.
        """
        f = np.asarray(frames, dtype=np.int64).reshape(-1)
        lab = np.asarray(labelled, dtype=bool).reshape(-1).copy()
        view = np.ones(len(f), dtype=bool) if in_view is None else np.asarray(in_view, dtype=bool).reshape(-1)
        if not (len(lab) == len(view) == len(f)):
            raise ValueError(f"frames, labelled and in_view must have one entry per frame ({len(f)})")
        if np.any(np.diff(f) <= 0):
            raise ValueError("frames must be strictly ascending")
        idx = np.flatnonzero(lab)
        for a, b in zip(idx[:-1], idx[1:]):
            if 1 < b - a <= self.max_gap + 1 and f[b] - f[a] == b - a and view[a + 1:b].all():
                lab[a + 1:b] = True
        return contiguous_runs(f[lab])


KITTI_RULE = LabelRule()
ALL_RULE = LabelRule(mode="all", max_range=80.0, max_gap=0)


def contiguous_runs(frames) -> list[list[int]]:
    """Split ascending frame numbers into runs of consecutive frames: ``[3, 4, 5, 9, 10] -> [[3, 4, 5], [9, 10]]``.

    A raw tracklet covers consecutive frames; a vehicle that comes back after a longer spell unseen
    becomes a new tracklet, as in KITTI raw, where one object may have several."""
    runs: list[list[int]] = []
    for f in frames:
        if runs and f == runs[-1][-1] + 1:
            runs[-1].append(int(f))
        else:
            runs.append([int(f)])
    return runs
