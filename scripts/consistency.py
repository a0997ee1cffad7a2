"""Do the completions of one vehicle agree across views? The bias each model's pair of completions puts into
registration, beside the partial crops' (harness.protocols.consistency).

    python scripts/consistency.py --seq sim_01 --box-source detected --interval 10 --models pcn,template_fit \
        --cache CACHE --out DIR

For every pair of crops of a track that `harness registration` registers (``--interval`` frames apart, both crops
with at least 3 points) and every model: CD-L1 of the two completions under the labelled motion, and the rotation /
translation error of the two-stage protocol's fine ICP started at the labelled motion (the bias); the same for the
partial crops. Writes
DIR/pairs.csv (one row per model and pair) and DIR/summary.md / summary.json (mean and median bias per model, 95%
intervals over tracks, the paired difference against the partial crops) with the project's provenance. With
``--cache`` the completions of a registration run with the same box source and cache are reused.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from harness.completion.completer import complete_cached, make_completer
from harness.inputs.box_sources import BoxSource
from harness.inputs.crops import load_crops
from harness.metrics.rotations import gt_motion
from harness.metrics.stats import bootstrap_ci, difference_of_statistics_ci
from harness.metrics.verdict import MIN_TRACKS
from harness.protocols.consistency import GATES, pair_consistency
from harness.protocols.registration import plan_pairs
from kitti_io.atomic import atomic_write_json, atomic_write_text
from kitti_io.crops import MIN_POINTS
from kitti_io.extract import parse_frames
from kitti_io.provenance import provenance, provenance_markdown
from kitti_io.sequences import open_sequence

COLUMNS = ["seq", "model", "track_id", "frame_a", "frame_b", "cd_truth", "bias_deg", "bias_m"]


def score(seq: str, root, frames, box_source: str, interval: int, models: list[str], cache) -> pd.DataFrame:
    drive = open_sequence(seq, root)
    bs = BoxSource(box_source)
    cs = load_crops(drive, parse_frames(frames, drive), box_source=bs, interval=interval, progress=False,
                    notes=False)
    plan = plan_pairs(cs, MIN_POINTS)  # the pairs `harness registration` registers: both crops with enough points
    keys = plan.need
    clouds = {"partial": {k: cs.crops[k].points[:, :3] for k in keys}}
    tag = bs.cache_tag()
    for m in models:
        items = [(cs.crops[k].points[:, :3], cs.completion_box(k, bs)) for k in keys]
        done = complete_cached(make_completer(m), items, cache, tag, chunk=64, progress=False)
        clouds[m] = dict(zip(keys, done))
    rows = []
    for tid, fa, fb in plan.todo:
        a, b = (fa, tid), (fb, tid)
        R_gt, t_gt = gt_motion(cs.crops[a].box, cs.crops[b].box)
        for m, c in clouds.items():
            row = {"seq": seq, "model": m, "track_id": tid, "frame_a": fa, "frame_b": fb}
            if min(len(c[a]), len(c[b])) < MIN_POINTS:
                rows.append({**row, "cd_truth": np.nan, "bias_deg": np.nan, "bias_m": np.nan})
                continue
            rows.append({**row, **pair_consistency(c[a], c[b], R_gt, t_gt)})
    return pd.DataFrame(rows, columns=COLUMNS)


def summarize(rows: pd.DataFrame) -> dict:
    """Per model: mean and median bias (deg, m) and CD under the truth, 95% intervals over tracks, and the paired
    difference of the mean and the median bias against the partial crops on the pairs both scored."""
    out = {}
    part = rows[rows["model"] == "partial"].set_index(["track_id", "frame_a", "frame_b"])
    for m, t in rows.groupby("model", sort=False):
        t = t.set_index(["track_id", "frame_a", "frame_b"])
        common = t.index.intersection(part.index)
        g = np.array([k[0] for k in common])
        e = {"pairs": int(len(t)), "tracks": int(t.index.get_level_values(0).nunique())}
        for col in ("bias_deg", "bias_m", "cd_truth"):
            v = t[col].to_numpy(float)
            groups = t.index.get_level_values(0).to_numpy()
            e[col] = {s: bootstrap_ci(v, groups, s).to_dict() for s in ("mean", "median")}
        if m != "partial":
            e["bias_deg_minus_partial"] = {s: difference_of_statistics_ci(
                t.loc[common, "bias_deg"].to_numpy(float), part.loc[common, "bias_deg"].to_numpy(float), g,
                s).to_dict() for s in ("mean", "median")}
        out[m] = e
    return out


def _fmt(d: dict, signed: bool = False, digits: int = 2, tracks: int = MIN_TRACKS) -> str:
    """The estimate and its interval; below :data:`MIN_TRACKS` tracks the estimate alone (no interval is given)."""
    if d.get("estimate") is None:
        return "n/a"
    f = f"{{:{'+' if signed else ''}.{digits}f}}"
    if d.get("lo") is None or tracks < MIN_TRACKS:
        return f.format(d["estimate"])
    mark = " **<0**" if signed and d["hi"] < 0 else ""
    return f"{f.format(d['estimate'])} [{f.format(d['lo'])}, {f.format(d['hi'])}]{mark}"


def report(summary: dict, title: str) -> list[str]:
    lines = [f"# {title}", "",
             "Every pair of crops of a track: the two clouds under the labelled motion. Bias: the rotation (deg) and "
             "translation (m) errors of the two-stage protocol's fine ICP (yaw-only, point-to-point, gates "
             f"{', '.join(f'{g:g}' for g in GATES)} m) started at the labelled motion; CD: CD-L1 (m) of the two "
             f"clouds under it. 95% intervals resample whole tracks (none over fewer than {MIN_TRACKS} tracks); "
             "**<0**: the whole interval of the paired difference below 0.", "",
             "| model | pairs | bias mean (deg) | bias median (deg) | bias mean - partial | bias median - partial | "
             "bias mean (m) | CD mean (m) |", "|---|---|---|---|---|---|---|---|"]
    for m, e in summary.items():
        dm, n = e.get("bias_deg_minus_partial"), e["tracks"]
        cells = [_fmt(e["bias_deg"]["mean"], tracks=n), _fmt(e["bias_deg"]["median"], tracks=n),
                 _fmt(dm["mean"], True, tracks=n) if dm else "", _fmt(dm["median"], True, tracks=n) if dm else "",
                 _fmt(e["bias_m"]["mean"], digits=3, tracks=n), _fmt(e["cd_truth"]["mean"], digits=3, tracks=n)]
        lines.append(f"| {m} | {e['pairs']} ({n} tracks) | " + " | ".join(cells) + " |")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seq", required=True)
    ap.add_argument("--kitti-root", default=None)
    ap.add_argument("--frames", default=None)
    ap.add_argument("--box-source", default="detected")
    ap.add_argument("--interval", type=int, default=1)
    ap.add_argument("--models", required=True, help="comma list of --model values")
    ap.add_argument("--cache", default=None, help="completion cache (default OUT/completions)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    models = [m for m in a.models.split(",") if m]
    rows = score(a.seq, a.kitti_root, a.frames, a.box_source, a.interval, models, a.cache or out / "completions")
    summary = summarize(rows)
    prov = provenance({"seq": a.seq, "frames": a.frames, "box_source": a.box_source, "interval": a.interval,
                       "models": models, "gates": list(GATES)})
    atomic_write_text(out / "pairs.csv", rows.to_csv(index=False, float_format="%.6g"))
    atomic_write_json(out / "summary.json", {"models": summary, "provenance": prov})
    title = f"Consistency of completions across views: {a.seq}, {a.box_source} boxes, interval {a.interval}"
    atomic_write_text(out / "summary.md", "\n".join(report(summary, title) + ["", provenance_markdown(prov)]) + "\n")
    print(f"-> {out}/summary.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
