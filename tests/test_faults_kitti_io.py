"""Faults that used to corrupt or block kitti_io (issue 16): a full disk during extract, crop files
changed after a run, cut-off or self-contradicting point files, NaN points, a raw drive without
tracklets, a scan missing inside the range, loose --frames parsing, and two extracts on one folder.

Faults are injected by monkeypatching (a write that fails at its k-th call), files are hand-made here.
"""
from __future__ import annotations

import argparse
import builtins
import errno
import json
import os
import shutil
import struct
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import kitti_io.atomic
import kitti_io.extract
from kitti_io.cli import build_parser, main
from kitti_io.errors import DataError
from kitti_io.extract import extract, parse_frames
from kitti_io.pointio import read_points, write_points
from kitti_io.runlock import run_lock
from kitti_io.sequences import open_sequence
from kitti_io.tracking import TrackingSequence


def _err_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "Traceback" not in err[0], err
    return err[0]


def _tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# ------------------------------------------------------------------ writes that fail (disk full)


class _Plan:
    """Counts the write() calls of files opened for writing; the k-th writes half its data and raises."""

    def __init__(self, k: int | None, err: int = errno.ENOSPC):
        self.k, self.err, self.calls, self.hit = k, err, 0, None

    def open(self, file, mode="r", *args, **kwargs):
        f = builtins.open(file, mode, *args, **kwargs)
        return _File(f, self, Path(file)) if ("w" in mode or "a" in mode) else f


