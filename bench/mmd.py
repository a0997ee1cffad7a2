"""Exact Minimal Matching Distance (harness.metrics.mmd) at the KITTI evaluation size, beside brute force (not a test).

Data (deterministic, canonical frame, car length 1):
- references: the 200 complete shapes of the procedural test split (``harness.inputs.references.
  procedural_references``: seeds 20,000,000..20,000,199, 2,048 FPS points each) and, for each, 4 variants:
  every coordinate axis scaled by its own factor uniform in [0.94, 1.06] and Gaussian jitter of sigma
  0.002 on every point (rng seeded by (shape, variant)): 1,000 references of 2,048 points, variant v of
  shape i at index 200 v + i;
- completions: 500 other procedural cars (the validation split, seeds 10,000,000..10,000,499, 2,048 FPS
  points) with 5 variants each, made like a network's output: N of the 2,048 points chosen at random,
  the cloud scaled per axis by a factor uniform in [0.95, 1.05], Gaussian noise of sigma 0.003 on the
  half facing a random horizontal direction (the "seen" side) and 0.008 on the other half (the
  "hallucinated" side): 2,500 completions of N = 1,024 (or ``--points 2048``) points.

Stages timed: the index (KD-trees, grid), the forward candidate tables for the nodes the completions touch
(the only stage whose size grows with the references times the grid), the search (bounds and exact
evaluations, ``--workers`` threads), and brute force (``vpcnet.metrics.chamfer`` on every pair) on a
subset of completions against all references, as pairs per second, compared value by value.

    python bench/mmd.py [--completions 2500] [--references 1000] [--points 1024,2048] [--workers 2]
                        [--brute 20] [--spacing 0.02] [--k 4] [--out results/bench/mmd.md]
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from _common import load_average, load_note
from harness.metrics.mmd import ReferenceIndex, chamfer_pair, mmd, mmd_brute_force
from kitti_io.provenance import write_report

REPO = Path(__file__).resolve().parents[1]


def bench_references(n: int = 1000, base: int = 200) -> np.ndarray:
    """(n, 2048, 3) float32: ``base`` procedural test shapes and scaled/jittered variants (module docstring)."""
    from harness.inputs.references import procedural_references

    shapes = procedural_references(base)
    out = [shapes]
    v = 1
    while sum(len(o) for o in out) < n:
        var = []
        for i, s in enumerate(shapes):
            rng = np.random.default_rng([i, v])
            var.append(s * rng.uniform(0.94, 1.06, 3) + rng.normal(0.0, 0.002, s.shape))
        out.append(np.asarray(var, dtype=np.float32))
        v += 1
    return np.concatenate(out)[:n].astype(np.float32)


def bench_completions(n: int = 2500, points: int = 1024, base: int = 500) -> np.ndarray:
    """(n, points, 3) float32: noisy variants of ``base`` validation-split cars (module docstring)."""
    from harness.inputs.references import procedural_references

    shapes = procedural_references(base, seed_base=10_000_000)
    out = []
    for j in range(n):
        i, v = j % base, j // base
        rng = np.random.default_rng([i, v, 7])
        s = shapes[i]
        pick = s[np.sort(rng.choice(len(s), points, replace=False))] if points < len(s) else s
        a = rng.uniform(0, 2 * np.pi)
        seen = (pick[:, 0] * np.cos(a) + pick[:, 2] * np.sin(a)) > 0
        sigma = np.where(seen, 0.003, 0.008)[:, None]
        out.append(pick * rng.uniform(0.95, 1.05, 3) + rng.normal(0.0, 1.0, pick.shape) * sigma)
    return np.asarray(out, dtype=np.float32)


def _versions() -> str:
    from importlib import metadata

    return ", ".join(f"{p} {metadata.version(p)}" for p in ("numpy", "scipy"))


def _git() -> str:
    """Commit, whether tracked files differ from it, and whether this bench's own files are committed."""
    import subprocess

    def run(*a):
        return subprocess.run(["git", *a], cwd=REPO, capture_output=True, text=True).stdout.strip()

    rev = run("rev-parse", "HEAD")
    dirty = bool(run("status", "--porcelain", "--untracked-files=no"))
    mine = ["harness/metrics/mmd.py", "harness/metrics/mmd_bounds.py", "harness/metrics/mmd_index.py",
            "harness/metrics/mmd_search.py",             "harness/inputs/references.py", "bench/mmd.py"]
    untracked = [f for f in mine if not run("ls-files", f)]
    return (f"git rev-parse HEAD: {rev}; tracked files modified: {'yes' if dirty else 'no'}"
            + (f"; not yet committed: {', '.join(untracked)}" if untracked else ""))


