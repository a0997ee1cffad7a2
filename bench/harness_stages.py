"""Wall time and peak memory of each stage of ``harness registration``, and how they grow with frames (not a test).

Runs the whole ``harness registration`` command (shipped cpu-preset VPC-Net, labelled boxes, figures
on) as a user would, each run in its own process with a fresh output folder and a fresh completion
cache under a temporary folder, on:

- ``tracking_0000`` of the real KITTI sample (``--kitti-root``, else ``$KITTI_ROOT``, else
  ``../shared/data/kitti``; skipped, with the reason printed and written, where it is absent), the
  first 5, 10, 20 and 45 frames;
- the simulated drive ``sim_00`` (made in the simulation cache first if it is not there, outside the
  timing), the first 10, 25, 50 and 100 frames.

It reads each run's ``timings.json`` (:func:`harness.runs.timing.read_timings`: load / complete / icp /
write, wall seconds and peak resident memory) and writes ``results/bench/harness_stages.md``: the
stages of the largest run of each sequence, the stages against the number of frames, and the fitted
exponent ``b`` of ``time ~ frames^b`` (least-squares slope in log-log), so that growth faster than
linear (b clearly above 1) is visible. The pair count's own exponent is given beside it: a stage whose
exponent exceeds the pairs' grows faster than the work it is given.

    python bench/harness_stages.py [--quick] [--workers 1] [--kitti-root DIR] [--out results/bench/harness_stages.md]

``--quick``: a smoke run (3 and 6 frames of each sequence).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from harness.runs.timing import STAGES, read_timings
from kitti_io.atomic import atomic_write_text
from kitti_io.provenance import write_report

REPO = Path(__file__).resolve().parents[1]
FULL = {"tracking_0000": (5, 10, 20, 45), "sim_00": (10, 25, 50, 100)}
QUICK = {"tracking_0000": (3, 6), "sim_00": (3, 6)}


def loglog_slope(x, y) -> float | None:
    """Least-squares slope of log(y) on log(x) (None with fewer than 2 usable points)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    ok = (x > 0) & (y > 0) & np.isfinite(y)
    if ok.sum() < 2 or len(np.unique(x[ok])) < 2:
        return None
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


def _kitti_root(arg: str | None) -> tuple[Path | None, str]:
    root = Path(arg or os.environ.get("KITTI_ROOT") or REPO.parent / "shared" / "data" / "kitti").expanduser()
    if not (root / "tracking" / "training" / "velodyne" / "0000").is_dir():
        return None, (f"tracking_0000 skipped: no KITTI tracking sequence 0000 under {root} (set --kitti-root or "
                      "KITTI_ROOT)")
    return root, ""


def run_one(seq: str, frames: list[int], workers: int, kitti_root: Path | None, keep: Path | None) -> dict:
    """One ``harness registration`` process on ``frames`` of ``seq``; its timings and counts."""
    with tempfile.TemporaryDirectory(prefix="harness_stages_") as tmp:
        base = Path(keep) / f"{seq}_{len(frames)}" if keep else Path(tmp)
        out, cache = base / "out", base / "cache"
        cmd = [sys.executable, "-m", "harness.cli", "registration", "--seq", seq, "--frames",
               f"{frames[0]}-{frames[-1]}", "--out", str(out), "--cache", str(cache), "--preset", "cpu",
               "--box-source", "gt", "--workers", str(workers), "--quiet"]
        if kitti_root is not None:
            cmd += ["--kitti-root", str(kitti_root)]
        t = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
        wall = time.perf_counter() - t
        if proc.returncode != 0:
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["(no output)"]
            return {"seq": seq, "frames": len(frames), "error": f"exit {proc.returncode}: {tail[0]}"}
        timings = read_timings(out)
        return {"seq": seq, "frames": len(frames), "process_wall_s": wall, "timings": timings,
                "pairs": timings.get("pairs"), "crops_completed": len(list(cache.glob("*.npy")))}


def _stage_table(r: dict) -> list[str]:
    t = r["timings"]
    total = t["total_s"]
    lines = ["| stage | wall (s) | share of the run | peak RSS at its end (MiB) | rise of the peak (MiB) |",
             "|---|---:|---:|---:|---:|"]
    for name in STAGES:
        s = t["stages"][name]
        lines.append(f"| {name} | {s['wall_s']:.2f} | {100 * s['wall_s'] / total:.0f}% | {s['peak_rss_mb']:.0f} | "
                     f"{s['peak_rss_growth_mb']:.0f} |")
    other = total - sum(t["stages"][n]["wall_s"] for n in STAGES)
    lines.append(f"| (set-up, outside the stages) | {other:.2f} | {100 * other / total:.0f}% | | |")
    lines.append(f"| **harness run** | **{total:.2f}** | 100% | **{t['peak_rss_mb']:.0f}** | |")
    lines.append(f"| process (interpreter start and imports included) | {r['process_wall_s']:.2f} | | | |")
    w = t["stages"]["icp"].get("workers_peak_rss_mb")
    if w:
        lines += ["", f"Peak RSS of an ICP process (this process when --workers 1): {w:.0f} MiB."]
    return lines


