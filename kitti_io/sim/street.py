"""An urban street network for simulated drives: the ego's route, cross streets, static geometry, traffic.

Size (990 lines, over the project's 600): it holds three things, the route and cross streets, the static
geometry swept along them, and the traffic with its overlap checks. They are to be split into street.py,
street_geometry.py and traffic.py; not done in the session that wrote it, for lack of time to re-run the
simulator's tests and the sim_00 results after a move (issue 17's note says so).

World frame: east-north-up metres, the ground at z = 0, yaw counter-clockwise from +x (see
:mod:`kitti_io.sim.road`). The ego's *route* is a chain of straights, gentle bends (radius 40-300 m) and
intersections (:class:`Junction`: straight across, or a 90 degree turn left or right whose centreline radius
is the junction's half-size, so that every lane turns on an arc concentric with the rounded kerb corners).
The route's heading stays within 90 degrees of its start, so it never comes back on itself. Every
junction has four arms: the route's two and two *stubs* of the cross street (straights up to
:data:`STUB_LENGTH`, cut short where they would run into another road).

Cross-section of every road (:class:`CrossSection`), from the centreline outwards on each side: one or
two driving lanes, a parking lane, a kerb, the pavement with poles and trees, then building fronts.
Traffic drives on the right. The ego drives its route in a lane (changing lanes now and then on two-lane
roads), slowing into turns so that its lateral acceleration stays within :data:`LATERAL_ACC` and its
yaw rate within :data:`YAW_RATE`, and stopping at some junctions; its velodyne sits
:data:`~kitti_io.sim.hdl64e.KITTI_VELODYNE_HEIGHT` above the road.

Vehicles (:class:`VehiclePlan`): parked ones in the parking lanes of every road near the drive; moving
ones in every lane of the route in both directions (each lane a train of vehicles sharing one speed
profile, time-shifted, so that they turn where the route turns); vehicles crossing, entering and
leaving the route at junctions (yielding by waiting at the stop line); a few pulling out of a parking
place or parking in. Vehicles are kept apart by construction (time gaps in a lane, concentric turning
arcs, waiting), and each candidate is checked against the ego and every vehicle accepted before it at
every frame of the drive (:func:`boxes_overlap` with :data:`PLAN_MARGIN`); a candidate that would touch one
is given another timing or left out. Everything is drawn from one ``numpy`` generator seeded by the
caller, so (seed, frames, rate) fix the street.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from ..boxes import Box
from .hdl64e import KITTI_VELODYNE_HEIGHT, sensor_pose
from .road import Motion, Path, Sway, curvature_limits, s_curve, speed_profile, wrap_angle
from .scene import box_mesh

# Object ids in a scanned scene: 0 ground, 1 kerbs and pavements, 2 buildings, 3 poles and trees;
# vehicles are VEHICLE_ID_BASE + track id.
GROUND_ID, KERB_ID, BUILDING_ID, CLUTTER_ID = 0, 1, 2, 3
VEHICLE_ID_BASE = 100

EGO_LENGTH, EGO_WIDTH = 4.6, 1.8  # the ego car's box, centred on the velodyne
PLAN_MARGIN = 0.2  # metres added to every side of every box when keeping vehicles apart
LATERAL_ACC = 2.5  # m/s^2, the most any vehicle's path and speed give
YAW_RATE = np.radians(30.0)  # rad/s, likewise
EGO_SPEED_MAX = 15.0
NEAR_RANGE = 130.0  # vehicles never this close to the ego during the drive are left out
STATIC_RANGE = 140.0  # static geometry farther than this from every ego position is left out
ROUTE_BEHIND = 160.0  # metres of route before the ego's start
STUB_LENGTH = 200.0
ARM_LENGTH = 150.0  # how far traffic is followed along an arm of a junction
STUB_PARKING = 100.0  # cars park along the first metres of a stub (farther down, buildings hide them)
STOP_BACK = 3.0  # a stopping vehicle's centre halts this far before the junction box
# Lane-keeping sway (road.Sway) of the ego and of the lane traffic: RMS yaw rate from the sway alone at
# 10 m/s. One degree per second is a steady driver's steering noise; it keeps a straight drive's
# frame-to-frame relative yaw off exact zero (real labels have none there: bench/sim_realism.py).
SWAY_YAW_RATE = np.radians(1.0)
SWAY_SEED = 0x5A7  # the sways are drawn from their own generators, so the street's other draws stay as they were


@dataclass(frozen=True)
class StaticPart:
    """A piece of static geometry: (V, 3) float64 vertices (world frame), (F, 3) triangles, object id,
    and a reflectivity in [0, 1], scalar or (F,) per triangle."""

    vertices: np.ndarray
    triangles: np.ndarray
    object_id: int
    reflectivity: float | np.ndarray


@dataclass(frozen=True)
class CrossSection:
    """The cross-section shared by every road of a street, metres."""

    lane_width: float
    lanes: int  # driving lanes per direction
    parking_width: float
    kerb_height: float
    pavement_width: float

    @property
    def road_half(self) -> float:
        """Centreline to the outer edge of the driving lanes."""
        return self.lanes * self.lane_width

    @property
    def kerb(self) -> float:
        """Centreline to the kerb (the parking lane's outer edge)."""
        return self.road_half + self.parking_width

    @property
    def parking(self) -> float:
        """Centreline to the middle of the parking lane."""
        return self.road_half + self.parking_width / 2

    def lane(self, k: int) -> float:
        """Centreline to the middle of lane k (0: next to the centreline)."""
        return (k + 0.5) * self.lane_width


@dataclass(frozen=True)
class Junction:
    """An intersection of the route with a cross street.

    Attributes:
        centre: (x, y) world, where the centrelines cross.
        heading: the route's yaw entering it.
        turn: 0 straight across, +1 left, -1 right (the route's).
        radius: its half-size along every arm, metres, which is also the radius of the route's
            centreline through a turn; kerb corners are rounded with radius ``radius - kerb``.
        primitive: index of its primitive in the route centreline.
        s_in, s_out: the route centreline's arc length entering and leaving its box.
    """

    centre: tuple[float, float]
    heading: float
    turn: int
    radius: float
    primitive: int
    s_in: float
    s_out: float

    @property
    def arms(self) -> tuple[float, float, float, float]:
        """Outward yaw of its four arms: the route's entry arm, its exit arm, then the two stubs."""
        h = self.heading
        out = h + self.turn * np.pi / 2
        stubs = [a for a in (h, h + np.pi / 2, h - np.pi / 2) if abs(wrap_angle(a - out)) > 1e-6]
        return (float(h + np.pi), float(out), float(stubs[0]), float(stubs[1]))


@dataclass(frozen=True)
class VehiclePlan:
    """A vehicle of the street and how it moves.

    Its bottom centre is at ``sway.pose(path, motion.s_at(t - t_shift))`` (world frame) at time t; many
    vehicles of one lane share a path and a motion and differ in ``t_shift``.

    Attributes:
        track_id: its index in ``Street.vehicles`` (the street vehicle id).
        seed: the procedural-vehicle seed (``kitti_io.sim.vehicles.make_vehicle(seed, body_type)``).
        body_type: the body type drawn for it.
        parked: True for a vehicle standing in a parking place for the whole drive.
        speed: its nominal (cruising) speed, m/s (0 when parked).
        path, motion, t_shift: its motion, as above.
        kind: "parked", "lane" (a lane's traffic), "ego_lane" (traffic on the ego's own path), "cross"
            (through a junction off the route's lanes), "pull_out" or "park_in".
        length, width: its body box (``vehicle_params``; the mesh's box, mirrors left out), metres.
        sway: its lane-keeping sway about the path (none for parked, crossing, pulling-out and parking-in
            vehicles).
    """

    track_id: int
    seed: int
    body_type: str
    parked: bool
    speed: float
    path: Path
    motion: Motion
    t_shift: float = 0.0
    kind: str = "parked"
    length: float = 0.0
    width: float = 0.0
    sway: Sway = Sway()

    def pose(self, t):
        """(x, y, yaw) of its bottom centre at time(s) ``t`` seconds (world frame; yaw in (-pi, pi]):
        floats for a scalar t, arrays of t's shape otherwise."""
        x, y, yaw = self.sway.pose(self.path, self.motion.s_at(np.asarray(t, dtype=np.float64) - self.t_shift))
        yaw = wrap_angle(yaw)
        if np.ndim(t) == 0:
            return float(x), float(y), float(yaw)
        return x, y, yaw


@dataclass
class Street:
    """The whole street: static parts, vehicle plans, the ego's path and motion.

    Attributes:
        static: merged static meshes (a few per object id).
        vehicles: ``vehicles[i].track_id == i``.
        ego_path, ego_motion, ego_sway: the ego velodyne's position is
            ``ego_sway.pose(ego_path, ego_motion.s_at(t))``.
        section: the roads' cross-section.
        roads: centrelines, the route's first, then the stubs.
        junctions: the route's junctions, in route order.
        params: JSON-able description of the street and the drive's route (written to sim.json).
    """

    static: list[StaticPart]
    vehicles: list[VehiclePlan]
    ego_path: Path
    ego_motion: Motion
    section: CrossSection
    roads: list[Path]
    junctions: list[Junction]
    params: dict = field(default_factory=dict)
    ego_sway: Sway = Sway()

    @property
    def lane_width(self) -> float:
        return self.section.lane_width

    @property
    def lanes_per_direction(self) -> int:
        return self.section.lanes

    def ego_state(self, t):
        """(x, y, yaw) of the ego velodyne at time(s) ``t`` (world frame, ground plane; yaw unwrapped)."""
        return self.ego_sway.pose(self.ego_path, self.ego_motion.s_at(t))

    def ego_pose(self, t: float) -> np.ndarray:
        """(4, 4) world-from-velodyne pose of the ego sensor at time t."""
        x, y, yaw = self.ego_state(float(t))
        return sensor_pose((float(x), float(y)), yaw=float(yaw), z=KITTI_VELODYNE_HEIGHT)

    def vehicle_poses(self, t: float) -> np.ndarray:
        """(N, 3) x, y, yaw of every vehicle's bottom centre at time t (world frame)."""
        return np.array([p.pose(float(t)) for p in self.vehicles]).reshape(-1, 3)


def boxes_overlap(a: np.ndarray, half_a: np.ndarray, b: np.ndarray, half_b: np.ndarray) -> np.ndarray:
    """Whether rotated rectangles in the ground plane overlap (separating-axis test).

    Args:
        a, b: (..., 3) x, y, yaw of the rectangles' centres (broadcast against each other).
        half_a, half_b: (..., 2) half length (along yaw) and half width.

    Returns:
        (...) bool, True where they overlap (touching counts as overlapping).
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    ha, hb = np.asarray(half_a, dtype=np.float64), np.asarray(half_b, dtype=np.float64)
    d = b[..., :2] - a[..., :2]
    ua = np.stack([np.cos(a[..., 2]), np.sin(a[..., 2])], -1)
    ub = np.stack([np.cos(b[..., 2]), np.sin(b[..., 2])], -1)
    va, vb = ua[..., ::-1] * [-1.0, 1.0], ub[..., ::-1] * [-1.0, 1.0]
    separated = np.zeros(np.broadcast_shapes(d.shape[:-1], ha.shape[:-1], hb.shape[:-1]), dtype=bool)
    for axis in (ua, va, ub, vb):
        ra = ha[..., 0] * np.abs((axis * ua).sum(-1)) + ha[..., 1] * np.abs((axis * va).sum(-1))
        rb = hb[..., 0] * np.abs((axis * ub).sum(-1)) + hb[..., 1] * np.abs((axis * vb).sum(-1))
        separated |= np.abs((axis * d).sum(-1)) > ra + rb
    return ~separated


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


# ------------------------------------------------------------------------------------------- route


def _draw_section(rng: np.random.Generator) -> CrossSection:
    lane_w = float(rng.uniform(3.0, 3.6))
    lanes = int(rng.choice([1, 1, 2]))
    kerb_h = float(rng.uniform(0.10, 0.16))
    walk_w = float(rng.uniform(2.0, 4.5))
    return CrossSection(lane_w, lanes, 2.3, kerb_h, walk_w)


def _draw_route(rng: np.random.Generator, xs: CrossSection, need: float):
    """The route's centreline from (0, 0) heading +x, at least ``need`` metres long.

    Returns:
        ``(path, kinds, junctions)``: the centreline :class:`Path`, each primitive's kind ("straight",
        "bend" or "junction") and the :class:`Junction` list. Straights of 25 m or more lie on both sides
        of every junction (its arms are straight near it).
    """
    lengths, curv, kinds, turns = [float(rng.uniform(25.0, 60.0))], [0.0], ["straight"], {}
    heading = 0.0
    while sum(lengths) < need:
        r = rng.random()
        if r < 0.5:
            turn = int(rng.choice([0, 1, -1], p=[0.3, 0.35, 0.35]))
            if abs(heading + turn * np.pi / 2) > np.pi / 2 + 1e-9:
                turn = -turn
            radius = xs.kerb + float(rng.uniform(4.0, 8.5))
            turns[len(lengths)] = (turn, radius)
            lengths.append(2 * radius if turn == 0 else radius * np.pi / 2)
            curv.append(turn / radius)
            kinds.append("junction")
            heading += turn * np.pi / 2
        elif r < 0.9:
            radius = float(np.exp(rng.uniform(np.log(40.0), np.log(300.0))))
            angle = min(float(rng.uniform(np.radians(15), np.radians(60))), 150.0 / radius)
            sign = 1.0 if rng.random() < 0.5 else -1.0
            if abs(heading + sign * angle) > np.pi / 2:
                sign = -sign
            lengths.append(radius * angle)
            curv.append(sign / radius)
            kinds.append("bend")
            heading += sign * angle
        lengths.append(float(rng.uniform(25.0, 90.0)))
        curv.append(0.0)
        kinds.append("straight")
    path = Path((0.0, 0.0, 0.0), lengths, curv)
    junctions = []
    for j, (turn, radius) in turns.items():
        x, y, yaw = path.starts[j]
        junctions.append(Junction((float(x + radius * np.cos(yaw)), float(y + radius * np.sin(yaw))), float(yaw),
                                  turn, radius, j, float(path.knots[j]), float(path.knots[j + 1])))
    return path, kinds, junctions


def _draw_lane_changes(rng: np.random.Generator, xs: CrossSection, centre: Path, kinds: list[str],
                       v_base: float) -> tuple[int, dict[int, tuple[float, float, int]]]:
    """The ego's first lane and its lane changes: ``{primitive: (start within it, length, new lane)}``,
    on straights of two-lane roads, each over 3-5 s at ``v_base``."""
    if xs.lanes < 2:
        return 0, {}
    lane = int(rng.integers(0, 2))
    first = lane
    changes = {}
    for j, (kind, L) in enumerate(zip(kinds, centre.lengths)):
        if kind != "straight" or L < 60.0 or rng.random() > 0.35:
            continue
        X = v_base * float(rng.uniform(3.0, 5.0))
        if X > L - 20.0:
            continue
        lane = 1 - lane
        changes[j] = (float(rng.uniform(10.0, L - 10.0 - X)), X, lane)
    return first, changes


def _ego_path(centre: Path, xs: CrossSection, lane: int, changes: dict) -> tuple[Path, np.ndarray]:
    """The ego's path along the route: lane offsets per primitive, lane changes as S-curves.

    Returns:
        ``(path, s_map)``: the path and (n + 1,) its arc length at each knot of ``centre``.
    """
    d = -xs.lane(lane)
    x, y, yaw = centre.start
    start = (x - d * np.sin(yaw), y + d * np.cos(yaw), yaw)
    lengths, curv, s_map = [], [], [0.0]
    for j, (L, k) in enumerate(zip(centre.lengths, centre.curvatures)):
        if j in changes:
            a, X, new = changes[j]
            d_new = -xs.lane(new)
            sc = s_curve((0.0, 0.0, 0.0), X, d_new - d)
            lengths += [a, *sc.lengths, L - a - X]
            curv += [0.0, *sc.curvatures, 0.0]
            d = d_new
        else:
            scale = 1.0 - k * d
            lengths.append(L * scale)
            curv.append(k / scale)
        s_map.append(float(np.sum(lengths)))
    return Path(start, lengths, curv), np.array(s_map)


def _ego_motion(rng: np.random.Generator, path: Path, s_map: np.ndarray, kinds: list[str],
                junctions: list[Junction], v_base: float) -> tuple[Motion, list[int]]:
    """The ego's motion along ``path``: a cruising speed per straight around ``v_base``, slowing for arcs,
    stopping at some junctions for 1-5 s; t = 0 is ROUTE_BEHIND metres along the path.

    Returns:
        ``(motion, stopped)``: the motion and the primitives of the junctions it stops at.
    """
    limits = curvature_limits(path, EGO_SPEED_MAX, LATERAL_ACC, YAW_RATE)
    for j, kind in enumerate(kinds):
        if kind == "straight":
            v = float(np.clip(v_base + rng.uniform(-1.5, 1.5), 5.0, EGO_SPEED_MAX))
            limits.append((s_map[j], s_map[j + 1], v))
    stops, stopped = [], []
    for jn in junctions:
        if rng.random() < 0.35:
            stops.append((s_map[jn.primitive] - STOP_BACK, float(rng.uniform(1.0, 5.0))))
            stopped.append(jn.primitive)
    accel, decel = float(rng.uniform(0.9, 1.5)), float(rng.uniform(1.3, 2.0))
    m = speed_profile(path.length, EGO_SPEED_MAX, limits, stops, accel, decel)
    return m.shifted(-m.time_at(ROUTE_BEHIND)), stopped


def _stubs(xs: CrossSection, centre: Path, junctions: list[Junction], ego_xy: np.ndarray) -> dict[int, list[Path]]:
    """The two cross-street stubs of every junction near the drive (``{primitive: [path, path]}``):
    straights from its box outwards, up to STUB_LENGTH, ending short of any road they would run into."""
    roads, out = [centre], {}
    clear = 2 * (xs.kerb + xs.pavement_width) + 4.0
    for jn in junctions:
        o = np.array(jn.centre)
        if np.hypot(*(ego_xy - o).T).min() > STATIC_RANGE + jn.radius + 20.0:
            continue
        paths = []
        for arm in jn.arms[2:]:
            u = np.array([np.cos(arm), np.sin(arm)])
            start = o + jn.radius * u
            s = np.arange(clear, STUB_LENGTH + 1e-9, 5.0)
            pts = start + s[:, None] * u
            hit = np.zeros(len(s), dtype=bool)
            for r in roads:
                hit |= r.project(pts)[2] < clear
            length = float(s[np.argmax(hit)] - 5.0) if hit.any() else STUB_LENGTH
            paths.append(Path((start[0], start[1], arm), [max(length, 5.0)], [0.0]))
        roads += paths
        out[jn.primitive] = paths
    return out


def _route_ranges(centre: Path, junctions: list[Junction], margin: float = 0.0) -> list[tuple[float, float]]:
    """Arc-length ranges of the route centreline outside the junction boxes (shrunk by ``margin``)."""
    out, a = [], 0.0
    for jn in junctions:
        out.append((a + margin, jn.s_in - margin))
        a = jn.s_out
    out.append((a + margin, centre.length))
    return [(lo, hi) for lo, hi in out if hi > lo]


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


def _static_parts(rng: np.random.Generator, xs: CrossSection, centre: Path, junctions: list[Junction],
                  stubs: dict[int, list[Path]], window: tuple[float, float], ego_xy: np.ndarray) -> list[StaticPart]:
    """Ground, kerbs and pavements, buildings, poles and trees of the route (centreline arc lengths in
    ``window``) and the stubs, the junctions' corners; one merged mesh per object id."""
    roads = [centre] + [p for ps in stubs.values() for p in ps]
    st = _Static(xs, roads, ego_xy)
    lo, hi = window
    ranges = [(max(a, lo), min(b, hi)) for a, b in _route_ranges(centre, junctions) if b > lo and a < hi]
    _road_sides(st, rng, centre, ranges)
    for jn in junctions:
        if jn.primitive in stubs:
            for stub in stubs[jn.primitive]:
                _road_sides(st, rng, stub, [(0.0, stub.length)])
            _corners(st, rng, jn)
    g0, g1 = ego_xy.min(axis=0) - STATIC_RANGE, ego_xy.max(axis=0) + STATIC_RANGE
    st.add(*_box(g0[0], g1[0], g0[1], g1[1], -0.2, 0.0), GROUND_ID, 0.25)
    return st.merged()


