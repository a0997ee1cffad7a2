"""What does keeping the input's points cost a *perfect* completion? The refiner merges of VPC-Net applied to
the true shape in place of the network's dense points (issue 13, part 5): results/training/refiner_merge/oracle/.

    python scripts/oracle_merge.py [--split val] [--shapes 64] [--out results/training/refiner_merge/oracle]

For each partial (2 per shape, LiDAR and depth, the partials `refiner_merge.py` scores), the "dense" cloud is
1,024 points drawn at random from the true shape (16,384 points), and the output of each merge is what
VPC-Net's refiner would receive from it (`VPCNet.refiner_input`, no weights involved): ``truth`` alone (the
``dense`` setting), or FPS over input + truth (``fps``), ``thin`` or ``swap``. Each is scored as `vpcnet eval`
scores a network (CD-L1 x10^3, EMD x10^2 against another random 1,024 of the true shape, Fidelity x10^3), with
the ratio of each merge's mean to ``truth``'s (95% intervals over shapes). The EMD of ``truth`` is the floor
that sampling alone gives; a merge's excess over it is what keeping the measured points costs in EMD, however
good the predicted shape.
"""
from __future__ import annotations

import argparse
import functools
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

MERGES = {"truth": None, "truth + input, fps": "fps", "truth + input, thin": "thin", "truth + input, swap": "swap"}


def oracle_outputs(partial, truth):
    """label -> (M, 3) float64: ``truth`` (M, 3) itself and each refiner merge of ``partial`` (N, 3) with it."""
    import numpy as np
    import torch

    from vpcnet.layers import pad_batch

    outs = {}
    pts, mask = pad_batch([np.asarray(partial, dtype=np.float32)])
    dense = torch.from_numpy(np.asarray(truth, dtype=np.float32)[None])
    for label, merge in MERGES.items():
        if merge is None:
            outs[label] = np.asarray(truth, dtype=np.float64)
            continue
        outs[label] = _merger(merge).refiner_input(dense, pts, mask)[0].numpy().astype(np.float64)
    return outs


@functools.cache
def _merger(merge: str):
    """A VPC-Net whose only use is its ``refiner_input`` with this merge (it needs the configuration, no weights)."""
    from vpcnet.zoo import build_model, config_for

    return build_model(config_for("vpcnet", "cpu", merge=merge))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--split", default="val", choices=("val", "test"))
    ap.add_argument("--shapes", type=int, default=64)
    ap.add_argument("--out", default=str(REPO / "results/training/refiner_merge/oracle"))
    args = ap.parse_args(argv)

    import numpy as np
    import pandas as pd
    import torch

    from harness.runs.script_support import METRICS, ratio_cells, write_table_report
    from kitti_io.provenance import provenance
    from vpcnet.data import DataConfig, load_split
    from vpcnet.evaluate import KIND_NAMES, completion_scores, pick_partials

    torch.set_num_threads(1)
    split = load_split(DataConfig(), args.split)
    idx = pick_partials(split, args.shapes, 2)
    rng = np.random.default_rng(0)
    rows = []
    for i in idx:
        gt = split.gt[split.shape_index[i]].astype(np.float64)
        truth = gt[rng.choice(len(gt), 1024, replace=False)]
        gt_sub = gt[rng.choice(len(gt), 1024, replace=False)]
        part = split.partial(i).astype(np.float64)
        for label, out in oracle_outputs(part, truth).items():
            rows.append({"model": label, "partial": int(i), "seed": int(split.seeds[split.shape_index[i]]),
                         "kind": KIND_NAMES[int(split.kinds[i])], **completion_scores(out, gt, gt_sub, part)})
    per = pd.DataFrame(rows)
    base = per[per["model"] == "truth"].set_index(["seed", "partial"])
    table = []
    for label in MERGES:
        mine = per[per["model"] == label].set_index(["seed", "partial"])
        row = {"setting": label, "partials": len(mine), **{m: round(float(mine[m].mean()), 3) for m in METRICS}}
        for kind in ("lidar", "depth"):
            row[f"emd {kind}"] = round(float(mine[mine["kind"] == kind]["emd"].mean()), 3)
        if label != "truth":
            row.update(ratio_cells(mine, base, ("emd",), "/ truth"))
        table.append(row)
    table = pd.DataFrame(table)
    prov = provenance({"split": args.split, "shapes": args.shapes, "per_shape": 2, "truth_points": 1024,
                       "rng_seed": 0})
    md = [f"# Refiner merges of the true shape ({args.split} split)", "",
          f"VPC-Net's refiner merges applied to 1,024 random points of each true shape in place of the network's "
          f"dense points, on {len(idx)} partials of {min(args.shapes, len(split.gt))} {args.split} shapes: what "
          "keeping the measured points costs a perfect completion. CD-L1 and CD-L2 x10^3, EMD x10^2 (also by kind "
          "of partial), Fidelity x10^3; the EMD ratio to `truth` alone with a 95% interval over shapes. PCN's "
          "validation EMD is 3.05 (results/training/refiner_merge/table.md)."]
    write_table_report(Path(args.out), table, per, "per_partial.csv", md, prov)
    return 0


if __name__ == "__main__":
    sys.exit(main())
