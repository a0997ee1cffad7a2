"""Completion latency of the fast path ``VPCNet.infer`` against the compute bound of this machine (not a test).

For each preset (cpu, paper), model (vpcnet, pcn) and batch size (1 and 16): ms per crop and crops/s of
``VPCNet.infer``, beside the compute bound = the call's matmul FLOPs (counted by
torch.utils.flop_counter.FlopCounterMode on that very call) / the dense float32 matmul rate of this
machine (torch.mm 2048^3, median of repeats), measured in the same run with the same thread count. The
time the bound does not cover is split into: the matmuls themselves at the shapes the call uses (replayed
alone: small or thin matmuls run below the 2048^3 rate), the refiner's farthest point sampling (fpsample,
sequential, one core), and the rest (max-pools, bias/ReLU/tanh, gathers, Python and dispatch overhead).
With ``--baseline`` (default) the ``infer`` of commit 9151d31 (bench/_infer_baseline.py) is timed on
the same inputs, for before/after.

Crops are random clouds in a car-sized canonical box: batch 1 has 300 points, a batch of 16 has sizes
log-uniform in 64-1024 (KITTI car crops have a median of a few hundred points). The cpu preset uses the
shipped weights where they load (so the FPS sees realistic dense clouds), the paper preset a seeded
random initialisation.

    python bench/inference.py [--threads 2] [--presets cpu,paper] [--batches 1,16] [--repeats 10] [--quick]
"""
from __future__ import annotations

import argparse
import sys

import numpy as np
import torch

from _common import (
    REPO,
    OpRecorder,
    crop_sizes,
    machine_note,
    matmul_gflops,
    model_flops,
    random_crop,
    replay_matmuls,
    timeit,
)
from kitti_io.provenance import write_report
from vpcnet.model import pad_batch
from vpcnet.zoo import build_model, config_for

TARGET_RATIO = 1.5


def load_bench_model(name: str, preset: str):
    """The shipped weights for (name, preset) when they exist and fit, else a seeded initialisation."""
    torch.manual_seed(0)
    model = build_model(config_for(name, preset))
    path = REPO / "vpcnet" / "weights" / f"{name}_{preset}.pt"
    source = "random init (seed 0)"
    if path.is_file():
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)["model"]
            model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in state.items()})
            source = f"shipped {path.name}"
        except Exception as e:  # another engineer's format change must not stop the benchmark
            print(f"note: {path.name} not loaded ({e.__class__.__name__}); using a random init", file=sys.stderr)
    return model.eval(), source


def batch_inputs(rng: np.random.Generator, batch: int):
    sizes = [300] if batch == 1 else crop_sizes(rng, batch)
    pts, mask = pad_batch([random_crop(rng, k) for k in sizes])
    return pts, mask, sizes


def fps_time(model, pts, mask, repeats: int) -> float:
    """Seconds of the refiner's FPS step (``refiner_input``) on the dense cloud this call produces."""
    if not model.config.refiner or not model.config.refine_with_input:
        return 0.0
    dense = model.infer(pts, mask).dense
    return timeit(lambda: model.refiner_input(dense, pts, mask), repeats).median


def batch_sweep(args) -> list[str]:
    """crops/s of `vpcnet.complete.complete_canonical` (sorts crops by size, batches them through infer)
    against its batch size, on a set of crops of KITTI-like sizes, cpu preset."""
    from vpcnet.complete import complete_canonical

    rng = np.random.default_rng(42)
    n_crops = 16 if args.quick else 64
    clouds = [random_crop(rng, k) for k in crop_sizes(rng, n_crops)]
    batches = (1, 4, 16) if args.quick else (1, 4, 8, 16, 32, 64)
    lines = ["", f"## Batch size of complete_canonical (cpu preset, {n_crops} crops of 64-1024 points)", "",
             "| model | " + " | ".join(f"batch {b}" for b in batches) + " |", "|---|" + "---:|" * len(batches)]
    for name in args.models.split(","):
        model, _ = load_bench_model(name, "cpu")
        reps = 1 if args.quick else 3
        cells = [f"{n_crops / timeit(lambda: complete_canonical(model, clouds, batch=b), reps).median:.0f}"
                 for b in batches]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
        print(lines[-1], flush=True)
    lines += ["", "crops/s (median). The encoder runs on the valid points only, so padding costs nothing; a larger "
              "batch amortises per-call overhead and the batch-1 GEMVs of the FC layers (memory-bound weight reads)."]
    return lines


