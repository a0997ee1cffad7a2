"""Faults while simulating a drive (issue 16): a run killed or out of disk space continues to the bytes
of an uninterrupted run, truncated frames are redone, folders that are not drives are refused and kept,
bad seeds make no folder, and a second run of the same drive waits for the first."""
import argparse
import errno
import json
import os
import shutil
import socket
import threading
import time

import numpy as np
import pytest

from kitti_io.atomic import file_record
from kitti_io.cli import main
from kitti_io.errors import DataError, run_command
from kitti_io.runlock import LOCK_NAME
from kitti_io.sim import drive as sim
from kitti_io.sim.drive import MANIFEST, PARTIAL, SIM_VERSION, drive_dir, simulate_drive

FRAMES, SEED, DRIVE = 3, 5, 3
SETTINGS = {"version": SIM_VERSION, "seed": SEED, "frames": FRAMES, "date": sim.SIM_DATE, "drive": DRIVE}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """A KITTI root holding the drive simulated in one uninterrupted run."""
    root = tmp_path_factory.mktemp("reference")
    simulate_drive(root, DRIVE, frames=FRAMES, seed=SEED, progress=False)
    return root


def _files(root):
    """Every file under ``root``: relative path -> bytes."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _assert_same_files(root, reference):
    got, want = _files(root), _files(reference)
    assert sorted(got) == sorted(want)
    assert [name for name in want if got[name] != want[name]] == []


def _spy_writer(monkeypatch, fail_at=None, exc=None):
    """Frames the simulation writes, in order; the ``fail_at``-th write (0-based) raises ``exc`` instead."""
    written, real = [], sim._write_frame

    def write(path, points):
        if len(written) == fail_at:
            raise exc
        written.append(int(path.stem))
        return real(path, points)

    monkeypatch.setattr(sim, "_write_frame", write)
    return written


def _one_error_line(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


def _run(fn):
    return run_command(fn, argparse.Namespace(debug=False), "interrupted")


def test_killed_run_resumes_to_the_same_bytes(reference, tmp_path, monkeypatch):
    with monkeypatch.context() as m:
        written = _spy_writer(m, fail_at=2, exc=KeyboardInterrupt())
        with pytest.raises(KeyboardInterrupt):
            simulate_drive(tmp_path, DRIVE, frames=FRAMES, seed=SEED, progress=False)
    assert written == [0, 1]
    out = drive_dir(tmp_path, DRIVE)
    assert not (out / MANIFEST).exists() and not (out / LOCK_NAME).exists()
    part = json.loads((out / PARTIAL).read_text())
    assert {k: part[k] for k in SETTINGS} == SETTINGS and sorted(part["done"]) == ["0", "1"]
    assert part["done"]["1"]["bin"] == file_record(out / "velodyne_points/data/0000000001.bin")

    written = _spy_writer(monkeypatch)
    assert simulate_drive(tmp_path, DRIVE, frames=FRAMES, seed=SEED, progress=False) == out
    assert written == [2]  # the two verified frames were kept
    _assert_same_files(tmp_path, reference)


def test_disk_full_then_truncated_frames_are_redone(reference, tmp_path, monkeypatch, capsys):
    with monkeypatch.context() as m:
        _spy_writer(m, fail_at=2, exc=OSError(errno.ENOSPC, "No space left on device"))
        assert _run(lambda: simulate_drive(tmp_path, DRIVE, frames=FRAMES, seed=SEED, progress=False)) == 2
    out = drive_dir(tmp_path, DRIVE)
    assert _one_error_line(capsys) == (f"error: {out}: cannot write the simulated drive (No space left on device); "
                                       f"the frames written so far are kept and a re-run continues")
    data = out / "velodyne_points" / "data"
    size = (data / "0000000000.bin").stat().st_size
    assert size % 16 == 0 and (data / "0000000001.bin").stat().st_size % 16 == 0
    with open(data / "0000000000.bin", "r+b") as f:
        f.truncate(size - 5)  # not whole points
    with open(data / "0000000001.bin", "r+b") as f:
        f.truncate((data / "0000000001.bin").stat().st_size - 16)  # whole points, but not the recorded size
    (data / ".0000000002.bin.4242.tmp").write_bytes(b"\0" * 7)  # a write cut off by a kill -9

    written = _spy_writer(monkeypatch)
    simulate_drive(tmp_path, DRIVE, frames=FRAMES, seed=SEED, progress=False)
    assert written == [0, 1, 2]
    _assert_same_files(tmp_path, reference)


@pytest.mark.parametrize("bad, words", [
    ({"seed": -1}, "seed must be an integer from 0 to 4294967295, got -1"),
    ({"seed": 2**32}, "seed must be an integer from 0 to 4294967295, got 4294967296"),
    ({"seed": 1.5}, "seed must be an integer from 0 to 4294967295, got 1.5"),
    ({"seed": "3"}, "seed must be an integer from 0 to 4294967295, got '3'"),
    ({"seed": True}, "seed must be an integer from 0 to 4294967295, got True"),
    ({"frames": 0}, "frame count must be an integer of at least 1, got 0"),
    ({"frames": 2.0}, "frame count must be an integer of at least 1, got 2.0"),
    ({"drive": 10000}, "drive number must be an integer from 0 to 9999, got 10000"),
])
def test_bad_arguments_refused_before_any_folder(tmp_path, bad, words):
    args = {"drive": DRIVE, "frames": FRAMES, "seed": SEED, **bad}
    with pytest.raises(DataError) as e:
        simulate_drive(tmp_path / "root", **args)
    assert str(e.value) == words
    assert not (tmp_path / "root").exists()


def test_seed_range_is_numpys(tmp_path):
    """The bound is numpy's legacy seed range, so the last seed accepted suits every numpy generator."""
    np.random.RandomState(sim.SEED_MAX)
    with pytest.raises(ValueError):
        np.random.RandomState(sim.SEED_MAX + 1)
    assert sim._check_args(tmp_path, 0, 1, np.int64(sim.SEED_MAX)) == (0, 1, sim.SEED_MAX)


