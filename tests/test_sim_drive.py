"""Simulated drives: written in the KITTI raw layout, read back by pykitti and kitti_io, deterministic."""
import filecmp
import json

import numpy as np
import pykitti
import pytest

from kitti_io.canonical import to_canonical
from kitti_io.cli import main
from kitti_io.crops import frame_crops
from kitti_io.sequences import open_sequence
from kitti_io.sim.drive import RATE_HZ, SIM_DATE, drive_dir, simulate_drive
from kitti_io.sim.street import make_street
from kitti_io.tracklets import read_tracklets

FRAMES = 3


@pytest.fixture(scope="module")
def sim_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("simroot")
    assert main(["simulate", "--seq", "sim_03", "--out", str(root), "--scans", str(FRAMES), "--seed", "5"]) == 0
    return root


def test_layout_and_pykitti(sim_root):
    d = drive_dir(sim_root, 3)
    assert d == sim_root / "raw" / SIM_DATE / f"{SIM_DATE}_drive_0003_sync"
    data = pykitti.raw(str(sim_root / "raw"), SIM_DATE, "0003")
    assert len(data) == FRAMES and len(data.velo_files) == FRAMES
    scan = data.get_velo(1)
    assert scan.shape[1] == 4 and len(scan) > 50_000
    # pykitti's oxts poses, in the velodyne frame and relative to the first, are the street's ego poses.
    sim = json.loads((d / "sim.json").read_text())
    street = make_street(sim["seed"], sim["frames"], RATE_HZ)
    assert sim["street"] == street.params
    T = [o.T_w_imu @ np.linalg.inv(data.calib.T_velo_imu) for o in data.oxts]
    for i in range(1, FRAMES):
        want = np.linalg.inv(street.ego_pose(0.0)) @ street.ego_pose(i / RATE_HZ)
        got = np.linalg.inv(T[0]) @ T[i]
        np.testing.assert_allclose(got[:3, :3], want[:3, :3], atol=1e-6)
        np.testing.assert_allclose(got[:3, 3], want[:3, 3], atol=5e-3)
    # It moved (forwards) as far as its motion along its path says; over 0.2 s chord and arc agree to mm.
    step = (np.linalg.inv(T[0]) @ T[FRAMES - 1])[:3, 3]
    travelled = street.ego_motion.s_at((FRAMES - 1) / RATE_HZ) - street.ego_motion.s_at(0.0)
    assert np.linalg.norm(step) == pytest.approx(travelled, abs=5e-3) and step[0] >= 0


def test_ground_truth_matches_labels(sim_root):
    drive = open_sequence("sim_03", sim_root)
    tracklets = read_tracklets(drive.root / "tracklet_labels.xml")
    import pandas as pd
    vehicles = pd.read_csv(drive.root / "gt" / "vehicles.csv")
    assert list(vehicles["track_id"]) == list(range(len(tracklets)))
    for tid, t in enumerate(tracklets[:5]):
        gt = np.load(drive.root / "gt" / f"{tid}.npy")
        assert gt.shape == (16384, 3)
        # Canonical frame: length 1 along x, height h/l along y (up), width w/l along z; the box leaves
        # the side mirrors out (as KITTI's do), so the cloud may be up to ~2 x 0.2 m wider.
        ext = gt.max(0) - gt.min(0)
        np.testing.assert_allclose(ext[:2], [1.0, t.h / t.l], rtol=0.03)
        assert t.w / t.l * 0.99 <= ext[2] <= (t.w + 0.45) / t.l
        assert t.l == pytest.approx(vehicles.loc[tid, "l"])


def test_a_vehicle_that_leaves_and_comes_back_gets_a_tracklet_per_run(tmp_path):
    """Labelled in frames 0-2 and 5-6 (out of range in 3-4, as on a curving route): two tracklets, each with
    its own id, ground truth and vehicles.csv row naming the same street vehicle."""
    import pandas as pd

    from kitti_io.sim import drive as sim

    street = make_street(5, 8, RATE_HZ)
    a, b = street.vehicles[0].track_id, street.vehicles[1].track_id
    labels = {f: [] for f in range(8)}
    for tid, frames in ((a, (0, 1, 2, 5, 6)), (b, (1, 2, 3))):
        for f in frames:
            labels[f].append({"track_id": tid, "box": [10.0 + f, 2.0, -1.73, 4.5, 1.8, 1.5, 0.1], "occlusion": 0,
                              "amt_occlusion": 0.0, "truncation": 0, "labelled": True, "in_view": True})
    fleet = sim._Fleet(street)
    tracks = sim._tracklets(street, fleet, labels, 8)
    assert [(tid, t.first_frame, len(t.poses)) for tid, t in tracks] == [(a, 0, 3), (b, 1, 3), (a, 5, 2)]
    assert [p.tx for p in tracks[2][1].poses] == [15.0, 16.0]
    sim._write_ground_truth(tmp_path / "gt", street, fleet, [tid for tid, _ in tracks])
    rows = pd.read_csv(tmp_path / "gt" / "vehicles.csv")
    assert list(rows["track_id"]) == [0, 1, 2] and list(rows["street_vehicle"]) == [a, b, a]
    assert list(rows["kind"]) == [street.vehicles[i].kind for i in (a, b, a)]
    assert filecmp.cmp(tmp_path / "gt" / "0.npy", tmp_path / "gt" / "2.npy", shallow=False)


