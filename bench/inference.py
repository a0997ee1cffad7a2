"""Completion latency per crop and training-step time, per preset and model (not a test).

Crops are random clouds of realistic KITTI sizes; inference is timed for the plain forward and for
the factorised fast path ``VPCNet.infer`` (eval mode), at batch 1 and batch 16. Writes
``results/bench/inference.md`` with the load average at the time, since a busy machine inflates
every number here.

    python bench/inference.py [--threads 2] [--presets cpu,paper] [--repeats 5]
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from kitti_io.provenance import write_report
from vpcnet.losses import completion_loss
from vpcnet.model import build_model, config_for, pad_batch

REPO = Path(__file__).resolve().parents[1]


def _timeit(f, n: int) -> float:
    f()
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--presets", default="cpu,paper")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=str(REPO / "results/bench/inference.md"))
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)

    def crops(b, lo, hi):
        return [rng.normal(size=(int(rng.integers(lo, hi + 1)), 3)).astype(np.float32) * 0.2 for _ in range(b)]

    rows = ["| preset | model | batch | forward ms/crop | infer ms/crop | crops/s (infer) |", "|---|---|---:|---:|---:|---:|"]
    train_rows = ["| preset | model | train step, batch 8 (s) |", "|---|---|---:|"]
    for preset in args.presets.split(","):
        for name in ("vpcnet", "pcn"):
            torch.manual_seed(0)
            cfg = config_for(name, preset)
            m = build_model(cfg).eval()
            for b, (lo, hi) in ((1, (300, 300)), (16, (30, 2000))):
                p, k = pad_batch(crops(b, lo, hi))
                with torch.no_grad():
                    fwd = _timeit(lambda: m(p, k), args.repeats) / b
                inf = _timeit(lambda: m.infer(p, k), args.repeats) / b
                rows.append(f"| {preset} | {name} | {b} | {fwd * 1e3:.1f} | {inf * 1e3:.1f} | {1 / inf:.0f} |")
            m.train()
            opt = torch.optim.Adam(m.parameters(), 1e-4)
            p, k = pad_batch(crops(8, 64, 1024))
            gt = torch.rand(8, cfg.num_output, 3) - 0.5

            def step():
                out = completion_loss(m(p, k), gt, gt[:, :cfg.num_coarse], 0.5)
                opt.zero_grad()
                out["total"].backward()
                opt.step()

            train_rows.append(f"| {preset} | {name} | {_timeit(step, max(2, args.repeats // 2)):.3f} |")
            print(rows[-2], rows[-1], train_rows[-1], sep="\n", flush=True)
    md = ["# Completion latency and training step", "",
          f"{args.threads} torch threads; load average at the end {os.getloadavg()[0]:.1f} (other work inflates the numbers).",
          "", *rows, "", *train_rows]
    write_report(args.out, md, vars(args), [sys.argv[0], *(argv or sys.argv[1:])])
    return 0


if __name__ == "__main__":
    sys.exit(main())