class _File:
    def __init__(self, f, plan: _Plan, path: Path):
        self._f, self._plan, self._path = f, plan, path

    def write(self, data):
        plan = self._plan
        plan.calls += 1
        if plan.calls == plan.k:
            self._f.write(data[: len(data) // 2])
            self._f.flush()
            # atomic_open writes '.<name>.<pid>.tmp'; the error must name <name>.
            name = self._path.name
            plan.hit = self._path.with_name(name[1:].rsplit(".", 2)[0]) if name.endswith(".tmp") else self._path
            raise OSError(plan.err, os.strerror(plan.err))
        return self._f.write(data)

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._f.close()


def _install(monkeypatch, plan: _Plan) -> None:
    # Both modules write through the builtin open: a module global of that name shadows it there only.
    monkeypatch.setattr(kitti_io.atomic, "open", plan.open, raising=False)
    monkeypatch.setattr(kitti_io.extract, "open", plan.open, raising=False)


def _args(root: Path, out: Path) -> list[str]:
    return ["extract", "--seq", "tracking_0003", "--kitti-root", str(root), "--out", str(out)]


def test_extract_write_failure_at_every_write_then_resume_is_byte_identical(tiny_tracking, tmp_path, monkeypatch,
                                                                              capsys):
    clean = tmp_path / "clean"
    counter = _Plan(None)
    _install(monkeypatch, counter)
    assert main(_args(tiny_tracking, clean)) == 0
    want = _tree(clean)
    assert sorted(want) == [".progress.jsonl", "crops.csv", "crops/000000_7.pcd", "crops/000001_7.pcd",
                            "extract.json", "pairs.csv"]
    settings_only = {k: v for k, v in json.loads(want["extract.json"]).items() if k != "nonfinite_points"}
    log_lines = want[".progress.jsonl"].decode().splitlines()
    assert counter.calls >= 8  # manifest, 2 crops, 3 log lines, 2 csv, final manifest
    capsys.readouterr()
    for k in range(1, counter.calls + 1):
        for err, text in ((errno.ENOSPC, "No space left on device"), (errno.EACCES, "Permission denied")):
            if err == errno.EACCES and k % 3:
                continue  # EACCES at a third of the positions is enough
            out = tmp_path / f"k{k}_{err}"
            plan = _Plan(k, err)
            _install(monkeypatch, plan)
            assert main(_args(tiny_tracking, out)) == 2, k
            assert _err_line(capsys) == f"error: {plan.hit}: cannot write: {text}", k
            assert plan.hit.parent in (out, out / "crops")
            # Nothing under a target name is cut off: each file is the clean one (or, the manifest, the
            # settings written first; the log, its complete lines and at most one cut-off last line).
            got = _tree(out)
            assert not [p for p in got if p.endswith(".tmp")], got.keys()
            for name, data in got.items():
                if name == ".progress.jsonl":
                    lines = data.decode().split("\n")
                    assert lines[:-1] == log_lines[: len(lines) - 1], k
                    assert (log_lines + [""])[len(lines) - 1].startswith(lines[-1]), k
                elif name == "extract.json":
                    assert data == want[name] or json.loads(data) == settings_only, k
                else:
                    assert data == want[name], (k, name)
            monkeypatch.undo()
            assert main(_args(tiny_tracking, out)) == 0, k
            assert _tree(out) == want, k
            capsys.readouterr()


def test_write_points_failure_keeps_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "a.pcd"
    write_points(target, np.ones((3, 3)))
    before = target.read_bytes()
    plan = _Plan(1)
    _install(monkeypatch, plan)
    with pytest.raises(DataError, match=r"a\.pcd: cannot write: No space left on device"):
        write_points(target, np.zeros((50, 3)))
    assert target.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["a.pcd"]


def test_crop_files_changed_after_a_run_are_redone(tiny_tracking, tmp_path, capsys):
    out, clean = tmp_path / "out", tmp_path / "clean"
    assert main(_args(tiny_tracking, clean)) == 0 and main(_args(tiny_tracking, out)) == 0
    want = _tree(clean)
    a, b = out / "crops" / "000000_7.pcd", out / "crops" / "000001_7.pcd"
    a.write_bytes(a.read_bytes()[:40])                      # cut off
    data = bytearray(b.read_bytes())
    data[-1] ^= 0xFF                                        # same size, other bytes
    b.write_bytes(bytes(data))
    capsys.readouterr()
    assert main(_args(tiny_tracking, out)) == 0
    err = capsys.readouterr().err
    assert "crop files of 2 finished frames are missing or differ from the log; redoing frames 0-1" in err
    assert _tree(out) == want
    # A missing file is redone too, and a clean folder is left alone (no note).
    a.unlink()
    assert main(_args(tiny_tracking, out)) == 0
    assert "redoing frames 0\n" in capsys.readouterr().err and _tree(out) == want
    assert main(_args(tiny_tracking, out)) == 0
    assert "note" not in capsys.readouterr().err and _tree(out) == want


def test_second_extract_on_a_held_folder_is_refused(tiny_tracking, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    with run_lock(out, "kitti-io extract"):
        assert main(_args(tiny_tracking, out)) == 2
        err = _err_line(capsys)
        assert err.startswith(f"error: {out}: another kitti-io extract (pid {os.getpid()} on ")
        assert "is writing this folder; wait for it to finish or choose another --out" in err
        assert sorted(p.name for p in out.iterdir()) == [".lock"]  # nothing written
    assert main(_args(tiny_tracking, out)) == 0
    assert not (out / ".lock").exists()
    assert pd.read_csv(out / "crops.csv")["num_points"].tolist() == [5, 3, 0]


# ------------------------------------------------------------------ point files as input


PCD_HEAD = ("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {w}\nHEIGHT 1\n"
            "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {mode}\n")


def _pcd(tmp_path, name, body: bytes, n=5, w=None, mode="binary", head=None) -> Path:
    p = tmp_path / name
    p.write_bytes((PCD_HEAD if head is None else head).format(n=n, w=n if w is None else w, mode=mode).encode() + body)
    return p


@pytest.mark.parametrize("case, needle", [
    ("binary_short", "header says 5 points of 12 bytes (60 bytes) but 12 bytes follow it (cut off?)"),
    ("binary_long", "header says 1 points of 12 bytes (12 bytes) but 24 bytes follow it"),
    ("ascii_short", "header says 5 points but 1 data lines follow it (cut off?)"),
    ("ascii_columns", "point 1 has 2 values, the header says 3"),
    ("ascii_long", "header says 1 points but 2 data lines follow it"),
    ("ascii_word", "a point value is not a number"),
    ("width", "POINTS 5 is not WIDTH x HEIGHT = 4 x 1"),
    ("size_count", "FIELDS (3), SIZE (2), TYPE (3) and COUNT (3) disagree"),
    ("type", "field x: TYPE F SIZE 2 COUNT 1 is not a valid PCD type"),
    ("no_z", "no z field (fields: x y i)"),
    ("mode", "DATA 'lzma' is not ascii, binary or binary_compressed"),
    ("empty", "PCD header has no 'DATA' line"),
    ("compressed_cut", "compressed data gives 0"),
])
def test_bad_pcd_is_refused(tmp_path, case, needle):
    one = np.array([1, 2, 3], np.float32).tobytes()
    p = {
        "binary_short": lambda: _pcd(tmp_path, "a.pcd", one),
        "binary_long": lambda: _pcd(tmp_path, "a.pcd", one * 2, n=1),
        "ascii_short": lambda: _pcd(tmp_path, "a.pcd", b"1 2 3\n", mode="ascii"),
        "ascii_columns": lambda: _pcd(tmp_path, "a.pcd", b"1 2 3\n4 5\n", n=2, mode="ascii"),
        "ascii_long": lambda: _pcd(tmp_path, "a.pcd", b"1 2 3\n4 5 6\n", n=1, mode="ascii"),
        "ascii_word": lambda: _pcd(tmp_path, "a.pcd", b"1 2 x\n", n=1, mode="ascii"),
        "width": lambda: _pcd(tmp_path, "a.pcd", one * 5, w=4),
        "size_count": lambda: _pcd(tmp_path, "a.pcd", one, n=1, head=PCD_HEAD.replace("SIZE 4 4 4", "SIZE 4 4")),
        "type": lambda: _pcd(tmp_path, "a.pcd", one, n=1, head=PCD_HEAD.replace("SIZE 4 4 4", "SIZE 2 4 4")),
        "no_z": lambda: _pcd(tmp_path, "a.pcd", one, n=1, head=PCD_HEAD.replace("x y z", "x y i")),
        "mode": lambda: _pcd(tmp_path, "a.pcd", one, n=1, mode="lzma"),
        "empty": lambda: _pcd(tmp_path, "a.pcd", b"", head=""),
        "compressed_cut": lambda: _compressed(tmp_path, cut=True),
    }[case]()
    with pytest.raises(DataError) as e:
        read_points(p)
    assert e.value.path == str(p) and needle in e.value.reason


def _compressed(tmp_path, cut: bool) -> Path:
    import open3d as o3d

    pts = np.arange(60, dtype=np.float64).reshape(20, 3) / 7
    p = tmp_path / "c.pcd"
    o3d.io.write_point_cloud(str(p), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)), compressed=True)
    assert b"DATA binary_compressed" in p.read_bytes()
    if cut:
        p.write_bytes(p.read_bytes()[:-30])
    return p


def test_good_pcd_ply_npy_read_exactly(tmp_path):
    # Binary PCD with an extra field of another type and a float64 y, values set by hand.
    head = ("FIELDS x y z intensity\nSIZE 4 8 4 2\nTYPE F F F U\nCOUNT 1 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\n"
            "DATA binary\n").encode()
    body = struct.pack("<fdfH", 1.5, -2.25, 3.0, 7) + struct.pack("<fdfH", 4.0, 5.0, -6.5, 9)
    (tmp_path / "b.pcd").write_bytes(b"# comment\n" + head + body)
    np.testing.assert_array_equal(read_points(tmp_path / "b.pcd"), [[1.5, -2.25, 3.0], [4.0, 5.0, -6.5]])
    # ASCII PCD with a COUNT 2 field before x: columns are counted by COUNT.
    asc = ("FIELDS n x y z\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 2 1 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n"
           "9 9 1 2 nan\n")
    (tmp_path / "a.pcd").write_text(asc)
    got = read_points(tmp_path / "a.pcd")
    assert got[0, :2].tolist() == [1, 2] and np.isnan(got[0, 2])
    np.testing.assert_allclose(read_points(_compressed(tmp_path, cut=False)),
                               np.arange(60).reshape(20, 3) / 7, atol=1e-6)
    # Big-endian PLY with a face element after the vertices.
    ply = (b"ply\nformat binary_big_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
           b"property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n")
    verts = struct.pack(">9f", 0, 1, 2, 3, 4, 5, 6, 7, 8)
    face = struct.pack(">B3i", 3, 0, 1, 2)
    (tmp_path / "m.ply").write_bytes(ply + verts + face)
    np.testing.assert_array_equal(read_points(tmp_path / "m.ply"), np.arange(9).reshape(3, 3))
    # What write_points writes reads back; the PCD is byte for byte what Open3D writes.
    import open3d as o3d

    pts = np.random.default_rng(0).normal(size=(30, 3))
    for suffix in (".pcd", ".ply", ".npy"):
        write_points(tmp_path / f"w{suffix}", pts)
        np.testing.assert_allclose(read_points(tmp_path / f"w{suffix}"), pts, atol=1e-6 if suffix != ".ply" else 0)
    o3d.io.write_point_cloud(str(tmp_path / "o.pcd"), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)),
                             write_ascii=False, compressed=False)
    assert (tmp_path / "o.pcd").read_bytes() == (tmp_path / "w.pcd").read_bytes()


