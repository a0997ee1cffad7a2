"""A pinhole depth camera (PCN's partial-view renderer) and random viewpoints around an object.

Camera frame: OpenCV convention, x right, y down, z along the optical axis. Depth images hold z-depth
(distance along the optical axis), not ray length. Rays are cast into a :class:`~kitti_io.sim.scene.Scene`,
so self-occlusion and occlusion by other objects are exact.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple, Sequence

import numpy as np

from .scene import Scene, as_generator

__all__ = ["DepthCamera", "DepthImage", "View", "look_at", "random_views"]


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
    gen = as_generator(rng)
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
