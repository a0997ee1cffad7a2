"""The KITTI 3D object benchmark as a sequence (issue 14, section 4): ``object`` / ``object:A-B``.

A synthetic object root written here (hand-made labels whose boxes are known, points inside and outside)
covers the reader without data; the real sample (10 training frames, ``object_sample``) is checked
against a conversion and a points-in-box count written out here from the raw label, calibration and
``.bin`` files, independent of kitti_io.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from kitti_io.calib import read_tracking_calib
from kitti_io.crops import frame_crops, make_pairs
from kitti_io.errors import DataError
from kitti_io.object_frames import ObjectFrames, object_track_id, read_object_labels
from kitti_io.sequences import open_sequence, parse_sequence, valid_names_hint
from kitti_io.tracking import read_tracking_labels

from .conftest import VELO_TO_CAM_ROT

VEHICLES = ("Car", "Van", "Truck")
TR_T = np.array([0.1, -0.2, 0.3])  # camera-from-velodyne translation of the synthetic calibration


def _one_line_error(capsys, needle: str) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err and err.startswith("error: ") and needle in err, err
    return err


# ------------------------------------------------------------------------------------- synthetic root

def _fmt(a) -> str:
    return " ".join(f"{v:.12e}" for v in np.ravel(a))


def _write_object_calib(path: Path) -> None:
    """The object benchmark's spelling: ``P0:``..``P3:``, ``R0_rect:``, ``Tr_velo_to_cam:``, ``Tr_imu_to_velo:``."""
    P = np.hstack([np.eye(3), np.zeros((3, 1))])
    lines = [f"P{i}: {_fmt(P)}" for i in range(4)]
    lines += [f"R0_rect: {_fmt(np.eye(3))}", f"Tr_velo_to_cam: {_fmt(np.hstack([VELO_TO_CAM_ROT, TR_T[:, None]]))}",
              f"Tr_imu_to_velo: {_fmt(P)}"]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


# A Car whose velodyne bottom centre is (5, -3, -1.7), l 4, w 1.8, h 1.5, heading +y (yaw pi/2).
# Camera = (-y, -z, x) + (0.1, -0.2, 0.3) = (3.1, 1.5, 5.3); rotation_y = -yaw - pi/2 = -pi.
CAR = "Car 0.25 1 0.0 100 100 200 200 1.50 1.80 4.00 3.10 1.50 5.30 -3.141592653589793"
CAR_BOX = (5.0, -3.0, -1.7, 4.0, 1.8, 1.5, math.pi / 2)
# Inside: with yaw pi/2 the length runs along velodyne y (|dy| <= 2), the width along x (|dx| <= 0.9).
INSIDE = [[5.0, -3.0, -1.0], [5.8, -1.2, -0.3], [4.2, -4.9, -1.65]]
# Outside: 1.0 across (inside if the yaw were 0), 2.1 along, 0.1 above and 0.1 below, far away.
OUTSIDE = [[6.0, -3.0, -1.0], [5.0, -0.9, -1.0], [5.0, -3.0, -0.1], [5.0, -3.0, -1.8], [30.0, 0.0, 0.0]]
DONTCARE = "DontCare -1 -1 -10 0 0 10 10 -1 -1 -1 -1000 -1000 -1000 -10"
# A Van 20 m ahead (velodyne bottom (20, 0, -1.7), l 5, w 2, h 2, yaw 0): camera (0.1, 1.5, 20.3), ry -pi/2.
VAN = "Van 0.00 0 0.0 0 0 10 10 2.00 2.00 5.00 0.10 1.50 20.30 -1.5707963267948966"


def _write_scan(path: Path, pts) -> None:
    arr = np.hstack([np.asarray(pts, float), np.full((len(pts), 1), 0.5)]).astype(np.float32)
    path.parent.mkdir(parents=True, exist_ok=True)
    arr.tofile(path)