# ------------------------------------------------------------------------------------------ traffic


def _body_type(rng: np.random.Generator, body_types: tuple[str, ...]) -> str:
    from .vehicle_params import BODY_TYPE_WEIGHTS

    w = np.array([BODY_TYPE_WEIGHTS.get(n, 0.05) for n in body_types])
    return str(rng.choice(list(body_types), p=w / w.sum()))


def _draw_body(rng: np.random.Generator, body_types: tuple[str, ...]) -> tuple[int, str, float, float]:
    """(seed, body type, length, width) of a new vehicle (the box of ``vehicle_params``, as its mesh's)."""
    from .vehicle_params import vehicle_params

    seed = int(rng.integers(0, 2**31 - 1))
    body_type = _body_type(rng, body_types)
    p = vehicle_params(seed, body_type)
    return seed, body_type, float(p.length), float(p.width)


def _plan(body, path: Path, motion: Motion, t_shift: float, kind: str, speed: float) -> VehiclePlan:
    seed, body_type, length, width = body
    sway = Sway()
    if kind in ("lane", "ego_lane"):
        sway = Sway.draw(np.random.default_rng(np.random.SeedSequence([seed, SWAY_SEED])), SWAY_YAW_RATE)
    return VehiclePlan(-1, seed, body_type, kind == "parked", float(speed), path, motion, float(t_shift), kind,
                       length, width, sway)


