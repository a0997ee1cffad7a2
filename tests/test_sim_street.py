"""The simulator's road model and streets (kitti_io.sim.road, kitti_io.sim.street): paths against hand-computed
circles, parallel lane offsets, speed profiles within their limits, the ego's yaw rate and lateral
acceleration over whole drives, no two vehicles (or a vehicle and the ego) ever touching, no vehicle in
static geometry, open junctions with rounded corners and built-up stubs, determinism, and vehicles that
turn relative to the ego between frames."""
from functools import lru_cache

import numpy as np
import pytest

from kitti_io.sim.road import Motion, Path, Sway, curvature_limits, s_curve, speed_profile, wrap_angle
from kitti_io.sim.street import (
    BUILDING_ID,
    CLUTTER_ID,
    EGO_LENGTH,
    EGO_WIDTH,
    KERB_ID,
    LATERAL_ACC,
    YAW_RATE,
    make_street,
)

RATE = 10.0
SEEDS = (0, 1, 3, 4)  # 100-frame streets: straights, a bend, a left turn with a lane change, a right turn


@lru_cache(maxsize=None)
def street(seed: int, frames: int = 100):
    return make_street(seed, frames, RATE)


# ------------------------------------------------------------------------------------------ paths


def test_straight_then_arc_is_the_hand_computed_circle():
    x0, y0, a0, R = 1.0, 2.0, 0.3, 25.0
    p = Path((x0, y0, a0), [10.0, R * np.pi / 2, 5.0], [0.0, 1 / R, 0.0])
    assert p.length == pytest.approx(10 + R * np.pi / 2 + 5)
    s = np.linspace(0, 10, 7)
    x, y, yaw = p.pose(s)
    np.testing.assert_allclose(np.stack([x, y, yaw], 1), np.stack([x0 + s * np.cos(a0), y0 + s * np.sin(a0),
                                                                  np.full_like(s, a0)], 1), atol=1e-12)
    # The arc: centre R to the left of the straight's end, the point at angle yaw - pi/2 about it.
    ex, ey = x0 + 10 * np.cos(a0), y0 + 10 * np.sin(a0)
    cx, cy = ex - R * np.sin(a0), ey + R * np.cos(a0)
    s = np.linspace(10, 10 + R * np.pi / 2, 13)
    x, y, yaw = p.pose(s)
    want_yaw = a0 + (s - 10) / R
    np.testing.assert_allclose(yaw, want_yaw, atol=1e-12)
    np.testing.assert_allclose(x, cx + R * np.sin(want_yaw), atol=1e-9)
    np.testing.assert_allclose(y, cy - R * np.cos(want_yaw), atol=1e-9)
    np.testing.assert_allclose(np.hypot(x - cx, y - cy), R, atol=1e-9)
    # After a quarter turn the last straight heads a0 + pi/2; beyond the ends the path goes straight on.
    x, y, yaw = p.pose(p.length + 3.0)
    xe, ye, ya = p.end
    assert ya == pytest.approx(a0 + np.pi / 2)
    assert (x, y, yaw) == pytest.approx((xe + 3 * np.cos(ya), ye + 3 * np.sin(ya), ya))
    assert p.pose(-2.0) == pytest.approx((x0 - 2 * np.cos(a0), y0 - 2 * np.sin(a0), a0))
    # A right turn (negative curvature): the centre lies to the right, yaw decreases.
    q = Path((0.0, 0.0, 0.0), [R * np.pi / 2], [-1 / R])
    assert q.pose(R * np.pi / 2) == pytest.approx((R, -R, -np.pi / 2))
    assert q.pose(R * np.pi / 4) == pytest.approx((R * np.sin(np.pi / 4), -R * (1 - np.cos(np.pi / 4)), -np.pi / 4))


