"""The ray-casting scene shared by the simulated sensors, and simple meshes to put in it.

A :class:`Scene` is a set of triangle meshes in one common *world* frame (whatever frame the vertices are
given in: metres for LiDAR scenes, any unit for the depth camera), each tagged with a non-negative
integer object id and per-triangle return probability and reflectivity. Rays are cast through Open3D's
``open3d.t.geometry.RaycastingScene`` (Embree): every ray returns the first surface it meets, so
visibility, self-occlusion and occlusion by other objects come from the ray casting itself. The sensors
are :class:`kitti_io.sim.hdl64e.HDL64E` and :class:`kitti_io.sim.depth_camera.DepthCamera`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import open3d as o3d

from ..boxes import Box

__all__ = ["Scene", "RayHits", "box_mesh", "ground_plane_mesh"]


@dataclass(frozen=True)
class RayHits:
    """First hits of a batch of rays; every array has the batch shape ``S`` of the rays.

    Attributes:
        hit: ``S`` bool, the ray met a surface.
        t: ``S`` float32, hit distance in units of the ray direction's length (``inf`` on a miss).
        mesh_id: ``S`` int32, index of the hit mesh in :class:`Scene` insertion order (-1 on a miss).
        object_id: ``S`` int32, the object id the hit mesh was added with (-1 on a miss).
        primitive_id: ``S`` int32, triangle index within the hit mesh (-1 on a miss).
        normal: ``S + (3,)`` float32, unit geometric normal of the hit triangle in the world frame, oriented
            by the triangle's winding (zero on a miss).
        keep_prob: ``S`` float64, the hit triangle's return probability (0 on a miss).
        reflectivity: ``S`` float64, the hit triangle's reflectivity in [0, 1] (0 on a miss).
    """

    hit: np.ndarray
    t: np.ndarray
    mesh_id: np.ndarray
    object_id: np.ndarray
    primitive_id: np.ndarray
    normal: np.ndarray
    keep_prob: np.ndarray
    reflectivity: np.ndarray


def _per_triangle(value, n_tri: int, name: str) -> np.ndarray:
    """A scalar or (F,) array in [0, 1] as an (F,) float64 array."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(n_tri, float(arr))
    if arr.shape != (n_tri,):
        raise ValueError(f"{name} must be a scalar or one value per triangle ({n_tri},), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or arr.min(initial=0.0) < 0.0 or arr.max(initial=0.0) > 1.0:
        raise ValueError(f"{name} must lie in [0, 1]")
    return arr


class Scene:
    """Triangle meshes in one common world frame, each tagged with an object id, for ray casting.

    Meshes are kept as numpy arrays; the Open3D ``RaycastingScene`` (and its BVH) is built lazily on the
    first ray query after a change, so adding meshes is cheap and a scene may be reused for many scans.
    Several meshes may share one object id (e.g. a car body and its windows with a lower keep
    probability); :attr:`RayHits.mesh_id` still tells them apart.

    Args:
        nthreads: threads Open3D may use per query (0: all available).
    """

    def __init__(self, nthreads: int = 0):
        self.nthreads = int(nthreads)
        self._vertices: list[np.ndarray] = []
        self._triangles: list[np.ndarray] = []
        self._object_ids: list[int] = []
        self._keep: list[np.ndarray] = []
        self._refl: list[np.ndarray] = []
        self._rc: o3d.t.geometry.RaycastingScene | None = None
        self._geom_to_mesh: np.ndarray | None = None
        self._tri_offset: np.ndarray | None = None
        self._keep_all: np.ndarray | None = None
        self._refl_all: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self._vertices)

    @property
    def object_ids(self) -> np.ndarray:
        """(M,) int32: object id of each mesh, in insertion order."""
        return np.asarray(self._object_ids, dtype=np.int32)

    def mesh(self, mesh_id: int) -> tuple[np.ndarray, np.ndarray]:
        """The ``(vertices (V, 3) float64, triangles (F, 3) int64)`` of one mesh, world frame."""
        return self._vertices[mesh_id], self._triangles[mesh_id]

    def add_mesh(
        self,
        vertices: np.ndarray,
        triangles: np.ndarray,
        object_id: int,
        keep_prob: float | np.ndarray | None = None,
        reflectivity: float | np.ndarray = 0.5,
    ) -> int:
        """Add one triangle mesh.

        Args:
            vertices: (V, 3) float, world frame.
            triangles: (F, 3) int, indices into ``vertices``. The winding fixes the reported normal's
                sign only; sensors use the absolute incidence cosine, so meshes need not be oriented.
            object_id: non-negative integer reported for every return from this mesh.
            keep_prob: probability that a return from a triangle is kept, a scalar or (F,) in [0, 1]
                (``None``: 1). Use it for surfaces that return few points, e.g. 0.2 on window glass.
                It multiplies with the sensor's own random dropout.
            reflectivity: scalar or (F,) in [0, 1]; a return's intensity is reflectivity times the
                cosine of the incidence angle.

        Returns:
            The mesh id (index in insertion order).
        """
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(triangles)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"vertices must be (V, 3), got shape {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError("vertices must be finite")
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"triangles must be (F, 3), got shape {f.shape}")
        if f.size and not np.issubdtype(f.dtype, np.integer):
            raise ValueError(f"triangles must be integer indices, got dtype {f.dtype}")
        f = f.astype(np.int64, copy=False)
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError(f"triangle indices must lie in [0, {len(v)}), got [{f.min()}, {f.max()}]")
        oid = int(object_id)
        if oid < 0 or oid > np.iinfo(np.int32).max:
            raise ValueError(f"object_id must be a non-negative int32, got {object_id}")
        keep = _per_triangle(1.0 if keep_prob is None else keep_prob, len(f), "keep_prob")
        refl = _per_triangle(reflectivity, len(f), "reflectivity")
        self._vertices.append(v.copy())
        self._triangles.append(f.copy())
        self._object_ids.append(oid)
        self._keep.append(keep)
        self._refl.append(refl)
        self._rc = None
        return len(self._vertices) - 1

    def add_scene(self, other: "Scene", transform: np.ndarray | None = None) -> list[int]:
        """Add every mesh of another scene, in its order, with the same object ids and attributes.

        Args:
            other: the scene to copy (left unchanged).
            transform: (4, 4) ``this_from_other`` rigid transform applied to the vertices
                (``v @ R.T + p``); ``None``: the vertices are copied as they are.

        Returns:
            The new mesh ids, one per mesh of ``other``.
        """
        ids = []
        R = p = None
        if transform is not None:
            T = np.asarray(transform, dtype=np.float64)
            if T.shape != (4, 4):
                raise ValueError(f"transform must be (4, 4), got shape {T.shape}")
            R, p = np.ascontiguousarray(T[:3, :3]), T[:3, 3].copy()
        for v, f, oid, keep, refl in zip(other._vertices, other._triangles, other._object_ids, other._keep,
                                         other._refl):
            ids.append(self.add_mesh(v if R is None else v @ R.T + p, f, oid, keep_prob=keep, reflectivity=refl))
        return ids

    def add_box(self, box: Box, object_id: int, **kwargs) -> int:
        """Add the closed 12-triangle mesh of ``box`` (see :func:`box_mesh`); kwargs as :meth:`add_mesh`."""
        return self.add_mesh(*box_mesh(box), object_id=object_id, **kwargs)

    def _build(self) -> None:
        rc = o3d.t.geometry.RaycastingScene()
        geom_to_mesh = []
        for v, f in zip(self._vertices, self._triangles):
            if len(f) == 0:
                geom_to_mesh.append(None)
                continue
            gid = rc.add_triangles(
                o3d.core.Tensor(np.ascontiguousarray(v, dtype=np.float32)),
                o3d.core.Tensor(np.ascontiguousarray(f, dtype=np.uint32)),
            )
            geom_to_mesh.append(int(gid))
        # Open3D numbers geometries 0, 1, 2, ... in insertion order; map them back to mesh indices.
        n_geom = 1 + max((g for g in geom_to_mesh if g is not None), default=-1)
        lut = np.full(n_geom, -1, dtype=np.int64)
        for mesh_id, gid in enumerate(geom_to_mesh):
            if gid is not None:
                lut[gid] = mesh_id
        counts = np.array([len(f) for f in self._triangles], dtype=np.int64)
        self._tri_offset = np.concatenate([[0], np.cumsum(counts)[:-1]]) if len(counts) else np.zeros(0, np.int64)
        self._keep_all = np.concatenate(self._keep) if self._keep else np.zeros(0)
        self._refl_all = np.concatenate(self._refl) if self._refl else np.zeros(0)
        self._geom_to_mesh = lut
        self._rc = rc

    def cast_rays(self, rays: np.ndarray) -> RayHits:
        """First hit of every ray.

        Args:
            rays: ``S + (6,)`` float, world frame: origin (ox, oy, oz) then direction (dx, dy, dz). The
                direction need not be unit length; ``t`` is measured in units of its length.

        Returns:
            :class:`RayHits` with batch shape ``S``.
        """
        rays = np.asarray(rays)
        if rays.ndim < 1 or rays.shape[-1] != 6:
            raise ValueError(f"rays must have shape (..., 6), got {rays.shape}")
        shape = rays.shape[:-1]
        flat = np.ascontiguousarray(rays.reshape(-1, 6), dtype=np.float32)
        n = flat.shape[0]
        if self._rc is None:
            self._build()
        t = np.full(n, np.inf, dtype=np.float32)
        mesh_id = np.full(n, -1, dtype=np.int32)
        prim = np.full(n, -1, dtype=np.int32)
        normal = np.zeros((n, 3), dtype=np.float32)
        if n and len(self._geom_to_mesh):
            out = self._rc.cast_rays(o3d.core.Tensor(flat), nthreads=self.nthreads)
            t_hit = out["t_hit"].numpy()
            gid = out["geometry_ids"].numpy()
            hit = np.isfinite(t_hit) & (gid != o3d.t.geometry.RaycastingScene.INVALID_ID)
            t[hit] = t_hit[hit]
            mesh_id[hit] = self._geom_to_mesh[gid[hit].astype(np.int64)]
            prim[hit] = out["primitive_ids"].numpy()[hit].astype(np.int32)
            normal[hit] = out["primitive_normals"].numpy()[hit]
        hit = mesh_id >= 0
        object_id = np.full(n, -1, dtype=np.int32)
        keep = np.zeros(n, dtype=np.float64)
        refl = np.zeros(n, dtype=np.float64)
        if hit.any():
            object_id[hit] = self.object_ids[mesh_id[hit]]
            tri = self._tri_offset[mesh_id[hit]] + prim[hit]
            keep[hit] = self._keep_all[tri]
            refl[hit] = self._refl_all[tri]
        return RayHits(
            hit=hit.reshape(shape),
            t=t.reshape(shape),
            mesh_id=mesh_id.reshape(shape),
            object_id=object_id.reshape(shape),
            primitive_id=prim.reshape(shape),
            normal=normal.reshape(shape + (3,)),
            keep_prob=keep.reshape(shape),
            reflectivity=refl.reshape(shape),
        )


