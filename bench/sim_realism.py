"""How real the simulated drives look: simulated Car crops against the real KITTI sample.

Compares ``sim_NN`` (default sim_00, made in the simulation cache on first use) with KITTI tracking
sequence 0000 frames 109-153 (../shared/data/kitti): points per car against range (binned quantiles),
the share of crops under 10 / 100 / 1000 points, and points per laser ring for cars at 10-20 m (the ring
of a real point is estimated from its elevation angle, as KITTI's scans carry no ring index). Writes
``results/sim_realism/realism.md``, ``realism.csv`` and ``points_vs_range.png``.

    python bench/sim_realism.py [--sim sim_00] [--kitti-root ../shared/data/kitti]
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from kitti_io.crops import frame_crops
from kitti_io.provenance import write_report
from kitti_io.sequences import open_sequence
from kitti_io.sim.scanners import HDL64E_ELEVATIONS_DEG

REPO = Path(__file__).resolve().parents[1]
SAMPLE = Path(os.environ.get("VPC_SHARED_DATA", REPO.parent / "shared" / "data")) / "kitti"
BINS = [0, 10, 20, 30, 40, 60, 80]


def crop_table(drive, classes=("Car",)) -> pd.DataFrame:
    rows = []
    elev = np.radians(np.asarray(HDL64E_ELEVATIONS_DEG))
    for f in drive.frames:
        for c in frame_crops(drive, f, classes):
            p = c.points[:, :3].astype(np.float64)
            rng = float(np.hypot(*c.box.center[:2]))
            rings = 0
            if len(p):
                e = np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1]))
                rings = len(np.unique(np.abs(e[:, None] - elev[None]).argmin(1)))
            rows.append({"frame": f, "track_id": c.track_id, "range": rng, "points": len(p), "rings": rings})
    return pd.DataFrame(rows)


def summarise(df: pd.DataFrame, name: str) -> pd.DataFrame:
    df = df.assign(bin=pd.cut(df["range"], BINS, right=False))
    g = df.groupby("bin", observed=False)["points"]
    out = pd.DataFrame({"crops": g.size(), "q25": g.quantile(0.25), "median": g.median(), "q75": g.quantile(0.75)})
    out.columns = pd.MultiIndex.from_product([[name], out.columns])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sim", default="sim_00")
    ap.add_argument("--sim-root", default=None, help="KITTI root holding the sim drive (default: the cache)")
    ap.add_argument("--kitti-root", default=str(SAMPLE))
    ap.add_argument("--out", default=str(REPO / "results/sim_realism"))
    args = ap.parse_args(argv)
    if not (Path(args.kitti_root) / "tracking/training/velodyne/0000").is_dir():
        print(f"real KITTI sample not found under {args.kitti_root}: nothing to compare with", file=sys.stderr)
        return 2
    real = open_sequence("tracking_0000", args.kitti_root)
    from kitti_io.sim import ensure_sim_drive  # a sim_NN name: made in the cache on first use
    sim = open_sequence(args.sim, args.sim_root, make_sim=ensure_sim_drive)
    r, s = crop_table(real), crop_table(sim)
    table = summarise(r, "real").join(summarise(s, "sim"))
    table[("ratio", "median sim/real")] = table[("sim", "median")] / table[("real", "median")]
    # The real sample has no Car beyond 40 m, the simulation labels up to 80 m: compare like with like too.
    shares = pd.DataFrame({name: {f"< {k} points{tag}": float((d[d["range"] < lim]["points"] < k).mean())
                                  for lim, tag in ((1e9, ""), (40.0, ", range < 40 m")) for k in (10, 100, 1000)}
                           for name, d in (("real", r), ("sim", s))})
    ring = pd.DataFrame({name: {"crops": int(len(d10)), "rings hit (median)": float(d10["rings"].median()),
                                "points per ring (median)": float((d10["points"] / d10["rings"].clip(lower=1)).median())}
                         for name, d in (("real", r), ("sim", s)) for d10 in [d[(d["range"] >= 10) & (d["range"] < 20)]]})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    flat = table.copy()
    flat.columns = [f"{a}_{b}" for a, b in flat.columns]
    flat.to_csv(out / "realism.csv")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for d, name, m in ((r, "KITTI tracking 0000 (real)", "o"), (s, f"{args.sim} (simulated)", "x")):
        ax.scatter(d["range"], d["points"].clip(lower=0.8), s=10, marker=m, label=name, alpha=0.6)
    ax.set_yscale("log"); ax.set_xlabel("range of the box centre (m)"); ax.set_ylabel("points in the crop")
    ax.set_title("Car crops: points against range"); ax.legend(); fig.tight_layout()
    fig.savefig(out / "points_vs_range.png", dpi=110)
    md = [f"# Simulated vs real LiDAR crops (Car)", "",
          f"Real: KITTI tracking 0000 frames {real.frames[0]}-{real.frames[-1]} ({len(r)} crops). "
          f"Simulated: {args.sim} ({len(sim.frames)} frames, {len(s)} crops).", "",
          "## Points per crop by range (m)", "", table.round(2).to_markdown(), "",
          "## Share of crops with few points", "", shares.round(3).to_markdown(), "",
          "## Cars at 10-20 m: laser rings", "", ring.round(2).to_markdown(), "",
          "Target (issue 3): simulated median within a factor of 1.5 of the real one in every range bin.",
          "![points against range](points_vs_range.png)"]
    write_report(out / "realism.md", md, {"sim": args.sim}, [sys.argv[0], *(argv or sys.argv[1:])])
    return 0


if __name__ == "__main__":
    sys.exit(main())