@pytest.mark.parametrize("case, needle", [
    ("binary_short", "header says 5 vertices (60 bytes of data up to their end) but 12 bytes follow it (cut off?)"),
    ("binary_long", "header says 1 vertices (12 bytes of data up to their end) but 13 bytes follow it"),
    ("ascii_short", "header says 3 vertices but 2 data lines follow it (cut off?)"),
    ("format", "format 'binary' is not ascii"),
    ("no_vertex", "no vertex element"),
    ("type", "property 'quad x' has an unknown type"),
    ("no_magic", "not a PLY file"),
])
def test_bad_ply_is_refused(tmp_path, case, needle):
    def ply(n, fmt="binary_little_endian", prop="float"):
        return (f"ply\nformat {fmt} 1.0\nelement vertex {n}\nproperty {prop} x\nproperty float y\n"
                "property float z\nend_header\n").encode()

    one = struct.pack("<3f", 1, 2, 3)
    data = {"binary_short": ply(5) + one, "binary_long": ply(1) + one + b"\0",
            "ascii_short": ply(3, "ascii") + b"1 2 3\n4 5 6\n", "format": ply(1, "binary") + one,
            "no_vertex": ply(1).replace(b"element vertex", b"element point") + one,
            "type": ply(1, prop="quad") + one, "no_magic": b"plx\n" + one}[case]
    (tmp_path / "a.ply").write_bytes(data)
    with pytest.raises(DataError) as e:
        read_points(tmp_path / "a.ply")
    assert e.value.path == str(tmp_path / "a.ply") and needle in e.value.reason


