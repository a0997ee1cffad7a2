"""The simulated drive's KITTI layout: oxts and calibration read back through pykitti, timestamps."""
import numpy as np
import pykitti
import pytest
from pykitti.utils import rotx, roty, rotz

from kitti_io.raw import read_timestamps
from kitti_io.sim import kitti_layout as kl


def _pose(x, y, z, roll, pitch, yaw):
    T = np.eye(4)
    T[:3, :3] = rotz(yaw) @ roty(pitch) @ rotx(roll)
    T[:3, 3] = [x, y, z]
    return T


def test_euler_inverts_pykitti_rotation():
    rng = np.random.default_rng(0)
    for _ in range(20):
        r, p, y = rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(-np.pi, np.pi)
        np.testing.assert_allclose(kl.euler_zyx(rotz(y) @ roty(p) @ rotx(r)), (r, p, y), atol=1e-12)


def test_oxts_and_calibration_round_trip_through_pykitti(tmp_path):
    date, drive = "2099_01_01", "0007"
    ddir = tmp_path / "raw" / date / f"{date}_drive_{drive}_sync"
    kl.write_calibration(ddir.parent)
    # A curving path with a little roll and pitch; world = east, north, up.
    poses = np.stack([_pose(3.0 * i, 0.2 * i**2, 1.73 + 0.01 * i, 0.01 * np.sin(i), -0.02, 0.05 * i)
                      for i in range(12)])
    times = 1000.0 + np.arange(12) / 10
    kl.write_oxts(ddir, poses, times)
    (ddir / "velodyne_points" / "data").mkdir(parents=True)
    data = pykitti.raw(str(tmp_path / "raw"), date, drive)
    T_velo_imu = data.calib.T_velo_imu
    np.testing.assert_allclose(T_velo_imu, kl.T_IMU_TO_VELO, atol=1e-6)
    np.testing.assert_allclose(data.calib.T_cam0_velo_unrect, kl.T_VELO_TO_CAM, atol=1e-6)
    got = np.stack([o.T_w_imu @ np.linalg.inv(T_velo_imu) for o in data.oxts])
    # pykitti puts the first IMU position at the origin: compare poses relative to the first one.
    rel_true = np.linalg.inv(poses[0]) @ poses
    rel_got = np.linalg.inv(got[0]) @ got
    np.testing.assert_allclose(rel_got[:, :3, :3], rel_true[:, :3, :3], atol=1e-9)
    np.testing.assert_allclose(rel_got[:, :3, 3], rel_true[:, :3, 3], atol=2e-3)  # Mercator scale: mm
    # Ground speed of the packet against the path's: 3 m and 0.4 i m per 0.1 s frame at frame i.
    pk = data.oxts[5].packet
    assert np.hypot(pk.vf, pk.vl) == pytest.approx(np.hypot(30.0, 4.0 * 5), rel=0.03)
    assert np.hypot(pk.ve, pk.vn) == pytest.approx(np.hypot(30.0, 4.0 * 5), rel=0.03)


def test_timestamps_round_trip(tmp_path):
    t = 4070952000.25 + np.arange(5) / 10
    kl.write_timestamps(tmp_path / "ts.txt", t)
    assert (tmp_path / "ts.txt").read_text().splitlines()[0] == "2099-01-01 12:00:00.250000000"
    np.testing.assert_allclose(read_timestamps(tmp_path / "ts.txt"), t, atol=1e-6)