def _parked_plan(body, x: float, y: float, yaw: float) -> VehiclePlan:
    return _plan(body, Path((x, y, yaw)), Motion.standstill(), 0.0, "parked", 0.0)


class _Occupancy:
    """The ego's and the accepted vehicles' boxes at every frame time, to keep each new vehicle clear of
    all of them (:func:`boxes_overlap`, every box grown by PLAN_MARGIN on each side)."""

    def __init__(self, times: np.ndarray, ego: np.ndarray):
        self.times, self.ego = times, ego
        self.P = np.empty((64, len(times), 3))
        self.H = np.empty((64, 2))
        self.n = 0
        self.accepted: list[VehiclePlan] = []
        self._append(ego, (EGO_LENGTH / 2, EGO_WIDTH / 2))

    def _append(self, fp: np.ndarray, half) -> None:
        if self.n == len(self.P):
            self.P = np.concatenate([self.P, np.empty_like(self.P)])
            self.H = np.concatenate([self.H, np.empty_like(self.H)])
        self.P[self.n], self.H[self.n] = fp, half
        self.n += 1

    def try_add(self, plan: VehiclePlan) -> bool:
        """Accept ``plan`` when it comes within NEAR_RANGE of the ego during the drive, stays on its path
        (not on the straight continuations beyond its ends) while that near, and stays clear of the ego
        and every accepted vehicle at every frame."""
        fp = np.stack(plan.pose(self.times), axis=-1)
        near = np.hypot(fp[:, 0] - self.ego[:, 0], fp[:, 1] - self.ego[:, 1]) < NEAR_RANGE
        if not near.any():
            return False
        s = plan.motion.s_at(self.times[near] - plan.t_shift)
        if np.any(s < -1.0) or np.any(s > plan.path.length + 1.0):  # off the end of its road near the ego
            return False
        half = np.array([plan.length / 2, plan.width / 2]) + PLAN_MARGIN
        P, H = self.P[:self.n], self.H[:self.n] + PLAN_MARGIN
        dist = np.hypot(P[..., 0] - fp[:, 0], P[..., 1] - fp[:, 1])
        i, f = np.nonzero(dist < np.hypot(H[:, 0], H[:, 1])[:, None] + np.hypot(*half))
        if len(i) and boxes_overlap(P[i, f], H[i], fp[f], half).any():
            return False
        self._append(fp, half - PLAN_MARGIN)
        self.accepted.append(plan)
        return True