def test_bad_npy_and_bin_are_refused(tmp_path):
    def save(name, arr):
        np.save(tmp_path / name, arr)
        return tmp_path / name

    full = save("full.npy", np.zeros((5, 3))).read_bytes()
    (tmp_path / "cut.npy").write_bytes(full[:-20])
    cases = {
        tmp_path / "cut.npy": "header says shape (5, 3) of float64 (120 bytes) but 100 bytes follow it (cut off?)",
        save("complex.npy", np.zeros((4, 3), complex)): "expected real numbers, got dtype complex128",
        save("text.npy", np.array([["1", "2", "3"]])): "expected real numbers, got dtype <U1",
        save("flat.npy", np.zeros(6)): "expected an (N, 3) array, got shape (6,)",
        save("two.npy", np.zeros((4, 2))): "expected an (N, 3) array, got shape (4, 2)",
        save("rec.npy", np.zeros(3, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])): "expected real numbers",
        save("obj.npy", np.array([[1, None, 3]], dtype=object)): "expected real numbers, got dtype object",
    }
    (tmp_path / "junk.npy").write_bytes(b"not numpy at all")
    cases[tmp_path / "junk.npy"] = "not a .npy array"
    (tmp_path / "bad.bin").write_bytes(b"\0" * 18)
    cases[tmp_path / "bad.bin"] = "size 18 bytes is not a multiple of 16"
    for path, needle in cases.items():
        with pytest.raises(DataError) as e:
            read_points(path)
        assert e.value.path == str(path) and needle in e.value.reason, (path, e.value.reason)
    np.testing.assert_array_equal(read_points(save("ok.npy", np.arange(8, dtype=np.int16).reshape(2, 4))),
                                  [[0, 1, 2], [4, 5, 6]])


# ------------------------------------------------------------------ NaN / inf points in a scan


def _add_bad_points(root: Path, frame: int, rows: list[list[float]]) -> None:
    p = root / f"tracking/training/velodyne/0003/{frame:06d}.bin"
    pts = np.fromfile(p, "<f4").reshape(-1, 4)
    np.vstack([pts, np.array(rows, "<f4")]).astype("<f4").tofile(p)