@pytest.fixture
def tiny_object(tmp_path) -> Path:
    """A KITTI root with object frames 7 and 8 holding the same Car box (as two unrelated frames would).

    Frame 7: the Car on line 1 (track id 7000), all 3 inside points; frame 8: a DontCare line, the Car on
    line 2 (8001) with the first 2 inside points, the Van on line 3 (8002) with 1 point."""
    root = tmp_path / "kitti"
    tr = root / "object" / "training"
    for f, labels, pts in ((7, [CAR], INSIDE + OUTSIDE),
                           (8, [DONTCARE, CAR, VAN], INSIDE[:2] + OUTSIDE + [[21.0, 0.5, -1.0]])):
        _write_object_calib(tr / "calib" / f"{f:06d}.txt")
        (tr / "label_2").mkdir(parents=True, exist_ok=True)
        (tr / "label_2" / f"{f:06d}.txt").write_text("\n".join(labels) + "\n")
        _write_scan(tr / "velodyne" / f"{f:06d}.bin", pts)
    return root


def test_synthetic_boxes_crops_and_track_ids(tiny_object):
    drive = open_sequence("object", tiny_object)
    assert isinstance(drive, ObjectFrames) and drive.name == "object"
    assert drive.frames == [7, 8] and drive.label_frames == [7, 8]
    (car7,) = drive.labels(7)
    np.testing.assert_allclose(car7.box.as_array(), CAR_BOX, atol=1e-9)
    assert (car7.track_id, car7.type, car7.occlusion, car7.truncation) == (7000, "Car", 1, 0.25)
    assert [(o.track_id, o.type) for o in drive.labels(8)] == [(8001, "Car"), (8002, "Van")]  # DontCare skipped
    assert drive.object_types() == {"Car": 2, "Van": 1}  # one "track" per box
    assert object_track_id(8, 2) == 8002
    crops = {f: [(c.track_id, len(c.points)) for c in frame_crops(drive, f, ("Car", "Van"))] for f in drive.frames}
    assert crops == {7: [(7000, 3)], 8: [(8001, 2), (8002, 1)]}
    np.testing.assert_allclose(frame_crops(drive, 7)[0].points[:, :3], INSIDE, atol=1e-6)
    assert math.isnan(drive.timestamp(7))
    assert drive.frame_calib(8).T_velo_cam[:3, 3].tolist() == pytest.approx(TR_T.tolist())
    # The same box as two crops of one frame apart pairs only when the track ids agree: here they do not.
    table = pd.DataFrame([c.row() for f in drive.frames for c in frame_crops(drive, f, ("Car", "Van"))])
    assert len(make_pairs(table)) == 0 and len(make_pairs(table, mode="first")) == 0
    assert len(make_pairs(table.assign(track_id=1))) == 1  # ...as a shared id would


def test_synthetic_conversion_is_the_tracking_readers(tiny_object, tmp_path):
    """The same line in the tracking format, read by kitti_io.tracking, gives the identical box."""
    calib_path = tiny_object / "object/training/calib/000008.txt"
    calib = read_tracking_calib(calib_path)
    obj = read_object_labels(tiny_object / "object/training/label_2/000008.txt", calib, 8)
    (tmp_path / "t.txt").write_text(f"8 5 {CAR}\n8 6 {VAN}\n")
    trk = read_tracking_labels(tmp_path / "t.txt", calib)[8]
    assert [o.box for o in obj] == [o.box for o in trk]
    assert [(o.type, o.occlusion, o.truncation) for o in obj] == [(o.type, o.occlusion, o.truncation) for o in trk]


def test_synthetic_ranges(tiny_object):
    assert open_sequence("object:7-8", tiny_object).frames == [7, 8]
    d = open_sequence("object:000008", tiny_object)
    assert (d.name, d.frames, [o.track_id for o in d.labels(8)]) == ("object:8", [8], [8001, 8002])
    # Object frames are independent: an id range is the ids of it that have a scan (issue 33).
    assert open_sequence("object:6-8", tiny_object).frames == [7, 8]
    with pytest.raises(DataError,
                       match=r"object:9-20: no object scan in this range; its scans are ids 7-8 \(2 scans\)"):
        open_sequence("object:9-20", tiny_object)
    with pytest.raises(DataError, match=r"object/training/velodyne: KITTI object benchmark not found \(expected "):
        open_sequence("object", tiny_object / "object")  # a root without object/


