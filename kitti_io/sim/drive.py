"""Simulated drives in the KITTI raw layout, with the complete shape of every vehicle.

``simulate_drive`` draws a street (:mod:`kitti_io.sim.street`), scans it frame by frame with the
HDL-64E model from the moving ego car (:mod:`kitti_io.sim.scanners`), and writes under a KITTI root:

  raw/<date>/calib_*.txt                                    idealised calibration (kitti_layout)
  raw/<date>/<date>_drive_<nnnn>_sync/velodyne_points/      data/*.bin, timestamps*.txt
  raw/<date>/<date>_drive_<nnnn>_sync/oxts/                 data/*.txt, timestamps.txt, dataformat.txt
  raw/<date>/<date>_drive_<nnnn>_sync/tracklet_labels.xml   vehicles within LABEL_RANGE of the sensor
  raw/<date>/<date>_drive_<nnnn>_sync/gt/                   <track_id>.npy (16,384 canonical points),
                                                            <track_id>.ply (mesh, canonical frame),
                                                            vehicles.csv (track_id, seed, body_type, l, w, h, ...)
  raw/<date>/<date>_drive_<nnnn>_sync/sim.json              seed, frames and street parameters

Labels: a vehicle is labelled in every frame where its box centre lies within LABEL_RANGE of the
sensor. ``occlusion`` (0 visible, 1 partly, 2 largely occluded) and ``amt_occlusion`` come from rays
cast at points on its surface: the share of those whose first hit is another object. ``truncation``
refers to the left colour camera's field of view as in KITTI (0 inside, 1 partly, 2 outside).

Each frame's scan uses its own generator, seeded by (seed, frame), and frames are written atomically
and logged, so an interrupted run continues where it stopped and gives the same bytes as an
uninterrupted one.
"""
from __future__ import annotations

import csv
import json
import os
import shutil
from functools import lru_cache
from pathlib import Path

import numpy as np
from ..progress import progress as progress_bar

from ..boxes import Box
from ..canonical import to_canonical
from ..errors import DataError
from ..tracklets import Tracklet, TrackletPose, write_tracklets
from . import kitti_layout
from .lidar_model import kitti_hdl64e, paint_reflectivity, vehicle_keep_prob
from .street import VEHICLE_ID_BASE, Street, VehiclePlan, make_street

SIM_DATE = "2099_01_01"
SIM_EPOCH = 4070952000.0  # 2099-01-01 12:00:00 UTC, the first scan's time
RATE_HZ = 10.0
LABEL_RANGE = 80.0  # metres from the sensor, horizontal
SCENE_RANGE = 125.0  # vehicles farther than this are left out of a frame's scene (beyond 120 m range)
CAMERA_HALF_FOV = np.arctan(1242.0 / 2 / kitti_layout.FOCAL)
GT_POINTS = 16384
PROGRESS = ".sim_progress.jsonl"
SIM_VERSION = 2  # bump when the scene or sensor model changes: cached drives are then remade


def _class_of(body_type: str) -> str:
    return {"van": "Van", "truck": "Truck"}.get(body_type, "Car")


@lru_cache(maxsize=512)
def _vehicle_mesh(seed: int, body_type: str):
    """Meshes are pure functions of (seed, body type): cache them across drives of one process."""
    from .vehicles import make_vehicle

    return make_vehicle(seed, body_type)


class _Fleet:
    """Vehicle meshes made on first use, with per-triangle keep probabilities and surface samples."""

    def __init__(self, street: Street):
        self.street = street
        self._cache: dict[int, tuple] = {}

    def get(self, plan: VehiclePlan):
        if plan.track_id not in self._cache:
            from .sampling import sample_surface

            mesh = _vehicle_mesh(plan.seed, plan.body_type)
            keep = vehicle_keep_prob(mesh)
            rng = np.random.default_rng(plan.seed)
            probes = sample_surface(mesh.vertices, mesh.triangles, 192, seed=plan.seed)
            probes = probes[probes[:, 2] > 0.08]  # the underside is hidden by the road itself
            reflectivity = paint_reflectivity(rng)
            self._cache[plan.track_id] = (mesh, keep, probes, reflectivity)
        return self._cache[plan.track_id]