def test_offset_paths_are_parallel_to_the_centreline():
    c = Path((5.0, -3.0, 1.0), [20.0, 30.0, 15.0, 40.0, 10.0], [0.0, 1 / 40.0, 0.0, -1 / 12.0, 0.0])
    s = np.linspace(0, c.length, 997)
    for d in (-4.95, -1.65, 1.65, 3.3):
        o = c.offset(d)
        sq = np.linspace(0, o.length, 1001)
        pts = o.points(sq)
        s_c, d_c, dist = c.project(pts)
        np.testing.assert_allclose(dist, abs(d), atol=1e-9)
        np.testing.assert_allclose(d_c, d, atol=1e-9)
        # Same heading as the centreline abreast, and the centreline point plus d along its left normal.
        x, y, yaw = c.pose(s_c)
        np.testing.assert_allclose(wrap_angle(o.pose(sq)[2] - yaw), 0, atol=1e-9)
        np.testing.assert_allclose(pts, np.stack([x - d * np.sin(yaw), y + d * np.cos(yaw)], 1), atol=1e-9)
        # Arc lengths scale with the radius: (1 - k d) per primitive.
        np.testing.assert_allclose(o.lengths, c.lengths * (1 - c.curvatures * d), atol=1e-12)
    # Reversed: the same points the other way round, heading turned by pi.
    r = c.reversed()
    x, y, yaw = c.pose(s)
    xr, yr, yawr = r.pose(c.length - s)
    np.testing.assert_allclose(np.stack([xr, yr], 1), np.stack([x, y], 1), atol=1e-9)
    np.testing.assert_allclose(wrap_angle(yawr - yaw - np.pi), 0, atol=1e-9)
    # A sub-path is the same curve from its start.
    sub = c.sub(12.0, 70.0)
    np.testing.assert_allclose(np.stack(sub.pose(np.linspace(0, 58, 50)), 1),
                               np.stack(c.pose(np.linspace(12, 70, 50)), 1), atol=1e-9)
    with pytest.raises(ValueError):
        c.offset(-12.5)  # beyond the centre of the 12 m right arc


def test_s_curve_shifts_sideways_and_ends_parallel():
    sc = s_curve((10.0, 5.0, np.pi / 2), 40.0, -3.3)
    x, y, yaw = sc.end
    assert (x, y) == pytest.approx((10.0 + 3.3, 5.0 + 40.0))
    assert wrap_angle(yaw - np.pi / 2) == pytest.approx(0, abs=1e-12)
    lateral = sc.points(np.linspace(0, sc.length, 200))[:, 0] - 10.0
    assert np.all(np.diff(lateral) >= -1e-12) and lateral.max() == pytest.approx(3.3)


def test_sway_on_a_straight_is_the_hand_written_sine():
    """Along the x axis a sway of one component puts the car at y = a sin(2 pi s / L + phi), heading
    atan(a w cos(w s + phi)); no sway leaves the path's poses as they were."""
    path = Path((0.0, 0.0, 0.0), [500.0], [0.0])
    s = np.linspace(0.0, 400.0, 801)
    a, L, phi = 0.12, 40.0, 0.3
    x, y, yaw = Sway((a,), (L,), (phi,)).pose(path, s)
    w = 2 * np.pi / L
    np.testing.assert_allclose(x, s, atol=1e-12)
    np.testing.assert_allclose(y, a * np.sin(w * s + phi), atol=1e-12)
    np.testing.assert_allclose(yaw, np.arctan(a * w * np.cos(w * s + phi)), atol=1e-12)
    for got, want in zip(Sway().pose(path, s), path.pose(s)):
        np.testing.assert_array_equal(got, want)


def test_sway_on_an_arc_points_along_its_own_curve():
    """On a left arc of radius 20 m the swayed car is 20 - d(s) from the centre (left is inwards), and its
    heading is the direction of the finite-difference tangent of its own positions."""
    R = 20.0
    path = Path((0.0, 0.0, 0.0), [R * np.pi], [1.0 / R])
    sway = Sway((0.1, 0.05), (25.0, 31.0), (0.0, 1.0))
    s = np.linspace(1.0, R * np.pi - 1.0, 20001)
    x, y, yaw = sway.pose(path, s)
    d = sway.offset(s)[0]
    np.testing.assert_allclose(np.hypot(x, y - R), R - d, atol=1e-9)  # the arc's centre is (0, R)
    tangent = np.arctan2(np.gradient(y, s), np.gradient(x, s))
    np.testing.assert_allclose(wrap_angle(tangent - yaw)[1:-1], 0.0, atol=1e-6)