def test_nonfinite_points_are_counted_and_said(tiny_tracking, tmp_path, capsys):
    nan, inf = float("nan"), float("inf")
    # Inside the car's box but for one coordinate; a NaN reflectance alone keeps the point.
    _add_bad_points(tiny_tracking, 0, [[nan, 2, -1, 0.5], [10, inf, -1, 0.5], [10, 2, -inf, 0.5], [nan] * 4])
    _add_bad_points(tiny_tracking, 1, [[10, 2, nan, 0.5], [10, 2, -1, nan]])
    drive = open_sequence("tracking_0003", tiny_tracking)
    assert len(drive.points(0)) == 10 and len(drive.points(1)) == 9  # 10 and 8 good points on disk
    assert drive.nonfinite_points == {0: 4, 1: 1}
    out = tmp_path / "out"
    assert main(_args(tiny_tracking, out)) == 0
    vdir = tiny_tracking / "tracking/training/velodyne/0003"
    note = f"note: {vdir}: 5 points with NaN/inf coordinates dropped from 2 scans (frames 0-1)"
    assert capsys.readouterr().err.strip().splitlines() == [note]
    assert json.loads((out / "extract.json").read_text())["nonfinite_points"] == {"0": 4, "1": 1}
    # The crops are those of the fixture (5, 3 and 0 points) plus frame 1's NaN-reflectance point.
    assert pd.read_csv(out / "crops.csv")["num_points"].tolist() == [5, 4, 0]
    assert np.isfinite(read_points(out / "crops" / "000000_7.pcd")).all()
    # A resumed run (nothing left to do) still says it, from the log.
    assert main(_args(tiny_tracking, out)) == 0
    assert capsys.readouterr().err.strip().splitlines() == [note]
    assert main(["info", "--seq", "tracking_0003", "--kitti-root", str(tiny_tracking), "--json"]) == 0
    cap = capsys.readouterr()
    assert json.loads(cap.out)["nonfinite_points"] == {"0": 4, "1": 1} and cap.err.strip() == note
    # One scan: the note names its file.
    assert main(["info", "--seq", "tracking_0003", "--kitti-root", str(tiny_tracking), "--frames", "1-"]) == 0
    assert capsys.readouterr().err.strip() == f"note: {vdir / '000001.bin'}: 1 points with NaN/inf coordinates dropped"


# ------------------------------------------------------------------ a raw drive without tracklets


def _tiny_raw(tmp_path: Path) -> Path:
    date = "2011_09_26"
    ddir = tmp_path / "raw" / date / f"{date}_drive_0001_sync"
    (ddir / "velodyne_points" / "data").mkdir(parents=True)
    for f in ("calib_cam_to_cam.txt", "calib_imu_to_velo.txt", "calib_velo_to_cam.txt"):
        (ddir.parent / f).write_text("")  # the reader only checks they exist until pykitti is asked
    pts = np.array([[10, 2, -1, 0.5], [30, 0, 0, 0.5]], "<f4")
    pts.tofile(ddir / "velodyne_points" / "data" / "0000000000.bin")
    (ddir / "velodyne_points" / "timestamps.txt").write_text("2011-09-26 13:02:25.951199337\n")
    return ddir


def test_raw_drive_without_tracklets_is_an_error(tmp_path, capsys):
    from kitti_io.tracklets import Tracklet, TrackletPose, write_tracklets

    ddir = _tiny_raw(tmp_path)
    args = ["extract", "--seq", "city_00", "--kitti-root", str(tmp_path), "--out", str(tmp_path / "o")]
    assert main(args) == 2
    assert _err_line(capsys).startswith(f"error: {ddir / 'tracklet_labels.xml'}: tracklet labels not found")
    assert not (tmp_path / "o").exists()
    pose = TrackletPose(10, 2, -1.6, 0, 0, 0, 2, 0, 0, 0, 0, 0, 0, 0, 0)
    write_tracklets(ddir / "tracklet_labels.xml", [Tracklet("Car", 1.5, 2, 4, 0, (pose,))])
    assert main(args) == 0
    assert pd.read_csv(tmp_path / "o" / "crops.csv")["num_points"].tolist() == [1]


# ------------------------------------------------------------------ a scan missing inside the range