def box_mesh(box: Box) -> tuple[np.ndarray, np.ndarray]:
    """Closed triangle mesh of an oriented box, outward-facing winding.

    Args:
        box: the box (bottom centre, sizes, yaw), in whatever frame the scene uses.

    Returns:
        ``(vertices (8, 3) float64, triangles (12, 3) int64)``; vertices are :meth:`Box.corners` (bottom
        four counter-clockwise from front-left, then the top four).
    """
    tris = np.array(
        [
            [4, 5, 6], [4, 6, 7],  # top (+z)
            [0, 2, 1], [0, 3, 2],  # bottom (-z)
            [3, 0, 4], [3, 4, 7],  # front (+x)
            [1, 2, 6], [1, 6, 5],  # rear (-x)
            [0, 1, 5], [0, 5, 4],  # left (+y)
            [2, 3, 7], [2, 7, 6],  # right (-y)
        ],
        dtype=np.int64,
    )
    return box.corners(), tris


def ground_plane_mesh(
    z: float = 0.0, half_size: float = 200.0, center: Sequence[float] = (0.0, 0.0)
) -> tuple[np.ndarray, np.ndarray]:
    """A horizontal square of two triangles, normal +z.

    Args:
        z: height of the plane (0 in a road-level world frame; -1.73 in the KITTI velodyne frame).
        half_size: half the side length, metres.
        center: (2,) x, y of the square's centre.

    Returns:
        ``(vertices (4, 3) float64, triangles (2, 3) int64)``.
    """
    cx, cy = float(center[0]), float(center[1])
    s = float(half_size)
    v = np.array([[cx - s, cy - s, z], [cx + s, cy - s, z], [cx + s, cy + s, z], [cx - s, cy + s, z]])
    return v, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)


def as_generator(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    return np.random.default_rng(rng)
