"""Simulated drives in the KITTI raw layout, with the complete shape of every vehicle.

``simulate_drive`` draws a street (:mod:`kitti_io.sim.street`), scans it frame by frame with the
HDL-64E model from the moving ego car (:mod:`kitti_io.sim.hdl64e`), and writes under a KITTI root:

  raw/<date>/calib_*.txt                                    idealised calibration (kitti_layout)
  raw/<date>/<date>_drive_<nnnn>_sync/velodyne_points/      data/*.bin, timestamps*.txt
  raw/<date>/<date>_drive_<nnnn>_sync/oxts/                 data/*.txt, timestamps.txt, dataformat.txt
  raw/<date>/<date>_drive_<nnnn>_sync/tracklet_labels.xml   vehicles within LABEL_RANGE of the sensor
  raw/<date>/<date>_drive_<nnnn>_sync/gt/                   <track_id>.npy (16,384 canonical points),
                                                            <track_id>.ply (mesh, canonical frame),
                                                            vehicles.csv (track_id, seed, body_type, l, w, h, ...)
  raw/<date>/<date>_drive_<nnnn>_sync/sim.json              seed, frames and street parameters (written last)
  raw/<date>/<date>_drive_<nnnn>_sync/sim.partial.json      while unfinished: settings, finished frames

Labels: a vehicle is labelled in every frame where its box centre lies within LABEL_RANGE of the
sensor. ``occlusion`` (0 visible, 1 partly, 2 largely occluded) and ``amt_occlusion`` come from rays
cast at points on its surface: the share of those whose first hit is another object. ``truncation``
refers to the left colour camera's field of view as in KITTI (0 inside, 1 partly, 2 outside).

Each frame's scan uses its own generator, seeded by (seed, frame), and every file is written
atomically (:mod:`kitti_io.atomic`); each finished frame's size and SHA-256 go into sim.partial.json,
so an interrupted run continues where it stopped (redoing any frame that no longer verifies) and gives
the same bytes as an uninterrupted one. One process at a time writes a drive (:mod:`kitti_io.runlock`);
a second one waits for it.
"""
from __future__ import annotations

import contextlib
import csv
import json
import os
import re
import shlex
import shutil
import sys
import time
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..atomic import atomic_open, atomic_write_bytes, atomic_write_json, atomic_save_npy, file_record, verify_file
from ..boxes import Box, yaw_matrix
from ..canonical import to_canonical
from ..errors import DataError
from ..progress import progress as progress_bar
from ..runlock import LOCK_NAME, run_lock
from ..sequences import SIM_DATE, SIM_MANIFEST
from ..tracklets import Tracklet, TrackletPose, write_tracklets
from . import kitti_layout
from .lidar_model import kitti_hdl64e, paint_reflectivity, vehicle_keep_prob
from .street import VEHICLE_ID_BASE, Street, VehiclePlan, make_street

