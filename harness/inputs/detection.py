"""A crop and a box that owe nothing to the label but a detector's rough region (box source ``detected``).

The ``estimated`` source fits a box to the points of the labelled box and takes the labelled sizes, so
its boxes sit almost where the labels are. This module is what a real pipeline could have instead
(docs/design.md, Box sources):

1. **Region of interest** (a stand-in for a detector's box): of the label it keeps only the centre and
   the axis, each through a stated, seeded draw: the centre shifted by ``offset_m`` metres in a
   uniformly drawn xy direction, the axis turned by a yaw drawn uniformly in
   ``[-yaw_offset_deg, +yaw_offset_deg]``, both from ``numpy.random.default_rng([seed, frame, track_id])``.
   The axis carries no heading direction (the yaw is taken in [-pi/2, pi/2)) unless ``heading_prior``.
   The region's length, width and height are the class means (:data:`CLASS_MEAN_SIZES`), and its bottom
   is the ground plane of step 2 under its centre: no size, height or bottom of the label reaches it.
   The points are cut with that region enlarged by ``margin_m`` on every side (length, width, and above
   and below).
2. **Ground removal**: a plane ``z = a x + b y + c`` fitted to the lowest point of each
   ``ground_cell_m`` grid cell within ``ground_radius_m`` of the region's centre, at any height (iteratively refitted to the
   cells within ``ground_inlier_m`` of it, so the cells under and on the car drop out); points less than
   ``ground_clearance_m`` above it are ground.
3. **Clustering**: DBSCAN (Open3D ``cluster_dbscan``, ``eps_m``, ``min_points``) of the remaining points;
   every cluster with at least ``inside_share`` of its points inside the (un-enlarged) region is kept
   (a sparse far car falls apart into several clusters), or, when none is, the one with most points
   inside it (the largest cluster when none has a point inside); the rest (other objects, walls, vegetation, DBSCAN noise) is dropped. The kept cluster is the partial crop that is registered and
   completed, so the partial-partial baseline uses it too.
4. **Box**: :func:`harness.inputs.box_fit.estimate_box` on the cluster, its axis from the L-shape fit
   (:func:`harness.inputs.box_fit.lshape_angle`: on procedural drives it misses the axis by more than 10 deg
   for 11% of the detected crops, the minimum-area rectangle for 36%), with the class-mean sizes
   (:data:`CLASS_MEAN_SIZES`, KITTI statistics, never the track's label) as prior; its bottom is put
   on the fitted ground plane below its centre. The heading keeps the 180-degree ambiguity unless
   ``heading_prior`` (then it is resolved towards the region's yaw, the detector's heading).

Nothing of the label reaches the crop or the box except through the region, whose error is stated.
"""  # noqa: E501
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from kitti_io.boxes import Box, points_in_boxes
from kitti_io.crops import Crop
from kitti_io.drive import Drive
from kitti_io.errors import SettingError

__all__ = ["CLASS_MEAN_SIZES", "DetectionParams", "Detection", "detection_region", "fit_ground_plane",
           "detect_object", "detect_frame"]

# Mean (length, width, height) in metres of the KITTI object-benchmark training labels per class, as used
# for the size priors of Frustum PointNets (Qi et al., CVPR 2018); the statistics of the whole training
# set, not of any track the harness evaluates.
CLASS_MEAN_SIZES: dict[str, tuple[float, float, float]] = {
    "Car": (3.88, 1.63, 1.53),
    "Van": (5.06, 1.90, 2.21),
    "Truck": (10.14, 2.59, 3.25),
    "Tram": (16.17, 2.53, 3.53),
    "Misc": (3.64, 1.54, 1.92),
    "Pedestrian": (0.84, 0.66, 1.76),
    "Person_sitting": (0.80, 0.60, 1.27),
    "Cyclist": (1.76, 0.60, 1.74),
}


