"""Writing a simulated drive in the KITTI raw layout, so pykitti and kitti_io read it unchanged.

Files, under a KITTI root ``<root>/raw/<date>/``:
  * ``calib_cam_to_cam.txt``, ``calib_velo_to_cam.txt``, ``calib_imu_to_velo.txt``: an idealised
    calibration of the KITTI rig (cameras 0-3 rectified with identity R_rect, velodyne-to-camera the
    exact axis swap with KITTI-like lever arms, IMU axis-aligned with the velodyne);
  * ``<date>_drive_<nnnn>_sync/velodyne_points/{data/NNNNNNNNNN.bin, timestamps*.txt}``;
  * ``<date>_drive_<nnnn>_sync/oxts/{data/NNNNNNNNNN.txt, timestamps.txt, dataformat.txt}``: the IMU pose
    as latitude, longitude, altitude and roll/pitch/yaw, through the inverse of the Mercator projection
    pykitti uses (``pykitti.utils.pose_from_oxts_packet``), so pykitti's ``T_w_imu`` gives back the
    simulated trajectory relative to its first pose;
  * ``tracklet_labels.xml`` (written by :func:`kitti_io.tracklets.write_tracklets`).
"""
from __future__ import annotations

from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np

from ..atomic import atomic_write_text

EARTH_RADIUS = 6378137.0  # metres, as pykitti
ORIGIN_LAT, ORIGIN_LON, ORIGIN_ALT = 49.011, 8.416, 115.0  # Karlsruhe, where KITTI was recorded

# Idealised rig, metres. Camera axes: x right, y down, z forward.
T_VELO_TO_CAM = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, -0.08], [1.0, 0.0, 0.0, -0.27], [0, 0, 0, 1.0]])
T_IMU_TO_VELO = np.array([[1.0, 0, 0, -0.81], [0, 1.0, 0, 0.32], [0, 0, 1.0, -0.80], [0, 0, 0, 1.0]])
FOCAL, CU, CV = 721.5377, 609.5593, 172.854
BASELINES = (0.0, 0.537, -0.06, 0.473)  # cameras 0..3 relative to camera 0 along -x, metres

OXTS_FORMAT = """lat:   latitude of the oxts-unit (deg)
lon:   longitude of the oxts-unit (deg)
alt:   altitude of the oxts-unit (m)
roll:  roll angle (rad),    0 = level, positive = left side up,      range: -pi   .. +pi
pitch: pitch angle (rad),   0 = level, positive = front down,        range: -pi/2 .. +pi/2
yaw:   heading (rad),       0 = east,  positive = counter clockwise, range: -pi   .. +pi
vn:    velocity towards north (m/s)
ve:    velocity towards east (m/s)
vf:    forward velocity, i.e. parallel to earth-surface (m/s)
vl:    leftward velocity, i.e. parallel to earth-surface (m/s)
vu:    upward velocity, i.e. perpendicular to earth-surface (m/s)
ax:    acceleration in x, i.e. in direction of vehicle front (m/s^2)
ay:    acceleration in y, i.e. in direction of vehicle left (m/s^2)
az:    acceleration in z, i.e. in direction of vehicle top (m/s^2)
af:    forward acceleration (m/s^2)
al:    leftward acceleration (m/s^2)
au:    upward acceleration (m/s^2)
wx:    angular rate around x (rad/s)
wy:    angular rate around y (rad/s)
wz:    angular rate around z (rad/s)
wf:    angular rate around forward axis (rad/s)
wl:    angular rate around leftward axis (rad/s)
wu:    angular rate around upward axis (rad/s)
pos_accuracy:  velocity accuracy (north/east in m)
vel_accuracy:  velocity accuracy (north/east in m/s)
navstat:       navigation status (see navstat_to_string)
numsats:       number of satellites tracked by primary GPS receiver
posmode:       position mode of primary GPS receiver (see gps_mode_to_string)
velmode:       velocity mode of primary GPS receiver (see gps_mode_to_string)
orimode:       orientation mode of primary GPS receiver (see gps_mode_to_string)
"""


def _nums(a) -> str:
    return " ".join(f"{v:.6e}" for v in np.ravel(a))


def write_calibration(date_dir: str | Path) -> None:
    """Write the three ``calib_*.txt`` files of the idealised rig into ``<root>/raw/<date>/``.

    The folder is shared by every drive of the date: a file that already holds these bytes is left
    untouched, so drives simulated side by side do not rewrite each other's calibration."""
    d = Path(date_dir)
    d.mkdir(parents=True, exist_ok=True)
    stamp = "calib_time: 01-Jan-2099 00:00:00"
    _write_if_changed(d / "calib_velo_to_cam.txt",
        f"{stamp}\nR: {_nums(T_VELO_TO_CAM[:3, :3])}\nT: {_nums(T_VELO_TO_CAM[:3, 3])}\n"
        "delta_f: 0.000000e+00 0.000000e+00\ndelta_c: 0.000000e+00 0.000000e+00\n")
    _write_if_changed(d / "calib_imu_to_velo.txt",
        f"{stamp}\nR: {_nums(T_IMU_TO_VELO[:3, :3])}\nT: {_nums(T_IMU_TO_VELO[:3, 3])}\n")
    K = np.array([[FOCAL, 0, CU], [0, FOCAL, CV], [0, 0, 1.0]])
    lines = [stamp, "corner_dist: 9.950000e-02"]
    for i, b in enumerate(BASELINES):
        P = np.hstack([K, [[-FOCAL * b], [0.0], [0.0]]])
        lines += [f"S_{i:02d}: 1.392000e+03 5.120000e+02", f"K_{i:02d}: {_nums(K)}", f"D_{i:02d}: {_nums(np.zeros(5))}",
                  f"R_{i:02d}: {_nums(np.eye(3))}", f"T_{i:02d}: {_nums([-b, 0, 0])}",
                  f"S_rect_{i:02d}: 1.242000e+03 3.750000e+02", f"R_rect_{i:02d}: {_nums(np.eye(3))}",
                  f"P_rect_{i:02d}: {_nums(P)}"]
    _write_if_changed(d / "calib_cam_to_cam.txt", "\n".join(lines) + "\n")


