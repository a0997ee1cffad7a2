"""Box errors of ``harness pose`` (harness/metrics/box_metrics.py) against hand-worked cases."""
import numpy as np
import pytest

from harness.metrics.box_metrics import (
    bev_iou,
    bev_iou_many,
    box_errors,
    centre_errors,
    heading_error_deg,
    iou_3d,
    iou_3d_many,
)
from kitti_io.boxes import Box


def _box(x=0.0, y=0.0, z=0.0, l=2.0, w=2.0, h=2.0, yaw_deg=0.0):
    return Box(x, y, z, l, w, h, np.radians(yaw_deg))


@pytest.mark.parametrize("est, gt, period, want", [
    (10, 10, 360, 0.0), (179, -179, 360, 2.0), (-179, 179, 180, 2.0), (10, 190, 360, 180.0),
    (10, 190, 180, 0.0), (10, 100, 360, 90.0), (10, 100, 180, 90.0), (0, 95, 180, 85.0), (0, 95, 360, 95.0),
    (350, 10, 360, 20.0), (720 + 5, -5, 360, 10.0), (0, 270, 360, 90.0), (1, 182, 180, 1.0)])
def test_heading_error_wraps(est, gt, period, want):
    assert heading_error_deg(np.radians(est), np.radians(gt), period) == pytest.approx(want, abs=1e-9)


def test_heading_error_is_vectorised_and_bounded():
    rng = np.random.default_rng(0)
    a, b = rng.uniform(-10, 10, 1000), rng.uniform(-10, 10, 1000)
    e360, e180 = heading_error_deg(a, b, 360), heading_error_deg(a, b, 180)
    assert e360.shape == (1000,) and 0 <= e360.min() and e360.max() <= 180
    assert e180.max() <= 90 and np.all(e180 <= e360 + 1e-9)
    np.testing.assert_allclose(e180, np.minimum(e360, 180 - e360), atol=1e-9)
    with pytest.raises(ValueError):
        heading_error_deg(0.0, 0.0, 0)


def test_centre_errors_hand_worked():
    gt = _box(1.0, 2.0, -1.0, h=1.5)
    est = Box(4.0, 6.0, -0.5, 4.0, 2.0, 1.5, 0.3)  # bottom 3, 4 and 0.5 off
    c = centre_errors(est, gt)
    assert c["xy"] == pytest.approx(5.0) and c["dz"] == pytest.approx(0.5)
    assert c["3d"] == pytest.approx(np.sqrt(25 + 0.25))
    # Another height moves the geometric centre: bottoms level, h 1.5 vs 2.5 -> centres 0.5 apart in z.
    c = centre_errors(Box(1.0, 2.0, -1.0, 2, 2, 2.5, 0.0), gt)
    assert c["xy"] == pytest.approx(0.0) and c["3d"] == pytest.approx(0.5)


def test_bev_and_3d_iou_hand_worked():
    a = _box()  # 2 x 2 x 2 at the origin
    assert bev_iou(a, a) == pytest.approx(1.0) and iou_3d(a, a) == pytest.approx(1.0)
    assert bev_iou(a, _box(x=5)) == 0.0 and iou_3d(a, _box(x=5)) == 0.0
    assert bev_iou(a, _box(x=2)) == pytest.approx(0.0, abs=1e-12)  # touching edges: no area
    # Half shifted along x: intersection 1 x 2 = 2, union 4 + 4 - 2 = 6.
    assert bev_iou(a, _box(x=1)) == pytest.approx(1 / 3)
    assert iou_3d(a, _box(x=1)) == pytest.approx(1 / 3)
    # Same footprint, half shifted in z: 4 x 1 / (8 + 8 - 4).
    assert bev_iou(a, _box(z=1)) == pytest.approx(1.0) and iou_3d(a, _box(z=1)) == pytest.approx(1 / 3)
    # Both: 2 x 1 / (16 - 2) = 1/7.
    assert iou_3d(a, _box(x=1, z=1)) == pytest.approx(1 / 7)
    # No vertical overlap at all.
    assert iou_3d(a, _box(z=3)) == 0.0
    # A square turned by 90 deg is itself; a 2 x 1 rectangle turned by 90 deg: 1 x 1 / (2 + 2 - 1).
    assert bev_iou(a, _box(yaw_deg=90)) == pytest.approx(1.0)
    r = _box(l=2, w=1)
    assert bev_iou(r, _box(l=2, w=1, yaw_deg=90)) == pytest.approx(1 / 3)
    assert bev_iou(r, _box(l=2, w=1, yaw_deg=180)) == pytest.approx(1.0)  # the box has no front in IoU
    # A square against itself turned by 45 deg: a regular octagon, IoU = 1 / sqrt(2).
    assert bev_iou(a, _box(yaw_deg=45)) == pytest.approx(1 / np.sqrt(2))
    # Different sizes, one inside the other: 2 x 2 in 4 x 4 -> 4 / 16.
    assert bev_iou(a, _box(l=4, w=4)) == pytest.approx(0.25)
    assert iou_3d(a, _box(l=4, w=4, h=4)) == pytest.approx(8 / 64)


