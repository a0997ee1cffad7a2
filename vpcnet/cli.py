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
import sys
from pathlib import Path

from kitti_io.errors import DataError, FiniteFloat, run_command

from .box_error import BOX_ERRORS
from .schedules import ALPHA_SCHEDULES, DEFAULT_RECIPE, LR_SCHEDULES, RECIPE_FIELDS, RECIPES, recipe_fields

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
    p.add_argument("--recipe", default=DEFAULT_RECIPE,
                   help=f"named optimiser recipe: {', '.join(RECIPES)} (default %(default)s; vpcnet.schedules); "
                        "the options below override single fields of it")
    p.add_argument("--lr", action=FiniteFloat, default=None, help="peak learning rate, > 0")
    p.add_argument("--schedule", default=None, help=f"lr schedule: {', '.join(LR_SCHEDULES)}")
    p.add_argument("--warmup", type=int, default=None, help="linear lr warm-up steps (cosine, constant), >= 0")
    p.add_argument("--ema", action=FiniteFloat, default=None, help="EMA decay of the weights, in [0, 1) (0: off)")
    p.add_argument("--alpha", default=None, help=f"Chamfer-weight schedule: {', '.join(ALPHA_SCHEDULES)}")
    p.add_argument("--refiner-input", default="thin",
                   help="what VPC-Net's refiner samples from: fps (FPS over input + dense points, the paper's "
                        "ShapeNet model; the shipped VPC-Net is trained with it: inferring with fps, fps-trained "
                        "weights have 1.7-2.0%% lower validation CD-L1 than thin-trained ones at 4,000 and 8,000 "
                        "steps, results/training/refiner_merge), thin (the same after the input replaces the dense "
                        "points it covers; ahead of fps, each inferring with its own, in 1,000-step runs, "
                        "results/training/recipe), swap (each dense point the input covers swapped for an input "
                        "point, no FPS over the merge) or dense (the dense points alone, the paper's KITTI setting) "
                        "(default %(default)s, which the documented seed and drive-mix runs used)")
    p.add_argument("--box-error", default="none", choices=BOX_ERRORS,
                   help="box-error training: none (perfect boxes), detected (partial and truth moved alike by the "
                        "errors of the detected box source measured on simulated validation drives, wider tail, "
                        "180-deg turns; vpcnet/box_error.py), detected_noflip (the same without the 180-deg turns), "
                        "detected_wide (the same plus a uniform turn of up to 15 deg either way), detected_wide30 "
                        "(up to 30 deg) or detected_swap (detected_wide with a quarter of the turns drawn anywhere in "
                        "+-90 deg: the box's axes swapped) "
                        "(default %(default)s)")
    p.add_argument("--shapes", type=int, default=None,
                   help="procedural training shapes, >= 1 (default: DataConfig's 1600)")
    p.add_argument("--sim-drives", type=int, default=0,
                   help="simulated drives whose crops join the training split, each track one shape with its true "
                        "shape (vpcnet.drive_crops; seeds 1,000,000+k, disjoint from sim_NN and the test split), "
                        ">= 0 (default %(default)s)")
    p.add_argument("--sim-val-drives", type=int, default=0,
                   help="simulated drives whose crops join the validation split (seeds 1,500,000+k), >= 0 "
                        "(default %(default)s)")
    p.add_argument("--threads", type=int, default=0, help="torch threads, >= 0 (default %(default)s: torch's default)")
    p.add_argument("--device", default="auto",
                   help="cpu, cuda or cuda:N (default auto: the GPU of torchrun's LOCAL_RANK when CUDA is there)")
    p.add_argument("--val-every", type=int, default=250,
                   help="validate every this many steps, >= 1 (default %(default)s)")
    p.add_argument("--ckpt-every", type=int, default=250,
                   help="checkpoint every this many steps, >= 1 (default %(default)s; also at the end)")
    p.add_argument("--max-seconds", action=FiniteFloat, default=None,
                   help="stop (checkpointed) after this many seconds of this invocation; a re-run continues")
    p.add_argument("--out", required=True,
                   help="run folder: checkpoint, logs, learning curve (a re-run continues from its checkpoint)")

    p = add("export", "checkpoint -> shipped weights (fp16) with a JSON of provenance beside them")
    p.add_argument("checkpoint", help="training checkpoint (RUN/checkpoint.pt)")
    p.add_argument("out", help="weights file to write (.pt); the JSON goes beside it with the same stem")
    p.add_argument("--name", default=None, help="name stored in the weights (default: <model>_<preset>)")
    p.add_argument("--bn-batches", type=int, default=200,
                   help="re-estimate batch-norm statistics over this many training batches, >= 0 "
                        "(default %(default)s; 0 keeps them)")
    p.add_argument("--merge", choices=("fps", "thin", "swap", "dense"), default=None,
                   help="VPC-Net: how the refiner merges input and dense points at inference, or dense: the "
                        "dense points alone, no input point in the output (the paper's KITTI setting) "
                        "(default: as trained; the shipped VPC-Net is trained with and infers with fps, chosen "
                        "on the validation split)")

    p = add("train-box", "train the box corrector of --model NAME+canon (vpcnet.box_net), or resume a run")
    p.add_argument("--steps", type=int, default=6000, help="optimiser steps, >= 1 (default %(default)s)")
    p.add_argument("--batch", type=int, default=16, help="partials per step, >= 1 (default %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of initialisation and batches, >= 0 (default %(default)s)")
    p.add_argument("--box-error", default="detected_wide", choices=BOX_ERRORS[1:],
                   help="the draw of box error the corrector learns to undo (vpcnet/box_error.py; default "
                        "%(default)s: the detected source's errors on simulated validation drives plus a uniform turn "
                        "of up to 15 deg, so that it sees the 5-10 deg turns of the follow score)")
    p.add_argument("--threads", type=int, default=0, help="torch threads, >= 0 (default %(default)s: torch's default)")
    p.add_argument("--out", required=True, help="run folder: checkpoint and logs (a re-run continues)")

    p = add("export-box", "box corrector checkpoint -> weights file (fp16) with a JSON of provenance beside it")
    p.add_argument("checkpoint", help="training checkpoint (RUN/checkpoint.pt)")
    p.add_argument("out", help="weights file to write (.pt); the JSON goes beside it with the same stem")
    p.add_argument("--mirror", action="store_true",
                   help="the file says that +canon merges each answer with that of the crop's left-right mirror "
                        "(vpcnet.box_net.mirror_average; default: not)")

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

    import torch

    from kitti_io.provenance import command_line

    from .data import DataConfig
    from .train import TrainConfig, init_distributed, resolve_device, train
    from .zoo import model_names, preset_names

    if args.model not in model_names:
        raise DataError(None, f"unknown --model '{args.model}'; choose one of {', '.join(model_names)}")
    if args.preset not in preset_names:
        raise DataError(None, f"unknown --preset '{args.preset}'; choose one of {', '.join(preset_names)}")
    _check_ints(args, {"steps": 1, "batch": 1, "seed": 0, "shapes": 1, "sim_drives": 0, "sim_val_drives": 0,
                        "threads": 0, "val_every": 1, "ckpt_every": 1})
    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise DataError(args.out, "--out exists and is not a folder")
    data = replace(DataConfig(), sim_drives=args.sim_drives, sim_val_drives=args.sim_val_drives)
    if args.shapes is not None:
        data = replace(data, n_train=args.shapes)
    if args.recipe not in RECIPES:
        raise DataError(None, f"unknown --recipe '{args.recipe}'; choose one of {', '.join(RECIPES)}")
    recipe = {**recipe_fields(args.recipe, args.steps), **{k: getattr(args, k) for k in RECIPE_FIELDS
                                                            if getattr(args, k, None) is not None}}
    try:
        cfg = TrainConfig(model=args.model, preset=args.preset, steps=args.steps, batch=args.batch, seed=args.seed,
                          threads=args.threads, val_every=args.val_every, ckpt_every=args.ckpt_every, data=data,
                          refiner_input=args.refiner_input, box_error=args.box_error, **recipe)
    except ValueError as e:
        field_name, _, rest = str(e).partition(" ")
        raise DataError(None, f"--{field_name.replace('_', '-')} {rest}") from None
    try:
        device = resolve_device(args.device)
        if device.type == "cuda" and not torch.cuda.is_available():
            raise RuntimeError
    except RuntimeError:
        raise DataError(None,
                        f"--device '{args.device}': not a usable device here (cpu, cuda, cuda:N or auto)") from None
    init_distributed()
    try:
        ckpt = train(cfg, args.out, command=command_line(), device=device, max_seconds=args.max_seconds)
    except ValueError as e:
        raise DataError(args.out, str(e)) from None
    except OSError as e:  # a full disk, a folder that went away: the checkpoint written last is whole
        raise DataError(e.filename or args.out, f"{e.strerror or e}; the last checkpoint is kept, re-run the same "
                                                "command to continue") from None
    print(f"checkpoint: {ckpt}")
    return 0


