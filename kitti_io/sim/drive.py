"""Simulated drives in the KITTI raw layout, with the complete shape of every vehicle.

``simulate_drive`` draws a street (:mod:`kitti_io.sim.street`), scans it frame by frame with the
HDL-64E model from the moving ego car (:mod:`kitti_io.sim.hdl64e`), and writes under a KITTI root:

  raw/<date>/calib_*.txt                                    idealised calibration (kitti_layout)
  raw/<date>/<date>_drive_<nnnn>_sync/velodyne_points/      data/*.bin, timestamps*.txt
  raw/<date>/<date>_drive_<nnnn>_sync/oxts/                 data/*.txt, timestamps.txt, dataformat.txt
  raw/<date>/<date>_drive_<nnnn>_sync/tracklet_labels.xml   the vehicles LABEL_RULE labels
  raw/<date>/<date>_drive_<nnnn>_sync/gt/                   <track_id>.npy (16,384 canonical points),
                                                            <track_id>.ply (mesh, canonical frame),
                                                            vehicles.csv (track_id, street_vehicle, seed,
                                                            body_type, l, w, h, parked, speed, kind)
  raw/<date>/<date>_drive_<nnnn>_sync/sim.json              seed, frames and street parameters (written last)
  raw/<date>/<date>_drive_<nnnn>_sync/sim.partial.json      while unfinished: settings, finished frames

Labels follow KITTI's annotators (:mod:`kitti_io.sim.labels`, ``LABEL_RULE``): a vehicle is labelled in a
frame when it is within 80 m, at least partly in the left colour camera's image, less than 80% occluded as
seen from that camera and hit by at least 8 points of the frame's scan; gaps of up to 2 frames inside a
track are bridged as KITTI's interpolated poses (tracklet state 1). Each run of labelled frames of a
vehicle is one tracklet (a vehicle that leaves and comes back, as on a curving route, has several;
vehicles.csv maps each to its street vehicle). ``occlusion`` (0 visible, 1 partly, 2 largely occluded;
KITTI's level 3, unknown, is written as 2 since raw tracklets know 0-2) and ``amt_occlusion`` come from
rays cast from the camera at points on the vehicle's surface that face it; ``truncation`` is KITTI's level
of the share of the projected box outside the image.

Scans are skewed as the HDL-64E's (``skew=True``, the default): each column fires at its own time of the
0.1 s sweep around the frame's time, from the ego's pose then, at the vehicles where they are then, and
each point is in the sensor frame of its firing time (KITTI raw scans are not motion-compensated);
labels and oxts poses are those of the frame's time. ``skew=False`` scans every ray at the frame's time.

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

from ..atomic import atomic_open, atomic_save_npy, atomic_write_bytes, atomic_write_json, file_record, verify_file
from ..boxes import Box, points_in_boxes, yaw_matrix
from ..canonical import to_canonical
from ..errors import DataError
from ..progress import progress as progress_bar
from ..runlock import LOCK_NAME, run_lock
from ..sequences import SIM_DATE, SIM_MANIFEST
from ..tracklets import Tracklet, TrackletPose, write_tracklets
from . import kitti_layout
from . import labels as sim_labels
from .lidar_model import kitti_hdl64e, paint_reflectivity, vehicle_keep_prob
from .street import VEHICLE_ID_BASE, Street, VehiclePlan, make_street

SIM_EPOCH = 4070952000.0  # 2099-01-01 12:00:00 UTC, the first scan's time
RATE_HZ = 10.0
LABEL_RULE = sim_labels.KITTI_RULE  # which vehicles are labelled (kitti_io.sim.labels.LabelRule)
LABEL_RANGE = LABEL_RULE.max_range  # metres from the sensor, horizontal
PROBES = 512  # surface points per vehicle for the occlusion rays
SCENE_RANGE = 125.0  # vehicles farther than this are left out of a frame's scene (beyond 120 m range)
GT_POINTS = 16384
SIM_VERSION = 4  # bump when the scene or sensor model changes: cached drives are then remade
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
            mesh = _vehicle_mesh(plan.seed, plan.body_type)
            keep = vehicle_keep_prob(mesh)
            rng = np.random.default_rng(plan.seed)
            probes = sim_labels.surface_probes(mesh.vertices, mesh.triangles, PROBES, seed=plan.seed)
            reflectivity = paint_reflectivity(rng)
            self._cache[plan.track_id] = (mesh, keep, probes, reflectivity)
        return self._cache[plan.track_id]


def _world_vertices(mesh, plan: VehiclePlan, t: float) -> np.ndarray:
    """(V, 3) the vehicle's mesh placed at its pose at time t (world frame)."""
    x, y, yaw = plan.pose(t)
    return mesh.vertices @ yaw_matrix(yaw).T + [x, y, 0.0]


