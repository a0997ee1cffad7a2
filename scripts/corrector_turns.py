"""Which turns of the points inside their box a learned box corrector undoes: each procedural partial turned by
known angles about the vertical axis of its perfect box, the corrector's answer against the turn (issue 31).

    python scripts/corrector_turns.py --box-net wide=results/training/candidates/boxnet_wide_12k/weights_mirror.pt \
        --box-net swap=W --turns 0,10,30,45,60,80,90 --out DIR

The partials are those of ``scripts/canon_cd.py`` (``--split``, ``--samples``, evenly spaced, generator 12345). Each
is turned by every ``--turns`` angle (degrees, no shift, no scaling: ``kitti_io.canonical.apply_box_change``), and
the corrector (its weights file's mirror flag, as ``+canon`` uses it) says by how much its box is off. The residual
is the difference of the predicted and the applied turn modulo 180 deg; turned round wrongly: the predicted change
off by more than 90 deg modulo 360. Writes DIR/per_partial.csv, DIR/table.md and DIR/table.json (per corrector and
turn: median residual with a 95% interval over shapes, share within 10 deg, share turned round wrongly) with the
project's provenance.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from harness.metrics.box_metrics import heading_error_deg
from harness.metrics.stats import bootstrap_ci
from kitti_io.atomic import atomic_write_json, atomic_write_text
from kitti_io.canonical import apply_box_change
from kitti_io.provenance import provenance, provenance_markdown
from vpcnet.box_net import load_box_net, predict_box_changes

#: the residual (deg, modulo 180) under which a turn counts as undone
UNDONE_DEG = 10.0


def turn_rows(net, mirror: bool, clouds: list[np.ndarray], shapes: np.ndarray, turns_deg: list[float]) -> list[dict]:
    """One row per partial and turn: the applied turn, the predicted change's turn, the residuals."""
    rows = []
    for turn in turns_deg:
        a = np.radians(turn)
        moved = [apply_box_change(c, a, 1.0, np.zeros(3)) for c in clouds]
        dyaw, _, _, _ = predict_box_changes(net, moved, mirror=mirror)
        pred = np.degrees(dyaw)
        res180, res360 = (np.asarray(heading_error_deg(dyaw, a, p)) for p in (180.0, 360.0))
        rows += [{"turn_deg": turn, "partial": i, "shape": int(shapes[i]), "num_points": len(clouds[i]),
                  "pred_deg": float(pred[i]), "residual_deg": float(res180[i]), "turned_round": bool(res360[i] > 90.0)}
                 for i in range(len(clouds))]
    return rows


def main(argv=None) -> int:
    from canon_cd import val_partials

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--box-net", action="append", required=True, help="LABEL=PATH, a corrector's weights (repeat)")
    ap.add_argument("--turns", default="0,10,30,45,60,80,90", help="turns, degrees, a comma list (default %(default)s)")
    ap.add_argument("--samples", type=int, default=256, help="partials (default %(default)s)")
    ap.add_argument("--split", default="val", choices=("val", "test"),
                    help="the procedural split (default %(default)s)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    turns = [float(t) for t in args.turns.split(",")]
    nets = dict(b.split("=", 1) for b in args.box_net)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    parts, _, shapes = val_partials(args.samples, split=args.split)
    rows, infos = [], {}
    for label, path in nets.items():
        net, info = load_box_net(path)
        infos[label] = info
        rows += [{"corrector": label, **r} for r in turn_rows(net, info["mirror"], parts, shapes, turns)]
    df = pd.DataFrame(rows)
    df.to_csv(out / "per_partial.csv", index=False)
    table = []
    for (label, turn), g in df.groupby(["corrector", "turn_deg"], sort=False):
        ci = bootstrap_ci(g["residual_deg"].to_numpy(), g["shape"].to_numpy(), "median")
        table.append({"corrector": label, "turn_deg": turn, "partials": len(g), "residual_median": ci.estimate,
                      "lo": ci.lo, "hi": ci.hi, "undone": float((g["residual_deg"] < UNDONE_DEG).mean()),
                      "turned_round": float(g["turned_round"].mean())})
    prov = provenance({"box_nets": infos, "turns_deg": turns, "samples": len(parts), "split": args.split})
    atomic_write_json(out / "table.json", {"table": table, **prov})
    md = [f"# Which turns a box corrector undoes, {args.split} split", "",
          f"{len(parts)} {args.split} partials of {len(set(shapes))} shapes, each turned inside its perfect box; "
          f"residual: predicted minus applied turn modulo 180 deg (median, 95% interval over shapes); undone: "
          f"residual below {UNDONE_DEG:g} deg; turned round: the answer off by more than 90 deg modulo 360.", "",
          "| corrector | turn (deg) | residual median (deg) | undone | turned round |", "|---|---|---|---|---|"]
    md += [f"| {r['corrector']} | {r['turn_deg']:g} | {r['residual_median']:.1f} [{r['lo']:.1f}, {r['hi']:.1f}] | "
           f"{r['undone']:.0%} | {r['turned_round']:.1%} |" for r in table]
    md += ["", provenance_markdown(prov)]
    atomic_write_text(out / "table.md", "\n".join(md) + "\n")
    print("\n".join(md[:-1]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
