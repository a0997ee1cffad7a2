"""The traffic of a street: parked and moving vehicles, their paths and timings (:func:`traffic`), and
the overlap checks that keep them apart (:func:`boxes_overlap`, :class:`_Occupancy`).

World frame: east-north-up metres, the ground at z = 0, yaw counter-clockwise from +x (see
:mod:`kitti_io.sim.road`); a vehicle's pose is its bottom centre's (x, y, yaw). Traffic drives on the right.

Vehicles (:class:`~kitti_io.sim.street_parts.VehiclePlan`): parked ones in the parking lanes of every road
near the drive; moving ones in every lane of the route in both directions (each lane a train of vehicles
sharing one speed profile, time-shifted, so that they turn where the route turns); vehicles crossing,
entering and leaving the route at junctions (yielding by waiting at the stop line); a few pulling out of a
parking place or parking in. Vehicles are kept apart by construction (time gaps in a lane, concentric turning
arcs, waiting), and each candidate is checked against the ego and every vehicle accepted before it at
every frame of the drive (:func:`boxes_overlap` with :data:`PLAN_MARGIN`); a candidate that would touch one
is given another timing or left out. Paths and speeds keep the lateral acceleration within
:data:`~kitti_io.sim.street_parts.LATERAL_ACC` and the yaw rate within
:data:`~kitti_io.sim.street_parts.YAW_RATE`. Everything is drawn from the generator
:func:`kitti_io.sim.street.make_street` passes in (the lane traffic's sways from their own generators).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .road import Motion, Path, Sway, curvature_limits, s_curve, speed_profile, wrap_angle
from .street_parts import (
    EGO_LENGTH,
    EGO_WIDTH,
    LATERAL_ACC,
    STOP_BACK,
    SWAY_SEED,
    SWAY_YAW_RATE,
    YAW_RATE,
    CrossSection,
    Junction,
    VehiclePlan,
    route_ranges,
)

__all__ = ["PLAN_MARGIN", "NEAR_RANGE", "ARM_LENGTH", "STUB_PARKING", "boxes_overlap", "traffic"]

PLAN_MARGIN = 0.2  # metres added to every side of every box when keeping vehicles apart
NEAR_RANGE = 130.0  # vehicles never this close to the ego during the drive are left out
ARM_LENGTH = 150.0  # how far traffic is followed along an arm of a junction
STUB_PARKING = 100.0  # cars park along the first metres of a stub (farther down, buildings hide them)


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


def traffic(rng: np.random.Generator, body_types, xs: CrossSection, centre: Path, junctions: list[Junction],
            stubs: dict[int, list[Path]], window: tuple[float, float], ego: tuple, times: np.ndarray,
            duration: float) -> list[VehiclePlan]:
    """Every vehicle of the street, in the order they were accepted: parked ones, the ego's lane, the
    route's other lanes, cars pulling out and parking in, then the junctions' cross traffic."""
    ego_path, ego_motion, ego_lane, ego_poses = ego
    occ = _Occupancy(times, ego_poses)
    rev, L, pending = centre.reversed(), centre.length, []
    lo, hi = window
    route = [(max(a, lo), min(b, hi)) for a, b in route_ranges(centre, junctions, 6.0) if b > lo and a < hi]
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
