"""Training data: complete vehicle clouds and partial scans of them, in the canonical frame.

Shapes are the procedural vehicles of :mod:`kitti_io.sim.vehicles` (default) or ShapeNet car models
(:mod:`kitti_io.sim.shapenet`, when a ShapeNetCore folder is given), each identified by an integer seed
(procedural) or its index in the sorted model list (ShapeNet). Splits are fixed and disjoint by seed:
train seeds start at 0, validation at 10,000,000 and test at 20,000,000, so no test shape is ever seen
in training, whatever the split sizes.

For every shape:
  * the complete cloud: ``gt_points`` uniform area-weighted surface samples, canonical frame;
  * ``depth_views`` partials from a pinhole depth camera at random viewpoints over the upper hemisphere,
    aimed at the centre and back-projected (the PCN / VPC-Net protocol: 8 views per shape);
  * ``lidar_views`` partials from the HDL-64E model: the car on a road at a random range in
    ``lidar_range`` metres, random azimuth and yaw, sometimes behind an occluding box, scanned, cropped by
    its box with :func:`kitti_io.boxes.points_in_boxes` exactly as real KITTI crops are, canonicalised.
Real KITTI crops are LiDAR scans, so the default mixes both kinds. With ``sim_drives`` (``sim_val_drives``)
> 0, the train (val) split also holds every crop of that many simulated drives, each vehicle track one
shape with its true shape as ground truth (:mod:`vpcnet.drive_crops`); the test split never does. Partials with fewer than
``min_points`` points are dropped; larger ones are subsampled to ``max_points``.

Splits are cached on disk as ``.npz`` chunks under :func:`cache_root`, written atomically chunk by chunk so
that an interrupted build continues: the shapes' chunks in a folder named by a hash of the
:class:`DataConfig` without its drive fields (:meth:`DataConfig.shape_key`), the drives' chunks in one named by
the hash of the whole config (:meth:`DataConfig.key`).
"""  # noqa: E501
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np

from kitti_io.atomic import atomic_open, atomic_write_text
from kitti_io.progress import progress as progress_bar

from .shape_samples import ShapeSamples

SPLIT_BASE = {"train": 0, "val": 10_000_000, "test": 20_000_000}
CHUNK = 50  # shapes per cache file
DATA_VERSION = 1
DRIVE_FIELDS = ("sim_drives", "sim_val_drives", "sim_frames")  # what DataConfig.shape_key leaves out


@dataclass(frozen=True)
class DataConfig:
    """What a dataset is made of. Sizes are numbers of shapes; lengths are in metres."""

    n_train: int = 1600
    n_val: int = 64
    n_test: int = 200
    gt_points: int = 16384
    depth_views: int = 8
    lidar_views: int = 8
    lidar_range: tuple[float, float] = (5.0, 45.0)
    occluder_prob: float = 0.3
    min_points: int = 16
    max_points: int = 2048
    shapenet_root: str | None = None
    sim_drives: int = 0
    sim_val_drives: int = 0
    sim_frames: int = 100

    def key(self) -> str:
        """The cache folder of the whole config (its drive chunks); without drives, that of :meth:`shape_key`."""
        d = asdict(self)
        if not (self.sim_drives or self.sim_val_drives):  # the key of every split made before drives existed
            for k in DRIVE_FIELDS:
                d.pop(k)
        blob = json.dumps({**d, "version": DATA_VERSION}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:12]

    def without_drives(self) -> "DataConfig":
        """The same shapes with no simulated drives (the drive fields at their defaults)."""
        return replace(self, **{f.name: f.default for f in fields(self) if f.name in DRIVE_FIELDS})

    def shape_key(self) -> str:
        """The cache folder of the procedural (or ShapeNet) chunks: configs that differ only in their drives share
        them, so adding drives to a mix does not rebuild the 1,600 training shapes."""
        return self.without_drives().key()

    def drives(self, split: str) -> int:
        """Simulated drives whose crops join ``split`` (:mod:`vpcnet.drive_crops`; none in the test split)."""
        return {"train": self.sim_drives, "val": self.sim_val_drives}.get(split, 0)

    def size(self, split: str) -> int:
        return {"train": self.n_train, "val": self.n_val, "test": self.n_test}[split]


