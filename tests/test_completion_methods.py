"""Completion methods through one protocol: the shipped network and template, files:DIR and Python plugins.

The reference for the outside methods is the template car: a plugin, or files, that give the template's
canonical shape must register exactly as ``--model template`` does, since every method goes through the
same canonical-frame adapter (harness.completion.completer.Completer).
"""
import json
import sys
import textwrap

import numpy as np
import pandas as pd
import pytest
import torch

from harness.cli import main
from harness.completion.completer import make_completer
from harness.completion.template import place_template, template_canonical
from kitti_io.boxes import Box
from kitti_io.canonical import from_canonical

SEQ = ["--seq", "tracking_0003"]


def _template_canonical(box: Box) -> np.ndarray:
    """The template car stretched to ``box``, canonical frame, computed here from the template's definition."""
    return template_canonical(1024) * np.array([1.0, box.h / box.l, box.w / box.l])


def _args(root, out, *more):
    return ["registration", *SEQ, "--kitti-root", str(root), "--no-figures", "--quiet", "--out", str(out), *more]


def _crops(root):
    """The crops ``harness registration`` completes (>= 3 points): (frame, track_id, points, box)."""
    from harness.inputs.crops import load_crops
    from kitti_io.sequences import open_sequence

    cs = load_crops(open_sequence("tracking_0003", root), None, ("Car",), 1, False)
    return [(f, t, c.points, c.box) for (f, t), c in sorted(cs.crops.items()) if len(c.points) >= 3]


def _digest(points) -> str:
    import hashlib

    xyz = np.asarray(points)[:, :3].astype(np.float32)
    xyz[xyz == 0] = 0.0  # a -0.0 of a scan is the same point
    return hashlib.sha256(xyz.tobytes()).hexdigest()[:40]


def test_the_crop_digest_is_of_the_float32_points_and_signless_zeros():
    from harness.completion.methods import crop_digest

    p = np.array([[1.5, -0.0, 2.0e-9], [3.0, 0.25, -7.0]])
    assert crop_digest(p) == _digest(p) == crop_digest(np.abs(p) * np.sign(p + 1e-300))
    assert crop_digest(p) == crop_digest(np.hstack([p, np.ones((2, 1))]))  # intensity left out
    assert crop_digest(p) != crop_digest(p[::-1])


def _export_like(folder, crops, frame="canonical", drop=(), digest=True):
    """What harness export leaves for an outside method, made by hand: crops.csv (id, n_points, box, the
    digest of the points) and, as the outside method's output, the template's shape per crop as ``<id>.npy``."""
    folder.mkdir(parents=True, exist_ok=True)
    rows = []
    for f, t, pts, box in crops:
        cid = f"frame_{f}_car_{t}"
        rows.append({"id": cid, "seq": "tracking_0003", "frame": f, "track_id": t, "n_points": len(pts),
                     **dict(zip("x y z l w h yaw".split(), box.as_array())),
                     **({"crop_sha256": _digest(pts)} if digest else {})})
        q = _template_canonical(box)
        if cid not in drop:
            np.save(folder / f"{cid}.npy", from_canonical(q, box) if frame == "sensor" else q)
    pd.DataFrame(rows).to_csv(folder / "crops.csv", index=False)
    if frame != "canonical":
        (folder / "completions.json").write_text(json.dumps({"frame": frame}))
    return folder


def test_the_shipped_network_and_template_give_what_they_gave_before(tiny_tracking):
    from vpcnet.complete import complete_crops
    from vpcnet.zoo import build_model, config_for

    torch.manual_seed(0)
    model = build_model(config_for("pcn", "cpu")).eval()
    crops = [(pts, box) for _, _, pts, box in _crops(tiny_tracking)]
    net = make_completer("pcn", model).complete(crops)
    ref = complete_crops(model, crops)
    assert all(np.array_equal(a, b) for a, b in zip(net, ref))
    tmpl = make_completer("template").complete(crops)
    assert all(np.array_equal(a, place_template(box, template_canonical(1024))) for a, (_, box) in zip(tmpl, crops))


