"""Downstream registration of several completions against the baselines no completion may lose to, on the
same pairs: the still baseline (identity rotation, centroid shift), the partial crops with the same solver,
and each other run's completions (the fixed and the fitted template among them).

    python scripts/follow_downstream.py --run NAME=DIR ... [--base template=DIR ...] --out DIR

Each DIR is a ``harness registration`` run (pairs.csv) of one drive, box source, interval and protocol; all
runs must hold the same pairs. For every run: mean and median rotation error of its completed protocol, of
its partial crops and of the still baseline, and the differences (run minus still, minus partial, minus every
other run) of the means and of the medians on the same pairs, 95% intervals resampling whole tracks, both sides
on the same draw (harness.metrics.stats.difference_of_statistics_ci; the difference of medians, not the median of the
per-pair differences, which is 0 wherever most pairs fall back to the same estimate). Then the same means by
the point count of the pair's sparser crop (:data:`POINT_BINS`), since sparse pairs and dense ones fail for
different reasons: each bin's mean of every run, of the partial crops and of the still baseline, and each run's
mean minus the partial crops' (intervals over the tracks with pairs in the bin). Writes DIR/table.md and
DIR/table.json with the project's provenance.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from harness.metrics.registration_stats import STILL_NOTE_PREFIX
from harness.metrics.stats import bootstrap_ci, difference_of_statistics_ci
from kitti_io.atomic import atomic_write_json, atomic_write_text
from kitti_io.errors import DataError
from kitti_io.provenance import provenance, provenance_markdown

KEY = ["track_id", "frame_a", "frame_b"]
#: (label, lowest, highest + 1) of the sparser crop's point count: the bins of ``harness pose``'s table but its
#: last two merged (few pairs have both crops at 500 points or more)
POINT_BINS = (("3-19", 3, 20), ("20-99", 20, 100), (">=100", 100, None))


def _fmt(d: dict) -> str:
    if d.get("estimate") is None:
        return "n/a"
    if d.get("lo") is None:
        return f"{d['estimate']:.2f} (one track)"
    return f"{d['estimate']:.2f} [{d['lo']:.2f}, {d['hi']:.2f}]"


def _fmt_diff(d: dict) -> str:
    if d.get("estimate") is None:
        return "n/a"
    mark = " **<0**" if d.get("hi") is not None and d["hi"] < 0 else ""
    return f"{d['estimate']:+.2f} [{d['lo']:+.2f}, {d['hi']:+.2f}]{mark}" if d.get("lo") is not None else \
        f"{d['estimate']:+.2f}"


def _seq(folder: Path, i: int) -> str:
    """The sequence a registration run folder holds (its summary.json ``seq``); without one, ``#i``, its place in
    the run's list of folders (so the i-th folders of all runs are taken for the same drive)."""
    try:
        return str(json.loads((folder / "summary.json").read_text())["seq"])
    except (OSError, ValueError, KeyError):
        return f"#{i}"


def read_run(folders) -> pd.DataFrame:
    """The registered pairs of one run, pooled over its ``folders`` (one per drive), indexed by ``seq`` and
    :data:`KEY`."""
    parts = []
    for i, folder in enumerate(folders):
        p = pd.read_csv(Path(folder) / "pairs.csv")
        p.insert(0, "seq", _seq(Path(folder), i))
        parts.append(p[np.isfinite(p["rot_err_complete"])])
    return pd.concat(parts, ignore_index=True).set_index(["seq", *KEY])


