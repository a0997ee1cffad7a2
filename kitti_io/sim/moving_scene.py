"""A ray-casting scene whose objects move: static meshes plus rigid movers, every ray at its own time.

A :class:`MovingScene` holds one static :class:`~kitti_io.sim.scene.Scene` (world frame) and any number
of *movers*: a mover is a ``Scene`` in its own local frame (built once, reusable across frames and
scenes) with a pose function ``pose(times (K,) float64 s) -> (K, 4, 4) world_from_local``.
:meth:`MovingScene.cast_rays_at` casts a batch of world rays, each at its own time, exactly: a ray is
mapped into each mover's local frame at its time (a rigid map, so hit distances are unchanged), cast
there, and the nearest hit over the static scene and all movers wins. This is what a rolling-shutter
LiDAR sweep needs (:meth:`kitti_io.sim.hdl64e.HDL64E.scan_timed`): its columns fire one after another
over 0.1 s while the cars and the ego move.

Speed: a car covers a small azimuth window of a sweep, so a mover is only cast with the rays that could
reach it. Its local bounding box, placed at :data:`SWEEP_SAMPLES` times over the rays' time span and
padded by :data:`CULL_MARGIN`, gives a world x-y disc and a z range holding it throughout. The rays are
sorted once into :data:`AZIMUTH_BINS` bins of direction azimuth; the bins that could reach the disc from
anywhere in the rays' origin spread are a slice, and on those rays an exact, conservative test keeps the
ones whose x-y half-line crosses the disc before the ray's best hit so far (the static scene's, or a
nearer mover's: movers are taken nearest first) at a height within the z range. The static scene and
the movers' local scenes keep their ray-casting structures, so a drive builds them once, not per frame.
Pose functions are assumed smooth over the rays' time span (vehicles over a 0.1 s sweep move metres and
turn degrees; between the samples they stray far less than the margin).

Mesh ids (:attr:`RayHits.mesh_id`): the static scene's meshes keep theirs, 0..S-1; mover k's mesh j
(in its local scene's order) is ``S + (meshes of movers 0..k-1) + j``, so ids run in the order of
:meth:`MovingScene.snapshot`'s scene (:meth:`MovingScene.mesh_offsets` gives each mover's first id).
They are numbered at cast time, so meshes added to the static scene later shift the movers' ids.

Adapters for simulated drives: :func:`planar_pose` (a vehicle's ``(x, y, yaw)`` of its bottom centre at
time t as a pose function) and :func:`pose_series` (a ``t -> (4, 4)`` function such as
``Street.ego_pose`` as a pose function).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..boxes import yaw_matrix
from .scene import RayHits, Scene

__all__ = ["MovingScene", "Mover", "PoseFn", "planar_pose", "pose_series", "CULL_MARGIN", "SWEEP_SAMPLES",
           "AZIMUTH_BINS"]

#: ``pose(times (K,) float64) -> (K, 4, 4) float64 world_from_local`` rigid transforms.
PoseFn = Callable[[np.ndarray], np.ndarray]

#: Metres added to a mover's swept bounding radius before culling rays against it.
CULL_MARGIN = 0.1
#: Times over the rays' time span at which a mover's bounding box is placed to bound its motion.
SWEEP_SAMPLES = 5
#: Azimuth bins of the ray sort used for culling (a window is a run of whole bins).
AZIMUTH_BINS = 2048


def _eval_poses(pose: PoseFn, times: np.ndarray) -> np.ndarray:
    """(K, 4, 4) float64 of ``pose`` at (K,) times, checked to be finite rigid transforms."""
    from .hdl64e import check_poses  # the one check of pose functions (the sensor's and the movers')

    return check_poses(pose(np.asarray(times, dtype=np.float64)), len(times))


@dataclass
class Mover:
    """A rigid moving object: its meshes in its local frame and its pose over time.

    Attributes:
        scene: the meshes, local frame (object ids, keep_prob and reflectivity as in ``Scene.add_mesh``).
        pose: :data:`PoseFn`, ``world_from_local`` at given times.
    """

    scene: Scene
    pose: PoseFn
    _corners: np.ndarray | None = field(default=None, repr=False)
    _n_meshes: int = field(default=-1, repr=False)

    def corners(self) -> np.ndarray:
        """(8, 3) float64 corners of the local axis-aligned bounding box ((0, 3) for an empty scene)."""
        if self._n_meshes != len(self.scene):  # meshes were added since the last call
            verts = [self.scene.mesh(i)[0] for i in range(len(self.scene))]
            verts = [v for v in verts if len(v)]
            if not verts:
                self._corners = np.zeros((0, 3))
            else:
                allv = np.concatenate(verts)
                lo, hi = allv.min(axis=0), allv.max(axis=0)
                sel = (np.arange(8)[:, None] >> np.arange(3)) & 1
                self._corners = np.where(sel == 1, hi, lo)
            self._n_meshes = len(self.scene)
        return self._corners


class _RayFan:
    """World rays prepared for culling: their origins' spread, and their components as contiguous
    float64 columns sorted into :data:`AZIMUTH_BINS` bins of direction azimuth, so that the rays of an
    azimuth window are a slice."""

    def __init__(self, rays: np.ndarray):
        d_len2_xy = rays[:, 3].astype(np.float64) ** 2 + rays[:, 4].astype(np.float64) ** 2
        flat = d_len2_xy > 0
        self.vertical = np.flatnonzero(~flat)  # no azimuth: tested on their own
        phi = np.arctan2(rays[:, 4], rays[:, 3])  # float32 is enough for binning
        b = np.floor((phi.astype(np.float64) + math.pi) * (AZIMUTH_BINS / (2 * math.pi))).astype(np.int64)
        b = np.clip(b, 0, AZIMUTH_BINS - 1)
        b[~flat] = AZIMUTH_BINS  # after every bin
        self.order = np.argsort(b.astype(np.int16), kind="stable")  # a radix sort
        self.bin_start = np.searchsorted(b[self.order], np.arange(AZIMUTH_BINS + 2))
        srt = rays[self.order]
        self.cols = [np.ascontiguousarray(srt[:, j], dtype=np.float64) for j in range(6)]
        self.d_len2_xy = d_len2_xy[self.order]
        ox, oy = self.cols[0], self.cols[1]
        self.o_centre = np.array([(ox.min() + ox.max()) / 2, (oy.min() + oy.max()) / 2])
        self.o_spread = float(np.sqrt(((ox - self.o_centre[0]) ** 2 + (oy - self.o_centre[1]) ** 2).max()))
        self.reach_scale = float(np.sqrt((self.d_len2_xy + self.cols[5] ** 2).max()))

    def _slices(self, centre: float, half: float) -> list[slice]:
        """Slices of the sorted rays holding every ray whose azimuth lies within ``half`` (< pi) of
        ``centre`` (radians), possibly across +-pi, and the vertical rays."""
        scale = AZIMUTH_BINS / (2 * math.pi)
        lo = math.floor((centre - half + math.pi) * scale)
        hi = math.floor((centre + half + math.pi) * scale)
        start = self.bin_start
        vertical = slice(int(start[AZIMUTH_BINS]), int(start[AZIMUTH_BINS + 1]))
        if lo < 0:
            parts = [slice(0, int(start[hi + 1])), slice(int(start[lo + AZIMUTH_BINS]), int(start[AZIMUTH_BINS]))]
        elif hi >= AZIMUTH_BINS:
            parts = [slice(int(start[lo]), int(start[AZIMUTH_BINS])), slice(0, int(start[hi - AZIMUTH_BINS + 1]))]
        else:
            parts = [slice(int(start[lo]), int(start[hi + 1]))]
        return parts + [vertical]

    def candidates(self, bound: "_Bound", t_best: np.ndarray, max_t: float) -> np.ndarray:
        """Indices of the rays that could meet the mover bounded by ``bound`` before their best hit so
        far (``min(t_best, max_t)``, in units of the direction length), and maybe a few more: the ray's
        x-y half-line crosses the bound's disc, and its height over that stretch meets the z range."""
        off = bound.centre - self.o_centre
        dist = float(np.hypot(*off))
        r_pad = bound.radius + self.o_spread  # any origin lies within o_spread of o_centre
        if dist - r_pad > max_t * self.reach_scale:
            return np.zeros(0, dtype=np.int64)
        if dist <= r_pad:
            parts = [slice(0, len(self.order))]
        else:
            parts = self._slices(math.atan2(off[1], off[0]), math.asin(r_pad / dist))
        found = [self._test(sl, bound, t_best, max_t) for sl in parts if sl.stop > sl.start]
        return np.concatenate(found) if found else np.zeros(0, dtype=np.int64)

    def _test(self, sl: slice, bound: "_Bound", t_best: np.ndarray, max_t: float) -> np.ndarray:
        """The exact (conservative) ray-bound test on the sorted rays ``sl``; returns ray indices."""
        ox, oy, oz, dx, dy, dz = (c[sl] for c in self.cols)
        a = self.d_len2_xy[sl]
        rx, ry = bound.centre[0] - ox, bound.centre[1] - oy
        s = rx * dx + ry * dy
        cross = rx * dy - ry * dx
        disc = bound.radius ** 2 * a - cross * cross  # >= 0: the x-y line meets the disc
        flat = a > 0
        idx = self.order[sl]
        with np.errstate(divide="ignore", invalid="ignore"):
            sq = np.sqrt(np.maximum(disc, 0.0))
            lo = np.maximum((s - sq) / a, 0.0)
            hi = np.minimum((s + sq) / a, np.minimum(t_best[idx], max_t))
            z0, z1 = oz + lo * dz, oz + hi * dz
        keep = flat & (disc >= 0) & (lo <= hi) & (np.maximum(z0, z1) >= bound.z_lo) & (np.minimum(z0, z1) <= bound.z_hi)
        # Vertical rays (no x-y direction): kept when their origin lies over the disc.
        keep |= ~flat & (rx * rx + ry * ry <= bound.radius ** 2)
        return idx[keep]


