"""``vpcnet``: train, evaluate, export and run the completion network.

  vpcnet train    --model vpcnet|pcn|stn|stn_pfe|topnet|3depn --preset cpu|paper --steps N --out RUN [--shapes N]
  vpcnet export   RUN/checkpoint.pt OUT.pt [--name NAME]      fp16 weights + JSON beside them
  vpcnet eval     [--weights A.pt,B.pt] [--out runs/vpcnet_eval] [--shapes 200] [--per-shape 2] [--update-weights-json]
  vpcnet complete IN OUT [--box cx,cy,cz,l,w,h,yaw] [--weights W]

``complete`` reads and writes PCD, PLY or NPY. With ``--box`` (centre, sizes and yaw in IN's frame, as
in crops.csv) IN is canonicalised by the box and the completion mapped back; without it, IN is taken
to be in the canonical frame already (as PCN's and ShapeNet's partial scans are). Points of IN with a
NaN or inf coordinate are dropped and counted (a note on stderr), as kitti_io does for scans; fewer
than :data:`vpcnet.complete.MIN_POINTS` (3) points left is refused. Bad input (a file, an option)
prints one line and exits with code 2 before any work; ``--debug`` shows the traceback. Nothing writes
into the repository unless asked: ``eval`` writes to ``runs/vpcnet_eval`` and changes the weights' JSON
only with ``--update-weights-json`` (``scripts/regenerate_results.sh vpcnet-eval`` passes both).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from kitti_io.errors import DataError, run_command

POINT_OUTPUTS = (".pcd", ".ply", ".npy")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vpcnet", description=__doc__.split("\n")[0])
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = parser.add_subparsers(dest="command", required=True)

    def add(name: str, text: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=text, description=text)

    p = add("train", "train a completion network on the procedural training split, or resume a run")
    p.add_argument("--model", default="vpcnet",
                   help="network: vpcnet, pcn, stn, stn_pfe, topnet or 3depn (default %(default)s)")
    p.add_argument("--preset", default="cpu", help="layer sizes: cpu or paper (default %(default)s)")
    p.add_argument("--steps", type=int, default=6000,
                   help="optimiser steps, >= 1; the lr and Chamfer-weight schedules scale to it (default %(default)s; "
                        "the shipped cpu weights were trained with 3000)")
    p.add_argument("--batch", type=int, default=8,
                   help="training samples per step and process, >= 1 (default %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of initialisation and batches, >= 0 (default %(default)s)")
    p.add_argument("--shapes", type=int, default=None,
                   help="procedural training shapes, >= 1 (default: DataConfig's 1600)")
    p.add_argument("--threads", type=int, default=0, help="torch threads, >= 0 (default %(default)s: torch's default)")
    p.add_argument("--device", default="auto",
                   help="cpu, cuda or cuda:N (default auto: the GPU of torchrun's LOCAL_RANK when CUDA is there)")
    p.add_argument("--val-every", type=int, default=250,
                   help="validate every this many steps, >= 1 (default %(default)s)")
    p.add_argument("--ckpt-every", type=int, default=250,
                   help="checkpoint every this many steps, >= 1 (default %(default)s; also at the end)")
    p.add_argument("--out", required=True,
                   help="run folder: checkpoint, logs, learning curve (a re-run continues from its checkpoint)")

    p = add("export", "checkpoint -> shipped weights (fp16) with a JSON of provenance beside them")
    p.add_argument("checkpoint", help="training checkpoint (RUN/checkpoint.pt)")
    p.add_argument("out", help="weights file to write (.pt); the JSON goes beside it with the same stem")
    p.add_argument("--name", default=None, help="name stored in the weights (default: <model>_<preset>)")
    p.add_argument("--bn-batches", type=int, default=200,
                   help="re-estimate batch-norm statistics over this many training batches, >= 0 "
                        "(default %(default)s; 0 keeps them)")

    p = add("eval", "test-split metrics of completion networks (the paper's Tables 1 and 2)")
    p.add_argument("--weights", default=None,
                   help="comma-separated weights files (default: every shipped network in vpcnet/weights/)")
    p.add_argument("--shapes", type=int, default=200, help="test shapes, >= 1 (default %(default)s)")
    p.add_argument("--per-shape", type=int, default=2,
                   help="partials per test shape, LiDAR and depth in turn, >= 1 (default %(default)s)")
    p.add_argument("--out", default="runs/vpcnet_eval",
                   help="output folder for per_shape.csv, table.csv, table.md, provenance.json (default %(default)s)")
    p.add_argument("--update-weights-json", action="store_true",
                   help="also write the test metrics into the JSON beside each weights file (off by default: "
                        "the shipped JSON files are tracked)")

    p = add("complete", "complete one point cloud (PCD, PLY or NPY) with a network")
    p.add_argument("input", help="partial cloud (.pcd, .ply, .npy or .bin), metres or canonical units")
    p.add_argument("output", help="completion to write (.pcd, .ply or .npy), in IN's frame")
    p.add_argument("--box", default=None,
                   help="cx,cy,cz,l,w,h,yaw of the vehicle's box in IN's frame: centre and sizes in IN's units "
                        "(metres), l, w, h > 0, yaw in radians (default: IN is already canonical)")
    p.add_argument("--weights", default=None, help="weights file (default: vpcnet/weights/vpcnet_cpu.pt)")
    return parser


def _check_ints(args, bounds: dict[str, int]) -> None:
    """One line naming the first integer option below its bound (None: not given, allowed)."""
    for name, lo in bounds.items():
        v = getattr(args, name)
        if v is not None and v < lo:
            raise DataError(None, f"--{name.replace('_', '-')} must be >= {lo}, got {v}")


def _parse_box(text: str):
    """``--box cx,cy,cz,l,w,h,yaw`` -> Box; 7 finite numbers with positive sizes, or a one-line DataError."""
    import math

    from kitti_io.boxes import Box

    try:
        v = [float(x) for x in text.split(",")]
        if len(v) != 7:
            raise ValueError
    except ValueError:
        raise DataError(None, f"--box '{text}': expected 7 numbers cx,cy,cz,l,w,h,yaw") from None
    if not all(math.isfinite(x) for x in v):
        raise DataError(None, f"--box '{text}': every number must be finite (no nan or inf)")
    if min(v[3:6]) <= 0:
        raise DataError(None, f"--box '{text}': sizes l, w, h must be positive")
    return Box.from_center(v[:3], *v[3:])


def cmd_train(args) -> int:
    from dataclasses import replace

    from kitti_io.provenance import command_line

    from .data import DataConfig
    from .zoo import model_names, preset_names
    from .train import TrainConfig, train

    if args.model not in model_names:
        raise DataError(None, f"unknown --model '{args.model}'; choose one of {', '.join(model_names)}")
    if args.preset not in preset_names:
        raise DataError(None, f"unknown --preset '{args.preset}'; choose one of {', '.join(preset_names)}")
    _check_ints(args, {"steps": 1, "batch": 1, "seed": 0, "shapes": 1, "threads": 0, "val_every": 1, "ckpt_every": 1})
    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise DataError(args.out, "--out exists and is not a folder")
    data = DataConfig() if args.shapes is None else replace(DataConfig(), n_train=args.shapes)
    cfg = TrainConfig(model=args.model, preset=args.preset, steps=args.steps, batch=args.batch, seed=args.seed,
                      threads=args.threads, val_every=args.val_every, ckpt_every=args.ckpt_every, data=data)
    from .train import resolve_device

    try:
        device = resolve_device(args.device)
        if device.type == "cuda" and not __import__("torch").cuda.is_available():
            raise RuntimeError
    except RuntimeError:
        raise DataError(None, f"--device '{args.device}': not a usable device here (cpu, cuda, cuda:N or auto)") from None
    _init_distributed()
    try:
        ckpt = train(cfg, args.out, command=command_line(), device=device)
    except ValueError as e:
        raise DataError(args.out, str(e)) from None
    except OSError as e:  # a full disk, a folder that went away: the checkpoint written last is whole
        raise DataError(e.filename or args.out, f"{e.strerror or e}; the last checkpoint is kept, re-run the same "
                                                "command to continue") from None
    print(f"checkpoint: {ckpt}")
    return 0


def _init_distributed() -> None:
    import os

    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        import torch

        if torch.cuda.is_available():  # one GPU per process, picked by torchrun's LOCAL_RANK
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")) % torch.cuda.device_count())
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        torch.distributed.init_process_group(backend=backend)


def cmd_export(args) -> int:
    import pandas as pd
    import torch

    from kitti_io.atomic import atomic_write_json
    from kitti_io.provenance import command_line, file_sha256

    from .data import load_split
    from .train import TrainConfig, load_checkpoint, recalibrate_batchnorm
    from .weights import load_model, save_weights

    _check_ints(args, {"bn_batches": 0})
    if Path(args.out).resolve() == Path(args.checkpoint).resolve():
        raise DataError(args.out, "is the checkpoint itself; write the weights to another file")
    model, info = load_model(args.checkpoint)
    state = load_checkpoint(args.checkpoint)
    if "train_config" not in state or "step" not in state:
        raise DataError(args.checkpoint, "a weights file, not a training checkpoint (no train_config); "
                                         "export reads RUN/checkpoint.pt of vpcnet train")
    cfg = TrainConfig.from_dict(json.loads(state["train_config"]))
    name = args.name or f"{cfg.model}_{cfg.preset}"
    has_bn = any(isinstance(m, torch.nn.modules.batchnorm._BatchNorm) for m in model.modules())
    if args.bn_batches > 0 and has_bn:
        recalibrate_batchnorm(model, load_split(cfg.data, "train"), cfg, args.bn_batches)
    try:
        out = save_weights(model, args.out, name)
    except OSError as e:
        raise DataError(args.out, f"cannot write: {e.strerror or e}") from None
    run = Path(args.checkpoint).parent
    meta = {"name": name, "model": cfg.model, "preset": cfg.preset, "steps": int(state["step"]),
            "train_config": cfg.to_dict(), "model_config": info["model_config"],
            "checkpoint_sha256": info["sha256"], "weights_sha256": file_sha256(out), "storage": "float16",
            "bn_recalibration": ({"batches": args.bn_batches, "seed": 777, "split": "train"}
                                 if args.bn_batches > 0 and has_bn else None),
            "export_command": command_line()}
    if (run / "run.json").is_file():
        r = json.loads((run / "run.json").read_text())
        meta["training_command"] = r.get("command")
        meta["training_versions"] = r.get("versions")
    if (run / "train_log.csv").is_file():
        meta["training_seconds"] = float(pd.read_csv(run / "train_log.csv")["seconds"].iloc[-1])
    if (run / "val_log.csv").is_file():
        meta["final_validation"] = pd.read_csv(run / "val_log.csv").iloc[-1].to_dict()
    try:
        atomic_write_json(Path(out).with_suffix(".json"), meta)
    except OSError as e:
        raise DataError(Path(out).with_suffix(".json"), f"cannot write: {e.strerror or e}") from None
    print(f"{out} ({Path(out).stat().st_size / 1e6:.1f} MB)")
    return 0


def cmd_eval(args) -> int:
    from kitti_io.atomic import atomic_to_csv, atomic_write_json, atomic_write_text
    from kitti_io.provenance import provenance, provenance_markdown
    from kitti_io.runlock import run_lock

    from .data import DataConfig, load_split
    from .evaluate import evaluate_model, pick_partials, summary_table
    from .weights import load_model, shipped_weights

    _check_ints(args, {"shapes": 1, "per_shape": 1})
    paths = args.weights.split(",") if args.weights is not None else [str(p) for p in shipped_weights()]
    if not all(p.strip() for p in paths):
        raise DataError(None, f"--weights '{args.weights}': an empty entry in the comma list")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise DataError(out, "--out exists and is not a folder")
    models = [load_model(p.strip()) for p in paths]  # bad weights fail before any work
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise DataError(out, f"cannot create the output folder ({e.strerror})") from None
    with run_lock(out, "vpcnet eval"):
        test = load_split(DataConfig(), "test")
        idx = pick_partials(test, args.shapes, args.per_shape)
        import pandas as pd

        per = pd.concat([evaluate_model(m, info["name"], test, idx) for m, info in models], ignore_index=True)
        table = summary_table(per)
        prov = provenance({"shapes": args.shapes, "per_shape": args.per_shape, "test_split_seeds": "20000000 + i",
                           "weights": {i["name"]: i["sha256"] for _, i in models}})
        md = ["# Completion on the held-out test split (procedural vehicles)", "",
              f"{len(idx)} partials of {min(args.shapes, len(test.gt))} test shapes, canonical frame (car length 1).",
              "CD-L1 and CD-L2 x10^3 (against 16,384 ground-truth points), EMD x10^2 (exact assignment against the",
              "ground truth subsampled to the output size), Fidelity x10^3 (input to nearest output point).", "",
              table.round(3).to_markdown(index=False), "", "Weights:",
              *[f"- {i['name']}: `{i['path']}` sha256 {i['sha256'][:16]}" for _, i in models]]
        try:
            atomic_to_csv(per, out / "per_shape.csv")
            atomic_to_csv(table, out / "table.csv")
            atomic_write_json(out / "provenance.json", prov)
            atomic_write_text(out / "table.md", "\n".join(md) + "\n" + provenance_markdown(prov))
            if args.update_weights_json:
                _record_test_metrics(models, table, prov, out)
        except OSError as e:
            raise DataError(e.filename or out, f"cannot write: {e.strerror or e}") from None
    print("\n".join(md))
    return 0


def _record_test_metrics(models, table, prov: dict, out: Path) -> None:
    """Write each model's test metrics into the JSON beside its weights file, when there is one."""
    from kitti_io.atomic import atomic_write_json

    for _, info in models:
        meta_path = Path(info["path"]).with_suffix(".json")
        if not meta_path.is_file():
            continue
        meta = json.loads(meta_path.read_text())
        if meta.get("weights_sha256") != info["sha256"]:
            continue  # the JSON describes another file
        rows = table[table["model"] == info["name"]]
        meta["test_metrics"] = {r["kind"]: {k: float(r[k]) for k in ("cd_l1", "cd_l2", "emd", "fidelity")} | {
            "partials": int(r["partials"])} for _, r in rows.iterrows()}
        meta["test_metrics_units"] = "CD x10^3, EMD x10^2, Fidelity x10^3, canonical frame (car length 1)"
        meta["test_metrics_command"] = prov["command"]
        meta["test_metrics_table"] = str(out / "table.md")
        atomic_write_json(meta_path, meta)


