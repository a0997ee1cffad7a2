"""harness building blocks against independent computations: rotation errors, ground truth from boxes,
ICP, box sources, the template car, and the overlap ratio on analytic shapes."""
import numpy as np
import pytest
from scipy.spatial.distance import cdist
from scipy.spatial.transform import Rotation

from harness.completion.template import TEMPLATE_VEHICLES, place_template, template_canonical
from harness.inputs.box_sources import BoxSource, estimate_box, min_area_rectangle, noisy_box
from harness.metrics.rotations import (
    gt_motion,
    rotation_error_deg,
    rotation_error_paper_form_deg,
    rotation_error_trace_deg,
    translation_error,
)
from harness.protocols.completeness import overlap_ratio, point_spacing
from harness.protocols.icp import register_icp
from kitti_io.boxes import Box, yaw_matrix
from kitti_io.canonical import to_canonical

# ------------------------------------------------------------------------------------ rotation error


def test_rotation_error_matches_the_trace_formula_and_scipy_on_random_rotations():
    a = Rotation.random(200, random_state=1)
    b = Rotation.random(200, random_state=2)
    for ra, rb in zip(a, b):
        Ra, Rb = ra.as_matrix(), rb.as_matrix()
        e = rotation_error_deg(Ra, Rb)
        assert e == pytest.approx(rotation_error_trace_deg(Ra, Rb), abs=1e-5)
        # scipy's own magnitude of the relative rotation, a third route
        assert e == pytest.approx(np.degrees((ra * rb.inv()).magnitude()), abs=1e-6)
        assert 0.0 <= e <= 180.0


def test_rotation_error_is_zero_for_equal_rotations_and_180_for_a_half_turn():
    for r in Rotation.random(20, random_state=3):
        R = r.as_matrix()
        assert rotation_error_deg(R, R) == pytest.approx(0.0, abs=1e-5)
        # a half turn about any axis on top of R
        axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
        half = Rotation.from_rotvec(np.pi * axis).as_matrix()
        assert rotation_error_deg(half @ R, R) == pytest.approx(180.0, abs=1e-5)
    assert rotation_error_deg(yaw_matrix(np.pi), np.eye(3)) == pytest.approx(180.0, abs=1e-6)
    # small angles: 0.5 deg about z
    assert rotation_error_deg(yaw_matrix(np.radians(0.5)), np.eye(3)) == pytest.approx(0.5, abs=1e-6)


def test_paper_form_is_twice_the_geodesic_angle():
    # 2 arccos(2 d^2 - 1) with d = cos(theta / 2): 2 d^2 - 1 = cos(theta), so the printed form is 2 theta.
    for deg in (0.0, 1.0, 10.0, 45.0, 90.0, 170.0):
        R = Rotation.from_rotvec(np.radians(deg) * np.array([0.0, 0.6, 0.8])).as_matrix()
        assert rotation_error_paper_form_deg(R, np.eye(3)) == pytest.approx(2 * deg, abs=1e-5)
        assert rotation_error_deg(R, np.eye(3)) == pytest.approx(deg, abs=1e-5)


def test_translation_error_is_the_euclidean_norm():
    assert translation_error([1.0, 2.0, 3.0], [4.0, 6.0, 3.0]) == pytest.approx(5.0)  # 3-4-5 triangle


# ------------------------------------------------------------------------------ ground truth from boxes


