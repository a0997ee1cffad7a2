import math

import numpy as np

from kitti_io.boxes import Box, points_in_boxes
from kitti_io.canonical import from_canonical, to_canonical


def brute_force_inside(p, b: Box) -> bool:
    """Per-point reference: translate, rotate by -yaw with scalar trig, compare with the half sizes."""
    dx, dy, dz = p[0] - b.x, p[1] - b.y, p[2] - b.z
    lx = math.cos(-b.yaw) * dx - math.sin(-b.yaw) * dy
    ly = math.sin(-b.yaw) * dx + math.cos(-b.yaw) * dy
    return abs(lx) <= b.l / 2 and abs(ly) <= b.w / 2 and 0 <= dz <= b.h


def test_points_in_boxes_matches_brute_force():
    rng = np.random.default_rng(0)
    boxes = [Box(*rng.uniform(-8, 8, 2), rng.uniform(-2, 0), *rng.uniform([3, 1.5, 1.3], [5, 2, 2]), rng.uniform(-4, 4))
             for _ in range(7)]
    pts = np.column_stack([rng.uniform(-12, 12, 4000), rng.uniform(-12, 12, 4000), rng.uniform(-2.5, 2.5, 4000)])
    mask = points_in_boxes(pts, boxes)
    ref = np.array([[brute_force_inside(p, b) for p in pts] for b in boxes])
    assert mask.shape == (7, 4000)
    assert ref.sum() > 50  # the test exercises real hits
    np.testing.assert_array_equal(mask, ref)


def test_points_in_box_hand_worked():
    # Heading +y (yaw 90 deg): the 4 m length runs along y, the 2 m width along x.
    b = Box(0.0, 0.0, -1.0, 4.0, 2.0, 1.5, math.pi / 2)
    pts = np.array([
        [0.0, 1.9, -0.5],   # inside, near the front
        [1.9, 0.0, -0.5],   # outside: 1.9 m sideways > w/2
        [0.9, -1.9, 0.4],   # inside, rear right corner region
        [0.0, 0.0, 0.6],    # above the roof (z - bottom = 1.6 > 1.5)
        [0.0, 0.0, -1.01],  # below the bottom
    ])
    np.testing.assert_array_equal(points_in_boxes(pts, [b])[0], [True, False, True, False, False])


def test_points_in_boxes_empty_inputs():
    assert points_in_boxes(np.zeros((0, 3)), [Box(0, 0, 0, 1, 1, 1, 0)]).shape == (1, 0)
    assert points_in_boxes(np.zeros((5, 4)), []).shape == (0, 5)


def test_canonical_hand_worked():
    # Box bottom (10, 5, -1.5), h 1.5 -> centre (10, 5, -0.75); l 4, heading +y (yaw 90 deg).
    b = Box(10.0, 5.0, -1.5, 4.0, 2.0, 1.5, math.pi / 2)
    p = np.array([[10.0, 7.0, 0.0],     # 2 m ahead along the heading, 0.75 m above the centre
                  [9.0, 5.0, -0.75]])   # 1 m to the car's left (-x is left of a +y heading)
    # Box frame: (2, 0, 0.75) and (0, 1, 0); / l = (0.5, 0, 0.1875) and (0, 0.25, 0); swap y,z.
    expected = np.array([[0.5, 0.1875, 0.0], [0.0, 0.0, 0.25]])
    np.testing.assert_allclose(to_canonical(p, b), expected, atol=1e-12)
    np.testing.assert_allclose(from_canonical(expected, b), p, atol=1e-12)


def test_canonical_round_trip_and_extent():
    rng = np.random.default_rng(1)
    for _ in range(5):
        b = Box(*rng.uniform(-30, 30, 2), rng.uniform(-2, 0), *rng.uniform([3, 1.5, 1.3], [5.5, 2, 2.2]),
                rng.uniform(-np.pi, np.pi))
        p = rng.normal(size=(100, 3)) * 3 + b.center
        np.testing.assert_allclose(from_canonical(to_canonical(p, b), b), p, atol=1e-9)
        q = to_canonical(b.corners(), b)
        # The box's corners land on x = +-0.5 (length 1), y (up) = +-h/2l, z = +-w/2l.
        np.testing.assert_allclose(np.sort(np.unique(np.round(np.abs(q), 9), axis=0), axis=0)[0],
                                   [0.5, b.h / (2 * b.l), b.w / (2 * b.l)], atol=1e-9)


def test_corners_are_inside():
    b = Box(1.0, 2.0, -1.7, 4.2, 1.8, 1.5, 0.7)
    shrink = b.center + (b.corners() - b.center) * 0.999
    assert points_in_boxes(shrink, [b]).all()
    grow = b.center + (b.corners() - b.center) * 1.001
    assert not points_in_boxes(grow, [b]).any()
