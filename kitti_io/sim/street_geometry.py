"""The static geometry of a street, swept along its roads: the ground, kerbs and pavements, building fronts,
poles, trees and traffic lights, merged into one mesh per object id (:func:`static_parts`).

World frame: east-north-up metres, the ground at z = 0, yaw counter-clockwise from +x (see
:mod:`kitti_io.sim.road`). Every road shares the street's cross-section
(:class:`~kitti_io.sim.street_parts.CrossSection`): from the centreline outwards on each side, the driving
lanes and the parking lane (both left open), a kerb, the pavement with poles and trees, then building
fronts. The junctions' pavement corners are rounded with radius ``radius - kerb`` about the corner centres
(concentric with the lanes' turning arcs), a traffic-light pole on each. Geometry farther than
:data:`~kitti_io.sim.street_parts.STATIC_RANGE` from every ego position, or on a road's carriageway, is left
out. Object ids (:mod:`kitti_io.sim.street_parts`): ``GROUND_ID``, ``KERB_ID``, ``BUILDING_ID``,
``CLUTTER_ID`` (poles and trees). Everything is drawn from the generator that
:func:`kitti_io.sim.street.make_street` passes in.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..boxes import Box
from .road import Path
from .scene import box_mesh
from .street_parts import (
    BUILDING_ID,
    CLUTTER_ID,
    GROUND_ID,
    KERB_ID,
    STATIC_RANGE,
    CrossSection,
    Junction,
    StaticPart,
    route_ranges,
)

# ------------------------------------------------------------------------------------------ meshes


@lru_cache(maxsize=8)
def _unit_cylinder(resolution: int = 12):
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_cylinder(radius=1.0, height=1.0, resolution=resolution, split=1)
    return np.asarray(m.vertices) + [0.0, 0.0, 0.5], np.asarray(m.triangles)


@lru_cache(maxsize=8)
def _unit_sphere(resolution: int = 8):
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=resolution)
    return np.asarray(m.vertices) * [1.0, 1.0, 0.8], np.asarray(m.triangles)


def _cylinder(x: float, y: float, z0: float, radius: float, height: float):
    v, t = _unit_cylinder()
    return v * [radius, radius, height] + [x, y, z0], t


def _sphere(x: float, y: float, z: float, radius: float):
    v, t = _unit_sphere()
    return v * radius + [x, y, z], t


def _box(x0, x1, y0, y1, z0, z1):
    return box_mesh(Box((x0 + x1) / 2, (y0 + y1) / 2, z0, x1 - x0, y1 - y0, z1 - z0, 0.0))


def _strip_mesh(path: Path, s: np.ndarray, d0: float, d1: float, z0: float, z1: float):
    """A closed prism swept along ``path``: lateral offsets [d0, d1] (left positive), heights [z0, z1],
    through the stations ``s`` (M >= 2,). Returns ((4M, 3) vertices, (8(M-1) + 4, 3) triangles)."""
    x, y, yaw = path.pose(s)
    n = np.stack([-np.sin(yaw), np.cos(yaw)], -1)
    xy = np.stack([x, y], -1)
    p0, p1 = xy + d0 * n, xy + d1 * n
    m = len(s)
    v = np.empty((m, 4, 3))
    v[:, 0, :2], v[:, 1, :2], v[:, 2, :2], v[:, 3, :2] = p0, p1, p1, p0
    v[:, :2, 2], v[:, 2:, 2] = z0, z1
    k = np.arange(m - 1)[:, None] * 4
    tris = []
    for e in range(4):
        a, b = e, (e + 1) % 4
        tris += [np.stack([k + a, k + b, k + 4 + b], -1), np.stack([k + a, k + 4 + b, k + 4 + a], -1)]
    caps = np.array([[0, 1, 2], [0, 2, 3]])
    tris = np.concatenate([np.concatenate(tris).reshape(-1, 3), caps, caps + 4 * (m - 1)])
    return v.reshape(-1, 3), tris


class _Static:
    """Static geometry collected per object id and merged into one mesh per id; every piece is kept only
    near the ego's positions and clear of the roads' carriageways."""

    def __init__(self, xs: CrossSection, roads: list[Path], ego_xy: np.ndarray):
        self.xs, self.roads, self.ego_xy = xs, roads, ego_xy
        self.parts: dict[int, list] = {}

    def keep(self, points: np.ndarray, clearance: float) -> np.ndarray:
        """(N,) bool: the (N, 2) points lie within STATIC_RANGE of the ego and at least ``clearance``
        from every road's centreline."""
        near = np.zeros(len(points), dtype=bool)
        for lo in range(0, len(self.ego_xy), 64):
            e = self.ego_xy[lo:lo + 64]
            near |= (np.hypot(points[:, None, 0] - e[None, :, 0], points[:, None, 1] - e[None, :, 1])
                     < STATIC_RANGE).any(axis=1)
        ok = near.copy()
        for road in self.roads:
            if ok.any():
                ok[ok] = road.project(points[ok])[2] >= clearance
        return ok

    def add(self, vertices, triangles, object_id: int, reflectivity: float) -> None:
        self.parts.setdefault(object_id, []).append((vertices, triangles, reflectivity))

    def strip(self, path: Path, s0: float, s1: float, d0: float, d1: float, z0: float, z1: float,
              object_id: int, reflectivity: float, clearance: float, step: float = 4.0) -> None:
        """A prism along ``path`` over [s0, s1], cut into the runs of stations that are kept."""
        if s1 - s0 < 0.5:
            return
        s = path.stations(s0, s1, step)
        x, y, yaw = path.pose(s)
        n = np.stack([-np.sin(yaw), np.cos(yaw)], -1)
        xy = np.stack([x, y], -1)
        ok = self.keep(np.concatenate([xy + d0 * n, xy + d1 * n]), clearance).reshape(2, -1).all(axis=0)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int8), [0]])))
        for a, b in zip(edges[::2], edges[1::2]):
            if b - a >= 2:
                self.add(*_strip_mesh(path, s[a:b], d0, d1, z0, z1), object_id, reflectivity)

    def merged(self) -> list[StaticPart]:
        out = []
        for oid in sorted(self.parts):
            vs, ts, rs, n = [], [], [], 0
            for v, t, r in self.parts[oid]:
                vs.append(v), ts.append(t + n), rs.append(np.full(len(t), r))
                n += len(v)
            refl = np.concatenate(rs)
            out.append(StaticPart(np.concatenate(vs), np.concatenate(ts).astype(np.int64), oid,
                                  float(refl[0]) if np.all(refl == refl[0]) else refl))
        return out


