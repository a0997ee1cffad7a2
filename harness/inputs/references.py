"""Reference car sets for the Minimal Matching Distance (:mod:`harness.metrics.mmd`), canonical frame.

Every set is a list of reference clouds in the canonical vehicle frame of docs/design.md
(kitti_io/canonical.py): centre of the tight box at the origin, x along the length, y up, z across,
divided by the box length (a car spans x in [-0.5, 0.5]).

- :func:`procedural_references`: the complete shapes of the procedural test split, made by the code path of
  :func:`vpcnet.data.make_shape`'s ground truth (``make_vehicle(seed)``, then
  ``sample_vehicle_canonical(mesh, DataConfig().gt_points, seed=seed)`` as float32), thinned to
  ``points`` with the project's FPS (:func:`vpcnet.fps.farthest_point_sampling`), built in a child process
  on numpy's baseline code (below). Cached as one ``.npy`` under ``vpcnet.data.cache_root() / "references"``,
  named by a hash of its settings, written atomically.
- :func:`folder_references`: a user's folder of car point clouds or meshes (e.g. ShapeNet cars), each
  rotated from ShapeNet axes into the vehicle frame and normalised by its tight box, as
  :mod:`kitti_io.sim.shapenet` does for models, then into the canonical frame.

Every set is recorded by a checksum, :func:`references_sha256` (SHA-256 of the clouds in order, each its
shape as two little-endian int64 then its coordinates as little-endian float32, C order), kept by
:class:`MMDReferences` (``sha256``, ``record``) and written into a shape run's summary with whether it is
the set the committed results used (:data:`COMMITTED_REFERENCES`, :func:`reference_sentence`).

Why a child process (issue 33: MMD recomputed on another machine differed in 69 of 242 crops, by up to
1.6% L1 and 2.2% L2). The vehicle meshes use numpy's float64 ``power`` (``x ** p`` of the superellipse
sections) and ``arctan2``, and numpy dispatches those at run time by CPU: on an AVX-512 processor it runs
SIMD (SVML) code whose results differ from the libm code other processors run by an ulp or so (measured
here with numpy 2.4: 16 of 22 float64 operations tried, among them ``power``, ``arctan2``, ``exp`` and
``log``, give other bits when numpy's X86_V4 / AVX-512 targets are switched off, ``tanh`` also without
X86_V3; ``sin``, ``cos``, ``sqrt``, ``hypot`` and a 3x3 matmul do not). An ulp moves a boolean seam of
``manifold3d``, the mesh gets other triangles, and area sampling and FPS then pick other points: with the
same code and seeds, 53 of the 200 default references differ between numpy's AVX-512 and baseline paths on
one machine. :func:`procedural_references` therefore builds in a child Python with
``NPY_DISABLE_CPU_FEATURES`` naming every target numpy dispatches to (and one thread for OpenMP and the
BLAS), so that every x86-64 machine runs the same baseline code. This removes the difference measured; it
does not prove bit-identity everywhere: libm (glibc picks FMA variants of ``pow``/``exp`` by CPU, others
differ), another numpy, manifold3d or fpsample version (without fpsample FPS falls back to torch and picks
other points), or an Arm processor may still change bits. The checksum says when they did.
"""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from kitti_io.atomic import atomic_save_npy
from kitti_io.errors import DataError

__all__ = ["REFERENCES_VERSION", "procedural_references", "procedural_reference", "folder_references",
           "MMDReferences", "mmd_references", "references_sha256", "reference_sentence",
           "COMMITTED_REFERENCES", "MESH_SUFFIXES", "POINT_SUFFIXES"]

#: 2: built on numpy's baseline code in a child process (module docstring); 1 was built in-process.
REFERENCES_VERSION = 2
#: The default set (``ShapeConfig``'s ``mmd_refs`` x ``mmd_points``) that the committed results under
#: results/ were scored against: the set :func:`procedural_references` builds with these settings.
COMMITTED_REFERENCES = {"refs": 200, "points": 2048, "seed_base": 20_000_000,
                        "sha256": "d798e94da1b7a560d3713be1ed4a76b895a82dd324871838075027abffd17f6c"}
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