def compare(runs: dict) -> dict:
    """The statistics of each run on the pairs all runs registered (module docstring). ``runs``: name -> a run
    folder, or a list of folders of several drives pooled (the same drives for every run); the pairs of a track
    are resampled together, tracks of different drives apart."""
    tables = {name: read_run(f if isinstance(f, (list, tuple)) else [f]) for name, f in runs.items()}
    common = sorted(set.intersection(*(set(t.index) for t in tables.values())))
    if not common:
        raise DataError(None, "the runs share no registered pair")
    seqs = sorted({k[0] for k in common})
    # one drive: the track ids themselves (the labels every table before pooling was drawn with)
    groups = np.array([k[1] for k in common]) if len(seqs) == 1 else np.array([f"{k[0]}/{k[1]}" for k in common])
    out = {"pairs": len(common), "tracks": int(len(set(groups))), "runs": {}}
    if len(seqs) > 1:
        out["seqs"] = seqs
    first = tables[next(iter(tables))].loc[common]
    still = first["rot_err_still"].to_numpy(float)
    for name, t in tables.items():
        t = t.loc[common]
        comp, part = t["rot_err_complete"].to_numpy(float), t["rot_err_partial"].to_numpy(float)
        e = {s: {"complete": bootstrap_ci(comp, groups, s).to_dict(),
                 "partial": bootstrap_ci(part, groups, s).to_dict(),
                 "still": bootstrap_ci(still, groups, s).to_dict(),
                 "minus_still": difference_of_statistics_ci(comp, still, groups, s).to_dict(),
                 "minus_partial": difference_of_statistics_ci(comp, part, groups, s).to_dict()}
             for s in ("mean", "median")}
        for other, u in tables.items():
            if other != name:
                oc = u.loc[common]["rot_err_complete"].to_numpy(float)
                for s in ("mean", "median"):
                    e[s][f"minus_{other}"] = difference_of_statistics_ci(comp, oc, groups, s).to_dict()
        notes = t["note"] if "note" in t.columns else pd.Series("", index=t.index)
        gated = notes.fillna("").astype(str).str.startswith(STILL_NOTE_PREFIX).to_numpy()
        if gated.any():  # --still-below: no ICP ran for these pairs, every estimate is the still one
            e["gated"] = float(np.mean(gated))
        if "rot_err_coarse" in t and not gated.all():
            # two-stage: the coarse stage fell back to the still estimate (no turn found), among the pairs it ran on
            kept = np.isclose(t["rot_err_coarse"].to_numpy(float), still, rtol=0, atol=1e-9)
            e["coarse_is_still"] = float(np.mean(kept[~gated]))
        out["runs"][name] = e
    completed = {name: t.loc[common]["rot_err_complete"].to_numpy(float) for name, t in tables.items()}
    out["by_points"] = by_points(first, completed, groups, still)
    return out


def by_points(first: pd.DataFrame, completed: dict[str, np.ndarray], groups: np.ndarray, still: np.ndarray) -> dict:
    """Bin label -> {"pairs", "tracks", "still", "partial", "runs": {name: {"complete", "minus_partial"}}} of the
    shared pairs (``first``: one run's rows of them, for the point counts and the partial crops' errors;
    ``completed``: each run's completed errors on them) whose sparser crop falls in each of :data:`POINT_BINS`
    (means, intervals over tracks)."""
    sparse = np.minimum(first["n_points_a"].to_numpy(), first["n_points_b"].to_numpy())
    part = first["rot_err_partial"].to_numpy(float)
    out = {}
    for label, lo, hi in POINT_BINS:
        m = (sparse >= lo) & (sparse < hi if hi is not None else True)
        if not m.any():
            out[label] = {"pairs": 0, "tracks": 0}
            continue
        g = groups[m]
        b = {"pairs": int(m.sum()), "tracks": int(len(set(g))), "still": bootstrap_ci(still[m], g, "mean").to_dict(),
             "partial": bootstrap_ci(part[m], g, "mean").to_dict(), "runs": {}}
        for name, errors in completed.items():
            comp = errors[m]
            b["runs"][name] = {"complete": bootstrap_ci(comp, g, "mean").to_dict(),
                               "minus_partial": difference_of_statistics_ci(comp, part[m], g, "mean").to_dict()}
        out[label] = b
    return out


