"""Which refiner input should VPC-Net infer with? One set of weights scored with each setting on the validation
split (issue 13, part 5): results/training/refiner_merge/.

    python scripts/refiner_merge.py [--weights vpcnet/weights/vpcnet_cpu.pt ...] [--reference vpcnet/weights/pcn_cpu.pt]
                                    [--split val] [--shapes 64] [--settings fps ...] [--out results/training/refiner_merge]

The refiner's input is chosen by the model configuration, not by weights: ``merge="fps"`` (FPS over input +
dense points, the paper's ShapeNet model), ``merge="thin"`` (dense points that the input covers dropped
first) or ``refine_with_input=False`` (dense points alone, the paper's KITTI setting). Each is applied to the
same weights and scored on the same partials (2 per shape, LiDAR and depth) as ``vpcnet eval`` scores the
test split: CD-L1, CD-L2 (x10^3), EMD (x10^2), Fidelity (x10^3), with the ratio of each setting's mean to
the reference network's (95% intervals over shapes, :func:`harness.metrics.stats.ratio_of_means_ci`). The choice is
made on the validation split; the test split is for reporting only.

Several ``--weights`` (e.g. one VPC-Net trained with ``--refiner-input thin`` and one with ``fps``) are scored
on the same partials; each row is then ``<name>: <setting>``, and every weights after the first also get their
ratio to the first weights under the same setting (the effect of training, at equal inference).
"""  # noqa: E501
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from harness.runs.script_support import METRICS, ratio_cells, write_table_report

REPO = Path(__file__).resolve().parents[1]

SETTINGS = {"fps": {"refine_with_input": True, "merge": "fps"},
            "thin": {"refine_with_input": True, "merge": "thin"},
            "swap": {"refine_with_input": True, "merge": "swap"},
            "dense (no input)": {"refine_with_input": False}}


def file_label(path: str) -> str:
    """A weights file's label when the names stored in the files clash: its stem, or its folder's name for a
    ``RUN/weights.pt`` (results/training/candidates/vpcnet_fps_4k/weights.pt -> vpcnet_fps_4k)."""
    p = Path(path)
    return p.parent.name if p.stem == "weights" else p.stem


def setting_label(config) -> str:
    """The SETTINGS key of a VPC-Net configuration's refiner input."""
    return "dense (no input)" if not config.refine_with_input else config.merge


def trained_setting(info: dict) -> str:
    """The refiner input the weights were trained with, from their JSON (``"unknown"`` without one)."""
    from vpcnet.evaluate import weights_meta

    return ((weights_meta(info) or {}).get("train_config") or {}).get("refiner_input", "unknown")


def merge_table(per, reference: str, labels: dict, first: str):
    """One row per scored model (the reference, then ``labels``' values in order): partials, mean of each
    metric, the ratio of CD-L1 and EMD to the reference, and for weights other than ``first`` the ratio to
    ``first`` under the same setting. ``per``: per-partial rows with columns model, seed, partial and the
    METRICS; ``labels``: (weights name, setting) -> the model label in ``per``."""
    import pandas as pd

    rows_of = lambda label: per[per["model"] == label].set_index(["seed", "partial"])  # noqa: E731
    base = rows_of(reference)
    rows = []
    for key, label in [(None, reference), *labels.items()]:
        mine = rows_of(label)
        row = {"setting": label, "partials": len(mine), **{m: round(float(mine[m].mean()), 3) for m in METRICS}}
        if key is not None:
            row.update(ratio_cells(mine, base, ("cd_l1", "emd"), "/ reference"))
            if key[0] != first:
                row.update(ratio_cells(mine, rows_of(labels[first, key[1]]), ("cd_l1", "emd"), f"/ {first}"))
        rows.append(row)
    return pd.DataFrame(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", nargs="+", default=[str(REPO / "vpcnet/weights/vpcnet_cpu.pt")])
    ap.add_argument("--reference", default=str(REPO / "vpcnet/weights/pcn_cpu.pt"))
    ap.add_argument("--split", default="val", choices=("val", "test"))
    ap.add_argument("--shapes", type=int, default=64)
    ap.add_argument("--settings", nargs="+", choices=list(SETTINGS), default=list(SETTINGS),
                    help="the refiner inputs to score (default: all)")
    ap.add_argument("--out", default=str(REPO / "results/training/refiner_merge"))
    args = ap.parse_args(argv)

    import pandas as pd
    import torch

    from kitti_io.errors import DataError
    from kitti_io.provenance import provenance
    from vpcnet.data import DataConfig, load_split
    from vpcnet.evaluate import evaluate_model, pick_partials
    from vpcnet.weights import load_model

    torch.set_num_threads(1)
    try:
        models = [load_model(w) for w in args.weights]
        ref, ref_info = load_model(args.reference)
    except DataError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for w, (model, _) in zip(args.weights, models):
        if not getattr(model.config, "refiner", False):
            print(f"error: {w}: not a VPC-Net with a refiner", file=sys.stderr)
            return 2
    names = [info["name"] for _, info in models]
    if len(set(names)) < len(names) or ref_info["name"] in names:  # retrained weights keep the network's name
        names = [file_label(w) for w in args.weights]
        for (_, info), name in zip(models, names):
            info["name"] = name
    if len(set(names)) < len(names) or ref_info["name"] in names:
        print(f"error: {', '.join(args.weights)}: weights need distinct names or files, and none the reference's",
              file=sys.stderr)
        return 2
    split = load_split(DataConfig(), args.split)
    idx = pick_partials(split, args.shapes, 2)
    per = [evaluate_model(ref, ref_info["name"], split, idx, progress=False)]
    many = len(models) > 1
    labels = {}  # (weights name, setting) -> row label
    for model, info in models:
        shipped = model.config
        for setting in args.settings:
            change = SETTINGS[setting]
            label = labels[info["name"], setting] = f"{info['name']}: {setting}" if many else setting
            model.config = dataclasses.replace(shipped, **change)
            per.append(evaluate_model(model, label, split, idx, progress=False))
            print(label, {m: round(float(per[-1][m].mean()), 3) for m in METRICS}, flush=True)
        model.config = shipped
    per = pd.concat(per, ignore_index=True)
    table = merge_table(per, ref_info["name"], labels, names[0])
    prov = provenance({"weights": {**{info["name"]: info["sha256"] for _, info in models},
                                   ref_info["name"]: ref_info["sha256"]},
                       "split": args.split, "shapes": args.shapes, "per_shape": 2,
                       "shipped_setting": {info["name"]: setting_label(m.config) for m, info in models}})
    described = "; ".join(f"{info['name']}, sha256 {info['sha256'][:16]}; trained with refiner input "
                          f"{trained_setting(info)}, shipped with {setting_label(m.config)}" for m, info in models)
    md = [f"# VPC-Net's refiner input at inference ({args.split} split)", "",
          f"{'Each of the' if many else 'The same'} weights ({described}) under each setting, and the reference "
          f"{ref_info['name']}, on {len(idx)} partials of {min(args.shapes, len(split.gt))} {args.split} shapes. "
          "CD-L1 and CD-L2 x10^3, EMD x10^2, Fidelity x10^3; ratios to the reference with 95% intervals over "
          "shapes" + (f", and of each later weights to {names[0]} under the same setting." if many else ".")]
    write_table_report(Path(args.out), table, per, "per_shape.csv", md, prov)
    return 0


if __name__ == "__main__":
    sys.exit(main())
