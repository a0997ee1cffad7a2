"""``--seq pcn:DIR`` (issue 14, section 3): a folder in PCN's KITTI car layout as a sequence.

A hand-made PCN folder (PCDs written by hand, corners computed here for known boxes, a tracklet file)
reads back to its boxes, frames, tracks and points; the round trip ``harness export`` -> ``--seq pcn:E``
gives the registration of the source drive (a hand-made tracking drive with overlapping boxes, the
conftest ``tiny_tracking`` drive and, when present, the real sample); every malformed input is one line
and exit code 2.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from harness.cli import main as harness_main
from harness.runs.sequence_list import parse_sequences
from kitti_io.boxes import Box
from kitti_io.cli import main as kitti_main
from kitti_io.crops import frame_crops
from kitti_io.errors import DataError
from kitti_io.sequences import open_sequence, parse_sequence, valid_names_hint

from .conftest import VELO_TO_CAM_ROT, write_tracking_calib

# PCN's corner order, box-local signs (x along l/2, y along w/2, z along h), re-typed from wentaoyuan/pcn
# kitti_util/process_kitti_raw.py (trackletBox) independently of kitti_io/pcn_set.py.
SIGNS = np.array([[-1, 1, 0], [-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 1], [-1, -1, 1], [1, -1, 1], [1, 1, 1]],
                 float)


def corners(box: Box) -> np.ndarray:
    c, s = np.cos(box.yaw), np.sin(box.yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return (SIGNS * [box.l / 2, box.w / 2, box.h]) @ rot.T + [box.x, box.y, box.z]


def write_bbox(path: Path, box: Box) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, corners(box))


def write_pcd(path: Path, pts) -> None:
    """An ascii PCD written by hand (xyz float32)."""
    pts = np.asarray(pts, dtype=np.float32).reshape(-1, 3)
    head = (f"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n"
            f"COUNT 1 1 1\nWIDTH {len(pts)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(pts)}\nDATA ascii\n")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(head + "".join(f"{p[0]!r} {p[1]!r} {p[2]!r}\n" for p in pts.tolist()))


# ------------------------------------------------------------------------------ a hand-made PCN folder

# frame 3: car 0 (track 4) and a van (no tracklet: a track of its own); frame 5: car 0 again; frame 4
# has no file (an empty scan). Car 0 and the van overlap in frame 3 and share the point (12, 2, -1).
CAR3 = Box(10.0, 2.0, -1.6, 4.0, 2.0, 1.5, 0.3)
CAR5 = Box(11.0, 2.5, -1.6, 4.0, 2.0, 1.5, 0.35)
VAN3 = Box(13.0, 2.0, -1.7, 5.0, 2.0, 2.0, -2.9)
SHARED = [12.0, 2.0, -1.0]
PTS = {"frame_3_car_0": [[10.0, 2.0, -1.0], [9.5, 2.25, -0.5], SHARED, [10.0, 2.0, -1.0]],
       "frame_3_van_1": [SHARED, [13.5, 2.0, -0.5], [14.0, 1.5, 0.0]],
       "frame_5_car_0": [[11.0, 2.5, -1.0], [11.5, 3.0, -0.75]]}
BOXES = {"frame_3_car_0": CAR3, "frame_3_van_1": VAN3, "frame_5_car_0": CAR5}


@pytest.fixture
def pcn_dir(tmp_path) -> Path:
    d = tmp_path / "pcn"
    for i, pts in PTS.items():
        write_pcd(d / "cars" / f"{i}.pcd", pts)
        write_bbox(d / "bboxes" / f"{i}.txt", BOXES[i])
    (d / "tracklets").mkdir()
    (d / "tracklets" / "tracklet_4.txt").write_text("frame_3_car_0\nframe_5_car_0\n")
    return d


def test_a_hand_made_folder_reads_back_to_its_boxes_frames_tracks_and_points(pcn_dir):
    drive = open_sequence(f"pcn:{pcn_dir}")
    assert drive.name == f"pcn:{pcn_dir}" and drive.root == pcn_dir
    assert drive.frames == [3, 4, 5] and drive.label_frames == [3, 5]
    labels = {(o.frame, o.type): o for f in drive.frames for o in drive.labels(f)}
    assert set(labels) == {(3, "Car"), (3, "Van"), (5, "Car")}
    assert labels[3, "Car"].track_id == labels[5, "Car"].track_id == 4
    assert labels[3, "Van"].track_id == 5  # in no tracklet file: its own track, after the largest n
    for (f, cls), o in labels.items():
        want = BOXES[f"frame_{f}_{'car' if cls == 'Car' else 'van'}_{0 if cls == 'Car' else 1}"]
        np.testing.assert_allclose(o.box.as_array(), want.as_array(), rtol=0, atol=1e-12)
    assert np.isnan(drive.timestamp(3)) and drive.object_types() == {"Car": 1, "Van": 1}
    # frame 3: the union of both crops in id order (car then van), the shared point once, the car's own
    # repeated point twice (the scan held it twice); intensity 0
    scan = drive.points(3)
    assert scan.dtype == np.float32 and scan.shape == (6, 4) and not scan[:, 3].any()
    np.testing.assert_array_equal(scan[:, :3], np.array(PTS["frame_3_car_0"] + PTS["frame_3_van_1"][1:], np.float32))
    assert drive.points(4).shape == (0, 4)
    np.testing.assert_array_equal(drive.points(5)[:, :3], np.array(PTS["frame_5_car_0"], np.float32))
    # cut back with the boxes, each crop is its file again
    crops = {c.type: c for c in frame_crops(drive, 3, ("Car", "Van"))}
    np.testing.assert_array_equal(crops["Car"].points[:, :3], np.array(PTS["frame_3_car_0"], np.float32))
    np.testing.assert_array_equal(crops["Van"].points[:, :3], np.array(PTS["frame_3_van_1"], np.float32))


def test_relative_folders_names_and_the_hint(pcn_dir, monkeypatch):
    monkeypatch.chdir(pcn_dir.parent)
    drive = open_sequence("pcn:pcn", root="/nonexistent/kitti")  # no KITTI root needed, none used
    assert drive.root == pcn_dir and drive.name == "pcn:pcn"
    assert parse_sequence("pcn:../x").kind == "pcn" and parse_sequences("pcn:../x") == ["pcn:../x"]
    assert "pcn:DIR" in valid_names_hint()
    with pytest.raises(DataError, match="runs alone, not in a comma list"):
        parse_sequences("tracking_0000,pcn:pcn")


# ------------------------------------------------------------------------------ errors: one line, exit 2


def _break(d: Path, case: str) -> str:
    """Spoil the folder ``d`` for ``case``; returns the file (or folder) the message must name."""
    if case == "no_folder":
        return str(d / "missing")
    if case == "no_bboxes":
        for p in (d / "bboxes").iterdir():
            p.unlink()
        (d / "bboxes").rmdir()
        return str(d)
    if case == "pcd_not_a_cloud":
        (d / "cars" / "frame_5_car_0.pcd").write_text("not a point cloud\n")
        return str(d / "cars" / "frame_5_car_0.pcd")
    path = d / "bboxes" / "frame_3_van_1.txt"
    c = corners(VAN3)
    if case == "bbox_not_8x3":
        np.savetxt(path, c[:7])
    elif case == "bbox_not_numbers":
        path.write_text(path.read_text().replace("e", "x", 1))
    elif case == "bbox_not_orthogonal":
        c[[2, 3, 6, 7], 1] += 0.5  # a parallelogram
        np.savetxt(path, c)
    elif case == "bbox_upside_down":
        np.savetxt(path, c[[4, 5, 6, 7, 0, 1, 2, 3]])
    elif case == "bbox_corner_off":
        c[6] += 0.3
        np.savetxt(path, c)
    elif case == "car_without_box":
        path.unlink()
    elif case == "bad_id":
        (d / "cars" / "car_3.pcd").write_text("x")
        return str(d / "cars" / "car_3.pcd")
    elif case == "tracklet_names_missing":
        (d / "tracklets" / "tracklet_9.txt").write_text("frame_7_car_0\n")
        return str(d / "tracklets" / "tracklet_9.txt")
    elif case == "tracklet_twice":
        (d / "tracklets" / "tracklet_9.txt").write_text("frame_3_van_1\nframe_3_van_1\n")
        return str(d / "tracklets" / "tracklet_9.txt")
    return str(path)


CASES = {"no_folder": "not a folder", "no_bboxes": "not a PCN KITTI car set: no bboxes/ folder",
         "pcd_not_a_cloud": "PCD header", "bbox_not_8x3": "expected 8 corners, one per line, 3 numbers each; got 7",
         "bbox_not_numbers": "not a number", "bbox_not_orthogonal": "are not orthogonal",
         "bbox_upside_down": "top (corners 4-7) is not straight above the bottom",
         "bbox_corner_off": "corner 6 is", "car_without_box": "car frame_3_van_1 has no box",
         "bad_id": "not a PCN car id", "tracklet_names_missing": "which has no cars/frame_7_car_0.pcd",
         "tracklet_twice": "which it lists twice"}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_folders_are_one_line_and_exit_2(case, pcn_dir, tmp_path, capsys):
    where = _break(pcn_dir, case)
    folder = tmp_path / "pcn" / "missing" if case == "no_folder" else pcn_dir
    rc = kitti_main(["extract", "--seq", f"pcn:{folder}", "--classes", "Car,Van", "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.count("\n") == 1 and err.startswith(f"error: {where}: "), err
    assert CASES[case] in err, err


def test_harness_refuses_a_bad_folder_and_a_list(pcn_dir, tmp_path, capsys):
    _break(pcn_dir, "bbox_not_orthogonal")
    assert harness_main(["registration", "--seq", f"pcn:{pcn_dir}", "--model", "template", "--quiet",
                         "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "frame_3_van_1.txt: the 8 corners are not a box" in err
    assert harness_main(["registration", "--seq", f"tracking_0000,pcn:{pcn_dir}", "--model", "template", "--quiet",
                         "--out", str(tmp_path / "r")]) == 2
    assert "runs alone" in capsys.readouterr().err


# ------------------------------------------------------------------------------ round trips

KEY = ["track_id", "frame_a", "frame_b"]


def _label(frame: int, track: int, cls: str, box: Box) -> str:
    # velodyne (x, y, z) -> camera (-y, -z, x); rotation_y = -yaw - pi/2; dimensions h w l
    return (f"{frame} {track} {cls} 0 0 0.0 100 100 200 200 {box.h:.9f} {box.w:.9f} {box.l:.9f} "
            f"{-box.y:.9f} {-box.z:.9f} {box.x:.9f} {-box.yaw - np.pi / 2:.12f}")


def _surface(box: Box, n: int, rng) -> np.ndarray:
    """``n`` points on the two box faces seen from the sensor side (x < 0 and y < 0 of the box), inside it."""
    u = rng.uniform(-0.48, 0.48, (n, 3)) * [box.l, box.w, 0.0]
    u[:, 2] = rng.uniform(0.05, 0.95, n) * box.h
    side = rng.random(n) < 0.5
    u[side, 0] = -0.48 * box.l
    u[~side, 1] = -0.48 * box.w
    return u @ box.rotation.T + box.bottom


def _move(box: Box, f: int) -> Box:
    return Box(box.x + 0.9 * f, box.y + 0.15 * f, box.z, box.l, box.w, box.h, box.yaw + np.radians(2.0) * f)


# (track, first box, points per frame 0..4): tracks 2 and 3 overlap (parked nose to tail, boxes that
# intersect) and share their points in the overlap; track 1's frame 2 is empty (no file in the set).
RICH = [(1, Box(12.0, 4.0, -1.7, 4.2, 1.8, 1.5, 0.4), [300, 250, 0, 200, 220]),
        (2, Box(-8.0, -6.0, -1.8, 4.0, 1.8, 1.4, 0.0), [150, 140, 130, 120, 110]),
        (3, Box(-4.4, -6.0, -1.8, 4.0, 1.8, 1.4, 0.05), [90, 100, 80, 70, 60])]


@pytest.fixture(scope="module")
def rich_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("pcnset") / "kitti"
    tr = root / "tracking" / "training"
    write_tracking_calib(tr / "calib" / "0005.txt", np.eye(3), np.hstack([VELO_TO_CAM_ROT, np.zeros((3, 1))]))
    rng = np.random.default_rng(5)
    labels = []
    for f in range(5):
        scan = [np.array([[30.0, 0.0, 0.0], [5.0, -20.0, 1.0], [-3.0, 8.0, -1.5]])]
        for track, box0, counts in RICH:
            box = _move(box0, f) if track == 1 else box0
            labels.append(_label(f, track, "Car", box))
            scan.append(_surface(box, counts[f], rng))
        pts = np.vstack(scan)
        arr = np.hstack([pts, rng.uniform(0, 1, (len(pts), 1))]).astype(np.float32)
        p = tr / "velodyne" / "0005" / f"{f:06d}.bin"
        p.parent.mkdir(parents=True, exist_ok=True)
        arr.tofile(p)
    (tr / "label_02").mkdir(parents=True)
    (tr / "label_02" / "0005.txt").write_text("\n".join(labels) + "\n")
    return root


def _registration(seq: str, out: Path, *extra: str) -> pd.DataFrame:
    assert harness_main(["registration", "--seq", seq, "--model", "template", "--quiet", "--no-figures",
                         "--out", str(out), *extra]) == 0
    return pd.read_csv(out / "pairs.csv")


def _round_trip(seq: str, root: Path, tmp_path: Path, frames: str | None = None):
    """pairs.csv of ``seq`` without the pairs that hold an empty crop (PCN's layout writes no empty crops, so
    those pairs are not in the set), pairs.csv of its export read back as ``pcn:E``, and all of the first."""
    rng = ["--frames", frames] if frames else []
    assert harness_main(["export", "--seq", seq, "--kitti-root", str(root), "--out", str(tmp_path / "E"), "--quiet",
                         *rng]) == 0
    src = _registration(seq, tmp_path / "src", "--kitti-root", str(root), *rng)
    back = _registration(f"pcn:{tmp_path / 'E'}", tmp_path / "back")
    kept = src[(src["n_points_a"] > 0) & (src["n_points_b"] > 0)].reset_index(drop=True)
    return kept, back.sort_values(KEY).reset_index(drop=True), src


def _assert_same_pairs(kept: pd.DataFrame, back: pd.DataFrame) -> None:
    assert list(back.columns) == list(kept.columns)
    pd.testing.assert_frame_equal(back[KEY + ["n_points_a", "n_points_b"]], kept[KEY + ["n_points_a", "n_points_b"]])
    assert back["note"].astype(object).fillna("").tolist() == kept["note"].astype(object).fillna("").tolist()
    for col in back.columns:
        if col not in KEY and col != "note" and pd.api.types.is_float_dtype(kept[col]):
            np.testing.assert_allclose(back[col].to_numpy(float), kept[col].to_numpy(float), rtol=0, atol=1e-9,
                                       equal_nan=True, err_msg=col)


def test_round_trip_of_a_drive_with_overlapping_boxes(rich_root, tmp_path, capsys):
    kept, back, src = _round_trip("tracking_0005", rich_root, tmp_path)
    assert len(src) == 12 and len(kept) == 10 and kept["rot_err_partial"].notna().all()
    _assert_same_pairs(kept, back)
    # the overlap is real: crops of tracks 2 and 3 share points, which the set's scan holds once
    drive = open_sequence(f"pcn:{tmp_path / 'E'}")
    crops = {c.track_id: c for c in frame_crops(drive, 0)}
    shared = {tuple(p) for p in crops[2].points[:, :3].tolist()} & {tuple(p) for p in crops[3].points[:, :3].tolist()}
    assert shared and len(drive.points(0)) == sum(len(c.points) for c in crops.values()) - len(shared)
    assert drive.frames == [0, 1, 2, 3, 4]
    # the other commands run on the set
    capsys.readouterr()
    assert kitti_main(["extract", "--seq", f"pcn:{tmp_path / 'E'}", "--out", str(tmp_path / "x")]) == 0
    assert len(pd.read_csv(tmp_path / "x" / "crops.csv")) == 14
    assert harness_main(["completeness", "--seq", f"pcn:{tmp_path / 'E'}", "--model", "template", "--quiet",
                         "--no-figures", "--out", str(tmp_path / "cc")]) == 0
    assert len(pd.read_csv(tmp_path / "cc" / "completeness.csv")) == 14


def test_round_trip_of_the_tiny_tracking_drive(tiny_tracking, tmp_path):
    kept, back, src = _round_trip("tracking_0003", tiny_tracking, tmp_path)
    assert len(src) == 2 and len(kept) == 1  # (7, 1, 2) holds frame 2's empty crop
    _assert_same_pairs(kept, back)


def test_round_trip_of_the_real_sample(kitti_sample, tmp_path):
    kept, back, src = _round_trip("tracking_0000", kitti_sample, tmp_path, frames="109-118")
    assert len(kept) > 10
    _assert_same_pairs(kept, back)