def _velo_box(mesh, plan: VehiclePlan, t: float, T_w_velo: np.ndarray) -> Box:
    """The vehicle's box at time t in the velodyne frame of the pose ``T_w_velo`` (4, 4)."""
    x, y, yaw = plan.pose(t)
    p = np.linalg.inv(T_w_velo) @ np.array([x, y, 0.0, 1.0])
    ego_yaw = np.arctan2(T_w_velo[1, 0], T_w_velo[0, 0])
    rel = float(np.angle(np.exp(1j * (yaw - ego_yaw))))
    return Box(float(p[0]), float(p[1]), float(p[2]), mesh.length, mesh.width, mesh.height, rel)


def _frame_labels(scene, plans: list[VehiclePlan], boxes: dict[int, Box], fleet: "_Fleet", t: float,
                  T_w_velo: np.ndarray, points: np.ndarray) -> list[dict]:
    """The label candidates of one frame: every vehicle of ``plans`` within LABEL_RULE.max_range, with its
    box (velodyne frame), what LABEL_RULE decides from (camera truncation, occluded share seen from the
    left colour camera, scan points in the box) and the decision; (N, 4) ``points`` is the frame's scan."""
    cands = [p for p in plans if np.hypot(boxes[p.track_id].x, boxes[p.track_id].y) <= LABEL_RULE.max_range]
    if not cands:
        return []
    pts, nrm, own = [], [], []
    for p in cands:
        probes, normals = fleet.get(p)[2]
        x, y, yaw = p.pose(t)
        R = yaw_matrix(yaw)
        pts.append(probes @ R.T + [x, y, 0.0])
        nrm.append(normals @ R.T)
        own.append(np.full(len(probes), VEHICLE_ID_BASE + p.track_id))
    pts, nrm, own = np.concatenate(pts), np.concatenate(nrm), np.concatenate(own)
    occ = sim_labels.occlusions(scene.cast_rays, pts, own, sim_labels.camera_origin(T_w_velo), nrm,
                                sim_labels.in_image(pts, T_w_velo))
    box_list = [boxes[p.track_id] for p in cands]
    counts = points_in_boxes(points, box_list).sum(axis=1)
    out = []
    for p, b, n in zip(cands, box_list, counts):
        level, amount = occ[VEHICLE_ID_BASE + p.track_id]
        trunc = sim_labels.camera_truncation(b)
        rng = float(np.hypot(b.x, b.y))
        out.append({"track_id": p.track_id, "box": b.as_array().tolist(),
                    "occlusion": min(level, 2),  # raw tracklets know 0 visible, 1 partly, 2 fully occluded
                    "amt_occlusion": float(amount) if np.isfinite(amount) else -1.0,
                    "truncation": sim_labels.truncation_level(trunc), "camera_truncation": trunc,
                    "points": int(n), "in_view": LABEL_RULE.in_view(rng, trunc),
                    "labelled": LABEL_RULE.decide(rng, trunc, amount, int(n))})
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
    xy = street.vehicle_poses(t)[:, :2]
    near = [p for p, d in zip(street.vehicles, np.hypot(*(xy - origin[:2]).T)) if d < SCENE_RANGE]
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
        raise DataError(out / MANIFEST,
                        f"holds a complete simulated drive with other settings (seed {old.get('seed')}, "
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
                             "may not be a simulated drive and is left alone; delete it (rm -r "
                             f"{shlex.quote(str(out))}) "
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
                  replace_stale: bool = False, skew: bool = True) -> bool:
    """Whether ``root`` holds the complete drive of these settings, so that :func:`simulate_drive` with the
    same arguments returns at once; DataError when it holds a complete drive of other settings."""
    out = drive_dir(root, drive, date)
    settings = {"version": SIM_VERSION, "seed": seed, "frames": frames, "date": date, "drive": drive, "skew": skew}
    return _finished(out, settings, replace_stale) and not (out / PARTIAL).exists()


