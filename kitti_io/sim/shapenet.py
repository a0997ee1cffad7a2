"""ShapeNetCore car models (synset 02958343) as :class:`~kitti_io.sim.vehicle_mesh.VehicleMesh`.

Layout: ``<root>/02958343/<model_id>/models/model_normalized.obj`` (ShapeNetCore v2). The OBJ is read
with Open3D (``open3d.io.read_triangle_mesh``; materials and textures are ignored) and converted to the
vehicle body frame of this package: x forward, y left, z up, origin at the bottom centre of the model's
tight box.

Axis conventions
----------------
- ShapeNetCore **v2** ``model_normalized.obj``: +y is up and the model's front faces **-z**, so a car's
  length runs along z; the frame is right-handed, so the car's left is **-x**. To the vehicle frame:
  ``x_v = -z, y_v = -x, z_v = y`` (:data:`SHAPENET_V2_TO_VEHICLE`, a proper rotation).
- ShapeNetCore **v1** ``model.obj`` differs from v2 by a quarter turn about y: +y up, front **+x**, left
  **-z**; to the vehicle frame ``x_v = x, y_v = -z, z_v = y`` (:data:`SHAPENET_V1_TO_VEHICLE`). PCN's
  training data used these axes, which is why its (and VPC-Net's) canonical frame has x along the length
  and y up; the canonical frame of docs/design.md is v1's with z mirrored (z left instead of right), which
  left-right symmetric cars do not notice.

These follow the alignment ShapeNet publishes (consistent up and front per category) as used by public
ShapeNet processing code (e.g. conversions between v1, v2 and renderers, which apply exactly this quarter
turn between the versions). A copy with other axes can be loaded with ``version=1`` or by rotating the
result.

Scale: normalized models are unit-size (v2: bounding-box diagonal 1), not metres; pass ``length`` (metres)
to scale a model to a real car length. The canonical frame divides by the length anyway.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import DataError
from .vehicle_mesh import PART_BODY, VehicleMesh

__all__ = [
    "SHAPENET_CAR_SYNSET",
    "SHAPENET_V2_TO_VEHICLE",
    "SHAPENET_V1_TO_VEHICLE",
    "shapenet_model_path",
    "list_shapenet_models",
    "shapenet_to_vehicle_frame",
    "load_shapenet_obj",
    "load_shapenet_car",
]

#: WordNet synset id of ShapeNetCore's 'car' category.
SHAPENET_CAR_SYNSET = "02958343"
#: (3, 3) rotation, ShapeNetCore v2 normalized axes (y up, front -z, left -x) -> vehicle frame; p_v = R @ p.
SHAPENET_V2_TO_VEHICLE = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
#: (3, 3) rotation, ShapeNetCore v1 axes (y up, front +x, left -z) -> vehicle frame; p_v = R @ p.
SHAPENET_V1_TO_VEHICLE = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

_MODEL_FILE = {2: ("models", "model_normalized.obj"), 1: ("model.obj",)}


def _rotation(version: int) -> np.ndarray:
    if version == 2:
        return SHAPENET_V2_TO_VEHICLE
    if version == 1:
        return SHAPENET_V1_TO_VEHICLE
    raise ValueError(f"ShapeNetCore version must be 1 or 2, got {version!r}")


def shapenet_model_path(root: str | os.PathLike, model_id: str, synset: str = SHAPENET_CAR_SYNSET,
                        version: int = 2) -> Path:
    """Path of one model's OBJ: ``<root>/<synset>/<model_id>/models/model_normalized.obj`` (v2) or
    ``<root>/<synset>/<model_id>/model.obj`` (v1). The file need not exist."""
    _rotation(version)
    return Path(root, synset, model_id, *_MODEL_FILE[version])


def list_shapenet_models(root: str | os.PathLike, synset: str = SHAPENET_CAR_SYNSET,
                         version: int = 2) -> list[str]:
    """Sorted ids of the models under ``<root>/<synset>`` that have their OBJ file.

    Raises:
        DataError: ``root`` or ``<root>/<synset>`` is not a folder.
    """
    root = Path(root)
    if not root.is_dir():
        raise DataError(root, "ShapeNet root is not a folder")
    cat = root / synset
    if not cat.is_dir():
        raise DataError(cat, f"no ShapeNet synset folder {synset} under the root")
    return sorted(d.name for d in cat.iterdir()
                  if d.is_dir() and shapenet_model_path(root, d.name, synset, version).is_file())


def shapenet_to_vehicle_frame(points: np.ndarray, version: int = 2) -> np.ndarray:
    """(N, 3) float64: ShapeNet-axes points rotated into the vehicle axes (no scaling, no shift)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return p @ _rotation(version).T


def load_shapenet_obj(path: str | os.PathLike, length: float | None = None, version: int = 2) -> VehicleMesh:
    """Read one ShapeNet OBJ into the vehicle body frame.

    Args:
        path: the OBJ file.
        length: scale the model so that its length (x extent) is this many metres; None keeps the
            model's own units.
        version: ShapeNetCore version of the file's axes (2: ``model_normalized.obj``, 1: ``model.obj``).

    Returns:
        A :class:`VehicleMesh` with ``body_type="shapenet"``, ``seed=-1``, ``source=str(path)`` and every
        triangle labelled ``PART_BODY``; vertices (V, 3) float64 with the bottom centre of the tight box
        at the origin. ShapeNet meshes are triangle soups: they are not watertight in general.

    Raises:
        DataError: the file is missing, unreadable, holds no triangles, or has non-finite or
            out-of-range data.
    """
    import open3d as o3d

    R = _rotation(version)
    path = Path(path)
    if not path.exists():
        raise DataError(path, "file not found")
    if not path.is_file():
        raise DataError(path, "not a file")
    try:
        with open(path, "rb") as f:
            f.read(1)
    except OSError as e:
        raise DataError(path, f"cannot read: {e.strerror or e}") from None
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh = o3d.io.read_triangle_mesh(str(path), enable_post_processing=False, print_progress=False)
    V = np.asarray(mesh.vertices, dtype=np.float64)
    T = np.asarray(mesh.triangles, dtype=np.int64)
    if len(V) == 0 or len(T) == 0:
        raise DataError(path, "no triangles could be read (not a valid OBJ mesh?)")
    if not np.isfinite(V).all():
        raise DataError(path, "non-finite vertex coordinates")
    if T.min() < 0 or T.max() >= len(V):
        raise DataError(path, "face indices out of range")
    V = V @ R.T
    lo, hi = V.min(axis=0), V.max(axis=0)
    V = V - np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    if length is not None:
        extent = float(hi[0] - lo[0])
        if not (length > 0 and extent > 0):
            raise DataError(path, f"cannot scale a model of length {extent} to {length} m")
        V = V * (float(length) / extent)
    return VehicleMesh(np.ascontiguousarray(V), np.ascontiguousarray(T, dtype=np.int32),
                       np.full(len(T), PART_BODY, dtype=np.int8), "shapenet", -1, None, str(path))


def load_shapenet_car(root: str | os.PathLike, model_id: str, length: float | None = None,
                      version: int = 2) -> VehicleMesh:
    """:func:`load_shapenet_obj` of ``shapenet_model_path(root, model_id)`` (synset 02958343)."""
    return load_shapenet_obj(shapenet_model_path(root, model_id, SHAPENET_CAR_SYNSET, version), length, version)
