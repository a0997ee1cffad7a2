"""Cost of one completion against the size of the input crop (not a test).

``VPCNet.infer`` at batch 1, cpu preset, vpcnet and pcn, for crops of 10 ... 10,000 points (random in a
car-sized canonical box; shipped weights where they load). Reports the median time, the matmul FLOPs of
the call (FlopCounterMode), the refiner's FPS time, the fitted log-log slope (overall and over the top
decade) and a least-squares fit ``t = a + b N``. The decoder (coarse FC, folding, refiner) has a fixed
size, so the expectation is a near-constant cost plus a linear encoder term, i.e. a slope well below 1
for small crops that approaches 1 only where the encoder dominates; the refiner's FPS runs on N + M
points (M the output size) when the refiner samples from the input too.

    python bench/inference_scaling.py [--threads 2] [--sizes 10,30,100,300,1000,3000,10000] [--quick]
"""
from __future__ import annotations

import argparse
import sys

import numpy as np
import torch

from _common import REPO, machine_note, matmul_gflops, model_flops, random_crop, timeit
from inference import fps_time, load_bench_model
from kitti_io.provenance import write_report
from vpcnet.model import pad_batch


def slope(x, y) -> float:
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=2, help="torch threads (default 2, the project machine's cores)")
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--models", default="vpcnet,pcn")
    ap.add_argument("--sizes", default="10,30,100,300,1000,3000,10000")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--quick", action="store_true", help="few repeats, for a smoke run")
    ap.add_argument("--out", default=str(REPO / "results/bench/inference_scaling.md"))
    args = ap.parse_args(argv)
    if args.quick:
        args.repeats = min(args.repeats, 3)
    torch.set_num_threads(args.threads)
    peak = matmul_gflops(args.threads, repeats=3 if args.quick else 9)
    sizes = [int(v) for v in args.sizes.split(",")]
    md_tables, summary = [], []
    for name in args.models.split(","):
        model, source = load_bench_model(name, args.preset)
        rows = [f"### {name} ({args.preset} preset, {source})", "",
                "| points | infer ms (median / best) | GFLOP | bound ms | ratio | FPS ms | encoder share of FLOPs |",
                "|---:|---:|---:|---:|---:|---:|---:|"]
        ts, fl = [], []
        base = None
        for n in sizes:
            rng = np.random.default_rng(n)
            pts, mask = pad_batch([random_crop(rng, n)])
            row_peak = matmul_gflops(args.threads, repeats=5)  # the rate right before this row
            t = timeit(lambda: model.infer(pts, mask), args.repeats)
            f = model_flops(lambda: model.infer(pts, mask))["total"]
            fps = fps_time(model, pts, mask, args.repeats)
            if base is None:  # FLOPs that do not depend on N: extrapolate the encoder's linear term to N = 0
                f2 = model_flops(lambda: model.infer(*pad_batch([random_crop(rng, 2 * n)])))["total"]
                base = f - (f2 - f)
            ts.append(t.median)
            fl.append(f)
            bound = f / (row_peak.median * 1e9)
            rows.append(f"| {n} | {t.median * 1e3:.2f} / {t.minimum * 1e3:.2f} | {f / 1e9:.3f} | {bound * 1e3:.2f} | "
                        f"{t.median / bound:.2f} | {fps * 1e3:.2f} | {(f - base) / f:.0%} |")
            print(rows[-1], flush=True)
        x, y = np.array(sizes, float), np.array(ts)
        a, b = np.linalg.lstsq(np.column_stack([np.ones_like(x), x]), y, rcond=None)[0]
        top = x >= x.max() / 10
        s_all, s_top = slope(x, y), slope(x[top], y[top]) if top.sum() >= 2 else float("nan")
        f_arr = np.array(fl, float)
        s_flops, s_flops_top = slope(x, f_arr), slope(x[top], f_arr[top]) if top.sum() >= 2 else float("nan")
        rows += ["",
                 f"- log-log slope of time: {s_all:.2f} over {sizes[0]}-{sizes[-1]} points, {s_top:.2f} over the top "
                 f"decade ({int(x[top].min())}-{int(x.max())}); of FLOPs: {s_flops:.2f} and {s_flops_top:.2f}",
                 f"- least squares t = a + b N: a = {a * 1e3:.2f} ms, b = {b * 1e6:.2f} us per input point "
                 f"(b N = a at N = {a / b:.0f} points)" if b > 0
                 else f"- least squares t = a + b N: a = {a * 1e3:.2f} ms, b <= 0 (noise)",
                 f"- FLOPs independent of N: {base / 1e9:.3f} GFLOP (decoder, refiner, FC layers); per input point: "
                 f"{(fl[-1] - base) / sizes[-1] / 1e3:.0f} kFLOP (encoder)", ""]
        faster = s_top > 1.15
        summary.append(f"- {name}: slope {s_all:.2f} overall, {s_top:.2f} at the top decade: "
                       + ("**faster than linear** at large N (see the FPS column: FPS on N + M points)" if faster else
                          "not faster than linear: a fixed decoder cost plus a linear encoder term"))
        md_tables += rows
    md = [f"# Completion cost against input size (batch 1, {args.preset} preset)", "",
          *machine_note(args.threads, peak), "",
          "Bound = matmul FLOPs of the call / the matmul rate (torch.mm 2048^3, median of 5) measured right before "
          "the row; ratio = time / bound. The encoder is a "
          "point-wise MLP with max-pools, linear in N; the decoder has a fixed size. FPS (vpcnet only) samples the "
          "output size from the N input + M dense points.", "", *summary, "", *md_tables]
    write_report(args.out, md, vars(args), [sys.argv[0], *(argv if argv is not None else sys.argv[1:])])
    return 0


if __name__ == "__main__":
    sys.exit(main())