#: the :class:`DetectionParams` fields set by a command-line option, as :class:`kitti_io.errors.SettingError`
#: names them (``field=option``: ``offset_m`` is ``--detect-offset``).
OPTIONS = {"margin_m": "margin_m=detect_margin", "offset_m": "offset_m=detect_offset",
           "yaw_offset_deg": "yaw_offset_deg=detect_yaw", "seed": "seed=detect_seed"}


@dataclass(frozen=True)
class DetectionParams:
    """Settings of the ``detected`` crops and boxes (module docstring); lengths in metres."""

    margin_m: float = 0.5
    offset_m: float = 0.3
    yaw_offset_deg: float = 10.0
    seed: int = 0
    ground_radius_m: float = 8.0
    ground_cell_m: float = 0.5
    ground_inlier_m: float = 0.15
    ground_clearance_m: float = 0.2
    eps_m: float = 0.5
    min_points: int = 3
    inside_share: float = 0.5

    def __post_init__(self) -> None:
        """Raises :class:`kitti_io.errors.SettingError` naming the bad setting; the four with a command-line
        option as it is spelled there (:data:`OPTIONS`: ``--detect-offset``, ...)."""
        for k in ("margin_m", "offset_m", "yaw_offset_deg", "ground_clearance_m"):
            if not getattr(self, k) >= 0:
                raise SettingError(f"{{}} must be >= 0, got {getattr(self, k)}", OPTIONS.get(k, k))
        for k in ("ground_radius_m", "ground_cell_m", "ground_inlier_m", "eps_m"):
            if not getattr(self, k) > 0:
                raise SettingError(f"{{}} must be > 0, got {getattr(self, k)}", k)
        if not 0.0 < self.inside_share <= 1.0:
            raise SettingError(f"{{}} must be in (0, 1], got {self.inside_share}", "inside_share")
        if self.min_points < 1:
            raise SettingError(f"{{}} must be >= 1, got {self.min_points}", "min_points")
        if self.seed < 0:
            raise SettingError(f"{{}} must be >= 0, got {self.seed}", OPTIONS["seed"])

    def to_dict(self) -> dict:
        return asdict(self)

    def describe(self) -> str:
        return (f"a detector stand-in region (the labelled box shifted {self.offset_m:g} m in a seeded direction "
                f"and turned by up to {self.yaw_offset_deg:g} deg, seed {self.seed}) enlarged by "
                f"{self.margin_m:g} m; ground removed ({self.ground_clearance_m:g} m above a local plane fit); "
                f"DBSCAN (eps {self.eps_m:g} m, min {self.min_points} points), the clusters mostly inside the "
                f"region kept; box fitted to them (L-shape heading) with KITTI class-mean sizes")


@dataclass(frozen=True)
class Detection:
    """What the pipeline found for one labelled object.

    Attributes:
        box: the box fitted to the kept cluster (velodyne frame); the completion is made in it.
        region: the detector stand-in region (un-enlarged).
        ground: (a, b, c) of the ground plane ``z = a x + b y + c`` (velodyne frame).
        n_region: points in the enlarged region.
        n_ground: of those, points removed as ground.
        n_clusters: DBSCAN clusters among the rest.
        n_kept: points of the kept cluster (the crop).
    """

    box: Box
    region: Box
    ground: tuple[float, float, float]
    n_region: int
    n_ground: int
    n_clusters: int
    n_kept: int


