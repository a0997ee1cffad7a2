"""The follow score's summary and its summary.md (:mod:`harness.protocols.follow` makes the rows; ``harness
tables`` reads them again): mean follow ratio per model and family, turned shares, by range and points bins, with
95% intervals over tracks.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = ["RANGE_BINS", "POINT_BINS", "TURN_MIN_POINTS", "summarize_follow", "follow_report"]


RANGE_BINS = ((0.0, 15.0), (15.0, 30.0), (30.0, np.inf))


POINT_BINS = ((0, 300), (300, 1000), (1000, np.inf))


TURN_MIN_POINTS = 300  # the turn target's crops (issue 31)


def _ci(values: pd.Series, groups: pd.Series, statistic: str = "mean") -> dict:
    from harness.metrics.stats import bootstrap_ci

    return bootstrap_ci(values.to_numpy(np.float64), groups.to_numpy(), statistic=statistic).to_dict()


def summarize_follow(rows: pd.DataFrame, order: list[str]) -> dict:
    """Per model: the mean follow ratio of each family and the share of turned completions (all crops, and
    crops with >= :data:`TURN_MIN_POINTS` points), by range and points bins; 95% intervals over tracks."""
    rows = rows.copy()
    rows["group"] = rows["seq"].astype(str) + "/" + rows["track_id"].astype(str)
    out = {"models": {}, "families": ["yaw", "shift_length", "shift_width", "scale"],
           "turn_min_points": TURN_MIN_POINTS, "tracks": int(rows["group"].nunique())}
    for m in order:
        r = rows[rows["model"] == m]
        if r.empty:
            continue
        e = {}
        for fam in out["families"]:
            f = r[r["family"] == fam]
            e[fam] = _ci(f["ratio"], f["group"])
            e[fam + "_by_range"] = {f"{lo:g}-{hi:g} m": _ci(f["ratio"][(f["range"] >= lo) & (f["range"] < hi)],
                                                             f["group"][(f["range"] >= lo) & (f["range"] < hi)])
                                    for lo, hi in RANGE_BINS}
            e[fam + "_by_points"] = {f"{lo:g}-{hi:g}": _ci(f["ratio"][(f["num_points"] >= lo) & (f["num_points"] < hi)],
                                                           f["group"][(f["num_points"] >= lo) & (f["num_points"] < hi)])
                                     for lo, hi in POINT_BINS}
        t = r[r["family"] == "turn"]
        e["turned"] = _ci(t["turned"], t["group"])
        big = t[t["num_points"] >= TURN_MIN_POINTS]
        e["turned_big"] = _ci(big["turned"], big["group"])
        e["crops"] = int(t["frame"].count())
        out["models"][m] = e
    return out


def _fmt(ci: dict, pct: bool = False) -> str:
    """``0.08 [0.06, 0.10]`` (``pct``: ``9% [0, 20]``); the estimate alone, marked, below
    :data:`harness.metrics.verdict.MIN_TRACKS` tracks."""
    from harness.metrics.verdict import enough_tracks, too_few_text

    if ci.get("estimate") is None:
        return "n/a"
    k = 100.0 if pct else 1.0
    v = f"{k * ci['estimate']:.{0 if pct else 2}f}{'%' if pct else ''}"
    if ci.get("lo") is None:
        return v + " (one track)"
    if not enough_tracks(ci.get("groups")):
        return v + f" ({too_few_text(ci.get('groups'))})"
    return v + f" [{k * ci['lo']:.{0 if pct else 2}f}, {k * ci['hi']:.{0 if pct else 2}f}]"


def follow_report(summary: dict) -> list[str]:
    """summary.md: the verdicts (:func:`harness.reports.summary_verdicts.follow_verdicts`), the headline table (mean
    ratio per family, turned shares), then the bins."""
    from harness.metrics.verdict import MIN_TRACKS
    from harness.reports.summary_verdicts import follow_verdict_lines, follow_verdicts

    fams = summary["families"]
    big = summary["turn_min_points"]
    verdicts = summary.get("verdicts") or follow_verdicts(summary)
    lines = [f"# Follow: do completions move with their points? {summary.get('seq', '')}", "",
             *follow_verdict_lines({**summary, "verdicts": verdicts}),
             f"{summary.get('crops', '?')} crops with >= {summary.get('min_points', '?')} points of "
             f"{summary['tracks']} tracks, labelled boxes. Each crop's points are moved inside its box (yaw "
             "+-5 and +-10 deg, shift +-0.05 car lengths along the length and across, scale x0.9 and x1.1, a "
             "180-deg turn) and completed again in the same box. Follow ratio: the completion's own motion over "
             "the points' (1: it follows the points, 0: it stays on the box; `input` is 1 and `template` 0 by "
             "construction). Turned: share of crops whose completion turns with a 180-deg turn of the points "
             f"(all crops, and crops with >= {big} points). 95% intervals resample whole tracks (none is given over "
             f"fewer than {MIN_TRACKS} tracks).", "",
             "| model | crops | " + " | ".join(f"{f} ratio" for f in fams) + f" | turned | turned (>= {big} pts) |",
             "|---|---|" + "---|" * (len(fams) + 2)]
    for m, e in summary["models"].items():
        lines.append(f"| {m} | {e['crops']} | " + " | ".join(_fmt(e[f]) for f in fams)
                     + f" | {_fmt(e['turned'], True)} | {_fmt(e['turned_big'], True)} |")
    for key, title in (("_by_range", "range"), ("_by_points", "points")):
        lines += ["", f"## Mean follow ratio by {title}", "",
                  f"| model | family | " + " | ".join(next(iter(summary["models"].values()))["yaw" + key]) + " |",
                  "|---|---|" + "---|" * len(next(iter(summary["models"].values()))["yaw" + key])]
        for m, e in summary["models"].items():
            for f in fams:
                lines.append(f"| {m} | {f} | " + " | ".join(_fmt(ci) for ci in e[f + key].values()) + " |")
    prov = summary.get("provenance")
    if prov:
        from kitti_io.provenance import provenance_markdown

        lines += ["", provenance_markdown(prov)]
    return lines