def _with_dwell(m: Motion, s_stop: float, dwell: float) -> Motion:
    """``m`` (which halts at ``s_stop``) waiting ``dwell`` seconds there."""
    if dwell <= 0:
        return m
    i = int(np.argmin(np.abs(m.s - s_stop) + (m.v > 0) * 1e9))
    return Motion(np.concatenate([m.t[:i + 1], [m.t[i] + dwell], m.t[i + 1:] + dwell]),
                  np.concatenate([m.s[:i + 1], [m.s[i]], m.s[i + 1:]]),
                  np.concatenate([m.v[:i + 1], [0.0], m.v[i + 1:]]))


def _lane_motion(rng: np.random.Generator, path: Path, entries: list[float]) -> tuple[Motion, float]:
    """A lane's shared motion (t = 0 at s = 0): cruising at 6-13 m/s, slowing for arcs, stopping for 1-4 s
    before some of the junction boxes it enters at arc lengths ``entries``."""
    v = float(rng.uniform(6.0, 13.0))
    stops = [(s - STOP_BACK, float(rng.uniform(1.0, 4.0))) for s in entries if rng.random() < 0.25]
    m = speed_profile(path.length, v, curvature_limits(path, v, LATERAL_ACC, YAW_RATE), stops,
                      float(rng.uniform(0.9, 1.5)), float(rng.uniform(1.3, 2.0)))
    return m, v