@dataclass(frozen=True)
class _Bound:
    """Where a mover can be over a time span: a world x-y disc and a z range, padded by CULL_MARGIN."""

    centre: np.ndarray  # (2,)
    radius: float
    z_lo: float
    z_hi: float


class MovingScene:
    """Static meshes (world frame) plus rigid movers (local frames with pose functions).

    Args:
        static: the static meshes, world frame (``None``: none). Kept by reference, not copied.
    """

    def __init__(self, static: Scene | None = None):
        self._static = Scene() if static is None else static
        self._movers: list[Mover] = []

    @property
    def static(self) -> Scene:
        return self._static

    @property
    def movers(self) -> tuple[Mover, ...]:
        return tuple(self._movers)

    def __len__(self) -> int:
        """Number of meshes, static and movers'."""
        return len(self._static) + sum(len(m.scene) for m in self._movers)

    def add_mover(self, scene: Scene, pose: PoseFn) -> int:
        """Add a rigid mover.

        Args:
            scene: its meshes in its local frame (not copied; it may be shared by other moving scenes,
                e.g. one per frame of a drive, and its ray-casting structure is built once).
            pose: ``pose(times (K,) float64) -> (K, 4, 4) world_from_local`` (see :func:`planar_pose`).

        Returns:
            The mover's index.
        """
        if not isinstance(scene, Scene) or not callable(pose):
            raise TypeError("add_mover takes a Scene (local frame) and a pose function")
        self._movers.append(Mover(scene, pose))
        return len(self._movers) - 1

    def mesh_offsets(self) -> np.ndarray:
        """(n_movers,) int64, the mesh id of each mover's first mesh (see the module docstring)."""
        sizes = np.array([len(m.scene) for m in self._movers], dtype=np.int64)
        return len(self._static) + np.cumsum(sizes) - sizes

    def snapshot(self, t: float) -> Scene:
        """A static :class:`Scene` of everything as placed at time ``t``, world frame, with the same mesh
        ids, object ids and per-triangle attributes (what :meth:`HDL64E.scan` without skew sees)."""
        out = Scene(nthreads=self._static.nthreads)
        out.add_scene(self._static)
        for m in self._movers:
            out.add_scene(m.scene, _eval_poses(m.pose, np.array([float(t)]))[0])
        return out

    def cast_rays_at(self, rays: np.ndarray, times: np.ndarray, max_t: float = math.inf) -> RayHits:
        """First hit of every ray, each ray cast at its own time.

        Args:
            rays: (N, 6) float32, world frame: origin then direction (need not be unit length; ``t`` is in
                units of its length), as :meth:`Scene.cast_rays`.
            times: (N,) float64, seconds, the time of each ray on the movers' pose clock.
            max_t: hits farther than this are reported as misses (lets far movers be skipped).

        Returns:
            :class:`RayHits` of batch shape (N,), normals in the world frame, mesh ids as in the module
            docstring: equal (to float32 rounding of the rays mapped into the movers' frames) to
            ``snapshot(tau).cast_rays`` of each ray at its own time ``tau``, less the hits beyond ``max_t``.
            A tie in ``t`` between two surfaces keeps the static scene's hit.
        """
        rays = np.ascontiguousarray(rays, dtype=np.float32)
        times = np.asarray(times, dtype=np.float64)
        if rays.ndim != 2 or rays.shape[1] != 6:
            raise ValueError(f"rays must be (N, 6), got shape {rays.shape}")
        if times.shape != (len(rays),) or not np.all(np.isfinite(times)):
            raise ValueError(f"times must be finite and of shape ({len(rays)},), got shape {times.shape}")
        base = self._static.cast_rays(rays)
        out = {f: np.array(getattr(base, f)) for f in RayHits.__dataclass_fields__}
        _clear(out, np.flatnonzero(out["hit"] & (out["t"] > max_t)))
        if not self._movers or not len(rays):
            return RayHits(**out)
        fan = _RayFan(rays)
        clock = _Clock(times)
        bounds = [_swept_bound(m, clock.t_lo, clock.t_hi) for m in self._movers]
        # Nearest movers first: their hits shorten the rays that farther movers are culled against.
        # The result does not depend on the order (ties in t, measure zero, keep the earlier hit).
        dist = [math.inf if b is None else float(np.hypot(*(b.centre - fan.o_centre))) for b in bounds]
        offsets = self.mesh_offsets()
        for k in sorted(range(len(self._movers)), key=lambda i: (dist[i], i)):
            if bounds[k] is None:
                continue
            cand = fan.candidates(bounds[k], out["t"], max_t)
            if len(cand):
                _cast_mover(self._movers[k], int(offsets[k]), rays, clock, cand, max_t, out)
        return RayHits(**out)