@pytest.mark.parametrize("line, reason", [
    ("Car 0 1 0 1 1 2 2 1.5 1.8 4.0 3.1 1.5 5.3", "line 2: 14 columns, expected 15 (type truncated"),
    ("Car 0 1 0 1 1 2 2 1.5 1.8 4.0 3.1 1.5 5.3 -1.5 0.9 7", "line 2: 17 columns, expected 15"),
    ("Car 0 1 0 1 1 2 2 1.5 1.8 4.0 3.1 x 5.3 -1.5", "line 2: bad number"),
    ("Car 0 1 0 1 1 2 2 1.5 nan 4.0 3.1 1.5 5.3 -1.5", "line 2: a value is not finite"),
    ("Car 0 1.5 0 1 1 2 2 1.5 1.8 4.0 3.1 1.5 5.3 -1.5", "line 2: occluded must be an integer, got '1.5'"),
    ("Car 0 1 0 1 1 2 2 1.5 1.8 -4.0 3.1 1.5 5.3 -1.5", "line 2: box size h w l must be > 0, got 1.5 1.8 -4.0"),
])
def test_malformed_label_line_is_one_line_naming_file_and_line(tiny_object, line, reason, capsys):
    from kitti_io.cli import main

    label = tiny_object / "object/training/label_2/000007.txt"
    label.write_text(f"{CAR}\n{line}\n")
    with pytest.raises(DataError) as e:
        open_sequence("object:7", tiny_object)
    assert e.value.path == str(label) and e.value.reason.startswith(reason), e.value
    assert main(["info", "--seq", "object:7", "--kitti-root", str(tiny_object)]) == 2
    _one_line_error(capsys, f"{label}: {reason}")


def test_missing_label_or_calibration_file(tiny_object):
    (tiny_object / "object/training/label_2/000008.txt").unlink()
    with pytest.raises(DataError, match=r"label_2/000008\.txt: label file not found"):
        open_sequence("object", tiny_object)
    assert open_sequence("object:7", tiny_object).frames == [7]
    (tiny_object / "object/training/calib/000007.txt").unlink()
    with pytest.raises(DataError, match=r"calib/000007\.txt: calibration file not found"):
        open_sequence("object:7", tiny_object)


def test_sequence_names_and_their_errors():
    assert parse_sequence("object") == parse_sequence("object")
    assert (parse_sequence("object").kind, parse_sequence("object").object_ids) == ("object", None)
    for name, (norm, ids) in {"object:0-99": ("object:0-99", (0, 99)),
                              "object:000010-000020": ("object:10-20", (10, 20)),
                              "object:5": ("object:5", (5, 5)), "object:5-5": ("object:5", (5, 5)),
                              "object:7480": ("object:7480", (7480, 7480))}.items():
        ref = parse_sequence(name)
        assert (ref.name, ref.kind, ref.object_ids) == (norm, "object", ids)
    forms = "expected object, object:A or object:A-B with object ids 0 <= A <= B (e.g. object:0-99)"
    for bad in ("object:", "object:a", "object:5-", "object:-5", "object:1-2-3", "object:0..9", "object: 3"):
        with pytest.raises(DataError) as e:
            parse_sequence(bad)
        assert e.value.reason == f"sequence '{bad}': {forms}"
    with pytest.raises(DataError, match=r"^sequence 'object:9-3': the id range runs backwards \(9 > 3\); expected"):
        parse_sequence("object:9-3")
    with pytest.raises(DataError, match=r"object ids have at most 6 digits \(<= 999999\), got 1000000"):
        parse_sequence("object:0-1000000")
    with pytest.raises(DataError, match="valid: .*object or object:A-B"):
        parse_sequence("objects")
    assert "object:A-B" in valid_names_hint()


def test_harness_sequence_lists_take_object_names():
    from harness.runs.sequence_list import parse_sequences

    assert parse_sequences("object:0-5,object:1206, object") == ["object:0-5", "object:1206", "object"]
    with pytest.raises(DataError, match=r"^--seq 'object:0..5': object-benchmark ids are a range A-B: object:A-B"):
        parse_sequences("object:0..5")
    with pytest.raises(DataError, match="sequence 'object:5' is named twice"):
        parse_sequences("object:5,object:5-5")