def parse_args(argv=None) -> argparse.Namespace:
    """The command line (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--completions", type=int, default=2500)
    ap.add_argument("--references", type=int, default=1000)
    ap.add_argument("--points", default="1024,2048", help="comma list: points per completion")
    ap.add_argument("--workers", type=int, default=2, help="threads of the search and of the table queries")
    ap.add_argument("--brute", type=int, default=20,
                    help="completions evaluated by brute force against all references (per row)")
    ap.add_argument("--spacing", type=float, default=0.02)
    ap.add_argument("--k", type=int, default=4)
    ap.add_argument("--forms", default="l2", help="comma list of l2, l1")
    ap.add_argument("--out", default=str(REPO / "results/bench/mmd.md"))
    return ap.parse_args(argv)


def measure(refs: np.ndarray, comps: np.ndarray, points: int, form: str, args) -> tuple[tuple, str]:
    """One row: the index and the exact MMD of ``comps`` (n, points, 3) against ``refs`` (R, P, 3), timed,
    beside brute force on the first ``args.brute`` completions (and, for a second rate, on a quarter of those
    with every tree built once). Returns (points, form, index s, MMDResult, MMD s, brute-force pairs/s,
    pairs/s with trees built once) and the line of the agreement check."""
    t0 = time.perf_counter()
    index = ReferenceIndex(refs, spacing=args.spacing, k=args.k, workers=args.workers)
    t_index = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = mmd(comps, index, form=form, workers=args.workers)
    t_mmd = time.perf_counter() - t0
    nb = min(args.brute, len(comps))
    t0 = time.perf_counter()
    bf = mmd_brute_force(comps[:nb], refs, form=form)
    t_bf = time.perf_counter() - t0
    # brute force with every tree built once (the fastest plain loop): a second rate
    sub = [c.astype(np.float64) for c in comps[:max(1, nb // 4)]]
    refs64 = [r.astype(np.float64) for r in refs]
    t0 = time.perf_counter()
    sub_trees = [cKDTree(c) for c in sub]
    vals = [[chamfer_pair(c, r, form, ct, rt) for r, rt in zip(refs64, index.trees)]
            for c, ct in zip(sub, sub_trees)]
    t_bf2 = time.perf_counter() - t0
    assert np.allclose(np.min(vals, axis=1), bf.values[:len(sub)], rtol=0, atol=1e-12)
    rate, rate2 = nb * len(refs) / t_bf, len(sub) * len(refs) / t_bf2
    diff = float(np.abs(bf.values - res.values[:nb]).max())
    same = int((bf.nearest == res.nearest[:nb]).sum())
    check = (f"- {points} points, {form}: brute force on the first {nb} completions x {len(refs)} "
             f"references: max |value difference| {diff:.1e}, same nearest reference {same}/{nb}; "
             f"MMD of the set {res.mmd * 1e3:.4f} x10^-3")
    return (points, form, t_index, res, t_mmd, rate, rate2), check


def report(args, n_refs: int, t_refs: float, rows: list[tuple], checks: list[str], load_start: str,
           load_end: str, busy: str) -> list[str]:
    """The Markdown lines of the report: machine and data, the timing table, the stages, the agreement."""
    w = args.workers
    md = ["# Exact MMD (harness.metrics.mmd) against brute force", "",
          f"{os.cpu_count()} cores; load average (1, 5, 15 min) at the start {load_start}, at the end {load_end} "
          "(other work shares this machine: a load above 2 means the cores were shared and the times are "
          "inflated). " + _versions() + ".",
          f"Data: {args.completions} completions, {n_refs} references of 2,048 points (bench/mmd.py docstring: "
          "200 procedural test cars + 4 scaled/jittered variants each; completions are noisy, rescaled variants of "
          f"500 validation cars; {t_refs:.0f} s to load/make the references). ReferenceIndex(spacing={args.spacing}, "
          f"k={args.k}), {w} workers (threads) for the table queries and the search.", "",
          *([busy, ""] if busy else []),
          "| points | form | index s | forward tables s (nodes, MiB) | search s | **MMD total s** | exact evaluations "
          "| pruned | brute force pairs/s, 1 thread: chamfer / trees built once | brute force, all pairs, est. "
          f"({w} cores, trees built once) | speed-up |",
          "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for points, form, t_index, res, t_mmd, rate, rate2 in rows:
        s = res.stats
        total = t_index + t_mmd
        est = res.pairs_total / rate2 / w
        md.append(f"| {points} | {form} | {t_index:.1f} | {s['forward_table_wall_s']:.1f} "
                  f"({s['forward_table_nodes']:,}, {s['forward_table_bytes'] / 2**20:.0f}) | "
                  f"{s['search_wall_s']:.1f} | "
                  f"**{total:.1f}** | {res.pairs_evaluated:,} of {res.pairs_total:,} "
                  f"({res.pairs_evaluated / args.completions:.2f} per completion) | {100 * res.pruned_fraction:.3f}% | "
                  f"{rate:.0f} / {rate2:.0f} | {est / 60:.0f} min | {est / total:.0f}x |")
    md += ["", "Search time by stage, thread-seconds summed over the completions (the wall time above is "
           f"smaller by up to the {w} threads; 'abandoned': exact evaluations stopped after their forward query "
           "because forward + reverse bound exceeded the best value):", "",
           "| points | form | forward cheap | reverse tables | reverse cheap | reverse tight | forward tight | "
           "exact evaluations | abandoned |",
           "|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
    for points, form, _, res, *_ in rows:
        s = res.stats
        md.append(f"| {points} | {form} | {s['forward_cheap_s']:.1f} | {s['reverse_table_s']:.1f} | "
                  f"{s['reverse_cheap_s']:.1f} | {s['reverse_s']:.1f} | {s['forward_s']:.1f} | {s['exact_s']:.1f} | "
                  f"{int(s['abandoned'])} |")
    md += ["", "Agreement with brute force (`mmd_brute_force`: `vpcnet.metrics.chamfer` on every pair):", "", *checks,
           "", f"- {_git()}", ""]
    return md


def main(argv=None) -> int:
    args = parse_args(argv)
    load_start = load_average()
    busy = load_note()
    t0 = time.perf_counter()
    refs = bench_references(args.references)
    t_refs = time.perf_counter() - t0

    rows, checks = [], []
    for points in [int(v) for v in args.points.split(",")]:
        comps = bench_completions(args.completions, points)
        for form in args.forms.split(","):
            row, check = measure(refs, comps, points, form, args)
            rows.append(row)
            checks.append(check)

    load_end = load_average()
    md = report(args, len(refs), t_refs, rows, checks, load_start, load_end, busy)
    write_report(args.out, md, dict(vars(args)), [sys.argv[0], *(argv if argv is not None else sys.argv[1:])])
    return 0


if __name__ == "__main__":
    sys.exit(main())
