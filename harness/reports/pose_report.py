"""The summary (numbers) and the report (Markdown) of ``harness pose`` runs (:mod:`harness.protocols.pose`)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from harness.metrics.box_metrics import ERROR_COLUMNS
from harness.reports.report import interval_text, markdown_table
from kitti_io.atomic import atomic_write_json, atomic_write_text
from kitti_io.provenance import provenance_markdown

__all__ = ["summarize_pose", "write_pose_report", "SUCCESS", "HIGHER_BETTER", "POINT_BINS"]

#: columns where a larger value is better (the IoUs); the others are errors.
HIGHER_BETTER = {"bev_iou", "iou_3d"}
#: success criteria: (name, column, threshold, "<" or ">").
SUCCESS = (("heading mod 180 < 5 deg", "heading_err_180", 5.0, "<"),
           ("heading mod 360 < 5 deg", "heading_err_360", 5.0, "<"),
           ("flipped (mod 360 > 90 deg)", "heading_err_360", 90.0, ">"),
           ("axes swapped (mod 180 > 45 deg)", "heading_err_180", 45.0, ">"),
           ("centre xy < 0.2 m", "centre_err_xy", 0.2, "<"),
           ("BEV IoU > 0.7", "bev_iou", 0.7, ">"),
           ("3D IoU > 0.5", "iou_3d", 0.5, ">"))
#: crop point-count bins of the breakdown table: [lo, hi).
POINT_BINS = ((3, 20), (20, 100), (100, 500), (500, 10 ** 9))
_LABELS = {"heading_err_360": "heading mod 360 (deg)", "heading_err_180": "heading mod 180 (deg)",
           "centre_err_xy": "centre xy (m)", "centre_err_3d": "centre 3D (m)", "bev_iou": "BEV IoU",
           "iou_3d": "3D IoU"}


def summarize_pose(rows: pd.DataFrame, order: list[str]) -> dict:
    """Per row model: mean and median of every error with 95% track-resampled intervals, success shares
    (:data:`SUCCESS`) with intervals, medians, the flipped share (heading mod 360 off by more than 90 deg) and the
    share with the axes swapped (heading mod 180 off by more than 45 deg) by point count; paired differences
    (model minus base, per crop) of every model against ``partial`` and ``template``, means and medians with
    intervals and the Wilcoxon test; and the verdict on whether a better shape gives a better box.

    Args:
        rows: pose.csv (:func:`harness.protocols.pose.pose_columns`).
        order: the row models in report order.
    """
    from harness.metrics.stats import bootstrap_ci, describe, paired_comparison, track_groups

    models: dict = {}
    for m in order:
        sub = rows[rows["model"] == m]
        g = track_groups(sub)
        entry = {"crops": int(len(sub)), "tracks": int(len(set(g))),
                 "refined": int((sub["iterations"] > 0).sum())}
        for col in ERROR_COLUMNS:
            entry[col] = describe(sub[col].to_numpy(dtype=float), g)
        shares = {}
        for name, col, thr, op in SUCCESS:
            v = sub[col].to_numpy(dtype=float)
            ok = np.isfinite(v)
            hit = (v < thr) if op == "<" else (v > thr)
            shares[name] = bootstrap_ci(np.where(ok, hit, np.nan), g, "share").to_dict()
        entry["success"] = shares
        bins = {}
        for lo, hi in POINT_BINS:
            b = sub[(sub["num_points"] >= lo) & (sub["num_points"] < hi)]
            bins[f"{lo}-{hi - 1}" if hi < 10 ** 9 else f">={lo}"] = {
                "crops": int(len(b)), **{col: (float(b[col].median()) if len(b) else None) for col in ERROR_COLUMNS},
                "flipped": float((b["heading_err_360"] > 90.0).mean()) if len(b) else None,
                "swapped": float((b["heading_err_180"] > 45.0).mean()) if len(b) else None}
        entry["by_points"] = bins
        models[m] = entry
    paired: dict = {}
    for base in ("partial", "template"):
        if base not in order:
            continue
        for m in order:
            if m == base or (base == "template" and m == "partial"):
                continue
            paired.setdefault(f"vs {base}", {})[m] = paired_comparison(rows, m, base, ERROR_COLUMNS,
                                                                       statistics=("mean", "median"))
    return {"models": models, "paired": paired, "order": list(order), "verdict": _verdict(paired, order)}


def _direction(ci: dict, col: str) -> str:
    """'better', 'worse' or 'no clear difference' from a paired mean difference interval (model - base)."""
    lo, hi = ci.get("lo"), ci.get("hi")
    if lo is None or hi is None:
        return "no interval"
    if lo > 0 or hi < 0:  # the interval excludes 0
        up = lo > 0
        return "better" if up == (col in HIGHER_BETTER) else "worse"
    return "no clear difference"


def _verdict(paired: dict, order: list[str]) -> dict:
    """Per model against the template (the same procedure with an average car's shape): the direction of the
    BEV IoU, centre xy and heading-mod-180 mean differences, and one sentence; none when the intervals rest
    on fewer than :data:`harness.metrics.verdict.MIN_TRACKS` tracks (the estimates instead)."""
    from harness.metrics.verdict import enough_tracks, too_few_text

    vs = paired.get("vs template", {})
    groups = [res["bev_iou"]["difference_mean"].get("groups") for res in vs.values()]
    tracks = min((g for g in groups if g is not None), default=None)
    if vs and not enough_tracks(tracks):
        diffs = "; ".join(f"{m} {res['bev_iou']['difference_mean']['estimate']:+.3f}" for m, res in vs.items()
                          if res["bev_iou"]["difference_mean"].get("estimate") is not None)
        return {"per_model": {m: {col: "too few tracks" for col in ("bev_iou", "centre_err_xy", "heading_err_180",
                                                                     "heading_err_360")} for m in vs},
                "tracks": tracks,
                "sentence": f"No verdict: {too_few_text(tracks)}. BEV IoU mean difference against the template's "
                            f"average car: {diffs or 'n/a'}."}
    per = {}
    for m, res in vs.items():
        per[m] = {col: _direction(res[col]["difference_mean"], col)
                  for col in ("bev_iou", "centre_err_xy", "heading_err_180", "heading_err_360")}
    nets = [m for m in order if m not in ("partial", "template", "truth") and m in per]
    better = [m for m in nets if per[m]["bev_iou"] == "better"]
    worse = [m for m in nets if per[m]["bev_iou"] == "worse"]
    parts = []
    if nets:
        if better and not worse:
            parts.append(f"Yes for {', '.join(better)}: a network's shape gives a better box than the template's "
                         "average car (BEV IoU mean difference interval above 0)"
                         + (f"; {', '.join(m for m in nets if m not in better)} show no clear difference"
                            if len(better) < len(nets) else "") + ".")
        elif worse and not better:
            parts.append(f"No: {', '.join(worse)} give worse boxes than the template's average car (BEV IoU mean "
                         "difference interval below 0)"
                         + (f"; {', '.join(m for m in nets if m not in worse)} show no clear difference"
                            if len(worse) < len(nets) else "") + ".")
        elif better and worse:
            parts.append(f"Mixed: {', '.join(better)} give better boxes than the template, {', '.join(worse)} worse "
                         "(BEV IoU mean difference intervals).")
        else:
            parts.append("No network's box differs clearly from the template's in BEV IoU (every mean difference "
                         "interval contains 0): the networks' shapes buy no better box than an average car.")
    if "truth" in per:
        t = per["truth"]["bev_iou"]
        parts.append({"better": "The true shape does give a better box than the template (so a better shape can help "
                                "this procedure).",
                      "worse": "Even the true shape gives a worse box than the template.",
                      }.get(t, "Even the true shape's box does not differ clearly from the template's."))
    return {"per_model": per, "tracks": tracks, "sentence": " ".join(parts)}


# ------------------------------------------------------------------------------------ report


def _headline(summary: dict) -> pd.DataFrame:
    rows = []
    for m in summary["order"]:
        e = summary["models"][m]
        rows.append({"row": m, "crops": e["crops"], "refined": e["refined"],
                     "heading mod 180 median (deg)": interval_text(e["heading_err_180"]["median"], 2),
                     "heading mod 180 mean (deg)": interval_text(e["heading_err_180"]["mean"], 2),
                     "heading mod 360 mean (deg)": interval_text(e["heading_err_360"]["mean"], 1),
                     "centre xy median (m)": interval_text(e["centre_err_xy"]["median"], 3),
                     "centre 3D mean (m)": interval_text(e["centre_err_3d"]["mean"], 3),
                     "BEV IoU mean": interval_text(e["bev_iou"]["mean"], 3),
                     "3D IoU mean": interval_text(e["iou_3d"]["mean"], 3)})
    return pd.DataFrame(rows)


def _success(summary: dict) -> pd.DataFrame:
    rows = []
    for m in summary["order"]:
        s = summary["models"][m]["success"]
        rows.append({"row": m, **{name: interval_text(s[name], 1, percent=True) for name, *_ in SUCCESS}})
    return pd.DataFrame(rows)


def _paired(summary: dict, base: str) -> pd.DataFrame:
    rows = []
    for m, res in summary["paired"].get(f"vs {base}", {}).items():
        row = {"row": m}
        for col in ("heading_err_180", "heading_err_360", "centre_err_xy", "bev_iou", "iou_3d"):
            row[f"{_LABELS[col]} mean diff"] = interval_text(res[col]["difference_mean"], 3)
        row["BEV IoU median diff"] = interval_text(res["bev_iou"]["difference_median"], 3)
        p = res["bev_iou"]["wilcoxon"]["p_value"]
        row["BEV IoU Wilcoxon p"] = "" if p is None else f"{p:.3g}"
        rows.append(row)
    return pd.DataFrame(rows)


def _by_points(summary: dict) -> pd.DataFrame:
    rows = []
    for m in summary["order"]:
        for b, e in summary["models"][m]["by_points"].items():
            rows.append({"row": m, "points": b, "crops": e["crops"],
                         "heading mod 180 median (deg)": e["heading_err_180"],
                         "centre xy median (m)": e["centre_err_xy"], "BEV IoU median": e["bev_iou"],
                         "flipped share": e.get("flipped"), "axes swapped share": e.get("swapped")})
    return pd.DataFrame(rows)


def write_pose_report(out: Path, rows: pd.DataFrame, summary: dict) -> None:
    """``out/summary.json`` and ``out/summary.md`` (headline first)."""
    from harness.inputs.track_heading import FULL_POINTS
    from harness.reports.summary_verdicts import pose_verdict_lines, pose_verdicts

    out = Path(out)
    summary["verdicts"] = pose_verdicts(summary, rows)  # the opening of summary.md
    atomic_write_json(out / "summary.json", summary)
    rows_txt = ", ".join(f"`{m}`" for m in summary["order"])
    lines = [f"# Pose by box refinement: {summary.get('seq', '')}", "", *pose_verdict_lines(summary),
             f"Rows: {rows_txt}. `partial` is the starting box fitted to the partial points alone (no "
             "refinement); `template` refines it with the fixed template car; each network refines it with its "
             "completion" + ("; `truth` refines it with the vehicle's true shape (simulated drive): the best "
                             "any completion could do with this procedure" if summary.get("has_truth") else "")
             + ". Errors against the labelled boxes; 95% intervals resample whole tracks "
             f"({summary['scored_crops']} crops of {summary['crops']} with >= {summary['min_points']} points; "
             f"{summary['refined_crops']} refined, the rest keep the start box).", "",
             "## Headline", "", markdown_table(_headline(summary)), "",
             f"**Does a better shape give a better box?** {summary['verdict']['sentence']}", "",
             "## Success rates (share of crops, 95% intervals)", "", markdown_table(_success(summary)), ""]
    for base in ("partial", "template"):
        t = _paired(summary, base)
        if len(t):
            lines += [f"## Paired differences vs `{base}` (row minus {base}, per crop; negative errors and positive "
                      "IoUs are gains)", "", markdown_table(t), ""]
    lines += ["## Medians, flipped and axes-swapped shares by crop point count", "",
              markdown_table(_by_points(summary), 3), "",
              "## Settings", "",
              f"- Start boxes: {summary.get('box_source_description', '')}.",
              f"- Refinement: {summary.get('refine_description', '')}.",
              *([f"- Track heading vote: every row's boxes then turned (by 90, 180 or 270 deg) where the other "
                 f"crops of their track within {summary['track_heading']} frames say so, each voting with its point "
                 f"count up to {FULL_POINTS} (harness.inputs.track_heading; no label read)."]
                if summary.get("track_heading") else []),
              "- The criterion uses no label. Parameters were chosen on sim_00 only.",
              "- Heading mod 360 counts a car facing backwards as 180 deg off; heading mod 180 removes that "
              "ambiguity. Centre xy: bottom-centre distance in the ground plane; centre 3D: distance of the "
              "geometric centres. BEV IoU from the rotated footprints (shapely); 3D IoU = BEV intersection x "
              "vertical overlap / union volume.",
              "- Sizes are never refined: they come from the box source (`estimated`: the labelled sizes, and "
              "crops are cut with the labelled box, so the start box is not leak-free; docs/design.md section 7).",
              ""]
    if summary.get("weights"):
        lines += ["## Weights", ""] + [f"- {m}: {w['name']} (sha256 {str(w['sha256'])[:16]})"
                                       for m, w in summary["weights"].items()] + [""]
    if summary.get("provenance"):
        lines += [provenance_markdown(summary["provenance"]), ""]
    atomic_write_text(out / "summary.md", "\n".join(lines))
