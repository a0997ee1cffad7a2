"""Simulated range sensors: a Velodyne HDL-64E as mounted on the KITTI car, and a pinhole depth camera.

Why ~900 lines in one module (for now): the Scene, the HDL-64E and the depth camera share the ray-casting
core and its conventions; splitting the scene from the two sensors is planned in issue 15 ("One step of
architecture") and not done yet.

Both sensors cast rays into a :class:`Scene` (a set of triangle meshes in one common *world* frame, each
tagged with a non-negative integer object id) through Open3D's ``open3d.t.geometry.RaycastingScene``
(Embree). Visibility, self-occlusion and occlusion by other objects therefore come from the ray casting
itself: every ray returns the first surface it meets.

Frames
------
- World frame: whatever frame the scene's vertices are given in (metres for LiDAR scenes; for the
  depth camera any unit, e.g. the canonical vehicle frame where a car has length 1).
- Sensor (velodyne) frame: x forward, y left, z up, origin at the optical centre of the HDL-64E
  (KITTI convention, docs/design.md). On the KITTI car the sensor sits :data:`KITTI_VELODYNE_HEIGHT` = 1.73 m
  above the road, so flat ground lies at z = -1.73 in the velodyne frame. A scan is taken at a pose
  ``world_from_sensor`` (4x4), which :func:`sensor_pose` builds from a position and a yaw; with the
  identity pose the scene is simply given in the velodyne frame.
- Camera frame (depth camera): OpenCV convention, x right, y down, z along the optical axis. Depth
  images hold z-depth (distance along the optical axis), not ray length.

Typical use::

    scene = Scene()
    scene.add_mesh(*ground_plane_mesh(z=0.0), object_id=0)
    scene.add_mesh(*box_mesh(Box(10, 2, 0, 4.2, 1.8, 1.5, 0.3)), object_id=1)
    scan = HDL64E().scan(scene, sensor_pose((0.0, 0.0), yaw=0.0), rng=np.random.default_rng(0))
    scan.points      # (N, 4) float32 x, y, z (velodyne frame), intensity
    scan.object_id   # (N,) int32, which mesh/object each point came from
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple, Sequence

import numpy as np
import open3d as o3d

from ..boxes import Box

__all__ = [
    "KITTI_VELODYNE_HEIGHT",
    "HDL64E_ELEVATIONS_DEG",
    "Scene",
    "RayHits",
    "HDL64E",
    "LidarScan",
    "DepthCamera",
    "DepthImage",
    "View",
    "sensor_pose",
    "look_at",
    "random_views",
    "azimuth_window",
    "box_mesh",
    "ground_plane_mesh",
]

#: Height of the KITTI velodyne's optical centre above the road, metres (KITTI setup sheet).
KITTI_VELODYNE_HEIGHT = 1.73


def _hdl64e_elevations_deg() -> tuple[float, ...]:
    # Upper block: 32 lasers from +2.0 deg down to -8.33 deg, spacing exactly 1/3 deg.
    upper = np.linspace(2.0, 2.0 - 31.0 / 3.0, 32)
    # Lower block: 32 lasers from -8.83 deg down to -24.8 deg, spacing ~0.515 deg (~1/2 deg). The
    # datasheet's vertical field is +2 deg to -24.8 deg (26.8 deg); an exact 1/2 deg spacing from
    # -8.83 deg would end at -24.33 deg (26.33 deg field), so the datasheet field is kept instead.
    lower = np.linspace(-8.83, -24.8, 32)
    return tuple(float(round(v, 6)) for v in np.concatenate([upper, lower]))


#: The 64 nominal HDL-64E beam elevations in degrees, ring 0 (highest, +2.0) to ring 63 (lowest,
#: -24.8): rings 0-31 are the upper block, rings 32-63 the lower block. Real units deviate from these
#: design values by a few hundredths of a degree per laser (per-unit calibration file, db.xml).
HDL64E_ELEVATIONS_DEG: tuple[float, ...] = _hdl64e_elevations_deg()


# --------------------------------------------------------------------------------------------------
# Scene
# --------------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------------
# Velodyne HDL-64E
# --------------------------------------------------------------------------------------------------


def sensor_pose(position: Sequence[float], yaw: float = 0.0, z: float | None = None) -> np.ndarray:
    """World-from-sensor transform of an upright sensor.

    Args:
        position: (2,) x, y or (3,) x, y, z of the sensor origin in the world frame. With only x, y the
            height is ``z`` (default :data:`KITTI_VELODYNE_HEIGHT`, i.e. a world frame whose road is z = 0).
        yaw: heading of the sensor's x axis about world +z, radians.
        z: height when ``position`` has two entries.

    Returns:
        (4, 4) float64 ``world_from_sensor``: ``p_world = T[:3, :3] @ p_sensor + T[:3, 3]``.
    """
    p = np.asarray(position, dtype=np.float64).ravel()
    if p.shape == (2,):
        p = np.array([p[0], p[1], KITTI_VELODYNE_HEIGHT if z is None else float(z)])
    elif p.shape != (3,) or z is not None:
        raise ValueError("position must be (x, y) with optional z=, or (x, y, z)")
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = p
    return T


def _check_pose(pose) -> np.ndarray:
    T = np.eye(4) if pose is None else np.asarray(pose, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"pose must be a finite (4, 4) world_from_sensor transform, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError("pose rotation must be a proper rotation matrix")
    return T


def _rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    return np.random.default_rng(rng)


def azimuth_window(box: Box, margin_deg: float = 1.0) -> tuple[float, float] | None:
    """Azimuth interval (sensor frame) that covers a box as seen from the sensor origin.

    Args:
        box: the box in the velodyne frame.
        margin_deg: extra margin added on both sides, degrees.

    Returns:
        ``(a0, a1)`` radians for :meth:`HDL64E.scan`'s ``azimuth_range`` (counter-clockwise from a0 to
        a1, possibly across +-pi), or ``None`` when the sensor lies inside the box's footprint (the box
        then surrounds it and the whole revolution is needed).
    """
    local = (np.zeros(3) - box.bottom) @ box.rotation
    if abs(local[0]) <= box.l / 2 and abs(local[1]) <= box.w / 2:
        return None
    corners = box.corners()
    centre = math.atan2(box.y, box.x)
    rel = np.arctan2(corners[:, 1], corners[:, 0]) - centre
    rel = (rel + np.pi) % (2 * np.pi) - np.pi
    m = math.radians(margin_deg)
    return float(centre + rel.min() - m), float(centre + rel.max() + m)


@dataclass(frozen=True)
class LidarScan:
    """One simulated LiDAR sweep; N returns, ordered ring-major (ring 0 first, then by azimuth index).

    Attributes:
        points: (N, 4) float32, x, y, z in the sensor (velodyne) frame plus intensity in [0, 1] (KITTI
            ``.bin`` layout).
        ring: (N,) int16, beam index 0..63, 0 the highest beam (see :data:`HDL64E_ELEVATIONS_DEG`).
        azimuth_index: (N,) int32, firing column 0..n_columns-1 (see :attr:`HDL64E.azimuths`).
        object_id: (N,) int32, object id of the mesh each return came from.
        mesh_id: (N,) int32, index of that mesh in the :class:`Scene`.
        primitive_id: (N,) int32, triangle index within that mesh (e.g. to look up part labels).
        pose: (4, 4) float64, the ``world_from_sensor`` transform the sweep was taken at.
        n_rings: number of beams of the sensor (64).
        n_columns: firing columns per revolution.
    """

    points: np.ndarray
    ring: np.ndarray
    azimuth_index: np.ndarray
    object_id: np.ndarray
    mesh_id: np.ndarray
    primitive_id: np.ndarray
    pose: np.ndarray
    n_rings: int
    n_columns: int

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def xyz(self) -> np.ndarray:
        """(N, 3) float32, sensor frame."""
        return self.points[:, :3]

    @property
    def intensity(self) -> np.ndarray:
        """(N,) float32 in [0, 1]."""
        return self.points[:, 3]

    @property
    def range(self) -> np.ndarray:
        """(N,) float32, measured range (distance from the sensor origin, noise included)."""
        return np.linalg.norm(self.points[:, :3], axis=1)

    def to_world(self) -> np.ndarray:
        """(N, 3) float64, the returns in the world frame of the scene."""
        return self.points[:, :3].astype(np.float64) @ self.pose[:3, :3].T + self.pose[:3, 3]

    def select(self, mask: np.ndarray) -> "LidarScan":
        """The subset of returns picked by a (N,) bool mask or an index array."""
        return dataclasses.replace(
            self,
            points=self.points[mask],
            ring=self.ring[mask],
            azimuth_index=self.azimuth_index[mask],
            object_id=self.object_id[mask],
            mesh_id=self.mesh_id[mask],
            primitive_id=self.primitive_id[mask],
        )

    def range_image(self, fill: float = 0.0) -> np.ndarray:
        """(n_rings, n_columns) float32 range image, row = ring, column = azimuth index; ``fill`` where no return."""
        img = np.full((self.n_rings, self.n_columns), fill, dtype=np.float32)
        img[self.ring.astype(np.int64), self.azimuth_index.astype(np.int64)] = self.range
        return img


@dataclass(frozen=True)
class HDL64E:
    """Velodyne HDL-64E (S2, as on the KITTI recording car) as an idealised spinning multi-beam LiDAR.

    Beam model: 64 lasers at the fixed elevations ``elevations_deg`` (ring 0 highest), all fired from the
    sensor origin, at ``n_columns`` equally spaced azimuths per revolution. Column ``c`` points at
    azimuth ``azimuth_start - (c + 0.5) * 360 deg / n_columns`` (azimuth = atan2(y, x) in the sensor
    frame, counter-clockwise from x forward): the head spins clockwise seen from above, and with the
    default ``azimuth_start = pi`` a sweep starts and ends behind the car, as KITTI's camera-triggered
    sweeps do. 2083 columns give the ~0.173 deg step of the HDL-64E at 10 Hz.

    Return model, per ray: the first hit of the ray with the scene (so occlusion is exact), kept when its
    true range lies in ``[min_range, max_range]``, the incidence cosine ``|n . d|`` is at least
    ``min_incidence_cos`` (returns at grazing incidence vanish) and a uniform draw passes
    ``(1 - dropout) * keep_prob[triangle]``; with ``detection_range`` R0 > 0, a return is also kept only
    with probability ``1 - exp(-I * (R0 / r)^2)``, I = reflectivity * |n . d| (received power falls with
    the square of the range r and with dark or slanted surfaces; weak echoes are missed). The reported range is the true range plus zero-mean Gaussian
    noise of ``range_noise_std`` metres along the beam; intensity is ``reflectivity[triangle] * |n . d|``.

    Not modelled: the rolling shutter (one revolution takes 0.1 s at 10 Hz, so on a moving car the
    columns are taken at different poses; KITTI raw data is not motion-compensated either, and
    :meth:`column_times` gives each column's firing time should a caller want to simulate it by scanning
    azimuth windows at interpolated poses), per-laser azimuth and origin offsets of the real unit,
    multiple returns, beam divergence, and range-dependent intensity falloff.

    Args:
        elevations_deg: beam elevations in degrees, highest first (default: the HDL-64E layout).
        n_columns: firing columns per revolution.
        max_range: maximum range, metres (HDL-64E: 120 m).
        min_range: minimum range, metres; hits closer than this are lost (the ray does not go on).
        range_noise_std: standard deviation of the Gaussian range noise, metres (~2 cm).
        dropout: probability that a valid return is lost at random.
        min_incidence_cos: returns with ``|cos(incidence)|`` below this are dropped (0: off).
        detection_range: R0 of the weak-echo model above, metres (0: off, every echo is detected).
        azimuth_start: azimuth where column 0's sector begins, radians.
    """

    elevations_deg: tuple[float, ...] = HDL64E_ELEVATIONS_DEG
    n_columns: int = 2083
    max_range: float = 120.0
    min_range: float = 0.9
    range_noise_std: float = 0.02
    dropout: float = 0.03
    min_incidence_cos: float = 0.0
    azimuth_start: float = math.pi
    detection_range: float = 0.0

    def __post_init__(self):
        elev = np.asarray(self.elevations_deg, dtype=np.float64)
        if elev.ndim != 1 or len(elev) == 0 or not np.all(np.isfinite(elev)) or np.any(np.abs(elev) >= 90):
            raise ValueError("elevations_deg must be a non-empty sequence of angles in (-90, 90) degrees")
        object.__setattr__(self, "elevations_deg", tuple(float(e) for e in elev))
        if int(self.n_columns) < 1:
            raise ValueError(f"n_columns must be positive, got {self.n_columns}")
        if not (0.0 <= self.min_range < self.max_range):
            raise ValueError(f"need 0 <= min_range < max_range, got {self.min_range}, {self.max_range}")
        if self.range_noise_std < 0:
            raise ValueError(f"range_noise_std must be >= 0, got {self.range_noise_std}")
        if not (0.0 <= self.dropout <= 1.0):
            raise ValueError(f"dropout must lie in [0, 1], got {self.dropout}")
        if not (0.0 <= self.min_incidence_cos <= 1.0):
            raise ValueError(f"min_incidence_cos must lie in [0, 1], got {self.min_incidence_cos}")

    @property
    def n_rings(self) -> int:
        return len(self.elevations_deg)

    @cached_property
    def elevations(self) -> np.ndarray:
        """(n_rings,) float64, beam elevations in radians, ring order."""
        e = np.radians(np.asarray(self.elevations_deg, dtype=np.float64))
        e.flags.writeable = False
        return e

    @property
    def azimuth_step(self) -> float:
        """Angle between adjacent columns, radians (2 pi / n_columns)."""
        return 2.0 * math.pi / self.n_columns

    @cached_property
    def azimuths(self) -> np.ndarray:
        """(n_columns,) float64, azimuth of each column in radians, wrapped to [-pi, pi)."""
        a = self.azimuth_start - (np.arange(self.n_columns) + 0.5) * self.azimuth_step
        a = (a + np.pi) % (2 * np.pi) - np.pi
        a.flags.writeable = False
        return a

    @cached_property
    def directions(self) -> np.ndarray:
        """(n_rings, n_columns, 3) float64, unit beam directions in the sensor frame."""
        e = self.elevations[:, None]
        a = self.azimuths[None, :]
        d = np.stack(np.broadcast_arrays(np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)), axis=-1)
        d = np.ascontiguousarray(d)
        d.flags.writeable = False
        return d

    def column_times(self, rate_hz: float = 10.0) -> np.ndarray:
        """(n_columns,) float64, firing time of each column after the sweep start, seconds."""
        return (np.arange(self.n_columns) + 0.5) / (self.n_columns * rate_hz)

    def noiseless(self) -> "HDL64E":
        """The same sensor with range noise and random dropout turned off."""
        return dataclasses.replace(self, range_noise_std=0.0, dropout=0.0)

    def columns_in(self, azimuth_range: tuple[float, float] | None) -> np.ndarray:
        """Indices (K,) int64, ascending, of the columns whose azimuth lies in a window.

        Args:
            azimuth_range: ``(a0, a1)`` radians in the sensor frame, the window running counter-clockwise
                from a0 to a1 (it may cross +-pi, e.g. ``(3.0, -3.0)`` is the 0.28 rad behind the car);
                ``None`` or a span of 2 pi or more: all columns.
        """
        if azimuth_range is None:
            return np.arange(self.n_columns)
        a0, a1 = (float(a) for a in azimuth_range)
        if not (math.isfinite(a0) and math.isfinite(a1)):
            raise ValueError(f"azimuth_range must be finite, got {azimuth_range}")
        if a1 - a0 >= 2 * math.pi:
            return np.arange(self.n_columns)
        span = (a1 - a0) % (2 * math.pi)
        return np.flatnonzero((self.azimuths - a0) % (2 * math.pi) <= span)

    def scan(
        self,
        scene: Scene,
        pose: np.ndarray | None = None,
        rng: np.random.Generator | int | None = None,
        azimuth_range: tuple[float, float] | None = None,
    ) -> LidarScan:
        """Simulate one sweep.

        Args:
            scene: the meshes, world frame.
            pose: (4, 4) ``world_from_sensor`` (see :func:`sensor_pose`); ``None``: identity, i.e. the scene
                is given in the velodyne frame (flat ground then at z = -1.73).
            rng: generator (or seed) for noise and dropout; ``None``: fresh OS entropy. The same seed
                gives the same scan.
            azimuth_range: only fire the columns in this window (see :meth:`columns_in`), e.g.
                :func:`azimuth_window` of one car for fast training-data generation. Returns equal those
                of a full sweep restricted to the window when nothing random is drawn (no range
                noise, no dropout, no ``keep_prob`` below 1); otherwise the draws differ.

        Returns:
            :class:`LidarScan`, sensor frame.
        """
        T = _check_pose(pose)
        gen = _rng(rng)
        cols = self.columns_in(azimuth_range)
        n_r, k = self.n_rings, len(cols)
        if k == self.n_columns:
            d_sensor = self.directions.reshape(-1, 3)  # ring-major, no copy
        else:
            d_sensor = self.directions[:, cols].reshape(-1, 3)
        d_world = d_sensor @ T[:3, :3].T
        rays = np.empty((n_r * k, 6), dtype=np.float32)
        rays[:, :3] = T[:3, 3]
        rays[:, 3:] = d_world
        hits = scene.cast_rays(rays)

        idx = np.flatnonzero(hits.hit & (hits.t >= self.min_range) & (hits.t <= self.max_range))
        cosi = np.abs(np.einsum("ij,ij->i", hits.normal[idx].astype(np.float64), d_world[idx]))
        if self.min_incidence_cos > 0:
            grazing_ok = cosi >= self.min_incidence_cos
            idx, cosi = idx[grazing_ok], cosi[grazing_ok]
        p_keep = (1.0 - self.dropout) * hits.keep_prob[idx]
        if self.detection_range > 0:
            power = hits.reflectivity[idx] * cosi * (self.detection_range / hits.t[idx].astype(np.float64)) ** 2
            p_keep = p_keep * -np.expm1(-power)
        if np.any(p_keep < 1.0):
            kept = gen.random(len(idx)) < p_keep
            idx, cosi = idx[kept], cosi[kept]
        r = hits.t[idx].astype(np.float64)
        if self.range_noise_std > 0:
            r = np.maximum(r + gen.normal(0.0, self.range_noise_std, len(idx)), 0.0)
        points = np.empty((len(idx), 4), dtype=np.float32)
        points[:, :3] = d_sensor[idx] * r[:, None]
        points[:, 3] = np.clip(hits.reflectivity[idx] * cosi, 0.0, 1.0)
        return LidarScan(
            points=points,
            ring=(idx // k).astype(np.int16),
            azimuth_index=cols[idx % k].astype(np.int32),
            object_id=hits.object_id[idx],
            mesh_id=hits.mesh_id[idx],
            primitive_id=hits.primitive_id[idx],
            pose=T.copy(),
            n_rings=n_r,
            n_columns=self.n_columns,
        )


# --------------------------------------------------------------------------------------------------
# Depth camera
# --------------------------------------------------------------------------------------------------


def look_at(eye: Sequence[float], target: Sequence[float], up: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """World-from-camera transform of a camera at ``eye`` looking at ``target`` (OpenCV axes).

    The camera's z axis points from eye to target, its y axis (image down) along ``-up`` projected
    orthogonal to z, and x = y cross z (image right). When ``up`` is (nearly) parallel to the view
    direction another world axis stands in for it.

    Args:
        eye: (3,) camera centre, world frame.
        target: (3,) point the optical axis passes through.
        up: (3,) world direction that should appear upward in the image.

    Returns:
        (4, 4) float64 ``world_from_camera``.
    """
    eye = np.asarray(eye, dtype=np.float64).reshape(3)
    z = np.asarray(target, dtype=np.float64).reshape(3) - eye
    nz = np.linalg.norm(z)
    if nz < 1e-12:
        raise ValueError("eye and target coincide")
    z /= nz
    u = np.asarray(up, dtype=np.float64).reshape(3)
    nu = np.linalg.norm(u)
    if nu < 1e-12:
        raise ValueError("up must be non-zero")
    u = u / nu
    if abs(np.dot(u, z)) > 0.999:
        # Looking straight along up: use the world axis least aligned with the view direction.
        u = np.eye(3)[int(np.argmin(np.abs(z)))]
    y = -(u - np.dot(u, z) * z)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


class View(NamedTuple):
    """A viewpoint: camera ``eye`` (3,), the ``target`` (3,) it looks at and the world ``up`` (3,).

    Unpacks straight into :meth:`DepthCamera.render`: ``camera.render(scene, *view)``.
    """

    eye: np.ndarray
    target: np.ndarray
    up: np.ndarray

    def world_from_camera(self) -> np.ndarray:
        """(4, 4) float64, see :func:`look_at`."""
        return look_at(self.eye, self.target, self.up)


def random_views(
    n: int = 8,
    radius: float | tuple[float, float] = (1.5, 2.5),
    rng: np.random.Generator | int | None = None,
    center: Sequence[float] = (0.0, 0.0, 0.0),
    up: Sequence[float] = (0.0, 0.0, 1.0),
    hemisphere: bool = True,
    min_elevation_deg: float = 0.0,
) -> list[View]:
    """Random viewpoints around an object, each aimed at its centre (PCN protocol: 8 views per shape).

    View directions are uniform over the unit sphere's area, or over the cap above ``min_elevation_deg``
    (measured from the plane orthogonal to ``up``) when ``hemisphere`` is True; distances from the centre
    are uniform in ``radius``. PCN itself drew views from the whole sphere (``hemisphere=False``); the
    upper hemisphere matches vehicles standing on a road. Use ``up=(0, 1, 0)`` in the canonical frame.

    Args:
        n: number of views.
        radius: distance from the centre, a scalar or ``(min, max)``, scene units.
        rng: generator or seed.
        center: (3,) the object's centre, world frame (the target of every view).
        up: (3,) world up direction (hemisphere pole and camera up).
        hemisphere: restrict to the upper hemisphere.
        min_elevation_deg: lowest elevation of a view when ``hemisphere`` is True.

    Returns:
        ``n`` :class:`View`.
    """
    gen = _rng(rng)
    lo, hi = (float(radius), float(radius)) if np.ndim(radius) == 0 else (float(radius[0]), float(radius[1]))
    if not (0 < lo <= hi):
        raise ValueError(f"radius must be positive with min <= max, got {radius}")
    c = np.asarray(center, dtype=np.float64).reshape(3)
    u = np.asarray(up, dtype=np.float64).reshape(3)
    u = u / np.linalg.norm(u)
    # An orthonormal basis (e1, e2, u).
    e1 = np.cross(u, np.eye(3)[int(np.argmin(np.abs(u)))])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    z_min = math.sin(math.radians(min_elevation_deg)) if hemisphere else -1.0
    if not (-1.0 <= z_min < 1.0):
        raise ValueError(f"min_elevation_deg must lie in [-90, 90), got {min_elevation_deg}")
    views = []
    for _ in range(int(n)):
        cz = gen.uniform(z_min, 1.0)  # uniform height on the sphere = uniform area (Archimedes)
        phi = gen.uniform(0.0, 2 * math.pi)
        rho = math.sqrt(max(0.0, 1.0 - cz * cz))
        direction = rho * math.cos(phi) * e1 + rho * math.sin(phi) * e2 + cz * u
        r = gen.uniform(lo, hi)
        views.append(View(eye=c + r * direction, target=c.copy(), up=u.copy()))
    return views


@dataclass(frozen=True)
class DepthImage:
    """A rendered depth image.

    Attributes:
        depth: (H, W) float32 z-depth along the optical axis, 0 where there is no return.
        object_id: (H, W) int32, object id seen in each pixel, -1 where there is no return.
        world_from_camera: (4, 4) float64, OpenCV camera axes (x right, y down, z forward).
        camera: the :class:`DepthCamera` that rendered it.
    """

    depth: np.ndarray
    object_id: np.ndarray
    world_from_camera: np.ndarray
    camera: "DepthCamera"

    def points(self) -> np.ndarray:
        """(N, 3) float64, the valid pixels back-projected to the world frame, row-major pixel order."""
        return self.camera.backproject(self.depth, self.world_from_camera)

    def point_object_ids(self) -> np.ndarray:
        """(N,) int32, object id of each of :meth:`points`, same order."""
        return self.object_id[self.depth > 0]


@dataclass(frozen=True)
class DepthCamera:
    """Pinhole depth camera (PCN's partial-view renderer: 160 x 120 pixels, focal length 100 px).

    Intrinsics: ``fx = fy = focal``, principal point ``(width / 2, height / 2)``; pixel ``(u, v)`` (column,
    row) has its centre at ``(u + 0.5, v + 0.5)`` and looks along ``((u + 0.5 - cx) / f, (v + 0.5 - cy) / f, 1)``
    in the camera frame. The ray casting gives exact self-occlusion and occlusion by other objects.

    Args:
        width: image width, pixels.
        height: image height, pixels.
        focal: focal length, pixels (see :meth:`from_fov`).
        max_depth: z-depths beyond this read as no return (0), scene units.
        min_depth: z-depths below this read as no return (0).
    """

    width: int = 160
    height: int = 120
    focal: float = 100.0
    max_depth: float = 100.0
    min_depth: float = 0.0

    def __post_init__(self):
        if int(self.width) < 1 or int(self.height) < 1:
            raise ValueError(f"image size must be positive, got {self.width} x {self.height}")
        if not (self.focal > 0 and math.isfinite(self.focal)):
            raise ValueError(f"focal must be positive, got {self.focal}")
        if not (0.0 <= self.min_depth < self.max_depth):
            raise ValueError(f"need 0 <= min_depth < max_depth, got {self.min_depth}, {self.max_depth}")

    @classmethod
    def from_fov(cls, fov_deg: float, width: int = 160, height: int = 120, **kwargs) -> "DepthCamera":
        """Camera with the given horizontal field of view in degrees (focal = (width / 2) / tan(fov / 2))."""
        if not (0 < fov_deg < 180):
            raise ValueError(f"fov_deg must lie in (0, 180), got {fov_deg}")
        return cls(width=width, height=height, focal=(width / 2) / math.tan(math.radians(fov_deg) / 2), **kwargs)

    @property
    def fov_deg(self) -> float:
        """Horizontal field of view, degrees."""
        return math.degrees(2 * math.atan((self.width / 2) / self.focal))

    @property
    def intrinsics(self) -> np.ndarray:
        """(3, 3) float64 K."""
        return np.array([[self.focal, 0, self.width / 2], [0, self.focal, self.height / 2], [0, 0, 1.0]])

    @cached_property
    def _pixel_dirs(self) -> np.ndarray:
        """(H, W, 3) float64 camera-frame directions with unit z component (t along them = z-depth)."""
        u = (np.arange(self.width) + 0.5 - self.width / 2) / self.focal
        v = (np.arange(self.height) + 0.5 - self.height / 2) / self.focal
        uu, vv = np.meshgrid(u, v)
        d = np.stack([uu, vv, np.ones_like(uu)], axis=-1)
        d.flags.writeable = False
        return d

    def rays(self, world_from_camera: np.ndarray) -> np.ndarray:
        """(H, W, 6) float32 world-frame rays; t along each ray is the z-depth."""
        T = np.asarray(world_from_camera, dtype=np.float64)
        rays = np.empty((self.height, self.width, 6), dtype=np.float32)
        rays[..., :3] = T[:3, 3]
        rays[..., 3:] = self._pixel_dirs @ T[:3, :3].T
        return rays

    def capture(
        self, scene: Scene, eye: Sequence[float], target: Sequence[float], up: Sequence[float] = (0.0, 0.0, 1.0)
    ) -> DepthImage:
        """Render depth and object ids from ``eye`` looking at ``target`` (see :func:`look_at`)."""
        T = look_at(eye, target, up)
        hits = scene.cast_rays(self.rays(T))
        ok = hits.hit & (hits.t >= self.min_depth) & (hits.t <= self.max_depth)
        depth = np.where(ok, hits.t, 0.0).astype(np.float32)
        oid = np.where(ok, hits.object_id, -1).astype(np.int32)
        return DepthImage(depth=depth, object_id=oid, world_from_camera=T, camera=self)

    def render(
        self, scene: Scene, eye: Sequence[float], target: Sequence[float], up: Sequence[float] = (0.0, 0.0, 1.0)
    ) -> np.ndarray:
        """(H, W) float32 z-depth image from ``eye`` looking at ``target``; 0 where there is no return."""
        return self.capture(scene, eye, target, up).depth

    def backproject(self, depth: np.ndarray, world_from_camera: np.ndarray) -> np.ndarray:
        """Back-project a depth image to a point cloud.

        Args:
            depth: (H, W) z-depth, 0 (or non-finite) where there is no return.
            world_from_camera: (4, 4), e.g. ``look_at(eye, target, up)``.

        Returns:
            (N, 3) float64 world-frame points of the valid pixels, row-major pixel order.
        """
        depth = np.asarray(depth)
        if depth.shape != (self.height, self.width):
            raise ValueError(f"depth must be ({self.height}, {self.width}), got {depth.shape}")
        T = np.asarray(world_from_camera, dtype=np.float64)
        ok = np.isfinite(depth) & (depth > 0)
        p_cam = self._pixel_dirs[ok] * depth[ok, None].astype(np.float64)
        return p_cam @ T[:3, :3].T + T[:3, 3]