def _lane_train(rng: np.random.Generator, occ: _Occupancy, body_types, path: Path, motion: Motion, speed: float,
                kind: str, duration: float, around_ego: bool) -> None:
    """A train of vehicles along ``path``, each following ``motion`` shifted by its own time, 2-8 s
    (plus a car length) apart; with ``around_ego`` the train starts from the ego (shift 0) both ways."""
    lo, hi = -motion.time_at(path.length), duration - motion.time_at(0.0)

    def gap():
        return float(rng.uniform(1.8, 6.0)) + 5.5 / max(speed, 3.0)

    if around_ego:
        shifts = []
        for sign in (-1.0, 1.0):
            tau = sign * gap()
            while lo <= tau <= hi:
                shifts.append(tau)
                tau += sign * gap()
    else:
        shifts, tau = [], lo + float(rng.uniform(0.0, 4.0))
        while tau <= hi:
            shifts.append(tau)
            tau += gap()
    for tau in shifts:
        occ.try_add(_plan(_draw_body(rng, body_types), path, motion, tau, kind, speed))


def _arm_paths(centre: Path, rev: Path, jn: Junction, stubs: list[Path]) -> list[Path]:
    """Centrelines of a junction's four arms (``Junction.arms`` order), each from its box edge outwards."""
    L = centre.length
    return [rev.sub(L - jn.s_in, L - jn.s_in + ARM_LENGTH), centre.sub(jn.s_out, jn.s_out + ARM_LENGTH), *stubs]


def _movement(xs: CrossSection, jn: Junction, arms: list[Path], i: int, j: int, lane: int) -> tuple[Path, float]:
    """The path from arm ``i`` through the junction into arm ``j`` in lane ``lane``, and the arc length of
    its stop point before the box."""
    d = xs.lane(lane)
    inbound = arms[i].sub(0.0, min(120.0, arms[i].length)).offset(d).reversed()
    a_in = jn.arms[i] + np.pi
    turn = int(np.round(wrap_angle(jn.arms[j] - a_in) / (np.pi / 2)))
    o, E = np.array(jn.centre), jn.radius
    start = (o[0] + E * np.cos(jn.arms[i]), o[1] + E * np.sin(jn.arms[i]), a_in)
    box = Path(start, [2 * E], [0.0]) if turn == 0 else Path(start, [E * np.pi / 2], [turn / E])
    out = arms[j].offset(-d)
    return inbound.then(box.offset(-d), tol=1e-3).then(out, tol=1e-3), inbound.length - STOP_BACK


