"""Simulated labels like KITTI's annotators (kitti_io.sim.labels): camera truncation, occlusion seen from
the camera, and the labelling rule; expected values computed by hand from the pinhole model and the
scene's geometry, and against KITTI's own labels in the real sample."""
import numpy as np
import pytest

from kitti_io.boxes import Box
from kitti_io.sim import kitti_layout
from kitti_io.sim.labels import (
    ALL_RULE,
    KITTI_RULE,
    LABEL_MODES,
    P_RECT_02,
    LabelRule,
    camera_center_velo,
    camera_origin,
    camera_truncation,
    contiguous_runs,
    image_box,
    in_image,
    occlusion_level,
    occlusions,
    surface_probes,
    truncation_level,
)
from kitti_io.sim.scene import Scene, box_mesh

F, CU, CV = kitti_layout.FOCAL, kitti_layout.CU, kitti_layout.CV
# Camera 2 of the idealised rig, velodyne frame: 0.27 m ahead, 0.06 m left (its baseline), 0.08 m down.
CAM = np.array([0.27, 0.06, -0.08])
GROUND = -1.73  # the road in the velodyne frame


def pixel(p):
    """Hand-written pinhole projection into camera 2 of a velodyne-frame point: (u, v)."""
    x_cam, y_cam, z_cam = -(p[1] - CAM[1]), -(p[2] - CAM[2]), p[0] - CAM[0]
    return CU + F * x_cam / z_cam, CV + F * y_cam / z_cam