def test_cli_negative_seed_one_line_no_folder(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["simulate", "--seq", "sim_00", "--out", str(out), "--seed", "-1"]) == 2
    assert _one_error_line(capsys) == "error: seed must be an integer from 0 to 4294967295, got -1"
    assert not out.exists()


def test_stub_of_the_old_code_without_files_is_used(reference, tmp_path):
    """What the old code left when killed before sim.json, or after --seed -1: empty folders beside
    the calibration. Nothing in it can be lost, so the simulation goes ahead."""
    (drive_dir(tmp_path, DRIVE) / "velodyne_points" / "data").mkdir(parents=True)
    shutil.copy(reference / "raw" / sim.SIM_DATE / "calib_cam_to_cam.txt", tmp_path / "raw" / sim.SIM_DATE)
    simulate_drive(tmp_path, DRIVE, frames=FRAMES, seed=SEED, progress=False)
    _assert_same_files(tmp_path, reference)


@pytest.mark.parametrize("replace_stale", [False, True])
def test_folder_with_files_and_no_manifest_is_refused_and_kept(tmp_path, capsys, replace_stale):
    out = drive_dir(tmp_path, DRIVE)
    (out / "velodyne_points" / "data").mkdir(parents=True)
    (out / "velodyne_points" / "data" / "0000000000.bin").write_bytes(np.arange(8, dtype="<f4").tobytes())
    (out / "notes.txt").write_text("mine\n")
    before = _files(tmp_path)
    assert _run(lambda: simulate_drive(tmp_path, DRIVE, frames=FRAMES, seed=SEED, replace_stale=replace_stale)) == 2
    assert _one_error_line(capsys) == (
        f"error: {out}: holds files (notes.txt, 2 in all) but no sim.json or sim.partial.json, so it may not be a "
        f"simulated drive and is left alone; delete it (rm -r {out}) to simulate here, or choose another --out")
    assert _files(tmp_path) == before