SIM_EPOCH = 4070952000.0  # 2099-01-01 12:00:00 UTC, the first scan's time
RATE_HZ = 10.0
LABEL_RANGE = 80.0  # metres from the sensor, horizontal
SCENE_RANGE = 125.0  # vehicles farther than this are left out of a frame's scene (beyond 120 m range)
CAMERA_HALF_FOV = np.arctan(1242.0 / 2 / kitti_layout.FOCAL)
GT_POINTS = 16384
SIM_VERSION = 2  # bump when the scene or sensor model changes: cached drives are then remade
SEED_MAX = 2**32 - 1  # numpy's legacy seed range, so that a seed suits every numpy generator
MANIFEST = SIM_MANIFEST  # written last: the drive is complete (kitti_io.sequences reads it)
PARTIAL = "sim.partial.json"  # written first: settings, then each finished frame's file record and labels
LOCK_WAIT_S = 3600.0  # a second simulation of one drive waits this long for the first (a drive takes minutes)
LOCK_POLL_S = 2.0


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
    return mesh.vertices @ yaw_matrix(plan.heading).T + [x, y, 0.0]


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
        ``(scene, near)``: a :class:`~kitti_io.sim.scene.Scene` in the world frame holding
        ``street.static`` and every vehicle within SCENE_RANGE of the sensor at t (object id
        ``VEHICLE_ID_BASE + plan.track_id``, the street's vehicle id, not the tracklet id), and the list of
        those vehicles' :class:`VehiclePlan`.
    """
    from .scene import Scene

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


def _whole(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _check_args(root: Path, drive, frames, seed) -> tuple[int, int, int]:
    """Refuse bad arguments before anything is written; returns (drive, frames, seed) as ints."""
    def show(v):
        return str(int(v)) if _whole(v) else repr(v)

    if not _whole(seed) or not 0 <= seed <= SEED_MAX:
        raise DataError(None, f"seed must be an integer from 0 to {SEED_MAX}, got {show(seed)}")
    if not _whole(frames) or frames < 1:
        raise DataError(None, f"frame count must be an integer of at least 1, got {show(frames)}")
    if not _whole(drive) or not 0 <= drive <= 9999:
        raise DataError(None, f"drive number must be an integer from 0 to 9999, got {show(drive)}")
    probe = root
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK):
        raise DataError(root, "output folder is not writable")
    return int(drive), int(frames), int(seed)


def _read_json(path: Path) -> dict | None:
    try:
        obj = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return obj if isinstance(obj, dict) else None


def _finished(out: Path, settings: dict, replace_stale: bool) -> bool:
    """Whether ``out`` holds the complete drive of ``settings``.

    Raises:
        DataError: it holds a complete drive of other settings (kept; a drive of another simulator
            version is instead reported unfinished, and so replaced, when ``replace_stale``).
    """
    old = _read_json(out / MANIFEST)
    if old is None or not old.get("complete") or (replace_stale and old.get("version") != SIM_VERSION):
        return False
    if {k: old.get(k) for k in settings} != settings:
        raise DataError(out / MANIFEST, f"holds a complete simulated drive with other settings (seed {old.get('seed')}, "
                                        f"{old.get('frames')} frames, simulator version {old.get('version')}); "
                                        f"delete {out} or choose another --out")
    return True


def _ours(out: Path) -> bool:
    return (out / MANIFEST).exists() or (out / PARTIAL).exists()


def _refuse_foreign(out: Path) -> None:
    """DataError when ``out`` holds files but neither manifest: it cannot be told from a folder of the
    user's, so it is left as it is. Empty folders (all that a run of an older version killed before its
    manifest left, with a ``--seed -1`` for one) lose nothing and are used."""
    if not out.is_dir() or _ours(out):
        return
    own = re.compile(rf"{re.escape(LOCK_NAME)}|\.{re.escape(PARTIAL)}\.\d+\.tmp")  # a new run killed at once
    files = sorted(p.relative_to(out) for p in out.rglob("*")
                   if not p.is_dir() and not (p.parent == out and own.fullmatch(p.name)))
    if files:
        raise DataError(out, f"holds files ({files[0]}, {len(files)} in all) but no {MANIFEST} or {PARTIAL}, so it "
                             f"may not be a simulated drive and is left alone; delete it (rm -r {shlex.quote(str(out))}) "
                             f"to simulate here, or choose another --out")


def _clear(out: Path) -> None:
    """Empty the drive folder ``out`` (known to be ours or to hold no files), keeping the lock held on it."""
    for p in out.iterdir():
        if p.name != LOCK_NAME:
            shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()


def _resumable(out: Path, settings: dict) -> dict[int, dict]:
    """Frames that an unfinished run of the same ``settings`` recorded in ``PARTIAL``:
    ``{frame: {"bin": file_record, "labels": [...]}}`` (checked against the files before reuse).
    Anything else in ``out`` (a run of other settings, an outdated or older-format drive) is removed."""
    part = _read_json(out / PARTIAL)
    if part is not None and {k: part.get(k) for k in settings} == settings:
        for tmp in out.rglob(".*.tmp"):  # temporaries of writes cut off by a kill -9
            tmp.unlink()
        done = part.get("done")
        return {int(f): rec for f, rec in done.items()} if isinstance(done, dict) else {}
    if _ours(out):
        old = part or _read_json(out / MANIFEST) or {}
        print(f"note: {out}: replacing an unfinished or outdated simulation (seed {old.get('seed')}, "
              f"{old.get('frames')} frames, simulator version {old.get('version')})", file=sys.stderr)
    _clear(out)
    return {}


@contextlib.contextmanager
def _drive_lock(out: Path, name: str, wait_s: float):
    """Hold ``run_lock`` on the drive folder ``out`` for the block; while another live simulation
    holds it, say so once and wait for it (up to ``wait_s`` seconds, then its DataError)."""
    deadline = time.monotonic() + wait_s
    noted = False
    with contextlib.ExitStack() as stack:
        while True:
            try:
                stack.enter_context(run_lock(out, "simulation"))
                break
            except DataError as e:
                if not e.reason.startswith("another") or time.monotonic() >= deadline:
                    raise
                if not noted:
                    pid = (_read_json(out / LOCK_NAME) or {}).get("pid")
                    print(f"note: waiting for pid {pid} simulating {name} ({out}), up to {wait_s:g} s",
                          file=sys.stderr)
                    noted = True
                time.sleep(LOCK_POLL_S)
        yield


def _write_frame(path: Path, points: np.ndarray) -> dict:
    """Write one scan ((N, 4) x, y, z, reflectance, velodyne frame) as a KITTI .bin; returns its file_record."""
    atomic_write_bytes(path, np.ascontiguousarray(points, dtype="<f4").tobytes())
    return file_record(path)


def drive_is_made(root: str | Path, drive: int, frames: int = 100, seed: int = 0, date: str = SIM_DATE,
                  replace_stale: bool = False) -> bool:
    """Whether ``root`` holds the complete drive of these settings, so that :func:`simulate_drive` with the
    same arguments returns at once; DataError when it holds a complete drive of other settings."""
    out = drive_dir(root, drive, date)
    settings = {"version": SIM_VERSION, "seed": seed, "frames": frames, "date": date, "drive": drive}
    return _finished(out, settings, replace_stale) and not (out / PARTIAL).exists()


def simulate_drive(root: str | Path, drive: int, frames: int = 100, seed: int = 0, progress: bool | None = None,
                   date: str = SIM_DATE, replace_stale: bool = False, wait_s: float = LOCK_WAIT_S) -> Path:
    """Simulate one drive into the KITTI root ``root``; returns the drive folder.

    A run writes ``sim.partial.json`` (the settings, then each finished frame's file record and labels)
    before anything else and ``sim.json`` last. A folder with ``sim.partial.json`` of the same settings is
    continued (frames whose file still verifies are kept, the rest redone); one of other settings, or
    outdated, is replaced; a folder with files and neither manifest is refused, never deleted.

    Args:
        root: KITTI root to write into (created if needed).
        drive: drive number 0..9999 (the folder is ``<date>_drive_<drive:04d>_sync``).
        frames: number of scans (10 Hz), at least 1.
        seed: 0..SEED_MAX; fixes the street, the vehicles, the ego speed and every scan's noise.
        progress: show a progress bar (None: when stderr is a terminal).
        replace_stale: remove a drive made by another simulator version instead of refusing (for the
            cache, whose drives are the project's own; never for a folder the user named).
        wait_s: how long to wait for another process simulating the same drive.

    Raises:
        DataError: a bad argument (before anything is written), a folder that is not a simulated drive,
            a complete drive of other settings, another simulation still running after ``wait_s``, or a
            failed write (what was finished is kept for a re-run).
    """
    root = Path(root)
    drive, frames, seed = _check_args(root, drive, frames, seed)
    out = drive_dir(root, drive, date)
    settings = {"version": SIM_VERSION, "seed": seed, "frames": frames, "date": date, "drive": drive}
    if _finished(out, settings, replace_stale) and not (out / PARTIAL).exists():
        return out  # without the lock: a complete drive is only read (and may be read-only)
    _refuse_foreign(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise DataError(out, f"cannot write the output folder ({e.strerror})") from None
    name = f"sim_{drive:02d}" if date == SIM_DATE and drive < 100 else out.name
    with _drive_lock(out, name, wait_s):
        if _finished(out, settings, replace_stale):  # made meanwhile by the run we waited for
            (out / PARTIAL).unlink(missing_ok=True)
            return out
        _refuse_foreign(out)
        try:
            _simulate(out, settings, _resumable(out, settings), progress)
        except OSError as e:
            raise DataError(out, f"cannot write the simulated drive ({e.strerror}); the frames written so far are "
                                 f"kept and a re-run continues") from None
    return out


def _simulate(out: Path, settings: dict, done: dict[int, dict], progress: bool | None) -> None:
    """Write the drive of ``settings`` into ``out`` (ours, locked), reusing the verified frames of ``done``."""
    seed, frames = settings["seed"], settings["frames"]
    street = make_street(seed, frames, RATE_HZ)
    partial = {**settings, "complete": False, "street": street.params}
    atomic_write_json(out / PARTIAL, {**partial, "done": {str(f): r for f, r in sorted(done.items())}}, indent=None)
    (out / "velodyne_points" / "data").mkdir(parents=True, exist_ok=True)
    kitti_layout.write_calibration(out.parent)

    fleet = _Fleet(street)
    lidar = kitti_hdl64e()
    times = SIM_EPOCH + np.arange(frames) / RATE_HZ
    poses = np.stack([street.ego_pose(i / RATE_HZ) for i in range(frames)])
    kept: dict[int, dict] = {}
    for i in progress_bar(range(frames), desc=f"simulate {out.name}", unit="frame", progress=progress):
        bin_path = out / "velodyne_points" / "data" / f"{i:010d}.bin"
        if i in done and verify_file(bin_path, done[i].get("bin")):
            kept[i] = done[i]
            continue
        t = i / RATE_HZ
        T = poses[i]
        origin = T[:3, 3]
        scene, near = frame_scene(street, i, fleet)
        scan = lidar.scan(scene, T, rng=np.random.default_rng([seed, i]))
        record = _write_frame(bin_path, scan.points)
        boxes = {p.track_id: _velo_box(fleet.get(p)[0], p, t, T) for p in near}
        labelled = [p for p in near if np.hypot(boxes[p.track_id].x, boxes[p.track_id].y) <= LABEL_RANGE]
        occ = _occlusions(scene, labelled, [_probe_world(fleet.get(p)[2], p, t) for p in labelled], origin)
        frame_labels = [{"track_id": p.track_id, "box": boxes[p.track_id].as_array().tolist(), "occlusion": o,
                         "amt_occlusion": a, "truncation": _truncation(boxes[p.track_id])}
                        for p, (o, a) in zip(labelled, occ)]
        kept[i] = {"bin": record, "labels": frame_labels}
        atomic_write_json(out / PARTIAL, {**partial, "done": {str(f): r for f, r in sorted(kept.items())}},
                          indent=None)

    labels = {f: r["labels"] for f, r in kept.items()}
    kitti_layout.write_timestamps(out / "velodyne_points" / "timestamps.txt", times)
    kitti_layout.write_timestamps(out / "velodyne_points" / "timestamps_start.txt", times - 0.05)
    kitti_layout.write_timestamps(out / "velodyne_points" / "timestamps_end.txt", times + 0.05)
    kitti_layout.write_oxts(out, poses, times)
    tracks = _tracklets(street, fleet, labels, frames)
    write_tracklets(out / "tracklet_labels.xml", [t for _, t in tracks])
    _write_ground_truth(out / "gt", street, fleet, [tid for tid, _ in tracks])
    atomic_write_json(out / MANIFEST, {**settings, "complete": True, "street": street.params,
                                       "track_ids": [tid for tid, _ in tracks]})
    (out / PARTIAL).unlink()


def _probe_world(probes: np.ndarray, plan: VehiclePlan, t: float) -> np.ndarray:
    x, y = plan.position(t)
    return probes @ yaw_matrix(plan.heading).T + [x, y, 0.0]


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


def _mesh_ply(vertices: np.ndarray, triangles: np.ndarray) -> bytes:
    """A triangle mesh ((V, 3) vertices, (T, 3) vertex indices) as binary little-endian PLY, the layout
    Open3D writes (double x, y, z; uchar-counted uint faces)."""
    header = (f"ply\nformat binary_little_endian 1.0\ncomment vpc-harness simulated vehicle\n"
              f"element vertex {len(vertices)}\nproperty double x\nproperty double y\nproperty double z\n"
              f"element face {len(triangles)}\nproperty list uchar uint vertex_indices\nend_header\n")
    faces = np.empty(len(triangles), dtype=[("n", "u1"), ("idx", "<u4", (3,))])
    faces["n"], faces["idx"] = 3, triangles
    return header.encode("ascii") + np.ascontiguousarray(vertices, dtype="<f8").tobytes() + faces.tobytes()


def _write_ground_truth(gt: Path, street: Street, fleet: _Fleet, track_ids: list[int]) -> None:
    """gt/<id>.npy ((GT_POINTS, 3) float32 canonical points), gt/<id>.ply (mesh, canonical frame) and
    gt/vehicles.csv, for the tracklet ids 0..K-1 of ``track_ids`` (street vehicle ids)."""
    from .sampling import sample_vehicle_canonical

    gt.mkdir(exist_ok=True)
    rows = []
    for new_id, tid in enumerate(track_ids):
        plan = street.vehicles[tid]
        mesh = fleet.get(plan)[0]
        atomic_save_npy(gt / f"{new_id}.npy", sample_vehicle_canonical(mesh, GT_POINTS, seed=plan.seed).astype(np.float32))
        atomic_write_bytes(gt / f"{new_id}.ply", _mesh_ply(to_canonical(mesh.vertices, mesh.box()), mesh.triangles))
        rows.append({"track_id": new_id, "street_vehicle": tid, "seed": plan.seed, "body_type": plan.body_type,
                     "type": _class_of(plan.body_type), "l": mesh.length, "w": mesh.width, "h": mesh.height,
                     "parked": int(plan.parked), "speed": plan.speed})
    with atomic_open(gt / "vehicles.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["track_id"])
        w.writeheader()
        w.writerows(rows)