def _clear(out: dict, idx: np.ndarray) -> None:
    """Turn the rays ``idx`` of ``out`` (RayHits fields) into misses."""
    out["hit"][idx] = False
    out["t"][idx] = np.inf
    for f in ("mesh_id", "object_id", "primitive_id"):
        out[f][idx] = -1
    out["normal"][idx] = 0.0
    out["keep_prob"][idx] = 0.0
    out["reflectivity"][idx] = 0.0


class _Clock:
    """The rays' distinct times, so that a pose function is evaluated once per distinct time."""

    def __init__(self, times: np.ndarray):
        self.unique, inv = np.unique(times, return_inverse=True)
        self.inverse = inv.reshape(-1)
        self.t_lo, self.t_hi = float(self.unique[0]), float(self.unique[-1])

    def poses(self, pose: PoseFn, rays: np.ndarray) -> np.ndarray:
        """(len(rays), 12) float64: ``pose`` at the times of the rays ``rays`` (indices), each row the
        rotation (row-major) then the translation."""
        used = np.zeros(len(self.unique), dtype=bool)
        used[self.inverse[rays]] = True
        slot = np.cumsum(used) - 1
        T = _eval_poses(pose, self.unique[used])
        table = np.concatenate([T[:, :3, :3].reshape(-1, 9), T[:, :3, 3]], axis=1)
        return table[slot[self.inverse[rays]]]