def test_files_in_the_canonical_or_the_sensor_frame_register_as_the_template(tiny_tracking, tmp_path):
    crops = _crops(tiny_tracking)
    assert [(f, t, len(p)) for f, t, p, _ in crops] == [(0, 7, 5), (1, 7, 3)]
    assert main(_args(tiny_tracking, tmp_path / "template", "--model", "template")) == 0
    ref = pd.read_csv(tmp_path / "template" / "pairs.csv")
    canon = _export_like(tmp_path / "canon", crops)
    assert main(_args(tiny_tracking, tmp_path / "files", "--model", f"files:{canon}")) == 0
    assert (tmp_path / "files" / "pairs.csv").read_bytes() == (tmp_path / "template" / "pairs.csv").read_bytes()
    summary = json.loads((tmp_path / "files" / "summary.json").read_text())
    assert summary["weights"]["name"] == "files:canon" and summary["weights"]["path"] == str(canon)
    # Without the digest column the crops are told apart by box and point count (this car stands still:
    # both frames have the same box).
    by_box = _export_like(tmp_path / "by_box", crops, digest=False)
    assert main(_args(tiny_tracking, tmp_path / "files_by_box", "--model", f"files:{by_box}")) == 0
    assert (tmp_path / "files_by_box" / "pairs.csv").read_bytes() == (tmp_path / "template" / "pairs.csv").read_bytes()
    sensor = _export_like(tmp_path / "sensor", crops, frame="sensor")
    assert main(_args(tiny_tracking, tmp_path / "files_sensor", "--model", f"files:{sensor}")) == 0
    got = pd.read_csv(tmp_path / "files_sensor" / "pairs.csv")
    err = [c for c in ref.columns if c.startswith(("rot_err", "trans_err"))]
    assert np.allclose(got[err].to_numpy(float), ref[err].to_numpy(float), atol=1e-9, equal_nan=True)


def test_files_are_refused_with_one_line(tiny_tracking, tmp_path, capsys):
    crops = _crops(tiny_tracking)

    def run(folder, name):
        rc = main(_args(tiny_tracking, tmp_path / name, "--model", f"files:{folder}"))
        return rc, capsys.readouterr().err.strip().splitlines()

    part = _export_like(tmp_path / "part", crops, drop=("frame_1_car_7",))
    assert run(part, "o1") == (2, [f"error: {part}: 1 of 2 completions missing (frame_1_car_7); complete every "
                                   "exported crop, or export only the frames that were completed"])
    bad = _export_like(tmp_path / "nan", crops)
    q = np.load(bad / "frame_0_car_7.npy")
    q[3] = np.nan
    np.save(bad / "frame_0_car_7.npy", q)
    assert run(bad, "o2") == (2, [f"error: {bad / 'frame_0_car_7.npy'}: completion holds NaN or inf (1 points)"])
    np.save(bad / "frame_0_car_7.npy", np.zeros((0, 3)))
    assert run(bad, "o3") == (2, [f"error: {bad / 'frame_0_car_7.npy'}: empty completion"])
    (tmp_path / "bare").mkdir()
    rc, err = run(tmp_path / "bare", "o4")
    assert rc == 2 and err == [f"error: {tmp_path / 'bare' / 'crops.csv'}: no crops table of harness export: put "
                               "completions.json with {\"export\": \"<export folder>\"} into the completions folder"]
    assert run(tmp_path / "nowhere", "o5") == (2, [f"error: {tmp_path / 'nowhere'}: no such folder of completions "
                                                   "(--model files:DIR)"])
    moved = _export_like(tmp_path / "moved", crops)
    table = pd.read_csv(moved / "crops.csv")
    table["x"] += 0.2  # completions made in other boxes (noisy ones, say)
    table.to_csv(moved / "crops.csv", index=False)
    assert run(moved, "o6") == (2, [f"error: {moved}: crop frame_0_car_7 was exported in another box than this "
                                    "run completes it in: evaluate with the export's --box-source "
                                    "(and noise settings)"])
    for name in ("o1", "o2", "o3", "o4", "o5", "o6"):
        assert not (tmp_path / name / "pairs.csv").exists()


PLUGIN = '''
import numpy as np
from harness.completion.template import template_canonical


class Stretched:
    """The template car, as an outside method would give it: canonical frame in, canonical frame out."""

    name = "stretched-template"
    fingerprint = "stretched-template-v1"

    def complete(self, clouds, boxes):
        return [template_canonical(1024) * np.array([1.0, b.h / b.l, b.w / b.l]) for b in boxes]


def factory():
    return Stretched()


def broken():
    raise RuntimeError("no weights here")


def not_a_method():
    return 42


class Bad:
    name = "bad"

    def __init__(self, what):
        self.what = what

    def complete(self, clouds, boxes):
        if self.what == "raise":
            raise ValueError("out of memory")
        if self.what == "count":
            return [np.zeros((10, 3))]
        return [np.zeros((10, 2)) for _ in clouds]


def raises():
    return Bad("raise")


def short():
    return Bad("count")


def flat():
    return Bad("shape")
'''


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    (tmp_path / "my_method.py").write_text(textwrap.dedent(PLUGIN))
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "my_method"
    sys.modules.pop("my_method", None)


