"""The ``detected`` crops and boxes: region, ground plane, clustering, L-shape fit (harness.inputs.detection)."""
from __future__ import annotations

import numpy as np
import pytest

from harness.inputs.box_sources import BoxSource, estimate_box, lshape_angle
from harness.inputs.detection import (
    CLASS_MEAN_SIZES,
    DetectionParams,
    detect_object,
    detection_region,
    fit_ground_plane,
)
from kitti_io.boxes import Box, points_in_boxes

PLANE = (0.02, -0.01, -1.7)  # z = a x + b y + c


def _ground(cx: float, cy: float, half: float = 9.0, step: float = 0.25) -> np.ndarray:
    g = np.arange(-half, half + 1e-9, step)
    x, y = np.meshgrid(cx + g, cy + g)
    x, y = x.ravel(), y.ravel()
    return np.column_stack([x, y, PLANE[0] * x + PLANE[1] * y + PLANE[2]])


def _faces(box: Box, faces: tuple[str, ...], step: float = 0.08, z0: float = 0.05) -> np.ndarray:
    """Points on vertical faces of ``box`` ('rear': -x end, 'right': -y side), box frame -> velodyne."""
    zs = np.arange(z0, box.h, step)
    out = []
    if "rear" in faces:
        ys = np.arange(-box.w / 2, box.w / 2 + 1e-9, step)
        y, z = np.meshgrid(ys, zs)
        out.append(np.column_stack([np.full(y.size, -box.l / 2), y.ravel(), z.ravel()]))
    if "right" in faces:
        xs = np.arange(-box.l / 2, box.l / 2 + 1e-9, step)
        x, z = np.meshgrid(xs, zs)
        out.append(np.column_stack([x.ravel(), np.full(x.size, -box.w / 2), z.ravel()]))
    local = np.vstack(out)
    return local @ box.rotation.T + box.bottom


def _with_reflectance(p: np.ndarray) -> np.ndarray:
    return np.column_stack([p, np.full(len(p), 0.3)]).astype(np.float32)


def _car_box(x=15.0, y=3.0, yaw=0.3, l=4.2, w=1.8, h=1.5) -> Box:
    return Box(x, y, PLANE[0] * x + PLANE[1] * y + PLANE[2], l, w, h, yaw)


def test_region_is_shifted_by_exactly_the_offset_and_turned_within_bounds():
    label = _car_box()
    p = DetectionParams(offset_m=0.3, yaw_offset_deg=10.0, seed=4)
    regions = [detection_region(label, f, 7, p, "Van", ground_z=-1.6) for f in range(200)]
    shifts = np.array([np.hypot(r.x - label.x, r.y - label.y) for r in regions])
    turns = np.degrees([r.yaw - label.yaw for r in regions])  # the label's yaw 0.3 is in [-pi/2, pi/2)
    np.testing.assert_allclose(shifts, 0.3, atol=1e-9)
    assert np.abs(turns).max() <= 10.0 and np.abs(turns).max() > 8.0  # uniform over the whole range
    # Sizes are the class means and the bottom is the given ground, whatever the label says.
    assert all((r.l, r.w, r.h, r.z) == (*CLASS_MEAN_SIZES["Van"], -1.6) for r in regions)
    assert detection_region(label, 3, 7, p, "Van", -1.6) == regions[3]  # seeded per crop
    assert detection_region(label, 3, 8, p, "Van", -1.6) != regions[3]
    # No heading direction from the label: the turned-around label gives the same axis.
    back = Box(label.x, label.y, label.z, label.l, label.w, label.h, label.yaw + np.pi)
    for f in range(20):
        r, rb = detection_region(label, f, 7, p, "Van", -1.6), detection_region(back, f, 7, p, "Van", -1.6)
        assert -np.pi / 2 <= rb.yaw < np.pi / 2 and rb.yaw == pytest.approx(r.yaw, abs=1e-12)
    # With the heading prior the direction is kept.
    rh = detection_region(back, 5, 7, p, "Van", -1.6, heading_prior=True)
    assert np.cos(rh.yaw - back.yaw) > np.cos(np.radians(10.0)) - 1e-12