def _swept_bound(mover: Mover, t_lo: float, t_hi: float) -> _Bound | None:
    """Where ``mover`` can be over [t_lo, t_hi] (its box placed at SWEEP_SAMPLES times); None if empty."""
    corners = mover.corners()
    if not len(corners):
        return None
    ts = np.linspace(t_lo, t_hi, SWEEP_SAMPLES) if t_hi > t_lo else np.array([t_lo])
    T = _eval_poses(mover.pose, ts)
    world = (np.einsum("sij,kj->ski", T[:, :3, :3], corners) + T[:, None, :3, 3]).reshape(-1, 3)
    centre = (world[:, :2].min(axis=0) + world[:, :2].max(axis=0)) / 2
    radius = float(np.hypot(*(world[:, :2] - centre).T).max()) + CULL_MARGIN
    return _Bound(centre, radius, float(world[:, 2].min()) - CULL_MARGIN, float(world[:, 2].max()) + CULL_MARGIN)


def _rotate_back(g: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> list[np.ndarray]:
    """``R.T @ (x, y, z)`` per row for rows ``g`` (n, >= 9) holding R row-major; three (n,) arrays."""
    return [g[:, j] * x + g[:, 3 + j] * y + g[:, 6 + j] * z for j in range(3)]


def _cast_mover(mover: Mover, offset: int, rays: np.ndarray, clock: _Clock, cand: np.ndarray,
                max_t: float, out: dict) -> None:
    """Cast the rays ``cand`` in the mover's local frame at their times; keep hits nearer than ``out``'s."""
    g = clock.poses(mover.pose, cand)
    r = rays[cand].astype(np.float64)
    local = np.empty((len(cand), 6), dtype=np.float32)
    o = _rotate_back(g, r[:, 0] - g[:, 9], r[:, 1] - g[:, 10], r[:, 2] - g[:, 11])
    d = _rotate_back(g, r[:, 3], r[:, 4], r[:, 5])
    for j in range(3):
        local[:, j], local[:, 3 + j] = o[j], d[j]
    h = mover.scene.cast_rays(local)
    better = np.flatnonzero(h.hit & (h.t < out["t"][cand]) & (h.t <= max_t))
    sel = cand[better]
    out["hit"][sel] = True
    out["t"][sel] = h.t[better]
    out["mesh_id"][sel] = h.mesh_id[better] + offset
    out["object_id"][sel] = h.object_id[better]
    out["primitive_id"][sel] = h.primitive_id[better]
    R = g[better, :9].reshape(-1, 3, 3)
    out["normal"][sel] = np.einsum("nij,nj->ni", R, h.normal[better].astype(np.float64))
    out["keep_prob"][sel] = h.keep_prob[better]
    out["reflectivity"][sel] = h.reflectivity[better]


def planar_pose(xy_yaw: Callable, z: float = 0.0, vectorized: bool = False) -> PoseFn:
    """Pose function of an upright mover from its planar motion.

    Args:
        xy_yaw: ``t -> (x, y, yaw)`` of the mover's local origin in the world (for a vehicle mesh of
            :mod:`kitti_io.sim.vehicles`: its bottom centre, e.g. ``VehiclePlan.pose``).
        z: height of the local origin in the world (0: on the road of a street's world frame).
        vectorized: False: ``xy_yaw`` takes a float and is called once per time; True: it takes a (K,)
            array and returns three arrays broadcastable to (K,) (one call per query, much faster).

    Returns:
        :data:`PoseFn`; the rotation is ``yaw_matrix(yaw)`` and the translation ``(x, y, z)``, so that
        placing a mesh with it (``Scene.add_scene``) equals ``vertices @ yaw_matrix(yaw).T + (x, y, z)``
        bit for bit (non-vectorized; the vectorized cos / sin may differ in the last bit).
    """
    def pose(times: np.ndarray) -> np.ndarray:
        ts = np.asarray(times, dtype=np.float64).reshape(-1)
        out = np.zeros((len(ts), 4, 4))
        out[:, 2, 2] = out[:, 3, 3] = 1.0
        out[:, 2, 3] = z
        if vectorized:
            x, y, yaw = (np.broadcast_to(np.asarray(a, dtype=np.float64), ts.shape) for a in xy_yaw(ts))
            c, s = np.cos(yaw), np.sin(yaw)
            out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = c, -s, s, c
            out[:, 0, 3], out[:, 1, 3] = x, y
            return out
        for i, ti in enumerate(ts):
            x, y, yaw = xy_yaw(float(ti))
            out[i, :3, :3] = yaw_matrix(float(yaw))
            out[i, :3, 3] = (float(x), float(y), z)
        return out

    return pose


def pose_series(pose_at: Callable, vectorized: bool = False) -> PoseFn:
    """A ``world_from_local`` function of time (e.g. ``Street.ego_pose``) as a :data:`PoseFn`, e.g. for
    :meth:`HDL64E.scan_timed`'s ``sensor_pose_at``.

    Args:
        pose_at: False ``vectorized``: ``t (float) -> (4, 4)``, called once per distinct time (a full
            sweep has n_columns of them: ~2083 calls); True: ``(K,) times -> (K, 4, 4)``, called once.
    """
    def pose(times: np.ndarray) -> np.ndarray:
        ts = np.asarray(times, dtype=np.float64).reshape(-1)
        if vectorized:
            return np.asarray(pose_at(ts), dtype=np.float64)
        ut, inv = np.unique(ts, return_inverse=True)
        if not len(ut):
            return np.zeros((0, 4, 4))
        T = np.stack([np.asarray(pose_at(float(ti)), dtype=np.float64) for ti in ut])
        return T[inv.reshape(-1)]

    return pose
