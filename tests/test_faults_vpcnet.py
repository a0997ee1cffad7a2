"""Faults of the vpcnet commands (issue 16): bad weights, options and inputs are refused in one line
before any work; checkpoints survive a cut-off file and a full disk; nothing tracked is rewritten unasked.

Faults are injected by monkeypatching (a write that raises ENOSPC half-way) or by damaged copies of
files in tmp_path; the shipped weights are only read (checked at the end of the module).
"""
from __future__ import annotations

import errno
import hashlib
import io
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from kitti_io.errors import DataError
from kitti_io.pointio import read_points, write_points
from vpcnet.cli import main
from vpcnet.data import DataConfig
from vpcnet.train import PREV_CHECKPOINT, TrainConfig, load_checkpoint, train, truncate_log
from vpcnet.weights import WEIGHTS_DIR, load_model, shipped_path

TINY = DataConfig(n_train=4, n_val=2, n_test=2, gt_points=2048, depth_views=2, lidar_views=2)
RUN = dict(model="pcn", preset="cpu", steps=4, val_every=2, ckpt_every=2, val_samples=2, data=TINY, threads=1)


def _digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}


@pytest.fixture(scope="module", autouse=True)
def shipped_weights_untouched():
    before = _digests(WEIGHTS_DIR)
    yield
    assert _digests(WEIGHTS_DIR) == before


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("VPC_DATA_CACHE", str(tmp_path_factory.mktemp("data_cache")))
        yield


@pytest.fixture(scope="module")
def straight(cache, tmp_path_factory):
    """An uninterrupted tiny run: the reference every resumed run must equal."""
    out = tmp_path_factory.mktemp("straight")
    train(TrainConfig(**RUN), out, progress=False)
    return load_checkpoint(out / "checkpoint.pt"), pd.read_csv(out / "train_log.csv")


def _same_run(a: dict, b: dict) -> None:
    assert a["step"] == b["step"] and a["train_config"] == b["train_config"]
    assert list(a["model"]) == list(b["model"])
    for k in a["model"]:
        torch.testing.assert_close(a["model"][k], b["model"][k], rtol=0, atol=0)
    for sa, sb in zip(a["optimizer"]["state"].values(), b["optimizer"]["state"].values()):
        for k in sa:
            torch.testing.assert_close(sa[k], sb[k], rtol=0, atol=0)


def _one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    return lines[0]


def _damaged_weights(tmp_path: Path, name: str, edit) -> Path:
    """A copy of the shipped ``name`` weights with ``edit(state)`` applied, saved as the loader reads it."""
    state = torch.load(shipped_path(name), map_location="cpu", weights_only=True)
    edit(state)
    path = tmp_path / f"{name}_damaged.pt"
    torch.save(state, path)
    return path


# --- 1. weights with NaN / inf, and completions that are not finite ------------------------------------


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_weights_are_refused_by_the_one_loader(tmp_path, capsys, value):
    key = "folding.linears.1.bias"

    def poison(state):
        state["model"][key] = state["model"][key].clone()
        state["model"][key][7] = value

    path = _damaged_weights(tmp_path, "pcn", poison)
    with pytest.raises(DataError, match=f"tensor '{key}' holds 1 NaN or inf value"):
        load_model(path)
    # The harness loads through the same function.
    from harness.completion.completer import make_completer
    with pytest.raises(DataError) as e:
        make_completer("pcn", path)
    assert e.value.path == str(path)
    write_points(tmp_path / "in.npy", np.random.default_rng(0).uniform(-0.5, 0.5, (100, 3)))
    assert main(["complete", str(tmp_path / "in.npy"), str(tmp_path / "out.npy"), "--weights", str(path)]) == 2
    assert _one_error_line(capsys.readouterr().err) == \
        f"error: {path}: tensor '{key}' holds 1 NaN or inf value(s) of 256 (diverged or damaged weights)"
    assert not (tmp_path / "out.npy").exists()
    # The same file without the bad value loads (the check refuses only what is not finite).
    clean = _damaged_weights(tmp_path, "pcn", lambda s: None)
    load_model(clean)