def detection_region(label: Box, frame: int, track_id: int, params: DetectionParams, obj_type: str = "Car",
                     ground_z: float = 0.0, heading_prior: bool = False) -> Box:
    """The detector stand-in region of one labelled object (module docstring, step 1).

    Args:
        label: the labelled box: only its centre and yaw are read, through the seeded shift and turn.
        obj_type: the class, whose mean sizes the region takes (:data:`CLASS_MEAN_SIZES`).
        ground_z: the region's bottom (the fitted ground under its centre), velodyne z.
        heading_prior: keep the label's heading direction; otherwise the yaw is an axis in [-pi/2, pi/2).
    """
    rng = np.random.default_rng([int(params.seed), int(frame), int(track_id)])
    direction, turn = rng.uniform(0.0, 2 * np.pi), rng.uniform(-1.0, 1.0)
    cx, cy = label.x, label.y
    yaw = label.yaw + np.radians(params.yaw_offset_deg) * turn
    if not heading_prior and not -np.pi / 2 <= yaw < np.pi / 2:  # an axis: no direction (exact when inside)
        yaw = float((yaw + np.pi / 2) % np.pi - np.pi / 2)
    L, W, H = CLASS_MEAN_SIZES[obj_type]
    return Box(float(cx + params.offset_m * np.cos(direction)), float(cy + params.offset_m * np.sin(direction)),
               float(ground_z), L, W, H, float(yaw))


def fit_ground_plane(points: np.ndarray, cell: float = 0.5, inlier: float = 0.15,
                     iterations: int = 5) -> tuple[float, float, float] | None:
    """Ground plane ``z = a x + b y + c`` under a patch of scan (velodyne frame, metres).

    The lowest point of each ``cell`` x ``cell`` xy grid cell is a ground candidate; a least-squares
    plane is fitted to the candidates, then refitted ``iterations`` times to the candidates within
    ``inlier`` of it (the first fit starts from the horizontal plane at the candidates' lower quartile,
    so cells under or on an object, whose lowest point is above the ground, drop out).

    Args:
        points: (N, >=3) the patch.

    Returns:
        (a, b, c), or None with fewer than 3 candidate cells near a plane.
    """
    p = np.asarray(points, dtype=np.float64)[:, :3]
    if len(p) < 3:
        return None
    ij = np.floor(p[:, :2] / cell).astype(np.int64)
    _, inv = np.unique(ij, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    order = np.lexsort((p[:, 2], inv))  # by cell, then height: the first of each cell is its lowest
    first = order[np.r_[True, inv[order][1:] != inv[order][:-1]]]
    cand = p[first]
    if len(cand) < 3:
        return None
    coef = np.array([0.0, 0.0, float(np.quantile(cand[:, 2], 0.25))])
    design = np.column_stack([cand[:, 0], cand[:, 1], np.ones(len(cand))])
    for _ in range(iterations):
        keep = np.abs(design @ coef - cand[:, 2]) <= inlier
        if keep.sum() < 3:
            return None
        coef = np.linalg.lstsq(design[keep], cand[keep, 2], rcond=None)[0]
    return float(coef[0]), float(coef[1]), float(coef[2])


def _dbscan(points: np.ndarray, eps: float, min_points: int) -> np.ndarray:
    """(N,) int cluster labels of Open3D's DBSCAN (-1: noise), on one thread so the labels never vary."""
    import open3d as o3d
    from open3d import utility

    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points[:, :3], dtype=np.float64)))
    threads = utility.get_max_threads()
    utility.set_max_threads(1)
    try:
        return np.asarray(cloud.cluster_dbscan(float(eps), int(min_points), print_progress=False), dtype=np.int64)
    finally:
        utility.set_max_threads(threads)