def test_sway_draw_gives_the_asked_yaw_rate():
    """On a straight at 10 m/s the sway's yaw rate (finite differences of the heading over 50 km, long
    against the beat of the two components) has the RMS that Sway.draw was asked for, when no amplitude
    reaches the cap."""
    rng = np.random.default_rng(3)
    path = Path((0.0, 0.0, 0.0), [60000.0], [0.0])
    s = np.arange(0.0, 50000.0, 0.05)
    for _ in range(5):
        sway = Sway.draw(rng, np.radians(1.0), wavelengths=(25.0, 40.0))
        assert max(sway.amplitude) < 0.15
        yaw = sway.pose(path, s)[2]
        rate = np.diff(yaw) / 0.05 * 10.0  # rad/m times 10 m/s
        assert np.degrees(np.sqrt(np.mean(rate ** 2))) == pytest.approx(1.0, rel=0.03)


def test_speed_profile_keeps_its_limits_and_stops():
    path = Path((0.0, 0.0, 0.0), [60.0, 15.0 * np.pi / 2, 80.0], [0.0, -1 / 15.0, 0.0])
    limits = curvature_limits(path, 12.0, 2.5, np.radians(30))
    v_turn = min(np.sqrt(2.5 * 15), np.radians(30) * 15)
    assert limits == [pytest.approx((60.0, 60 + 15 * np.pi / 2, v_turn))]
    m = speed_profile(path.length, 12.0, limits, stops=[(120.0, 3.0)], accel=1.2, decel=1.8, v_start=4.0)
    t = np.linspace(m.t[0] - 1, m.t[-1] + 1, 20001)
    s, v, a = m.s_at(t), m.v_at(t), m.a_at(t)
    assert np.all(np.diff(s) >= -1e-9) and v.max() <= 12.0 + 1e-9 and v[0] == pytest.approx(4.0)
    in_arc = (s >= 60.0) & (s <= 60 + 15 * np.pi / 2)
    assert v[in_arc].max() <= v_turn + 1e-9
    assert a.max() <= 1.2 + 1e-9 and a.min() >= -1.8 - 1e-9
    np.testing.assert_allclose(np.gradient(s, t), v, atol=2e-2)  # v is ds/dt
    # It halts at s = 120 for 3 s: from first arrival to leaving.
    t_arr = m.time_at(120.0)
    assert m.s_at(t_arr) == pytest.approx(120.0) and m.v_at(t_arr) == pytest.approx(0.0, abs=1e-9)
    assert m.s_at(t_arr + 2.99) == pytest.approx(120.0) and m.s_at(t_arr + 3.2) > 120.0
    assert m.shifted(5.0).s_at(t_arr + 5.0) == pytest.approx(120.0)
    assert Motion.standstill(7.0).s_at(np.array([-100.0, 0.0, 1e4])).tolist() == [7.0, 7.0, 7.0]


# ----------------------------------------------------------------------------------------- streets


def _ego_kinematics(st, duration, dt=0.01):
    t = np.arange(0.0, duration, dt)
    x, y, yaw = st.ego_state(t)
    vx, vy = np.gradient(x, dt), np.gradient(y, dt)
    ax, ay = np.gradient(vx, dt), np.gradient(vy, dt)
    speed = np.hypot(vx, vy)
    lateral = np.abs(vx * ay - vy * ax) / np.maximum(speed, 1e-6)
    yaw_rate = np.abs(np.diff(np.unwrap(yaw))) / dt
    return speed, lateral, yaw_rate, wrap_angle(np.arctan2(vy, vx) - yaw), t


def test_ego_turns_within_city_bounds():
    """Over a 300-frame drive of several seeds, from finite differences of the ego's positions and yaws:
    speed 0-15 m/s, lateral acceleration <= 2.5 m/s^2 and yaw rate <= 30 deg/s from the path, plus at most
    what the lane-keeping sway adds (v^2 sum a w^2 and v sum a w^2, w = 2 pi / wavelength, at v = 15 m/s),
    heading along the motion."""
    peak_yaw_rate = []
    for seed in (0, 1, 3, 4, 7):
        st = street(seed, 300)
        speed, lateral, yaw_rate, slip, t = _ego_kinematics(st, 30.0)
        sw = st.ego_sway
        curv = sum(a * (2 * np.pi / w) ** 2 for a, w in zip(sw.amplitude, sw.wavelength))  # peak |d''|
        assert 0 < curv < 0.01
        assert speed.max() <= 15.0 + 1e-3 and speed.min() >= 0.0
        assert lateral.max() <= (LATERAL_ACC + 15.0 ** 2 * curv) * 1.02 + 0.02, seed  # finite differences
        assert yaw_rate.max() <= (YAW_RATE + 15.0 * curv) * 1.02 + 1e-6, seed
        moving = speed[1:-1] > 0.5  # (the ends have one-sided differences)
        assert np.abs(slip[1:-1][moving]).max() < 1e-3  # the car points where it goes
        p = st.params
        assert p["ego_max_lateral_acc"] <= LATERAL_ACC + 1e-9
        assert p["ego_max_yaw_rate_deg_s"] == pytest.approx(np.degrees(yaw_rate[::10].max()), abs=1.0)
        peak_yaw_rate.append(np.degrees(yaw_rate.max()))
    # The drives do turn like a KITTI City drive: 20-30 deg/s at intersections.
    assert max(peak_yaw_rate) > 20.0, peak_yaw_rate


