"""Tests for kitti_io.sim.scanners: the HDL-64E model and the pinhole depth camera.

Expected values come from analytic geometry (planes, spheres, slab tests), never from the scanner's own
ray casting.
"""
from __future__ import annotations

import math

import numpy as np
import open3d as o3d
import pytest

from kitti_io.boxes import Box
from kitti_io.sim.scanners import (
    HDL64E,
    HDL64E_ELEVATIONS_DEG,
    KITTI_VELODYNE_HEIGHT,
    DepthCamera,
    Scene,
    azimuth_window,
    box_mesh,
    ground_plane_mesh,
    look_at,
    random_views,
    sensor_pose,
)


def wall_x(d: float, half: float = 300.0):
    """Plane x = d as two triangles, y and z in [-half, half]."""
    v = np.array([[d, -half, -half], [d, half, -half], [d, half, half], [d, -half, half]])
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def elevation_azimuth(xyz: np.ndarray):
    x, y, z = (xyz[:, i].astype(np.float64) for i in range(3))
    return np.arctan2(z, np.hypot(x, y)), np.arctan2(y, x)


def ray_hits_box(dirs: np.ndarray, ranges: np.ndarray, box: Box) -> np.ndarray:
    """Slab test: does the segment origin -> dirs * ranges pass through ``box`` (velodyne frame)?"""
    o = (np.zeros(3) - box.bottom) @ box.rotation
    d = dirs @ box.rotation
    lo = np.array([-box.l / 2, -box.w / 2, 0.0])
    hi = np.array([box.l / 2, box.w / 2, box.h])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - o) / d
        t2 = (hi - o) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    return (tmax >= np.maximum(tmin, 0.0)) & (tmin <= ranges)


# ----------------------------------------------------------------------------------------------- beams


def test_ring_elevations_match_hdl64e_layout():
    e = np.asarray(HDL64E_ELEVATIONS_DEG)
    assert e.shape == (64,)
    assert np.all(np.diff(e) < 0), "rings must run from the highest beam down"
    upper, lower = e[:32], e[32:]
    assert upper[0] == pytest.approx(2.0, abs=0.01)
    assert upper[-1] == pytest.approx(-8.33, abs=0.01)
    assert lower[0] == pytest.approx(-8.83, abs=0.01)
    assert lower[-1] == pytest.approx(-24.8, abs=0.5)
    np.testing.assert_allclose(np.diff(upper), -1.0 / 3.0, atol=0.01)
    np.testing.assert_allclose(np.diff(lower), -0.5, atol=0.03)
    assert upper[-1] - lower[0] == pytest.approx(0.5, abs=0.02)  # the gap between the blocks
    assert e[0] - e[-1] == pytest.approx(26.8, abs=0.1)
    s = HDL64E()
    assert s.n_rings == 64 and s.n_columns == 2083
    assert math.degrees(s.azimuth_step) == pytest.approx(0.1728, abs=0.001)
    d = s.directions
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.degrees(np.arcsin(d[:, 0, 2])), e, atol=1e-9)


def test_scan_beams_point_at_documented_angles():
    """Around a closed box surrounding the sensor, every return lies at its ring's elevation and column's azimuth."""
    s = HDL64E().noiseless()
    scene = Scene()
    scene.add_box(Box(0.0, 0.0, -30.0, 60.0, 60.0, 60.0, 0.0), object_id=7)
    scan = s.scan(scene, rng=0)
    assert len(scan) == 64 * 2083  # nothing escapes a closed box
    elev, az = elevation_azimuth(scan.xyz)
    np.testing.assert_allclose(elev, np.radians(np.asarray(HDL64E_ELEVATIONS_DEG))[scan.ring], atol=2e-5)
    expected_az = math.pi - (scan.azimuth_index + 0.5) * (2 * math.pi / 2083)
    daz = (az - expected_az + math.pi) % (2 * math.pi) - math.pi
    assert np.abs(daz).max() < 2e-5
    assert np.all(scan.object_id == 7)
    # Ring-major order, columns ascending within a ring.
    key = scan.ring.astype(np.int64) * 2083 + scan.azimuth_index
    assert np.all(np.diff(key) > 0)


# ----------------------------------------------------------------------------------------------- ranges


