"""Faults that corrupt or block a harness run (issue 16): the output-folder guard, the run lock, failed
writes, and the help text.

The drives are small synthetic KITTI tracking sequences (identity rectification, standard axes as in
tests/conftest.py): ``tracking_0005`` and ``tracking_0006``, four frames each, a Car of 300 points that
moves rigidly by 3 deg and (0.8, 0.1, 0) m per frame, and a Car of 12 points that stands still. Every
run uses the template (no network), so a run takes a second or two.
"""
import argparse
import dataclasses
import errno
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import kitti_io.atomic
from harness.cli import build_parser, main
from harness.protocols import registration as reg
from harness.runs.run_folder import claim_run_folder, found_run, run_folder
from kitti_io.boxes import Box, yaw_matrix
from kitti_io.errors import DataError
from kitti_io.runlock import LOCK_NAME, run_lock

from .conftest import VELO_TO_CAM_ROT, write_tracking_calib

SEQ = "tracking_0005"
STEP_R = yaw_matrix(np.radians(3.0))
STEP_T = np.array([0.8, 0.1, 0.0])


def _label(frame: int, track: int, box: Box) -> str:
    ry = -box.yaw - np.pi / 2  # velodyne (x, y, z) -> camera (-y, -z, x)
    return (f"{frame} {track} Car 0 0 0.0 100 100 200 200 {box.h:.9f} {box.w:.9f} {box.l:.9f} "
            f"{-box.y:.9f} {-box.z:.9f} {box.x:.9f} {ry:.12f}")


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("faults") / "kitti"
    tr = base / "tracking" / "training"
    rng = np.random.default_rng(5)
    for seq in ("0005", "0006"):
        write_tracking_calib(tr / "calib" / f"{seq}.txt", np.eye(3), np.hstack([VELO_TO_CAM_ROT, np.zeros((3, 1))]))
        moving = Box.from_center(np.array([12.0, 4.0, -0.95]), 4.0, 1.8, 1.5, 0.2)
        still = Box.from_center(np.array([-15.0, -6.0, -0.95]), 4.0, 1.8, 1.5, 0.0)
        local = rng.uniform(-0.45, 0.45, (300, 3)) * np.array([4.0, 1.8, 1.5])
        small = rng.uniform(-0.45, 0.45, (12, 3)) * np.array([4.0, 1.8, 1.5])
        labels = []
        for f in range(4):
            pts = np.vstack([moving.center + local @ moving.rotation.T, still.center + small @ still.rotation.T,
                             [[30.0, 0.0, 0.0], [5.0, -20.0, 1.0]]])
            (tr / "velodyne" / seq).mkdir(parents=True, exist_ok=True)
            np.hstack([pts, np.full((len(pts), 1), 0.3)]).astype(np.float32).tofile(
                tr / "velodyne" / seq / f"{f:06d}.bin")
            labels += [_label(f, 1, moving), _label(f, 2, still)]
            moving = Box.from_center(STEP_R @ moving.center + STEP_T, 4.0, 1.8, 1.5, moving.yaw + np.radians(3.0))
        (tr / "label_02").mkdir(parents=True, exist_ok=True)
        (tr / "label_02" / f"{seq}.txt").write_text("\n".join(labels) + "\n")
    return base


def _args(command, root, out, *extra, seq=SEQ):
    return [command, "--seq", seq, "--kitti-root", str(root), "--model", "template", "--out", str(out),
            "--quiet", "--no-figures", *extra]