def test_routes_have_turns_bends_intersections_and_lane_changes():
    totals = {k: 0 for k in ("turns_left", "turns_right", "straight_across", "bends", "lane_changes", "ego_stops")}
    for seed in range(8):
        p = street(seed, 300).params
        for k in totals:
            totals[k] += p[k]
        assert p["intersections"] == p["turns_left"] + p["turns_right"] + p["straight_across"]
        for piece in p["route"]:
            if piece["kind"] == "bend":
                assert 40.0 <= piece["radius"] <= 300.0
            if piece["kind"].startswith("turn"):
                assert 8.0 < piece["radius"] < 20.0
    assert all(v > 0 for v in totals.values()), totals


def _rect(x, y, yaw, length, width, margin):
    from shapely.geometry import Polygon

    c, s = np.cos(yaw), np.sin(yaw)
    corners = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * [length / 2 + margin, width / 2 + margin]
    return Polygon(corners @ np.array([[c, s], [-s, c]]) + [x, y])


@pytest.mark.parametrize("seed", SEEDS)
def test_no_two_vehicles_and_no_vehicle_and_the_ego_ever_touch(seed):
    """Every frame of a 100-frame street: the ground-plane boxes (grown by 0.1 m each side) of every pair of
    vehicles and of each vehicle and the ego are disjoint (shapely, independent of the street's own test)."""
    from shapely import STRtree

    st = street(seed)
    assert len(st.vehicles) > 30 and [v.track_id for v in st.vehicles] == list(range(len(st.vehicles)))
    for t in np.arange(100) / RATE:
        polys = [_rect(*v.pose(t), v.length, v.width, 0.1) for v in st.vehicles]
        x, y, yaw = st.ego_state(t)
        polys.append(_rect(x, y, yaw, EGO_LENGTH, EGO_WIDTH, 0.1))
        a, b = STRtree(polys).query(polys, predicate="intersects")
        pairs = [(i, j) for i, j in zip(a, b) if i < j]
        assert pairs == [], (t, pairs[:3])


def _occupancy(st, ids):
    """points (N, 3) -> (N,) bool, inside a closed static mesh of the object ids ``ids``: an odd number of
    crossings on the vertical ray up from the point (abutting buildings share vertical end caps, which a
    vertical ray never runs through, unlike Open3D's randomly directed occupancy rays)."""
    import open3d as o3d

    rc = o3d.t.geometry.RaycastingScene()
    for part in st.static:
        if part.object_id in ids:
            rc.add_triangles(o3d.core.Tensor(part.vertices.astype(np.float32)),
                             o3d.core.Tensor(part.triangles.astype(np.uint32)))

    def inside(p):
        p = np.asarray(p, dtype=np.float32) + np.float32([1.3e-4, 0.7e-4, 0.0])
        rays = np.hstack([p, np.tile(np.float32([0, 0, 1]), (len(p), 1))])
        ids = rc.list_intersections(o3d.core.Tensor(rays))["ray_ids"].numpy()
        return np.bincount(ids, minlength=len(p)) % 2 == 1

    return inside


