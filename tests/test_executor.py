"""The executor of the pair work (harness/runs/executor.py): inline, local pool and Dask give the same pairs.

Two handmade KITTI tracking sequences (0005, 0006; frames 0-4, identity rectification, standard axes as
tests/conftest.py's ``tiny_tracking``) hold three cars each: points on the surface of a car-sized box,
with their own noise in every frame, moving rigidly by ``R = Rz(2 deg)``, ``t = (0.5, 0.05, 0)`` per frame
(points and box alike): 12 adjacent pairs per sequence, all registrable. Completions are the template car
(no network), so the runs are quick and only the ICP executor differs between them.
"""
from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from harness.cli import main
from harness.protocols.registration import PROGRESS, RegistrationConfig, run_registration
from harness.runs.executor import Executor, InlineExecutor, as_executor, parse_scheduler
from harness.runs.run_context import RunContext
from kitti_io.boxes import Box, yaw_matrix
from kitti_io.errors import DataError
from kitti_io.sequences import open_sequence

from .conftest import VELO_TO_CAM_ROT, write_tracking_calib

SEQS = ("tracking_0005", "tracking_0006")
STEP_YAW = np.radians(2.0)
STEP_T = np.array([0.5, 0.05, 0.0])
FRAMES = 5


def _label(frame: int, track: int, box: Box) -> str:
    ry = -box.yaw - np.pi / 2  # as tests/test_harness_registration.py: velodyne -> camera label
    return (f"{frame} {track} Car 0 0 0.0 100 100 200 200 {box.h:.9f} {box.w:.9f} {box.l:.9f} "
            f"{-box.y:.9f} {-box.z:.9f} {box.x:.9f} {ry:.12f}")


def _box_surface(rng, n: int, l: float, w: float, h: float) -> np.ndarray:
    """(n, 3) points on the faces of an l x w x h box (box frame, centred), 3 cm inside each face."""
    half = np.array([l, w, h]) / 2 - 0.03
    p = rng.uniform(-1, 1, (n, 3)) * half
    axis = rng.integers(0, 3, n)
    p[np.arange(n), axis] = np.sign(rng.uniform(-1, 1, n)) * half[axis]
    return p


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    root = tmp_path_factory.mktemp("executor") / "kitti"
    tr = root / "tracking" / "training"
    R = yaw_matrix(STEP_YAW)
    for s, seq in enumerate(SEQS):
        num = seq.split("_")[1]
        write_tracking_calib(tr / "calib" / f"{num}.txt", np.eye(3), np.hstack([VELO_TO_CAM_ROT, np.zeros((3, 1))]))
        rng = np.random.default_rng(10 + s)
        tracks = []
        for i in range(3):
            box = Box(9.0 + 6.0 * i, -5.0 + 5.0 * i + s, -1.7, 4.2, 1.8, 1.5, 0.3 * i)
            tracks.append((box, _box_surface(rng, 250, box.l, box.w, box.h)))
        labels = []
        for f in range(FRAMES):
            scan = [np.array([[30.0, 0.0, 0.0], [5.0, -20.0, 1.0]])]
            moved = []
            for i, (box, local) in enumerate(tracks):
                labels.append(_label(f, i + 1, box))
                noisy = local + rng.normal(0.0, 0.01, local.shape)
                scan.append(noisy @ box.rotation.T + box.center)
                moved.append((Box.from_center(R @ box.center + STEP_T, box.l, box.w, box.h, box.yaw + STEP_YAW), local))
            tracks = moved
            pts = np.vstack(scan)
            arr = np.hstack([pts, np.full((len(pts), 1), 0.3)]).astype(np.float32)
            p = tr / "velodyne" / num / f"{f:06d}.bin"
            p.parent.mkdir(parents=True, exist_ok=True)
            arr.tofile(p)
        (tr / "label_02").mkdir(parents=True, exist_ok=True)
        (tr / "label_02" / f"{num}.txt").write_text("\n".join(labels) + "\n")
    return root


def _cli(root, out, *extra) -> int:
    return main(["registration", "--seq", ",".join(SEQS), "--kitti-root", str(root), "--model", "template",
                 "--out", str(out), "--quiet", "--no-figures", *extra])


def _log(folder) -> dict:
    rows = [json.loads(line) for line in (folder / PROGRESS).read_text().splitlines()]
    return {(r["track_id"], r["frame_a"], r["frame_b"]): r for r in rows}


