"""The overlap ratio R_o = S_p / S_c as an area: the share of the completed surface that the input observes.

VPC-Net defines R_o = S_p / S_c with S_c the area of the completed surface and S_p the area of the part of
it that the input observes. :func:`visible_overlap` counts a completion point as observed when both hold:

(a) it is **visible from the sensor**, judged on the completed surface itself (:func:`solid_visibility`):
    it is front-facing (its outward normal, the smallest principal axis of its ``normal_k`` nearest
    neighbours turned away from the completion's centroid, points towards the sensor), and the ray from
    the sensor to it does not pass deeper than ``depth_factor * s`` inside the completed solid (``s`` the
    completion's median nearest-neighbour spacing; the depth is the signed distance to the tangent planes
    of the ``sd_k`` nearest completion points, sampled every ``step_factor * s`` along the ray). Both
    parts stay right at grazing incidence, where a vehicle's roof and sides are seen from tens of metres;
    the front-facing test alone is exact on convex shapes, the depth test adds concavities (a cabin hiding
    the boot, a mirror the door);
(b) it lies **inside the angular footprint of the returns** (:func:`angular_footprint`): seen from the
    sensor, its (azimuth, elevation) falls on a beam cell of the scanner (one column of
    ``ScanGrid.azimuth_step`` by one ring) that belongs to the crop's footprint: the cells hit by the
    crop's returns, closed (dilated, then eroded) with a disc of radius ``closing_factor * g`` cells and
    then dilated by ``dilation_factor * g`` cells, where ``g`` is the crop's own return spacing in cells
    (median distance from a hit cell to the nearest other hit cell, at least 1). Because the structuring
    elements scale with ``g``, a far crop with few returns spread over its silhouette gets the footprint
    of its silhouette, as a near crop with thousands does, while a crop cut by an occluder keeps the
    occluder's shadow as a hole or an edge. Cells outside the scanner's rings (its vertical field of
    view) never belong to a footprint. Occlusion by other objects is seen through (b) only.

The observed points are counted by area (:func:`area_weights`: each point weighs the mean squared
distance to its ``weight_k`` nearest neighbours), because completion networks put their points more
densely where the input was (the shipped VPC-Net on sim_00, crops 5-15 m away: median error +0.079 with
equal weights, +0.030 with area weights).

Frames and units: every array is in the velodyne (sensor) frame, metres, with the sensor at ``origin``
(the velodyne origin (0, 0, 0) for KITTI and simulated crops). Functions take arrays and return numbers or
masks; nothing here reads files.

The defaults of :class:`VisibleParams` were chosen on the simulated drive sim_00 only, part by part on the
true shapes (gt/<track_id>.npy, 1,024 FPS points, in the labelled boxes) against ray casting on the known
meshes: ``depth_factor`` where the visible share of (a) matches the per-point ray-cast self-visibility
(median bias +0.002, 93.5 % of the points classified alike), ``closing_factor`` / ``dilation_factor``
where (b), applied to the exactly visible points, matches the scene's ray-cast visibility (median error
within 0.001 in every range and points bin; +0.006 / +0.016 for partly / largely occluded crops); the
whole is validated in ``bench/overlap_truth.py`` (``results/overlap/overlap_truth.md``: median absolute
error at most 0.031 per bin on the shipped VPC-Net's completions).

Known limits: the normals are plane fits, so a sharp crease (a box's edge) seen at grazing incidence
hides part of the face beyond it (a 4.5 x 1.8 x 1.5 m box 12 m away with the sensor 0.23 m above its top
reads 0.36 instead of 0.50); outward means away from the centroid, which suits one vehicle, not a scene;
with a few returns spread at random over a large footprint (10 of 1,649 beams) the footprint reaches the
silhouette's edge only roughly (about 0.07 low, tests).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from kitti_io.errors import SettingError

__all__ = ["ScanGrid", "VisibleParams", "VisibleOverlap", "spherical", "solid_visibility", "angular_footprint",
           "area_weights", "visible_overlap"]


@dataclass(frozen=True)
class ScanGrid:
    """The beam grid of a spinning multi-beam lidar, in the sensor frame.

    Attributes:
        azimuth_step: angle between adjacent firing columns, radians (HDL-64E: 2 pi / 2083, 0.173 deg).
        elevations: the rings' elevations, radians, ascending (sorted on construction).
    """

    azimuth_step: float
    elevations: tuple[float, ...]

    def __post_init__(self):
        e = np.sort(np.asarray(self.elevations, dtype=np.float64).ravel())
        if len(e) < 2 or not np.all(np.isfinite(e)) or np.any(np.diff(e) <= 0):
            raise ValueError("elevations must hold at least two distinct finite angles")
        if not (self.azimuth_step > 0 and math.isfinite(self.azimuth_step)):
            raise ValueError(f"azimuth_step must be > 0, got {self.azimuth_step}")
        object.__setattr__(self, "elevations", tuple(float(v) for v in e))
        object.__setattr__(self, "azimuth_step", float(self.azimuth_step))

    @classmethod
    def hdl64e(cls) -> "ScanGrid":
        """The Velodyne HDL-64E of KITTI and of the simulated drives (:class:`kitti_io.sim.scanners.HDL64E`)."""
        from kitti_io.sim.scanners import HDL64E

        s = HDL64E()
        return cls(s.azimuth_step, tuple(s.elevations))

    @property
    def n_rings(self) -> int:
        return len(self.elevations)

    def ring_coordinate(self, elevation: np.ndarray) -> np.ndarray:
        """Fractional ring index (0 = the lowest ring, ``n_rings - 1`` the highest) of elevations (radians).

        Linear between rings and extrapolated with the end spacings outside them, so an elevation half a
        ring spacing beyond the highest ring reads ``n_rings - 0.5``.
        """
        e = np.asarray(self.elevations)
        x = np.asarray(elevation, dtype=np.float64)
        k = np.interp(x, e, np.arange(len(e), dtype=np.float64))
        lo, hi = x < e[0], x > e[-1]
        k[lo] = (x[lo] - e[0]) / (e[1] - e[0])
        k[hi] = len(e) - 1 + (x[hi] - e[-1]) / (e[-1] - e[-2])
        return k


@dataclass(frozen=True)
class VisibleParams:
    """Parameters of :func:`visible_overlap` (defaults chosen on sim_00, see the module docstring).

    Attributes:
        depth_factor: a ray deeper than ``depth_factor * s`` inside the completed solid hides its point.
        normal_k: neighbours of the plane fit giving each point's normal.
        sd_k: nearest points whose tangent planes give the signed distance along a ray.
        step_factor: spacing of the samples along a ray, in completion spacings ``s``.
        closing_factor: radius of the footprint's closing, in return spacings ``g`` (cells).
        dilation_factor: radius of the dilation after the closing, in return spacings ``g`` (cells).
        weight_k: neighbours of :func:`area_weights` (0: every completion point weighs the same).
    """

    depth_factor: float = 0.25
    normal_k: int = 12
    sd_k: int = 3
    step_factor: float = 0.5
    closing_factor: float = 4.0
    dilation_factor: float = 2.0
    weight_k: int = 8

    def __post_init__(self):
        """Raises :class:`kitti_io.errors.SettingError` naming the bad setting (the fields are spelled as the
        options of ``harness completeness``: ``--depth-factor``, ``--normal-k``, ...)."""
        for name in ("depth_factor", "closing_factor", "dilation_factor", "step_factor"):
            v = getattr(self, name)
            if not (math.isfinite(float(v)) and v >= 0):
                raise SettingError(f"{{}} must be a finite number >= 0, got {v}", name)
        if not self.step_factor > 0:
            raise SettingError(f"{{}} must be > 0, got {self.step_factor}", "step_factor")
        for name, least in (("normal_k", 3), ("sd_k", 1), ("weight_k", 0)):
            v = getattr(self, name)
            if int(v) < least:
                raise SettingError(f"{{}} must be >= {least}, got {v}", name)


@dataclass(frozen=True)
class VisibleOverlap:
    """R_o of one crop by :func:`visible_overlap`.

    Attributes:
        ratio: R_o in [0, 1], the area share (:func:`area_weights`) of the completion both visible and
            inside the footprint.
        visible: area share visible from the sensor (a).
        footprint: area share inside the footprint (b), visible or not.
        observed: number of completion points counted as observed.
        total: number of completion points.
        spacing: the completion's median nearest-neighbour spacing ``s``, metres.
        return_spacing: ``g``, the returns' spacing in beam cells.
        closing_radius, dilation_radius: the footprint's structuring-element radii, cells.
    """

    ratio: float
    visible: float
    footprint: float
    observed: int
    total: int
    spacing: float
    return_spacing: float
    closing_radius: float
    dilation_radius: float


def spherical(points: np.ndarray, origin=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(azimuth, elevation, range) of (N, >=3) points seen from ``origin`` (3,): each (N,) float64.

    Azimuth ``atan2(y, x)`` in (-pi, pi], counter-clockwise from +x; elevation above the x-y plane.
    """
    d = np.asarray(points, dtype=np.float64)
    d = d.reshape(0, 3) if d.size == 0 else d.reshape(-1, d.shape[-1])[:, :3]
    d = d - np.asarray(origin, dtype=np.float64).reshape(3)
    rho = np.hypot(d[:, 0], d[:, 1])
    return np.arctan2(d[:, 1], d[:, 0]), np.arctan2(d[:, 2], rho), np.hypot(rho, d[:, 2])