def test_help_texts_name_the_object_benchmark():
    from harness.cli import build_parser as harness_parser
    from kitti_io.cli import SEQ_HELP

    assert "object:A-B" in SEQ_HELP
    sub = harness_parser()._subparsers._group_actions[0].choices
    for command in ("registration", "completeness", "shape"):
        (seq,) = [a for a in sub[command]._actions if "--seq" in a.option_strings]
        assert "object / object:A-B" in seq.help and "no pairs" in seq.help


def test_synthetic_extract_and_registration_refused(tiny_object, tmp_path, capsys):
    from harness.cli import main as harness_main
    from kitti_io.cli import main

    out = tmp_path / "x"
    assert main(["extract", "--seq", "object:7-8", "--kitti-root", str(tiny_object), "--classes", "Car,Van",
                 "--out", str(out)]) == 0
    assert "3 crops (0 empty) in 2 frames, 0 pairs" in capsys.readouterr().out
    crops = pd.read_csv(out / "crops.csv")
    assert crops[["frame", "track_id", "type", "num_points"]].values.tolist() == \
        [[7, 7000, "Car", 3], [8, 8001, "Car", 2], [8, 8002, "Van", 1]]
    assert crops["seq"].unique().tolist() == ["object:7-8"] and crops["timestamp"].isna().all()
    assert (sorted(p.name for p in (out / "crops").iterdir())
            == ["000007_7000.pcd", "000008_8001.pcd", "000008_8002.pcd"])
    assert pd.read_csv(out / "pairs.csv").columns.tolist() == ["track_id", "frame_a", "frame_b"]
    assert len(pd.read_csv(out / "pairs.csv")) == 0
    reg = tmp_path / "reg"
    assert harness_main(["registration", "--seq", "object:7-8", "--kitti-root", str(tiny_object), "--model", "template",
                         "--out", str(reg), "--no-figures", "--quiet"]) == 2
    _one_line_error(capsys, "registration needs tracks (pairs of frames of one vehicle), and object:7-8, the KITTI "
                            "object benchmark, has none")
    assert not reg.exists()


# ------------------------------------------------------------------------------------- the real sample

def _independent_boxes(training: Path, frame: int) -> list[tuple[int, str, np.ndarray, float, float, float, float]]:
    """(line index, type, velodyne bottom centre, l, w, h, yaw) of the vehicle lines, from the raw text:
    ``p_velo = inv(R0_rect @ Tr_velo_to_cam) @ p_rect``, ``yaw = -rotation_y - pi/2`` (docs/design.md)."""
    vals = {}
    for ln in (training / "calib" / f"{frame:06d}.txt").read_text().splitlines():
        if ln.strip():
            key, *numbers = ln.split()
            vals[key.rstrip(":")] = np.array(numbers, float)
    R = np.eye(4)
    R[:3, :3] = vals["R0_rect"].reshape(3, 3)
    T = np.eye(4)
    T[:3, :] = vals["Tr_velo_to_cam"].reshape(3, 4)
    M = np.linalg.inv(R @ T)
    out = []
    for k, ln in enumerate((training / "label_2" / f"{frame:06d}.txt").read_text().splitlines()):
        f = ln.split()
        if f and f[0] in VEHICLES:
            h, w, l, x, y, z, ry = (float(v) for v in f[8:15])
            out.append((k, f[0], (M @ [x, y, z, 1.0])[:3], l, w, h, -ry - math.pi / 2))
    return out


def _brute_force_mask(raw: np.ndarray, bottom, l, w, h, yaw) -> np.ndarray:
    """Every point of the scan tested in float64: shift to the bottom centre, rotate by -yaw, compare."""
    q = raw[:, :3].astype(np.float64) - bottom
    lx = math.cos(yaw) * q[:, 0] + math.sin(yaw) * q[:, 1]
    ly = -math.sin(yaw) * q[:, 0] + math.cos(yaw) * q[:, 1]
    return (np.abs(lx) <= l / 2) & (np.abs(ly) <= w / 2) & (q[:, 2] >= 0) & (q[:, 2] <= h)


