"""The fit of a completion to its points before and after it moved onto the one yaw ICP (issue 32, step 5).

Until 2026-12-25 :func:`harness.completion.pose_refine.align_completion` ran its own ICP (a closed-form
point-to-point step per iteration); since then it calls :func:`harness.geometry.yaw_icp.yaw_icp`, the registration's
solver. This script runs the two on the same crops: ``template_fit``'s fit (five scales, ten yaw starts) of the
fixed template placed in each labelled box moved by a known error (yaw uniform in +-10 deg, 30% of boxes also
turned by 180 deg, shift uniform in +-0.2 m along x and y; seed 0), and compares the fitted boxes with the labels
and with each other. The old code is read from ``--old-commit`` with ``git show``.

    python bench/align_solver_change.py --seq sim_01 --frames 0-60 --out results/bench/align_solver_change.md
    python bench/align_solver_change.py --seq tracking_0000 --kitti-root ../shared/data/kitti --frames 109-153 ...
"""
from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from harness.completion import pose_refine as new
from harness.completion.methods import FittedTemplateMethod
from harness.completion.template import place_template, template_canonical
from harness.inputs.crops import load_crops
from kitti_io.boxes import Box
from kitti_io.extract import parse_frames
from kitti_io.provenance import write_report
from kitti_io.sequences import open_sequence

REPO = Path(__file__).resolve().parents[1]


def _old_module(commit: str):
    src = subprocess.run(["git", "show", f"{commit}:harness/completion/pose_refine.py"], cwd=REPO, check=True,
                         capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / "pose_refine_old.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("pose_refine_old", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["pose_refine_old"] = mod
    spec.loader.exec_module(mod)
    return mod


def _fit(mod, pts, placed, centre, params):
    best = None
    for s in FittedTemplateMethod.scales:
        body = (placed - centre) * s + centre
        res = mod.align_completion(pts, body, centre, params)
        if best is None or res["criterion"] < best[0]["criterion"]:
            best = (res, s)
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seq", default="sim_01")
    ap.add_argument("--kitti-root", default=None)
    ap.add_argument("--frames", default="0-60")
    ap.add_argument("--min-points", type=int, default=30)
    ap.add_argument("--old-commit", default="f0eb68e")
    ap.add_argument("--out", default="results/bench/align_solver_change.md")
    a = ap.parse_args(argv)
    old = _old_module(a.old_commit)
    drive = open_sequence(a.seq, a.kitti_root)
    cs = load_crops(drive, parse_frames(a.frames, drive), notes=False)
    tmpl = np.asarray(template_canonical(1024, None), dtype=np.float64)
    params = new.RefineParams()
    rng = np.random.default_rng(0)
    out = {"old": [], "new": []}
    secs = {"old": 0.0, "new": 0.0}
    for key, c in sorted(cs.crops.items()):
        if len(c.points) < a.min_points:
            continue
        b = c.box
        dyaw = np.radians(rng.uniform(-10, 10)) + (np.pi if rng.uniform() < 0.3 else 0.0)
        dx, dy = rng.uniform(-0.2, 0.2, 2)
        start = Box(b.x + dx, b.y + dy, b.z, b.l, b.w, b.h, b.yaw + dyaw)
        placed = place_template(start, tmpl)
        pts = np.asarray(c.points, dtype=np.float64)[:, :3]
        for tag, mod in (("old", old), ("new", new)):
            t0 = time.perf_counter()
            res, s = _fit(mod, pts, placed, start.center, params)
            secs[tag] += time.perf_counter() - t0
            yaw = start.yaw + res["theta"]
            centre = start.center + res["t"]  # the pivot is the box centre: it moves by t
            out[tag].append((abs((yaw - b.yaw + np.pi / 2) % np.pi - np.pi / 2),
                             abs((yaw - b.yaw + np.pi) % (2 * np.pi) - np.pi) > np.pi / 2,
                             float(np.linalg.norm((centre - b.center)[:2])), res["criterion"], res["theta"], s))
    n = len(out["new"])
    lines = [f"# The fit of a completion to its points: own ICP ({a.old_commit}) against the one yaw ICP", "",
             f"{a.seq} frames {a.frames}: {n} labelled crops with >= {a.min_points} points; `template_fit`'s fit of "
             "the template placed in the labelled box moved by a known error (yaw U(+-10 deg), 30% also turned by "
             "180 deg, shift U(+-0.2 m) in x and y; seed 0). Errors of the fitted box against the label.", "",
             "| solver | heading error mod 180, mean / median (deg) | flipped | centre error xy, mean / median (m) "
             "| criterion, mean | time (s) |", "|---|---|---|---|---|---|"]
    for tag, name in (("old", f"own closed-form ICP ({a.old_commit})"), ("new", "harness.geometry.yaw_icp")):
        e = np.degrees([r[0] for r in out[tag]])
        f = np.mean([r[1] for r in out[tag]])
        ce = np.array([r[2] for r in out[tag]])
        cr = np.mean([r[3] for r in out[tag]])
        lines.append(f"| {name} | {e.mean():.3f} / {np.median(e):.3f} | {100 * f:.1f}% | {ce.mean():.4f} / "
                     f"{np.median(ce):.4f} | {cr:.5f} | {secs[tag]:.1f} |")
    dth = np.degrees([abs((o[4] - w[4] + np.pi) % (2 * np.pi) - np.pi) for o, w in zip(out["old"], out["new"])])
    dcrit = np.array([w[3] - o[3] for o, w in zip(out["old"], out["new"])])
    lines += ["", f"Per crop, new against old: |turn difference| median {np.median(dth):.4f} deg, 95th percentile "
              f"{np.quantile(dth, 0.95):.3f} deg, above 0.1 deg on {100 * np.mean(dth > 0.1):.1f}% of crops; "
              f"heading (flip) choice differs on {sum(o[1] != w[1] for o, w in zip(out['old'], out['new']))}, "
              f"scale choice on {sum(o[5] != w[5] for o, w in zip(out['old'], out['new']))}; criterion lower with "
              f"the new solver on {(dcrit < -1e-9).sum()}, higher on {(dcrit > 1e-9).sum()} (mean difference "
              f"{dcrit.mean():+.6f}). Times are the sum over crops on one thread; the machine's load is not "
              "controlled here."]
    write_report(a.out, lines, {"seq": a.seq, "frames": a.frames, "min_points": a.min_points,
                                "old_commit": a.old_commit})
    return 0


if __name__ == "__main__":
    sys.exit(main())