def test_ground_truth_motion_by_hand():
    # Box i: bottom centre (10, 2, -1.6), h 1.5 -> centre c_i = (10, 2, -0.85), yaw 0.
    # Box j: bottom centre (12, 3, -1.6) -> centre c_j = (12, 3, -0.85), yaw 90 deg.
    # R_gt = R_j R_i^T = Rz(90) = [[0, -1, 0], [1, 0, 0], [0, 0, 1]].
    # R_gt c_i = (-2, 10, -0.85), so t_gt = c_j - R_gt c_i = (12 + 2, 3 - 10, -0.85 + 0.85) = (14, -7, 0).
    bi = Box(10.0, 2.0, -1.6, 4.0, 2.0, 1.5, 0.0)
    bj = Box(12.0, 3.0, -1.6, 4.0, 2.0, 1.5, np.pi / 2)
    R, t = gt_motion(bi, bj)
    np.testing.assert_allclose(R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(t, [14.0, -7.0, 0.0], atol=1e-12)
    # The front-left bottom corner of box i, (12, 3, -1.6), goes to box j's front-left bottom corner:
    # heading +y there, so front = +2 in y, left = -1 in x: (11, 5, -1.6). By hand: R (12, 3, -1.6) = (-3, 12, -1.6),
    # plus t = (11, 5, -1.6).
    np.testing.assert_allclose(R @ [12.0, 3.0, -1.6] + t, [11.0, 5.0, -1.6], atol=1e-12)


def test_ground_truth_maps_every_corner_of_one_box_onto_the_other():
    rng = np.random.default_rng(0)
    for _ in range(10):
        x, y, z, yaw = rng.uniform(-30, 30), rng.uniform(-30, 30), rng.uniform(-2, 0), rng.uniform(-np.pi, np.pi)
        bi = Box(x, y, z, 4.2, 1.8, 1.5, yaw)
        bj = Box(x + rng.uniform(-2, 2), y + rng.uniform(-2, 2), z + 0.05, 4.2, 1.8, 1.5, yaw + rng.uniform(-0.3, 0.3))
        R, t = gt_motion(bi, bj)
        np.testing.assert_allclose(bi.corners() @ R.T + t, bj.corners(), atol=1e-9)


# ------------------------------------------------------------------------------------------- ICP


@pytest.fixture(scope="module")
def car():
    from kitti_io.sim.vehicles import make_vehicle

    return make_vehicle(1)


def _surface(mesh, n, seed, offset=(10.0, 3.0, -1.7)):
    from kitti_io.sim.sampling import sample_surface

    return sample_surface(mesh.vertices, mesh.triangles, n, seed=seed) + np.asarray(offset)


def test_icp_recovers_a_known_motion_of_a_synthetic_car(car):
    R = Rotation.from_euler("zyx", [3.0, 0.5, 0.3], degrees=True).as_matrix()
    t = np.array([0.3, 0.1, 0.02])  # about 0.3 m
    src = _surface(car, 8000, seed=0)
    tgt = _surface(car, 8000, seed=1) @ R.T + t  # an independent sample of the moved car
    res = register_icp(src, tgt)
    theta = np.radians(rotation_error_deg(res.R, R))
    assert theta < np.radians(0.5)
    c = src.mean(axis=0)  # about 10.6 m from the sensor
    assert np.linalg.norm(res.R @ c + res.t - (R @ c + t)) < 0.01  # the car itself lands within 1 cm
    # The transform's translation also carries the rotation error's lever arm about the sensor origin:
    # t_est - t = (R_est c + t_est) - (R c + t) - (R_est - R) c, and |(R_est - R) c| <= 2 sin(theta / 2) |c|.
    # (0.17 deg gives 3.1 cm on one CPU and 2.9 cm on another: a fixed 3 cm bound depended on the machine.)
    assert translation_error(res.t, t) < 0.01 + 2 * np.sin(theta / 2) * np.linalg.norm(c)
    assert res.fitness > 0.8 and 0 < res.inlier_rmse < 0.05
    # Exact copies: the centring and the return to sensor coordinates are exact.
    res = register_icp(src, src @ R.T + t)
    assert rotation_error_deg(res.R, R) < 1e-4 and translation_error(res.t, t) < 1e-6
    np.testing.assert_allclose(res.matrix[:3, :3], res.R)


def test_icp_refuses_fewer_than_three_points():
    with pytest.raises(ValueError, match="at least 3"):
        register_icp(np.zeros((2, 3)), np.random.default_rng(0).random((10, 3)))


# ----------------------------------------------------------------------------------- box sources


def test_noisy_boxes_are_reproducible_per_crop_and_have_the_stated_sigma():
    box = Box(10.0, 2.0, -1.6, 4.0, 1.8, 1.5, 0.3)
    src = BoxSource("noisy", sigma_xy=0.2, sigma_yaw_deg=5.0, seed=7)
    pts = np.zeros((5, 3))
    a, b = src.box_for(pts, box, 12, 3), src.box_for(pts, box, 12, 3)
    assert a == b
    assert src.box_for(pts, box, 13, 3) != a and src.box_for(pts, box, 12, 4) != a
    assert (a.z, a.l, a.w, a.h) == (box.z, box.l, box.w, box.h)
    boxes = [src.box_for(pts, box, f, 1) for f in range(3000)]
    dx = np.array([b.x - box.x for b in boxes])
    dyaw = np.degrees([b.yaw - box.yaw for b in boxes])
    assert np.std(dx) == pytest.approx(0.2, rel=0.06)
    assert np.std(dyaw) == pytest.approx(5.0, rel=0.06)
    assert abs(np.mean(dx)) < 0.02
    # the draw itself: three standard normals in the order x, y, yaw
    z = np.random.default_rng([7, 12, 3]).standard_normal(3)
    assert a.x == pytest.approx(box.x + 0.2 * z[0]) and a.y == pytest.approx(box.y + 0.2 * z[1])
    assert a.yaw == pytest.approx(box.yaw + np.radians(5.0) * z[2])
    assert noisy_box(box, 0.0, 0.0, np.random.default_rng(0)) == box


def test_min_area_rectangle_of_a_rotated_rectangle():
    rng = np.random.default_rng(0)
    uv = rng.uniform([-2, -0.9], [2, 0.9], size=(500, 2))
    uv = np.vstack([uv, [[-2, -0.9], [2, -0.9], [2, 0.9], [-2, 0.9]]])
    a = 0.7
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    angle, lo, hi = min_area_rectangle(uv @ R.T + [5, 1])
    assert angle == pytest.approx(a, abs=1e-9)
    np.testing.assert_allclose(np.sort(hi - lo), [1.8, 4.0], atol=1e-9)


def test_estimated_box_from_a_full_car_and_the_heading_ambiguity(car):
    for yaw in (0.4, 0.4 + np.pi):
        label = car.box(12.0, 4.0, -1.7, yaw)
        pts = _surface(car, 4000, 0, offset=(0, 0, 0)) @ yaw_matrix(yaw).T + [12.0, 4.0, -1.7]
        est = estimate_box(pts, label)
        # ambiguity kept: the yaw is the axis in [-pi/2, pi/2), whatever the heading
        assert est.yaw == pytest.approx(0.4, abs=np.radians(2.0))
        assert np.hypot(est.x - label.x, est.y - label.y) < 0.15
        assert (est.l, est.w, est.h) == (label.l, label.w, label.h)
        resolved = estimate_box(pts, label, heading_prior=True)
        assert abs(np.mod(resolved.yaw - yaw + np.pi, 2 * np.pi) - np.pi) < np.radians(2.0)


def test_estimated_box_is_flush_with_the_visible_sides():
    # Box centre (10, 5), l 4, w 2, yaw 0: spans x 8..12, y 4..6. The sensor (origin) sees the rear face x = 8
    # and the right side y = 4; only the rear half of that side (x 8..10) was scanned.
    # Along x the points span 8..10 (2 m < l), sensor beyond x = 8 -> box 8..12, centre 10 (not 9, the mid of the
    # points).
    # Along y they span 4..6 = w -> centred, 5.
    rng = np.random.default_rng(0)
    rear = np.column_stack([np.full(200, 8.0), rng.uniform(4, 6, 200), rng.uniform(-1.6, -0.2, 200)])
    side = np.column_stack([rng.uniform(8, 10, 200), np.full(200, 4.0), rng.uniform(-1.6, -0.2, 200)])
    rear[:2, 1] = [4.0, 6.0]
    side[0, 0] = 10.0
    label = Box(10.0, 5.0, -1.7, 4.0, 2.0, 1.5, 0.0)
    est = estimate_box(np.vstack([rear, side]), label)
    assert est.yaw == pytest.approx(0.0, abs=1e-9)
    assert (est.x, est.y) == pytest.approx((10.0, 5.0), abs=1e-9)
    assert est.z == np.vstack([rear, side])[:, 2].min()  # bottom at the lowest point
    # BoxSource('estimated') gives the same box
    assert BoxSource("estimated").box_for(np.vstack([rear, side]), label, 0, 0) == est


# ------------------------------------------------------------------------------------- template


def test_template_is_fixed_normalised_and_fills_the_box(tmp_path):
    t1 = template_canonical(1024)
    assert t1.shape == (1024, 3)
    np.testing.assert_array_equal(t1, template_canonical(1024))
    assert np.all(np.abs(t1[:, 0]) <= 0.5 + 1e-9) and np.all(np.abs(t1[:, 1]) <= 0.5 + 1e-9)
    assert np.all(np.abs(t1[:, 2]) <= 0.65)  # side mirrors reach beyond the body box
    assert t1[:, 0].max() - t1[:, 0].min() > 0.98 and t1[:, 1].max() - t1[:, 1].min() > 0.98
    np.testing.assert_array_equal(template_canonical(1024, tmp_path), t1)
    np.testing.assert_array_equal(template_canonical(1024, tmp_path), t1)  # now from the cache file
    assert len(list(tmp_path.glob("template_*.npy"))) == 1
    box = Box(20.0, -3.0, -1.8, 4.6, 1.9, 1.45, 1.1)
    placed = place_template(box, t1)
    local = (placed - box.center) @ box.rotation  # x along the car, y across, z up
    assert local[:, 0].max() - local[:, 0].min() == pytest.approx(4.6, rel=0.02)
    assert local[:, 2].max() - local[:, 2].min() == pytest.approx(1.45, rel=0.02)
    body = np.abs(local[:, 1]) <= 0.95 + 1e-6
    assert body.mean() > 0.97  # all but the mirrors within the box's width
    assert np.allclose(to_canonical(placed, box)[:, 0], t1[:, 0])
    assert len(TEMPLATE_VEHICLES) >= 4


# -------------------------------------------------------------------------------- overlap ratio


def _sphere(n, seed):
    v = np.random.default_rng(seed).standard_normal((n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_overlap_ratio_of_a_hemisphere_is_one_half():
    completion = _sphere(16384, seed=1)  # the whole unit sphere, uniform: each point stands for 4 pi / 16384
    dense = _sphere(40000, seed=0)
    res = overlap_ratio(dense[dense[:, 2] > 0], completion)
    assert res.ratio == pytest.approx(0.5, abs=0.03)
    assert res.radius == pytest.approx(2.0 * point_spacing(completion))
    # A cap z > 0.5 has area 2 pi (1 - 0.5) = pi, a quarter of the sphere's 4 pi.
    assert overlap_ratio(dense[dense[:, 2] > 0.5], completion).ratio == pytest.approx(0.25, abs=0.03)


def test_overlap_ratio_limits_and_a_fixed_radius():
    c = _sphere(2000, seed=2)
    assert overlap_ratio(c, c).ratio == 1.0
    assert overlap_ratio(c + 10.0, c).ratio == 0.0
    assert overlap_ratio(np.zeros((0, 3)), c).ratio == 0.0
    # brute force for a fixed radius
    p = _sphere(300, seed=3)
    p = p[p[:, 0] > 0]
    expect = np.mean(cdist(c, p).min(axis=1) <= 0.1)
    res = overlap_ratio(p, c, radius=0.1)
    assert res.ratio == pytest.approx(expect) and res.radius == 0.1 and res.total == 2000


def test_point_spacing_is_the_median_nearest_neighbour_distance():
    p = np.random.default_rng(4).random((300, 3))
    d = cdist(p, p)
    np.fill_diagonal(d, np.inf)
    assert point_spacing(p) == pytest.approx(np.median(d.min(axis=1)))


def test_icp_is_bitwise_reproducible(car):
    src = _surface(car, 1500, seed=0)
    tgt = _surface(car, 1500, seed=1) @ yaw_matrix(0.05).T + [0.8, 0.1, 0.0]
    runs = [register_icp(src, tgt) for _ in range(5)]
    assert len({(r.fitness, r.inlier_rmse, r.R.tobytes(), r.t.tobytes()) for r in runs}) == 1