def _world_vertices(mesh, plan: VehiclePlan, t: float) -> np.ndarray:
    x, y = plan.position(t)
    c, s = np.cos(plan.heading), np.sin(plan.heading)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return mesh.vertices @ R.T + [x, y, 0.0]


def _velo_box(mesh, plan: VehiclePlan, t: float, T_w_velo: np.ndarray) -> Box:
    x, y = plan.position(t)
    p = np.linalg.inv(T_w_velo) @ np.array([x, y, 0.0, 1.0])
    ego_yaw = np.arctan2(T_w_velo[1, 0], T_w_velo[0, 0])
    yaw = float(np.angle(np.exp(1j * (plan.heading - ego_yaw))))
    return Box(float(p[0]), float(p[1]), float(p[2]), mesh.length, mesh.width, mesh.height, yaw)


def _truncation(box: Box) -> int:
    corners = box.corners()
    inside = (corners[:, 0] > 0) & (np.abs(np.arctan2(corners[:, 1], corners[:, 0])) <= CAMERA_HALF_FOV)
    return 0 if inside.all() else (2 if not inside.any() else 1)


def _occlusions(scene, plans: list[VehiclePlan], probes_world: list[np.ndarray], origin) -> list[tuple[int, float]]:
    """KITTI occlusion state and amount of each vehicle, from rays cast at points on its surface.

    All vehicles' rays go into one ray-casting call (a call has a fixed cost of milliseconds). A probe
    ray whose first hit is the vehicle itself is visible or self-occluded; one that first hits another
    object before reaching the probe is occluded. The amount is occluded / (occluded + own).
    """
    if not plans:
        return []
    d = np.concatenate(probes_world) - origin
    dist = np.linalg.norm(d, axis=1)
    rays = np.hstack([np.broadcast_to(origin, d.shape), d / dist[:, None]]).astype(np.float32)
    hits = scene.cast_rays(rays)
    owner = np.concatenate([np.full(len(p), VEHICLE_ID_BASE + plan.track_id) for plan, p in zip(plans, probes_world)])
    own = hits.hit & (hits.object_id == owner)
    other = hits.hit & ~own & (hits.t < dist - 0.05)
    out, lo = [], 0
    for p in probes_world:
        hi = lo + len(p)
        n_own, n_other = int(own[lo:hi].sum()), int(other[lo:hi].sum())
        amt = n_other / (n_own + n_other) if n_own + n_other else 1.0
        out.append((0 if amt < 0.1 else 1 if amt < 0.5 else 2, float(amt)))
        lo = hi
    return out


def frame_scene(street: Street, frame: int, fleet: "_Fleet | None" = None):
    """The scene that frame ``frame`` of a drive of ``street`` scans (used by :func:`simulate_drive`).

    Args:
        street: the drive's street (``make_street(seed, frames, RATE_HZ)`` with the drive's sim.json).
        frame: frame index; the scan is taken at t = frame / RATE_HZ from ``street.ego_pose(t)``.
        fleet: the drive's vehicle-mesh cache (None: a new one).

    Returns:
        ``(scene, near)``: a :class:`~kitti_io.sim.scanners.Scene` in the world frame holding
        ``street.static`` and every vehicle within SCENE_RANGE of the sensor at t (object id
        ``VEHICLE_ID_BASE + plan.track_id``, the street's vehicle id, not the tracklet id), and the list of
        those vehicles' :class:`VehiclePlan`.
    """
    from .scanners import Scene

    fleet = _Fleet(street) if fleet is None else fleet
    t = frame / RATE_HZ
    origin = street.ego_pose(t)[:3, 3]
    scene = Scene()
    for part in street.static:
        scene.add_mesh(part.vertices, part.triangles, part.object_id, reflectivity=part.reflectivity)
    near = [p for p in street.vehicles if np.hypot(*(np.array(p.position(t)) - origin[:2])) < SCENE_RANGE]
    for plan in near:
        mesh, keep, _, refl = fleet.get(plan)
        scene.add_mesh(_world_vertices(mesh, plan, t), mesh.triangles, VEHICLE_ID_BASE + plan.track_id,
                       keep_prob=keep, reflectivity=refl)
    return scene, near


