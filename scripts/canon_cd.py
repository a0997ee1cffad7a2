"""What a learned box corrector costs in perfect boxes and buys in wrong ones: CD-L1 of networks with and without
``+canon`` on a procedural split (vpcnet.box_net, issue 31).

    python scripts/canon_cd.py --weights pcn=vpcnet/weights/pcn_cpu.pt \
        --weights pcn_be=results/training/candidates/pcn_be_4k/weights.pt --canon pcn --box-net W \
        --ratio pcn+canon=pcn --ratio pcn_be=pcn --out DIR

The partials and truths are drawn as ``vpcnet train``'s validation draws them (:func:`vpcnet.train.sample_batch`
on the ``--split``, evenly spaced partials, generator 12345), ``--samples`` of them. ``perfect``: in their perfect
boxes; ``moved``: partial and truth moved alike by one draw of box error per partial (``--box-error``, generator
``--seed``), the same draw for every row, so CD is taken against the truth where the points are. A row
``NAME+canon`` (``--canon NAME``) completes each partial where the corrector puts it (the partial moved back by
the predicted change, completed, the completion moved by the change again), as ``--model NAME+canon`` does with
a box. Completions are what ``--model`` gives (:func:`vpcnet.complete.complete_canonical`). Writes DIR/per_partial.csv,
DIR/table.md and DIR/table.json (CD-L1 x10^3 per row and box condition with 95% intervals over shapes, each
``--ratio A=B``'s ratio of means with its interval, and the corrector's errors) with the project's provenance.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from harness.metrics.stats import bootstrap_ci, ratio_of_means_ci
from kitti_io.atomic import atomic_write_json, atomic_write_text
from kitti_io.canonical import apply_box_change, undo_box_change
from kitti_io.provenance import file_sha256, provenance, provenance_markdown
from vpcnet.box_error import BOX_ERRORS, DRAW_OF, TABLE_OF, TABLES_DIR, BoxErrorDraw, apply_box_errors, draw_box_errors
from vpcnet.box_net import box_errors_deg, box_targets, load_box_net, predict_box_changes
from vpcnet.complete import complete_canonical
from vpcnet.data import DataConfig, load_split
from vpcnet.metrics import chamfer_l1
from vpcnet.train import sample_batch
from vpcnet.weights import load_model

CANON = "+canon"


def val_partials(n: int, n_out: int = 2048, max_input: int = 1024, split: str = "val", data: DataConfig | None = None):
    """``n`` partials of ``split`` (K arrays (N_i, 3)), their truths (K, n_out, 3) and shape indices (K,)."""
    val = load_split(data or DataConfig(), split, progress=False)
    idx = np.linspace(0, len(val) - 1, min(n, len(val))).astype(int)
    rng = np.random.default_rng(12345)
    parts, gts = [], []
    for lo in range(0, len(idx), 16):
        pts, mask, gt, _ = sample_batch(val, idx[lo:lo + 16], n_out, 16, rng, max_input)
        parts += [p[m].numpy().astype(np.float64) for p, m in zip(pts, mask)]
        gts.append(gt.numpy().astype(np.float64))
    return parts, np.concatenate(gts), val.shape_index[idx]


def canon_complete(model, box_net, clouds, mirror: bool = False):
    """Each cloud completed where the corrector puts it, mapped back; and the predicted changes."""
    dyaw, scale, shift, _ = predict_box_changes(box_net, clouds, mirror=mirror)
    moved = [undo_box_change(c, a, s, t) for c, a, s, t in zip(clouds, dyaw, scale, shift)]
    done = complete_canonical(model, moved)
    return [apply_box_change(c, a, s, t) for c, a, s, t in zip(done, dyaw, scale, shift)], (dyaw, scale, shift)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--weights", action="append", required=True, help="LABEL=PATH, a network's weights (repeat)")
    ap.add_argument("--canon", action="append", default=[], help="LABEL of --weights to run also with +canon")
    ap.add_argument("--box-net", default=None, help="the corrector's weights (default: the shipped one)")
    ap.add_argument("--ratio", action="append", default=[], help="A=B: the ratio of A's mean CD-L1 to B's (repeat)")
    ap.add_argument("--samples", type=int, default=512, help="partials (default %(default)s)")
    ap.add_argument("--split", default="val", choices=("val", "test"),
                    help="the procedural split (default %(default)s; test: reporting only, the issue's target)")
    ap.add_argument("--box-error", default="detected", choices=BOX_ERRORS[1:],
                    help="the draw of the moved condition (default %(default)s)")
    ap.add_argument("--seed", type=int, default=777, help="seed of the moved condition's draw (default %(default)s)")
    ap.add_argument("--mirror", action="store_true",
                    help="merge each corrector answer with that of the partial's left-right mirror (default: as the "
                         "corrector's file says, which +canon follows; export-box --mirror)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    weights = dict(w.split("=", 1) for w in args.weights)
    if any(c not in weights for c in args.canon):
        sys.exit(f"--canon {args.canon}: each must be a --weights label")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    box_net, box_info = load_box_net(args.box_net)
    mirror = args.mirror or box_info["mirror"]
    parts, gts, shapes = val_partials(args.samples, split=args.split)
    draw = BoxErrorDraw(str(TABLES_DIR / TABLE_OF[args.box_error]), **DRAW_OF[args.box_error])
    err = draw_box_errors(np.random.default_rng(args.seed), len(parts), draw)
    conditions = {"perfect": (parts, gts), "moved": ([p.astype(np.float64) for p in apply_box_errors(parts, *err)],
                                                     np.stack(apply_box_errors(list(gts), *err)).astype(np.float64))}
    rows, corrector = [], {}
    for label, path in weights.items():
        model, _ = load_model(path)
        for cond, (clouds, truth) in conditions.items():
            runs = {label: complete_canonical(model, clouds)}
            if label in args.canon:
                runs[label + CANON], pred = canon_complete(model, box_net, clouds, mirror)
                target = box_targets(*err) if cond == "moved" else box_targets(np.zeros(len(clouds)),
                                                                              np.ones(len(clouds)),
                                                                              np.zeros((len(clouds), 3)))
                corrector[cond] = {k: float(v.mean() if k == "flipped" else np.median(v))
                                   for k, v in box_errors_deg(pred, target).items()}
            for name, done in runs.items():
                rows += [{"row": name, "boxes": cond, "partial": i, "shape": int(shapes[i]),
                          "num_points": len(clouds[i]), "cd_l1": chamfer_l1(c, truth[i]) * 1e3}
                         for i, c in enumerate(done)]
        print(f"{label}: done", file=sys.stderr)
    df = pd.DataFrame(rows)
    df.to_csv(out / "per_partial.csv", index=False)
    table = []
    for (name, cond), g in df.groupby(["row", "boxes"], sort=False):
        ci = bootstrap_ci(g["cd_l1"].to_numpy(), g["shape"].to_numpy())
        table.append({"row": name, "boxes": cond, "partials": len(g), "cd_l1": ci.estimate, "lo": ci.lo,
                      "hi": ci.hi})
    ratios = []
    for spec in args.ratio:
        a, b = spec.split("=", 1)
        for cond in conditions:
            ga = df[(df.row == a) & (df.boxes == cond)].sort_values("partial")
            gb = df[(df.row == b) & (df.boxes == cond)].sort_values("partial")
            ci = ratio_of_means_ci(ga["cd_l1"].to_numpy(), gb["cd_l1"].to_numpy(), ga["shape"].to_numpy())
            ratios.append({"ratio": f"{a} / {b}", "boxes": cond, "estimate": ci.estimate, "lo": ci.lo,
                           "hi": ci.hi})
    config = {"weights": {k: {"path": v, "sha256": file_sha256(v)} for k, v in weights.items()},
              "box_net": box_info, "canon": args.canon, "samples": len(parts), "split": args.split,
              "box_error": args.box_error, "seed": args.seed, "mirror": mirror}
    prov = provenance(config)
    atomic_write_json(out / "table.json", {"table": table, "ratios": ratios, "corrector": corrector, **prov})
    md = [f"# CD-L1 with and without the learned box corrector (+canon), {args.split} split", "",
          f"{len(parts)} {args.split} partials of {len(set(shapes))} shapes; `perfect`: in their perfect boxes; "
          f"`moved`: partial and truth moved alike by one `{args.box_error}` draw of box error per partial. CD-L1 "
          "x10^3 against the truth where the points are; 95% intervals over shapes.", "",
          "| row | boxes | partials | CD-L1 |", "|---|---|---|---|"]
    md += [f"| {r['row']} | {r['boxes']} | {r['partials']} | {r['cd_l1']:.2f} [{r['lo']:.2f}, {r['hi']:.2f}] |"
           for r in table]
    if ratios:
        md += ["", "| ratio of means | boxes | estimate |", "|---|---|---|"]
        md += [f"| {r['ratio']} | {r['boxes']} | {r['estimate']:.3f} [{r['lo']:.3f}, {r['hi']:.3f}] |" for r in ratios]
    if corrector:
        md += ["", "The corrector's errors (turn mod 180 deg and shift in box lengths: medians; turned round wrongly: "
               "share; |log length ratio|: median):", "", "| boxes | turn | turned round wrongly | shift | log scale |",
               "|---|---|---|---|---|"]
        md += [f"| {c} | {v['turn_deg']:.2f} | {v['flipped']:.1%} | {v['shift']:.4f} | {v['log_scale']:.4f} |"
               for c, v in corrector.items()]
    md += ["", provenance_markdown(prov)]
    atomic_write_text(out / "table.md", "\n".join(md) + "\n")
    print("\n".join(md[:-1]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
