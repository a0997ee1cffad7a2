"""An urban street network for simulated drives: the ego's route, cross streets and drive, and the street as a
whole (:func:`make_street`, :class:`Street`).

Modules: this one draws the route, the cross streets and the ego's drive, and puts the street together;
:mod:`kitti_io.sim.street_geometry` holds the static geometry swept along the roads,
:mod:`kitti_io.sim.traffic` the vehicles and their planning (with the overlap checks), and
:mod:`kitti_io.sim.street_parts` the dataclasses and constants the three share. Every name of ``__all__``
is importable from here, the public import path, wherever it is defined.

World frame: east-north-up metres, the ground at z = 0, yaw counter-clockwise from +x (see
:mod:`kitti_io.sim.road`). The ego's *route* is a chain of straights, gentle bends (radius 40-300 m) and
intersections (:class:`Junction`: straight across, or a 90 degree turn left or right whose centreline radius
is the junction's half-size, so that every lane turns on an arc concentric with the rounded kerb corners).
The route's heading stays within 90 degrees of its start, so it never comes back on itself. Every
junction has four arms: the route's two and two *stubs* of the cross street (straights up to
:data:`STUB_LENGTH`, cut short where they would run into another road).

Cross-section of every road (:class:`CrossSection`), from the centreline outwards on each side: one or
two driving lanes, a parking lane, a kerb, the pavement with poles and trees, then building fronts
(:mod:`kitti_io.sim.street_geometry`). Traffic drives on the right (:mod:`kitti_io.sim.traffic`). The ego
drives its route in a lane (changing lanes now and then on two-lane roads), slowing into turns so that
its lateral acceleration stays within :data:`LATERAL_ACC` and its yaw rate within :data:`YAW_RATE`, and
stopping at some junctions; its velodyne sits :data:`~kitti_io.sim.hdl64e.KITTI_VELODYNE_HEIGHT` above the
road. Everything is drawn from one ``numpy`` generator seeded by the caller, so (seed, frames, rate) fix
the street.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .hdl64e import KITTI_VELODYNE_HEIGHT, sensor_pose
from .road import Motion, Path, Sway, curvature_limits, s_curve, speed_profile
from .street_geometry import static_parts
from .street_parts import (
    BUILDING_ID,
    CLUTTER_ID,
    EGO_LENGTH,
    EGO_WIDTH,
    GROUND_ID,
    KERB_ID,
    LATERAL_ACC,
    STATIC_RANGE,
    STOP_BACK,
    SWAY_SEED,
    SWAY_YAW_RATE,
    VEHICLE_ID_BASE,
    YAW_RATE,
    CrossSection,
    Junction,
    StaticPart,
    VehiclePlan,
)
from .traffic import ARM_LENGTH, NEAR_RANGE, PLAN_MARGIN, STUB_PARKING, boxes_overlap, traffic

__all__ = [
    # street_parts
    "GROUND_ID", "KERB_ID", "BUILDING_ID", "CLUTTER_ID", "VEHICLE_ID_BASE", "EGO_LENGTH", "EGO_WIDTH",
    "LATERAL_ACC", "YAW_RATE", "STATIC_RANGE", "STOP_BACK", "SWAY_YAW_RATE", "SWAY_SEED",
    "StaticPart", "CrossSection", "Junction", "VehiclePlan",
    # traffic
    "PLAN_MARGIN", "NEAR_RANGE", "ARM_LENGTH", "STUB_PARKING", "boxes_overlap",
    # here
    "EGO_SPEED_MAX", "ROUTE_BEHIND", "STUB_LENGTH", "Street", "make_street",
]

EGO_SPEED_MAX = 15.0
ROUTE_BEHIND = 160.0  # metres of route before the ego's start
STUB_LENGTH = 200.0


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
    static = static_parts(rng, xs, centre, junctions, stubs, window, ego_poses[:, :2])
    vehicles = traffic(rng, body_types, xs, centre, junctions, stubs, window,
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
        "ego_yaw_rate_rms_deg_s": (round(float(np.degrees(np.sqrt(np.mean(yaw_rate ** 2)))), 3) if len(yaw_rate)
                                   else 0.0),
        "intersections": len(junction), "turns_left": sum(p["kind"] == "turn left" for p in pieces),
        "turns_right": sum(p["kind"] == "turn right" for p in pieces),
        "straight_across": sum(p["kind"] == "straight across" for p in pieces),
        "bends": sum(p["kind"] == "bend" for p in pieces), "lane_changes": sum(p["lane_change"] for p in pieces),
        "ego_stops": sum(p["ego_stops"] for p in pieces), "route": pieces,
        "vehicles": len(street.vehicles), "vehicles_by_kind": dict(sorted(kinds_count.items())),
    }