def simulate_drive(root: str | Path, drive: int, frames: int = 100, seed: int = 0, progress: bool | None = None,
                   date: str = SIM_DATE, replace_stale: bool = False, wait_s: float = LOCK_WAIT_S,
                   skew: bool = True) -> Path:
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
        skew: scan each column at its own time of the sweep (True, as KITTI's HDL-64E) or every ray at the
            frame's time (False); part of the settings (a drive of the other setting is another drive).

    Raises:
        DataError: a bad argument (before anything is written), a folder that is not a simulated drive,
            a complete drive of other settings, another simulation still running after ``wait_s``, or a
            failed write (what was finished is kept for a re-run).
    """
    root = Path(root)
    drive, frames, seed = _check_args(root, drive, frames, seed)
    out = drive_dir(root, drive, date)
    settings = {"version": SIM_VERSION, "seed": seed, "frames": frames, "date": date, "drive": drive, "skew": skew}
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
    sweep = _Sweeper(street, fleet, seed) if settings.get("skew", True) else \
        (lambda i: _still_sweep(street, fleet, seed, i))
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
        scene, near, scan = sweep(i)
        record = _write_frame(bin_path, scan.points)
        boxes = {p.track_id: _velo_box(fleet.get(p)[0], p, t, T) for p in near}
        kept[i] = {"bin": record, "labels": _frame_labels(scene, near, boxes, fleet, t, T, scan.points)}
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


def _still_sweep(street: Street, fleet: _Fleet, seed: int, i: int):
    """Frame i scanned without skew: every ray at t = i / RATE_HZ into :func:`frame_scene`.

    Returns:
        (the scene, whose ``cast_rays`` the labels use; the vehicles in it; the :class:`LidarScan`).
    """
    scene, near = frame_scene(street, i, fleet)
    scan = kitti_hdl64e().scan(scene, street.ego_pose(i / RATE_HZ), rng=np.random.default_rng([seed, i]))
    return scene, near, scan


class _Sweeper:
    """Frames scanned with skew, as the HDL-64E sweeps (:meth:`~kitti_io.sim.hdl64e.HDL64E.scan_timed`):
    each column fires at its own time of the 0.1 s sweep around t = i / RATE_HZ, from the ego's pose at
    that time, at the vehicles where they are then; each point is in the sensor frame of its firing time,
    as in KITTI raw (not motion-compensated). The static scene is built once per drive and each vehicle's
    mesh once, in its own frame (:class:`~kitti_io.sim.moving_scene.MovingScene`); vehicles that left the
    scene are dropped from the cache.

    Calling it with frame i returns (an object whose ``cast_rays`` casts into the scene at t, for the labels;
    the vehicles within SCENE_RANGE at t; the :class:`LidarScan`).
    """

    def __init__(self, street: Street, fleet: _Fleet, seed: int):
        from .moving_scene import pose_series
        from .scene import Scene

        self.street, self.fleet, self.seed = street, fleet, seed
        self.lidar = kitti_hdl64e()
        self.static = Scene()
        for part in street.static:
            self.static.add_mesh(part.vertices, part.triangles, part.object_id, reflectivity=part.reflectivity)
        self.ego_at = pose_series(street.ego_pose)
        self.local: dict[int, object] = {}

    def _local(self, plan: VehiclePlan):
        from .scene import Scene

        if plan.track_id not in self.local:
            mesh, keep, _, refl = self.fleet.get(plan)
            scene = Scene()
            scene.add_mesh(mesh.vertices, mesh.triangles, VEHICLE_ID_BASE + plan.track_id, keep_prob=keep,
                           reflectivity=refl)
            self.local[plan.track_id] = scene
        return self.local[plan.track_id]

    def __call__(self, i: int):
        from types import SimpleNamespace

        from .moving_scene import MovingScene, planar_pose

        t = i / RATE_HZ
        origin = self.street.ego_pose(t)[:3, 3]
        xy = self.street.vehicle_poses(t)[:, :2]
        near = [p for p, d in zip(self.street.vehicles, np.hypot(*(xy - origin[:2]).T)) if d < SCENE_RANGE]
        ms = MovingScene(self.static)
        for plan in near:
            ms.add_mover(self._local(plan), planar_pose(plan.pose, vectorized=True))
        for tid in set(self.local) - {p.track_id for p in near}:
            del self.local[tid]
        scan = self.lidar.scan_timed(ms, self.ego_at, t, RATE_HZ, rng=np.random.default_rng([self.seed, i]), skew=True)
        at_t = SimpleNamespace(cast_rays=lambda rays: ms.cast_rays_at(rays, np.full(len(rays), t)))
        return at_t, near, scan


def _tracklets(street: Street, fleet: _Fleet, labels: dict[int, list], frames: int) -> list[tuple[int, Tracklet]]:
    """One tracklet per run of consecutive labelled frames of a street vehicle (one that leaves the
    labelled region and comes back gets a new tracklet each time, as objects may in KITTI raw), in the
    order of first frame, then street vehicle id; the tracklet index in the file is the track id kitti_io
    reads back. Returns (street vehicle id, tracklet) pairs (vehicles.csv maps one to the other)."""
    per_track: dict[int, list[tuple[int, dict]]] = {}
    for f in range(frames):
        for lab in labels[f]:
            per_track.setdefault(lab["track_id"], []).append((f, lab))
    runs = []
    for tid, entries in per_track.items():
        by_frame = dict(entries)
        for frames_of in LABEL_RULE.tracks([f for f, _ in entries], [lab["labelled"] for _, lab in entries],
                                           [lab["in_view"] for _, lab in entries]):
            runs.append((tid, [(f, by_frame[f]) for f in frames_of]))
    out = []
    for tid, run in sorted(runs, key=lambda r: (r[1][0][0], r[0])):
        mesh = fleet.get(street.vehicles[tid])[0]
        poses = []
        for _, lab in run:
            b = Box.from_array(lab["box"])
            state = 2 if lab["labelled"] else 1  # KITTI: 2 labelled, 1 interpolated (a bridged gap)
            poses.append(TrackletPose(b.x, b.y, b.z, 0.0, 0.0, b.yaw, state, lab["occlusion"], 0, lab["truncation"],
                                      lab["amt_occlusion"], 0, 0.0, 0.0, 0))
        out.append((tid, Tracklet(_class_of(street.vehicles[tid].body_type), mesh.height, mesh.width, mesh.length,
                                  run[0][0], tuple(poses))))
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
    gt/vehicles.csv, for the tracklet ids 0..K-1 of ``track_ids`` (each tracklet's street vehicle id; a
    vehicle with several tracklets has the same files under each of their ids)."""
    from .sampling import sample_vehicle_canonical

    gt.mkdir(exist_ok=True)
    rows = []
    for new_id, tid in enumerate(track_ids):
        plan = street.vehicles[tid]
        mesh = fleet.get(plan)[0]
        atomic_save_npy(gt / f"{new_id}.npy",
                        sample_vehicle_canonical(mesh, GT_POINTS, seed=plan.seed).astype(np.float32))
        atomic_write_bytes(gt / f"{new_id}.ply", _mesh_ply(to_canonical(mesh.vertices, mesh.box()), mesh.triangles))
        rows.append({"track_id": new_id, "street_vehicle": tid, "seed": plan.seed, "body_type": plan.body_type,
                     "type": _class_of(plan.body_type), "l": mesh.length, "w": mesh.width, "h": mesh.height,
                     "parked": int(plan.parked), "speed": plan.speed, "kind": plan.kind})
    with atomic_open(gt / "vehicles.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["track_id"])
        w.writeheader()
        w.writerows(rows)
