"""Shared fixtures: the real KITTI sample (../shared/data, skipped when absent) and small synthetic drives."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("VPC_SHARED_DATA", REPO.parent / "shared" / "data"))
KITTI_SAMPLE = SHARED_DATA / "kitti"


@pytest.fixture(scope="module")
def one_torch_thread():
    """One torch thread for a module: on the shared 2-core machine two threads stall each other under load."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def kitti_sample() -> Path:
    """The real KITTI sample root (tracking 0000 frames 109-153, 2011_09_26 calibration, drive 0001 tracklets)."""
    if not (KITTI_SAMPLE / "tracking" / "training" / "velodyne" / "0000").is_dir():
        pytest.skip(f"real KITTI sample not found at {KITTI_SAMPLE} (set VPC_SHARED_DATA to its data folder)")
    return KITTI_SAMPLE


# Standard KITTI axes: camera x = -velodyne y, camera y = -velodyne z, camera z = velodyne x.
VELO_TO_CAM_ROT = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def _fmt(a) -> str:
    return " ".join(f"{v:.12e}" for v in np.ravel(a))


def write_tracking_calib(path: Path, R_rect: np.ndarray, Tr: np.ndarray) -> None:
    P = np.hstack([np.eye(3), np.zeros((3, 1))])
    lines = [f"P{i}: {_fmt(P)}" for i in range(4)]
    lines += [f"R_rect {_fmt(R_rect)}", f"Tr_velo_cam {_fmt(Tr)}", f"Tr_imu_velo {_fmt(np.hstack([np.eye(3), np.zeros((3, 1))]))}"]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture
def tiny_tracking(tmp_path) -> Path:
    """A KITTI root with tracking sequence 0003: frames 0-2, identity rectification, standard axes.

    Car track 7 sits at velodyne bottom centre (10, 2, -1.6), l 4, w 2, h 1.5, heading +x in all three
    frames; velodyne x,y,z maps to camera (-y, -z, x), so its label location is (-2, 1.6, 10) and
    rotation_y = -pi/2 (rz = -ry - pi/2 = 0). Frame 0 holds 5 points inside it, frame 1 holds 3, frame
    2 none. A Van (track 8) is labelled in frame 0 only, a DontCare line too.
    """
    root = tmp_path / "kitti"
    tr = root / "tracking" / "training"
    write_tracking_calib(tr / "calib" / "0003.txt", np.eye(3), np.hstack([VELO_TO_CAM_ROT, np.zeros((3, 1))]))
    inside = np.array([[10.0, 2.0, -1.0], [11.9, 2.9, -0.2], [8.1, 1.1, -1.55], [9.0, 2.5, -1.5], [10.5, 1.5, -0.5]])
    outside = np.array([[12.1, 2.0, -1.0], [10.0, 3.1, -1.0], [10.0, 2.0, 0.0], [10.0, 2.0, -1.7], [30.0, 0.0, 0.0]])
    scans = [np.vstack([inside, outside]), np.vstack([inside[:3], outside]), outside]
    for f, pts in enumerate(scans):
        arr = np.hstack([pts, np.full((len(pts), 1), 0.5)]).astype(np.float32)
        p = tr / "velodyne" / "0003" / f"{f:06d}.bin"
        p.parent.mkdir(parents=True, exist_ok=True)
        arr.tofile(p)
    car = "Car 0 1 -1.0 100 100 200 200 1.5 2.0 4.0 -2.0 1.6 10.0 -1.5707963267948966"
    lines = [f"{f} 7 {car}" for f in range(3)]
    lines.append("0 8 Van 0 0 0.0 0 0 10 10 2.0 2.0 5.0 5.0 1.7 20.0 0.0")
    lines.append("1 -1 DontCare -1 -1 -10 0 0 10 10 -1 -1 -1 -1000 -1000 -1000 -10")
    (tr / "label_02").mkdir(parents=True)
    (tr / "label_02" / "0003.txt").write_text("\n".join(lines) + "\n")
    return root