def _normals(p: np.ndarray, k: int) -> np.ndarray:
    """(M, 3) unit normals of planes fitted to each point's k nearest neighbours (itself included)."""
    k = min(int(k), len(p))
    _, idx = cKDTree(p).query(p, k=k)
    nb = p[idx]  # (M, k, 3)
    nb = nb - nb.mean(axis=1, keepdims=True)
    _, vec = np.linalg.eigh(np.einsum("mki,mkj->mij", nb, nb))
    return vec[:, :, 0]


def _point_spacing(p: np.ndarray) -> float:
    d, _ = cKDTree(p).query(p, k=2)
    return float(np.median(d[:, 1]))


def _outward_normals(p: np.ndarray, k: int) -> np.ndarray:
    """PCA normals (:func:`_normals`) turned to point away from the centroid of ``p`` (outward on a
    roughly star-shaped closed surface such as a vehicle)."""
    n = _normals(p, k)
    n[np.einsum("ij,ij->i", n, p - p.mean(axis=0)) < 0] *= -1.0
    return n


def area_weights(points: np.ndarray, k: int = 8) -> np.ndarray:
    """(M,) the surface area each point stands for, up to a common factor: the mean squared distance to
    its ``k`` nearest other points of the (M, >=3) ``points``. Constant for a uniform sample; larger where
    a completion put fewer points."""
    p = np.asarray(points, dtype=np.float64)[:, :3]
    k = min(int(k), len(p) - 1)
    if k < 1:
        return np.ones(len(p))
    d, _ = cKDTree(p).query(p, k=k + 1)
    return (d[:, 1:] ** 2).mean(axis=1)