def cmd_train_box(args) -> int:
    from kitti_io.provenance import command_line

    from .box_net import BoxTrainConfig, train_box_net

    _check_ints(args, {"steps": 1, "batch": 1, "seed": 0, "threads": 0})
    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise DataError(args.out, "--out exists and is not a folder")
    cfg = BoxTrainConfig(steps=args.steps, batch=args.batch, seed=args.seed, box_error=args.box_error,
                         threads=args.threads)
    try:
        ckpt = train_box_net(cfg, args.out, command=command_line())
    except ValueError as e:
        raise DataError(args.out, str(e)) from None
    print(f"checkpoint: {ckpt}")
    return 0


def cmd_export_box(args) -> int:
    from .box_net import export_box_net

    out = export_box_net(args.checkpoint, args.out, mirror=args.mirror)
    print(f"{out} ({out.stat().st_size / 1e6:.2f} MB)")
    return 0


def cmd_export(args) -> int:
    from .export import export_weights

    _check_ints(args, {"bn_batches": 0})
    out, _ = export_weights(args.checkpoint, args.out, args.name, args.bn_batches, args.merge)
    print(f"{out} ({out.stat().st_size / 1e6:.1f} MB)")
    return 0


def cmd_eval(args) -> int:
    from .data import DataConfig
    from .evaluate import run_eval

    _check_ints(args, {"shapes": 1, "per_shape": 1})
    paths = None if args.weights is None else [p.strip() for p in args.weights.split(",")]
    if paths is not None and not all(paths):
        raise DataError(None, f"--weights '{args.weights}': an empty entry in the comma list")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise DataError(out, "--out exists and is not a folder")
    result = run_eval(paths, out, args.shapes, args.per_shape, args.update_weights_json, data=DataConfig())
    print(result.markdown)
    return 0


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
    command = {"train": cmd_train, "export": cmd_export, "train-box": cmd_train_box, "export-box": cmd_export_box,
               "eval": cmd_eval, "complete": cmd_complete}[args.command]
    return run_command(lambda: command(args), args,
                       "interrupted; the last checkpoint is kept, re-run the same command to continue")


if __name__ == "__main__":
    sys.exit(main())