def test_wall_ranges_without_noise():
    d = 10.0
    scene = Scene()
    scene.add_mesh(*wall_x(d), object_id=1, reflectivity=0.8)
    s = HDL64E().noiseless()
    scan = s.scan(scene, rng=0)
    e = np.radians(np.asarray(HDL64E_ELEVATIONS_DEG))[:, None]
    a = (math.pi - (np.arange(2083) + 0.5) * 2 * math.pi / 2083)[None, :]
    with np.errstate(divide="ignore"):
        r_expected = d / (np.cos(e) * np.cos(a))
    visible = (np.cos(a) > 0) & (r_expected <= 120.0) & (r_expected >= 0.9)
    assert abs(len(scan) - int(visible.sum())) <= 2
    r = np.linalg.norm(scan.xyz.astype(np.float64), axis=1)
    r_exp = r_expected[scan.ring, scan.azimuth_index]
    np.testing.assert_allclose(r, r_exp, rtol=2e-6, atol=1e-4)
    np.testing.assert_allclose(scan.xyz[:, 0], d, atol=1e-3)
    assert r.max() <= 120.0 + 1e-3
    # Intensity: reflectivity times the incidence cosine (the wall normal is x).
    cos_inc = d / r_exp
    np.testing.assert_allclose(scan.intensity, 0.8 * cos_inc, atol=1e-5)


def test_wall_range_noise_std():
    d = 10.0
    scene = Scene()
    scene.add_mesh(*wall_x(d), object_id=1)
    s = HDL64E(range_noise_std=0.02, dropout=0.0)
    scan = s.scan(scene, rng=np.random.default_rng(3))
    e = np.radians(np.asarray(HDL64E_ELEVATIONS_DEG))[scan.ring]
    a = math.pi - (scan.azimuth_index + 0.5) * 2 * math.pi / 2083
    res = np.linalg.norm(scan.xyz.astype(np.float64), axis=1) - d / (np.cos(e) * np.cos(a))
    assert len(res) > 30000
    assert res.std() == pytest.approx(0.02, rel=0.03)
    assert abs(res.mean()) < 0.001
    # The noise is along the beam: the direction of each point is unchanged.
    el, az = elevation_azimuth(scan.xyz)
    np.testing.assert_allclose(el, e, atol=1e-5)


def test_ground_plane_rings():
    """Flat ground 1.73 m below the sensor: each downward ring is a circle of radius 1.73 / tan(-elev)."""
    h = KITTI_VELODYNE_HEIGHT
    s = HDL64E().noiseless()
    # World frame with the road at z = 0 and the sensor somewhere on it, turned; points come back in
    # the sensor frame, so the pose must cancel.
    scene = Scene()
    scene.add_mesh(*ground_plane_mesh(z=0.0, half_size=400.0, center=(50.0, -20.0)), object_id=0)
    pose = sensor_pose((40.0, -25.0), yaw=0.7)
    scan = s.scan(scene, pose, rng=0)
    elev = np.radians(np.asarray(HDL64E_ELEVATIONS_DEG))
    np.testing.assert_allclose(scan.xyz[:, 2], -h, atol=2e-4)
    np.testing.assert_allclose(scan.to_world()[:, 2], 0.0, atol=2e-4)
    rho = np.hypot(scan.xyz[:, 0], scan.xyz[:, 1]).astype(np.float64)
    for ring in range(64):
        sel = scan.ring == ring
        slant = h / math.sin(-elev[ring]) if elev[ring] < 0 else math.inf
        if slant > 120.0:  # upward beams and beams reaching the ground beyond 120 m: no returns
            assert sel.sum() == 0, ring
            continue
        assert sel.sum() == 2083, ring  # a full circle
        np.testing.assert_allclose(rho[sel], h / math.tan(-elev[ring]), rtol=1e-4)
    # Rings 0..5 (+2.0 .. +0.33 deg) point up, ring 6 is level, rings 7 and 8 (-0.33, -0.67 deg) meet
    # the ground at ~297 m and ~149 m: the first ring to return is ring 9 (-1.0 deg, 99 m).
    assert scan.ring.min() == 9


def test_grazing_incidence_dropout():
    h = KITTI_VELODYNE_HEIGHT
    scene = Scene()
    scene.add_mesh(*ground_plane_mesh(z=-h), object_id=0)
    cmin = math.cos(math.radians(84.8))
    scan = HDL64E(min_incidence_cos=cmin).noiseless().scan(scene, rng=0)
    elev = np.radians(np.asarray(HDL64E_ELEVATIONS_DEG))
    # For the ground the incidence cosine is sin(-elev): rings shallower than 5.2 deg are gone.
    rings = np.unique(scan.ring)
    np.testing.assert_array_equal(rings, np.flatnonzero(np.sin(-elev) >= cmin))


