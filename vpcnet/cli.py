"""``vpcnet``: train, evaluate, export and run the completion network.

  vpcnet train    --model vpcnet|pcn|stn|stn_pfe|topnet|3depn --preset cpu|paper --steps N --out RUN [--shapes N]
  vpcnet export   RUN/checkpoint.pt OUT.pt [--name NAME]      fp16 weights + JSON beside them
  vpcnet eval     [--weights A.pt,B.pt] --out DIR [--shapes 200] [--per-shape 2]
  vpcnet complete IN OUT [--box cx,cy,cz,l,w,h,yaw] [--weights W]

``complete`` reads and writes PCD, PLY or NPY. With ``--box`` (centre, sizes and yaw in IN's frame, as
in crops.csv) IN is canonicalised by the box and the completion mapped back; without it, IN is taken
to be in the canonical frame already (as PCN's and ShapeNet's partial scans are). Bad input prints one
line and exits with code 2; ``--debug`` shows the traceback.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from kitti_io.errors import DataError, run_command


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vpcnet", description=__doc__.split("\n")[0])
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("train", help="train or resume a run")
    p.add_argument("--model", default="vpcnet", help="vpcnet, pcn, stn, stn_pfe, topnet or 3depn")
    p.add_argument("--preset", default="cpu", help="cpu or paper")
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--shapes", type=int, default=None, help="training shapes (default: DataConfig's)")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    p.add_argument("--device", default="auto",
                   help="cpu, cuda or cuda:N (default auto: the GPU of torchrun's LOCAL_RANK when CUDA is there)")
    p.add_argument("--val-every", type=int, default=250)
    p.add_argument("--ckpt-every", type=int, default=250)
    p.add_argument("--out", required=True, help="run folder (a re-run continues from its checkpoint)")
    p = sub.add_parser("export", help="checkpoint -> shipped weights (fp16) with a JSON of provenance")
    p.add_argument("checkpoint")
    p.add_argument("out")
    p.add_argument("--name", default=None)
    p.add_argument("--bn-batches", type=int, default=200,
                   help="re-estimate batch-norm statistics over this many training batches (0: keep them)")
    p = sub.add_parser("eval", help="test-split metrics (Tables 1 and 2)")
    p.add_argument("--weights", default=None,
                   help="comma-separated weights (default: every shipped network)")
    p.add_argument("--shapes", type=int, default=200)
    p.add_argument("--per-shape", type=int, default=2, help="partials per test shape (LiDAR and depth in turn)")
    p.add_argument("--out", default="results/vpcnet_eval")
    p = sub.add_parser("complete", help="complete one point cloud")
    p.add_argument("input")
    p.add_argument("output")
    p.add_argument("--box", default=None, help="cx,cy,cz,l,w,h,yaw of the vehicle's box in IN's frame")
    p.add_argument("--weights", default=None, help="weights file (default: the shipped VPC-Net)")
    return parser


def _parse_box(text: str):
    from kitti_io.boxes import Box

    try:
        v = [float(x) for x in text.split(",")]
        if len(v) != 7:
            raise ValueError
    except ValueError:
        raise DataError(None, f"--box '{text}': expected 7 numbers cx,cy,cz,l,w,h,yaw") from None
    if min(v[3:6]) <= 0:
        raise DataError(None, f"--box '{text}': sizes must be positive")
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

    from kitti_io.provenance import command_line, file_sha256

    from .data import load_split
    from .train import TrainConfig, load_checkpoint, recalibrate_batchnorm
    from .weights import load_model, save_weights

    model, info = load_model(args.checkpoint)
    state = load_checkpoint(args.checkpoint)
    cfg = TrainConfig.from_dict(json.loads(state["train_config"]))
    name = args.name or f"{cfg.model}_{cfg.preset}"
    has_bn = any(isinstance(m, torch.nn.modules.batchnorm._BatchNorm) for m in model.modules())
    if args.bn_batches > 0 and has_bn:
        recalibrate_batchnorm(model, load_split(cfg.data, "train"), cfg, args.bn_batches)
    out = save_weights(model, args.out, name)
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
    Path(out).with_suffix(".json").write_text(json.dumps(meta, indent=1))
    print(f"{out} ({Path(out).stat().st_size / 1e6:.1f} MB)")
    return 0


def cmd_eval(args) -> int:
    from kitti_io.provenance import provenance, provenance_markdown

    from .data import DataConfig, load_split
    from .evaluate import evaluate_model, pick_partials, summary_table
    from .weights import load_model, shipped_weights

    paths = args.weights.split(",") if args.weights else [str(p) for p in shipped_weights()]
    models = [load_model(p) for p in paths]
    test = load_split(DataConfig(), "test")
    idx = pick_partials(test, args.shapes, args.per_shape)
    import pandas as pd

    per = pd.concat([evaluate_model(m, info["name"], test, idx) for m, info in models], ignore_index=True)
    table = summary_table(per)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    per.to_csv(out / "per_shape.csv", index=False)
    table.to_csv(out / "table.csv", index=False)
    prov = provenance({"shapes": args.shapes, "per_shape": args.per_shape, "test_split_seeds": "20000000 + i",
                       "weights": {i["name"]: i["sha256"] for _, i in models}})
    (out / "provenance.json").write_text(json.dumps(prov, indent=1))
    md = ["# Completion on the held-out test split (procedural vehicles)", "",
          f"{len(idx)} partials of {min(args.shapes, len(test.gt))} test shapes, canonical frame (car length 1).",
          "CD-L1 and CD-L2 x10^3 (against 16,384 ground-truth points), EMD x10^2 (exact assignment against the",
          "ground truth subsampled to the output size), Fidelity x10^3 (input to nearest output point).", "",
          table.round(3).to_markdown(index=False), "", "Weights:",
          *[f"- {i['name']}: `{i['path']}` sha256 {i['sha256'][:16]}" for _, i in models]]
    (out / "table.md").write_text("\n".join(md) + "\n" + provenance_markdown(prov))
    _record_test_metrics(models, table, prov, out)
    print("\n".join(md))
    return 0


def _record_test_metrics(models, table, prov: dict, out: Path) -> None:
    """Write each model's test metrics into the JSON beside its weights file, when there is one."""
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
        meta_path.write_text(json.dumps(meta, indent=1))


def cmd_complete(args) -> int:
    from kitti_io.canonical import from_canonical, to_canonical
    from kitti_io.pointio import read_points, write_points

    from .complete import complete_canonical
    from .weights import load_model

    pts = read_points(args.input)
    if len(pts) == 0:
        raise DataError(args.input, "holds no points")
    if not (pts == pts).all() or not abs(pts).max() < float("inf"):
        raise DataError(args.input, "holds NaN or infinite coordinates")
    model, _ = load_model(args.weights)
    box = _parse_box(args.box) if args.box else None
    q = to_canonical(pts, box) if box else pts
    (out,) = complete_canonical(model, [q])
    write_points(args.output, from_canonical(out, box) if box else out)
    print(f"{len(pts)} points -> {len(out)} points: {args.output}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    command = {"train": cmd_train, "export": cmd_export, "eval": cmd_eval, "complete": cmd_complete}[args.command]
    return run_command(lambda: command(args), args,
                       "interrupted; the last checkpoint is kept, re-run the same command to continue")


if __name__ == "__main__":
    sys.exit(main())