def test_real_class_counts_and_frames(object_sample):
    drive = open_sequence("object", object_sample)
    assert drive.frames == [0, 1, 2, 3, 4, 5, 1206, 1497, 1966, 4587]
    # SOURCES.md: 20 Car, 12 Van and 5 Truck boxes over the 10 frames; the other classes as the files hold.
    assert drive.object_types() == {"Car": 20, "Cyclist": 1, "Misc": 1, "Pedestrian": 2, "Truck": 5, "Van": 12}
    # The same numbers straight from the label text.
    words = [ln.split()[0] for p in sorted((object_sample / "object/training/label_2").glob("*.txt"))
             for ln in p.read_text().splitlines() if ln.strip()]
    assert {c: words.count(c) for c in VEHICLES} == {"Car": 20, "Van": 12, "Truck": 5}
    assert words.count("DontCare") == 22 and drive.label_frames == [0, 1, 2, 3, 4, 5, 1206, 1497, 1966, 4587]
    # The four urban frames (raw drive 0052, SOURCES.md): 15 Car, 12 Van, 4 Truck.
    urban = [o.type for f in (1206, 1497, 1966, 4587) for o in drive.labels(f, VEHICLES)]
    assert {c: urban.count(c) for c in VEHICLES} == {"Car": 15, "Van": 12, "Truck": 4}
    assert open_sequence("object:0-5", object_sample).frames == [0, 1, 2, 3, 4, 5]
    assert open_sequence("object:0-1206", object_sample).frames == [0, 1, 2, 3, 4, 5, 1206]  # ids, not a sequence


def test_real_crops_against_an_independent_points_in_box_count(object_sample):
    """Every vehicle crop of the 10 frames: the same scan rows as a brute-force float64 test of every point
    against the box converted here from the label and calibration text, with the track id frame*1000+line."""
    training = object_sample / "object" / "training"
    drive = open_sequence("object", object_sample)
    per_class: dict[str, list[int]] = {c: [] for c in VEHICLES}
    checked = 0
    for f in drive.frames:
        raw = np.fromfile(training / "velodyne" / f"{f:06d}.bin", dtype="<f4").reshape(-1, 4)
        checked += len(raw)
        crops = {c.track_id: c for c in frame_crops(drive, f, VEHICLES)}
        boxes = _independent_boxes(training, f)
        assert sorted(crops) == [f * 1000 + k for k, *_ in boxes]
        for k, typ, bottom, l, w, h, yaw in boxes:
            c = crops[f * 1000 + k]
            assert c.type == typ
            np.testing.assert_allclose(c.box.as_array(), [*bottom, l, w, h, yaw], atol=1e-9)
            mask = _brute_force_mask(raw, bottom, l, w, h, yaw)
            np.testing.assert_array_equal(c.points, raw[mask])  # the same rows, in scan order
            per_class[typ].append(int(mask.sum()))
    # Every scan's points were tested (SOURCES.md: about 112k-127k points each).
    assert checked == 1_167_732
    assert {c: len(v) for c, v in per_class.items()} == {"Car": 20, "Van": 12, "Truck": 5}
    # What the independent count finds (every vehicle box holds points; frame 1206's boxes line by line).
    assert {c: sum(v) for c, v in per_class.items()} == {"Car": 15_660, "Van": 9_307, "Truck": 65_282}
    assert min(min(v) for v in per_class.values()) == 9  # the Car 58 m away in frame 1
    assert [len(c.points) for c in frame_crops(drive, 1206, VEHICLES)] == [952, 5016, 13647, 2365, 181, 144, 104, 95]
    table = pd.DataFrame([c.row() for f in drive.frames for c in frame_crops(drive, f, VEHICLES)])
    assert len(table) == 37 and table["track_id"].is_unique and len(make_pairs(table)) == 0