def drive_dir(root: str | Path, drive: int, date: str = SIM_DATE) -> Path:
    return Path(root) / "raw" / date / f"{date}_drive_{drive:04d}_sync"


def _check_args(root: Path, frames: int, seed) -> None:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise DataError(None, f"seed must be an integer, got {seed!r}")
    if int(frames) < 1:
        raise DataError(None, f"frame count must be at least 1, got {frames}")
    probe = root
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK):
        raise DataError(root, "output folder is not writable")


def simulate_drive(root: str | Path, drive: int, frames: int = 100, seed: int = 0, progress: bool | None = None,
                   date: str = SIM_DATE, replace_stale: bool = False) -> Path:
    """Simulate one drive into the KITTI root ``root``; returns the drive folder.

    Args:
        root: KITTI root to write into (created if needed).
        drive: drive number (the folder is ``<date>_drive_<drive:04d>_sync``).
        frames: number of scans (10 Hz).
        seed: fixes the street, the vehicles, the ego speed and every scan's noise.
        progress: show a progress bar (None: when stderr is a terminal).
        replace_stale: remove a drive made by another simulator version instead of refusing (for the
            cache, whose drives are the project's own; never for a folder the user named).
    """
    root = Path(root)
    _check_args(root, frames, seed)
    seed, frames = int(seed), int(frames)
    out = drive_dir(root, drive, date)
    settings = {"version": SIM_VERSION, "seed": seed, "frames": frames, "date": date, "drive": drive}
    manifest = out / "sim.json"
    if manifest.is_file() and replace_stale and json.loads(manifest.read_text()).get("version") != SIM_VERSION:
        shutil.rmtree(out)
    if manifest.is_file():
        old = json.loads(manifest.read_text())
        if {k: old.get(k) for k in settings} != settings:
            raise DataError(manifest, f"holds a simulated drive with other settings ({old.get('seed')=}, "
                                      f"{old.get('frames')=}); remove it or choose another --out")
        if old.get("complete"):
            return out
    elif out.exists() and any(out.iterdir()):
        raise DataError(out, "drive folder exists and is not a simulated drive; choose another --out")
    try:
        (out / "velodyne_points" / "data").mkdir(parents=True, exist_ok=True)
        kitti_layout.write_calibration(out.parent)
    except OSError as e:
        raise DataError(out, f"cannot write the output folder ({e.strerror})") from None
    street = make_street(seed, frames, RATE_HZ)
    manifest.write_text(json.dumps({**settings, "complete": False, "street": street.params}, indent=1))

    fleet = _Fleet(street)
    lidar = kitti_hdl64e()
    times = SIM_EPOCH + np.arange(frames) / RATE_HZ
    poses = np.stack([street.ego_pose(i / RATE_HZ) for i in range(frames)])
    labels = _read_progress(out / PROGRESS)
    with open(out / PROGRESS, "w") as log:  # rewrite the complete records only, then append
        for f in sorted(labels):
            log.write(json.dumps({"frame": f, "labels": labels[f]}) + "\n")
        for i in progress_bar(range(frames), desc=f"simulate {out.name}", unit="frame", progress=progress):
            bin_path = out / "velodyne_points" / "data" / f"{i:010d}.bin"
            if i in labels and bin_path.is_file():
                continue
            t = i / RATE_HZ
            T = poses[i]
            origin = T[:3, 3]
            scene, near = frame_scene(street, i, fleet)
            scan = lidar.scan(scene, T, rng=np.random.default_rng([seed, i]))
            tmp = bin_path.with_suffix(".tmp")
            scan.points.astype("<f4").tofile(tmp)
            os.replace(tmp, bin_path)
            boxes = {p.track_id: _velo_box(fleet.get(p)[0], p, t, T) for p in near}
            labelled = [p for p in near if np.hypot(boxes[p.track_id].x, boxes[p.track_id].y) <= LABEL_RANGE]
            occ = _occlusions(scene, labelled, [_probe_world(fleet.get(p)[2], p, t) for p in labelled], origin)
            frame_labels = [{"track_id": p.track_id, "box": boxes[p.track_id].as_array().tolist(), "occlusion": o,
                             "amt_occlusion": a, "truncation": _truncation(boxes[p.track_id])}
                            for p, (o, a) in zip(labelled, occ)]
            labels[i] = frame_labels
            log.write(json.dumps({"frame": i, "labels": frame_labels}) + "\n")
            log.flush()

    kitti_layout.write_timestamps(out / "velodyne_points" / "timestamps.txt", times)
    kitti_layout.write_timestamps(out / "velodyne_points" / "timestamps_start.txt", times - 0.05)
    kitti_layout.write_timestamps(out / "velodyne_points" / "timestamps_end.txt", times + 0.05)
    kitti_layout.write_oxts(out, poses, times)
    tracks = _tracklets(street, fleet, labels, frames)
    write_tracklets(out / "tracklet_labels.xml", [t for _, t in tracks])
    _write_ground_truth(out / "gt", street, fleet, [tid for tid, _ in tracks])
    manifest.write_text(json.dumps({**settings, "complete": True, "street": street.params,
                                    "track_ids": [tid for tid, _ in tracks]}, indent=1))
    (out / PROGRESS).unlink()
    return out