def solid_visibility(points: np.ndarray, origin=(0.0, 0.0, 0.0), depth_factor: float = VisibleParams.depth_factor,
                     normal_k: int = VisibleParams.normal_k, sd_k: int = VisibleParams.sd_k,
                     step_factor: float = VisibleParams.step_factor, spacing: float | None = None,
                     chunk: int = 200_000) -> np.ndarray:
    """Which points of a closed surface sample (a completed vehicle) are visible from ``origin``.

    A point is visible when it is front-facing (outward PCA normal towards the sensor) and the ray from
    the sensor to it never goes deeper than ``depth_factor * s`` inside the solid the sample bounds. The
    depth at a position x on the ray is minus the mean signed distance of x to the tangent planes of its
    ``sd_k`` nearest points (outward normals), sampled every ``step_factor * s`` from just before the
    nearest point of the sample to half a spacing before the point itself. At grazing incidence the ray
    runs just outside the surface, so the depth stays about zero however long it runs along it; a ray
    through another part of the vehicle goes as deep as that part is thick.

    Args:
        points: (M >= 4, >=3) surface points, sensor frame, metres.
        origin: (3,) the sensor position, same frame.
        spacing: ``s``; None: the median nearest-neighbour distance of ``points``.
        chunk: ray samples evaluated at once (memory).

    Returns:
        (M,) bool, True where visible.
    """
    c = np.asarray(points, dtype=np.float64)[:, :3] - np.asarray(origin, dtype=np.float64).reshape(3)
    m = len(c)
    if m < 4:
        return np.ones(m, dtype=bool)
    s = _point_spacing(c) if spacing is None else float(spacing)
    r = np.linalg.norm(c, axis=1)
    if not np.all(r > 0):
        raise ValueError("a point coincides with the sensor origin")
    u = c / r[:, None]
    n = _outward_normals(c, normal_k)
    front = np.einsum("ij,ij->i", n, u) < 0
    idx = np.flatnonzero(front)
    hidden = np.zeros(m, dtype=bool)
    if len(idx) == 0 or not s > 0:
        return front
    ts = np.arange(max(float(r.min()) - 2 * s, 0.0), float(r.max()), step_factor * s)
    tree = cKDTree(c)
    k = min(int(sd_k), m)
    per_ray = max(1, len(ts))
    step = max(1, int(chunk) // per_ray)
    for lo in range(0, len(idx), step):
        rays = idx[lo:lo + step]
        ii, kk = np.nonzero(ts[None, :] < (r[rays, None] - 0.5 * s))
        if len(ii) == 0:
            continue
        x = u[rays[ii]] * ts[kk, None]
        _, nb = tree.query(x, k=k)
        nb = nb.reshape(len(x), k)
        sd = np.einsum("mkj,mkj->mk", n[nb], x[:, None, :] - c[nb]).mean(axis=1)
        deep = np.zeros(len(rays), dtype=bool)
        np.logical_or.at(deep, ii, sd < -depth_factor * s)
        hidden[rays] = deep
    return front & ~hidden


def _disc(radius: float) -> np.ndarray:
    k = int(math.floor(radius + 1e-9))
    y, x = np.mgrid[-k:k + 1, -k:k + 1]
    return (x * x + y * y) <= radius * radius + 1e-9


def _cells(az: np.ndarray, el: np.ndarray, az_ref: float, phase: float,
           grid: ScanGrid) -> tuple[np.ndarray, np.ndarray]:
    col = np.angle(np.exp(1j * (az - az_ref))) / grid.azimuth_step - phase
    return np.rint(col).astype(np.int64), np.rint(grid.ring_coordinate(el)).astype(np.int64)


def angular_footprint(partial: np.ndarray, query: np.ndarray, origin=(0.0, 0.0, 0.0), grid: ScanGrid | None = None,
                      closing_factor: float = VisibleParams.closing_factor,
                      dilation_factor: float = VisibleParams.dilation_factor) -> tuple[np.ndarray, dict]:
    """Which query directions fall inside the angular footprint of the returns ``partial``.

    The returns are binned into the scanner's beam cells (columns of ``grid.azimuth_step``, the phase of
    the columns taken from the returns themselves so that they sit at cell centres; rings by
    :meth:`ScanGrid.ring_coordinate`, rounded). ``g`` is the median distance, in cells, from a hit cell to
    the nearest other hit cell (1 with a single cell, and never below 1). The hit cells are closed with a
    disc of radius ``closing_factor * g`` and then dilated with a disc of radius ``dilation_factor * g``;
    cells outside the rings ``0 .. n_rings - 1`` are removed.

    Args:
        partial: (N, >=3) returns, sensor frame (N = 0: an empty footprint).
        query: (M, >=3) points whose directions are tested, sensor frame.
        origin: (3,) the sensor position.
        grid: the scanner (default :meth:`ScanGrid.hdl64e`).

    Returns:
        ``(inside (M,) bool, info)`` with info ``{"return_spacing": g, "closing_radius", "dilation_radius",
        "cells": footprint cells}``.
    """
    grid = grid or ScanGrid.hdl64e()
    q = np.asarray(query, dtype=np.float64)
    q = q.reshape(0, 3) if q.size == 0 else q[:, :3]
    p = np.asarray(partial, dtype=np.float64)
    p = p.reshape(0, 3) if p.size == 0 else p[:, :3]
    info = {"return_spacing": float("nan"), "closing_radius": float("nan"), "dilation_radius": float("nan"), "cells": 0}
    if len(p) == 0 or len(q) == 0:
        return np.zeros(len(q), dtype=bool), info
    az_p, el_p, _ = spherical(p, origin)
    az_ref = float(np.angle(np.exp(1j * az_p).mean())) if np.abs(np.exp(1j * az_p).mean()) > 0 else float(az_p[0])
    frac = np.angle(np.exp(1j * az_p - 1j * az_ref)) / grid.azimuth_step
    phase = float(np.angle(np.exp(2j * np.pi * frac).mean()) / (2 * np.pi))
    pc, pr = _cells(az_p, el_p, az_ref, phase, grid)
    hit = np.unique(np.stack([pc, pr], axis=1), axis=0)
    if len(hit) >= 2:
        d, _ = cKDTree(hit.astype(np.float64)).query(hit.astype(np.float64), k=2)
        g = max(1.0, float(np.median(d[:, 1])))
    else:
        g = 1.0
    rc, rd = closing_factor * g, dilation_factor * g
    pad = int(math.ceil(rc)) + int(math.ceil(rd)) + 2
    c0, r0 = hit.min(axis=0) - pad
    shape = tuple(hit.max(axis=0) - hit.min(axis=0) + 2 * pad + 1)
    occ = np.zeros(shape, dtype=bool)
    occ[hit[:, 0] - c0, hit[:, 1] - r0] = True
    if rc >= 1:
        occ = ndimage.binary_erosion(ndimage.binary_dilation(occ, _disc(rc)), _disc(rc))
        occ[hit[:, 0] - c0, hit[:, 1] - r0] = True
    if rd >= 1:
        occ = ndimage.binary_dilation(occ, _disc(rd))
    rings = np.arange(shape[1]) + r0
    occ[:, (rings < 0) | (rings >= grid.n_rings)] = False
    az_q, el_q, _ = spherical(q, origin)
    qc, qr = _cells(az_q, el_q, az_ref, phase, grid)
    qc, qr = qc - c0, qr - r0
    ok = (qc >= 0) & (qc < shape[0]) & (qr >= 0) & (qr < shape[1])
    inside = np.zeros(len(q), dtype=bool)
    inside[ok] = occ[qc[ok], qr[ok]]
    info.update(return_spacing=g, closing_radius=rc, dilation_radius=rd, cells=int(occ.sum()))
    return inside, info


def visible_overlap(partial: np.ndarray, completion: np.ndarray, origin=(0.0, 0.0, 0.0), grid: ScanGrid | None = None,
                    params: VisibleParams | None = None) -> VisibleOverlap:
    """R_o = S_p / S_c of one crop: the area share of the completion that is visible from the sensor and
    inside the angular footprint of the crop's returns (module docstring).

    Args:
        partial: (N, >=3) the crop's returns, sensor frame, metres; N = 0 gives 0.
        completion: (M >= 4, >=3) completed points, uniform over the completed surface, same frame.
        origin: (3,) the sensor position in that frame ((0, 0, 0) in the velodyne frame).
        grid: the scanner's beam grid (default: HDL-64E).
        params: :class:`VisibleParams` (default: the sim_00 choice).

    Returns:
        :class:`VisibleOverlap`.
    """
    params = params or VisibleParams()
    c = np.asarray(completion, dtype=np.float64)[:, :3]
    if len(c) < 4:
        raise ValueError(f"the completion needs at least 4 points, got {len(c)}")
    s = _point_spacing(c - np.asarray(origin, dtype=np.float64).reshape(3))
    vis = solid_visibility(c, origin, params.depth_factor, params.normal_k, params.sd_k, params.step_factor, spacing=s)
    inside, info = angular_footprint(partial, c, origin, grid, params.closing_factor, params.dilation_factor)
    obs = vis & inside
    w = area_weights(c, params.weight_k) if params.weight_k > 0 else np.ones(len(c))
    w = w / w.sum()
    return VisibleOverlap(float(min(1.0, w[obs].sum())), float(min(1.0, w[vis].sum())),
                          float(min(1.0, w[inside].sum())),
                          int(obs.sum()), len(c), s, info["return_spacing"], info["closing_radius"],
                          info["dilation_radius"])