@pytest.mark.parametrize("seed", SEEDS[:2])
def test_no_vehicle_stands_in_a_kerb_a_building_or_a_pole(seed):
    st = street(seed)
    low, high = _occupancy(st, {KERB_ID, BUILDING_ID}), _occupancy(st, {BUILDING_ID, CLUTTER_ID})
    u, w = np.meshgrid(np.linspace(-0.48, 0.48, 7), np.linspace(-0.45, 0.45, 4))
    grid = np.stack([u.ravel(), w.ravel()], 1)
    pts = []
    for t in np.arange(0, 100, 5) / RATE:
        ex, ey, _ = st.ego_state(t)
        for v in st.vehicles:
            x, y, yaw = v.pose(t)
            if np.hypot(x - ex, y - ey) < 80:
                c, s = np.cos(yaw), np.sin(yaw)
                q = grid * [v.length, v.width]
                pts.append(np.stack([x + c * q[:, 0] - s * q[:, 1], y + s * q[:, 0] + c * q[:, 1]], 1))
    pts = np.concatenate(pts)
    assert len(pts) > 1000
    for occ, z in ((low, 0.05), (high, 0.8)):
        inside = occ(np.hstack([pts, np.full((len(pts), 1), z)]))
        assert inside.sum() == 0, pts[inside][:5]


def test_junctions_are_open_with_rounded_corners_and_built_up_stubs():
    st = street(1)  # a left turn and a straight-across junction during the drive
    xs = st.section
    low, bld = _occupancy(st, {KERB_ID, BUILDING_ID}), _occupancy(st, {BUILDING_ID})
    ex, ey, _ = st.ego_state(np.arange(100) / RATE)
    seen = [jn for jn in st.junctions if np.hypot(ex - jn.centre[0], ey - jn.centre[1]).min() < 60]
    assert seen
    for jn in seen:
        o, E, rc = np.array(jn.centre), jn.radius, jn.radius - xs.kerb
        h = jn.heading
        R = np.array([[np.cos(h), -np.sin(h)], [np.sin(h), np.cos(h)]])
        u, w = np.meshgrid(np.linspace(-E, E, 41), np.linspace(-E, E, 41))
        local = np.stack([u.ravel(), w.ravel()], 1)
        corner_d = np.min([np.hypot(local[:, 0] - sx * E, local[:, 1] - sy * E) for sx in (-1, 1) for sy in (-1, 1)], 0)
        road = local[corner_d > rc + 0.1] @ R.T + o  # the box minus the four quarter discs of the corners
        assert not low(np.hstack([road, np.full((len(road), 1), 0.05)])).any()
        # The corners: pavement just inside each kerb arc.
        ring = np.array([[sx * (E - (rc - 0.3) / np.sqrt(2)), sy * (E - (rc - 0.3) / np.sqrt(2))]
                         for sx in (-1, 1) for sy in (-1, 1)]) @ R.T + o
        assert low(np.hstack([ring, np.full((4, 1), 0.05)])).all()
    # Buildings line the stubs: a point 4 m behind the deepest building front is inside one, mostly.
    inside, total = 0, 0
    for stub in st.roads[1:]:
        s = np.arange(10.0, min(stub.length, 90.0), 2.0)
        x, y, yaw = stub.pose(s)
        if np.hypot(x[:, None] - ex, y[:, None] - ey).min() > 60:
            continue
        for side in (-1, 1):
            d = side * (xs.kerb + xs.pavement_width + 2.5 + 4.0)
            p = np.stack([x - d * np.sin(yaw), y + d * np.cos(yaw), np.full_like(x, 3.0)], 1)
            inside, total = inside + bld(p).sum(), total + len(p)
    assert total > 50 and inside / total > 0.5, (inside, total)


def test_vehicles_follow_their_paths_and_parked_ones_stand_still():
    st = street(1)
    t = np.arange(0.0, 10.0, 0.05)
    kinds = set()
    for v in st.vehicles:
        x, y, yaw = v.pose(t)
        kinds.add(v.kind)
        if v.parked:
            assert np.ptp(x) == 0 and np.ptp(y) == 0 and np.ptp(yaw) == 0 and v.speed == 0
            continue
        vx, vy = np.gradient(x, t), np.gradient(y, t)
        moving = np.hypot(vx, vy) > 0.5
        # The yaw follows the direction of motion (the path tangent).
        assert np.abs(wrap_angle(np.arctan2(vy, vx) - yaw)[moving]).max() < 0.02, v.kind
        assert np.hypot(vx, vy).max() <= 15.0
    assert {"parked", "lane", "ego_lane", "cross", "pull_out", "park_in"} <= kinds, kinds


