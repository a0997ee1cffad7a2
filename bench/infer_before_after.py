"""CPU-time comparison of ``VPCNet.infer`` against the infer of commit 9151d31, robust to a shared machine.

Wall-clock timings on a machine whose cores other work shares are dominated by waiting (with two
threads, every parallel region waits for the thread that is not scheduled). This script times the
calls by the CPU time of the calling thread (``time.thread_time``), with one torch thread by default so
that all the work is on that thread, alternating the two versions and keeping the minimum over rounds.
It answers "is the new path faster, and how far from the one-thread matmul bound is it" even while the
machine is busy; bench/inference.py gives the wall-clock numbers and must run on a quiet machine.

    python bench/infer_before_after.py [--threads 1] [--presets cpu,paper] [--quick]
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch

from _common import REPO, load_average, model_flops
from _infer_baseline import infer_baseline
from inference import batch_inputs, load_bench_model
from kitti_io.provenance import write_report


def cpu_time(fn, repeats: int) -> float:
    """Minimum CPU time (s) of the calling thread over ``repeats`` calls, after one warm-up call."""
    fn()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.thread_time()
        fn()
        best = min(best, time.thread_time() - t0)
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads (default 1: CPU time of the calling thread is then all the work)")
    ap.add_argument("--presets", default="cpu,paper")
    ap.add_argument("--models", default="vpcnet,pcn")
    ap.add_argument("--batches", default="1,16")
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds (minimum kept)")
    ap.add_argument("--repeats", type=int, default=10, help="calls per round (paper preset: a third)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=str(REPO / "results/bench/infer_before_after.md"))
    args = ap.parse_args(argv)
    if args.quick:
        args.rounds, args.repeats, args.batches = 1, 3, "1,4"
    torch.set_num_threads(args.threads)
    a = torch.randn(2048, 2048)
    b = torch.randn(2048, 2048)
    o = torch.empty(2048, 2048)
    peak = 2 * 2048 ** 3 / cpu_time(lambda: torch.mm(a, b, out=o), 5)
    rows = ["| preset | model | batch | bound ms/crop | before ms/crop | after ms/crop | speed-up | after / bound |",
            "|---|---|---:|---:|---:|---:|---:|---:|"]
    for preset in args.presets.split(","):
        reps = args.repeats if preset != "paper" else max(1, args.repeats // 3)
        for name in args.models.split(","):
            model, _ = load_bench_model(name, preset)
            for bs in (int(v) for v in args.batches.split(",")):
                pts, mask, _ = batch_inputs(np.random.default_rng(1000 * bs + 7), bs)
                before, after = float("inf"), float("inf")
                for _ in range(args.rounds):
                    before = min(before, cpu_time(lambda: infer_baseline(model, pts, mask), reps))
                    after = min(after, cpu_time(lambda: model.infer(pts, mask), reps))
                bound = model_flops(lambda: model.infer(pts, mask))["total"] / peak
                rows.append(f"| {preset} | {name} | {bs} | {bound / bs * 1e3:.2f} | {before / bs * 1e3:.2f} | "
                            f"{after / bs * 1e3:.2f} | {before / after:.2f}x | {after / bound:.2f} |")
                print(rows[-1], flush=True)
    md = ["# VPCNet.infer before (9151d31) and after, by CPU time", "",
          f"- torch threads: {args.threads}; CPU time of the calling thread (time.thread_time), minimum over "
          f"{args.rounds} alternating round(s) of {args.repeats} calls (paper preset: {max(1, args.repeats // 3)})",
          f"- matmul rate by the same clock (torch.mm 2048^3, best of 5): {peak / 1e9:.0f} GFLOP/s; bound = matmul "
          "FLOPs of the new infer call (FlopCounterMode) / that rate",
          f"- load average at the end: {load_average()} (CPU time is little affected by it, wall time much)",
          "- inputs as bench/inference.py (batch 1: 300 points; larger: log-uniform 64-1024); FPS included", "", *rows]
    write_report(args.out, md, vars(args), [sys.argv[0], *(argv if argv is not None else sys.argv[1:])])
    return 0


if __name__ == "__main__":
    sys.exit(main())
