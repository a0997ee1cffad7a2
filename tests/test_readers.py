"""Readers on synthetic fixtures written here and on the real KITTI sample."""
import datetime as dt
import re

import numpy as np
import pytest

from kitti_io.boxes import points_in_boxes
from kitti_io.calib import read_tracking_calib
from kitti_io.crops import frame_crops, make_pairs
from kitti_io.errors import DataError
from kitti_io.raw import read_timestamps
from kitti_io.sequences import city_drives, kitti_root, open_sequence, parse_sequence
from kitti_io.tracking import TrackingSequence, read_tracking_labels
from kitti_io.tracklets import Tracklet, TrackletPose, read_tracklets, write_tracklets
from kitti_io.velodyne import read_bin, write_bin

from .conftest import VELO_TO_CAM_ROT, write_tracking_calib


def test_bin_round_trip_and_bad_size(tmp_path):
    pts = np.arange(40, dtype=np.float32).reshape(10, 4)
    write_bin(tmp_path / "a.bin", pts)
    np.testing.assert_array_equal(read_bin(tmp_path / "a.bin"), pts)
    (tmp_path / "bad.bin").write_bytes(b"\0" * 18)
    with pytest.raises(DataError, match="not a multiple of 16"):
        read_bin(tmp_path / "bad.bin")
    with pytest.raises(DataError, match="not found"):
        read_bin(tmp_path / "missing.bin")


def test_calib_rect_to_velo_hand_worked(tmp_path):
    # R_rect: 90 deg about the camera z axis. p_rect (1, 2, 10) -> p_cam = R_rect^T p_rect = (2, -1, 10)
    # -> velodyne (z_cam, -x_cam, -y_cam) = (10, -2, 1); the translation (0.5, 0, 0) of Tr is then undone.
    R_rect = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    Tr = np.hstack([VELO_TO_CAM_ROT, [[0.5], [0.0], [0.0]]])
    write_tracking_calib(tmp_path / "c.txt", R_rect, Tr)
    calib = read_tracking_calib(tmp_path / "c.txt")
    # p_cam = Rot p_velo + t -> p_velo = Rot^T (p_cam - t): (2 - 0.5, -1, 10) -> (10, -1.5, 1).
    np.testing.assert_allclose(calib.rect_to_velo(np.array([[1.0, 2.0, 10.0]])), [[10.0, -1.5, 1.0]], atol=1e-12)
    (tmp_path / "bad.txt").write_text("P0: 1 2 x\n")
    with pytest.raises(DataError, match="line 1"):
        read_tracking_calib(tmp_path / "bad.txt")


def test_tracking_labels_and_crops(tiny_tracking):
    seq = TrackingSequence(tiny_tracking / "tracking", 3)
    assert seq.frames == [0, 1, 2]
    labels = seq.labels(0)
    assert sorted(o.type for o in labels) == ["Car", "Van"]  # DontCare of frame 1 skipped
    assert [o.type for o in seq.labels(1)] == ["Car"]
    car = [o for o in labels if o.type == "Car"][0]
    b = car.box
    np.testing.assert_allclose([b.x, b.y, b.z, b.l, b.w, b.h, b.yaw], [10, 2, -1.6, 4, 2, 1.5, 0], atol=1e-9)
    assert (car.track_id, car.occlusion, car.truncation) == (7, 1, 0.0)
    counts = [[len(c.points) for c in frame_crops(seq, f)] for f in seq.frames]
    assert counts == [[5], [3], [0]]
    assert seq.timestamp(2) == pytest.approx(0.2)


def test_tracking_label_errors(tmp_path, tiny_tracking):
    calib = read_tracking_calib(tiny_tracking / "tracking/training/calib/0003.txt")
    (tmp_path / "l.txt").write_text("0 1 Car 0 0 0 0 0 1 1 1.5 2 4 0 0\n")
    with pytest.raises(DataError, match="15 columns"):
        read_tracking_labels(tmp_path / "l.txt", calib)
    (tmp_path / "l.txt").write_text("0 1 Car 0 0 0 0 0 1 1 1.5 2 4 0 0 x 0\n")
    with pytest.raises(DataError, match="bad number"):
        read_tracking_labels(tmp_path / "l.txt", calib)


def test_pairs_from_table():
    import pandas as pd
    crops = pd.DataFrame({"track_id": [1, 1, 1, 2, 2, 3], "frame": [0, 1, 3, 5, 6, 9]})
    assert make_pairs(crops, 1).values.tolist() == [[1, 0, 1], [2, 5, 6]]
    assert make_pairs(crops, 2).values.tolist() == [[1, 1, 3]]