def test_missing_scan_inside_the_default_range(tiny_tracking, tmp_path, capsys):
    vdir = tiny_tracking / "tracking/training/velodyne/0003"
    (vdir / "000001.bin").unlink()
    drive = TrackingSequence(tiny_tracking / "tracking", 3)
    with pytest.raises(DataError) as e:
        parse_frames(None, drive)
    assert e.value.path == str(vdir / "000001.bin")
    assert e.value.reason == ("frame 1 has no scan but lies inside the default range 0-2 (first to last scan); "
                              "scans present: 0, 2; pass --frames A-B to stay clear of it")
    assert main(_args(tiny_tracking, tmp_path / "o")) == 2
    assert "000001.bin: frame 1 has no scan" in _err_line(capsys)
    assert main(_args(tiny_tracking, tmp_path / "o")[:-2] + ["--frames", "0-1", "--out", str(tmp_path / "o")]) == 2
    assert "000001.bin: frame 1 requested but its scan is missing" in _err_line(capsys)
    with pytest.raises(DataError, match="frame 1 requested"):
        extract(drive, tmp_path / "lib", frames=[0, 1, 2])
    # The harness gets its frames from the same parser.
    from harness.inputs.crops import load_crops

    with pytest.raises(DataError, match="frame 1 has no scan"):
        load_crops(drive, progress=False)
    assert main(_args(tiny_tracking, tmp_path / "o")[:-2] + ["--frames", "2", "--out", str(tmp_path / "o")]) == 0
    assert pd.read_csv(tmp_path / "o" / "crops.csv")["frame"].tolist() == [2]


def test_missing_scans_in_a_copy_of_the_real_sample(kitti_sample, tmp_path):
    src = kitti_sample / "tracking" / "training"
    dst = tmp_path / "kitti" / "tracking" / "training"
    for sub in ("label_02", "calib"):
        (dst / sub).mkdir(parents=True)
        shutil.copy(src / sub / "0000.txt", dst / sub / "0000.txt")
    (dst / "velodyne" / "0000").mkdir(parents=True)
    for f in (109, 117, 118):
        shutil.copy(src / "velodyne" / "0000" / f"{f:06d}.bin", dst / "velodyne" / "0000" / f"{f:06d}.bin")
    drive = open_sequence("tracking_0000", tmp_path / "kitti")
    with pytest.raises(DataError) as e:
        parse_frames(None, drive)
    # Labels run from frame 0 but only the scans bound the default range.
    assert e.value.path.endswith("velodyne/0000/000110.bin")
    assert e.value.reason.startswith("frames 110, 111, 112, 113, 114, ... (7 in all) have no scans but lie inside "
                                     "the default range 109-118 (first to last scan); scans present: 109, 117-118")
    assert parse_frames("117-", drive) == [117, 118]


# ------------------------------------------------------------------ --frames, --scans, help


@pytest.mark.parametrize("text, want", [("0-2", [0, 1, 2]), ("1-", [1, 2]), ("-1", [0, 1]), ("2", [2]),
                                        (" 1-2 ", [1, 2]), ("0-0", [0]), (None, [0, 1, 2])])
def test_frames_ranges(tiny_tracking, text, want):
    assert parse_frames(text, TrackingSequence(tiny_tracking / "tracking", 3)) == want


@pytest.mark.parametrize("text", ["120-x", "1-2-3", "-", "", "a", "+1", "1.5", "-1-2", "1,2", "1 - 2"])
def test_frames_malformed(tiny_tracking, text):
    with pytest.raises(DataError) as e:
        parse_frames(text, TrackingSequence(tiny_tracking / "tracking", 3))
    assert e.value.path is None
    assert e.value.reason == (f"--frames '{text}': expected A-B, A- (to the last scan), -B (from the first) or A, "
                              "with frame indices >= 0")


def test_frames_empty_or_outside(tiny_tracking, tmp_path, capsys):
    drive = TrackingSequence(tiny_tracking / "tracking", 3)
    assert parse_frames("-0", drive) == [0]
    for text, lo, hi in (("2-1", 2, 1), ("5-", 5, 2)):
        with pytest.raises(DataError) as e:
            parse_frames(text, drive)
        assert (e.value.path, e.value.reason) == (None, f"--frames '{text}': empty range {lo}-{hi} (scans: 0-2)")
    with pytest.raises(DataError, match="frames 3, 4 requested but their scans are missing"):
        parse_frames("1-4", drive)
    # extract --frames 1- covers frames 1 and 2 (it used to be read as frame 1 alone).
    assert main(_args(tiny_tracking, tmp_path / "o")[:-2] + ["--frames", "1-", "--out", str(tmp_path / "o")]) == 0
    assert pd.read_csv(tmp_path / "o" / "crops.csv")["frame"].tolist() == [1, 2]
    assert json.loads((tmp_path / "o" / "extract.json").read_text())["frames"] == [1, 2]
    assert main(["info", "--seq", "tracking_0003", "--kitti-root", str(tiny_tracking), "--frames", "2-3"]) == 2
    assert "000003.bin: frame 3 requested but its scan is missing" in _err_line(capsys)


