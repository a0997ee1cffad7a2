"""summary.json / summary.md of registration runs, and the side-by-side table of ``--compare``."""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

import pandas as pd

from kitti_io.provenance import provenance_markdown

__all__ = ["write_registration_report", "box_caveat", "write_compare_report", "markdown_table"]


def _fmt(v, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def markdown_table(df: pd.DataFrame, digits: int = 4) -> str:
    """A GitHub Markdown table (no dependency on tabulate)."""
    cols = [str(c) for c in df.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for row in df.itertuples(index=False):
        lines.append("| " + " | ".join(_fmt(v, digits) for v in row) + " |")
    return "\n".join(lines)


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def error_columns(summary: dict) -> dict:
    """The registration errors of a run's summary as table columns: mean and median rotation (degrees)
    and translation (metres) error, partial and complete, and the improvements of the means (%)."""
    e, imp = summary["errors"], summary["improvement_pct"]
    cols = {}
    for q, unit in (("rot_err", "rot (deg)"), ("trans_err", "trans (m)")):
        for stat in ("mean", "median"):
            for side in ("partial", "complete"):
                cols[f"{side} {stat} {unit}"] = e[side][q][stat]
    return {**cols, "rot improvement (%)": imp["rot_err_mean"], "trans improvement (%)": imp["trans_err_mean"]}


def box_caveat(box_source: dict, model: str) -> str:
    """The paragraph that says how much of the completed result may come from the box."""
    name = box_source["name"]
    if name == "gt":
        where = ("Completions were made in the **labelled boxes**, the same boxes the ground-truth motion is "
                 "computed from, and mapped back with them.")
    elif name == "noisy":
        where = (f"Completions were made in **labelled boxes with pose noise** (sigma {box_source['sigma_xy']:g} m "
                 f"in x and y, {box_source['sigma_yaw_deg']:g} deg in yaw, drawn per crop from seed "
                 f"{box_source['seed']}; sizes and z unchanged). The completed clouds carry the noisy pose, while "
                 "the ground truth still comes from the labelled boxes.")
    else:
        where = ("Completions were made in **boxes fitted to the partial points alone** (minimum-area rectangle of "
                 "the xy footprint for the yaw, longer side as the length, labelled sizes as prior, box flush with "
                 "the points on the sensor side, bottom at the lowest point; heading "
                 + ("resolved towards the labelled heading, a use of the label" if box_source.get("heading_prior")
                    else "ambiguity of 180 deg kept, not resolved") +
                 "). The crops themselves are still cut out of the scan with the labelled boxes.")
    if model == "template":
        text = ("This is the **template baseline**: every completion is the same fixed car shape (no network) "
                "stretched into its box, so whatever it gains over the partial crops comes from the box, not from "
                "the crop. " + where)
        if name == "gt":
            text += (" Two copies of one shape placed by the labelled boxes differ by exactly the labelled motion, "
                     "so ICP recovers the ground truth up to its own error: this is what the labelled box alone "
                     "gives.")
        return text
    if name == "gt":
        return where + (" A completion therefore sits where its labelled box says, so registering completions partly "
                        "recovers the ground truth by construction: read the completed errors as an upper bound of "
                        "what completion buys. `--box-source noisy` and `--box-source estimated` take the labelled "
                        "pose away, and `--model template` (a fixed car in the box, no network) measures what the "
                        "box alone gives; `--compare` runs them side by side.")
    return where


def _errors_table(summary: dict) -> pd.DataFrame:
    e, imp = summary["errors"], summary["improvement_pct"]
    rows = []
    for inp, label in (("partial", "Partial inputs"), ("complete", "Complete inputs")):
        rows.append([label, e[inp]["rot_err"]["mean"], e[inp]["rot_err"]["median"], e[inp]["trans_err"]["mean"],
                     e[inp]["trans_err"]["median"]])
    rows.append(["Improvement (%)", imp["rot_err_mean"], imp["rot_err_median"], imp["trans_err_mean"],
                 imp["trans_err_median"]])
    return pd.DataFrame(rows, columns=["Inputs", "mean rotation (deg)", "median rotation (deg)",
                                       "mean translation (m)", "median translation (m)"])


def _table5(examples: pd.DataFrame) -> pd.DataFrame:
    return pd.DataFrame({
        "Example": examples["Example"], "track": examples["track_id"],
        "frames": [f"{a}->{b}" for a, b in zip(examples["frame_a"], examples["frame_b"])],
        "points a/b": [f"{a}/{b}" for a, b in zip(examples["n_points_a"], examples["n_points_b"])],
        "Partial: rotation error": examples["rot_err_partial"], "Partial: translation error": examples["trans_err_partial"],
        "Complete: rotation error": examples["rot_err_complete"], "Complete: translation error": examples["trans_err_complete"],
    })


def write_registration_report(out: Path, summary: dict, examples: pd.DataFrame, timings: dict | None = None) -> None:
    """Write ``summary.json`` and ``summary.md`` of one registration run into ``out``.

    ``timings``: the stage timings so far (:meth:`harness.timing.StageTimer.result`), shown as a small
    table in ``summary.md`` (``timings.json`` holds the final numbers).
    """
    out = Path(out)
    _atomic_write(out / "summary.json", json.dumps(summary, indent=1, default=str))
    prov = summary["provenance"]
    cfg = prov["config"]
    w = summary["weights"]
    reasons = summary["not_registered_reasons"]
    pf = {k: summary["errors"][k]["rot_err_paper_form"]["mean"] for k in ("partial", "complete")}
    md = [f"# Registration of partial and completed vehicles: {summary['seq']}", "",
          f"Source crop at frame_a registered onto the crop at frame_b of the same track (interval {cfg['interval']}), "
          f"centred point-to-point ICP (Open3D) from the identity, max correspondence distance "
          f"{cfg['icp_max_dist']:g} m, at most {cfg['icp_max_iter']} iterations; ground truth from the labelled boxes.",
          "",
          f"Completions: **{summary['model']}** ({w['name']}, sha256 `{w['sha256']}`), made in "
          f"{summary['box_source_description']}.", "",
          f"Pairs: **{summary['pairs']}**, registered {summary['registered']}, not registered "
          f"{summary['not_registered']}" + (":" if reasons else "."), ""]
    for k, v in reasons.items():
        md.append(f"- {v} x {k}")
    if reasons:
        md.append("")
    md += ["## Average errors (the paper's Table 4)", "", markdown_table(_errors_table(summary)), "",
           "Rotation error: the geodesic angle `E_R = 2 arccos(|<q_est, q_gt>|)` from unit quaternions; "
           "translation error `E_T = ||t_est - t_gt||` in metres. The paper prints `2 arccos(2<q1,q2>^2 - 1)`, "
           "twice that angle; it is in pairs.csv as the labelled extra columns `rot_err_paper_form_*`"
           + (f" (means: partial {_fmt(pf['partial'])} deg, complete {_fmt(pf['complete'])} deg)"
              if pf["partial"] is not None else "") + ". Improvement: (partial - complete) / partial.", ""]
    share = summary["complete_better_share"]
    if share["rot_err"] is not None:
        md += [f"The completed input has the lower error in {100 * share['rot_err']:.1f}% of the registered pairs "
               f"(rotation) and {100 * share['trans_err']:.1f}% (translation).", ""]
    md += ["## Where the gain comes from", "", box_caveat(summary["box_source"], summary["model"]), "",
           "## Examples (in the form of the paper's Table 5)", "",
           "Registered pairs at evenly spaced ranks of the partial rotation error (easiest to hardest); rotation "
           "error in degrees, translation error in metres. All pairs are in pairs.csv.", "",
           markdown_table(_table5(examples)) if len(examples) else "(no registered pairs)", ""]
    figs = summary.get("figures", {})
    if figs:
        md += ["## Figures", ""]
        if "registration_examples" in figs:
            md += [f"![registration examples]({figs['registration_examples']})", "",
                   "Source (frame_a) moved by the ICP estimate over the target (frame_b), in the target box's frame "
                   "(x along the car, y across, z up): bird's-eye and side views, partial and completed.", ""]
        if "error_distributions" in figs:
            md += [f"![error distributions]({figs['error_distributions']})", ""]
    if timings:
        md += _timings_section(timings)
    md += ["## Configuration", ""]
    for k, v in cfg.items():
        md.append(f"- {k}: `{json.dumps(v, default=str)}`")
    prov_short = {**prov, "config": {}}
    md.append(provenance_markdown(prov_short))
    _atomic_write(out / "summary.md", "\n".join(md) + "\n")


def _timings_section(timings: dict) -> list[str]:
    from .timing import timings_markdown

    return ["## Stage timings", "",
            "Wall seconds and the process's resident-memory high-water mark at the end of each stage "
            "(`timings.json` has the final numbers; the write stage here excludes writing this file).", "",
            *timings_markdown(timings), ""]


def write_compare_report(out: Path, variants: list[tuple[str, dict]], prov: dict) -> pd.DataFrame:
    """``summary.md`` / ``summary.json`` of ``--compare``: one row per (label, summary) of a sub-run."""
    rows = []
    for label, s in variants:
        rows.append({"variant": label, "model": s["model"], "box source": s["box_source"]["name"],
                     "registered": s["registered"], "not registered": s["not_registered"], **error_columns(s)})
    table = pd.DataFrame(rows)
    out = Path(out)
    seq = variants[0][1]["seq"] if variants else ""
    md = [f"# Registration: where the gain comes from ({seq})", "",
          "The same pairs registered on partial crops and on completions made in different boxes. The partial "
          "columns are the same ICP on the same crops in every row; only the completions change. Improvement: "
          "(partial - complete) / partial of the means.", "", markdown_table(table), ""]
    for label, s in variants:
        md += [f"- **{label}** (`{label}/summary.md`): {box_caveat(s['box_source'], s['model'])}", ""]
    md.append(provenance_markdown(prov))
    _atomic_write(out / "summary.md", "\n".join(md) + "\n")
    _atomic_write(out / "summary.json", json.dumps({"variants": {l: {k: v for k, v in s.items() if k != "provenance"}
                                                                 for l, s in variants},
                                                    "table": rows, "provenance": prov}, indent=1, default=str))
    return table