def _scaling(rows: list[dict]) -> list[str]:
    ok = [r for r in rows if "timings" in r]
    lines = ["| frames | pairs | crops completed | " + " | ".join(f"{s} (s)" for s in STAGES)
             + " | harness run (s) | process (s) | peak RSS (MiB) |",
             "|---:|---:|---:|" + "---:|" * (len(STAGES) + 3)]
    for r in rows:
        if "timings" not in r:
            lines.append(f"| {r['frames']} | {r['error']} |" + " |" * (len(STAGES) + 4))
            continue
        t = r["timings"]
        lines.append(f"| {r['frames']} | {r['pairs']} | {r['crops_completed']} | "
                     + " | ".join(f"{t['stages'][s]['wall_s']:.2f}" for s in STAGES)
                     + f" | {t['total_s']:.2f} | {r['process_wall_s']:.2f} | {t['peak_rss_mb']:.0f} |")
    if len(ok) >= 2:
        x = [r["frames"] for r in ok]

        def fmt(b):
            return "n/a" if b is None else f"{b:.2f}"

        slopes = [fmt(loglog_slope(x, [r["timings"]["stages"][s]["wall_s"] for r in ok])) for s in STAGES]
        lines.append(f"| **exponent b** (time ~ frames^b) | {fmt(loglog_slope(x, [r['pairs'] for r in ok]))} | "
                     f"{fmt(loglog_slope(x, [r['crops_completed'] for r in ok]))} | " + " | ".join(slopes)
                     + f" | {fmt(loglog_slope(x, [r['timings']['total_s'] for r in ok]))} | "
                     f"{fmt(loglog_slope(x, [r['process_wall_s'] for r in ok]))} | |")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke run: 3 and 6 frames of each sequence")
    ap.add_argument("--workers", type=int, default=1, help="harness --workers (default 1)")
    ap.add_argument("--kitti-root", default=None, help="KITTI root (default $KITTI_ROOT, else ../shared/data/kitti)")
    ap.add_argument("--keep", default=None, help="keep the runs' folders under this folder instead of a temp dir")
    ap.add_argument("--out", default=str(REPO / "results/bench/harness_stages.md"))
    args = ap.parse_args(argv)
    plan = QUICK if args.quick else FULL
    root, skip = _kitti_root(args.kitti_root)
    notes = []
    if skip:
        print(skip, flush=True)
        notes.append(skip)

    from kitti_io.sequences import open_sequence

    results: dict[str, list[dict]] = {}
    for seq, counts in plan.items():
        if seq.startswith("tracking") and root is None:
            continue
        if seq.startswith("sim"):
            print(f"{seq}: making sure the drive is in the simulation cache (outside the timing)", flush=True)
        from kitti_io.sim import ensure_sim_drive  # a sim_NN name: made in the cache on first use
        drive = open_sequence(seq, root if seq.startswith("tracking") else None, make_sim=ensure_sim_drive)
        avail = list(drive.frames)
        rows = []
        for n in counts:
            if n > len(avail):
                notes.append(f"{seq}: {n} frames asked, only {len(avail)} there; run skipped")
                continue
            frames = avail[:n]
            if frames[-1] - frames[0] != n - 1:
                notes.append(f"{seq}: the first {n} frames are not consecutive; run skipped")
                continue
            print(f"{seq}: {n} frames ...", flush=True)
            r = run_one(seq, frames, args.workers, root if seq.startswith("tracking") else None,
                        Path(args.keep) if args.keep else None)
            if "error" in r:
                print(f"  failed: {r['error']}", flush=True)
            else:
                t = r["timings"]
                print(f"  {r['pairs']} pairs: harness {t['total_s']:.1f} s (" + ", ".join(
                    f"{s} {t['stages'][s]['wall_s']:.1f}" for s in STAGES) + f"), peak {t['peak_rss_mb']:.0f} MiB",
                    flush=True)
            rows.append(r)
        results[seq] = rows

    md = ["# Stages of `harness registration`: wall time, peak memory, growth with frames", "",
          ("**Quick smoke run** (--quick): too few frames for the exponents to mean much. " if args.quick else "")
          + f"Each run is the whole `harness registration` command (shipped cpu-preset VPC-Net, labelled boxes, "
          f"figures on, `--workers {args.workers}`, torch's default threads) in its own process, with a fresh "
          "output folder and completion cache. Stage numbers come from the run's `timings.json` "
          "(`harness.runs.timing`): load = opening the sequence and cutting the crops, complete = reading the weights "
          "and completing the crops, icp = registering the pairs, write = tables, figures and summaries. Peak RSS "
          "is the process's high-water mark (VmHWM). Load average at the end: "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (other work on the machine inflates every time here).",
          ""]
    if notes:
        md += [*(f"- {n}" for n in notes), ""]
    for seq, rows in results.items():
        ok = [r for r in rows if "timings" in r]
        md += [f"## {seq}", ""]
        if ok:
            big = max(ok, key=lambda r: r["frames"])
            md += [f"### Stages of the largest run ({big['frames']} frames, {big['pairs']} pairs)", "",
                   *_stage_table(big), ""]
        md += ["### Against the number of frames", "",
               "Exponent b: least-squares slope of log(time) on log(frames); b = 1 is linear growth, b = 2 "
               "quadratic. The pairs' and crops' own exponents say how the work itself grows.", "",
               *_scaling(rows), ""]
    config = {**vars(args), "plan": {k: list(v) for k, v in plan.items()},
              "kitti_root_used": None if root is None else str(root)}
    write_report(args.out, md, config, [sys.argv[0], *(argv if argv is not None else sys.argv[1:])])
    raw = Path(args.out).with_suffix(".json")
    atomic_write_text(raw, json.dumps(results, indent=1, default=str))
    print(f"-> wrote {args.out} (and the raw timings in {raw})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