def cmd_complete(args) -> int:
    import numpy as np

    from kitti_io.canonical import from_canonical, to_canonical
    from kitti_io.pointio import read_points, write_points

    from .complete import MIN_POINTS, complete_canonical
    from .weights import load_model

    box = _parse_box(args.box) if args.box is not None else None
    if Path(args.output).suffix.lower() not in POINT_OUTPUTS:
        raise DataError(args.output, f"unsupported output type '{Path(args.output).suffix}' "
                                     f"(use {', '.join(POINT_OUTPUTS)})")
    if Path(args.output).resolve() == Path(args.input).resolve():
        raise DataError(args.output, "is the input file; write the completion to another file")
    pts = read_points(args.input)
    finite = np.isfinite(pts).all(axis=1)
    if not finite.all():
        print(f"note: {args.input}: {int((~finite).sum())} of {len(pts)} points with NaN/inf coordinates dropped",
              file=sys.stderr)
        pts = pts[finite]
    if len(pts) < MIN_POINTS:
        what = ("finite " if not finite.all() else "") + ("point" if len(pts) == 1 else "points")
        raise DataError(args.input, f"holds {len(pts)} {what}; a completion needs at least {MIN_POINTS}")
    model, _ = load_model(args.weights)
    q = to_canonical(pts, box) if box is not None else pts
    if not np.abs(q).max() < np.finfo(np.float32).max:  # the network runs in float32
        raise DataError(None, f"--box '{args.box}': sizes so small that {args.input} overflows in the canonical frame")
    (out,) = complete_canonical(model, [q])
    write_points(args.output, from_canonical(out, box) if box is not None else out)
    print(f"{len(pts)} points -> {len(out)} points: {args.output}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    command = {"train": cmd_train, "export": cmd_export, "eval": cmd_eval, "complete": cmd_complete}[args.command]
    return run_command(lambda: command(args), args,
                       "interrupted; the last checkpoint is kept, re-run the same command to continue")


if __name__ == "__main__":
    sys.exit(main())