def _build_procedural(n: int, points: int, seed_base: int, gt_points: int) -> np.ndarray:
    """(n, points, 3) float32: procedural shapes ``seed_base ..`` built in this process, on whatever code
    numpy dispatches to here (:func:`procedural_references` runs it in a child on numpy's baseline)."""
    return np.stack([procedural_reference(seed_base + i, points, gt_points) for i in range(n)])


def _numpy_targets() -> tuple[list[str], dict]:
    """The CPU targets numpy dispatches to at run time (``__cpu_dispatch__``) and its feature table."""
    try:
        from numpy._core import _multiarray_umath as um
    except ImportError:  # numpy < 2
        from numpy.core import _multiarray_umath as um
    return list(getattr(um, "__cpu_dispatch__", [])), dict(getattr(um, "__cpu_features__", {}))


def _baseline_child(n: int, points: int, seed_base: int, gt_points: int, out: str) -> None:
    """The child of :func:`_build_portable`: refuse unless numpy runs no dispatched target, then build."""
    targets, features = _numpy_targets()
    on = [t for t in targets if features.get(t)]
    if on:
        raise SystemExit(f"numpy still dispatches to {on} (NPY_DISABLE_CPU_FEATURES not honoured)")
    atomic_save_npy(out, _build_procedural(n, points, seed_base, gt_points))


def _build_portable(n: int, points: int, seed_base: int, gt_points: int) -> np.ndarray:
    """:func:`_build_procedural` in a child Python whose numpy runs its baseline code only (every dispatched
    target disabled) and whose OpenMP and BLAS use one thread (module docstring)."""
    targets, _ = _numpy_targets()
    env = {k: v for k, v in os.environ.items() if k != "NPY_ENABLE_CPU_FEATURES"}
    env.update({"NPY_DISABLE_CPU_FEATURES": " ".join(targets), "OMP_NUM_THREADS": "1",
                "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"})
    root = str(Path(__file__).resolve().parent.parent)  # this checkout first, whatever the child's path
    env["PYTHONPATH"] = os.pathsep.join([root] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    with tempfile.TemporaryDirectory(prefix="mmd_refs_") as tmp:
        out = os.path.join(tmp, "refs.npy")
        code = ("import sys; from harness.inputs.references import _baseline_child; "
                "_baseline_child(*map(int, sys.argv[1:5]), sys.argv[5])")
        proc = subprocess.run([sys.executable, "-c", code, str(n), str(points), str(seed_base), str(gt_points), out],
                              env=env, capture_output=True, text=True)
        if proc.returncode != 0 or not os.path.isfile(out):
            tail = (proc.stderr or proc.stdout or "").strip().splitlines()[-5:]
            raise RuntimeError("building the MMD reference set in a child process failed "
                               f"(exit {proc.returncode}): " + " | ".join(tail))
        return np.load(out, allow_pickle=False)


def procedural_references(n: int = 200, points: int = 2048, seed_base: int = 20_000_000,
                          gt_points: int | None = None, root: str | Path | None = None,
                          cache: bool = True, portable: bool = True) -> np.ndarray:
    """The complete shapes of procedural seeds ``seed_base .. seed_base + n - 1``, one array.

    Defaults: the procedural test split (``vpcnet.data.SPLIT_BASE['test']`` = 20,000,000; its default
    size is 200 shapes), 2,048 points per car (PCN's and PoinTr's KITTI reference size). Building takes
    ~0.14 s per car here (plus a few seconds to start the child); the result is cached.

    Args:
        n: number of shapes.
        points: points per shape after FPS (from ``gt_points`` surface samples).
        seed_base: first seed (test 20,000,000, validation 10,000,000, train 0).
        gt_points: surface samples before FPS (default ``DataConfig().gt_points``, 16,384).
        root: cache folder (default ``vpcnet.data.cache_root() / "references"``).
        cache: read and write the cache (False: build in memory only).
        portable: build in a child process on numpy's baseline code, the same on every x86-64 machine
            (module docstring); False: in this process, on the code numpy picks for this CPU (not cached,
            since it may differ from the portable set of the same name).

    Returns:
        (n, points, 3) float32, canonical frame (car length 1, y up).
    """
    from vpcnet.data import DATA_VERSION, DataConfig, cache_root

    if n < 1 or points < 1:
        raise ValueError(f"need n >= 1 and points >= 1, got n={n}, points={points}")
    g = DataConfig().gt_points if gt_points is None else int(gt_points)
    if not portable:
        return _build_procedural(n, points, seed_base, g)
    settings = {"kind": "procedural", "n": int(n), "points": int(points), "seed_base": int(seed_base),
                "gt_points": g, "data_version": DATA_VERSION, "references_version": REFERENCES_VERSION}
    key = hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:12]
    folder = Path(root) if root is not None else cache_root() / "references"
    path = folder / f"procedural_{n}x{points}_{seed_base}_{key}.npy"
    if cache and path.is_file():
        arr = np.load(path, allow_pickle=False)
        if arr.shape == (n, points, 3) and arr.dtype == np.float32:
            return arr
    arr = _build_portable(n, points, seed_base, g)
    if cache:
        from harness.runs.run_folder import save_npy, writing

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


