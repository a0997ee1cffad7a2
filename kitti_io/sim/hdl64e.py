"""The Velodyne HDL-64E as mounted on the KITTI car: beam layout, sensor poses, one sweep into a
:class:`~kitti_io.sim.scene.Scene`.

Sensor (velodyne) frame: x forward, y left, z up, origin at the optical centre of the HDL-64E (KITTI
convention, docs/design.md). On the KITTI car the sensor sits :data:`KITTI_VELODYNE_HEIGHT` = 1.73 m
above the road, so flat ground lies at z = -1.73 in the velodyne frame. A scan is taken at a pose
``world_from_sensor`` (4x4), which :func:`sensor_pose` builds from a position and a yaw; with the
identity pose the scene is simply given in the velodyne frame.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Callable, Sequence

import numpy as np

from ..boxes import Box, yaw_matrix
from .scene import RayHits, Scene, as_generator

if TYPE_CHECKING:
    from .moving_scene import MovingScene

__all__ = ["KITTI_VELODYNE_HEIGHT", "HDL64E_ELEVATIONS_DEG", "HDL64E", "LidarScan", "sensor_pose", "azimuth_window",
           "check_poses"]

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
    T = np.eye(4)
    T[:3, :3] = yaw_matrix(yaw)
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


def check_poses(poses, n: int) -> np.ndarray:
    """(n, 4, 4) float64 rigid transforms, checked like :func:`_check_pose`."""
    T = np.asarray(poses, dtype=np.float64)
    if T.shape != (n, 4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"a pose function must return finite (K, 4, 4) transforms for K = {n} times, "
                         f"got shape {T.shape}")
    R = T[:, :3, :3]
    if not np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-6) or np.any(np.linalg.det(R) < 0):
        raise ValueError("pose rotations must be proper rotation matrices")
    return T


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
        pose: (4, 4) float64, the ``world_from_sensor`` transform the sweep was taken at (for a
            :meth:`HDL64E.scan_timed` sweep: the pose at the frame time ``t``, mid-sweep).
        n_rings: number of beams of the sensor (64).
        n_columns: firing columns per revolution.
        times: (N,) float64 firing time of each return, seconds on the clock of
            :meth:`HDL64E.scan_timed`'s ``t``; each point is in the sensor frame at its own time. ``None``
            for :meth:`HDL64E.scan`, which has no clock (every ray at one instant).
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
    times: np.ndarray | None = None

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

    def to_world(self, sensor_pose_at: Callable[[np.ndarray], np.ndarray] | None = None) -> np.ndarray:
        """(N, 3) float64, the returns in the world frame of the scene.

        Args:
            sensor_pose_at: ``None``: every point is mapped with :attr:`pose` (exact for :meth:`HDL64E.scan`;
                for a skewed sweep this is what using KITTI raw with the frame's pose does). A function
                ``(K,) times -> (K, 4, 4) world_from_sensor`` (the one given to :meth:`HDL64E.scan_timed`):
                each point is mapped with the pose at its own firing time (de-skewing; needs :attr:`times`).
        """
        xyz = self.points[:, :3].astype(np.float64)
        if sensor_pose_at is None:
            return xyz @ self.pose[:3, :3].T + self.pose[:3, 3]
        if self.times is None:
            raise ValueError("this scan has no firing times; map it with its pose (sensor_pose_at=None)")
        ut, inv = np.unique(self.times, return_inverse=True)
        T = check_poses(sensor_pose_at(ut), len(ut))[inv.reshape(-1)]
        return np.einsum("nij,nj->ni", T[:, :3, :3], xyz) + T[:, :3, 3]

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
            times=None if self.times is None else self.times[mask],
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

    Timing (rolling shutter): :meth:`scan` casts every ray at one instant. :meth:`scan_timed` fires
    column ``c`` at its own time (:meth:`firing_times`) from the sensor pose at that time into a
    :class:`~kitti_io.sim.moving_scene.MovingScene` whose movers are placed at that time, and reports each
    point in the sensor frame at its firing time, as KITTI raw scans (not motion-compensated) are: a
    sweep takes 0.1 s at 10 Hz, so moving cars appear stretched or compressed along their motion and
    static geometry shows a seam behind the ego. Not modelled: per-laser azimuth and origin offsets and
    per-laser firing delays within a column of the real unit (all 64 beams of a column fire at once
    here), multiple returns, beam divergence, and range-dependent intensity falloff.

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
    """  # noqa: E501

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
        """(n_columns,) float64, firing time of each column after the sweep start, seconds: column c fires
        at the middle of its sector, (c + 0.5) / (n_columns * rate_hz)."""
        return (np.arange(self.n_columns) + 0.5) / (self.n_columns * rate_hz)

    def firing_times(self, t: float, rate_hz: float = 10.0) -> np.ndarray:
        """(n_columns,) float64, absolute firing time of each column of the sweep of the frame at time ``t``.

        Convention (KITTI raw): the sweep runs from ``t - 0.5 / rate_hz`` to ``t + 0.5 / rate_hz``
        (``timestamps_start`` / ``timestamps_end``; drive.py writes t -/+ 0.05 s at 10 Hz), so column c fires
        at ``t - 0.5 / rate_hz + column_times(rate_hz)[c]``. With the default ``azimuth_start = pi`` column
        0 fires first, just past the seam behind the car; the head turns clockwise seen from above (left
        side, front, right side), faces forward (azimuth 0, where KITTI triggers the cameras and stamps
        ``timestamps.txt``) at ``t``, and the last column fires just before the seam, behind the car.
        """
        rate = float(rate_hz)
        if not (math.isfinite(rate) and rate > 0):
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        return float(t) - 0.5 / rate + self.column_times(rate)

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
        """Simulate one sweep, every ray at one instant.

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
            :class:`LidarScan`, sensor frame (``times`` None).
        """
        T = _check_pose(pose)
        gen = as_generator(rng)
        cols = self.columns_in(azimuth_range)
        if len(cols) == self.n_columns:
            d_sensor = self.directions.reshape(-1, 3)  # ring-major, no copy
        else:
            d_sensor = self.directions[:, cols].reshape(-1, 3)
        d_world = d_sensor @ T[:3, :3].T
        rays = np.empty((len(d_sensor), 6), dtype=np.float32)
        rays[:, :3] = T[:3, 3]
        rays[:, 3:] = d_world
        hits = scene.cast_rays(rays)
        return self._returns(hits, d_sensor, d_world, cols, T, gen)

    def scan_timed(
        self,
        scene: "MovingScene",
        sensor_pose_at: Callable[[np.ndarray], np.ndarray],
        t: float,
        rate_hz: float = 10.0,
        rng: np.random.Generator | int | None = None,
        skew: bool = True,
        azimuth_range: tuple[float, float] | None = None,
    ) -> LidarScan:
        """Simulate the sweep of the frame at time ``t``, each column at its own firing time (rolling shutter).

        Column c fires at ``firing_times(t, rate_hz)[c]`` (the sweep spans t -/+ 0.5 / rate_hz and faces
        forward at t; see :meth:`firing_times`) from ``sensor_pose_at`` of that time, into the scene as it
        is at that time (:meth:`MovingScene.cast_rays_at`), and each point is given in the sensor frame at
        its own firing time, as in KITTI raw scans (not motion-compensated). Range noise, dropout and the
        detection model are those of :meth:`scan` and draw from ``rng`` in the same way for the same hits.

        Args:
            scene: static meshes and rigid movers, world frame.
            sensor_pose_at: ``(K,) float64 times -> (K, 4, 4) world_from_sensor`` (e.g.
                :func:`kitti_io.sim.moving_scene.pose_series` of ``Street.ego_pose``).
            t: the frame's time, seconds (KITTI ``timestamps.txt``), on the clock of the pose functions.
            rate_hz: revolutions per second (10 for KITTI).
            rng: generator or seed, as :meth:`scan`.
            skew: False: no rolling shutter: every ray at ``t`` from the pose at ``t`` into the scene at
                ``t``, i.e. exactly ``scan(scene.snapshot(t), sensor_pose_at([t])[0], rng, azimuth_range)``
                (same points, same draws), with every firing time set to ``t``.
            azimuth_range: only fire the columns in this window (see :meth:`columns_in`).

        Returns:
            :class:`LidarScan`: ``points`` in the sensor frame at each point's firing time, ``times`` those
            times, ``pose`` the ``world_from_sensor`` at ``t``.
        """
        tc_all = self.firing_times(t, rate_hz)
        T_mid = check_poses(sensor_pose_at(np.array([float(t)])), 1)[0]
        if not skew:
            out = self.scan(scene.snapshot(float(t)), T_mid, rng, azimuth_range)
            return dataclasses.replace(out, times=np.full(len(out), float(t)))
        gen = as_generator(rng)
        cols = self.columns_in(azimuth_range)
        n_r, k = self.n_rings, len(cols)
        tc = tc_all[cols]
        P = check_poses(sensor_pose_at(tc), k)  # (k, 4, 4), one pose per column
        dirs = self.directions[:, cols]  # (n_r, k, 3)
        d_sensor = dirs.reshape(-1, 3)
        d_world = np.einsum("kij,rkj->rki", P[:, :3, :3], dirs).reshape(-1, 3)
        rays = np.empty((n_r * k, 6), dtype=np.float32)
        rays[:, :3] = np.broadcast_to(P[None, :, :3, 3], (n_r, k, 3)).reshape(-1, 3)
        rays[:, 3:] = d_world
        times = np.broadcast_to(tc, (n_r, k)).reshape(-1)
        hits = scene.cast_rays_at(rays, times, max_t=self.max_range)
        return self._returns(hits, d_sensor, d_world, cols, T_mid, gen, times)

    def _returns(
        self,
        hits: RayHits,
        d_sensor: np.ndarray,
        d_world: np.ndarray,
        cols: np.ndarray,
        pose: np.ndarray,
        gen: np.random.Generator,
        times: np.ndarray | None = None,
    ) -> LidarScan:
        """The return model on the first hits of a sweep's rays (ring-major over the columns ``cols``).

        Args:
            hits: :class:`RayHits` of the (n_rings * K,) rays.
            d_sensor: (n_rings * K, 3) unit ray directions, sensor frame at each ray's firing time.
            d_world: (n_rings * K, 3) the same directions in the world frame.
            cols: (K,) column indices.
            pose: (4, 4) ``world_from_sensor`` stored in the scan.
            gen: draws (first dropout, then range noise, each only when needed).
            times: (n_rings * K,) firing times, or None.
        """
        k = len(cols)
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
            pose=pose.copy(),
            n_rings=self.n_rings,
            n_columns=self.n_columns,
            times=None if times is None else times[idx].copy(),
        )
