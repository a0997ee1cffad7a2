"""Points-in-boxes timing: one ~120k-point frame with 20 boxes, in one vectorised pass.

Uses a real KITTI frame (tracking 0000, frame 130) with its labelled boxes plus boxes placed along the
street up to 20 when the sample is present; otherwise a synthetic frame of the same size.

    python bench/points_in_boxes.py [--repeats 50] [--out results/bench/points_in_boxes.md]
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from kitti_io.boxes import Box, points_in_boxes
from kitti_io.provenance import write_report

REPO = Path(__file__).resolve().parents[1]
SAMPLE = Path(os.environ.get("VPC_SHARED_DATA", REPO.parent / "shared" / "data")) / "kitti"


def load_frame() -> tuple[np.ndarray, list[Box], str]:
    rng = np.random.default_rng(0)
    extra = [Box(float(x), float(y), -1.7, 4.2, 1.8, 1.5, float(rng.uniform(-np.pi, np.pi)))
             for x, y in zip(rng.uniform(-40, 40, 20), rng.choice([-6.0, 6.0], 20))]
    if (SAMPLE / "tracking/training/velodyne/0000/000130.bin").is_file():
        from kitti_io.sequences import open_sequence
        seq = open_sequence("tracking_0000", SAMPLE)
        boxes = [o.box for o in seq.labels(130)]
        return seq.points(130), (boxes + extra)[:20], "KITTI tracking 0000 frame 130"
    pts = np.column_stack([rng.uniform(-60, 60, (120_000, 2)), rng.uniform(-2, 1, 120_000), rng.uniform(0, 1, 120_000)])
    return pts.astype(np.float32), extra, "synthetic 120k points"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--out", default=str(REPO / "results/bench/points_in_boxes.md"))
    args = ap.parse_args(argv)
    pts, boxes, source = load_frame()
    points_in_boxes(pts, boxes)  # warm-up
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        mask = points_in_boxes(pts, boxes)
        times.append((time.perf_counter() - t0) * 1e3)
    t = np.array(times)
    md = ["# points_in_boxes: one frame, all boxes in one pass", "",
          f"Frame: {source}, {len(pts)} points, {len(boxes)} boxes, {int(mask.sum())} points inside boxes.", "",
          "| repeats | median ms | p10 ms | p90 ms | min ms |", "|---:|---:|---:|---:|---:|",
          f"| {args.repeats} | {np.median(t):.2f} | {np.percentile(t, 10):.2f} | {np.percentile(t, 90):.2f} | "
          f"{t.min():.2f} |",
          "", "Target (issue 2): well under 50 ms per frame."]
    write_report(args.out, md, {"repeats": args.repeats}, [sys.argv[0], *(argv or sys.argv[1:])])
    return 0


if __name__ == "__main__":
    sys.exit(main())