def _cross_traffic(rng: np.random.Generator, occ: _Occupancy, body_types, xs: CrossSection, jn: Junction,
                   arms: list[Path], duration: float) -> None:
    """2-6 vehicles crossing, entering or leaving the route at a junction; each reaches its stop line
    at a drawn time and, to keep clear of the traffic already there, waits at it (or comes later)."""
    moves = [(i, j) for i in range(4) for j in range(4)
             if i != j and (i, j) not in ((0, 1), (1, 0)) and min(arms[i].length, arms[j].length) >= 100.0]
    for _ in range(int(rng.integers(2, 7))):
        i, j = moves[int(rng.integers(len(moves)))]
        turn = int(np.round(wrap_angle(jn.arms[j] - jn.arms[i] - np.pi) / (np.pi / 2)))
        lane = 0 if xs.lanes == 1 or turn > 0 else 1 if turn < 0 else int(rng.integers(0, 2))
        path, s_stop = _movement(xs, jn, arms, i, j, lane)
        v = float(rng.uniform(6.0, 11.0))
        limits = curvature_limits(path, v, LATERAL_ACC, YAW_RATE)
        accel, decel = float(rng.uniform(0.9, 1.5)), float(rng.uniform(1.3, 2.0))
        go = speed_profile(path.length, v, limits, (), accel, decel)
        halt = speed_profile(path.length, v, limits, [(s_stop, 0.0)], accel, decel)
        t_arr = float(rng.uniform(-3.0, duration + 3.0))
        body = _draw_body(rng, body_types)
        for later in (0.0, 2.5, 5.0, 7.5):
            for dwell in (None, 1.0, 3.0, 6.0, 10.0):
                m = go if dwell is None else _with_dwell(halt, s_stop, dwell)
                if occ.try_add(_plan(body, path, m, t_arr + later - m.time_at(s_stop), "cross", v)):
                    break
            else:
                continue
            break


def _offset_arclength(path: Path, d: float, s: float) -> float:
    """Arc length on ``path.offset(d)`` abreast of arc length ``s`` on ``path``."""
    i = int(np.clip(np.searchsorted(path.knots, s, side="right") - 1, 0, len(path) - 1))
    scale = 1.0 - path.curvatures[:i] * d
    return float(np.sum(path.lengths[:i] * scale) + (s - path.knots[i]) * (1.0 - path.curvatures[i] * d))


def _straight(path: Path, s0: float, s1: float) -> bool:
    return bool(np.all(path.curvature(np.linspace(s0, s1, 16)) == 0.0))


def _parking_row(rng: np.random.Generator, occ: _Occupancy, body_types, xs: CrossSection, drive: Path,
                 ranges: list[tuple[float, float]], pending: list) -> None:
    """Parked vehicles along the right of ``drive`` (a road driven one way) over ``ranges`` (its arc
    lengths), bumper to bumper with gaps; now and then a car that will pull out (room in front of it)
    or a long gap that a car will park in, appended to ``pending`` as (kind, drive, row, s, body)."""
    row = drive.offset(-xs.parking)
    density = float(rng.uniform(0.25, 0.65))
    for lo, hi in ranges:
        s, end = _offset_arclength(drive, -xs.parking, lo), _offset_arclength(drive, -xs.parking, hi)
        s += float(rng.uniform(0.0, 6.0))
        while s < end:
            if rng.random() >= density:
                s += float(rng.uniform(3.0, 12.0))
                continue
            body = _draw_body(rng, body_types)
            L = body[2]
            special = rng.random()
            if special < 0.05 and s + L + 18.0 < end and _straight(row, s, s + L + 18.0):
                pending.append(("pull_out", drive, row, s + L / 2, body))
                s += L + float(rng.uniform(15.0, 17.0))
                continue
            if special < 0.09 and s + 26.0 < end and _straight(row, s, s + 26.0):
                G = float(rng.uniform(21.0, 25.0))
                pending.append(("park_in", drive, row, s + G - 1.5 - L / 2, body))
                s += G
                continue
            if s + L > end:
                break
            x, y, psi = (float(v) for v in row.pose(s + L / 2))
            turn = float(np.clip(rng.normal(0.0, 0.03), -0.06, 0.06))
            # Left of the lane's middle as drawn, but never over the kerb on the right.
            reach = body[3] / 2 * np.cos(turn) + L / 2 * abs(np.sin(turn))
            lateral = max(float(rng.normal(0.0, 0.12)), reach + 0.03 - xs.parking_width / 2)
            yaw = psi + turn + (np.pi if rng.random() < 0.1 else 0.0)
            occ.try_add(_parked_plan(body, x - lateral * np.sin(psi), y + lateral * np.cos(psi), yaw))
            s += L + float(rng.uniform(0.6, 3.0))


def _kerb_clear(xs: CrossSection, drive: Path, path: Path, s0: float, s1: float, length: float, width: float) -> bool:
    """Whether a box ``length`` x ``width`` centred on ``path`` over [s0, s1] stays left of the kerb on the right
    of ``drive`` (5 cm to spare): the corners of a car turning about its centre swing out."""
    x, y, yaw = path.pose(np.linspace(s0, s1, 41))
    u = np.stack([np.cos(yaw), np.sin(yaw)], -1)
    n = u[:, ::-1] * [-1.0, 1.0]
    centre = np.stack([x, y], -1)
    corners = np.concatenate([centre + a * length / 2 * u + b * width / 2 * n for a in (-1, 1) for b in (-1, 1)])
    return bool(drive.project(corners)[1].min() >= -(xs.kerb - 0.05))