def test_unfinished_drive_of_other_settings_is_replaced(reference, tmp_path, capsys):
    out = drive_dir(tmp_path, DRIVE)
    (out / "velodyne_points" / "data").mkdir(parents=True)
    (out / PARTIAL).write_text(json.dumps({**SETTINGS, "seed": 6, "complete": False, "done": {}}))
    (out / "velodyne_points" / "data" / "0000000007.bin").write_bytes(b"\0" * 32)
    (out / "gt").mkdir()
    (out / "gt" / "40.npy").write_bytes(b"x")
    simulate_drive(tmp_path, DRIVE, frames=FRAMES, seed=SEED, progress=False)
    assert capsys.readouterr().err.strip().splitlines() == [
        f"note: {out}: replacing an unfinished or outdated simulation (seed 6, 3 frames, simulator version "
        f"{SIM_VERSION})"]
    _assert_same_files(tmp_path, reference)


def test_complete_drive_of_other_settings_is_refused_and_kept(tmp_path, capsys):
    out = drive_dir(tmp_path, DRIVE)
    out.mkdir(parents=True)
    (out / MANIFEST).write_text(json.dumps({**SETTINGS, "frames": 10, "complete": True}))
    before = _files(tmp_path)
    assert _run(lambda: simulate_drive(tmp_path, DRIVE, frames=FRAMES, seed=SEED)) == 2
    assert _one_error_line(capsys) == (
        f"error: {out / MANIFEST}: holds a complete simulated drive with other settings (seed 5, 10 frames, "
        f"simulator version {SIM_VERSION}); delete {out} or choose another --out")
    assert _files(tmp_path) == before


def _held_by_a_live_run(out):
    """``out`` as another live simulation leaves it mid-way: its manifest, its lock. This process's pid
    stands for that run: alive, on this host; its lock records its command, as kitti_io.runlock writes it."""
    out.mkdir(parents=True, exist_ok=True)
    (out / PARTIAL).write_text(json.dumps({**SETTINGS, "complete": False, "done": {}}))
    (out / LOCK_NAME).write_text(json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "what": "simulation"}))


def test_second_run_waits_for_the_first(reference, tmp_path, monkeypatch, capsys):
    out = drive_dir(tmp_path, DRIVE)
    _held_by_a_live_run(out)
    monkeypatch.setattr(sim, "LOCK_POLL_S", 0.02)

    def first_run_finishes():
        time.sleep(0.3)
        shutil.copytree(drive_dir(reference, DRIVE), out, dirs_exist_ok=True)
        (out / PARTIAL).unlink()
        (out / LOCK_NAME).unlink()

    other = threading.Thread(target=first_run_finishes)
    other.start()
    written = _spy_writer(monkeypatch)
    try:
        assert simulate_drive(tmp_path, DRIVE, frames=FRAMES, seed=SEED, progress=False) == out
    finally:
        other.join()
    assert written == []  # it took the drive the first run made
    assert capsys.readouterr().err.strip().splitlines() == [
        f"note: waiting for pid {os.getpid()} simulating sim_03 ({out}), up to 3600 s"]
    assert _files(out) == _files(drive_dir(reference, DRIVE))


def test_wait_gives_up_with_one_line(tmp_path, monkeypatch, capsys):
    out = drive_dir(tmp_path, DRIVE)
    _held_by_a_live_run(out)
    before = _files(tmp_path)
    monkeypatch.setattr(sim, "LOCK_POLL_S", 0.02)
    assert _run(lambda: simulate_drive(tmp_path, DRIVE, frames=FRAMES, seed=SEED, wait_s=0.1)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"note: waiting for pid {os.getpid()} simulating sim_03 ({out}), up to 0.1 s",
                   f"error: {out}: another simulation (pid {os.getpid()} on {socket.gethostname()}) is writing this "
                   f"folder; wait for it to finish or choose another --out"]
    assert _files(tmp_path) == before


def test_complete_drive_is_read_without_the_lock(reference, tmp_path):
    """A harness opening a finished cache drive never waits, even while something holds its lock."""
    out = drive_dir(tmp_path, DRIVE)
    shutil.copytree(drive_dir(reference, DRIVE), out)
    (out / LOCK_NAME).write_text(json.dumps({"pid": os.getpid(), "host": socket.gethostname()}))
    before = _files(tmp_path)
    assert simulate_drive(tmp_path, DRIVE, frames=FRAMES, seed=SEED, wait_s=0) == out
    assert _files(tmp_path) == before