def test_a_completion_that_is_not_finite_names_the_weights(tmp_path):
    from harness.completion.completer import make_completer
    from kitti_io.boxes import Box
    from vpcnet.complete import complete_canonical

    def overflow(state):  # finite weights whose last layer overflows float32
        w = state["model"]["folding.linears.2.weight"].float()
        state["model"]["folding.linears.2.weight"] = torch.full_like(w, 3e38)

    path = _damaged_weights(tmp_path, "pcn", overflow)
    model, _ = load_model(path)  # every tensor is finite
    clouds = [np.random.default_rng(i).uniform(-0.5, 0.5, (50 + i, 3)) for i in range(3)]
    from vpcnet.model import pad_batch
    raw = model.infer(*pad_batch([c.astype(np.float32) for c in clouds])).output
    assert not bool(torch.isfinite(raw).all())  # the fault is really there
    with pytest.raises(DataError, match="the completion of cloud 0 holds NaN or inf") as e:
        complete_canonical(model, clouds)
    assert e.value.path == str(path)
    crops = [(c * 4.0, Box.from_center([0.0, 0.0, 0.0], 4.0, 2.0, 1.5, 0.0)) for c in clouds]
    with pytest.raises(DataError) as e:
        make_completer("pcn", path).complete(crops)
    assert e.value.path == str(path)
    # An in-memory model has no file: the message names the network instead.
    del model.source
    with pytest.raises(DataError, match=r"^pcn model \(in memory\): the completion of cloud 0"):
        complete_canonical(model, clouds)


# --- 2. and 3. vpcnet complete: --box, non-finite and too few input points ---------------------------


@pytest.fixture
def cloud(tmp_path) -> Path:
    path = tmp_path / "car.npy"
    write_points(path, np.random.default_rng(1).uniform(-0.5, 0.5, (200, 3)))
    return path


