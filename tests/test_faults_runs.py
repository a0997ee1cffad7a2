"""Runs that ended wrongly or said something misleading (issue 33, "Nothing silent, nothing misleading"):
a plugin whose completions cannot be registered, SIGTERM of a run with workers, the lock's holder, a
read-only ``--cache``, ``harness tables`` / ``robustness`` writing into results/, the completeness
summary's name, help texts, the shape headline's threshold and progress lines of shape and pose.

Drives: ``tiny_tracking`` (tests/conftest.py) and ``root`` below, a KITTI tracking sequence 0005 of four
frames whose Car (track 1) of 300 points moves rigidly by 3 deg and (0.8, 0.1, 0) m per frame (three
registrable pairs), as in tests/test_faults_harness.py. Every run uses the template or a small plugin (no
network).
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from harness.cli import build_parser, main
from kitti_io.boxes import Box, yaw_matrix
from kitti_io.errors import DataError
from kitti_io.runlock import LOCK_NAME

from .conftest import REPO, VELO_TO_CAM_ROT, write_tracking_calib

STEP_R = yaw_matrix(np.radians(3.0))
STEP_T = np.array([0.8, 0.1, 0.0])


def _label(frame: int, track: int, box: Box) -> str:
    ry = -box.yaw - np.pi / 2  # velodyne (x, y, z) -> camera (-y, -z, x)
    return (f"{frame} {track} Car 0 0 0.0 100 100 200 200 {box.h:.9f} {box.w:.9f} {box.l:.9f} "
            f"{-box.y:.9f} {-box.z:.9f} {box.x:.9f} {ry:.12f}")


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("runs") / "kitti"
    tr = base / "tracking" / "training"
    write_tracking_calib(tr / "calib" / "0005.txt", np.eye(3), np.hstack([VELO_TO_CAM_ROT, np.zeros((3, 1))]))
    rng = np.random.default_rng(5)
    moving = Box.from_center(np.array([12.0, 4.0, -0.95]), 4.0, 1.8, 1.5, 0.2)
    local = rng.uniform(-0.45, 0.45, (300, 3)) * np.array([4.0, 1.8, 1.5])
    labels = []
    for f in range(4):
        pts = np.vstack([moving.center + local @ moving.rotation.T, [[30.0, 0.0, 0.0], [5.0, -20.0, 1.0]]])
        (tr / "velodyne" / "0005").mkdir(parents=True, exist_ok=True)
        np.hstack([pts, np.full((len(pts), 1), 0.3)]).astype(np.float32).tofile(
            tr / "velodyne" / "0005" / f"{f:06d}.bin")
        labels.append(_label(f, 1, moving))
        moving = Box.from_center(STEP_R @ moving.center + STEP_T, 4.0, 1.8, 1.5, moving.yaw + np.radians(3.0))
    (tr / "label_02").mkdir(parents=True, exist_ok=True)
    (tr / "label_02" / "0005.txt").write_text("\n".join(labels) + "\n")
    return base


def _args(command, kitti, out, *extra, seq="tracking_0005", model="template"):
    return [command, "--seq", seq, "--kitti-root", str(kitti), "--model", model, "--out", str(out), "--quiet",
            "--no-figures", *extra]


def _tree(folder: Path) -> dict[str, bytes | None]:
    """Every file (bytes) and folder (None) under ``folder``, hidden ones too, by relative path."""
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else None) for p in sorted(folder.rglob("*"))}


def _one_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


def _fail_if_called(*_a, **_k):
    raise AssertionError("work started before the refusal")


# ------------------------------------------------------------------ 1. completions ICP cannot register

PLUGIN = '''
import numpy as np


class TwoPoints:
    """Two points a crop: a completion ICP cannot register."""

    name = "two-points"
    fingerprint = "two-points-v1"

    def complete(self, clouds, boxes):
        return [np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]]) for _ in clouds]


def factory():
    return TwoPoints()
'''


@pytest.fixture
def two_points(tmp_path, monkeypatch):
    (tmp_path / "two_points.py").write_text(textwrap.dedent(PLUGIN))
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "two_points:factory"
    sys.modules.pop("two_points", None)


def test_a_plugin_whose_completions_have_2_points_is_one_line_and_leaves_the_folder_as_it_was(
        tiny_tracking, tmp_path, two_points, capsys):
    line = (f"error: --model {two_points}: the completion of track 7 in frame 0 has 2 points; registration (ICP) "
            "needs at least 3")
    # a new folder: refused in one line, exit 2, and no folder left (its parent neither)
    out = tmp_path / "new" / "reg"
    assert main(_args("registration", tiny_tracking, out, seq="tracking_0003", model=two_points)) == 2
    assert _one_error(capsys) == line
    assert not (tmp_path / "new").exists()
    # an existing folder, empty or holding a shared cache's completions: as it was, byte for byte
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(_args("registration", tiny_tracking, empty, seq="tracking_0003", model=two_points)) == 2
    assert _one_error(capsys) == line and list(empty.iterdir()) == []
    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / "0123.npy").write_bytes(b"another run's completion")
    before = _tree(cache)
    assert main(_args("registration", tiny_tracking, empty, "--cache", str(cache), seq="tracking_0003",
                      model=two_points)) == 2
    assert _one_error(capsys) == line
    assert _tree(cache) == before and list(empty.iterdir()) == []  # the bad completions were never cached
    # completeness: its visible estimator needs 4 points (refused the same way); its coverage estimator
    # measures them and caches them, and a registration reading them from that cache is refused too
    assert main(_args("completeness", tiny_tracking, tmp_path / "cpl", "--cache", str(cache), seq="tracking_0003",
                      model=two_points)) == 2
    assert _one_error(capsys) == (f"error: --model {two_points}: the completion of track 7 in frame 0 has 2 points; "
                                  "the visible estimator needs at least 4")
    assert _tree(cache) == before and not (tmp_path / "cpl").exists()
    assert main(_args("completeness", tiny_tracking, tmp_path / "cpl", "--cache", str(cache), "--estimator", "coverage",
                      seq="tracking_0003", model=two_points)) == 0
    capsys.readouterr()
    cached = _tree(cache)
    assert len(cached) > len(before)
    assert main(_args("registration", tiny_tracking, tmp_path / "reg2", "--cache", str(cache), seq="tracking_0003",
                      model=two_points)) == 2
    assert _one_error(capsys) == line
    assert _tree(cache) == cached and not (tmp_path / "reg2").exists()
    # --debug: the traceback, as for every refusal
    with pytest.raises(DataError, match=r"registration \(ICP\) needs at least 3"):
        main(_args("registration", tiny_tracking, out, "--debug", seq="tracking_0003", model=two_points))
    assert not (tmp_path / "new").exists()


def test_a_void_run_removes_only_what_it_added(tmp_path):
    from harness.runs.run_folder import VoidRun, run_folder

    out = tmp_path / "o"
    (out / "keep").mkdir(parents=True)
    (out / "registration.json").write_text("{}")  # an earlier registration run's folder
    (out / "keep" / "a.txt").write_text("mine")
    (out / ".hidden").write_text("mine too")
    before = _tree(out)
    with pytest.raises(VoidRun):
        with run_folder(out, "registration"):
            (out / "keep" / "b.txt").write_text("added")
            (out / "new" / "deep").mkdir(parents=True)
            (out / "new" / "deep" / "c.npy").write_bytes(b"x")
            (out / "keep" / "a.txt").write_text("mine")  # rewritten with the same bytes: kept
            raise VoidRun(None, "--model m: void")
    assert _tree(out) == before
    # a plain DataError keeps what the run finished (a re-run continues from it)
    with pytest.raises(DataError):
        with run_folder(out, "registration"):
            (out / "keep" / "b.txt").write_text("finished")
            raise DataError(None, "bad scan")
    assert (out / "keep" / "b.txt").read_text() == "finished" and not (out / LOCK_NAME).exists()


# ------------------------------------------------------------------ 2. SIGTERM of a run with workers

SLOW = '''
import os
import time
from pathlib import Path

from harness.protocols.pair_task import pair_task


def slow_pair_task(*args):
    """The pair task, after a marker file (this worker is busy) and a long sleep."""
    (Path(os.environ["SLOW_PAIRS_DIR"]) / str(os.getpid())).write_text("")
    time.sleep(300)
    return pair_task(*args)
'''
RUN_SLOW = ("import sys, slow_pairs, harness.protocols.registration as r; r.pair_task = slow_pairs.slow_pair_task; "
            "from harness.cli import main; sys.exit(main(sys.argv[1:]))")


def _children(pid: int) -> set[int]:
    """The pids whose parent is ``pid`` (from /proc)."""
    found = set()
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.add(int(d.name))
    return found


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="reads processes from /proc (Linux)")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_a_killed_run_with_workers_leaves_no_process_alive(root, tmp_path, sig):
    """``harness registration --workers 2`` killed while both workers run a pair: the two workers and
    multiprocessing's resource tracker end with the parent (SIGTERM: the parent ends them, exit code 143;
    kill -9: the kernel ends the workers, whose parent is gone, and then the tracker sees its pipe close)."""
    (tmp_path / "slow_pairs.py").write_text(textwrap.dedent(SLOW))
    marks = tmp_path / "busy"
    marks.mkdir()
    env = {**os.environ, "SLOW_PAIRS_DIR": str(marks), "PYTHONPATH": os.pathsep.join([str(tmp_path), str(REPO)])}
    out = tmp_path / "reg"
    log = tmp_path / "stderr.txt"  # a file, not a pipe: a process left alive would hold a pipe open
    with open(log, "w") as f:
        proc = subprocess.Popen([sys.executable, "-c", RUN_SLOW, *_args("registration", root, out, "--workers", "2")],
                                env=env, stdout=subprocess.DEVNULL, stderr=f)
    kids: set[int] = set()
    try:
        deadline = time.monotonic() + 120
        while len(list(marks.iterdir())) < 2:  # both workers inside a pair
            assert proc.poll() is None, log.read_text()
            assert time.monotonic() < deadline, "the workers never started a pair"
            time.sleep(0.1)
        kids = _children(proc.pid)
        workers = {int(p.name) for p in marks.iterdir()}
        assert workers <= kids and len(kids) >= 3, (workers, kids)  # the workers and the resource tracker
        proc.send_signal(sig)
        proc.wait(timeout=30)
        err = log.read_text()
        if sig == signal.SIGTERM:
            assert proc.returncode == 143, err
            assert "interrupted; finished pairs are kept, re-run the same command to continue" in err
            assert not (out / LOCK_NAME).exists()
        deadline = time.monotonic() + 15
        while any(_alive(p) for p in kids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [p for p in kids if _alive(p)], "processes of the run outlived it"
    finally:
        for p in [proc.pid, *kids]:  # this test's own processes only
            if _alive(p):
                os.kill(p, signal.SIGKILL)
        proc.wait(timeout=10)


# ------------------------------------------------------------------ 3. the lock names its holder

HOLD = ("import sys; from harness.runs.run_folder import run_folder\n"
        "with run_folder(sys.argv[1], 'registration'):\n"
        "    print('held', flush=True); sys.stdin.readline()\n")


def test_a_refusal_names_the_command_that_holds_the_folder(tiny_tracking, tmp_path, capsys):
    out = tmp_path / "o"
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(out)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        assert holder.stdout.readline().strip() == "held"
        lock = json.loads((out / LOCK_NAME).read_text())
        assert lock == {"pid": holder.pid, "host": socket.gethostname(), "what": "harness registration run"}
        assert main(_args("completeness", tiny_tracking, out, seq="tracking_0003")) == 2
        assert _one_error(capsys) == (f"error: {out}: another harness registration run (pid {holder.pid} on "
                                      f"{socket.gethostname()}) is writing this folder; wait for it to finish or "
                                      "choose another --out")
        assert [p.name for p in out.iterdir()] == [LOCK_NAME]
    finally:
        holder.communicate("\n", timeout=30)
    # a lock of an older version (no command recorded) names no command
    out.mkdir(exist_ok=True)
    (out / LOCK_NAME).write_text(json.dumps({"pid": os.getpid(), "host": "elsewhere"}))
    assert main(_args("completeness", tiny_tracking, out, seq="tracking_0003")) == 2
    assert "another run (pid " in _one_error(capsys)


# ------------------------------------------------------------------ 4. an unwritable --cache


def test_a_read_only_cache_is_refused_before_any_work(tiny_tracking, tmp_path, monkeypatch, capsys):
    import harness.inputs.crops
    import harness.protocols.registration

    monkeypatch.setattr(harness.protocols.registration, "load_crops", _fail_if_called)
    monkeypatch.setattr(harness.inputs.crops, "load_crops", _fail_if_called)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    real_access = os.access

    def access(path, mode, *a, **k):  # read-only for root too (root writes into a 0o555 folder)
        return False if Path(path) == ro and mode & os.W_OK else real_access(path, mode, *a, **k)

    monkeypatch.setattr(os, "access", access)
    out = tmp_path / "o"
    try:
        for cache, line in ((ro,
                             f"error: {ro}: cannot write the completion cache folder (--cache) (Permission denied)"),
                            (ro / "sub", f"error: {ro / 'sub'}: cannot create the completion cache folder (--cache) "
                                         f"in {ro} (Permission denied)")):
            for command in ("registration", "completeness", "shape", "pose"):
                assert main(_args(command, tiny_tracking, out, "--cache", str(cache), seq="tracking_0003")) == 2
                assert _one_error(capsys) == line, command
                assert not out.exists()
    finally:
        ro.chmod(0o755)
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(_args("registration", tiny_tracking, out, "--cache", str(blocker), seq="tracking_0003")) == 2
    assert _one_error(capsys) == f"error: {blocker}: the completion cache (--cache) exists and is not a folder"
    assert main(_args("registration", tiny_tracking, out, "--cache", str(blocker / "c"), seq="tracking_0003")) == 2
    assert _one_error(capsys) == (f"error: {blocker / 'c'}: cannot create the completion cache folder (--cache): "
                                  f"{blocker} is a file")
    assert not out.exists()


# ------------------------------------------------------------------ 5. no default into results/


def test_tables_and_robustness_need_an_out_and_every_caller_gives_one(capsys):
    for argv in (["tables"], ["tables", "--results", "results"], ["robustness", "--shapes", "2"]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2
        assert "the following arguments are required: --out" in capsys.readouterr().err
    callers = [REPO / "Makefile", *sorted((REPO / "scripts").glob("*.sh"))]
    lines = [ln for f in callers for ln in f.read_text().splitlines()
             if any(f"harness {c}" in ln for c in ("tables", "robustness")) and not ln.lstrip().startswith("#")]
    assert lines and all("--out " in ln for ln in lines), lines


# ------------------------------------------------------------------ 6. completeness writes summary.md


def test_completeness_writes_summary_md_and_older_runs_still_read(root, tmp_path):
    import shutil

    from harness.reports.tables import make_tables
    from harness.runs.run_folder import found_run

    out = tmp_path / "c"
    assert main(_args("completeness", root, out)) == 0
    assert (out / "summary.md").read_text().startswith("# ") and not (out / "completeness.md").exists()
    # a committed run (completeness.md) is still a completeness run, and its table is still made
    old = REPO / "results" / "sim_00" / "completeness"
    if not (old / "completeness.md").is_file():
        pytest.skip("the committed completeness run is not in this checkout")
    results = tmp_path / "results"
    shutil.copytree(old, results / "sim_00" / "completeness")
    assert found_run(results / "sim_00" / "completeness") == "completeness"
    made = make_tables(results, tmp_path / "tables", log=None)
    assert "completeness" in made.tables and not made.errors.get("completeness")


# ------------------------------------------------------------------ 7. help texts


def _option(command: str, dest: str):
    sub = next(a for a in build_parser()._actions if hasattr(a, "choices") and isinstance(a.choices, dict))
    return next(a for a in sub.choices[command]._actions if a.dest == dest)


def test_preset_and_weights_help_say_what_they_do():
    for command in ("registration", "completeness", "shape", "pose", "follow"):
        text = _option(command, "preset").help % {"default": "cpu"}
        assert "checked against them" in text and "not a choice of weights" in text, (command, text)
    for command in ("shape", "pose"):
        assert _option(command, "weights").help.startswith("not taken: use NAME@WEIGHTS in --model"), command
    assert "NAME@WEIGHTS" in _option("robustness", "weights").help


def test_robustness_weights_take_names_and_name_at_weights_too():
    from harness.cli import _robustness_model
    from vpcnet.weights import shipped_path

    assert _robustness_model("pcn") == str(shipped_path("pcn", "cpu"))
    assert _robustness_model("runs/x.pt") == "runs/x.pt"  # a file, as before
    model, info = _robustness_model(f"pcn@{shipped_path('pcn', 'cpu')}")
    assert info["sha256"] and type(model).__name__
    with pytest.raises(DataError, match=r"weights of another model \(vpcnet\), not pcn"):
        _robustness_model(f"pcn@{shipped_path('vpcnet', 'cpu')}")
    with pytest.raises(DataError, match="the template has no network to score"):
        _robustness_model("template")


def test_shape_and_pose_refuse_weights_naming_name_at_weights(tiny_tracking, tmp_path, capsys):
    for command in ("shape", "pose"):
        assert main(_args(command, tiny_tracking, tmp_path / "o", "--weights", "w.pt", seq="tracking_0003")) == 2
        line = _one_error(capsys)
        assert line.startswith("error: w.pt: --weights does not apply to harness ") and line.endswith(
            "; give a network weights of one's own as --model NAME@WEIGHTS"), line


# ------------------------------------------------------------------ 8. shape's headline threshold, progress


def test_the_shape_figure_shows_the_first_tau(tmp_path):
    import pandas as pd

    from harness.reports.shape_report import _figures

    rows = pd.DataFrame({"model": ["a", "a"], "num_points": [10, 50], "hidden_recall_0.02": [0.2, 0.4]})
    summary = {"seq": "s", "models": {"a": {"hidden_recall_0.02": {"mean": {"estimate": 0.3, "lo": 0.2, "hi": 0.4}}}}}
    figs = _figures(tmp_path, rows, summary, [0.02, 0.05])  # only @0.02 scored: its figure is made
    assert figs == {"hidden recall by model": "hidden_recall.png",
                    "hidden recall against input points": "hidden_recall_vs_points.png"}


def test_shape_and_pose_scoring_say_their_progress_when_piped(root, tmp_path, monkeypatch, capsys):
    import harness.protocols.pose
    import harness.protocols.shape

    monkeypatch.setenv("VPC_PROGRESS_SECONDS", "0.1")
    slow_hidden, slow_step = harness.protocols.shape._hidden_scores, harness.protocols.pose.refine_step

    def hidden(*a, **k):
        time.sleep(0.15)
        return slow_hidden(*a, **k)

    def step(*a, **k):
        time.sleep(0.15)
        return slow_step(*a, **k)

    monkeypatch.setattr(harness.protocols.shape, "_hidden_scores", hidden)
    monkeypatch.setattr(harness.protocols.pose, "refine_step", step)
    for command, stage in (("shape", "score (template): "), ("pose", "refine boxes (template): ")):
        argv = [a for a in _args(command, root, tmp_path / command, *(["--no-mmd"] if command == "shape" else []))
                if a != "--quiet"]
        assert main(argv) == 0
        err = capsys.readouterr().err
        lines = [ln for ln in err.splitlines() if ln.startswith(stage)]
        assert lines and all("crop" in ln and "\r" not in ln for ln in lines), err
