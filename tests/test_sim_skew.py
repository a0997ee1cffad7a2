"""Tests for the rolling-shutter (skewed) sweep: kitti_io.sim.moving_scene and HDL64E.scan_timed.

Expected values come from independent computations: meshes placed in a static scene by hand (brute
force), signed distances to boxes, and the crossing times of the sweep solved by bisection.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from kitti_io.boxes import Box, yaw_matrix
from kitti_io.sim.hdl64e import HDL64E
from kitti_io.sim.moving_scene import MovingScene, planar_pose, pose_series
from kitti_io.sim.scene import Scene, box_mesh, ground_plane_mesh


def linear_pose(x0, v, yaw0=0.0, yaw_rate=0.0):
    """Pose function: local origin at x0 + v t (world), yaw yaw0 + yaw_rate t."""
    x0, v = np.asarray(x0, dtype=np.float64), np.asarray(v, dtype=np.float64)

    def pose(times):
        ts = np.asarray(times, dtype=np.float64).reshape(-1)
        T = np.tile(np.eye(4), (len(ts), 1, 1))
        c, s = np.cos(yaw0 + yaw_rate * ts), np.sin(yaw0 + yaw_rate * ts)
        T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
        T[:, :3, 3] = x0 + ts[:, None] * v
        return T

    return pose


def placed(vertices, T):
    return vertices @ T[:3, :3].T + T[:3, 3]


def box_sdf(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(N,) signed distance of points (N, 3) to the axis-aligned box [lo, hi]."""
    q = np.abs(p - (lo + hi) / 2) - (hi - lo) / 2
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


# The parts of the test world of (a) and (d): static ground and wall, a car-sized mover of two meshes
# (body and a glass-like cabin), and a second box mover.
BODY = Box(0.0, 0.0, 0.0, 4.2, 1.8, 1.0, 0.0)
CABIN = Box(-0.3, 0.0, 1.0, 2.2, 1.6, 0.5, 0.0)
VAN = Box(0.0, 0.0, 0.0, 5.0, 2.0, 2.2, 0.0)
POSE_A = linear_pose([9.0, 3.0, 0.0], [8.0, -2.0, 0.0], yaw0=0.3, yaw_rate=0.5)
POSE_B = linear_pose([-6.0, -5.0, 0.0], [-11.0, 0.5, 0.0], yaw0=math.pi, yaw_rate=-0.2)
POSE_C = linear_pose([-9.0, 0.0, 0.0], [6.0, 0.0, 0.0])  # right behind: across azimuth +-pi


def static_parts():
    ground = ground_plane_mesh(z=0.0, half_size=60.0)
    wall = box_mesh(Box(0.0, 14.0, 0.0, 60.0, 0.5, 6.0, 0.0))
    return [(ground, 0, 0.3), (wall, 2, 0.6)]


def mover_parts(poses=(POSE_A, POSE_B, POSE_C)):
    """[(pose, [((vertices, triangles), object_id, keep_prob, reflectivity), ...]), ...], local frames."""
    return [
        (poses[0], [(box_mesh(BODY), 101, 0.8, 0.7), (box_mesh(CABIN), 101, 0.3, 0.2)]),
        (poses[1], [(box_mesh(VAN), 102, 1.0, 0.5)]),
        (poses[2], [(box_mesh(BODY), 103, 0.9, 0.4)]),
    ]


def build_moving(poses=(POSE_A, POSE_B, POSE_C)) -> MovingScene:
    static = Scene()
    for (v, f), oid, refl in static_parts():
        static.add_mesh(v, f, oid, reflectivity=refl)
    ms = MovingScene(static)
    for pose, meshes in mover_parts(poses):
        local = Scene()
        for (v, f), oid, keep, refl in meshes:
            local.add_mesh(v, f, oid, keep_prob=keep, reflectivity=refl)
        ms.add_mover(local, pose)
    return ms