def _pull_out(rng: np.random.Generator, occ: _Occupancy, xs: CrossSection, drive: Path, row: Path, c: float,
              body, duration: float) -> None:
    """A car parked at ``row.pose(c)`` that pulls out into the outer lane (an S-curve over 11-14 m, longer
    where its corners would swing over the kerb) at a drawn time in the drive and drives on; it stays
    parked when no timing keeps it clear."""
    x, y, yaw = (float(v) for v in row.pose(c))
    x, y = x - 0.25 * np.sin(yaw), y + 0.25 * np.cos(yaw)  # room for the rear to swing out as it turns
    lane = drive.offset(-xs.lane(xs.lanes - 1))
    d_rel = float(lane.project([[x, y]])[1][0])
    X = float(rng.uniform(11.0, 14.0))
    sc = s_curve((x, y, yaw), X, -d_rel)
    while not _kerb_clear(xs, drive, sc, 0.0, sc.length, body[2], body[3]):
        if X > 20.0:
            occ.try_add(_parked_plan(body, x, y, yaw))
            return
        X += 1.0
        sc = s_curve((x, y, yaw), X, -d_rel)
    sj = float(lane.project([sc.end[:2]])[0][0])
    path = sc.then(lane.sub(sj, sj + 2 * ARM_LENGTH), tol=1e-3)
    v = float(rng.uniform(6.0, 10.0))
    m = speed_profile(path.length, v, curvature_limits(path, v, LATERAL_ACC, YAW_RATE), (),
                      float(rng.uniform(0.7, 1.1)), 1.5, v_start=0.0)
    t_go = float(rng.uniform(0.0, max(duration - 2.0, 0.5)))
    for later in (0.0, 1.5, 3.0, 5.0, 8.0):
        if occ.try_add(_plan(body, path, m, t_go + later, "pull_out", v)):
            return
    occ.try_add(_parked_plan(body, x, y, yaw))


def _park_in(rng: np.random.Generator, occ: _Occupancy, xs: CrossSection, drive: Path, row: Path, c: float,
             body, duration: float) -> None:
    """A car that comes along the outer lane and parks forwards into the gap ending at ``row.pose(c)``
    (an S-curve over 9-12 m, longer where its corners would swing over the kerb, then a stop), at a drawn
    time in the drive; left out when no timing fits."""
    X = float(rng.uniform(9.0, 12.0))
    lane = drive.offset(-xs.lane(xs.lanes - 1))
    x, y, _ = row.pose(c)
    d_rel = float(lane.project([[float(x), float(y)]])[1][0])
    while True:
        sa = float(lane.project(row.points(np.array([c - X])))[0][0])
        sc = s_curve(tuple(float(v) for v in lane.pose(sa)), X, d_rel)
        if _kerb_clear(xs, drive, sc, 0.0, sc.length, body[2], body[3]):
            break
        if X > 17.0:
            return
        X += 1.0
    path = lane.sub(sa - ARM_LENGTH, sa).then(sc, tol=1e-3)
    v = float(rng.uniform(6.0, 10.0))
    m = speed_profile(path.length, v, curvature_limits(path, v, LATERAL_ACC, YAW_RATE), (), 1.0,
                      float(rng.uniform(1.2, 1.6)), v_end=0.0)
    t_stop = float(rng.uniform(1.0, max(duration, 1.5)))
    for later in (0.0, -2.0, 2.0, -4.0, 4.0, 6.0):
        if occ.try_add(_plan(body, path, m, t_stop + later - m.t[-1], "park_in", v)):
            return


def _traffic(rng: np.random.Generator, body_types, xs: CrossSection, centre: Path, junctions: list[Junction],
             stubs: dict[int, list[Path]], window: tuple[float, float], ego: tuple, times: np.ndarray,
             duration: float) -> list[VehiclePlan]:
    """Every vehicle of the street, in the order they were accepted: parked ones, the ego's lane, the
    route's other lanes, cars pulling out and parking in, then the junctions' cross traffic."""
    ego_path, ego_motion, ego_lane, ego_poses = ego
    occ = _Occupancy(times, ego_poses)
    rev, L, pending = centre.reversed(), centre.length, []
    lo, hi = window
    route = [(max(a, lo), min(b, hi)) for a, b in _route_ranges(centre, junctions, 6.0) if b > lo and a < hi]
    rows = [(centre, route), (rev, [(L - b, L - a) for a, b in route[::-1]])]
    for jn in junctions:
        for stub in stubs.get(jn.primitive, []):
            end = min(stub.length, STUB_PARKING)
            rows += [(stub, [(6.0, end)]), (stub.reversed(), [(stub.length - end, stub.length - 6.0)])]
    for drive, ranges in rows:
        _parking_row(rng, occ, body_types, xs, drive, ranges, pending)
    _lane_train(rng, occ, body_types, ego_path, ego_motion, float(ego_motion.v.max()), "ego_lane", duration, True)
    n = len(centre)
    same = [centre.offset(-xs.lane(k)) for k in range(xs.lanes) if k != ego_lane]
    onward = [rev.offset(-xs.lane(k)) for k in range(xs.lanes)]
    # Offsets keep the primitives, so a junction's box starts at the same knot index (reversed: n - 1 - j).
    lanes = [(p, [p.knots[jn.primitive] for jn in junctions]) for p in same]
    lanes += [(p, [p.knots[n - 1 - jn.primitive] for jn in junctions]) for p in onward]
    for path, entries in lanes:
        m, v = _lane_motion(rng, path, entries)
        _lane_train(rng, occ, body_types, path, m, v, "lane", duration, False)
    for kind, drive, row, c, body in pending:
        (_pull_out if kind == "pull_out" else _park_in)(rng, occ, xs, drive, row, c, body, duration)
    for jn in junctions:
        if jn.primitive in stubs:
            _cross_traffic(rng, occ, body_types, xs, jn, _arm_paths(centre, rev, jn, stubs[jn.primitive]), duration)
    return [dataclasses.replace(p, track_id=i) for i, p in enumerate(occ.accepted)]