def test_camera_centre_and_projection():
    np.testing.assert_allclose(camera_center_velo(), CAM, atol=1e-12)
    # The projection written to calib_cam_to_cam.txt (P_rect_02) takes a point to pixel().
    p = np.array([12.0, -2.0, -1.0])
    uvw = P_RECT_02 @ np.append(kitti_layout.T_VELO_TO_CAM[:3, :3] @ p + kitti_layout.T_VELO_TO_CAM[:3, 3], 1.0)
    np.testing.assert_allclose(uvw[:2] / uvw[2], pixel(p), atol=1e-9)
    # In the world: the pose's rotation and translation applied to the centre.
    yaw = 0.7
    T = np.eye(4)
    T[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
    T[:3, 3] = [100.0, -20.0, 1.73]
    np.testing.assert_allclose(camera_origin(T), T[:3, :3] @ CAM + T[:3, 3], atol=1e-12)


def test_truncation_straight_ahead_is_zero():
    box = Box(15.0, 0.0, GROUND, 4.0, 1.8, 1.5, 0.0)
    bb = image_box(box)
    assert 0 < bb[0] < bb[2] < 1242 and 0 < bb[1] < bb[3] < 375
    assert camera_truncation(box) == 0.0
    assert truncation_level(camera_truncation(box)) == 0


def test_truncation_half_across_the_left_edge():
    """A box left of the axis, yaw 0: its 2D box runs from the near face's left edge to the far face's
    right edge. With near and far faces at depths 10 and 14 m, choose the right side's offset s (camera x)
    so that u_min = -u_max: (f (s - w) / 10 + cu) = -(f s / 14 + cu) -> s = (w / 10 - 2 cu / f) / (1/10 + 1/14)."""
    w = 1.8
    s = (w / 10 - 2 * CU / F) / (1 / 10 + 1 / 14)
    y_right = CAM[1] - s  # camera x = -(y - 0.06)
    box = Box(CAM[0] + 12.0, y_right + w / 2, GROUND, 4.0, w, 1.5, 0.0)
    u_min = pixel([CAM[0] + 10.0, y_right + w, GROUND])[0]
    u_max = pixel([CAM[0] + 14.0, y_right, GROUND])[0]
    assert u_min == pytest.approx(-u_max, abs=1e-9) and u_max > 0
    assert camera_truncation(box) == pytest.approx(0.5, abs=1e-9)
    assert truncation_level(0.5) == 1


def test_truncation_at_a_hand_computed_fraction():
    """A box across the right edge, every pixel from pixel(): the fraction is the share of its 2D box's
    width beyond u = 1242 (its height lies inside the image)."""
    box = Box(20.0, -15.0, GROUND, 4.0, 1.8, 1.5, 0.0)
    near, far = box.x - 2.0, box.x + 2.0
    u_lo = pixel([far, box.y + 0.9, GROUND])[0]  # left edge of the far face
    u_hi = pixel([near, box.y - 0.9, GROUND])[0]  # right edge of the near face
    v_lo = pixel([far, box.y, GROUND + 1.5])[1]  # the roof's far edge (above the image centre row)
    v_hi = pixel([near, box.y, GROUND])[1]
    assert u_lo < 1242 < u_hi and 0 < v_lo < v_hi < 375
    assert camera_truncation(box) == pytest.approx((u_hi - 1242) / (u_hi - u_lo), abs=1e-9)


def test_truncation_behind_and_beside_the_camera():
    assert image_box(Box(-10.0, 0.0, GROUND, 4.0, 1.8, 1.5, 0.0)) is None
    assert camera_truncation(Box(-10.0, 0.0, GROUND, 4.0, 1.8, 1.5, 0.0)) == 1.0
    # Straddling the camera plane right beside the ego: cut at the near plane, its front still in view.
    beside = Box(1.0, -3.0, GROUND, 4.5, 1.8, 1.5, 0.0)
    t = camera_truncation(beside)
    assert np.isfinite(t) and 0.9 < t < 1.0
    assert truncation_level(t) == 2
    # Far beside the image (behind the camera's field of view, in front of its plane): fully out.
    assert camera_truncation(Box(3.0, 15.0, GROUND, 4.0, 1.8, 1.5, 0.0)) == 1.0


def test_truncation_matches_kitti_object_labels(object_sample):
    """KITTI's object-benchmark truncation is this quantity: ours, with each frame's calibration, agrees
    with the labels' own values (0.06, 0.62, 0.91, 0.98, 1.0, ...) to within 0.01."""
    from kitti_io.sequences import open_sequence

    d = open_sequence("object", root=object_sample)
    checked = truncated = 0
    for f in d.frames:
        c = d.frame_calib(f)
        for o in d.labels(f, ("Car", "Van", "Truck", "Pedestrian", "Cyclist")):
            assert camera_truncation(o.box, c.P2, c.R_rect @ c.T_velo_cam) == pytest.approx(o.truncation, abs=0.01)
            checked += 1
            truncated += o.truncation > 0.05
    assert checked >= 20 and truncated >= 5


def test_truncation_levels_match_kitti_raw_tracklets(kitti_sample):
    """The level thresholds against drive 2011_09_26_0001's Car/Van tracklets: at most 2 of 352 poses
    get another level than the annotators gave."""
    import pykitti

    from kitti_io.tracklets import read_tracklets

    cal = pykitti.raw(str(kitti_sample / "raw"), "2011_09_26", "0001").calib
    T = cal.R_rect_00 @ cal.T_cam0_velo_unrect
    tracks = read_tracklets(kitti_sample / "raw/2011_09_26/2011_09_26_drive_0001_sync/tracklet_labels.xml")
    got = [(truncation_level(camera_truncation(t.box(f), cal.P_rect_20, T)), p.truncation)
           for t in tracks if t.object_type in ("Car", "Van") for f, p in zip(t.frames, t.poses)]
    assert len(got) == 352
    assert sum(a != b for a, b in got) <= 2


def test_truncation_level_thresholds():
    assert [truncation_level(t) for t in (0.0, 0.119, 0.12, 0.5, 0.949, 0.95, 1.0)] == [0, 0, 1, 1, 1, 2, 2]


# --- occlusion ----------------------------------------------------------------------------------------

VEHICLE, WALL, OTHER = 101, 2, 102
N_PROBES = 8000


def vehicle_probes(x_rear: float, y_centre: float, seed: int = 3):
    """A 4 x 2 x 2 m box vehicle with its rear face at x = x_rear (velodyne = world frame), centred on
    y_centre, standing on the road; 2 m tall, so its roof is above the camera and only the rear face
    faces the camera when y_centre = the camera's y. Returns (box, points, normals)."""
    body = Box(0.0, 0.0, 0.0, 4.0, 2.0, 2.0, 0.0)
    pts, nrm = surface_probes(*box_mesh(body), n=N_PROBES, seed=seed, min_z=-1.0)
    shift = np.array([x_rear + 2.0, y_centre, GROUND])
    return Box(x_rear + 2.0, y_centre, GROUND, 4.0, 2.0, 2.0, 0.0), pts + shift, nrm


def test_a_wall_hiding_the_left_half():
    """A thin wall at x = 10 whose right edge lies in the vertical plane y = 0.06 through the camera hides
    exactly the half y > 0.06 of the vehicle's rear face, the only face the camera sees."""
    box, pts, nrm = vehicle_probes(20.0, CAM[1])
    scene = Scene()
    scene.add_box(box, VEHICLE)
    scene.add_mesh(*box_mesh(Box(10.0, CAM[1] + 2.5, -4.0, 0.2, 5.0, 8.0, 0.0)), object_id=WALL)
    calls = []

    def cast(rays):
        calls.append(len(rays))
        return scene.cast_rays(rays)

    (level, amount), = occlusions(cast, pts, np.full(len(pts), VEHICLE), CAM, nrm).values()
    assert len(calls) == 1
    # Independent: the facing probes are those on the rear face (normal -x); weights are the cosines.
    rear = nrm[:, 0] < -0.5
    to_cam = CAM - pts[rear]
    cos = -to_cam[:, 0] / np.linalg.norm(to_cam, axis=1)  # normal (-1, 0, 0) against the way to the camera
    hidden = pts[rear, 1] > CAM[1]
    assert amount == pytest.approx(cos[hidden].sum() / cos.sum(), abs=1e-9)
    # Against the continuum value 0.5: the rear face holds 4 / 40 of the surface, ~800 probes, so the
    # share of them on one side has a standard deviation of sqrt(0.25 / 800) = 0.018; allow 3 of those.
    sigma = np.sqrt(0.25 / rear.sum())
    assert 600 < rear.sum() < 1000
    assert abs(amount - 0.5) <= 3 * sigma
    assert level == occlusion_level(amount) == 2


def test_no_occluder_and_batching():
    """Two vehicles in one call: one behind the wall, one in the clear (amount exactly 0)."""
    box_a, pts_a, nrm_a = vehicle_probes(20.0, CAM[1])
    box_b, pts_b, nrm_b = vehicle_probes(25.0, -6.0, seed=4)
    scene = Scene()
    scene.add_box(box_a, VEHICLE)
    scene.add_box(box_b, OTHER)
    scene.add_mesh(*box_mesh(Box(10.0, CAM[1] + 2.5, -4.0, 0.2, 5.0, 8.0, 0.0)), object_id=WALL)
    owners = np.concatenate([np.full(len(pts_b), OTHER), np.full(len(pts_a), VEHICLE)])
    out = occlusions(scene.cast_rays, np.vstack([pts_b, pts_a]), owners, CAM, np.vstack([nrm_b, nrm_a]))
    assert list(out) == [OTHER, VEHICLE]  # the order owners first appear
    assert out[OTHER] == (0, 0.0)
    assert out[VEHICLE][0] == 2 and abs(out[VEHICLE][1] - 0.5) < 0.06


def test_self_occlusion_is_not_occlusion():
    """A part of the vehicle itself (same object id) in front of its rear face hides half of it: no
    occlusion. The same part under another id occludes."""
    box, pts, nrm = vehicle_probes(20.0, CAM[1])
    part = Box(19.0, CAM[1] + 1.0, GROUND, 0.5, 2.0, 2.5, 0.0)  # a block covering the left half
    for part_id, hidden in ((VEHICLE, False), (OTHER, True)):
        scene = Scene()
        scene.add_box(box, VEHICLE)
        scene.add_box(part, part_id)
        level, amount = occlusions(scene.cast_rays, pts, np.full(len(pts), VEHICLE), CAM, nrm)[VEHICLE]
        if hidden:
            assert 0.4 < amount < 0.6 and level == 2
        else:
            assert (level, amount) == (0, 0.0)


def test_probes_out_of_the_image_do_not_count():
    """A vehicle straddling the image's left edge with a wall hiding the part outside the image: what
    the camera does not see at all is truncation, not occlusion."""
    box, pts, nrm = vehicle_probes(20.0, CAM[1])
    scene = Scene()
    scene.add_box(box, VEHICLE)
    scene.add_mesh(*box_mesh(Box(10.0, CAM[1] + 2.5, -4.0, 0.2, 5.0, 8.0, 0.0)), object_id=WALL)
    mask = pts[:, 1] <= CAM[1]  # as if the image ended at the wall's edge
    assert occlusions(scene.cast_rays, pts, np.full(len(pts), VEHICLE), CAM, nrm, mask)[VEHICLE] == (0, 0.0)
    # Nothing in view: unknown.
    level, amount = occlusions(scene.cast_rays, pts, np.full(len(pts), VEHICLE), CAM, nrm,
                               np.zeros(len(pts), bool))[VEHICLE]
    assert level == 3 and np.isnan(amount)


def test_in_image_mask():
    T = np.eye(4)
    pts = np.array([[20.0, 0.0, -1.0], [-20.0, 0.0, -1.0], [20.0, 30.0, -1.0], [0.27, 0.06, -0.08]])
    np.testing.assert_array_equal(in_image(pts, T), [True, False, False, False])
    # In the world: the same points seen from a pose moved and turned by 90 degrees.
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    T[:3, 3] = [5.0, 7.0, 1.73]
    np.testing.assert_array_equal(in_image(pts @ T[:3, :3].T + T[:3, 3], T), [True, False, False, False])


def test_occlusion_levels():
    assert [occlusion_level(a) for a in (0.0, 0.099, 0.1, 0.399, 0.4, 0.979, 0.98, 1.0)] == [0, 0, 1, 1, 2, 2, 3, 3]
    assert occlusion_level(float("nan")) == 3


def test_probes_face_outward():
    """surface_probes' normals point out of the mesh and probes below min_z are left out."""
    body = Box(0.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0)
    pts, nrm = surface_probes(*box_mesh(body), n=500, seed=1)
    assert len(pts) < 500 and pts[:, 2].min() > 0.08
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0)
    centre = np.array([0.0, 0.0, 0.75])
    assert np.all(np.einsum("ij,ij->i", nrm, pts - centre) > 0)


