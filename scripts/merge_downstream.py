"""Paired downstream comparison of two VPC-Net refiner settings on one drive: pose by box refinement and
registration, B minus A per crop or pair, 95% intervals resampling whole tracks (harness.metrics.stats).

    python scripts/merge_downstream.py --pose RUN/pose.csv --a vpcnet --b vpcnet@W.pt \
        --registration PROTOCOL=DIR_A,DIR_B ... --out DIR

Writes DIR/table.md and DIR/table.json, each with the project's provenance (command, commit, versions). The runs themselves are made by
`harness pose` and `harness registration` (one model per registration run); this script only pairs them.
Used to choose which refiner setting (`vpcnet export --merge`) each protocol gets, on a validation drive.
"""  # noqa: E501
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import pandas as pd

from harness.metrics.stats import paired_comparison
from kitti_io.atomic import atomic_write_text
from kitti_io.provenance import provenance, provenance_markdown

POSE_COLUMNS = {"heading_err_360": "heading mod 360 (deg)", "heading_err_180": "heading mod 180 (deg)",
                "centre_err_xy": "centre xy (m)", "bev_iou": "BEV IoU"}
REG_COLUMNS = {"rot_err_complete": "rotation (deg)", "trans_err_complete": "translation (m)"}


def _fmt(d: dict) -> str:
    return f"{d['estimate']:+.3f} [{d['lo']:+.3f}, {d['hi']:+.3f}]"


def _rows(table: dict, unit: str, protocol: str, names: dict) -> list[str]:
    """One Markdown row per column of a :func:`harness.metrics.stats.paired_comparison` result."""
    return [f"| {protocol} ({v['difference_mean']['n']} {unit}) | {names[c]} | {_fmt(v['difference_mean'])} | "
            f"{v['wilcoxon']['p_value']:.2g} |" for c, v in table.items()]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pose", required=True, help="pose.csv of a harness pose run holding both rows")
    ap.add_argument("--a", required=True, help="the pose row of setting A (the baseline)")
    ap.add_argument("--b", required=True, help="the pose row of setting B")
    ap.add_argument("--registration", action="append", default=[],
                    help="PROTOCOL=DIR_A,DIR_B: two harness registration runs (pairs.csv) of A and B")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    pose = pd.read_csv(args.pose)
    pose["seq"] = pose["seq"].astype(str)
    result = {"pose": paired_comparison(pose, args.b, args.a, list(POSE_COLUMNS))}
    lines = [f"# Refiner setting B minus A: `{args.b}` minus `{args.a}`", "",
             "Per crop (pose) or pair (registration), B minus A; 95% intervals resample whole tracks; the "
             "Wilcoxon p treats crops as independent and is optimistic. Negative errors and positive IoUs "
             "favour B.", "",
             "| protocol | quantity | mean difference B - A [95% CI] | Wilcoxon p |", "|---|---|---|---|"]
    lines += _rows(result["pose"], "crops", "pose", POSE_COLUMNS)
    for spec in args.registration:
        protocol, _, dirs = spec.partition("=")
        da, db = dirs.split(",")
        frames = []
        for label, d in (("A", da), ("B", db)):
            df = pd.read_csv(Path(d) / "pairs.csv")
            frames.append(df.assign(model=label, seq="0", frame=df["frame_a"]))
        both = pd.concat(frames, ignore_index=True)
        result[protocol] = paired_comparison(both, "B", "A", list(REG_COLUMNS), finite_only=True)
        lines += _rows(result[protocol], "pairs", protocol, REG_COLUMNS)
    prov = provenance({"a": args.a, "b": args.b, "pose": args.pose, "registration": args.registration})
    text = "\n".join(lines) + "\n" + provenance_markdown(prov)
    atomic_write_text(out / "table.md", text)
    atomic_write_text(out / "table.json", json.dumps({**prov, "result": result}, indent=1) + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