# --------------------------------------------------------------------------------------------- occlusion


def test_near_box_occludes_far_box():
    near = Box(8.0, 0.0, -KITTI_VELODYNE_HEIGHT, 1.0, 2.0, 2.0, 0.0)
    far = Box(20.0, 0.0, -KITTI_VELODYNE_HEIGHT, 2.0, 10.0, 3.0, 0.0)
    s = HDL64E().noiseless()

    only_far = Scene()
    only_far.add_box(far, object_id=2)
    ref = s.scan(only_far, rng=0)
    r_ref = np.linalg.norm(ref.xyz.astype(np.float64), axis=1)
    through_near = ray_hits_box(ref.xyz / r_ref[:, None], r_ref, near)
    assert through_near.sum() > 500  # without the near box many far returns pass its volume

    both = Scene()
    both.add_box(near, object_id=1)
    both.add_box(far, object_id=2)
    scan = s.scan(both, rng=0)
    r = np.linalg.norm(scan.xyz.astype(np.float64), axis=1)
    is_far = scan.object_id == 2
    assert is_far.sum() > 1000 and (scan.object_id == 1).sum() > 300
    blocked = ray_hits_box(scan.xyz[is_far] / r[is_far, None], r[is_far], near)
    assert not blocked.any(), "far-box returns behind the near box"
    # The rays that met the far box through the near box's volume now end on the near box instead.
    shadow = set(zip(ref.ring[through_near].tolist(), ref.azimuth_index[through_near].tolist()))
    hit_by = {(int(a), int(b)): int(o) for a, b, o in zip(scan.ring, scan.azimuth_index, scan.object_id)}
    assert all(hit_by.get(k) == 1 for k in shadow)
    # Everything else on the far box is unchanged.
    far_keys = set(zip(scan.ring[is_far].tolist(), scan.azimuth_index[is_far].tolist()))
    ref_keys = set(zip(ref.ring.tolist(), ref.azimuth_index.tolist()))
    assert far_keys == ref_keys - shadow


def test_box_mesh_is_closed_and_outward():
    box = Box(3.0, -2.0, 0.5, 4.0, 2.0, 1.5, 0.4)
    v, f = box_mesh(box)
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(np.einsum("ij,ij->i", n, tri.mean(axis=1) - box.center) > 0)
    # Divergence theorem: the signed volume of an outward closed mesh is l * w * h.
    vol = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
    assert vol == pytest.approx(box.l * box.w * box.h)


# ------------------------------------------------------------------------------------ dropout, windows


def test_dropout_rate_and_per_triangle_keep_probability():
    d = 10.0
    # Two triangles split along the diagonal y = z: tri 0 covers y > z, tri 1 y < z.
    plain = Scene()
    plain.add_mesh(*wall_x(d), object_id=1)
    clean = HDL64E().noiseless().scan(plain, rng=0)
    n0 = np.bincount(clean.primitive_id, minlength=2)
    assert n0.min() > 10000
    scene = Scene()
    scene.add_mesh(*wall_x(d), object_id=1, keep_prob=np.array([1.0, 0.25]))
    p = 0.1
    scan = HDL64E(dropout=p, range_noise_std=0.0).scan(scene, rng=np.random.default_rng(11))
    n = np.bincount(scan.primitive_id, minlength=2)
    for i, keep in enumerate([1.0 - p, 0.25 * (1.0 - p)]):
        sigma = math.sqrt(n0[i] * keep * (1 - keep))
        assert abs(n[i] - n0[i] * keep) < 4 * sigma, (i, n[i], n0[i] * keep)
    # Dropout only removes returns; the survivors are returns of the clean scan.
    clean_keys = set(zip(clean.ring.tolist(), clean.azimuth_index.tolist()))
    assert set(zip(scan.ring.tolist(), scan.azimuth_index.tolist())) <= clean_keys