def _write_if_changed(path: Path, text: str) -> None:
    try:
        if path.read_text() == text:
            return
    except (OSError, UnicodeDecodeError):
        pass
    atomic_write_text(path, text)


def kitti_timestamp(t: float) -> str:
    """POSIX seconds -> KITTI's ``YYYY-MM-DD HH:MM:SS.fffffffff`` (UTC, nanoseconds)."""
    sec = int(np.floor(t))
    ns = int(round((t - sec) * 1e9))  # split first: t * 1e9 would exceed float64's exact integers
    sec, ns = sec + ns // 1_000_000_000, ns % 1_000_000_000
    base = datetime(1970, 1, 1, tzinfo=timezone.utc) + timedelta(seconds=sec)
    return base.strftime("%Y-%m-%d %H:%M:%S") + f".{ns:09d}"


def write_timestamps(path: str | Path, times: np.ndarray) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, "".join(kitti_timestamp(t) + "\n" for t in times))


def euler_zyx(R: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) with ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (pykitti's oxts convention)."""
    pitch = float(np.arcsin(np.clip(-R[2, 0], -1.0, 1.0)))
    roll = float(np.arctan2(R[2, 1], R[2, 2]))
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    return roll, pitch, yaw


def oxts_lines(T_w_velo: np.ndarray, times: np.ndarray) -> list[str]:
    """One oxts line per frame from (F, 4, 4) world-from-velodyne poses (world: east, north, up; metres).

    Position is the IMU's, written as lat/lon/alt by inverting pykitti's Mercator projection about
    (ORIGIN_LAT, ORIGIN_LON); velocities, accelerations and angular rates are finite differences.
    """
    T_w_imu = T_w_velo @ T_IMU_TO_VELO
    scale = np.cos(np.radians(ORIGIN_LAT))
    mx0 = scale * ORIGIN_LON * np.pi * EARTH_RADIUS / 180.0
    my0 = scale * EARTH_RADIUS * np.log(np.tan((90.0 + ORIGIN_LAT) * np.pi / 360.0))
    pos = T_w_imu[:, :3, 3] - T_w_imu[0, :3, 3]
    lon = (mx0 + pos[:, 0]) * 180.0 / (scale * np.pi * EARTH_RADIUS)
    lat = np.degrees(2.0 * np.arctan(np.exp((my0 + pos[:, 1]) / (scale * EARTH_RADIUS)))) - 90.0
    alt = ORIGIN_ALT + pos[:, 2]
    vel = np.gradient(T_w_imu[:, :3, 3], times, axis=0) if len(times) > 1 else np.zeros((1, 3))
    acc = np.gradient(vel, times, axis=0) if len(times) > 1 else np.zeros((1, 3))
    eul = np.array([euler_zyx(T[:3, :3]) for T in T_w_imu])
    rates = np.gradient(np.unwrap(eul, axis=0), times, axis=0) if len(times) > 1 else np.zeros((1, 3))
    lines = []
    for i, T in enumerate(T_w_imu):
        R = T[:3, :3]
        v_body, a_body = R.T @ vel[i], R.T @ (acc[i] + [0.0, 0.0, 9.81])
        vals = [lat[i], lon[i], alt[i], *eul[i], vel[i, 1], vel[i, 0], v_body[0], v_body[1], vel[i, 2],
                *a_body, *a_body, rates[i, 0], rates[i, 1], rates[i, 2], rates[i, 0], rates[i, 1], rates[i, 2],
                0.02, 0.01]
        lines.append(" ".join(f"{v:.14g}" for v in vals) + " 4 10 5 5 6")
    return lines


def write_oxts(drive_dir: str | Path, T_w_velo: np.ndarray, times: np.ndarray) -> None:
    """Write ``oxts/data/*.txt``, ``oxts/timestamps.txt`` and ``oxts/dataformat.txt`` of a drive."""
    d = Path(drive_dir) / "oxts"
    (d / "data").mkdir(parents=True, exist_ok=True)
    for i, line in enumerate(oxts_lines(T_w_velo, times)):
        atomic_write_text(d / "data" / f"{i:010d}.txt", line + "\n")
    write_timestamps(d / "timestamps.txt", times)
    atomic_write_text(d / "dataformat.txt", OXTS_FORMAT)