def report(result: dict, runs: dict[str, Path]) -> list[str]:
    names = list(result["runs"])
    pooled = f" (drives pooled: {', '.join(result['seqs'])})" if result.get("seqs") else ""
    lines = [f"{result['pairs']} pairs of {result['tracks']} tracks{pooled} registered by every run. Rotation errors "
             "in degrees; 95% intervals resample whole tracks; a paired difference marked **<0** has its whole "
             "interval below 0 (the run beats that baseline). Differences are of the means (of the medians) over the "
             "same pairs; each draw resamples whole tracks for both sides alike.", ""]
    for s in ("mean", "median"):
        lines += [f"## {s.capitalize()} rotation error", "",
                  "| run | completed | partial (same solver) | still | run - still | run - partial | "
                  + " | ".join(f"run - {o}" for o in names) + " |",
                  "|---|---|---|---|---|---|" + "---|" * len(names)]
        for n in names:
            e = result["runs"][n][s]
            lines.append(f"| {n} | {_fmt(e['complete'])} | {_fmt(e['partial'])} | {_fmt(e['still'])} | "
                         f"{_fmt_diff(e['minus_still'])} | {_fmt_diff(e['minus_partial'])} | "
                         + " | ".join("" if o == n else _fmt_diff(e[f"minus_{o}"]) for o in names) + " |")
        lines.append("")
    fell = {n: e["coarse_is_still"] for n, e in result["runs"].items() if "coarse_is_still" in e}
    gated = {n: e["gated"] for n, e in result["runs"].items() if "gated" in e}
    if gated:
        lines += ["Share of pairs the `--still-below` gate gave the still estimate (no ICP, every input): "
                  + ", ".join(f"{n} {100 * v:.1f}%" for n, v in gated.items()) + ".", ""]
    if fell:
        lines += ["Share of pairs whose coarse stage kept the still baseline's estimate (every turn it found was "
                  "beyond its bound)" + (", of the pairs not gated" if gated else "") + ": "
                  + ", ".join(f"{n} {100 * v:.1f}%" for n, v in fell.items()) + ".", ""]
    bins = result.get("by_points", {})
    if bins:
        labels = list(bins)
        lines += ["## Mean rotation error by the sparser crop's points", "",
                  "Pairs binned by the point count of the sparser of their two crops; each run's cell: its mean, then "
                  "its mean minus the partial crops' on the same pairs.", "",
                  "| | " + " | ".join(f"{k} ({bins[k]['pairs']} pairs, {bins[k]['tracks']} tracks)" for k in labels)
                  + " |", "|---|" + "---|" * len(labels)]
        for base in ("still", "partial"):
            lines.append(f"| {base} | " + " | ".join(_fmt(bins[k][base]) if bins[k]["pairs"] else "" for k in labels)
                         + " |")
        for n in names:
            lines.append(f"| {n} | " + " | ".join(
                f"{_fmt(bins[k]['runs'][n]['complete'])} ({_fmt_diff(bins[k]['runs'][n]['minus_partial'])})"
                if bins[k]["pairs"] else "" for k in labels) + " |")
        lines.append("")
    lines += ["Runs:", ""] + [f"- {n}: `{p}`" if isinstance(p, Path) else f"- {n}: " + ", ".join(f"`{f}`" for f in p)
                              for n, p in runs.items()]
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", action="append", required=True,
                    help="NAME=DIR of a harness registration run, or NAME=DIR1,DIR2,... to pool drives")
    ap.add_argument("--title", default="Downstream registration against the baselines")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    runs = {}
    for spec in args.run:
        name, _, folder = spec.partition("=")
        folders = [Path(f) for f in folder.split(",")] if folder else []
        if not folders or not all((f / "pairs.csv").is_file() for f in folders):
            raise SystemExit(f"error: {spec}: give NAME=DIR of a registration run with a pairs.csv")
        runs[name] = folders[0] if len(folders) == 1 else folders
    result = compare(runs)
    prov = provenance({"runs": {k: str(v) if isinstance(v, Path) else [str(f) for f in v] for k, v in runs.items()}})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "table.json", {**result, "provenance": prov})
    atomic_write_text(out / "table.md", "\n".join([f"# {args.title}", "", *report(result, runs), "",
                                                   provenance_markdown(prov)]) + "\n")
    print(f"-> {out}/table.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