def test_a_plugin_registers_as_the_template(tiny_tracking, tmp_path, plugin):
    assert main(_args(tiny_tracking, tmp_path / "template", "--model", "template")) == 0
    assert main(_args(tiny_tracking, tmp_path / "plugin", "--model", f"{plugin}:factory")) == 0
    assert (tmp_path / "plugin" / "pairs.csv").read_bytes() == (tmp_path / "template" / "pairs.csv").read_bytes()
    summary = json.loads((tmp_path / "plugin" / "summary.json").read_text())
    assert summary["weights"] == {"name": "stretched-template", "path": None, "sha256": "stretched-template-v1"}


def test_an_installed_plugin_is_found_by_its_entry_point_name(tiny_tracking, tmp_path, plugin, monkeypatch):
    import importlib

    import harness.completion.methods as cm

    class EntryPoint:
        name, value = "stretched", f"{plugin}:factory"

        def load(self):
            return importlib.import_module(plugin).factory

    monkeypatch.setattr(cm, "entry_point_names", lambda: {"stretched": EntryPoint()})
    import harness.completion.completer

    monkeypatch.setattr(harness.completion.completer, "entry_point_names", cm.entry_point_names)
    assert main(_args(tiny_tracking, tmp_path / "template", "--model", "template")) == 0
    assert main(_args(tiny_tracking, tmp_path / "ep", "--model", "stretched")) == 0
    assert (tmp_path / "ep" / "pairs.csv").read_bytes() == (tmp_path / "template" / "pairs.csv").read_bytes()


@pytest.mark.parametrize("spec, line", [
    ("no_such_module_xyz:factory", "error: --model no_such_module_xyz:factory: cannot import no_such_module_xyz "
                                   "(ModuleNotFoundError: No module named 'no_such_module_xyz')"),
    ("my_method:nothing", "error: --model my_method:nothing: my_method has no nothing"),
    ("my_method:broken", "error: --model my_method:broken: the factory raised RuntimeError: no weights here"),
    ("my_method:not_a_method", "error: --model my_method:not_a_method: the factory returned int, which has no name "
                               "and complete(clouds, boxes) (harness.completion.methods.CompletionMethod)"),
    ("my_method:raises", "error: --model my_method:raises: complete() raised ValueError: out of memory (on 2 crops)"),
    ("my_method:short", "error: --model my_method:short: complete() returned 1 completions for 2 crops"),
    ("my_method:flat", "error: --model my_method:flat: completion 0 has shape (10, 2); need (M, 3), M >= 1"),
])
def test_a_plugin_that_fails_is_one_line_and_nothing_is_written(tiny_tracking, tmp_path, plugin, capsys, spec, line):
    assert main(_args(tiny_tracking, tmp_path / "o", "--model", spec)) == 2
    assert capsys.readouterr().err.strip().splitlines() == [line]
    assert not (tmp_path / "o" / "pairs.csv").exists()


def test_weights_are_refused_for_files_and_plugins(tiny_tracking, tmp_path, plugin, capsys):
    assert main(_args(tiny_tracking, tmp_path / "o", "--model", f"{plugin}:factory", "--weights", "w.pt")) == 2
    assert capsys.readouterr().err.strip() == (f"error: w.pt: --weights does not apply to --model {plugin}:factory "
                                               "(not a network of vpcnet)")
    assert main(_args(tiny_tracking, tmp_path / "o", "--model", "bogus")) == 2
    assert "unknown --model 'bogus'; choose one of" in capsys.readouterr().err


def test_the_mirror_method_as_files_of_an_export_and_as_a_plugin_gives_the_same_registration(tiny_tracking, tmp_path,
                                                                                              monkeypatch):
    """The README's worked example: export, complete outside (scripts/mirror_completion.py reads only the
    exported files), evaluate the files; and the same method as a plugin."""
    import importlib
    from pathlib import Path

    scripts = Path(__file__).resolve().parents[1] / "scripts"
    monkeypatch.syspath_prepend(str(scripts))
    mirror = importlib.import_module("mirror_completion")
    export = tmp_path / "export"
    assert main(["export", *SEQ, "--kitti-root", str(tiny_tracking), "--out", str(export)]) == 0
    assert mirror.complete_export(export, export / "mirror") == 2
    for f, t, pts, box in _crops(tiny_tracking):  # the file is the crop and its reflection, canonical frame
        q = np.load(export / "mirror" / f"frame_{f}_car_{t}.npy")
        from kitti_io.canonical import to_canonical

        c = to_canonical(pts, box)
        assert q.shape == (2 * len(pts), 3) and np.allclose(q, np.vstack([c, c * [1, 1, -1]]), atol=1e-6)
    assert main(_args(tiny_tracking, tmp_path / "files", "--model", f"files:{export / 'mirror'}")) == 0
    assert main(_args(tiny_tracking, tmp_path / "plugin", "--model", "mirror_completion:factory")) == 0
    a, b = (pd.read_csv(tmp_path / n / "pairs.csv") for n in ("files", "plugin"))
    err = [c for c in a.columns if c.startswith(("rot_err", "trans_err"))]
    assert a[err].notna().any().any()
    assert np.allclose(a[err].to_numpy(float), b[err].to_numpy(float), atol=1e-6, equal_nan=True)
    sys.modules.pop("mirror_completion", None)