def references_sha256(references) -> str:
    """SHA-256 (hex) of a reference set: for each cloud in order, its shape as two little-endian int64 and
    then its coordinates as little-endian float32 in C order. The sets of this module are float32, so the
    digest fixes every value MMD computes with (:class:`harness.metrics.mmd.ReferenceIndex` widens them to
    float64 exactly)."""
    h = hashlib.sha256()
    for c in (list(references) if not isinstance(references, np.ndarray) or references.ndim == 3 else [references]):
        a = np.ascontiguousarray(c, dtype="<f4")
        h.update(np.asarray(a.shape, dtype="<i8").tobytes())
        h.update(a.tobytes())
    return h.hexdigest()


def reference_sentence(record: dict | None, describe: str | None = None) -> str:
    """The words of a summary about its MMD reference set: ``describe``, its checksum, and whether it is the
    set the committed results used (``record``: :attr:`MMDReferences.record`; None: the description
    alone, as summaries made before checksums were recorded)."""
    what = (record or {}).get("description") or describe
    if not record:
        return what or "not computed"
    sha, want = record.get("sha256"), record.get("committed_sha256")
    if sha and sha == want:
        return (f"{what}; the reference set matches the one the committed results used "
                f"(sha256 {sha[:16]})")
    return (f"{what}; it **differs** from the committed results' reference set (sha256 {str(sha)[:16]}, "
            f"expected {str(want)[:16]}): MMD values are not comparable with results/")


class MMDReferences:
    """``mmd(completions, form) -> (n,) values`` against one reference index
    (:class:`harness.metrics.mmd.ReferenceIndex`),
    with the words that describe the set in the summaries (``describe``), its checksum (``sha256``,
    :func:`references_sha256` of the clouds the index holds) and ``record``, the dict a summary keeps."""

    def __init__(self, index, describe: str, sha256: str | None = None):
        self.index, self.describe = index, describe
        self.sha256 = sha256 or references_sha256(index.refs)

    @property
    def matches_committed(self) -> bool:
        """Whether this is the default set the committed results used (:data:`COMMITTED_REFERENCES`)."""
        return self.sha256 == COMMITTED_REFERENCES["sha256"]

    @property
    def record(self) -> dict:
        """The set as a summary records it: description, size, checksum, the committed set's checksum and
        whether the two are equal."""
        sizes = [len(r) for r in self.index.refs]
        return {"description": self.describe, "refs": len(sizes), "points": [min(sizes), max(sizes)],
                "sha256": self.sha256, "committed_sha256": COMMITTED_REFERENCES["sha256"],
                "matches_committed": self.matches_committed}

    def sentence(self) -> str:
        """:func:`reference_sentence` of :attr:`record`."""
        return reference_sentence(self.record)

    def __call__(self, completions, form):
        from harness.metrics.mmd import mmd

        return mmd(completions, self.index, form=form, workers=2).values


def mmd_references(folder: str | Path | None, n: int, points: int) -> MMDReferences:
    """The MMD reference set of ``harness shape``: the cars of ``folder`` when given, else the first ``n``
    procedural test-split shapes; ``points`` points each."""
    from harness.metrics.mmd import ReferenceIndex

    if folder:
        refs = folder_references(folder, points=points)
        what = f"{len(refs)} cars of {folder}, {points} points each"
    else:
        refs = procedural_references(n=n, points=points)
        what = (f"the first {n} procedural test-split shapes (seeds from 20,000,000), "
                f"{points} points each (FPS)")
    return MMDReferences(ReferenceIndex(refs), what, references_sha256(refs))
