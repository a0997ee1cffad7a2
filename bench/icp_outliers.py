"""Where Open3D's and small_gicp's point-to-point ICP part ways on the real partial pairs (not a test).

bench/icp.py finds the two agree on the median but not on the mean rotation error of the partial crops
(4.66 vs 2.24 deg). This script checks the obvious suspects on the same 232 pairs of tracking_0000 and
writes ``results/bench/icp_outliers.md``:

- stopping: Open3D with its thresholds at 0 (always 10 or 100 iterations) and small_gicp without its
  epsilons (up to 100 iterations);
- the pairs behind the difference: the largest per-pair gaps, with the points per crop and Open3D's
  fitness (share of source points with a correspondence within 0.05 m).

    python bench/icp_outliers.py [--kitti-root ../shared/data/kitti] [--top 8]
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

import icp as B  # bench/icp.py: the same pairs and the same method wrappers
from harness.metrics.rotations import gt_motion, rotation_error_deg, translation_error
from kitti_io.provenance import write_report

REPO = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--kitti-root",
                    default=os.environ.get("KITTI_ROOT", str(REPO.parent / "shared" / "data" / "kitti")))
    ap.add_argument("--top", type=int, default=8)
    ap.add_argument("--out", default=str(REPO / "results" / "bench" / "icp_outliers.md"))
    args = ap.parse_args(argv)
    if not (Path(args.kitti_root) / "tracking").is_dir():
        print(f"skipped: no KITTI tracking data under {args.kitti_root}")
        return 0
    pairs, desc = B._kitti_pairs("tracking_0000", args.kitti_root, None)
    meths = {
        "Open3D (harness): relative fitness / RMSE 1e-6, at most 100 iterations": B.open3d_p2p,
        "Open3D, thresholds 0: exactly 100 iterations": lambda s, t: B.open3d_fixed_iters(s, t, 100),
        "Open3D, thresholds 0: exactly 10 iterations": lambda s, t: B.open3d_fixed_iters(s, t, 10),
        "small_gicp ICP, its stopping rule": lambda s, t: B.small_gicp_reg(s, t, "ICP", 1),
        "small_gicp ICP, epsilons 0, at most 100 iterations": lambda s, t: B.small_gicp_reg(s, t, "ICP", 1, fixed=True),
    }
    res = {k: [] for k in meths}
    fitness = []
    for _key, pa, pb, ba, bb in pairs:
        R_gt, t_gt = gt_motion(ba, bb)
        for k, f in meths.items():
            R, t, info = f(pa, pb)
            res[k].append((rotation_error_deg(R, R_gt), translation_error(t, t_gt)))
            if k.startswith("Open3D (harness)"):
                fitness.append(info["fitness"])
    lines = ["# ICP: where Open3D and small_gicp part ways on the partial crops", "", f"Pairs: {desc}.", "",
             "| method | E_R mean (deg) | E_R median (deg) | E_T mean (m) | E_T median (m) |",
             "|---|---:|---:|---:|---:|"]
    for k, v in res.items():
        a = np.array(v)
        lines.append(f"| {k} | {a[:, 0].mean():.3f} | {np.median(a[:, 0]):.3f} | {a[:, 1].mean():.3f} | "
                     f"{np.median(a[:, 1]):.3f} |")
    o3d_err = np.array(res[next(iter(meths))])
    sg_err = np.array(res["small_gicp ICP, its stopping rule"])
    gap = o3d_err[:, 0] - sg_err[:, 0]
    top = np.argsort(-np.abs(gap))[: args.top]
    share = float(gap[top].sum() / gap.sum()) if gap.sum() else float("nan")
    lines += ["",
              f"The {len(top)} pairs with the largest gap in E_R (Open3D harness vs small_gicp, its stopping rule):",
              "",
              "| track, frames | points a / b | Open3D fitness | Open3D E_R (deg) / E_T (m) | small_gicp E_R (deg) / "
              "E_T (m) |",
              "|---|---:|---:|---:|---:|"]
    for i in top:
        (tid, fa, fb), pa, pb = pairs[i][0], pairs[i][1], pairs[i][2]
        lines.append(f"| {tid}, {fa}-{fb} | {len(pa)} / {len(pb)} | {fitness[i]:.2f} | {o3d_err[i, 0]:.2f} / "
                     f"{o3d_err[i, 1]:.2f} "
                     f"| {sg_err[i, 0]:.2f} / {sg_err[i, 1]:.2f} |")
    low = np.array(fitness) < 0.2
    lines += ["", f"These {len(top)} pairs make {share:.0%} of the difference of the mean rotation errors. "
              f"{int(low.sum())} of {len(pairs)} pairs have an Open3D fitness under 0.2; on the others the mean E_R is "
              f"{o3d_err[~low, 0].mean():.3f} deg (Open3D) vs {sg_err[~low, 0].mean():.3f} deg (small_gicp).", ""]
    write_report(args.out, lines, {k: v for k, v in vars(args).items()},
                 ["python", "bench/icp_outliers.py", *(argv or sys.argv[1:])])
    return 0


if __name__ == "__main__":
    sys.exit(main())
