"""Simulated range sensors: a Velodyne HDL-64E as mounted on the KITTI car, and a pinhole depth camera.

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

Modules: this one re-exports every name of ``__all__`` (the public import path); the code lives in
:mod:`kitti_io.sim.scene` (:class:`Scene`, :class:`RayHits`, :func:`box_mesh`, :func:`ground_plane_mesh`),
:mod:`kitti_io.sim.hdl64e` (:class:`HDL64E`, :class:`LidarScan`, :func:`sensor_pose`,
:func:`azimuth_window`, the beam layout) and :mod:`kitti_io.sim.depth_camera` (:class:`DepthCamera`,
:class:`DepthImage`, :class:`View`, :func:`look_at`, :func:`random_views`).
"""
from __future__ import annotations

from .depth_camera import DepthCamera, DepthImage, View, look_at, random_views
from .hdl64e import HDL64E, HDL64E_ELEVATIONS_DEG, KITTI_VELODYNE_HEIGHT, LidarScan, azimuth_window, sensor_pose
from .scene import RayHits, Scene, box_mesh, ground_plane_mesh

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