def test_ground_plane_is_recovered_under_a_car():
    box = _car_box()
    scan = np.vstack([_ground(15.0, 3.0), _faces(box, ("rear", "right"))])
    # The ground under the car is not seen: a scanner looks at the car, not through it.
    scan = scan[~points_in_boxes(np.column_stack([scan[:, :2], scan[:, 2] + 0.01]), [box])[0]
                | (scan[:, 2] > box.z + 0.02)]
    a, b, c = fit_ground_plane(scan, cell=0.5, inlier=0.15)
    # The cells the car covers hold its lowest face points (5 cm up), within the inlier band: they
    # pull the plane by far less than a millimetre.
    np.testing.assert_allclose([a, b, c], PLANE, atol=1e-3)


def test_lshape_recovers_the_axis_of_an_l_shaped_footprint():
    for yaw in (0.3, 1.2, -0.4):
        box = _car_box(x=0.0, y=0.0, yaw=yaw)
        pts = _faces(box, ("rear", "right"))[:, :2]
        want = np.mod(np.degrees(yaw), 90.0)
        assert abs(np.degrees(lshape_angle(pts)) - want) <= 0.25  # the 0.5-degree grid


def test_lshape_box_on_a_single_rear_face_runs_away_from_the_sensor():
    box = _car_box(x=12.0, y=0.5, yaw=0.05)  # seen from behind: only the rear face
    pts = _faces(box, ("rear",))
    prior = Box(0, 0, 0, *CLASS_MEAN_SIZES["Car"], 0.0)
    est = estimate_box(pts, prior, orientation="lshape")
    assert abs(np.degrees(np.mod(est.yaw - box.yaw + np.pi / 2, np.pi) - np.pi / 2)) < 1.0
    # The rear face is nearest the sensor: the fitted box extends away from it, along +x.
    assert est.x > pts[:, 0].mean() + 1.5
    with pytest.raises(ValueError):
        estimate_box(pts, prior, orientation="hull")


def test_detect_object_keeps_the_car_and_drops_ground_and_a_wall():
    box = _car_box()
    car = _faces(box, ("rear", "right"))
    # A wall 0.4 m beyond the car's left side, inside the region's 0.5 m margin, 0.4 m from the car.
    xs = np.arange(-box.l / 2, box.l / 2, 0.08)
    zs = np.arange(0.05, 2.5, 0.08)
    x, z = np.meshgrid(xs, zs)
    wall = np.column_stack([x.ravel(), np.full(x.size, box.w / 2 + 0.4), z.ravel()]) @ box.rotation.T + box.bottom
    scan = _with_reflectance(np.vstack([_ground(15.0, 3.0), car, wall]))
    params = DetectionParams(offset_m=0.0, yaw_offset_deg=0.0, eps_m=0.3)
    kept, det = detect_object(scan, box, "Car", 0, 1, params)
    above = car[car[:, 2] - (PLANE[0] * car[:, 0] + PLANE[1] * car[:, 1] + PLANE[2]) > params.ground_clearance_m]
    got = {tuple(np.round(p, 4)) for p in kept[:, :3].astype(np.float64)}
    want = {tuple(np.round(p, 4)) for p in above.astype(np.float32).astype(np.float64)}
    assert got == want
    assert det.n_kept == len(above) and det.n_clusters == 2
    np.testing.assert_allclose(det.ground, PLANE, atol=1e-4)
    b = det.box
    assert (b.l, b.w, b.h) == CLASS_MEAN_SIZES["Car"]
    assert abs(np.degrees(np.mod(b.yaw - box.yaw + np.pi / 2, np.pi) - np.pi / 2)) < 1.0
    a, bb, c = det.ground
    assert b.z == pytest.approx(a * b.x + bb * b.y + c, abs=1e-12)  # on the fitted plane
    assert b.z == pytest.approx(PLANE[0] * b.x + PLANE[1] * b.y + PLANE[2], abs=1e-3)
    # Both faces are seen; the box is flush with them and extends away from the sensor.
    assert np.hypot(b.x - box.x, b.y - box.y) < 0.3