def detect_object(scan: np.ndarray, label: Box, obj_type: str, frame: int, track_id: int,
                  params: DetectionParams, heading_prior: bool = False) -> tuple[np.ndarray, Detection]:
    """The cleaned cluster and fitted box of one labelled object (module docstring).

    Args:
        scan: (N, 4) the frame's scan, velodyne frame.
        label: the labelled box (only its region stand-in is used: :func:`detection_region`).
        obj_type: the class, for :data:`CLASS_MEAN_SIZES` (unknown classes: ValueError).

    Returns:
        ``(points, detection)``: (K, 4) the kept cluster (K may be 0) and :class:`Detection`. With no
        point left the box is the region with the class-mean sizes.
    """
    if obj_type not in CLASS_MEAN_SIZES:
        raise ValueError(f"no class-mean size for class {obj_type!r}; known: {', '.join(CLASS_MEAN_SIZES)}")
    from harness.inputs.box_fit import estimate_box

    pts = np.asarray(scan)
    # The region's xy centre does not depend on its bottom, so the ground is fitted around it first.
    centre = detection_region(label, frame, track_id, params, obj_type, 0.0, heading_prior)
    near = np.hypot(pts[:, 0] - centre.x, pts[:, 1] - centre.y) <= params.ground_radius_m
    plane = fit_ground_plane(pts[near], params.ground_cell_m, params.ground_inlier_m)
    if plane is None:  # no ground seen: a flat plane at the patch's 5th height percentile
        # (with no point near at all, the road under a KITTI roof-mounted sensor, 1.73 m down)
        z0 = float(np.quantile(pts[near, 2], 0.05)) if near.any() else -1.73
        plane = (0.0, 0.0, z0)
    a, b, c = plane
    region = detection_region(label, frame, track_id, params, obj_type, a * centre.x + b * centre.y + c,
                              heading_prior)
    m = params.margin_m
    big = Box(region.x, region.y, region.z - m, region.l + 2 * m, region.w + 2 * m, region.h + 2 * m, region.yaw)
    inside = points_in_boxes(pts, [big])[0]
    cand = pts[inside]
    above = cand[:, 2] > a * cand[:, 0] + b * cand[:, 1] + c + params.ground_clearance_m
    rest = cand[above]
    labels = _dbscan(rest, params.eps_m, params.min_points)
    n_clusters = int(labels.max() + 1) if len(labels) else 0
    kept = np.zeros((0, pts.shape[1]), dtype=pts.dtype)
    if n_clusters:
        in_region = points_in_boxes(rest, [region])[0]
        size = np.bincount(labels[labels >= 0], minlength=n_clusters)
        score = np.bincount(labels[(labels >= 0) & in_region], minlength=n_clusters)
        # A sparse car falls apart into several clusters: every cluster mostly inside the region is kept;
        # clutter that only reaches into the margin (walls, the next car) is mostly outside it.
        keep = score >= params.inside_share * size
        if not keep.any():  # the cluster with most points in the region, or else the largest (first on ties)
            keep[int(np.argmax(score)) if score.max() > 0 else int(np.argmax(size))] = True
        kept = rest[keep[np.maximum(labels, 0)] & (labels >= 0)]
    prior = region
    if len(kept):
        box = estimate_box(kept, prior, heading_prior=heading_prior, orientation="lshape")
    else:
        box = prior
    box = Box(box.x, box.y, a * box.x + b * box.y + c, box.l, box.w, box.h, box.yaw)
    det = Detection(box, region, (float(a), float(b), float(c)), int(inside.sum()), int((~above).sum()),
                    n_clusters, int(len(kept)))
    return kept, det


def detect_frame(drive: Drive, frame: int, classes: tuple[str, ...], params: DetectionParams,
                 heading_prior: bool = False, points: np.ndarray | None = None) -> list[tuple[Crop, Detection]]:
    """Every labelled object of ``frame`` of a class in ``classes``, cut and boxed by the pipeline.

    Returns:
        ``[(crop, detection)]``: the crop's points are the kept cluster, its ``box`` stays the label
        (the ground truth of the motion and of the box errors).
    """
    labels = drive.labels(frame, classes)
    if not labels:
        return []
    scan = drive.points(frame) if points is None else points
    t = drive.timestamp(frame)
    out = []
    for o in labels:
        pts, det = detect_object(scan, o.box, o.type, frame, o.track_id, params, heading_prior)
        out.append((Crop(drive.name, frame, o.track_id, o.type, o.box, pts, t, o.occlusion, o.truncation), det))
    return out