@pytest.mark.parametrize("box, why", [
    ("nan,0,0,4,2,1.5,0", "every number must be finite"),
    ("0,0,0,inf,2,1.5,0", "every number must be finite"),
    ("0,0,0,4,2,1.5,-inf", "every number must be finite"),
    ("0,0,0,4,2,1.5", "expected 7 numbers"),
    ("", "expected 7 numbers"),
    ("0,0,0,4,0,1.5,0", "sizes l, w, h must be positive"),
    ("0,0,0,1e-300,2,1.5,0", "overflows in the canonical frame"),
])
def test_bad_box_is_one_line_naming_box(cloud, capsys, box, why):
    out = cloud.with_name("out.pcd")
    assert main(["complete", str(cloud), str(out), f"--box={box}"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith(f"error: --box '{box}': ") and why in line
    assert not out.exists()


def test_non_finite_input_points_are_dropped_and_counted(tmp_path, cloud, capsys):
    pts = read_points(cloud)
    bad = pts.copy()
    bad[[3, 50]] = [[np.nan, 0.0, 0.0], [0.0, np.inf, 0.0]]
    np.save(tmp_path / "bad.npy", bad)
    np.save(tmp_path / "kept.npy", np.delete(pts, [3, 50], axis=0))
    assert main(["complete", str(tmp_path / "bad.npy"), str(tmp_path / "a.npy")]) == 0
    err = capsys.readouterr().err
    assert err.strip() == f"note: {tmp_path / 'bad.npy'}: 2 of 200 points with NaN/inf coordinates dropped"
    assert main(["complete", str(tmp_path / "kept.npy"), str(tmp_path / "b.npy")]) == 0
    # The completion is that of the finite points alone.
    assert (tmp_path / "a.npy").read_bytes() == (tmp_path / "b.npy").read_bytes()
    assert np.isfinite(np.load(tmp_path / "a.npy")).all()


@pytest.mark.parametrize("n", [1, 2, 3])
def test_complete_needs_the_harness_minimum_of_points(tmp_path, cloud, capsys, n):
    from harness.protocols.icp import MIN_POINTS as ICP_MIN
    from vpcnet.complete import MIN_POINTS

    assert MIN_POINTS == ICP_MIN == 3
    path = tmp_path / f"n{n}.pcd"
    write_points(path, read_points(cloud)[:n])
    rc = main(["complete", str(path), str(tmp_path / "out.pcd")])
    err = capsys.readouterr().err
    if n < MIN_POINTS:
        assert rc == 2 and _one_error_line(err) == \
            f"error: {path}: holds {n} point{'s' if n > 1 else ''}; a completion needs at least 3"
        assert not (tmp_path / "out.pcd").exists()
    else:
        assert rc == 0 and len(read_points(tmp_path / "out.pcd")) == 1024


def test_too_few_finite_points_after_dropping(tmp_path, capsys):
    np.save(tmp_path / "in.npy", np.array([[0.0, 0.0, 0.0], [np.nan, 0, 0], [0.1, 0.0, 0.0], [0, 0, np.inf]]))
    assert main(["complete", str(tmp_path / "in.npy"), str(tmp_path / "out.npy")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"note: {tmp_path / 'in.npy'}: 2 of 4 points with NaN/inf coordinates dropped",
                   f"error: {tmp_path / 'in.npy'}: holds 2 finite points; a completion needs at least 3"]


def test_complete_never_overwrites_its_input(cloud, capsys):
    before = cloud.read_bytes()
    assert main(["complete", str(cloud), str(cloud)]) == 2
    assert "is the input file" in _one_error_line(capsys.readouterr().err)
    assert cloud.read_bytes() == before


# --- 4. checkpoints: cut off, damaged, mismatched; a full disk while saving --------------------------


def test_cut_off_checkpoint_resumes_from_the_previous_one(cache, straight, tmp_path, capsys):
    ref, ref_log = straight
    cfg = TrainConfig(**RUN)
    train(cfg, tmp_path, progress=False, stop_at=3)  # checkpoints at step 2 (-> prev) and at the stop, 3
    ckpt, prev = tmp_path / "checkpoint.pt", tmp_path / PREV_CHECKPOINT
    assert load_checkpoint(ckpt)["step"] == 3 and load_checkpoint(prev)["step"] == 2
    data = ckpt.read_bytes()
    ckpt.write_bytes(data[: len(data) // 2])
    capsys.readouterr()
    train(cfg, tmp_path, progress=False)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"note: {ckpt}: does not load (RuntimeError: ")
    assert err[0].endswith(f"; resuming from {prev} (step 2)")
    _same_run(load_checkpoint(ckpt), ref)
    log = pd.read_csv(tmp_path / "train_log.csv")
    assert list(log["step"]) == [1, 2, 3, 4]
    pd.testing.assert_frame_equal(log.drop(columns="seconds"), ref_log.drop(columns="seconds"))
    # The cut-off file was not moved over the good previous checkpoint.
    assert load_checkpoint(prev)["step"] == 2
    assert not (tmp_path / ".lock").exists()


def test_checkpoint_whose_tensors_do_not_fit_falls_back_too(cache, straight, tmp_path, capsys):
    cfg = TrainConfig(**RUN)
    train(cfg, tmp_path, progress=False, stop_at=3)
    ckpt = tmp_path / "checkpoint.pt"
    state = load_checkpoint(ckpt)
    state["model"]["folding.linears.2.weight"] = state["model"]["folding.linears.2.weight"][:2]
    torch.save(state, ckpt)
    capsys.readouterr()
    train(cfg, tmp_path, progress=False)
    err = capsys.readouterr().err.strip()
    assert err == (f"note: {ckpt}: tensor 'folding.linears.2.weight' has shape (2, 256), its model_config needs "
                   f"(3, 256) (tensors and config disagree); resuming from {tmp_path / PREV_CHECKPOINT} (step 2)")
    _same_run(load_checkpoint(ckpt), straight[0])


def test_no_loadable_checkpoint_is_one_line_naming_it(cache, tmp_path):
    cfg = TrainConfig(**RUN)
    train(cfg, tmp_path, progress=False, stop_at=3)
    ckpt, prev = tmp_path / "checkpoint.pt", tmp_path / PREV_CHECKPOINT
    prev.unlink()
    ckpt.write_bytes(ckpt.read_bytes()[:1000])
    with pytest.raises(DataError, match=f"no {PREV_CHECKPOINT} to fall back to") as e:
        train(cfg, tmp_path, progress=False)
    assert e.value.path == str(ckpt) and e.value.reason.startswith("does not load (")
    shutil.copy(ckpt, prev)
    with pytest.raises(DataError, match=f"; and {PREV_CHECKPOINT}: does not load") as e:
        train(cfg, tmp_path, progress=False)
    assert e.value.path == str(ckpt) and "\n" not in str(e.value)
    assert not (tmp_path / ".lock").exists()


def _full_disk_at(monkeypatch, call: int) -> list[int]:
    """Make the ``call``-th torch.save write half its bytes and then fail with ENOSPC."""
    real, calls = torch.save, [0]

    def save(obj, f, *a, **k):
        calls[0] += 1
        if calls[0] != call:
            return real(obj, f, *a, **k)
        buf = io.BytesIO()
        real(obj, buf, *a, **k)
        f.write(buf.getvalue()[: len(buf.getvalue()) // 2])
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(torch, "save", save)
    return calls


def straight_cli(tmp_path: Path, args: list[str]) -> Path:
    out = tmp_path / "straight_cli"
    assert main([*args, "--out", str(out)]) == 0
    return out / "checkpoint.pt"


def test_full_disk_while_checkpointing_keeps_the_last_one_and_a_rerun_continues(cache, tmp_path, monkeypatch,
                                                                               capsys):
    import vpcnet.data

    monkeypatch.setattr(vpcnet.data, "DataConfig", lambda: TINY)  # the CLI's data, kept tiny
    args = ["train", "--model", "pcn", "--steps", "4", "--val-every", "2", "--ckpt-every", "2", "--threads", "1"]
    run = tmp_path / "run"
    calls = _full_disk_at(monkeypatch, 2)  # the checkpoint of step 4
    assert main([*args, "--out", str(run)]) == 2
    assert calls[0] == 2
    line = _one_error_line(capsys.readouterr().err)
    assert line == (f"error: {run}: No space left on device; the last checkpoint is kept, re-run the same command "
                    "to continue")
    assert load_checkpoint(run / "checkpoint.pt")["step"] == 2
    assert sorted(p.name for p in run.iterdir()) == ["checkpoint.pt", "learning_curve.png", "run.json",
                                                     "train_log.csv", "val_log.csv"]  # no temporary, no lock
    assert main([*args, "--out", str(run)]) == 0  # later saves pass (only the 2nd call failed)
    ref = load_checkpoint(straight_cli(tmp_path, args))
    _same_run(load_checkpoint(run / "checkpoint.pt"), ref)
    assert load_checkpoint(run / PREV_CHECKPOINT)["step"] == 2


def test_weights_whose_config_and_tensors_disagree_are_one_line(tmp_path):
    vpc_config = json.loads(shipped_path("vpcnet").with_suffix(".json").read_text())["model_config"]

    def other_model(state):
        state["model_config"] = json.dumps(vpc_config)

    with pytest.raises(DataError, match="tensor 'tnet.mlp.linears.0.weight' of its model_config is missing"):
        load_model(_damaged_weights(tmp_path, "pcn", other_model))

    def other_width(state):
        cfg = json.loads(state["model_config"])
        cfg["coarse_fc"] = [1024, 1024]  # the file's tensors have 512
        state["model_config"] = json.dumps(cfg)

    with pytest.raises(DataError) as e:
        load_model(_damaged_weights(tmp_path, "pcn", other_width))
    assert e.value.reason == ("tensor 'coarse_mlp.linears.0.weight' has shape (512, 512), its model_config needs "
                              "(1024, 512) (tensors and config disagree)")

    def extra(state):
        state["model"]["stray.weight"] = torch.zeros(3)

    with pytest.raises(DataError, match="tensor 'stray.weight' is not in its model_config"):
        load_model(_damaged_weights(tmp_path, "pcn", extra))


def test_cut_off_log_rows_are_dropped_on_resume(tmp_path):
    path = tmp_path / "train_log.csv"
    path.write_text("step,lr,total\n1,0.1,5.0\n2,0.1,4.0\n3,0.1,3.0\n1")  # the row of step 12, cut off in its step
    truncate_log(path, 2)
    assert path.read_text() == "step,lr,total\n1,0.1,5.0\n2,0.1,4.0\n"
    path.write_text("step,lr,total\n1,0.1,5.0\n2,0.1")  # cut off in a later field
    truncate_log(path, 9)
    assert path.read_text() == "step,lr,total\n1,0.1,5.0\n"
    path.write_text("step,lr,to")  # the header of the first row, cut off: written anew by the next row
    truncate_log(path, 0)
    assert not path.exists()


# --- 5. every numeric option is checked before any work or folder ------------------------------------


@pytest.mark.parametrize("argv, line", [
    (["train", "--steps", "0"], "--steps must be >= 1, got 0"),
    (["train", "--batch", "0"], "--batch must be >= 1, got 0"),
    (["train", "--shapes", "0"], "--shapes must be >= 1, got 0"),
    (["train", "--sim-drives", "-1"], "--sim-drives must be >= 0, got -1"),
    (["train", "--sim-val-drives", "-3"], "--sim-val-drives must be >= 0, got -3"),
    (["train", "--seed", "-1"], "--seed must be >= 0, got -1"),
    (["train", "--threads", "-2"], "--threads must be >= 0, got -2"),
    (["train", "--val-every", "0"], "--val-every must be >= 1, got 0"),
    (["train", "--ckpt-every", "0"], "--ckpt-every must be >= 1, got 0"),
    (["eval", "--shapes", "0"], "--shapes must be >= 1, got 0"),
    (["eval", "--per-shape", "0"], "--per-shape must be >= 1, got 0"),
    (["eval", "--weights", "a.pt,,b.pt"], "--weights 'a.pt,,b.pt': an empty entry in the comma list"),
    (["export", "run/checkpoint.pt", "w.pt", "--bn-batches", "-1"], "--bn-batches must be >= 0, got -1"),
])
def test_bad_numeric_options_are_one_line_before_any_folder(tmp_path, monkeypatch, capsys, argv, line):
    monkeypatch.chdir(tmp_path)
    out = ["--out", "run"] if argv[0] == "train" else []
    assert main([*argv, *out]) == 2
    assert _one_error_line(capsys.readouterr().err) == f"error: {line}"
    assert list(tmp_path.iterdir()) == []


# --- 6. eval writes a folder of the user's own; the weights' JSON only when asked; one run per folder


def test_eval_writes_runs_by_default_and_weights_json_only_when_asked(cache, tmp_path, monkeypatch, capsys):
    import vpcnet.data

    monkeypatch.setattr(vpcnet.data, "DataConfig", lambda: TINY)
    monkeypatch.chdir(tmp_path)
    assert main(["eval", "--shapes", "1"]) == 0  # every shipped network
    out = tmp_path / "runs" / "vpcnet_eval"
    assert sorted(p.name for p in out.iterdir()) == ["per_shape.csv", "provenance.json", "table.csv", "table.md"]
    per, table = pd.read_csv(out / "per_shape.csv"), pd.read_csv(out / "table.csv")
    assert set(per["model"]) == {"vpcnet_cpu", "pcn_cpu", "stn_cpu", "stn_pfe_cpu", "topnet_cpu", "3depn_cpu"}
    means = per.groupby("model")[["cd_l1", "emd"]].mean()
    alls = table[table["kind"] == "all"].set_index("model")
    np.testing.assert_allclose(alls.loc[means.index, ["cd_l1", "emd"]], means, rtol=1e-12)
    # Each network's own budget, from the JSON shipped beside it, in the provenance and in table.md.
    training = json.loads((out / "provenance.json").read_text())["config"]["training"]
    for name, budget in training.items():
        meta = json.loads((WEIGHTS_DIR / f"{name}.json").read_text())
        assert budget["steps"] == meta["train_config"]["steps"] and budget["batch"] == meta["train_config"]["batch"]
        assert budget["recipe"] in ("paper", "budget") and budget["seconds"] == meta["training_seconds"]
        assert f"{budget['steps']:,} steps x batch {budget['batch']}, recipe {budget['recipe']}" in (
            out / "table.md").read_text()

    # Copies of two shipped networks: their JSON changes with --update-weights-json only.
    for name in ("pcn_cpu", "topnet_cpu"):
        for suffix in (".pt", ".json"):
            shutil.copy(WEIGHTS_DIR / f"{name}{suffix}", tmp_path / f"{name}{suffix}")
    weights = f"{tmp_path / 'pcn_cpu.pt'},{tmp_path / 'topnet_cpu.pt'}"
    before = (tmp_path / "pcn_cpu.json").read_bytes()
    assert main(["eval", "--shapes", "1", "--weights", weights, "--out", "mine"]) == 0
    assert (tmp_path / "pcn_cpu.json").read_bytes() == before
    assert main(["eval", "--shapes", "1", "--weights", weights, "--out", "mine", "--update-weights-json"]) == 0
    table = pd.read_csv(tmp_path / "mine" / "table.csv")
    for name in ("pcn_cpu", "topnet_cpu"):
        meta = json.loads((tmp_path / f"{name}.json").read_text())
        row = table[(table["model"] == name) & (table["kind"] == "all")].iloc[0]
        assert meta["test_metrics"]["all"] == {**{k: pytest.approx(float(row[k]), rel=1e-12)
                                                  for k in ("cd_l1", "cd_l2", "emd", "fidelity")}, "partials": 2}
        assert meta["test_metrics_table"] == str(Path("mine") / "table.md")
    capsys.readouterr()


def test_eval_and_train_take_the_folder_lock(cache, tmp_path, monkeypatch, capsys):
    import socket

    for sub, what in (("ev", "vpcnet eval"), ("tr", "vpcnet train")):  # a live holder's lock, as run_lock writes it
        (tmp_path / sub).mkdir()
        (tmp_path / sub / ".lock").write_text(json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                                                          "what": what}))
    assert main(["eval", "--weights", str(shipped_path("pcn")), "--out", str(tmp_path / "ev")]) == 2
    assert "another vpcnet eval" in _one_error_line(capsys.readouterr().err)
    with pytest.raises(DataError, match="another vpcnet train"):
        train(TrainConfig(**RUN), tmp_path / "tr", progress=False)
    assert sorted(p.name for p in (tmp_path / "ev").iterdir()) == [".lock"]
    assert sorted(p.name for p in (tmp_path / "tr").iterdir()) == [".lock"]


# --- 8. writes are atomic: a full disk leaves the old file -------------------------------------------


def test_full_disk_during_export_leaves_the_old_weights(cache, tmp_path, monkeypatch, capsys):
    run = tmp_path / "run"
    train(TrainConfig(**{**RUN, "steps": 1, "val_every": 1, "ckpt_every": 1}), run, progress=False)
    target = tmp_path / "w.pt"
    target.write_bytes(b"old weights")
    _full_disk_at(monkeypatch, 1)
    assert main(["export", str(run / "checkpoint.pt"), str(target), "--bn-batches", "0"]) == 2
    assert _one_error_line(capsys.readouterr().err) == f"error: {target}: cannot write: No space left on device"
    assert target.read_bytes() == b"old weights" and sorted(p.name for p in tmp_path.iterdir()) == ["run", "w.pt"]


def test_full_disk_during_eval_keeps_whole_files_and_a_rerun_matches(cache, tmp_path, monkeypatch, capsys):
    import kitti_io.atomic
    import vpcnet.data

    monkeypatch.setattr(vpcnet.data, "DataConfig", lambda: TINY)
    args = ["eval", "--shapes", "2", "--weights", str(shipped_path("pcn"))]
    assert main([*args, "--out", str(tmp_path / "clean")]) == 0
    real = kitti_io.atomic.atomic_write_text

    def full(path, text):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(kitti_io.atomic, "atomic_write_text", full)  # provenance.json and table.md
    out = tmp_path / "hit"
    assert main([*args, "--out", str(out)]) == 2
    assert _one_error_line(capsys.readouterr().err) == f"error: {out}: cannot write: No space left on device"
    assert sorted(p.name for p in out.iterdir()) == ["per_shape.csv", "table.csv"]  # whole, no temporaries
    monkeypatch.setattr(kitti_io.atomic, "atomic_write_text", real)
    assert main([*args, "--out", str(out)]) == 0
    for name in ("per_shape.csv", "table.csv"):
        assert (out / name).read_bytes() == (tmp_path / "clean" / name).read_bytes()


def test_train_passes_the_drive_options_into_the_data_config(tmp_path, monkeypatch):
    import vpcnet.train as train_module

    seen = {}

    def fake_train(cfg, out, **kw):
        seen["cfg"] = cfg
        return Path(out) / "checkpoint.pt"

    monkeypatch.setattr(train_module, "train", fake_train)
    monkeypatch.setattr(train_module, "init_distributed", lambda: None)
    assert main(["train", "--sim-drives", "3", "--sim-val-drives", "1", "--shapes", "5",
                 "--out", str(tmp_path / "run")]) == 0
    data = seen["cfg"].data
    assert (data.sim_drives, data.sim_val_drives, data.n_train) == (3, 1, 5)
    assert data.drives("train") == 3 and data.drives("test") == 0