# ------------------------------------------------------------------------------------------- street


def make_street(seed: int, frames: int, rate_hz: float = 10.0, body_types: tuple[str, ...] | None = None) -> Street:
    """Draw a street for a drive of ``frames`` scans at ``rate_hz``.

    Args:
        seed: fixes everything (layout, route, vehicles, speeds).
        frames: number of scans; the route is long enough for the ego's whole drive with ROUTE_BEHIND
            metres behind its start and some 300 m ahead of its end.
        body_types: the procedural body types to draw from (default: all of kitti_io.sim.vehicles).
    """
    if body_types is None:
        from .vehicle_params import BODY_TYPES as body_types
    body_types = tuple(body_types)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x57EE7]))
    duration = frames / rate_hz
    times = np.arange(frames) / rate_hz
    xs = _draw_section(rng)
    v_base = float(rng.uniform(7.0, 13.0))
    centre, kinds, junctions = _draw_route(rng, xs, ROUTE_BEHIND + EGO_SPEED_MAX * duration + 300.0)
    lane, changes = _draw_lane_changes(rng, xs, centre, kinds, v_base)
    ego_path, s_map = _ego_path(centre, xs, lane, changes)
    ego_motion, stopped = _ego_motion(rng, ego_path, s_map, kinds, junctions, v_base)
    ego_sway = Sway.draw(np.random.default_rng(np.random.SeedSequence([seed, SWAY_SEED])), SWAY_YAW_RATE)
    ex, ey, eyaw = ego_sway.pose(ego_path, ego_motion.s_at(times))
    ego_poses = np.stack([ex, ey, eyaw], axis=-1)
    s_c = centre.project(ego_poses[:, :2])[0]
    window = (float(s_c.min() - STATIC_RANGE - 30.0), float(s_c.max() + STATIC_RANGE + 30.0))
    stubs = _stubs(xs, centre, junctions, ego_poses[:, :2])
    static = _static_parts(rng, xs, centre, junctions, stubs, window, ego_poses[:, :2])
    vehicles = _traffic(rng, body_types, xs, centre, junctions, stubs, window,
                        (ego_path, ego_motion, lane, ego_poses), times, duration)
    roads = [centre] + [p for ps in stubs.values() for p in ps]
    street = Street(static, vehicles, ego_path, ego_motion, xs, roads, junctions, ego_sway=ego_sway)
    street.params = _params(street, kinds, s_map, changes, stopped, times)
    return street


def _params(street: Street, kinds: list[str], s_map: np.ndarray, changes: dict, stopped: list[int],
            times: np.ndarray) -> dict:
    """JSON-able description: the cross-section, the route the ego drives during the drive (its pieces
    and their counts), the ego's speeds and yaw rates, and the vehicles by kind. The yaw rates are of
    the ego's poses between frames (the sway included); the lateral acceleration is the path's."""
    xs, path, m = street.section, street.ego_path, street.ego_motion
    s0, s1 = float(m.s_at(times[0])), float(m.s_at(times[-1]))
    driven = [j for j in range(len(kinds)) if s_map[j] <= s1 and s_map[j + 1] >= s0]
    pieces, centre = [], street.roads[0]
    for j in driven:
        L, k = float(centre.lengths[j]), float(centre.curvatures[j])
        kind = kinds[j]
        if kind == "junction":
            kind = {0: "straight across", 1: "turn left", -1: "turn right"}[int(np.sign(k))]
        pieces.append({"kind": kind, "length": round(L, 2), "radius": round(1 / abs(k), 2) if k else None,
                       "ego_stops": j in stopped, "lane_change": j in changes})
    v = m.v_at(times)
    s_t = m.s_at(times)
    kappa = path.curvature(s_t)
    yaw_rate = np.diff(np.unwrap(street.ego_state(times)[2])) / np.diff(times)  # sway included
    junction = [p for p in pieces if p["kind"] in ("straight across", "turn left", "turn right")]
    kinds_count: dict[str, int] = {}
    for p in street.vehicles:
        kinds_count[p.kind] = kinds_count.get(p.kind, 0) + 1
    return {
        "lane_width": xs.lane_width, "lanes_per_direction": xs.lanes, "kerb_height": xs.kerb_height,
        "pavement_width": xs.pavement_width, "parking_lane_width": xs.parking_width,
        "route_length": round(float(centre.length), 2), "ego_distance": round(s1 - s0, 2),
        "ego_speed_min": round(float(v.min()), 3), "ego_speed_max": round(float(v.max()), 3),
        "ego_speed_mean": round(float(v.mean()), 3),
        "ego_max_yaw_rate_deg_s": round(float(np.degrees(np.max(np.abs(yaw_rate)))), 3) if len(yaw_rate) else 0.0,
        "ego_max_lateral_acc": round(float(np.max(v * v * np.abs(kappa))), 3),
        "ego_sway": {"amplitude": [round(a, 4) for a in street.ego_sway.amplitude],
                     "wavelength": [round(w, 2) for w in street.ego_sway.wavelength]},
        "ego_yaw_rate_rms_deg_s": round(float(np.degrees(np.sqrt(np.mean(yaw_rate ** 2)))), 3) if len(yaw_rate) else 0.0,
        "intersections": len(junction), "turns_left": sum(p["kind"] == "turn left" for p in pieces),
        "turns_right": sum(p["kind"] == "turn right" for p in pieces),
        "straight_across": sum(p["kind"] == "straight across" for p in pieces),
        "bends": sum(p["kind"] == "bend" for p in pieces), "lane_changes": sum(p["lane_change"] for p in pieces),
        "ego_stops": sum(p["ego_stops"] for p in pieces), "route": pieces,
        "vehicles": len(street.vehicles), "vehicles_by_kind": dict(sorted(kinds_count.items())),
    }