def world_scene_at(t: float, poses=(POSE_A, POSE_B, POSE_C)) -> Scene:
    """Everything placed in the world at time t, by hand: static meshes first, then the movers' meshes."""
    scene = Scene()
    for (v, f), oid, refl in static_parts():
        scene.add_mesh(v, f, oid, reflectivity=refl)
    for pose, meshes in mover_parts(poses):
        T = pose(np.array([t]))[0]
        for (v, f), oid, keep, refl in meshes:
            scene.add_mesh(placed(v, T), f, oid, keep_prob=keep, reflectivity=refl)
    return scene


def random_rays(rng, n, targets):
    """(n, 6) float32 rays from around (0, 0, 1.7), half aimed near ``targets`` (K, 3), half anywhere."""
    o = np.array([0.0, 0.0, 1.7]) + rng.uniform(-1.0, 1.0, (n, 3)) * [1.0, 1.0, 0.2]
    az = rng.uniform(-np.pi, np.pi, n)
    el = rng.uniform(-0.5, 0.15, n)
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    aim = rng.random(n) < 0.5
    tgt = targets[rng.integers(0, len(targets), n)] + rng.uniform(-2.5, 2.5, (n, 3)) * [1.0, 1.0, 0.4]
    d[aim] = tgt[aim] - o[aim]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.hstack([o, d]).astype(np.float32)