# --- the rule -----------------------------------------------------------------------------------------

def test_rule_hand_made_cases():
    r = KITTI_RULE
    assert r == LabelRule() and r.mode == "kitti"
    assert r.decide(30.0, 0.0, 0.0, 500)
    assert r.decide(80.0, 0.0, 0.0, 500) and not r.decide(80.01, 0.0, 0.0, 500)
    assert r.decide(30.0, 0.999, 0.0, 500) and not r.decide(30.0, 1.0, 0.0, 500)
    assert r.decide(30.0, 0.0, 0.79, 500) and not r.decide(30.0, 0.0, 0.8, 500)
    assert not r.decide(30.0, 0.0, float("nan"), 500)
    assert r.decide(30.0, 0.0, 0.0, 8) and not r.decide(30.0, 0.0, 0.0, 7)
    got = r.decide(np.array([10.0, 90.0, 10.0, 10.0]), np.array([0.2, 0.0, 1.0, 0.0]),
                   np.array([0.5, 0.0, 0.0, 0.95]), np.array([100, 100, 100, 100]))
    np.testing.assert_array_equal(got, [True, False, False, False])
    assert r.in_view(30.0, 0.5) and not r.in_view(30.0, 1.0) and not r.in_view(81.0, 0.0)
    with pytest.raises(ValueError, match="label mode"):
        LabelRule(mode="some")
    assert LABEL_MODES == ("kitti", "all")