@pytest.mark.parametrize("change", ["sizes", "heights", "heading"])
def test_detect_object_owes_nothing_to_the_labels_size_height_or_heading(change):
    """A copy of the label with other sizes (x1.2), another height (1.8 m) or the heading turned by 180 deg,
    its centre kept: the kept points, the region and the box are exactly those of the label (issue 31, 4)."""
    box = _car_box()
    scan = _with_reflectance(np.vstack([_ground(15.0, 3.0), _faces(box, ("rear", "right"))]))
    c = box.center
    if change == "sizes":
        other = Box(box.x, box.y, c[2] - 1.2 * box.h / 2, 1.2 * box.l, 1.2 * box.w, 1.2 * box.h, box.yaw)
    elif change == "heights":
        other = Box(box.x, box.y, c[2] - 0.9, box.l, box.w, 1.8, box.yaw)
    else:
        other = Box(box.x, box.y, box.z, box.l, box.w, box.h, box.yaw + np.pi)
    np.testing.assert_allclose(other.center, c, atol=1e-12)
    params = DetectionParams(offset_m=0.3, yaw_offset_deg=10.0, eps_m=0.3)
    for frame in range(6):
        kept, det = detect_object(scan, box, "Car", frame, 1, params)
        kept2, det2 = detect_object(scan, other, "Car", frame, 1, params)
        assert len(kept) > 100
        np.testing.assert_array_equal(kept2, kept)
        np.testing.assert_allclose(det2.box.as_array(), det.box.as_array(), atol=1e-9)
        np.testing.assert_allclose(det2.region.as_array(), det.region.as_array(), atol=1e-9)


def test_detect_object_with_nothing_in_the_region_gives_the_region_box():
    box = _car_box()
    scan = _with_reflectance(_ground(15.0, 3.0))
    kept, det = detect_object(scan, box, "Car", 0, 1, DetectionParams(offset_m=0.0, yaw_offset_deg=0.0))
    assert len(kept) == 0 and det.n_kept == 0 and det.n_clusters == 0
    assert (det.box.x, det.box.y, det.box.yaw) == (box.x, box.y, box.yaw)  # yaw 0.3: an axis already
    assert (det.box.l, det.box.w, det.box.h) == CLASS_MEAN_SIZES["Car"]
    with pytest.raises(ValueError, match="class-mean size"):
        detect_object(scan, box, "Spaceship", 0, 1, DetectionParams())


def test_detected_box_source_settings_and_box_for():
    bs = BoxSource("detected", heading_prior=True, detection=DetectionParams(offset_m=0.5))
    s = bs.settings()
    assert s["name"] == "detected" and s["heading_prior"] is True and s["detection"]["offset_m"] == 0.5
    assert "sigma_xy" not in s and "detection" not in BoxSource("gt").settings()
    assert "0.5 m" in bs.describe()
    with pytest.raises(ValueError, match="CropSet.completion_box"):
        bs.box_for(np.zeros((3, 4)), _car_box(), 0, 0)
    with pytest.raises(ValueError):
        DetectionParams(eps_m=0.0)


def test_load_crops_with_the_detected_source(tiny_tracking):
    from harness.inputs.crops import load_crops
    from kitti_io.sequences import open_sequence

    drive = open_sequence("tracking_0003", tiny_tracking)
    labelled = load_crops(drive, classes=("Car",))
    bs = BoxSource("detected", detection=DetectionParams(offset_m=0.0, yaw_offset_deg=0.0))
    cs = load_crops(drive, classes=("Car",), box_source=bs)
    assert sorted(cs.crops) == sorted(labelled.crops) and cs.box_source is bs
    for key, c in cs.crops.items():
        assert c.box == labelled.crops[key].box  # the label stays the crop's box
        assert cs.completion_box(key, bs) == cs.detections[key].box
        assert len(c.points) == cs.detections[key].n_kept
    with pytest.raises(ValueError, match="not cut with the detected"):
        labelled.completion_box(next(iter(labelled.crops)), bs)
    assert labelled.completion_box((0, 7), BoxSource("gt")) == labelled.crops[(0, 7)].box

