"""Measure the ``detected`` box source's errors on simulated validation drives, where the truth is known, as
the draw of box-error training (``vpcnet train --box-error detected``, vpcnet/box_error.py).

    python scripts/box_error_distribution.py --seq sim_01,sim_02,sim_03,sim_04 \
        --out vpcnet/box_errors/detected_sim.csv

For every crop with at least ``--min-points`` points the labelled box L and the detected box D give the
change of the canonical frame (:func:`kitti_io.canonical.box_change`): ``dyaw = L.yaw - D.yaw``,
``scale = L.l / D.l`` and the label's centre in D's canonical frame. One row per crop, with its drive, frame,
track, class, points and range. Never run on the real samples: the draw must not be fitted to them.
Writes the CSV and, beside it, ``<name>.json`` (the project's provenance and a summary of the draw).
"""
from __future__ import annotations

import argparse
import sys

import numpy as np
import pandas as pd

from harness.inputs.box_sources import BoxSource
from harness.inputs.crops import load_crops
from kitti_io.atomic import atomic_write_json, atomic_write_text
from kitti_io.canonical import box_change
from kitti_io.errors import DataError
from kitti_io.provenance import provenance
from kitti_io.sequences import open_sequence
from kitti_io.sim import ensure_sim_drive

COLUMNS = ["seq", "frame", "track_id", "type", "num_points", "range", "dyaw", "scale", "shift_x", "shift_y",
           "shift_z"]


def measure(seq: str, classes: tuple[str, ...], min_points: int) -> pd.DataFrame:
    """One row per detected crop of ``seq`` with at least ``min_points`` points (COLUMNS)."""
    if not seq.startswith("sim_"):
        raise DataError(None, f"{seq}: the box-error draw is measured on simulated drives only (sim_NN)")
    drive = open_sequence(seq, make_sim=ensure_sim_drive)
    crops = load_crops(drive, classes=classes, box_source=BoxSource("detected"), progress=False)
    rows = []
    for key, c in sorted(crops.crops.items()):
        if len(c.points) < min_points:
            continue
        d = crops.detections[key].box
        dyaw, scale, shift = box_change(c.box, d)
        rows.append([seq, c.frame, c.track_id, c.type, len(c.points), float(np.hypot(c.box.x, c.box.y)),
                     dyaw, scale, *shift])
    return pd.DataFrame(rows, columns=COLUMNS)


def summary(t: pd.DataFrame) -> dict:
    yaw180 = np.degrees(np.abs(np.mod(t["dyaw"] + np.pi / 2, np.pi) - np.pi / 2))
    return {"crops": len(t), "tracks": int(t.groupby(["seq", "track_id"]).ngroups),
            "flipped_share": float((np.abs(t["dyaw"]) > np.pi / 2).mean()),
            "yaw_mod180_deg_quantiles": {q: float(np.quantile(yaw180, q)) for q in (0.5, 0.9, 0.99)},
            "shift_xz_quantiles": {q: float(np.quantile(np.hypot(t["shift_x"], t["shift_z"]), q))
                                   for q in (0.5, 0.9, 0.99)},
            "scale_quantiles": {q: float(np.quantile(t["scale"], q)) for q in (0.01, 0.5, 0.99)}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seq", required=True, help="comma-separated simulated validation drives (sim_NN)")
    ap.add_argument("--classes", default="Car,Van")
    ap.add_argument("--min-points", type=int, default=20)
    ap.add_argument("--out", required=True, help="the CSV to write")
    args = ap.parse_args(argv)
    classes = tuple(args.classes.split(","))
    table = pd.concat([measure(s, classes, args.min_points) for s in args.seq.split(",")], ignore_index=True)
    atomic_write_text(args.out, table.to_csv(index=False, float_format="%.6g"))
    info = {**provenance({"seq": args.seq, "classes": list(classes), "min_points": args.min_points}),
            "summary": summary(table)}
    atomic_write_json(str(args.out).rsplit(".", 1)[0] + ".json", info)
    print(f"{len(table)} crops -> {args.out}; {info['summary']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
