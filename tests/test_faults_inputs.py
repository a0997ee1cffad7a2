"""Inputs that were accepted silently or misleadingly (issue 33, "Nothing silent, nothing misleading"): a
track labelled twice in one frame or with two classes, NaN points in a ``pcn:DIR`` set, empty results
that exited 0, scattered object-benchmark ids, and option values (non-finite floats, empty class names,
an empty ``HOME``).

The drives are the conftest ``tiny_tracking`` sequence (Car track 7 in frames 0-2, a Van, track 8, in
frame 0), edited here to inject each fault, the hand-made PCN folder of ``test_pcn_set.py`` and a
hand-made object root of scattered ids. Every harness run uses the template (no network).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

from harness.cli import build_parser as harness_parser
from harness.cli import main as harness_main
from harness.inputs.crops import load_crops, require_pairs
from kitti_io.cli import main as kitti_main
from kitti_io.crops import parse_classes
from kitti_io.errors import DataError, FiniteFloat
from kitti_io.sequences import open_sequence, sim_cache_root

from .test_object_frames import CAR, INSIDE, OUTSIDE, _write_object_calib, _write_scan
from .test_pcn_set import BOXES, PTS, write_bbox, write_pcd

SEQ = "tracking_0003"


def _one_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "Traceback" not in err[0], err
    return err[0]


def _labels(root: Path) -> Path:
    return root / "tracking" / "training" / "label_02" / "0003.txt"


def _reg(root: Path, out: Path, *extra: str, seq: str = SEQ) -> list[str]:
    return ["registration", "--seq", seq, "--kitti-root", str(root), "--model", "template", "--out", str(out),
            "--quiet", "--no-figures", *extra]


# ------------------------------------------------------------------------------ 1, 2: label faults


def test_a_track_labelled_twice_in_one_frame_is_refused(tiny_tracking, tmp_path, capsys):
    labels = _labels(tiny_tracking)
    lines = labels.read_text().splitlines()
    # A second DontCare line in a frame is no track (id -1): still read.
    labels.write_text("\n".join(lines + [lines[-1]]) + "\n")
    assert open_sequence(SEQ, tiny_tracking).object_types() == {"Car": 1, "Van": 1}
    # Track 7 twice in frame 1 (line 2 and, a box 1 m over, line 7): crops.csv had two rows, one PCD.
    twin = lines[1].replace("-2.0 1.6 10.0", "-3.0 1.6 10.0")
    labels.write_text("\n".join(lines + [lines[-1], twin]) + "\n")
    want = f"error: {labels}: frame 1: track 7 is labelled twice (lines 2 and 7); a track has one box a frame"
    out = tmp_path / "x"
    assert kitti_main(["extract", "--seq", SEQ, "--kitti-root", str(tiny_tracking), "--out", str(out)]) == 2
    assert _one_error(capsys) == want and not out.exists()
    assert harness_main(_reg(tiny_tracking, tmp_path / "r")) == 2
    assert _one_error(capsys) == want and not (tmp_path / "r").exists()


def test_a_track_that_changes_class_is_refused(tiny_tracking, tmp_path, capsys):
    labels = _labels(tiny_tracking)
    labels.write_text(labels.read_text().replace("2 7 Car ", "2 7 Van "))
    want = (f"error: {labels}: track 7 changes class (Car in frames 0-1, Van in frame 2); a track is one object "
            "of one class")
    # `info` counted it in both classes (Car 1, Van 2) and a Car crop was paired with a Van crop.
    assert kitti_main(["info", "--seq", SEQ, "--kitti-root", str(tiny_tracking)]) == 2
    assert _one_error(capsys) == want
    assert harness_main(_reg(tiny_tracking, tmp_path / "r", "--classes", "Car,Van")) == 2
    assert _one_error(capsys) == want


def _pcn(tmp_path: Path, extra: dict[str, list] | None = None) -> Path:
    """The hand-made PCN folder of test_pcn_set.py (frame 3: car 0 in tracklet 4 and a van; frame 5: car 0),
    with rows added to some crops."""
    d = tmp_path / "pcn"
    for i, pts in PTS.items():
        write_pcd(d / "cars" / f"{i}.pcd", list(pts) + (extra or {}).get(i, []))
        write_bbox(d / "bboxes" / f"{i}.txt", BOXES[i])
    (d / "tracklets").mkdir()
    (d / "tracklets" / "tracklet_4.txt").write_text("frame_3_car_0\nframe_5_car_0\n")
    return d


def test_a_pcn_tracklet_of_two_classes_is_refused(tmp_path, capsys):
    d = _pcn(tmp_path)
    tracklet = d / "tracklets" / "tracklet_4.txt"
    tracklet.write_text("frame_3_van_1\nframe_5_car_0\n")
    assert kitti_main(["info", "--seq", f"pcn:{d}"]) == 2
    assert _one_error(capsys) == (f"error: {tracklet}: track 4 changes class (Van in frame 3, Car in frame 5); a track "
                                  "is one object of one class")


# ------------------------------------------------------------------------------ 3: NaN points of a pcn set


def test_nonfinite_points_of_a_pcn_set_are_counted_and_said(tmp_path, capsys):
    nan, inf = float("nan"), float("inf")
    # Frame 3: two NaN rows in the car and the same NaN row (and an inf) in the van: the union of the
    # crops merged the equal NaN rows, so 3 of the 4 were counted. Frame 5: one NaN in its only crop.
    d = _pcn(tmp_path, {"frame_3_car_0": [[nan, 1, 1], [nan, 1, 1]], "frame_3_van_1": [[nan, 1, 1], [inf, 0, 0]],
                        "frame_5_car_0": [[1, nan, 1]]})
    drive = open_sequence(f"pcn:{d}")
    assert len(drive.points(3)) == 6 and len(drive.points(5)) == 2  # the good points of test_pcn_set
    assert drive.nonfinite_points == {3: 4, 5: 1}
    seq = f"pcn:{d}"
    assert kitti_main(["info", "--seq", seq]) == 0
    note = f"note: {d / 'cars'}: 5 points with NaN/inf coordinates dropped from 2 scans (frames 3, 5)"
    assert capsys.readouterr().err.strip() == note
    assert kitti_main(["info", "--seq", seq, "--frames", "5"]) == 0  # one PCD: the note names it
    assert capsys.readouterr().err.strip() == (f"note: {d / 'cars' / 'frame_5_car_0.pcd'}: 1 points with NaN/inf "
                                               "coordinates dropped")
    # The harness said nothing (283 -> 233 points, no word): it says the same note as kitti-io.
    assert harness_main(["export", "--seq", seq, "--out", str(tmp_path / "e"), "--quiet"]) == 0
    assert note in capsys.readouterr().err.splitlines()


def test_nonfinite_scan_points_are_said_by_the_harness_too(tiny_tracking, tmp_path, capsys):
    scan = tiny_tracking / "tracking/training/velodyne/0003/000001.bin"
    pts = np.fromfile(scan, dtype=np.float32).reshape(-1, 4)
    np.vstack([pts, [[np.nan, 2, -1, 0.5], [10, np.inf, -1, 0.5]]]).astype(np.float32).tofile(scan)
    assert harness_main(["export", "--seq", SEQ, "--kitti-root", str(tiny_tracking), "--out", str(tmp_path / "e"),
                         "--quiet"]) == 0
    assert f"note: {scan}: 2 points with NaN/inf coordinates dropped" in capsys.readouterr().err.splitlines()


# ------------------------------------------------------------------------------ 4: empty results


def test_a_class_absent_from_the_frame_range_is_an_error(tiny_tracking, tmp_path, capsys):
    out = tmp_path / "r"
    assert harness_main(_reg(tiny_tracking, out, "--classes", "Van", "--frames", "1-2")) == 2
    assert _one_error(capsys) == (f"error: {tiny_tracking / 'tracking' / 'training'}: no object of class Van in frames "
                                  "1-2 (2 frames) of tracking_0003, which hold Car (1 track); the whole drive: Car "
                                  "(1 track), Van (1 track)")
    assert not out.exists()
    # The Van's own frame still registers (its one crop has no pair there, which require_pairs says).
    drive = open_sequence(SEQ, tiny_tracking)
    assert sorted(load_crops(drive, [0], ("Van",), progress=False).crops) == [(0, 8)]


def _require_pairs_error(drive, frames, interval: int) -> str:
    cs = load_crops(drive, frames, ("Car", "Van"), interval, progress=False)
    assert len(cs.pairs) == 0
    with pytest.raises(DataError) as e:
        require_pairs(cs, interval, drive)
    return str(e.value)


def test_require_pairs_names_what_the_range_holds(tiny_tracking):
    drive = open_sequence(SEQ, tiny_tracking)
    where = f"{tiny_tracking / 'tracking' / 'training'}: no pairs to register in"
    assert _require_pairs_error(drive, [1], 1) == (f"{where} frame 1 (1 frame) of tracking_0003, which hold Car "
                                                   "(1 track): a pair needs two frames; pass --frames A-B with B > A")
    assert _require_pairs_error(drive, [0, 1, 2], 1000) == (
        f"{where} frames 0-2 (3 frames) of tracking_0003, which hold Car (1 track), Van (1 track): --interval 1000 is "
        "longer than the range; give at most 2")
    assert _require_pairs_error(drive, [0, 1, 2], 3).endswith("--interval 3 is longer than the range; give at most 2")
    # Track 7 without its frame-2 box: in frames 0 and 1 only, so nothing is 2 frames apart.
    labels = _labels(tiny_tracking)
    labels.write_text("\n".join(ln for ln in labels.read_text().splitlines() if not ln.startswith("2 7 ")) + "\n")
    drive = open_sequence(SEQ, tiny_tracking)
    assert _require_pairs_error(drive, [0, 1, 2], 2) == (
        f"{where} frames 0-2 (3 frames) of tracking_0003, which hold Car (1 track), Van (1 track): no track is in two "
        "frames 2 apart; a smaller --interval may give pairs")  # the range is the whole drive: no --frames hint
    cs = load_crops(drive, [0, 1, 2], ("Car",), 1, progress=False)
    assert len(cs.pairs) == 1 and require_pairs(cs, 1, drive) is None


def test_a_compare_run_without_pairs_is_refused_before_any_variant(tiny_tracking, tmp_path, capsys):
    out = tmp_path / "r"
    assert harness_main(_reg(tiny_tracking, out, "--compare", "--frames", "1")) == 2
    assert _one_error(capsys) == (f"error: {tiny_tracking / 'tracking' / 'training'}: no pairs to register in frame 1 "
                                  "(1 frame) of tracking_0003, which hold Car (1 track): a pair needs two frames; pass "
                                  "--frames A-B with B > A")
    assert not out.exists()


@pytest.mark.parametrize("extra", [("--frames", "1"), ("--interval", "1000")])
def test_registration_without_pairs_exits_2(tiny_tracking, tmp_path, capsys, extra):
    assert harness_main(_reg(tiny_tracking, tmp_path / "r", *extra)) == 2
    assert "no pairs to register in" in _one_error(capsys)


# ------------------------------------------------------------------------------ 5: scattered object ids


@pytest.fixture
def scattered_object(tmp_path) -> Path:
    """A KITTI root with object frames 3, 10 and 11 only (a subset of the benchmark), the Car in each."""
    root = tmp_path / "kitti"
    tr = root / "object" / "training"
    for f in (3, 10, 11):
        _write_object_calib(tr / "calib" / f"{f:06d}.txt")
        (tr / "label_2").mkdir(parents=True, exist_ok=True)
        (tr / "label_2" / f"{f:06d}.txt").write_text(CAR + "\n")
        _write_scan(tr / "velodyne" / f"{f:06d}.bin", INSIDE + OUTSIDE)
    return root


def test_scattered_object_ids_open_and_tracking_gaps_are_still_refused(scattered_object, tiny_tracking, tmp_path,
                                                                       capsys):
    root = str(scattered_object)
    # Before: "frames 4, 5, 6, 7, 8, ... have no scans but lie inside the default range 3-11".
    assert kitti_main(["extract", "--seq", "object", "--kitti-root", root, "--out", str(tmp_path / "x")]) == 0
    assert "3 crops (0 empty) in 3 frames, 0 pairs" in capsys.readouterr().out
    assert kitti_main(["extract", "--seq", "object", "--kitti-root", root, "--frames", "0-10",
                       "--out", str(tmp_path / "y")]) == 0
    assert "2 crops (0 empty) in 2 frames, 0 pairs" in capsys.readouterr().out
    assert open_sequence("object:0-10", scattered_object).frames == [3, 10]
    assert kitti_main(["info", "--seq", "object", "--kitti-root", root, "--frames", "4-9"]) == 2
    assert _one_error(capsys) == (f"error: {scattered_object / 'object/training/velodyne/000004.bin'}: --frames '4-9': "
                                  "no frame of object in 4-9 has a scan; scans present: 3, 10-11")
    # The harness reads every present id too (export needs no pairs).
    assert harness_main(["export", "--seq", "object", "--kitti-root", root, "--out", str(tmp_path / "e"),
                         "--quiet"]) == 0
    assert "3 crops exported" in capsys.readouterr().out
    # A tracking sequence keeps its gap check.
    (tiny_tracking / "tracking/training/velodyne/0003/000001.bin").unlink()
    assert kitti_main(["info", "--seq", SEQ, "--kitti-root", str(tiny_tracking)]) == 2
    assert "frame 1 has no scan but lies inside the default range 0-2" in _one_error(capsys)


# ------------------------------------------------------------------------------ 6: option values


@pytest.mark.parametrize("option, value", [("--noise-xy", "nan"), ("--noise-yaw", "inf"), ("--detect-margin", "-inf"),
                                           ("--detect-offset", "abc"), ("--detect-yaw", "1e999")])
def test_non_finite_float_options_are_one_line_before_any_work(tiny_tracking, tmp_path, capsys, option, value):
    out = tmp_path / "r"
    # --noise-xy nan ended in a traceback inside ICP ("ICP input holds NaN").
    with pytest.raises(SystemExit) as e:
        harness_main(_reg(tiny_tracking, out, "--box-source", "noisy", f"{option}={value}"))
    assert e.value.code == 2 and not out.exists()
    assert _one_error(capsys) == f"error: {option} must be a finite number, got '{value}'"


def test_pose_float_options_and_number_lists_are_finite(tiny_tracking, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        harness_main(["pose", "--seq", SEQ, "--kitti-root", str(tiny_tracking), "--cap", "nan", "--out",
                      str(tmp_path / "p")])
    assert e.value.code == 2 and _one_error(capsys) == "error: --cap must be a finite number, got 'nan'"
    out = tmp_path / "s"
    assert harness_main(["shape", "--seq", SEQ, "--kitti-root", str(tiny_tracking), "--model", "template",
                         "--taus", "0.02,nan", "--out", str(out), "--quiet"]) == 2
    assert _one_error(capsys) == "error: --taus '0.02,nan': every number must be finite (no nan or inf)"
    assert not out.exists()


def _float_options(parser) -> dict[tuple[str, str], argparse.Action]:
    """(subcommand, option) -> action, for every option of every harness subcommand that takes a float."""
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    return {(name, a.option_strings[0]): a for name, p in sub.items() for a in p._actions
            if a.type is float or isinstance(a.default, float) or isinstance(a, FiniteFloat)}


def test_the_shared_float_options_are_finite_floats():
    wired = {"--noise-xy", "--noise-yaw", "--detect-offset", "--detect-yaw", "--detect-margin", "--max-corr", "--cap",
             "--free-space-weight", "--free-space-cell", "--free-space-margin"}
    actions = _float_options(harness_parser())
    assert {o for _, o in actions} >= wired
    assert all(isinstance(a, FiniteFloat) for (_, o), a in actions.items() if o in wired)


def test_every_harness_float_option_is_a_finite_float():
    assert [k for k, a in _float_options(harness_parser()).items() if not isinstance(a, FiniteFloat)] == []


def test_negative_examples_is_refused(tiny_tracking, tmp_path, capsys):
    assert harness_main(_reg(tiny_tracking, tmp_path / "r", "--examples", "-1")) == 2
    assert _one_error(capsys) == "error: --examples must be >= 0, got -1"


@pytest.mark.parametrize("text", ["", "Car,,Van", "Car,", " , "])
def test_an_empty_class_name_is_refused(tiny_tracking, tmp_path, capsys, text):
    want = (f"error: --classes '{text}': an empty class name; give comma-separated names such as Car,Van (KITTI's: "
            "Car, Van, Truck, Pedestrian, Person_sitting, Cyclist, Tram, Misc)")
    with pytest.raises(DataError):
        parse_classes(text)
    # '' was the default Car, 'Car,,Van' Car and Van; `info --classes ''` counted every class.
    for argv in (["info", "--seq", SEQ, "--kitti-root", str(tiny_tracking), "--classes", text],
                 ["extract", "--seq", SEQ, "--kitti-root", str(tiny_tracking), "--classes", text,
                  "--out", str(tmp_path / "x")]):
        assert kitti_main(argv) == 2
        assert _one_error(capsys) == want
    assert harness_main(_reg(tiny_tracking, tmp_path / "r", "--classes", text)) == 2
    assert _one_error(capsys) == want
    assert parse_classes(None) == ("Car",) and parse_classes(" car , VAN") == ("Car", "Van")


def test_an_empty_home_is_refused_unless_a_cache_variable_is_set(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("HOME", "")
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.delenv("VPC_SIM_CACHE", raising=False)
    monkeypatch.chdir(tmp_path)
    want = ("error: HOME is empty, so the simulation cache would go to /.cache; set HOME, XDG_CACHE_HOME or "
            "VPC_SIM_CACHE (the folder of the simulation cache)")
    assert kitti_main(["simulate", "--seq", "sim_00"]) == 2  # made sim_00 in /.cache/vpc-harness/sim
    assert _one_error(capsys) == want
    assert harness_main(["completeness", "--seq", "sim_00", "--model", "template", "--out", str(tmp_path / "c")]) == 2
    assert _one_error(capsys) == want and not (tmp_path / "c").exists()
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert sim_cache_root() == tmp_path / "xdg" / "vpc-harness" / "sim"
    monkeypatch.setenv("VPC_SIM_CACHE", str(tmp_path / "own"))
    assert sim_cache_root() == tmp_path / "own"