def _tree(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (hidden ones too), by relative path, with its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _one_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


@pytest.fixture(scope="module")
def clean(root, tmp_path_factory):
    """A clean registration and a clean completeness run of SEQ (the reference bytes)."""
    base = tmp_path_factory.mktemp("clean")
    assert main(_args("registration", root, base / "reg")) == 0
    assert main(_args("completeness", root, base / "cpl")) == 0
    return base


# ------------------------------------------------------------------------------ one guard


def test_completeness_into_a_registration_folder_is_refused_and_leaves_it_unchanged(root, clean, tmp_path, capsys):
    import shutil

    out = tmp_path / "reg"
    shutil.copytree(clean / "reg", out)
    before = _tree(out)
    assert main(_args("completeness", root, out)) == 2
    assert _one_error(capsys) == (f"error: {out}: output folder holds a harness registration run, not harness "
                                  "completeness; choose another --out")
    assert _tree(out) == before  # byte for byte, no lock left, nothing added
    # the other commands are refused too, each naming the command found
    for command in ("shape", "pose"):
        assert main(_args(command, root, out)) == 2
        assert f"holds a harness registration run, not harness {command};" in _one_error(capsys)
    assert main(_args("registration", root, out, "--compare")) == 2
    assert "not harness registration --compare;" in _one_error(capsys)
    assert main(_args("registration", root, out, seq="tracking_0005,tracking_0006")) == 2
    assert "not harness registration (several sequences);" in _one_error(capsys)
    assert main(["tables", "--results", str(clean), "--out", str(out)]) == 2
    assert "holds a harness registration run, not harness tables;" in _one_error(capsys)
    assert main(["robustness", "--out", str(out), "--quiet"]) == 2
    assert "not harness robustness;" in _one_error(capsys)
    assert _tree(out) == before


def test_a_folder_of_other_files_is_refused_for_every_command(root, tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    for args in (_args("registration", root, out), _args("completeness", root, out),
                 ["robustness", "--out", str(out)], ["tables", "--results", str(tmp_path), "--out", str(out)]):
        assert main(args) == 2
        kind = "tables" if args[0] == "tables" else args[0]
        assert _one_error(capsys).endswith(f"{out}: output folder is not empty and holds no earlier harness {kind} "
                                           "run; choose another --out")
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def _fail_if_called(*_a, **_k):
    raise AssertionError("work started before the output folder was checked")


@pytest.mark.parametrize("where", ["under_a_file", "a_file"])
def test_robustness_with_an_unwritable_out_is_refused_before_any_work(tmp_path, monkeypatch, capsys, where):
    import harness.protocols.robustness
    import vpcnet.data

    monkeypatch.setattr(harness.protocols.robustness, "resolve_models", _fail_if_called)
    monkeypatch.setattr(harness.protocols.robustness, "evaluate_robustness", _fail_if_called)
    monkeypatch.setattr(vpcnet.data, "load_split", _fail_if_called)
    blocker = tmp_path / "blocker"
    blocker.write_text("a file")
    out = blocker / "robustness" if where == "under_a_file" else blocker
    t = time.perf_counter()
    assert main(["robustness", "--shapes", "2", "--out", str(out), "--quiet"]) == 2
    assert time.perf_counter() - t < 20  # the parser's imports only
    line = _one_error(capsys)
    assert line == (f"error: {out}: cannot create the output folder: {blocker} is a file" if where == "under_a_file"
                    else f"error: {out}: output path exists and is not a folder")
    assert blocker.read_text() == "a file"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_out_is_refused_before_any_work(tmp_path, monkeypatch, capsys):
    import harness.protocols.robustness

    monkeypatch.setattr(harness.protocols.robustness, "resolve_models", _fail_if_called)
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o555)
    try:
        assert main(["robustness", "--out", str(out), "--quiet"]) == 2
        assert _one_error(capsys) == f"error: {out}: cannot write the output folder (Permission denied)"
    finally:
        out.chmod(0o755)


def test_tables_with_an_unwritable_out_is_refused_before_any_table(clean, tmp_path, monkeypatch, capsys):
    import harness.reports.tables

    monkeypatch.setattr(harness.reports.tables, "make_tables", _fail_if_called)
    blocker = tmp_path / "blocker"
    blocker.write_text("")
    assert main(["tables", "--results", str(clean), "--out", str(blocker / "tables")]) == 2
    assert _one_error(capsys) == f"error: {blocker / 'tables'}: cannot create the output folder: {blocker} is a file"
    monkeypatch.undo()
    # its own earlier output is regenerated, as before
    t = tmp_path / "tables"
    for _ in range(2):
        assert main(["tables", "--results", str(clean), "--out", str(t)]) == 0
        assert found_run(t) == "tables" and not (t / LOCK_NAME).exists()
    capsys.readouterr()


def test_a_refused_command_leaves_no_folder_behind(root, tmp_path, capsys):
    out = tmp_path / "new" / "o"
    assert main(_args("registration", root, out, "--box-source", "lidar")) == 2
    assert "unknown --box-source 'lidar'" in _one_error(capsys)
    assert not (tmp_path / "new").exists()


def test_found_run_ignores_the_lock_file(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    assert found_run(out) is None and found_run(tmp_path / "missing") is None
    (out / LOCK_NAME).write_text("{}")
    assert found_run(out) is None
    claim_run_folder(out, "shape.json", {"a": 1}, "shape")  # a folder holding only a lock is empty
    assert found_run(out) == "shape"
    claim_run_folder(out, "shape.json", {"a": 1}, "shape")  # the same settings again: continued
    with pytest.raises(DataError, match=r"shape.json: holds a run with other settings \(a\)"):
        claim_run_folder(out, "shape.json", {"a": 2}, "shape")
    with pytest.raises(DataError, match="holds a harness shape run, not harness pose"):
        claim_run_folder(out, "pose.json", {"a": 1}, "pose")


# ------------------------------------------------------------------------------ the lock


def test_a_second_run_on_a_locked_folder_is_refused_naming_the_holder(root, tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    with run_lock(out, "harness completeness run"):  # the refusal names the holder's command, not its own
        assert main(_args("registration", root, out)) == 2
        line = _one_error(capsys)
        assert line == (f"error: {out}: another harness completeness run (pid {os.getpid()} on "
                        f"{socket.gethostname()}) is writing this folder; wait for it to finish or choose another "
                        "--out")
        assert [p.name for p in out.iterdir()] == [LOCK_NAME]  # no work done
        with pytest.raises(DataError, match=f"pid {os.getpid()}"):
            reg.run_registration(None, out)  # the library call too, before it looks at its arguments
    assert main(_args("registration", root, out)) == 0  # once the holder is gone
    assert not (out / LOCK_NAME).exists()


def test_a_stale_lock_is_taken_over(root, clean, tmp_path, capsys):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    out = tmp_path / "o"
    out.mkdir()
    (out / LOCK_NAME).write_text(json.dumps({"pid": dead.pid, "host": socket.gethostname()}))
    assert main(_args("registration", root, out)) == 0
    assert f"taking over a stale lock of pid {dead.pid}" in capsys.readouterr().err
    assert not (out / LOCK_NAME).exists()
    assert (out / "pairs.csv").read_bytes() == (clean / "reg" / "pairs.csv").read_bytes()


def test_the_lock_goes_on_error_and_on_ctrl_c_and_a_rerun_continues(root, clean, tmp_path, monkeypatch, capsys):
    out = tmp_path / "o"
    real = reg._run_pairs

    def interrupted(cs, pending, completions, config, ctx, done):
        def stop(n):
            raise KeyboardInterrupt
        return real(cs, pending, completions, config, dataclasses.replace(ctx, on_pair_done=stop), done)

    monkeypatch.setattr(reg, "_run_pairs", interrupted)
    assert main(_args("registration", root, out)) == 130
    assert "interrupted; finished pairs are kept" in capsys.readouterr().err
    assert not (out / LOCK_NAME).exists()
    assert len((out / reg.PROGRESS).read_text().splitlines()) == 1  # the first pair, kept
    monkeypatch.undo()
    assert main(_args("registration", root, out)) == 0
    assert json.loads((out / "timings.json").read_text())["pairs_registered_now"] == 5  # of 6
    assert (out / "pairs.csv").read_bytes() == (clean / "reg" / "pairs.csv").read_bytes()


def test_sub_runs_take_no_lock_of_their_own(root, tmp_path, monkeypatch):
    import harness.runs.run_folder

    taken = []
    real = harness.runs.run_folder.run_lock

    def spy(folder, what="run"):
        taken.append(Path(folder))
        return real(folder, what)

    monkeypatch.setattr(harness.runs.run_folder, "run_lock", spy)
    out = tmp_path / "o"
    assert main(_args("registration", root, out, seq="tracking_0005,tracking_0006")) == 0
    assert taken == [out]
    assert (out / "tracking_0006" / "pairs.csv").is_file() and not list(out.rglob(LOCK_NAME))


# ------------------------------------------------------------------------------ failed writes


class _FullDisk:
    """A file opened for writing whose every write fails as on a full disk."""

    def __init__(self, f):
        self.f = f

    def write(self, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.f.close()

    def __getattr__(self, name):
        return getattr(self.f, name)


def _disk_full_at(monkeypatch, module, k: int, target: str | None = None) -> list[str]:
    """Make the ``k``-th ``open`` of ``module`` (1-based; or, with ``target``, every one of a kitti_io.atomic
    temporary for a file of that name) give a file whose writes fail with ENOSPC; returns the list of
    opened names."""
    import builtins

    names = []

    def fake(file, mode="r", *a, **kw):
        names.append(str(file))
        f = builtins.open(file, mode, *a, **kw)
        full = _target(str(file)).name == target if target is not None else len(names) == k
        return _FullDisk(f) if full else f

    monkeypatch.setattr(module, "open", fake, raising=False)
    return names


def _target(tmp_name: str) -> Path:
    """The file a kitti_io.atomic temporary (``.<name>.<pid>.tmp``) was for."""
    p = Path(tmp_name)
    return p.with_name(p.name[1:].rsplit(".", 2)[0])


def _atomic_targets(monkeypatch, args) -> list[Path]:
    names = _disk_full_at(monkeypatch, kitti_io.atomic, 0)
    assert main(args) == 0
    monkeypatch.undo()
    return [_target(n) for n in names]


@pytest.mark.parametrize("which", ["a completion", "completeness.csv", "completeness.json"])
def test_a_full_disk_during_completeness_names_the_file_and_a_rerun_ends_as_a_clean_run(
        root, clean, tmp_path, monkeypatch, capsys, which):
    probe = tmp_path / "probe"
    order = _atomic_targets(monkeypatch, _args("completeness", root, probe))
    names = [p.name for p in order]
    k = {"a completion": [i for i, p in enumerate(order) if p.parent.name == "completions"][3],
         "completeness.csv": names.index("completeness.csv"),
         "completeness.json": names.index("completeness.json")}[which] + 1
    out = tmp_path / "o"
    _disk_full_at(monkeypatch, kitti_io.atomic, k)
    capsys.readouterr()
    assert main(_args("completeness", root, out)) == 2
    want = out / order[k - 1].relative_to(probe)
    assert _one_error(capsys) == f"error: {want}: cannot write (No space left on device)"
    monkeypatch.undo()
    assert not want.exists() and not list(out.rglob("*.tmp")) and not (out / LOCK_NAME).exists()
    kept = {p: p.stat().st_mtime_ns for p in (out / "completions").glob("*.npy")}
    assert len(kept) == len({p for p in order[:k - 1] if p.parent.name == "completions"})  # what it finished
    assert main(_args("completeness", root, out)) == 0
    assert {p: p.stat().st_mtime_ns for p in kept} == kept  # reused, not redone
    assert (out / "completeness.csv").read_bytes() == (clean / "cpl" / "completeness.csv").read_bytes()


def test_a_full_disk_at_pairs_csv_keeps_the_pairs_and_a_rerun_ends_as_a_clean_run(root, clean, tmp_path, monkeypatch,
                                                                                  capsys):
    probe = tmp_path / "probe"
    order = [p.name for p in _atomic_targets(monkeypatch, _args("registration", root, probe))]
    out = tmp_path / "o"
    _disk_full_at(monkeypatch, kitti_io.atomic, order.index("pairs.csv") + 1)
    capsys.readouterr()
    assert main(_args("registration", root, out)) == 2
    assert _one_error(capsys) == f"error: {out / 'pairs.csv'}: cannot write (No space left on device)"
    monkeypatch.undo()
    log = (out / reg.PROGRESS).read_bytes()
    assert len(log.splitlines()) == 6 and not (out / "pairs.csv").exists()
    # a full disk while the re-run rewrites the pair log loses none of its records
    _disk_full_at(monkeypatch, kitti_io.atomic, 0, target=reg.PROGRESS)
    assert main(_args("registration", root, out)) == 2
    assert _one_error(capsys) == f"error: {out / reg.PROGRESS}: cannot write (No space left on device)"
    monkeypatch.undo()
    assert (out / reg.PROGRESS).read_bytes() == log
    assert main(_args("registration", root, out)) == 0
    assert json.loads((out / "timings.json").read_text())["pairs_registered_now"] == 0
    for name in ("pairs.csv", "examples.csv", reg.PROGRESS):
        assert (out / name).read_bytes() == (clean / "reg" / name).read_bytes(), name


def test_a_full_disk_in_the_pair_log_keeps_the_logged_pairs(root, clean, tmp_path, monkeypatch, capsys):
    out = tmp_path / "o"
    calls = []

    class Log:
        """The pair log, whose third write fails with ENOSPC after writing half the line."""

        def __init__(self, f):
            self.f = f

        def write(self, data):
            calls.append(len(data))
            if len(calls) == 3:
                self.f.write(data[:len(data) // 2])
                raise OSError(errno.ENOSPC, "No space left on device")
            return self.f.write(data)

        def close(self):
            self.f.close()

    import builtins

    import harness.runs.pair_log

    monkeypatch.setattr(harness.runs.pair_log, "open", lambda *a, **k: Log(builtins.open(*a, **k)), raising=False)
    assert main(_args("registration", root, out)) == 2
    assert _one_error(capsys) == f"error: {out / reg.PROGRESS}: cannot write (No space left on device)"
    monkeypatch.undo()
    assert not (out / LOCK_NAME).exists()
    assert main(_args("registration", root, out)) == 0
    assert json.loads((out / "timings.json").read_text())["pairs_registered_now"] == 4  # two were kept
    assert (out / "pairs.csv").read_bytes() == (clean / "reg" / "pairs.csv").read_bytes()


# ------------------------------------------------------------------------------ help text


def _subparsers(parser):
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices


def test_every_option_help_states_its_default():
    for name, sub in _subparsers(build_parser()).items():
        for a in sub._actions:
            if a.required or a.nargs == 0 or a.help is None:  # required options and flags have no default to state
                continue
            text = a.help % {"default": a.default} if "%(" in a.help else a.help
            assert "default" in text, (name, a.option_strings, text)
            if isinstance(a.default, float):
                assert f"{a.default:g}" in text, (name, a.option_strings, text)
            elif a.default is not None:
                assert str(a.default) in text, (name, a.option_strings, text)


def test_model_help_and_the_registration_config_name_every_model():
    from harness.completion.completer import COMPLETION_MODELS
    from harness.protocols.pose import DEFAULT_MODELS as POSE_MODELS
    from harness.protocols.shape import DEFAULT_MODELS as SHAPE_MODELS

    subs = _subparsers(build_parser())
    for name in ("registration", "completeness", "shape", "pose"):
        text = next(a for a in subs[name]._actions if a.dest == "model").help
        assert all(m in text for m in COMPLETION_MODELS), (name, text)
    help_of = {n: next(a for a in subs[n]._actions if a.dest == "model").help for n in ("shape", "pose")}
    assert f"(default {','.join(SHAPE_MODELS)})" in help_of["shape"]
    assert f"(default {','.join(POSE_MODELS)})" in help_of["pose"]
    assert "(default estimated)" in next(a for a in subs["pose"]._actions if a.dest == "box_source").help % {
        "default": "estimated"}
    assert all(f"'{m}'" in reg.RegistrationConfig.__doc__ for m in COMPLETION_MODELS)


def test_run_folder_converts_a_bare_write_failure(tmp_path):
    out = tmp_path / "o"
    with pytest.raises(DataError) as e:
        with run_folder(out, "registration"):
            raise OSError(errno.ENOSPC, "No space left on device", str(out / ".summary.md.123.tmp"))
    assert str(e.value) == f"{out / 'summary.md'}: cannot write (No space left on device)"
    assert not out.exists()  # made by the guard, left empty: removed