def test_parked_share_like_a_city_drive():
    """About half to two thirds of the vehicles within 80 m are parked (frame by frame, over 4 streets)."""
    parked = total = 0
    for seed in SEEDS:
        st = street(seed)
        for t in np.arange(0, 100, 10) / RATE:
            ex, ey, _ = st.ego_state(t)
            for v in st.vehicles:
                x, y, _ = v.pose(t)
                if np.hypot(x - ex, y - ey) <= 80:
                    parked, total = parked + v.parked, total + 1
    assert 0.45 <= parked / total <= 0.8, (parked, total)


def test_same_seed_same_street_other_seed_another():
    a, b = make_street(11, 40, RATE), make_street(11, 40, RATE)
    assert a.params == b.params
    assert [(v.seed, v.body_type, v.kind, v.t_shift) for v in a.vehicles] == \
           [(v.seed, v.body_type, v.kind, v.t_shift) for v in b.vehicles]
    t = np.arange(40) / RATE
    for va, vb in zip(a.vehicles, b.vehicles):
        assert np.array_equal(np.stack(va.pose(t)), np.stack(vb.pose(t)))
    assert len(a.static) == len(b.static) <= 4  # merged: one mesh per object id
    for pa, pb in zip(a.static, b.static):
        assert np.array_equal(pa.vertices, pb.vertices) and np.array_equal(pa.triangles, pb.triangles)
    np.testing.assert_array_equal(a.ego_pose(2.5), b.ego_pose(2.5))
    c = make_street(12, 40, RATE)
    assert c.params != a.params


def _relative_yaw_changes(st, frames, max_range=40.0):
    """|change of (vehicle yaw - ego yaw)| between adjacent frames, degrees, for vehicles within range in both."""
    t = np.arange(frames) / RATE
    ex, ey, eyaw = st.ego_state(t)
    out = []
    for v in st.vehicles:
        x, y, yaw = v.pose(t)
        near = np.hypot(x - ex, y - ey) <= max_range
        d = np.degrees(np.abs(wrap_angle(np.diff(wrap_angle(yaw - eyaw)))))
        out.append(d[near[1:] & near[:-1]])
    return np.concatenate(out)


def _describe(a):
    q = np.quantile(a, [0.25, 0.5, 0.75, 0.9, 0.99])
    return (f"{len(a)} pairs, |relative yaw| quantiles 25/50/75/90/99%: {np.round(q, 2).tolist()} deg, "
            f"exact zeros {np.mean(a < 1e-9):.0%}, > 0.5 deg {np.mean(a > 0.5):.0%}")


def _sim_relative_yaw():
    return np.concatenate([_relative_yaw_changes(street(seed), 100) for seed in SEEDS + (5, 6, 7)])


def test_vehicles_rotate_relative_to_the_ego_between_frames():
    """Adjacent-frame pairs of vehicles within 40 m over seven 100-frame streets: the relative yaw (in the
    ego's frame) changes by more than 0.5 deg in a substantial share of them (on the straight street with
    straight traffic of simulator version 2 it never did, bar the odd parked car's noise)."""
    sim = _sim_relative_yaw()
    print("\nsimulated:", _describe(sim))
    assert np.mean(sim > 0.5) > 0.25 and np.quantile(sim, 0.9) > 1.0


def test_relative_yaw_against_the_real_tracking_labels(kitti_sample):
    """The real tracking 0000 labels (ego-relative already: the change of rotation_y between adjacent frames
    of a track, cars, vans and trucks within 40 m): the simulated drives' 90% quantile of the change is of
    the same size. The real labels also carry annotation noise, so they have almost no exact zeros."""
    rows = [line.split() for line in (kitti_sample / "tracking/training/label_02/0000.txt").read_text().splitlines()]
    tracks = {}
    for r in rows:
        if r[2] in ("Car", "Van", "Truck"):
            tracks.setdefault(int(r[1]), {})[int(r[0])] = (float(r[16]), np.hypot(float(r[13]), float(r[15])))
    real = np.array([np.degrees(abs(wrap_angle(fr[f + 1][0] - fr[f][0]))) for fr in tracks.values() for f in fr
                     if f + 1 in fr and fr[f][1] <= 40 and fr[f + 1][1] <= 40])
    sim = _sim_relative_yaw()
    print("\nreal tracking 0000:", _describe(real), "\nsimulated:", _describe(sim))
    assert len(real) > 100
    assert 0.5 < np.quantile(sim, 0.9) / np.quantile(real, 0.9) < 2.0