def parse_args(argv=None) -> argparse.Namespace:
    """The command line (module docstring); ``--quick`` caps the repeats and picks batches 1,4."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=2, help="torch threads (default 2, the project machine's cores)")
    ap.add_argument("--presets", default="cpu,paper")
    ap.add_argument("--models", default="vpcnet,pcn")
    ap.add_argument("--batches", default=None, help="batch sizes (default 1,16; with --quick 1,4)")
    ap.add_argument("--repeats", type=int, default=10, help="timed calls per configuration (paper preset: half)")
    ap.add_argument("--baseline", action=argparse.BooleanOptionalAction, default=True,
                    help="also time the infer of commit 9151d31 on the same inputs")
    ap.add_argument("--sweep", action=argparse.BooleanOptionalAction, default=True,
                    help="crops/s of complete_canonical against its batch size (cpu preset)")
    ap.add_argument("--quick", action="store_true", help="few repeats, for a smoke run")
    ap.add_argument("--out", default=str(REPO / "results/bench/inference.md"))
    args = ap.parse_args(argv)
    if args.quick:
        args.repeats = min(args.repeats, 3)
    if args.batches is None:
        args.batches = "1,4" if args.quick else "1,16"
    return args


def table_heads(baseline: bool) -> tuple[list[str], list[str]]:
    """Header rows of the main table (with the before/after columns when ``baseline``) and of the table of
    the other aten ops."""
    head = ["| preset | model | batch | points/crop | GFLOP/crop | matmul GFLOP/s | bound ms/crop | infer ms/crop "
            "(median / best) | crops/s | ratio time/bound | ratio without FPS | matmuls alone ms/crop | FPS ms/crop | "
            "rest ms/crop |"
            + (" before ms/crop | speed-up |" if baseline else ""),
            "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
            + ("---:|---:|" if baseline else "")]
    ops_head = ["| preset | model | batch | matmul calls | other aten calls | M elements written by other ops "
                "| largest other ops (M elements) |", "|---|---|---:|---:|---:|---:|---|"]
    return head, ops_head


def measure(model, preset: str, name: str, b: int, reps: int, threads: int, infer_baseline=None
            ) -> tuple[str, dict, str]:
    """One configuration (preset, model, batch ``b``): its row of the main table, its numbers (seconds per
    call) and its row of the other-ops table; ``infer_baseline``: the old infer to time too, or None."""
    rng = np.random.default_rng(1000 * b + 7)
    pts, mask, sizes = batch_inputs(rng, b)
    row_peak = matmul_gflops(threads, repeats=5)  # this row's bound uses the rate right before it
    t = timeit(lambda: model.infer(pts, mask), reps)
    flops = model_flops(lambda: model.infer(pts, mask))
    rec = OpRecorder().record(lambda: model.infer(pts, mask))
    mm_alone = replay_matmuls(rec.matmuls, reps).median
    fps = fps_time(model, pts, mask, reps)
    bound = flops["total"] / (row_peak.median * 1e9)
    rest = t.median - mm_alone - fps
    ratio = t.median / bound
    row = (f"| {preset} | {name} | {b} | {np.mean(sizes):.0f} | {flops['total'] / b / 1e9:.3f} | {row_peak.median:.0f} "
           f"| {bound / b * 1e3:.2f} | {t.median / b * 1e3:.2f} / {t.minimum / b * 1e3:.2f} | {b / t.median:.1f} | "
           f"**{ratio:.2f}** | {(t.median - fps) / bound:.2f} | {mm_alone / b * 1e3:.2f} | {fps / b * 1e3:.2f} | "
           f"{rest / b * 1e3:.2f} |")
    res = {"preset": preset, "model": name, "batch": b, "ratio": ratio, "fps": fps, "bound": bound,
           "time": t.median, "mm_alone": mm_alone}
    if infer_baseline is not None:
        tb = timeit(lambda: infer_baseline(model, pts, mask), reps)
        row += f" {tb.median / b * 1e3:.2f} | {tb.median / t.median:.2f}x |"
        res["before"] = tb.median
    top = sorted(rec.other_ops.items(), key=lambda kv: -kv[1][1])[:4]
    ops_row = (f"| {preset} | {name} | {b} | {len(rec.matmuls)} | {rec.n_other_calls} | "
               f"{rec.n_other_elements / 1e6:.2f} | "
               + ", ".join(f"{k} {v[1] / 1e6:.2f}" for k, v in top) + " |")
    return row, res, ops_row


def report(args, peak, peak_end, weights: dict, rows: list[str], results: list[dict], ops_rows: list[str],
           sweep: list[str]) -> list[str]:
    """The Markdown lines of the report: machine, method, the tables, and why a configuration misses the target."""
    md = ["# Completion latency of VPCNet.infer against the compute bound", "",
          *machine_note(args.threads, peak, peak_end),
          "- weights: " + ", ".join(f"{k}: {v}" for k, v in weights.items()),
          "- inputs: batch 1 = one crop of 300 points; larger batches = sizes log-uniform in 64-1024 (padded batch, "
          "the encoder runs on the valid points only)", "",
          f"Bound = matmul FLOPs of the call (FlopCounterMode on `infer`; mm/addmm/bmm, 2 FLOPs per multiply-add) / "
          f"the matmul rate (torch.mm 2048^3, median of 5) measured right before the row, so that a busy spell "
          f"inflates both sides of the ratio alike. Target: ratio time/bound <= {TARGET_RATIO}. 'matmuls alone' "
          "replays the call's matmuls at their shapes and strides with nothing else; 'FPS' is the refiner's farthest "
          "point sampling step (fpsample, one core, not matmul work); 'rest' = time - matmuls alone - FPS: max-pools, "
          "bias / ReLU / tanh, gathers, Python and dispatch overhead.", "",
          *rows, ""]
    ok = [r for r in results if r["ratio"] <= TARGET_RATIO]
    md += [f"{len(ok)} of {len(results)} configurations meet ratio <= {TARGET_RATIO}.", ""]
    for r in results:
        if r["ratio"] > TARGET_RATIO:
            why = []
            if r["fps"] > 0.2 * r["time"]:
                why.append(f"FPS is {r['fps'] / r['time']:.0%} of the time ({r['fps'] / r['bound']:.2f} bounds on its "
                           "own)")
            if r["mm_alone"] > 1.2 * r["bound"]:
                why.append(f"its matmuls alone take {r['mm_alone'] / r['bound']:.2f}x the 2048^3 rate's time (small or "
                           "thin shapes)")
            rest = r["time"] - r["mm_alone"] - r["fps"]
            if rest > 0.2 * r["time"]:
                why.append(f"non-matmul work and overhead are {rest / r['time']:.0%} of the time")
            md.append(f"- {r['preset']} {r['model']} batch {r['batch']}: ratio {r['ratio']:.2f}; "
                      + ("; ".join(why) or "noise?"))
    md += ["", "## Work the matmul bound does not cover", "",
           "aten ops of one `infer` call other than matmuls (recorded with a TorchDispatchMode; views excluded), "
           "with the elements they write: each is a memory pass, and each call a dispatch.", "", *ops_rows]
    md += sweep
    return md


def main(argv=None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.baseline:
        from _infer_baseline import infer_baseline
    else:
        infer_baseline = None

    peak = matmul_gflops(args.threads, repeats=3 if args.quick else 9)
    print(f"matmul: {peak.median:.0f} GFLOP/s (median), {peak.minimum:.0f} best", flush=True)

    head, ops_rows = table_heads(args.baseline)
    rows, weights = list(head), {}
    results = []
    for preset in args.presets.split(","):
        reps = args.repeats if preset != "paper" else max(2, args.repeats // 2)
        for name in args.models.split(","):
            model, weights[f"{name}/{preset}"] = load_bench_model(name, preset)
            for b in (int(v) for v in args.batches.split(",")):
                row, res, ops_row = measure(model, preset, name, b, reps, args.threads, infer_baseline)
                rows.append(row)
                results.append(res)
                ops_rows.append(ops_row)
                print(row, flush=True)
    sweep = batch_sweep(args) if args.sweep else []
    peak_end = matmul_gflops(args.threads, repeats=3 if args.quick else 9)

    md = report(args, peak, peak_end, weights, rows, results, ops_rows, sweep)
    write_report(args.out, md, vars(args), [sys.argv[0], *(argv if argv is not None else sys.argv[1:])])
    return 0


if __name__ == "__main__":
    sys.exit(main())