def test_all_mode_is_the_old_rule():
    """Mode "all" labels exactly what drives made before it labelled: every vehicle whose box centre is
    within 80 m horizontally (``np.hypot(box.x, box.y) <= LABEL_RANGE``), whatever else."""
    rng = np.random.default_rng(0)
    xy = rng.uniform(-100, 100, (500, 2))
    r = np.hypot(xy[:, 0], xy[:, 1])
    junk = rng.uniform(0, 1, 500)
    np.testing.assert_array_equal(ALL_RULE.decide(r, junk, junk, np.zeros(500)), r <= 80.0)
    assert ALL_RULE.decide(80.0, 1.0, float("nan"), 0) and not ALL_RULE.decide(80.001)
    assert ALL_RULE.tracks(range(5, 12), [True] * 7) == [list(range(5, 12))]


def test_tracks_bridge_short_gaps_only():
    r = KITTI_RULE  # max_gap 2
    frames = np.arange(10, 22)
    lab = np.ones(12, bool)
    lab[[3, 4]] = False  # a 2-frame gap: bridged
    assert r.tracks(frames, lab) == [list(range(10, 22))]
    lab[5] = False  # now 3 frames: two tracklets
    assert r.tracks(frames, lab) == [[10, 11, 12], list(range(16, 22))]
    lab = np.ones(12, bool)
    lab[[3, 4]] = False
    view = np.ones(12, bool)
    view[4] = False  # out of the image meanwhile: not bridged
    assert r.tracks(frames, lab, view) == [[10, 11, 12], list(range(15, 22))]
    # Unlabelled ends are not labelled, and frames missing from the list are not bridged.
    lab = np.array([False, True, True, False])
    assert r.tracks([0, 1, 2, 3], lab) == [[1, 2]]
    assert r.tracks([0, 1, 3, 4], [True, True, True, True]) == [[0, 1], [3, 4]]
    assert LabelRule(max_gap=0).tracks(frames, np.arange(12) != 6) == [list(range(10, 16)), list(range(17, 22))]
    with pytest.raises(ValueError, match="ascending"):
        r.tracks([3, 2], [True, True])


def test_contiguous_runs():
    assert contiguous_runs([3, 4, 5, 9, 10, 12]) == [[3, 4, 5], [9, 10], [12]]
    assert contiguous_runs([]) == []