# ---------------------------------------------------------------------------------- static geometry


def _road_sides(st: _Static, rng: np.random.Generator, path: Path, ranges: list[tuple[float, float]]) -> None:
    """Kerbs and pavements, building fronts, poles and trees on both sides of a road over ``ranges``."""
    xs = st.xs
    for side in (-1.0, 1.0):
        for lo, hi in ranges:
            d = sorted((side * xs.kerb, side * (xs.kerb + xs.pavement_width)))
            st.strip(path, lo, hi, d[0], d[1], -0.1, xs.kerb_height, KERB_ID, 0.35, xs.kerb - 0.05)
            _buildings(st, rng, path, lo, hi, side)
            _clutter(st, rng, path, lo, hi, side)


def _buildings(st: _Static, rng: np.random.Generator, path: Path, lo: float, hi: float, side: float) -> None:
    """Building fronts of 8-30 m with setbacks and yards, behind the pavement on ``side`` (+1 left)."""
    xs = st.xs
    s = lo
    while s < hi:
        seg = float(rng.uniform(8.0, 30.0))
        if rng.random() < 0.12:
            s += float(rng.uniform(6.0, 14.0))  # a yard or a driveway
            continue
        setback, height = float(rng.uniform(0.0, 2.5)), float(rng.uniform(6.0, 22.0))
        depth, refl = float(rng.uniform(8.0, 14.0)), float(rng.uniform(0.3, 0.6))
        front = xs.kerb + xs.pavement_width + setback
        d = sorted((side * front, side * (front + depth)))
        st.strip(path, s, min(s + seg, hi), d[0], d[1], 0.0, height, BUILDING_ID, refl,
                 xs.kerb + xs.pavement_width - 0.05)
        s += seg