def _pose(k: int) -> TrackletPose:
    return TrackletPose(1.5 + k, -2.25, -1.75, 0.0, 0.0, 0.1 * k, 2, k % 3, 1, k % 2, 0.25 * k, 0, 0.5, 1.0, -1)


def test_tracklet_round_trip(tmp_path):
    ts = [Tracklet("Car", 1.5, 1.8, 4.2, 3, tuple(_pose(k) for k in range(4))),
          Tracklet("Van", 2.1, 1.9, 5.0, 0, (_pose(9),))]
    write_tracklets(tmp_path / "t.xml", ts)
    assert read_tracklets(tmp_path / "t.xml") == ts
    assert list(ts[0].frames) == [3, 4, 5, 6]
    assert ts[0].box(5).x == pytest.approx(3.5) and ts[0].box(5).yaw == pytest.approx(0.2)


def test_tracklet_bad_xml(tmp_path):
    (tmp_path / "broken.xml").write_text("<boost_serialization><tracklets><count>1</count>")
    with pytest.raises(DataError, match="not a valid tracklet XML"):
        read_tracklets(tmp_path / "broken.xml")
    bomb = ('<?xml version="1.0"?><!DOCTYPE lolz [<!ENTITY lol "lol"><!ENTITY lol2 "&lol;&lol;&lol;">]>'
            "<boost_serialization><tracklets><count>0</count>&lol2;</tracklets></boost_serialization>")
    (tmp_path / "bomb.xml").write_text(bomb)
    with pytest.raises(DataError, match="EntitiesForbidden"):
        read_tracklets(tmp_path / "bomb.xml")


def test_sequence_names():
    assert len(city_drives()) == 28
    assert parse_sequence("city_00").drive == 1
    ref = parse_sequence("city_05")
    assert (ref.date, ref.drive) == ("2011_09_26", 13)
    assert (parse_sequence("city_24").date, parse_sequence("city_27").drive) == ("2011_09_28", 71)
    assert parse_sequence("tracking_0020").tracking_seq == 20
    ref = parse_sequence("2011_09_26_drive_0005_sync")
    assert (ref.kind, ref.date, ref.drive, ref.name) == ("raw", "2011_09_26", 5, "2011_09_26_drive_0005")
    for bad in ("city_28", "tracking_0021", "drive5"):
        with pytest.raises(DataError, match="valid: city_00..city_27"):
            parse_sequence(bad)


def test_kitti_root_errors(monkeypatch, tmp_path):
    monkeypatch.delenv("KITTI_ROOT", raising=False)
    with pytest.raises(DataError, match="KITTI root not set"):
        kitti_root()
    monkeypatch.setenv("KITTI_ROOT", str(tmp_path))
    assert kitti_root() == tmp_path
    with pytest.raises(DataError, match=r"raw/2011_09_26/2011_09_26_drive_0013_sync: raw drive not found"):
        open_sequence("city_05")


def test_sim_names_are_only_read(monkeypatch, tmp_path):
    """open_sequence never simulates: a sim drive missing or unfinished in the cache is refused with the
    command that makes it (kitti_io.sim.ensure_sim_drive, tests/test_sim_split.py, is what makes it)."""
    monkeypatch.setenv("VPC_SIM_CACHE", str(tmp_path))
    with pytest.raises(DataError, match=r"2099_01_01_drive_0002_sync: the simulation cache does not hold sim_02; "
                                        r"make it with `kitti-io simulate --seq sim_02`"):
        open_sequence("sim_02")
    drive = tmp_path / "raw" / "2099_01_01" / "2099_01_01_drive_0002_sync"
    drive.mkdir(parents=True)
    (drive / "sim.partial.json").write_text("{}")
    (drive / "sim.json").write_text('{"complete": false}')
    with pytest.raises(DataError, match="holds an unfinished simulation of sim_02"):
        open_sequence("sim_02")
    assert sorted(p.name for p in drive.iterdir()) == ["sim.json", "sim.partial.json"]


# ---- the real sample -------------------------------------------------------------------------------

def test_real_tracking_0000(kitti_sample):
    seq = open_sequence("tracking_0000", kitti_sample)
    assert seq.frames == list(range(109, 154))
    # SOURCES.md: the labels put these numbers of points in the Car boxes at frame 130.
    got = {c.track_id: len(c.points) for c in frame_crops(seq, 130)}
    assert {k: got[k] for k in (5, 6, 7, 9, 10, 11, 14)} == {5: 750, 6: 523, 7: 251, 9: 167, 10: 31, 11: 14, 14: 20}
    # Manifest of SOURCES.md: 121027 points in frame 109, the last one all zero.
    pts = seq.points(109)
    assert pts.shape == (121027, 4) and not pts[-1].any()


