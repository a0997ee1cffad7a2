"""The triangle mesh of one vehicle (:class:`VehicleMesh`) and its per-triangle part labels.

Procedural vehicles (:func:`kitti_io.sim.vehicles.make_vehicle`) and loaded ShapeNet models
(:mod:`kitti_io.sim.shapenet`) are both a :class:`VehicleMesh`, in the vehicle body frame: x forward,
y left, z up, metres, origin at the bottom centre of the tight box without mirrors, on the ground.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..boxes import Box, yaw_matrix
from .vehicle_params import VehicleParams

__all__ = ["PART_BODY", "PART_WINDOW", "PART_WHEEL", "PART_BUMPER", "PART_MIRROR", "PART_LIGHT", "PART_NAMES",
           "VehicleMesh"]

#: Per-triangle part labels (``VehicleMesh.parts``).
PART_BODY, PART_WINDOW, PART_WHEEL, PART_BUMPER, PART_MIRROR, PART_LIGHT = 0, 1, 2, 3, 4, 5
#: Names of the part labels, indexed by label.
PART_NAMES: tuple[str, ...] = ("body", "window", "wheel", "bumper", "mirror", "light")


@dataclass(eq=False)
class VehicleMesh:
    """A closed triangle mesh of one vehicle, in the vehicle body frame.

    Attributes:
        vertices: (V, 3) float64, vehicle body frame (x forward, y left, z up, metres; origin at the bottom
            centre of the tight box without mirrors, z = 0 the ground the wheels stand on).
        triangles: (F, 3) int32 vertex indices, counter-clockwise seen from outside (outward normals).
        parts: (F,) int8 part label of each triangle (:data:`PART_NAMES`).
        body_type: one of :data:`BODY_TYPES` (or e.g. ``"shapenet"`` for loaded models).
        seed: the seed it was made from (-1 for loaded models).
        params: the :class:`VehicleParams` it was built from (None for loaded models).
        source: where a loaded model came from ('' for procedural ones).
    """

    vertices: np.ndarray
    triangles: np.ndarray
    parts: np.ndarray
    body_type: str
    seed: int
    params: VehicleParams | None = None
    source: str = ""

    def _extent(self, include_mirrors: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(3,) min and max corner of the vertices (of triangles that are not mirrors, by default).

        Computed once per set of arrays (the arrays are treated as read-only; assigning new arrays to
        the attributes is noticed, changing them in place is not).
        """
        ids = (id(self.vertices), id(self.triangles), id(self.parts))
        cache = self.__dict__.setdefault("_extent_cache", {})
        if cache.get("ids") != ids:
            cache.clear()
            cache["ids"] = ids
        key = bool(include_mirrors)
        if key not in cache:
            mirror = self.parts == PART_MIRROR
            if include_mirrors or not np.any(mirror):
                v = self.vertices
            else:
                used = np.zeros(len(self.vertices), dtype=bool)
                used[self.triangles[~mirror].ravel()] = True
                v = self.vertices[used]
            cache[key] = (v.min(axis=0), v.max(axis=0))
        return cache[key]

    @property
    def length(self) -> float:
        """Extent along x, metres."""
        lo, hi = self._extent()
        return float(hi[0] - lo[0])

    @property
    def width(self) -> float:
        """Extent along y without the side mirrors, metres."""
        lo, hi = self._extent()
        return float(hi[1] - lo[1])

    @property
    def height(self) -> float:
        """Extent along z (ground to roof), metres."""
        lo, hi = self._extent()
        return float(hi[2] - lo[2])

    def box(self, x: float = 0.0, y: float = 0.0, z: float = 0.0, yaw: float = 0.0,
            include_mirrors: bool = False) -> Box:
        """The tight box of the vehicle placed with its frame origin at (x, y, z) and heading ``yaw``.

        Args:
            x, y, z: where the vehicle frame's origin (the bottom centre) goes, in the target frame.
            yaw: rotation about +z, radians.
            include_mirrors: box around everything instead of the body without mirrors.

        Returns:
            A :class:`kitti_io.boxes.Box` (bottom centre, l, w, h, yaw) in the target frame.
        """
        lo, hi = self._extent(include_mirrors)
        c = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
        b = yaw_matrix(yaw) @ c + np.array([x, y, z], dtype=np.float64)
        size = hi - lo
        return Box(float(b[0]), float(b[1]), float(b[2]), float(size[0]), float(size[1]), float(size[2]), float(yaw))

    def placed_vertices(self, x: float = 0.0, y: float = 0.0, z: float = 0.0, yaw: float = 0.0) -> np.ndarray:
        """(V, 3) float64: the vertices rotated by ``yaw`` about z and moved to (x, y, z)."""
        return self.vertices @ yaw_matrix(yaw).T + np.array([x, y, z], dtype=np.float64)

    def part_area(self) -> dict[str, float]:
        """Surface area per part name, square metres."""
        a, b, c = (self.vertices[self.triangles[:, k]] for k in range(3))
        area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
        return {n: float(area[self.parts == i].sum()) for i, n in enumerate(PART_NAMES)}

    def to_open3d(self):
        """An ``open3d.geometry.TriangleMesh`` (vertex normals computed, vertex colours by part)."""
        import open3d as o3d

        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.ascontiguousarray(self.vertices)),
                                      o3d.utility.Vector3iVector(np.ascontiguousarray(self.triangles, dtype=np.int32)))
        palette = np.array([[0.55, 0.58, 0.62], [0.15, 0.25, 0.35], [0.08, 0.08, 0.08], [0.35, 0.35, 0.37],
                            [0.45, 0.48, 0.52], [0.95, 0.85, 0.55]])
        col = np.tile(palette[0], (len(self.vertices), 1))
        for lab in (PART_BUMPER, PART_MIRROR, PART_LIGHT, PART_WINDOW, PART_WHEEL):
            col[self.triangles[self.parts == lab].ravel()] = palette[lab]
        m.vertex_colors = o3d.utility.Vector3dVector(col)
        m.compute_vertex_normals()
        return m