def test_simulate_takes_scans_not_frames(tmp_path, capsys):
    assert main(["simulate", "--seq", "sim_00", "--out", str(tmp_path), "--frames", "100"]) == 2
    assert _err_line(capsys) == ("error: simulate --frames '100': --frames is a frame range in kitti-io; give the "
                                 "number of scans with --scans 100")
    assert main(["simulate", "--seq", "sim_00", "--out", str(tmp_path), "--scans", "0"]) == 2
    assert _err_line(capsys) == "error: --scans must be at least 1, got 0"
    assert main(["simulate", "--seq", "sim_00", "--out", str(tmp_path), "--scans", "1-2"]) == 2
    assert _err_line(capsys) == "error: --scans must be an integer, got '1-2'"
    assert list(tmp_path.iterdir()) == []


def test_simulate_into_the_cache_takes_only_the_settings_every_command_uses(tmp_path, capsys, monkeypatch):
    """Without --out a drive goes to the simulation cache, where `harness --seq sim_NN` expects the default
    100 scans and seed NN; another version there would make it refuse the drive, so it is refused here."""
    cache = tmp_path / "cache"
    monkeypatch.setenv("VPC_SIM_CACHE", str(cache))
    assert main(["simulate", "--seq", "sim_03", "--scans", "2"]) == 2
    assert _err_line(capsys) == ("error: the simulation cache holds sim_03 with 100 scans and seed 3, as every "
                                 "command makes it; give --out ROOT for other --scans, --seed or --no-skew")
    assert main(["simulate", "--seq", "sim_03", "--seed", "4"]) == 2
    assert "give --out ROOT" in _err_line(capsys)
    assert main(["simulate", "--seq", "sim_03", "--no-skew"]) == 2
    assert "--no-skew" in _err_line(capsys)
    assert not cache.exists()


def _help(command: str) -> dict[str, str]:
    sub = next(a for a in build_parser()._actions if a.dest == "command").choices[command]
    return {a.dest: a.help for a in sub._actions}


def test_help_says_what_the_options_do():
    from kitti_io.sequences import parse_sequence

    info, ext = _help("info"), _help("extract")
    assert "Car" not in info["classes"] and "every class in the drive" in info["classes"]
    assert "(default: Car)" in ext["classes"]
    for h in (info, ext):
        for form in ("tracking_NNNN", "city_NN", "sim_NN", "2011_09_26_drive_0005", "_sync"):
            assert form in h["seq"]
        assert "A-B" in h["frames"] and "A-" in h["frames"] and "-B" in h["frames"]
    # Each form the help names is one parse_sequence accepts.
    kinds = [parse_sequence(n).kind for n in ("tracking_0020", "city_27", "sim_99", "2011_09_26_drive_0005_sync")]
    assert kinds == ["tracking", "raw", "sim", "raw"]
    sim = _help("simulate")
    assert sim["scans"] == "number of 10 Hz scans (default 100)" and sim["frames"] == argparse.SUPPRESS


def test_labels_only_drive_info_works_extract_refuses(kitti_sample, tmp_path, capsys):
    # city_00 of the sample has tracklets and no scans: info shows its tracks, extract has nothing to cut.
    assert main(["info", "--seq", "city_00", "--kitti-root", str(kitti_sample), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["frames_with_scans"] == 0 and res["tracks_by_class"] == {"Car": 12, "Cyclist": 2, "Tram": 1}
    assert main(["extract", "--seq", "city_00", "--kitti-root", str(kitti_sample), "--out", str(tmp_path / "o")]) == 2
    assert _err_line(capsys).endswith("velodyne_points/data: no velodyne scans found for this drive")
    assert not (tmp_path / "o").exists()