def test_real_extract(object_sample, tmp_path, capsys):
    from kitti_io.cli import main

    out = tmp_path / "x"
    assert main(["extract", "--seq", "object:1206", "--kitti-root", str(object_sample), "--classes", "Car,Van,Truck",
                 "--out", str(out)]) == 0
    assert "8 crops (0 empty) in 1 frames, 0 pairs" in capsys.readouterr().out
    crops = pd.read_csv(out / "crops.csv")
    assert crops["track_id"].tolist() == list(range(1206000, 1206008))
    assert crops["num_points"].tolist() == [952, 5016, 13647, 2365, 181, 144, 104, 95]
    assert len(pd.read_csv(out / "pairs.csv")) == 0
    # --frames picks ids of `object` too; the sample's ids have gaps, which are no missing scans: the frames
    # are independent, so the default is every id with a scan (issue 33).
    out2 = tmp_path / "y"
    assert main(["extract", "--seq", "object", "--kitti-root", str(object_sample), "--frames", "0-5", "--out",
                 str(out2)]) == 0
    assert pd.read_csv(out2 / "crops.csv")[["frame", "track_id", "num_points"]].values.tolist() == \
        [[1, 1001, 9], [2, 2001, 67], [3, 3000, 674], [4, 4000, 78], [4, 4001, 26]]
    capsys.readouterr()
    assert main(["extract", "--seq", "object", "--kitti-root", str(object_sample), "--out", str(tmp_path / "z")]) == 0
    assert "20 crops (0 empty) in 10 frames, 0 pairs" in capsys.readouterr().out


def test_real_completeness_and_shape_run_and_registration_is_refused(object_sample, tmp_path, capsys):
    from harness.cli import main

    base = ["--seq", "object:1206", "--kitti-root", str(object_sample), "--model", "template", "--no-figures",
            "--quiet"]
    assert main(["completeness", *base, "--out", str(tmp_path / "c")]) == 0
    comp = pd.read_csv(tmp_path / "c" / "completeness.csv")
    assert sorted(comp["track_id"]) == [1206000, 1206001, 1206004, 1206006]  # the 4 Cars of frame 1206
    assert comp["overlap_ratio"].between(0, 1).all()

    assert main(["shape", *base, "--mmd-refs", "20", "--out", str(tmp_path / "s")]) == 0
    shape = pd.read_csv(tmp_path / "s" / "shape.csv")
    tpl = shape[shape["model"] == "template"]
    assert sorted(tpl["track_id"]) == [1206000, 1206001, 1206004, 1206006]
    assert tpl["num_points"].sort_values().tolist() == [104, 181, 952, 5016]
    # No other frame of a track: no hidden-surface reference (a note says so) and no consistency pair...
    assert (shape["n_hidden"].fillna(0) == 0).all() and shape["hidden_recall_0.05"].isna().all()
    assert shape["consistency_l1"].isna().all()
    assert tpl["note"].str.startswith("hidden set too small (0 < 20 points)").all()
    # ...but Fidelity and MMD are computed: finite, the input's Fidelity 0 (each point is its own nearest).
    assert np.isfinite(tpl[["fidelity_l1", "fidelity_l2", "mmd_l1", "mmd_l2"]].to_numpy()).all()
    assert (shape.loc[shape["model"] == "input", "fidelity_l1"] == 0).all()

    reg = tmp_path / "r"
    assert main(["registration", *base, "--out", str(reg)]) == 2
    err = _one_line_error(capsys, "registration needs tracks (pairs of frames of one vehicle)")
    assert err == (f"error: {object_sample / 'object' / 'training'}: registration needs tracks (pairs of frames of one "
                   "vehicle), and object:1206, the KITTI object benchmark, has none: its frames are single annotated "
                   "scans; run harness completeness or harness shape on it")
    assert not reg.exists()


def test_a_list_with_object_frames_is_refused_before_any_registration_runs(tiny_object, tiny_tracking, tmp_path,
                                                                            capsys):
    """--seq tracking_0003,object:7-8: the object frames are refused before the tracking sequence runs."""
    from harness.cli import main

    assert tiny_object == tiny_tracking  # both fixtures write the same KITTI root of tmp_path
    out = tmp_path / "o"
    rc = main(["registration", "--seq", "tracking_0003,object:7-8", "--kitti-root", str(tiny_tracking),
               "--model", "template", "--quiet", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "registration needs tracks" in err[0]
    assert not (out / "tracking_0003").exists()