def _clutter(st: _Static, rng: np.random.Generator, path: Path, lo: float, hi: float, side: float) -> None:
    """Poles (lamps, signs) at the kerb and trees on the pavement on ``side`` (+1 left)."""
    xs = st.xs
    s = lo + float(rng.uniform(0, 20))
    while s < hi:
        h = float(rng.uniform(3.0, 7.0))
        tree = rng.random() < 0.5
        st_, off = s + float(rng.uniform(3, 9)), xs.kerb + float(rng.uniform(1.0, max(1.2, xs.pavement_width - 0.8)))
        th, crown = float(rng.uniform(2.0, 3.5)), float(rng.uniform(1.5, 2.5))
        x, y, yaw = path.pose(np.array([s, st_]))
        n = np.stack([-np.sin(yaw), np.cos(yaw)], -1)
        pole = np.array([x[0], y[0]]) + side * (xs.kerb + 0.5) * n[0]
        trunk = np.array([x[1], y[1]]) + side * off * n[1]
        if st.keep(pole[None], xs.kerb + 0.3)[0]:
            st.add(*_cylinder(pole[0], pole[1], xs.kerb_height, 0.08, h), CLUTTER_ID, 0.5)
        if tree and st_ < hi and st.keep(trunk[None], xs.kerb + 0.6)[0]:
            st.add(*_cylinder(trunk[0], trunk[1], xs.kerb_height, 0.15, th), CLUTTER_ID, 0.4)
            st.add(*_sphere(trunk[0], trunk[1], xs.kerb_height + th + 1.2, crown), CLUTTER_ID, 0.3)
        s += float(rng.uniform(12.0, 35.0))


def _corners(st: _Static, rng: np.random.Generator, jn: Junction) -> None:
    """The four rounded pavement corners of a junction (quarter rings of kerb radius ``radius - kerb``
    about the corner centres), with a traffic-light pole on each."""
    xs = st.xs
    o, E = np.array(jn.centre), jn.radius
    rc = E - xs.kerb
    for a in jn.arms:
        b = a + np.pi / 2
        c = o + E * np.array([np.cos(a) + np.cos(b), np.sin(a) + np.sin(b)])
        mu = float(np.arctan2(*(o - c)[::-1]))
        a0 = mu - np.pi / 4
        start = c + rc * np.array([np.cos(a0), np.sin(a0)])
        arc = Path((start[0], start[1], a0 + np.pi / 2), [rc * np.pi / 2], [1.0 / rc])
        st.strip(arc, 0.0, arc.length, 0.0, min(xs.pavement_width, rc - 0.05), -0.1, xs.kerb_height, KERB_ID,
                 0.35, xs.kerb - 0.05, step=1.0)
        p = c + (rc - 0.6) * np.array([np.cos(mu), np.sin(mu)])
        h = float(rng.uniform(3.0, 5.0))
        if st.keep(p[None], xs.kerb + 0.3)[0]:
            st.add(*_cylinder(p[0], p[1], xs.kerb_height, 0.1, h), CLUTTER_ID, 0.5)


def static_parts(rng: np.random.Generator, xs: CrossSection, centre: Path, junctions: list[Junction],
                 stubs: dict[int, list[Path]], window: tuple[float, float], ego_xy: np.ndarray) -> list[StaticPart]:
    """Ground, kerbs and pavements, buildings, poles and trees of the route (centreline arc lengths in
    ``window``) and the stubs, the junctions' corners; one merged mesh per object id."""
    roads = [centre] + [p for ps in stubs.values() for p in ps]
    st = _Static(xs, roads, ego_xy)
    lo, hi = window
    ranges = [(max(a, lo), min(b, hi)) for a, b in route_ranges(centre, junctions) if b > lo and a < hi]
    _road_sides(st, rng, centre, ranges)
    for jn in junctions:
        if jn.primitive in stubs:
            for stub in stubs[jn.primitive]:
                _road_sides(st, rng, stub, [(0.0, stub.length)])
            _corners(st, rng, jn)
    g0, g1 = ego_xy.min(axis=0) - STATIC_RANGE, ego_xy.max(axis=0) + STATIC_RANGE
    st.add(*_box(g0[0], g1[0], g0[1], g1[1], -0.2, 0.0), GROUND_ID, 0.25)
    return st.merged()