def test_azimuth_window_matches_full_sweep():
    scene = Scene()
    scene.add_mesh(*ground_plane_mesh(z=-KITTI_VELODYNE_HEIGHT), object_id=0)
    car = Box(-12.0, 0.5, -KITTI_VELODYNE_HEIGHT, 4.5, 1.8, 1.5, 0.3)  # behind the sensor: the window crosses +-pi
    scene.add_box(car, object_id=5)
    s = HDL64E().noiseless()
    full = s.scan(scene, rng=0)
    win = azimuth_window(car, margin_deg=1.0)
    assert win is not None and win[0] < math.pi < win[1]
    part = s.scan(scene, rng=0, azimuth_range=win)
    assert len(part) < len(full) / 20
    # Same returns as the full sweep restricted to the window.
    az = s.azimuths[full.azimuth_index]
    in_win = (az - win[0]) % (2 * math.pi) <= (win[1] - win[0])
    np.testing.assert_array_equal(part.points, full.points[in_win])
    np.testing.assert_array_equal(part.object_id, full.object_id[in_win])
    # ...and the window holds every return of the car.
    assert (part.object_id == 5).sum() == (full.object_id == 5).sum() > 50
    # A window given the other way round covers the complement, which holds none of the car.
    rest = s.scan(scene, rng=0, azimuth_range=(win[1], win[0]))
    assert (rest.object_id == 5).sum() == 0
    keys = lambda sc: set(zip(sc.ring.tolist(), sc.azimuth_index.tolist()))
    assert keys(rest) | keys(part) == keys(full)
    assert len(rest) + len(part) - len(keys(rest) & keys(part)) == len(full)


def test_determinism_and_seed_dependence():
    scene = Scene()
    scene.add_mesh(*ground_plane_mesh(z=-KITTI_VELODYNE_HEIGHT), object_id=0)
    for i, (x, y) in enumerate([(10, 3), (-7, -4), (15, -9)]):
        scene.add_box(Box(x, y, -KITTI_VELODYNE_HEIGHT, 4.2, 1.8, 1.5, 0.2 * i), object_id=i + 1)
    s = HDL64E()
    a = s.scan(scene, rng=np.random.default_rng(5))
    b = s.scan(scene, rng=np.random.default_rng(5))
    c = s.scan(scene, rng=np.random.default_rng(6))
    for f in ("points", "ring", "azimuth_index", "object_id", "mesh_id", "primitive_id"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert a.points.dtype == np.float32 and a.points.shape[1] == 4
    assert a.ring.dtype == np.int16 and a.object_id.dtype == np.int32
    assert len(a) != len(c) or not np.array_equal(a.points, c.points)
    assert set(np.unique(a.object_id)) == {0, 1, 2, 3}
    assert 0.0 <= a.intensity.min() and a.intensity.max() <= 1.0


def test_scene_validation():
    scene = Scene()
    v, f = box_mesh(Box(0, 0, 0, 1, 1, 1, 0))
    with pytest.raises(ValueError):
        scene.add_mesh(v, f + 8, object_id=0)
    with pytest.raises(ValueError):
        scene.add_mesh(v, f, object_id=-1)
    with pytest.raises(ValueError):
        scene.add_mesh(v, f, object_id=0, keep_prob=np.ones(5))
    with pytest.raises(ValueError):
        HDL64E().scan(scene, pose=np.eye(3))
    # An empty scene returns nothing.
    assert len(HDL64E().scan(Scene(), rng=0)) == 0


# ------------------------------------------------------------------------------------------ depth camera


def test_depth_camera_plane_depth_and_orientation():
    cam = DepthCamera(width=160, height=120, focal=100.0)
    assert cam.fov_deg == pytest.approx(2 * math.degrees(math.atan(0.8)))
    scene = Scene()
    scene.add_mesh(*wall_x(-1.0, half=50.0), object_id=3)
    eye = np.array([3.0, 0.0, 0.0])
    img = cam.capture(scene, eye, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0))
    assert img.depth.shape == (120, 160)
    np.testing.assert_allclose(img.depth, 4.0, rtol=1e-6)
    assert np.all(img.object_id == 3)
    pts = img.points()
    assert pts.shape == (120 * 160, 3)
    np.testing.assert_allclose(pts[:, 0], -1.0, atol=1e-5)
    # Pixel (u, v) sits at y = (u + 0.5 - 80) / 100 * 4 (image right is world +y seen from +x) and
    # z = -(v + 0.5 - 60) / 100 * 4 (image down is world -z).
    vv, uu = np.mgrid[0:120, 0:160]
    np.testing.assert_allclose(pts[:, 1], ((uu + 0.5 - 80) / 100 * 4).ravel(), atol=1e-5)
    np.testing.assert_allclose(pts[:, 2], (-(vv + 0.5 - 60) / 100 * 4).ravel(), atol=1e-5)
    # Depth beyond max_depth reads as no return.
    assert np.all(DepthCamera(max_depth=3.5).render(scene, eye, (0, 0, 0)) == 0)