def test_local_pool_and_dask_local_cluster_give_byte_identical_pairs(root, tmp_path):
    assert _cli(root, tmp_path / "inline") == 0
    assert _cli(root, tmp_path / "pool", "--workers", "2") == 0
    assert _cli(root, tmp_path / "dask", "--scheduler", "local:2") == 0
    for seq in SEQS:
        ref = (tmp_path / "inline" / seq / "pairs.csv").read_text()
        assert len(ref.splitlines()) == 1 + 12
        assert (tmp_path / "pool" / seq / "pairs.csv").read_text() == ref
        assert (tmp_path / "dask" / seq / "pairs.csv").read_text() == ref
        # the resume log holds the same rows (estimates, fitness, RMSE bit for bit), whatever their order
        assert _log(tmp_path / "dask" / seq) == _log(tmp_path / "pool" / seq) == _log(tmp_path / "inline" / seq)
    for name, words in (("inline", "this process"), ("pool", "local pool of 2"), ("dask", "LocalCluster of 2")):
        t = json.loads((tmp_path / name / "timings.json").read_text())
        assert words in t["executor"], (name, t["executor"])
        assert t["stages"]["icp"].get("workers_peak_rss_mb", 0) > 0


class Reversed:
    """An executor whose tasks finish in the reverse order of submission (and may be cut short)."""

    description = "reversed (test)"

    def map_unordered(self, fn, items):
        results = [fn(*args) for args in items]
        yield from reversed(results)

    def close(self):
        pass


def test_results_do_not_depend_on_the_order_tasks_finish_in(root, tmp_path):
    drive = open_sequence(SEQS[0], root)
    cfg = RegistrationConfig(model="template")
    run = dict(progress=False, figures=False)
    assert isinstance(Reversed(), Executor)
    run_registration(drive, RunContext(tmp_path / "inline", **run), cfg)
    run_registration(drive, RunContext(tmp_path / "rev", executor=Reversed(), **run), cfg)
    ref = (tmp_path / "inline" / "pairs.csv").read_text()
    assert (tmp_path / "rev" / "pairs.csv").read_text() == ref
    keys = list(_log(tmp_path / "rev"))
    assert keys == sorted(keys, reverse=True)  # the log follows the finishing order

    # interrupted after 5 pairs (in finishing order), then continued: the same table
    def stop(n):
        if n == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_registration(drive, RunContext(tmp_path / "cut", executor=Reversed(), on_pair_done=stop, **run), cfg)
    assert len(_log(tmp_path / "cut")) == 5
    calls = []
    run_registration(drive, RunContext(tmp_path / "cut", executor=Reversed(), on_pair_done=calls.append, **run), cfg)
    assert calls == list(range(1, 8))
    assert (tmp_path / "cut" / "pairs.csv").read_text() == ref


@pytest.mark.parametrize("address", ["nonsense", "local:0", "local:x", "http://host:8786", "tcp://:8786",
                                     "tcp://host:99999", "unreachable"])
def test_bad_scheduler_is_one_line_exit_2_before_any_work(address, root, tmp_path, capsys, monkeypatch):
    import harness.runs.executor as ex

    monkeypatch.setattr(ex, "CONNECT_TIMEOUT_S", 0.5)
    if address == "unreachable":
        import socket

        with socket.socket() as s:  # a free port that nothing listens on
            s.bind(("127.0.0.1", 0))
            address = f"tcp://127.0.0.1:{s.getsockname()[1]}"
    out = tmp_path / "o"
    assert _cli(root, out, "--scheduler", address) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "--scheduler" in err and len(err.splitlines()) == 1, err
    assert not any(out.rglob("*.csv")) and not any(out.rglob(PROGRESS)) and not any(out.rglob("registration.json"))


def test_workers_and_scheduler_exclude_each_other(root, tmp_path, capsys):
    assert _cli(root, tmp_path / "o", "--workers", "2", "--scheduler", "local:2") == 2
    assert "exclude each other" in capsys.readouterr().err


def test_parse_scheduler_and_the_interface():
    assert parse_scheduler("local:3") == ("local", 3)
    assert parse_scheduler("tcp://10.0.0.5:8786") == ("address", "tcp://10.0.0.5:8786")
    assert parse_scheduler("tls://sched.example.org:8786") == ("address", "tls://sched.example.org:8786")
    assert parse_scheduler("tcp://[::1]:8786") == ("address", "tcp://[::1]:8786")
    with pytest.raises(DataError, match="local:N"):
        parse_scheduler("localhost")
    assert list(InlineExecutor().map_unordered(pow, [(2, 3), (3, 2)])) == [8, 9]
    with ThreadPoolExecutor(2) as pool:  # a concurrent.futures executor is wrapped, and left open
        wrapped = as_executor(pool)
        assert sorted(wrapped.map_unordered(pow, [(2, 3), (3, 2), (2, 2)])) == [4, 8, 9]
        wrapped.close()
        assert pool.submit(pow, 2, 1).result() == 2