def test_points_lie_on_the_ground_truth_surface(sim_root):
    """Scan points inside a box, canonicalised, sit on that vehicle's complete cloud (range noise aside)."""
    from scipy.spatial import cKDTree
    drive = open_sequence("sim_03", sim_root)
    crops = sorted(frame_crops(drive, 1, ("Car", "Van", "Truck")), key=lambda c: -len(c.points))
    checked = 0
    for crop in crops[:4]:
        q = to_canonical(crop.points, crop.box)
        q = q[(q[:, 1] * crop.box.l) > -crop.box.h / 2 + 0.1]  # drop road points near the box bottom
        gt = np.load(drive.root / "gt" / f"{crop.track_id}.npy")
        d = cKDTree(gt).query(q)[0] * crop.box.l  # metres
        assert np.median(d) < 0.04, (crop.track_id, np.median(d))
        checked += 1
    assert checked == 4


def test_same_seed_same_bytes_and_resume(sim_root, tmp_path):
    root2 = tmp_path / "again"
    simulate_drive(root2, 3, frames=FRAMES, seed=5)
    a, b = drive_dir(sim_root, 3), drive_dir(root2, 3)
    files = ["tracklet_labels.xml", "velodyne_points/data/0000000002.bin", "oxts/data/0000000001.txt", "gt/0.npy"]
    for f in files:
        assert filecmp.cmp(a / f, b / f, shallow=False), f
    # An unfinished drive of an older version (sim.json with complete false, no frame records), frame 2
    # and the end products lost: it is remade, to the same bytes (tests/test_faults_sim.py resumes one).
    root3 = tmp_path / "resumed"
    simulate_drive(root3, 3, frames=FRAMES, seed=5)
    c = drive_dir(root3, 3)
    manifest = json.loads((c / "sim.json").read_text())
    (c / "sim.json").write_text(json.dumps({**manifest, "complete": False}))
    (c / "velodyne_points/data/0000000002.bin").unlink()
    (c / "tracklet_labels.xml").unlink()
    simulate_drive(root3, 3, frames=FRAMES, seed=5)
    for f in files:
        assert filecmp.cmp(a / f, c / f, shallow=False), f


def test_other_seed_differs(sim_root, tmp_path):
    simulate_drive(tmp_path, 3, frames=1, seed=6)
    assert not filecmp.cmp(drive_dir(sim_root, 3) / "velodyne_points/data/0000000000.bin",
                           drive_dir(tmp_path, 3) / "velodyne_points/data/0000000000.bin", shallow=False)


def test_extract_reads_sim(sim_root, tmp_path):
    out = tmp_path / "x"
    assert main(["extract", "--seq", "sim_03", "--kitti-root", str(sim_root), "--out", str(out)]) == 0
    import pandas as pd
    crops = pd.read_csv(out / "crops.csv")
    assert set(crops["frame"]) == set(range(FRAMES)) and (crops["num_points"] > 0).sum() > 5


def _err(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:"), err
    return err[0]


def test_simulate_bad_input(tmp_path, capsys):
    assert main(["simulate", "--seq", "sim_00", "--out", str(tmp_path), "--scans", "0"]) == 2
    assert "at least 1, got 0" in _err(capsys)
    assert main(["simulate", "--seq", "sim_00", "--out", str(tmp_path), "--seed", "1.5"]) == 2
    assert "--seed must be an integer" in _err(capsys)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        import os
        if os.access(ro, os.W_OK):  # root ignores permission bits: use a path under a file instead
            ro = tmp_path / "file"
            ro.write_text("x")
        assert main(["simulate", "--seq", "sim_00", "--out", str(ro / "sub")]) == 2
        assert "not writable" in _err(capsys)
    finally:
        (tmp_path / "ro").chmod(0o700)
    assert main(["simulate", "--seq", "tracking_0000", "--out", str(tmp_path)]) == 2
    assert "sim_NN" in _err(capsys)