def test_files_and_the_plugin_agree_on_real_crops(kitti_sample, tmp_path, monkeypatch):
    """On the real sample (frame 113 holds a crop with a coordinate of -0.0 and ones near 0, where a
    canonical round trip does not give the scanned float32 back): every crop is found by its digest."""
    import importlib
    from pathlib import Path

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "scripts"))
    mirror = importlib.import_module("mirror_completion")
    seq = ["--seq", "tracking_0000", "--kitti-root", str(kitti_sample), "--frames", "112-116"]
    assert main(["export", *seq, "--quiet", "--out", str(tmp_path / "x")]) == 0
    assert (mirror.complete_export(tmp_path / "x", tmp_path / "x" / "mirror")
            == len(pd.read_csv(tmp_path / "x" / "crops.csv")))
    run = ["registration", *seq, "--quiet", "--no-figures"]
    assert main([*run, "--model", f"files:{tmp_path / 'x' / 'mirror'}", "--out", str(tmp_path / "files")]) == 0
    assert main([*run, "--model", "mirror_completion:factory", "--out", str(tmp_path / "plugin")]) == 0
    a, b = (pd.read_csv(tmp_path / n / "pairs.csv") for n in ("files", "plugin"))
    err = [c for c in a.columns if c.startswith(("rot_err", "trans_err"))]
    assert (len(a) > 5 and a[err].notna().all().all()
            and np.allclose(a[err].to_numpy(float), b[err].to_numpy(float), atol=1e-6, equal_nan=True))
    sys.modules.pop("mirror_completion", None)


def test_files_and_plugins_work_in_the_multi_model_commands(tiny_tracking, tmp_path, plugin):
    """shape and pose keep each model's finished rows in a file named after it: a files:DIR path or a
    plugin spec must not become folders (harness.runs.run_folder.rows_stem)."""
    from harness.runs.run_folder import rows_stem

    canon = _export_like(tmp_path / "canon", _crops(tiny_tracking))
    models = f"files:{canon},{plugin}:factory,template"
    for command, more in (("shape", ["--no-mmd"]), ("pose", ["--box-source", "gt"])):
        out = tmp_path / command
        assert main([command, *SEQ, "--kitti-root", str(tiny_tracking), "--model", models, "--quiet",
                     "--out", str(out), *more]) == 0, command
        table = pd.read_csv(out / f"{command}.csv")
        assert {f"files:{canon}", f"{plugin}:factory", "template"} <= set(table["model"]), command
        stems = sorted(p.stem for p in (out / ".rows").glob("*.csv"))
        assert rows_stem(f"files:{canon}") in stems and rows_stem(f"{plugin}:factory") in stems, stems
    assert rows_stem("template") == "template" and rows_stem("other half") == "other_half"
    assert "/" not in rows_stem(f"files:{canon}") and rows_stem("files:a/b") != rows_stem("files:a_b")


def test_own_weights_complete_as_the_same_network_loaded_by_hand(tiny_tracking, tmp_path):
    """NAME@WEIGHTS is network NAME with that file: its completions are those of the model the file holds."""
    from vpcnet.complete import complete_crops
    from vpcnet.weights import load_model, save_weights
    from vpcnet.zoo import build_model, config_for

    torch.manual_seed(3)
    path = save_weights(build_model(config_for("pcn", "cpu")).eval(), tmp_path / "mine.pt", "pcn_mine")
    crops = [(pts, box) for _, _, pts, box in _crops(tiny_tracking)]
    own = make_completer(f"pcn@{path}")
    assert own.info["sha256"] == load_model(path)[1]["sha256"] != make_completer("pcn").info["sha256"]
    ref = complete_crops(load_model(path)[0].eval(), crops)
    assert all(np.array_equal(a, b) for a, b in zip(own.complete(crops), ref))


@pytest.mark.parametrize("spec, line", [
    ("pcn@{tmp}/none.pt", "error: {tmp}/none.pt: "),
    ("template@w.pt", "error: unknown --model 'template@w.pt'; choose one of"),
])
def test_bad_own_weights_are_one_line(tiny_tracking, tmp_path, capsys, spec, line):
    assert main(_args(tiny_tracking, tmp_path / "o", "--model", spec.format(tmp=tmp_path))) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(line.format(tmp=tmp_path)), err