def test_real_tracking_labels_independent(kitti_sample):
    """Frame 130's Car boxes against a conversion written out here from the raw label text."""
    seq = open_sequence("tracking_0000", kitti_sample)
    text = (kitti_sample / "tracking/training/calib/0000.txt").read_text()
    vals = {ln.split()[0].rstrip(":"): np.array(ln.split()[1:], float) for ln in text.splitlines() if ln.strip()}
    Rr = np.eye(4); Rr[:3, :3] = vals["R_rect"].reshape(3, 3)
    Tv = np.eye(4); Tv[:3, :] = vals["Tr_velo_cam"].reshape(3, 4)
    M = np.linalg.inv(Rr @ Tv)
    for line in (kitti_sample / "tracking/training/label_02/0000.txt").read_text().splitlines():
        f = line.split()
        if int(f[0]) != 130 or f[2] != "Car":
            continue
        p = M @ np.array([float(f[13]), float(f[14]), float(f[15]), 1.0])
        (lab,) = [o for o in seq.labels(130) if o.track_id == int(f[1])]
        np.testing.assert_allclose([lab.box.x, lab.box.y, lab.box.z], p[:3], atol=1e-9)
        assert lab.box.yaw == pytest.approx(-float(f[16]) - np.pi / 2)


def test_real_raw_drive_0001(kitti_sample):
    path = kitti_sample / "raw/2011_09_26/2011_09_26_drive_0001_sync/tracklet_labels.xml"
    ts = read_tracklets(path)
    # SOURCES.md: 15 tracklets, 12 Car, 2 Cyclist, 1 Tram.
    types = [t.object_type for t in ts]
    assert (len(ts), types.count("Car"), types.count("Cyclist"), types.count("Tram")) == (15, 12, 2, 1)
    # First pose straight from the XML text with a regex, independent of the parser.
    xml = path.read_text()
    first = {k: float(re.search(f"<{k}>([^<]+)</{k}>", xml).group(1)) for k in ("tx", "ty", "tz", "rz", "h", "w", "l")}
    p = ts[0].poses[0]
    assert (p.tx, p.ty, p.tz, p.rz) == (first["tx"], first["ty"], first["tz"], first["rz"])
    assert (ts[0].h, ts[0].w, ts[0].l) == (first["h"], first["w"], first["l"])
    assert sum(len(t.poses) for t in ts) == xml.count("<tx>")

    drive = open_sequence("city_00", kitti_sample)  # city_00 is 2011_09_26_drive_0001
    assert drive.frames == []  # the sample ships no scans of this drive
    with pytest.raises(DataError, match="0000000000.bin: velodyne scan not found"):
        drive.points(0)
    assert drive.object_types() == {"Car": 12, "Cyclist": 2, "Tram": 1}
    # Calibration through pykitti, against the numbers of calib_velo_to_cam.txt.
    T = drive.calib.T_cam0_velo_unrect
    assert T[0, 0] == pytest.approx(7.533745e-03) and T[2, 3] == pytest.approx(-2.717806e-01)
    (packet, T_w_imu), = drive.oxts
    assert packet.lat == pytest.approx(49.015003823272) and T_w_imu.shape == (4, 4)
    # Velodyne timestamps: 108 lines, the first 2011-09-26 13:02:25.951199337 (taken as UTC).
    stamps = read_timestamps(drive.root / "velodyne_points/timestamps.txt")
    t0 = dt.datetime(2011, 9, 26, 13, 2, 25, tzinfo=dt.timezone.utc).timestamp() + 0.951199337
    assert len(stamps) == 108 and drive.timestamp(0) == pytest.approx(t0, abs=1e-6)


def test_real_points_in_boxes_against_brute_force(kitti_sample):
    from .test_boxes_canonical import brute_force_inside
    seq = open_sequence("tracking_0000", kitti_sample)
    pts = seq.points(140)
    boxes = [o.box for o in seq.labels(140)]
    mask = points_in_boxes(pts, boxes)
    for b, m in zip(boxes, mask):
        near = np.nonzero(np.hypot(pts[:, 0] - b.x, pts[:, 1] - b.y) < 4)[0]
        ref = np.array([brute_force_inside(pts[i].astype(float), b) for i in near], bool)
        # float32 vs float64 may flip points within a micrometre of a face; require exact agreement elsewhere.
        assert m.sum() == m[near].sum()
        assert np.count_nonzero(m[near] != ref) <= 1