def cache_root() -> Path:
    """``$VPC_DATA_CACHE``, else ``$XDG_CACHE_HOME/vpc-harness/data`` (default ``~/.cache/...``)."""
    from kitti_io.sequences import cache_home

    if os.environ.get("VPC_DATA_CACHE"):
        return Path(os.environ["VPC_DATA_CACHE"]).expanduser()
    return cache_home("VPC_DATA_CACHE", "the training data cache") / "vpc-harness" / "data"


def _shape_mesh(cfg: DataConfig, seed: int):
    if cfg.shapenet_root:
        from kitti_io.sim.shapenet import list_shapenet_models, load_shapenet_car

        models = list_shapenet_models(cfg.shapenet_root)
        if not models:
            from kitti_io.errors import DataError

            raise DataError(cfg.shapenet_root, "no ShapeNet car model (OBJ file) under the root")
        return load_shapenet_car(cfg.shapenet_root, models[seed % len(models)])
    from kitti_io.sim.vehicles import make_vehicle

    return make_vehicle(seed)


def _subsample(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    if len(points) <= n:
        return points
    return points[np.sort(rng.choice(len(points), n, replace=False))]


def depth_partials(mesh, n_views: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Back-projected depth images of the canonical-frame mesh from ``n_views`` random viewpoints.

    Returns: list of (N_i, 3) float64, canonical frame (car length 1, y up).
    """
    from kitti_io.canonical import to_canonical
    from kitti_io.sim.scanners import DepthCamera, Scene, random_views

    scene = Scene(nthreads=1)
    scene.add_mesh(to_canonical(mesh.vertices, mesh.box()), mesh.triangles, object_id=1)
    cam = DepthCamera(width=160, height=120, focal=100.0, max_depth=10.0)
    views = random_views(n_views, radius=(1.0, 2.0), rng=rng, up=(0.0, 1.0, 0.0), min_elevation_deg=3.0)
    return [cam.capture(scene, *v).points() for v in views]


def lidar_partial(mesh, rng: np.random.Generator, range_m: tuple[float, float], occluder_prob: float):
    """One HDL-64E scan of the vehicle on a road, cropped by its box and canonicalised.

    Returns: ((N, 3) float64 canonical frame, range in metres).
    """
    from kitti_io.boxes import Box, points_in_boxes, yaw_matrix
    from kitti_io.canonical import to_canonical
    from kitti_io.sim.lidar_model import kitti_hdl64e, paint_reflectivity, vehicle_keep_prob
    from kitti_io.sim.scanners import KITTI_VELODYNE_HEIGHT, Scene, azimuth_window, ground_plane_mesh

    r = float(rng.uniform(*range_m))
    az = float(rng.uniform(-np.pi, np.pi))
    yaw = float(rng.uniform(-np.pi, np.pi))
    x, y, z = r * np.cos(az), r * np.sin(az), -KITTI_VELODYNE_HEIGHT
    box = mesh.box(x, y, z, yaw)
    verts = mesh.vertices @ yaw_matrix(yaw).T + [x, y, z]
    scene = Scene(nthreads=1)
    scene.add_mesh(*ground_plane_mesh(z=z, half_size=80.0), object_id=0, reflectivity=0.25)
    scene.add_mesh(verts, mesh.triangles, object_id=1, keep_prob=vehicle_keep_prob(mesh),
                   reflectivity=paint_reflectivity(rng))
    if rng.random() < occluder_prob:
        # Something between the sensor and the car, off the line of sight by up to a car width.
        f = float(rng.uniform(0.3, 0.8))
        side = float(rng.normal(0, 1.5))
        ox, oy = f * x - side * np.sin(az), f * y + side * np.cos(az)
        if rng.random() < 0.5:
            occ = Box(ox, oy, z, *rng.uniform([3.8, 1.6, 1.3], [4.8, 1.9, 1.7]), float(rng.uniform(-np.pi, np.pi)))
        else:
            occ = Box(ox, oy, z, 0.3, 0.3, float(rng.uniform(2.0, 5.0)), 0.0)  # a pole or a post
        scene.add_box(occ, object_id=2)
    window = azimuth_window(box, margin_deg=1.0)
    scan = kitti_hdl64e().scan(scene, None, rng=rng, azimuth_range=window)
    pts = scan.xyz[points_in_boxes(scan.xyz, [box])[0]]
    return to_canonical(pts, box), r


def make_shape(cfg: DataConfig, seed: int) -> ShapeSamples:
    """The complete cloud and all partials of one shape (deterministic in ``seed``)."""
    from kitti_io.sim.sampling import sample_vehicle_canonical

    mesh = _shape_mesh(cfg, seed)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xDA7A]))
    gt = sample_vehicle_canonical(mesh, cfg.gt_points, seed=seed).astype(np.float32)
    out = ShapeSamples(seed, getattr(mesh, "body_type", "shapenet"), gt)
    for p in depth_partials(mesh, cfg.depth_views, rng):
        if len(p) >= cfg.min_points:
            out.partials.append(_subsample(p, cfg.max_points, rng).astype(np.float32))
            out.kinds.append(0)
            out.ranges.append(float("nan"))
    for _ in range(cfg.lidar_views):
        p, r = lidar_partial(mesh, rng, cfg.lidar_range, cfg.occluder_prob)
        if len(p) >= cfg.min_points:
            out.partials.append(_subsample(p, cfg.max_points, rng).astype(np.float32))
            out.kinds.append(1)
            out.ranges.append(r)
    return out


@dataclass
class SplitData:
    """A whole split in memory.

    Attributes:
        gt: (S, G, 3) float32 complete clouds, canonical frame.
        seeds: (S,) int64 shape seeds; body_types: (S,) str.
        points: (P_total, 3) float32 all partial points, concatenated; offsets: (P + 1,) int64 into it.
        shape_index: (P,) int64 which shape each partial belongs to; kinds: (P,) int8 (0 depth, 1 lidar);
        ranges: (P,) float32 sensor range of LiDAR partials (NaN for depth views).
    """

    gt: np.ndarray
    seeds: np.ndarray
    body_types: np.ndarray
    points: np.ndarray
    offsets: np.ndarray
    shape_index: np.ndarray
    kinds: np.ndarray
    ranges: np.ndarray

    def __len__(self) -> int:
        return len(self.shape_index)

    def partial(self, i: int) -> np.ndarray:
        """(N_i, 3) float32, the i-th partial."""
        return self.points[self.offsets[i]:self.offsets[i + 1]]

    def sizes(self) -> np.ndarray:
        return np.diff(self.offsets)


def _pack(shapes: list[ShapeSamples], first_shape: int) -> dict[str, np.ndarray]:
    parts = [p for s in shapes for p in s.partials]
    sizes = np.array([len(p) for p in parts], dtype=np.int64)
    return {
        "gt": np.stack([s.gt for s in shapes]),
        "seeds": np.array([s.seed for s in shapes], dtype=np.int64),
        "body_types": np.array([s.body_type for s in shapes]),
        "points": np.concatenate(parts).astype(np.float32) if parts else np.zeros((0, 3), np.float32),
        "offsets": np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
        "shape_index": np.concatenate([np.full(len(s.partials), first_shape + k)
                                       for k, s in enumerate(shapes)]).astype(np.int64),
        "kinds": np.array([k for s in shapes for k in s.kinds], dtype=np.int8),
        "ranges": np.array([r for s in shapes for r in s.ranges], dtype=np.float32),
    }


def _merge(chunks: list[dict]) -> SplitData:
    """One split from its chunks; a chunk with ``local_index`` numbers its shapes from 0 (drive chunks, whose
    shape count is known only once built) and is moved after the shapes before it."""
    offsets, base, shapes = [np.zeros(1, np.int64)], 0, 0
    for c in chunks:
        offsets.append(c["offsets"][1:] + base)
        base += int(c["offsets"][-1])
        if "local_index" in c:
            c["shape_index"] = c["shape_index"] + shapes
        shapes += len(c["gt"])
    return SplitData(
        gt=np.concatenate([c["gt"] for c in chunks]), seeds=np.concatenate([c["seeds"] for c in chunks]),
        body_types=np.concatenate([c["body_types"] for c in chunks]),
        points=np.concatenate([c["points"] for c in chunks]), offsets=np.concatenate(offsets),
        shape_index=np.concatenate([c["shape_index"] for c in chunks]),
        kinds=np.concatenate([c["kinds"] for c in chunks]), ranges=np.concatenate([c["ranges"] for c in chunks]))


def _build_chunk(cfg: DataConfig, split: str, lo: int, hi: int, path: str) -> str:
    shapes = [make_shape(cfg, SPLIT_BASE[split] + i) for i in range(lo, hi)]
    with atomic_open(path, "wb") as f:  # the temporary name holds the pid: DDP ranks may build the same chunk
        np.savez(f, **_pack(shapes, lo))
    return path


def _build_drive_chunk(cfg: DataConfig, split: str, k: int, path: str, drives_root: str) -> str:
    from .drive_crops import drive_samples, drive_seed, ensure_drive

    drive = ensure_drive(drives_root, split, k, cfg.sim_frames)
    shapes = drive_samples(drives_root, drive, cfg.gt_points, cfg.min_points, cfg.max_points,
                           seed_base=drive_seed(split, k) * 10_000)
    with atomic_open(path, "wb") as f:
        np.savez(f, **_pack(shapes, 0), local_index=np.array(True))
    return path


def load_split(cfg: DataConfig, split: str, root: str | Path | None = None, progress: bool | None = None,
               workers: int = 1) -> SplitData:
    """The split from the cache, building (or finishing) it first when needed.

    Args:
        workers: processes that build missing chunks in parallel (each chunk is CHUNK shapes).
    """
    base = Path(root or cache_root())
    folder, drive_folder = base / cfg.shape_key(), base / cfg.key()
    for f, c in ((folder, cfg.without_drives()), (drive_folder, cfg)):
        f.mkdir(parents=True, exist_ok=True)
        config = json.dumps({**asdict(c), "version": DATA_VERSION}, indent=1)
        if not (f / "config.json").is_file() or (f / "config.json").read_text() != config:
            atomic_write_text(f / "config.json", config)
    n = cfg.size(split)
    spans = [(k, min(k + CHUNK, n), folder / f"{split}_{k:07d}_{min(k + CHUNK, n):07d}.npz")
             for k in range(0, n, CHUNK)]
    missing = [sp for sp in spans if not sp[2].is_file()]
    bar = progress_bar(total=n, initial=n - sum(hi - lo for lo, hi, _ in missing), desc=f"data {split}", unit="shape",
                       progress=progress)
    if workers > 1 and len(missing) > 1:
        import multiprocessing as mp

        # spawn, not fork: Open3D's and torch's thread pools do not survive a fork.
        with mp.get_context("spawn").Pool(workers) as pool:
            jobs = [pool.apply_async(_build_chunk, (cfg, split, lo, hi, str(p))) for lo, hi, p in missing]
            for (lo, hi, _), job in zip(missing, jobs):
                job.get()
                bar.update(hi - lo)
    else:
        for lo, hi, p in missing:
            _build_chunk(cfg, split, lo, hi, str(p))
            bar.update(hi - lo)
    bar.close()
    drive_paths = [drive_folder / f"{split}_drive_{k:04d}.npz" for k in range(cfg.drives(split))]
    for k, p in enumerate(progress_bar(drive_paths, desc=f"drives {split}", unit="drive", progress=progress)):
        if not p.is_file():
            _build_drive_chunk(cfg, split, k, str(p), str(base / "drives"))
    chunks = []
    for p in [sp[2] for sp in spans] + drive_paths:
        with np.load(p, allow_pickle=False) as z:
            chunks.append({k: z[k] for k in z.files})
    return _merge(chunks)
