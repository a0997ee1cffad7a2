"""Which refiner input should VPC-Net infer with? One set of weights scored with each setting on the validation
split (issue 13, part 5): results/training/refiner_merge/.

    python scripts/refiner_merge.py [--weights vpcnet/weights/vpcnet_cpu.pt] [--reference vpcnet/weights/pcn_cpu.pt]
                                    [--split val] [--shapes 64] [--out results/training/refiner_merge]

The refiner's input is chosen by the model configuration, not by weights: ``merge="fps"`` (FPS over input +
dense points, the paper's ShapeNet model), ``merge="thin"`` (dense points that the input covers dropped
first) or ``refine_with_input=False`` (dense points alone, the paper's KITTI setting). Each is applied to the
same weights and scored on the same partials (2 per shape, LiDAR and depth) as ``vpcnet eval`` scores the
test split: CD-L1, CD-L2 (x10^3), EMD (x10^2), Fidelity (x10^3), with the ratio of each setting's mean to
the reference network's (95% intervals over shapes, :func:`harness.stats.ratio_of_means_ci`). The choice is
made on the validation split; the test split is for reporting only.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

SETTINGS = {"fps": {"refine_with_input": True, "merge": "fps"},
            "thin": {"refine_with_input": True, "merge": "thin"},
            "dense (no input)": {"refine_with_input": False}}
METRICS = ("cd_l1", "cd_l2", "emd", "fidelity")


def ratio_cells(mine, ref, metrics, suffix: str) -> dict:
    """``"{m} {suffix}"`` -> "ratio [lo, hi]" of mean(mine[m]) / mean(ref[m]) over the partials both hold (frames
    indexed by (seed, partial)), 95% intervals over shapes (:func:`harness.stats.ratio_of_means_ci`)."""
    from harness.stats import ratio_of_means_ci

    both = mine.join(ref, suffixes=("", "_ref"), how="inner")
    cells = {}
    for m in metrics:
        iv = ratio_of_means_ci(both[m], both[f"{m}_ref"], both.index.get_level_values("seed"))
        cells[f"{m} {suffix}"] = f"{iv.estimate:.3f} [{iv.lo:.3f}, {iv.hi:.3f}]"
    return cells


def write_report(out: Path, table, per, per_name: str, head: list[str], prov: dict) -> None:
    """table.csv, ``per_name`` (the per-partial rows), table.md (``head``, the table, the provenance) and
    provenance.json into ``out``, each written atomically; the table printed."""
    from kitti_io.atomic import atomic_to_csv, atomic_write_text
    from kitti_io.provenance import provenance_markdown

    out.mkdir(parents=True, exist_ok=True)
    atomic_to_csv(table, out / "table.csv")
    atomic_to_csv(per, out / per_name)
    md = [*head, "", table.to_markdown(index=False), "", provenance_markdown(prov)]
    atomic_write_text(out / "table.md", "\n".join(md) + "\n")
    atomic_write_text(out / "provenance.json", json.dumps(prov, indent=1) + "\n")
    print(table.to_string(index=False))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", default=str(REPO / "vpcnet/weights/vpcnet_cpu.pt"))
    ap.add_argument("--reference", default=str(REPO / "vpcnet/weights/pcn_cpu.pt"))
    ap.add_argument("--split", default="val", choices=("val", "test"))
    ap.add_argument("--shapes", type=int, default=64)
    ap.add_argument("--out", default=str(REPO / "results/training/refiner_merge"))
    args = ap.parse_args(argv)

    import pandas as pd
    import torch

    from kitti_io.errors import DataError
    from kitti_io.provenance import provenance
    from vpcnet.data import DataConfig, load_split
    from vpcnet.evaluate import evaluate_model, pick_partials, weights_meta
    from vpcnet.weights import load_model

    torch.set_num_threads(1)
    try:
        model, info = load_model(args.weights)
        ref, ref_info = load_model(args.reference)
    except DataError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if not getattr(model.config, "refiner", False):
        print(f"error: {args.weights}: not a VPC-Net with a refiner", file=sys.stderr)
        return 2
    split = load_split(DataConfig(), args.split)
    idx = pick_partials(split, args.shapes, 2)
    shipped = model.config
    per = [evaluate_model(ref, ref_info["name"], split, idx, progress=False)]
    for label, change in SETTINGS.items():
        model.config = dataclasses.replace(shipped, **change)
        per.append(evaluate_model(model, label, split, idx, progress=False))
        print(label, {m: round(float(per[-1][m].mean()), 3) for m in METRICS}, flush=True)
    model.config = shipped
    per = pd.concat(per, ignore_index=True)
    base = per[per["model"] == ref_info["name"]].set_index(["seed", "partial"])
    rows = []
    for label in [ref_info["name"], *SETTINGS]:
        mine = per[per["model"] == label].set_index(["seed", "partial"])
        row = {"setting": label, "partials": len(mine), **{m: round(float(mine[m].mean()), 3) for m in METRICS}}
        if label != ref_info["name"]:
            row.update(ratio_cells(mine, base, ("cd_l1", "emd"), "/ reference"))
        rows.append(row)
    table = pd.DataFrame(rows)
    shipped_label = "dense (no input)" if not shipped.refine_with_input else shipped.merge
    prov = provenance({"weights": {info["name"]: info["sha256"], ref_info["name"]: ref_info["sha256"]},
                       "split": args.split, "shapes": args.shapes, "per_shape": 2, "shipped_setting": shipped_label})
    trained = ((weights_meta(info) or {}).get("train_config") or {}).get("refiner_input", "unknown")
    md = [f"# VPC-Net's refiner input at inference ({args.split} split)", "",
          f"The same weights ({info['name']}, sha256 {info['sha256'][:16]}; trained with refiner input {trained}, "
          f"shipped with {shipped_label}) under each setting, and the reference {ref_info['name']}, on "
          f"{len(idx)} partials of {min(args.shapes, len(split.gt))} {args.split} shapes. CD-L1 and CD-L2 x10^3, EMD "
          "x10^2, Fidelity x10^3; ratios to the reference with 95% intervals over shapes."]
    write_report(Path(args.out), table, per, "per_shape.csv", md, prov)
    return 0


if __name__ == "__main__":
    sys.exit(main())
