"""Reference car sets for the Minimal Matching Distance (:mod:`harness.mmd`), canonical frame.

Every set is a list of reference clouds in the canonical vehicle frame of docs/design.md
(kitti_io/canonical.py): centre of the tight box at the origin, x along the length, y up, z across,
divided by the box length (a car spans x in [-0.5, 0.5]).

- :func:`procedural_references`: the complete shapes of the procedural test split, made exactly as
  :func:`vpcnet.data.make_shape` makes a shape's ground truth (``make_vehicle(seed)``, then
  ``sample_vehicle_canonical(mesh, DataConfig().gt_points, seed=seed)`` as float32), thinned to
  ``points`` with the project's FPS (:func:`vpcnet.fps.farthest_point_sampling`). Cached as one ``.npy``
  under ``vpcnet.data.cache_root() / "references"``, named by a hash of its settings, written atomically.
- :func:`folder_references`: a user's folder of car point clouds or meshes (e.g. ShapeNet cars), each
  rotated from ShapeNet axes into the vehicle frame and normalised by its tight box, as
  :mod:`kitti_io.sim.shapenet` does for models, then into the canonical frame.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from kitti_io.errors import DataError

__all__ = ["REFERENCES_VERSION", "procedural_references", "procedural_reference", "folder_references",
           "MMDReferences", "mmd_references",
           "MESH_SUFFIXES", "POINT_SUFFIXES"]

REFERENCES_VERSION = 1
MESH_SUFFIXES = (".obj", ".off")
POINT_SUFFIXES = (".ply", ".pcd", ".npy")  # .ply: a mesh when it has faces, else a point cloud


def _thin(points: np.ndarray, n: int) -> np.ndarray:
    """(min(n, N), 3) float32: ``n`` points of ``points`` by the project's FPS, in pick order (all
    points, unchanged, when there are not more than ``n``)."""
    from vpcnet.fps import farthest_point_sampling

    pts = np.asarray(points, dtype=np.float32)
    if len(pts) <= n:
        return np.ascontiguousarray(pts)
    return np.ascontiguousarray(pts[farthest_point_sampling(pts, n)])


def procedural_reference(seed: int, points: int = 2048, gt_points: int | None = None) -> np.ndarray:
    """(points, 3) float32, canonical frame: the ground truth of procedural shape ``seed`` (the code path of
    :func:`vpcnet.data.make_shape`: ``gt_points`` uniform surface samples, default
    ``DataConfig().gt_points``) thinned by FPS to ``points``."""
    from kitti_io.sim.sampling import sample_vehicle_canonical
    from kitti_io.sim.vehicles import make_vehicle
    from vpcnet.data import DataConfig

    g = DataConfig().gt_points if gt_points is None else int(gt_points)
    gt = sample_vehicle_canonical(make_vehicle(seed), g, seed=seed).astype(np.float32)
    return _thin(gt, points)


def procedural_references(n: int = 200, points: int = 2048, seed_base: int = 20_000_000,
                          gt_points: int | None = None, root: str | Path | None = None,
                          cache: bool = True) -> np.ndarray:
    """The complete shapes of procedural seeds ``seed_base .. seed_base + n - 1``, one array.

    Defaults: the procedural test split (``vpcnet.data.SPLIT_BASE['test']`` = 20,000,000; its default
    size is 200 shapes), 2,048 points per car (PCN's and PoinTr's KITTI reference size). Building takes
    ~0.14 s per car here; the result is cached.

    Args:
        n: number of shapes.
        points: points per shape after FPS (from ``gt_points`` surface samples).
        seed_base: first seed (test 20,000,000, validation 10,000,000, train 0).
        gt_points: surface samples before FPS (default ``DataConfig().gt_points``, 16,384).
        root: cache folder (default ``vpcnet.data.cache_root() / "references"``).
        cache: read and write the cache (False: build in memory only).

    Returns:
        (n, points, 3) float32, canonical frame (car length 1, y up).
    """
    from vpcnet.data import DATA_VERSION, DataConfig, cache_root

    if n < 1 or points < 1:
        raise ValueError(f"need n >= 1 and points >= 1, got n={n}, points={points}")
    g = DataConfig().gt_points if gt_points is None else int(gt_points)
    settings = {"kind": "procedural", "n": int(n), "points": int(points), "seed_base": int(seed_base),
                "gt_points": g, "data_version": DATA_VERSION, "references_version": REFERENCES_VERSION}
    key = hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:12]
    folder = Path(root) if root is not None else cache_root() / "references"
    path = folder / f"procedural_{n}x{points}_{seed_base}_{key}.npy"
    if cache and path.is_file():
        arr = np.load(path, allow_pickle=False)
        if arr.shape == (n, points, 3) and arr.dtype == np.float32:
            return arr
    arr = np.stack([procedural_reference(seed_base + i, points, g) for i in range(n)])
    if cache:
        from .run_folder import save_npy, writing

        with writing(folder):
            folder.mkdir(parents=True, exist_ok=True)
        save_npy(path, arr)
    return arr


def _normalise(points: np.ndarray, version: int | None) -> np.ndarray:
    """(N, 3) float64 canonical frame from ShapeNet-axes points (``version`` 1 or 2), or from points already
    in canonical axes (``version=None``: x length, y up, z across), by the tight box of the points."""
    from kitti_io.boxes import Box
    from kitti_io.canonical import SWAP_YZ, to_canonical
    from kitti_io.sim.shapenet import shapenet_to_vehicle_frame

    p = np.asarray(points, dtype=np.float64)
    v = p @ SWAP_YZ if version is None else shapenet_to_vehicle_frame(p, version)  # vehicle axes: z up
    lo, hi = v.min(axis=0), v.max(axis=0)
    size = hi - lo
    box = Box(float((lo[0] + hi[0]) / 2), float((lo[1] + hi[1]) / 2), float(lo[2]),
              float(size[0]), float(size[1]), float(size[2]), 0.0)
    return to_canonical(v, box)


def _read_one(path: Path, points: int, version: int | None, seed: int) -> np.ndarray:
    import open3d as o3d

    from kitti_io.pointio import read_points
    from kitti_io.sim.sampling import sample_surface
    from vpcnet.data import DataConfig

    suffix = path.suffix.lower()
    try:
        with open(path, "rb") as f:
            f.read(1)
    except OSError as e:
        raise DataError(path, f"cannot read: {e.strerror or e}") from None
    pts = None
    if suffix in MESH_SUFFIXES or suffix == ".ply":
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            mesh = o3d.io.read_triangle_mesh(str(path), enable_post_processing=False, print_progress=False)
        V = np.asarray(mesh.vertices, dtype=np.float64)
        T = np.asarray(mesh.triangles, dtype=np.int64)
        if len(T):
            if not np.isfinite(V).all() or T.min() < 0 or T.max() >= len(V):
                raise DataError(path, "non-finite vertices or face indices out of range")
            try:
                pts = sample_surface(V, T, DataConfig().gt_points, seed=seed)
            except ValueError as e:
                raise DataError(path, str(e)) from None
        elif suffix in MESH_SUFFIXES:
            raise DataError(path, "no triangles could be read (not a valid mesh?)")
    if pts is None:
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            pts = read_points(path)
    if len(pts) == 0:
        raise DataError(path, "no points could be read")
    if not np.isfinite(pts).all():
        raise DataError(path, "non-finite coordinates")
    if np.ptp(pts, axis=0).max() <= 0:
        raise DataError(path, "all points coincide: no length to normalise by")
    return _thin(_normalise(pts, version), points)


def folder_references(path: str | Path, points: int = 2048, version: int | None = 2) -> list[np.ndarray]:
    """Reference cars from a folder (searched recursively) of meshes (.obj, .off, .ply with faces) or point
    clouds (.ply, .pcd, .npy), sorted by path.

    Meshes are sampled uniformly by area (``DataConfig().gt_points`` points, seed = the file's position in
    the sorted list) as the procedural ground truth is; every cloud is then rotated into the vehicle axes
    (:func:`kitti_io.sim.shapenet.shapenet_to_vehicle_frame`: ``version`` 2 for ShapeNetCore v2
    ``model_normalized.obj`` axes, 1 for v1 / PCN axes, None for clouds already in canonical axes: x
    length, y up, z across), normalised by its tight box (centre at the origin, length 1) into the
    canonical frame, and thinned by FPS to ``points`` (clouds with fewer keep all of theirs).

    Returns:
        list of (P_i, 3) float32 canonical-frame clouds, P_i = min(points, points in the file).

    Raises:
        DataError: the folder is missing or holds no such file, or a file cannot be read or holds no
            usable points.
    """
    folder = Path(path)
    if not folder.is_dir():
        raise DataError(folder, "reference folder not found")
    files = sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in MESH_SUFFIXES + POINT_SUFFIXES)
    if not files:
        raise DataError(folder, f"no reference files ({', '.join(MESH_SUFFIXES + POINT_SUFFIXES)}) in the folder")
    return [_read_one(f, points, version, seed=i) for i, f in enumerate(files)]


class MMDReferences:
    """``mmd(completions, form) -> (n,) values`` against one reference index (:class:`harness.mmd.ReferenceIndex`),
    with the words that describe the set in the summaries (``describe``)."""

    def __init__(self, index, describe: str):
        self.index, self.describe = index, describe

    def __call__(self, completions, form):
        from .mmd import mmd

        return mmd(completions, self.index, form=form, workers=2).values


def mmd_references(folder: str | Path | None, n: int, points: int) -> MMDReferences:
    """The MMD reference set of ``harness shape``: the cars of ``folder`` when given, else the first ``n``
    procedural test-split shapes; ``points`` points each."""
    from .mmd import ReferenceIndex

    if folder:
        refs = folder_references(folder, points=points)
        what = f"{len(refs)} cars of {folder}, {points} points each"
    else:
        refs = procedural_references(n=n, points=points)
        what = (f"the first {n} procedural test-split shapes (seeds from 20,000,000), "
                f"{points} points each (FPS)")
    return MMDReferences(ReferenceIndex(refs), what)