def assert_hits_equal(a, b):
    np.testing.assert_array_equal(a.hit, b.hit)
    for f in ("mesh_id", "object_id", "primitive_id", "keep_prob", "reflectivity"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    h = a.hit
    np.testing.assert_allclose(a.t[h], b.t[h], atol=2e-4)
    np.testing.assert_allclose(a.normal[h], b.normal[h], atol=2e-5)
    assert np.all(np.isinf(a.t[~h])) and np.all(np.isinf(b.t[~h]))


def mover_centres(t):
    return np.array([pose(np.array([t]))[0][:3, 3] + [0, 0, 0.8] for pose in (POSE_A, POSE_B, POSE_C)])


# ------------------------------------------------------------------------------------- (a) cast_rays_at


@pytest.mark.parametrize("t", [-0.05, 0.0, 0.05, 1.3])
def test_cast_rays_at_fixed_time_equals_world_placed_scene(t):
    ms = build_moving()
    rays = random_rays(np.random.default_rng(int(t * 100) + 10), 4000, mover_centres(t))
    # Vertical rays (no azimuth) down onto and up from under the movers, and next to them.
    down = np.hstack([mover_centres(t) + [[0.3, 0.2, 4.0]], np.tile([0.0, 0.0, -1.0], (3, 1))])
    up = np.hstack([mover_centres(t) + [[2.9, 0.0, -0.5]], np.tile([0.0, 0.0, 1.0], (3, 1))])
    rays = np.concatenate([rays, down, up]).astype(np.float32)
    got = ms.cast_rays_at(rays, np.full(len(rays), t))
    ref = world_scene_at(t).cast_rays(rays)
    assert_hits_equal(got, ref)
    np.testing.assert_array_equal(got.object_id[-6:-3], [101, 102, 103])
    # Every part was hit, so the comparison covered the movers (mesh ids 2, 3: mover A; 4: B; 5: C).
    assert set(np.unique(got.mesh_id[got.hit]).tolist()) == {0, 1, 2, 3, 4, 5}
    np.testing.assert_array_equal(ms.mesh_offsets(), [2, 4, 5])
    assert len(ms) == 6


def test_cast_rays_at_per_ray_times_equals_brute_force():
    ms = build_moving()
    rng = np.random.default_rng(4)
    times = rng.uniform(-0.05, 0.05, 150)
    rays = np.concatenate([random_rays(rng, 1, mover_centres(tau)) for tau in times])
    got = ms.cast_rays_at(rays, times)
    ref = [world_scene_at(float(tau)).cast_rays(ray[None]) for tau, ray in zip(times, rays)]
    ref = type(got)(**{f: np.concatenate([getattr(r, f) for r in ref]) for f in type(got).__dataclass_fields__})
    assert_hits_equal(got, ref)
    assert all((got.object_id == oid).sum() > 10 for oid in (101, 102, 103))


def test_cast_rays_at_max_t_and_snapshot():
    ms = build_moving()
    t = 0.02
    rays = random_rays(np.random.default_rng(8), 3000, mover_centres(t))
    ref = world_scene_at(t).cast_rays(rays)
    got = ms.cast_rays_at(rays, np.full(len(rays), t), max_t=8.0)
    far = ref.t > 8.0
    assert far.any() and (~far & ref.hit).any()
    assert not got.hit[far].any()
    keep = ~far
    np.testing.assert_array_equal(got.mesh_id[keep], ref.mesh_id[keep])
    np.testing.assert_allclose(got.t[keep & ref.hit], ref.t[keep & ref.hit], atol=2e-4)
    # snapshot() places everything exactly as the hand-built scene does.
    snap, hand = ms.snapshot(t), world_scene_at(t)
    assert len(snap) == len(hand)
    for i in range(len(hand)):
        np.testing.assert_allclose(snap.mesh(i)[0], hand.mesh(i)[0], atol=1e-12)
    np.testing.assert_array_equal(snap.object_ids, hand.object_ids)


# ------------------------------------------------------------------------------------- timing convention


def test_firing_times_convention():
    s = HDL64E(elevations_deg=(0.0,), n_columns=360)
    ft = s.firing_times(2.0, 10.0)
    assert np.all(np.diff(ft) > 0)
    np.testing.assert_allclose(ft[[0, -1]], [2.0 - 0.05 + 0.05 / 360, 2.0 + 0.05 - 0.05 / 360])
    # Column 0 fires just past the seam behind the car, the head turns clockwise (azimuth falls over
    # time: the left side first) and faces forward at the frame time.
    assert s.azimuths[0] > 3.1 and s.azimuths[-1] < -3.1 and s.azimuths[90] > 0 > s.azimuths[270]
    front = int(np.argmin(np.abs(s.azimuths)))
    assert abs(ft[front] - 2.0) <= 0.5 / (360 * 10) + 1e-12


# ---------------------------------------------------------------------------------- (b) a moving box


D, L_BOX, W_BOX = 8.0, 4.5, 1.8  # near face at x = D (sensor frame), length L along y
FINE = HDL64E(elevations_deg=(1.0, -1.0, -3.0), n_columns=20000, range_noise_std=0.0, dropout=0.0)


def crossing_box_scene(v: float) -> MovingScene:
    local = Scene()
    local.add_box(Box(W_BOX / 2, 0.0, -1.5, W_BOX, L_BOX, 2.0, 0.0), object_id=7)
    ms = MovingScene()
    ms.add_mover(local, linear_pose([D, 0.0, 0.0], [0.0, v, 0.0]))
    return ms


def sweep_meets(y_end: float, v: float, rate: float = 10.0) -> float:
    """Time at which the sweep's ray (azimuth pi - 2 pi rate (tau + 0.05)) meets y = y_end + v tau on x = D."""
    def f(tau):
        return D * math.tan(math.pi - 2 * math.pi * rate * (tau + 0.5 / rate)) - (y_end + v * tau)

    lo, hi = -0.02, 0.02  # azimuth within +-72 deg of the front: f falls monotonically
    assert f(lo) > 0 > f(hi)
    for _ in range(100):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if f(mid) > 0 else (lo, mid)
    return (lo + hi) / 2


@pytest.mark.parametrize("v", [15.0, -15.0])
def test_moving_box_is_skewed_by_v_times_crossing_time(v):
    ms = crossing_box_scene(v)
    static_sensor = pose_series(lambda t: np.eye(4))
    scan = FINE.scan_timed(ms, static_sensor, t=0.0, rng=0)
    assert len(scan) > 300 and np.all(scan.object_id == 7)
    # Every point lies on the box as placed at that point's firing time.
    p = scan.xyz.astype(np.float64) - np.stack([np.full(len(scan), D), v * scan.times, np.zeros(len(scan))], 1)
    sdf = box_sdf(p, np.array([0.0, -L_BOX / 2, -1.5]), np.array([W_BOX, L_BOX / 2, 0.5]))
    assert np.abs(sdf).max() < 1e-4
    np.testing.assert_allclose(scan.times, FINE.firing_times(0.0)[scan.azimuth_index])
    # Apparent length along y: the sweep (clockwise: towards -y in front) meets the left end first.
    dt = sweep_meets(-L_BOX / 2, v) - sweep_meets(L_BOX / 2, v)
    expected = L_BOX - v * dt
    spacing = D * FINE.azimuth_step * 1.2  # y step of the columns on the face
    for ring in range(FINE.n_rings):
        y = scan.xyz[scan.ring == ring, 1].astype(np.float64)
        apparent = y.max() - y.min()
        assert expected - 2 * spacing <= apparent <= expected + 1e-4
    assert abs(v * dt) > 0.12  # ~0.13 m at 15 m/s
    assert (expected < L_BOX) == (v > 0)
    # Without skew the box is seen at its true length.
    flat = FINE.scan_timed(ms, static_sensor, t=0.0, rng=0, skew=False)
    y = flat.xyz[flat.ring == 0, 1].astype(np.float64)
    assert L_BOX - 2 * spacing <= y.max() - y.min() <= L_BOX + 1e-4


# ----------------------------------------------------------------------------------- (c) ego motion


def test_ego_motion_seam_on_static_walls():
    speed, x_back = 12.0, -10.0
    room_lo, room_hi = np.array([x_back, -10.0, -3.0]), np.array([20.0, 10.0, 5.0])
    static = Scene()
    static.add_box(Box(5.0, 0.0, -3.0, 30.0, 20.0, 8.0, 0.0), object_id=2)
    ego = linear_pose([0.0, 0.0, 0.0], [speed, 0.0, 0.0])
    s = HDL64E(elevations_deg=(0.0, -6.0), n_columns=1000, range_noise_std=0.0, dropout=0.0)
    scan = s.scan_timed(MovingScene(static), ego, t=0.0, rng=0)
    assert len(scan) == 2 * 1000
    # De-skewed with each point's own pose, every point lies on the walls.
    world = scan.to_world(ego)
    assert np.abs(box_sdf(world, room_lo, room_hi)).max() < 1e-4
    # With the mid-sweep pose (what KITTI raw plus the frame's pose gives), the rear wall shows the
    # seam: the first column sees it speed * 0.1 s farther forward than the last one.
    naive = scan.to_world()
    np.testing.assert_allclose(naive, scan.to_world(linear_pose([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])))
    rear = np.abs(world[:, 0] - x_back) < 1e-4
    np.testing.assert_allclose(naive[rear, 0], x_back - speed * scan.times[rear], atol=1e-4)
    for ring in range(2):
        first = rear & (scan.ring == ring) & (scan.azimuth_index == 0)
        last = rear & (scan.ring == ring) & (scan.azimuth_index == 999)
        seam = naive[first, 0].item() - naive[last, 0].item()
        np.testing.assert_allclose(seam, speed * 0.1 * 999 / 1000, atol=1e-4)
    assert np.all(scan.pose == np.eye(4))


# --------------------------------------------------------------------------- (d) skew off equals scan


COARSE = HDL64E(elevations_deg=tuple(np.linspace(2.0, -24.8, 16)), n_columns=720, detection_range=60.0)


def ego_pose_at(t: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = yaw_matrix(0.05 * t)
    T[:3, 3] = (9.0 * t, -1.0 + 0.2 * t, 1.73)
    return T


@pytest.mark.parametrize("window", [None, (0.2, 1.4)])
def test_skew_off_equals_scan_exactly(window):
    ms, t = build_moving(), 0.4
    ego = pose_series(ego_pose_at)
    g1, g2 = np.random.default_rng(7), np.random.default_rng(7)
    got = COARSE.scan_timed(ms, ego, t, rng=g1, skew=False, azimuth_range=window)
    ref = COARSE.scan(world_scene_at(t), ego_pose_at(t), rng=g2, azimuth_range=window)
    assert len(ref) > 500 and np.isin(ref.object_id, [101, 102]).sum() > 20
    for f in ("points", "ring", "azimuth_index", "object_id", "mesh_id", "primitive_id", "pose"):
        np.testing.assert_array_equal(getattr(got, f), getattr(ref, f), err_msg=f)
    np.testing.assert_array_equal(got.times, np.full(len(got), t))
    assert g1.bit_generator.state == g2.bit_generator.state
    assert ref.times is None


def test_skew_on_without_motion_equals_scan():
    """Nothing moves: the per-ray path (local-frame casts, per-column poses) gives the same hits as scan,
    hence the same random draws, and the same points to float32 rounding."""
    still = (linear_pose([9.0, 3.0, 0.0], [0, 0, 0], 0.3), linear_pose([-6.0, -5.0, 0.0], [0, 0, 0], math.pi),
             linear_pose([-9.0, 0.0, 0.0], [0, 0, 0]))
    ms, world = build_moving(still), world_scene_at(0.0, still)
    ego = pose_series(lambda t: ego_pose_at(0.0))
    g1, g2 = np.random.default_rng(3), np.random.default_rng(3)
    got = COARSE.scan_timed(ms, ego, 0.0, rng=g1)
    ref = COARSE.scan(world, ego_pose_at(0.0), rng=g2)
    for f in ("ring", "azimuth_index", "object_id", "mesh_id", "primitive_id"):
        np.testing.assert_array_equal(getattr(got, f), getattr(ref, f), err_msg=f)
    np.testing.assert_allclose(got.points, ref.points, atol=1e-4)
    assert g1.bit_generator.state == g2.bit_generator.state


def test_skewed_window_equals_full_skewed_sweep_restricted():
    """Nothing random is drawn (noiseless sensor, keep_prob 1), so a window is the full sweep restricted."""
    ms, t = crossing_box_scene(15.0), 0.0
    ego = linear_pose([0.0, -0.5, 0.0], [6.0, 0.0, 0.0])
    s = dataclasses.replace(FINE, n_columns=4000)
    full = s.scan_timed(ms, ego, t, rng=0)
    win = (-0.3, 0.3)
    part = s.scan_timed(ms, ego, t, rng=0, azimuth_range=win)
    sel = np.isin(full.azimuth_index, s.columns_in(win))
    for f in ("points", "ring", "azimuth_index", "mesh_id", "primitive_id", "times"):
        np.testing.assert_array_equal(getattr(part, f), getattr(full, f)[sel], err_msg=f)
    assert 0 < sel.sum() < len(full)


def test_planar_pose_and_pose_series():
    motion = lambda t: (3.0 + 2.0 * t, -1.0 + 0 * t, 0.25 + 0.1 * t)
    ts = np.array([0.0, 0.5, 0.5])
    T = planar_pose(motion)(ts)
    v = np.random.default_rng(0).normal(size=(10, 3))
    for i, t in enumerate(ts):
        exp = v @ yaw_matrix(0.25 + 0.1 * t).T + [3.0 + 2.0 * t, -1.0, 0.0]
        scene = Scene()
        scene.add_mesh(v, np.zeros((0, 3), np.int64), 1)
        moved = Scene()
        moved.add_scene(scene, T[i])
        np.testing.assert_array_equal(moved.mesh(0)[0], exp)  # bit for bit, as drive.py places vehicles
    np.testing.assert_allclose(planar_pose(motion, vectorized=True)(ts), T, atol=1e-15)
    ego = lambda t: ego_pose_at(t)
    np.testing.assert_array_equal(pose_series(ego)(ts), np.stack([ego_pose_at(t) for t in ts]))
    vec = pose_series(lambda tt: np.stack([ego_pose_at(t) for t in tt]), vectorized=True)
    np.testing.assert_array_equal(vec(ts), pose_series(ego)(ts))


def test_bad_inputs_are_refused():
    ms = build_moving()
    with pytest.raises(ValueError, match="times"):
        ms.cast_rays_at(np.zeros((1, 6), np.float32), np.zeros(2))
    with pytest.raises(ValueError, match="rays"):
        ms.cast_rays_at(np.zeros((1, 5), np.float32), np.zeros(1))
    local = Scene()
    local.add_box(BODY, object_id=5)
    ms.add_mover(local, lambda ts: np.zeros((len(ts), 4, 4)))
    with pytest.raises(ValueError, match="rotation"):
        ms.cast_rays_at(np.array([[0, 0, 1, 1, 0, 0]], np.float32), np.zeros(1))
    with pytest.raises(ValueError, match="pose function"):
        COARSE.scan_timed(build_moving(), lambda ts: np.eye(4), 0.0, rng=0)