def _probe_world(probes: np.ndarray, plan: VehiclePlan, t: float) -> np.ndarray:
    x, y = plan.position(t)
    c, s = np.cos(plan.heading), np.sin(plan.heading)
    return probes @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T + [x, y, 0.0]


def _read_progress(path: Path) -> dict[int, list]:
    out: dict[int, list] = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                rec = json.loads(line)
                out[int(rec["frame"])] = rec["labels"]
            except (json.JSONDecodeError, KeyError, TypeError, ValueError):
                break
    return out


def _tracklets(street: Street, fleet: _Fleet, labels: dict[int, list], frames: int) -> list[tuple[int, Tracklet]]:
    """Tracklets in the order of first appearance; the tracklet index in the file is the track id
    kitti_io reads back, so vehicles are renumbered 0..K-1 in that order (vehicles.csv keeps both)."""
    per_track: dict[int, list[tuple[int, dict]]] = {}
    for f in range(frames):
        for lab in labels[f]:
            per_track.setdefault(lab["track_id"], []).append((f, lab))
    out = []
    for tid, entries in sorted(per_track.items(), key=lambda kv: (kv[1][0][0], kv[0])):
        frames_of = [f for f, _ in entries]
        assert frames_of == list(range(frames_of[0], frames_of[-1] + 1)), "a track left and re-entered the range"
        mesh = fleet.get(street.vehicles[tid])[0]
        poses = []
        for _, lab in entries:
            b = Box.from_array(lab["box"])
            poses.append(TrackletPose(b.x, b.y, b.z, 0.0, 0.0, b.yaw, 2, lab["occlusion"], 0, lab["truncation"],
                                      lab["amt_occlusion"], 0, 0.0, 0.0, 0))
        out.append((tid, Tracklet(_class_of(street.vehicles[tid].body_type), mesh.height, mesh.width, mesh.length,
                                  frames_of[0], tuple(poses))))
    return out


def _write_ground_truth(gt: Path, street: Street, fleet: _Fleet, track_ids: list[int]) -> None:
    import open3d as o3d

    from .sampling import sample_vehicle_canonical

    gt.mkdir(exist_ok=True)
    rows = []
    for new_id, tid in enumerate(track_ids):
        plan = street.vehicles[tid]
        mesh = fleet.get(plan)[0]
        np.save(gt / f"{new_id}.npy", sample_vehicle_canonical(mesh, GT_POINTS, seed=plan.seed).astype(np.float32))
        box = mesh.box()
        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(to_canonical(mesh.vertices, box)),
                                      o3d.utility.Vector3iVector(mesh.triangles.astype(np.int32)))
        o3d.io.write_triangle_mesh(str(gt / f"{new_id}.ply"), m, write_ascii=False)
        rows.append({"track_id": new_id, "street_vehicle": tid, "seed": plan.seed, "body_type": plan.body_type,
                     "type": _class_of(plan.body_type), "l": mesh.length, "w": mesh.width, "h": mesh.height,
                     "parked": int(plan.parked), "speed": plan.speed})
    with open(gt / "vehicles.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["track_id"])
        w.writeheader()
        w.writerows(rows)