def unit_sphere_mesh():
    m = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=40)
    return np.asarray(m.vertices), np.asarray(m.triangles)


def test_depth_camera_sphere_visible_cap():
    scene = Scene()
    scene.add_mesh(*unit_sphere_mesh(), object_id=1)
    cam = DepthCamera()
    D = 3.0
    eye_dir = np.array([1.0, 2.0, 2.0]) / 3.0
    img = cam.capture(scene, D * eye_dir, (0.0, 0.0, 0.0))
    pts = img.points()
    assert len(pts) > 1500
    r = np.linalg.norm(pts, axis=1)
    # On the surface: between the facets' inscribed radius and 1.
    assert r.max() <= 1.0 + 1e-5 and r.min() > math.cos(math.pi / 40)
    # Visible from a point at distance D: the cap p . e >= 1 / D (the horizon circle), facets aside.
    c = pts @ eye_dir
    assert c.min() > 1.0 / D - 0.03
    # ...and the cap is seen out to near its horizon, not only the middle.
    assert c.min() < 1.0 / D + 0.05
    # The centre pixel looks straight at the sphere: depth D - 1.
    assert img.depth[59:61, 79:81].mean() == pytest.approx(D - 1.0, abs=0.01)


def test_depth_camera_occlusion_by_other_object():
    scene = Scene()
    scene.add_mesh(*unit_sphere_mesh(), object_id=1)
    scene.add_box(Box(2.0, 0.0, -0.2, 0.2, 0.4, 0.4, 0.0), object_id=2)  # between eye and sphere
    cam = DepthCamera()
    img = cam.capture(scene, (4.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    pts, oid = img.points(), img.point_object_ids()
    assert (oid == 2).sum() > 100
    sphere = pts[oid == 1]
    # No sphere point lies in the box's shadow: the segment eye -> point misses the box.
    eye = np.array([4.0, 0.0, 0.0])
    seg = sphere - eye
    rng_ = np.linalg.norm(seg, axis=1)
    shadowed = ray_hits_box(seg / rng_[:, None], rng_, Box(2.0 - 4.0, 0.0, -0.2, 0.2, 0.4, 0.4, 0.0))
    assert not shadowed.any()
    assert img.depth[60, 80] == pytest.approx(1.9, abs=1e-4)  # the box's face at x = 2.1


def test_random_views_on_upper_hemisphere_aimed_at_centre():
    centre = np.array([0.5, -0.2, 0.3])
    views = random_views(8, radius=(1.5, 2.5), rng=np.random.default_rng(0), center=centre)
    assert len(views) == 8
    again = random_views(8, radius=(1.5, 2.5), rng=np.random.default_rng(0), center=centre)
    np.testing.assert_array_equal(np.stack([v.eye for v in views]), np.stack([v.eye for v in again]))
    offs = np.stack([v.eye for v in views]) - centre
    dist = np.linalg.norm(offs, axis=1)
    assert np.all((dist >= 1.5) & (dist <= 2.5))
    assert np.all(offs[:, 2] >= 0)
    assert len(np.unique(np.round(offs / dist[:, None], 6), axis=0)) == 8
    # Aimed at the centre: the optical axis runs through it, so a small sphere there fills the centre pixel.
    v, f = unit_sphere_mesh()
    scene = Scene()
    scene.add_mesh(v * 0.25 + centre, f, object_id=1)
    cam = DepthCamera()
    for view, off, dd in zip(views, offs, dist):
        T = view.world_from_camera()
        np.testing.assert_allclose(T[:3, 2], -off / dd, atol=1e-12)
        depth = cam.render(scene, *view)
        assert depth[59:61, 79:81].mean() == pytest.approx(dd - 0.25, abs=0.005)
    # Full-sphere mode reaches below the equator; y-up frames work too.
    many = random_views(64, radius=2.0, rng=1, hemisphere=False)
    assert min(v.eye[2] for v in many) < -0.5
    ups = random_views(32, radius=2.0, rng=2, up=(0, 1, 0))
    assert all(v.eye[1] >= 0 for v in ups)


def test_look_at_axes():
    T = look_at((0, 0, 5), (0, 0, 0), up=(0, 0, 1))  # looking straight down along up: a fallback axis
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 2], [0, 0, -1], atol=1e-12)
    T2 = look_at((5, 0, 0), (0, 0, 0))
    np.testing.assert_allclose(T2[:3, :3], [[0, 0, -1], [1, 0, 0], [0, -1, 0]], atol=1e-12)