def test_iou_is_symmetric_and_vectorised():
    rng = np.random.default_rng(3)
    a = [Box(*rng.uniform(-1, 1, 3), *rng.uniform(1, 4, 3), rng.uniform(-3, 3)) for _ in range(20)]
    b = [Box(*rng.uniform(-1, 1, 3), *rng.uniform(1, 4, 3), rng.uniform(-3, 3)) for _ in range(20)]
    np.testing.assert_allclose(bev_iou_many(a, b), bev_iou_many(b, a), atol=1e-12)
    np.testing.assert_allclose(iou_3d_many(a, b), [iou_3d(x, y) for x, y in zip(a, b)])
    v = iou_3d_many(a, b)
    assert np.all((0 <= v) & (v <= 1)) and np.all(v <= bev_iou_many(a, b) + 1e-12)
    with pytest.raises(ValueError):
        bev_iou_many(a, b[:3])


def test_box_errors_columns():
    e = box_errors(_box(x=1, yaw_deg=180), _box())
    assert e["heading_err_360"] == pytest.approx(180) and e["heading_err_180"] == pytest.approx(0)
    assert e["centre_err_xy"] == pytest.approx(1) and e["bev_iou"] == pytest.approx(1 / 3)


def test_summarize_box_errors_by_hand():
    from harness.metrics.box_metrics import summarize_box_errors

    gt = [Box(10.0, 0.0, -1.7, 4.0, 1.6, 1.5, 0.2), Box(20.0, 5.0, -1.7, 4.0, 1.6, 1.5, -0.4),
          Box(5.0, -3.0, -1.7, 4.0, 1.6, 1.5, 1.0)]
    est = [Box(10.3, 0.0, -1.7, 3.88, 1.63, 1.53, 0.2 + np.pi),  # 0.3 m off, flipped
           Box(20.0, 5.4, -1.7, 3.88, 1.63, 1.53, -0.4 + np.radians(2.0)),  # 0.4 m off, 2 deg
           gt[2]]  # exact
    s = summarize_box_errors(est, gt, ["a", "b", "b"], n_boot=200)
    assert s["boxes"] == 3 and s["tracks"] == 2
    assert s["flipped_share"] == pytest.approx(1 / 3)
    assert s["centre_err_xy"]["median"]["estimate"] == pytest.approx(0.3)
    assert s["centre_err_xy"]["mean"]["estimate"] == pytest.approx(0.7 / 3)
    assert s["heading_err_180"]["mean"]["estimate"] == pytest.approx(2.0 / 3)
    assert s["heading_err_360"]["mean"]["estimate"] == pytest.approx(182.0 / 3)
    assert s["size_err_l"]["median"]["estimate"] == pytest.approx(0.12)
    assert s["bev_iou"]["median"]["estimate"] < 1.0 and s["bev_iou"]["mean"]["estimate"] > 0.5
