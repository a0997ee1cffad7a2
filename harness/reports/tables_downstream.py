"""The downstream tables of ``harness tables``: pose by box refinement and protocol agreement.

Apart from :mod:`harness.reports.tables` only to keep that module small; they use the readers and writers of
:mod:`harness.reports.tables_io`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from harness.metrics.stats import N_BOOT
from harness.reports.tables_io import TableResult, command, read_csv, read_json, rel, write

__all__ = ["pose_tables", "agreement_tables"]


def pose_tables(results: Path, out: Path) -> list[TableResult]:
    """The pose table from every ``<seq>/pose*/**/pose.csv`` under ``results`` (``harness tables``)."""
    found = sorted(Path(results).glob("*/pose*/**/pose.csv"))  # ** matches no folder too
    if not found:
        raise FileNotFoundError(results / "<seq>" / "pose" / "pose.csv")
    from harness.metrics.stats import describe

    rows, sources = [], []
    for csv in found:
        table = read_csv(csv, ["seq", "track_id", "model", "heading_err_180", "heading_err_360", "centre_err_xy",
                               "bev_iou"])
        summary = read_json(csv.parent / "summary.json") or {}
        bs = (summary.get("box_source") or {}).get("name", "")
        for model in dict.fromkeys(table["model"]):
            t = table[table["model"] == model]
            g = t["track_id"].to_numpy()
            row = {"run": rel(csv.parent, results), "seq": t["seq"].iloc[0], "start boxes": bs, "row": model,
                   "crops": int(len(t)), "tracks": int(len(set(g)))}
            for col, stat, name in (("heading_err_180", "median", "heading mod 180 median (deg)"),
                                    ("heading_err_360", "mean", "heading mod 360 mean (deg)"),
                                    ("centre_err_xy", "median", "centre xy median (m)"),
                                    ("bev_iou", "mean", "BEV IoU mean")):
                d = describe(t[col].to_numpy(dtype=float), g, N_BOOT, 0.95)[stat]
                row[name], row[f"{name} CI lo"], row[f"{name} CI hi"] = d["estimate"], d["lo"], d["hi"]
            row["flipped"] = float((t["heading_err_360"] > 90).mean())
            rows.append(row)
        sources.append((csv, command(summary)))
    df = pd.DataFrame(rows)
    from harness.reports.report import markdown_table, merge_interval_columns

    intro = ["Vehicle pose by box refinement (`harness pose`): the box fitted to the partial points (`partial`) "
             "refined with each model's completion. Errors against the labelled boxes; brackets: 95% intervals "
             "that resample whole tracks; `flipped`: share of crops whose heading is off by more than 90 deg."]
    files = write(df, out, "pose", "Pose by box refinement", intro,
                  body=markdown_table(merge_interval_columns(df, 3), 3))
    return [TableResult("pose", "Pose by box refinement", df, files, sources)]


def agreement_tables(results: Path, out: Path) -> list[TableResult]:
    """The protocol-agreement table (:func:`harness.reports.agreement.agreement_table`) of ``results``."""
    from harness.reports.agreement import SHAPE_SCORES, agreement_table

    t = agreement_table(results)
    if not len(t):
        raise FileNotFoundError(results / "<seq>" / "registration" / "<run>" / "pairs.csv")
    show = t.copy()
    for score in SHAPE_SCORES:
        if f"rho {score}" not in show:
            continue
        show[f"rho {score}"] = [
            "-" if r is None or not np.isfinite(r) else
            (f"{r:.2f} [{lo:.2f}, {hi:.2f}] ({n})" if lo is not None and np.isfinite(lo) else f"{r:.2f} ({n})")
            for r, lo, hi, n in zip(show[f"rho {score}"], show[f"rho {score} lo"], show[f"rho {score} hi"],
                                    show[f"models {score}"])]
        show = show.drop(columns=[f"rho {score} lo", f"rho {score} hi", f"models {score}"])
    from harness.reports.report import markdown_table

    intro = ["Does the protocol rank the models as their shape quality does? Per sequence and protocol, each model's "
             "downstream mean (rotation error of the completed registration, or the pose errors) and Spearman's rho "
             "between shape quality and downstream quality over models (both oriented so that larger is better: "
             "+1 = the same order). Shape scores: `cd_l1_test` (CD-L1 on the procedural test split, networks only), "
             "`hidden_recall_0.02` (`harness shape` on the sequence), `truth_cd_l1` (against the true shapes, "
             "simulated drives). Brackets: 95% intervals resampling whole tracks of the downstream runs (shape "
             "scores held fixed); parentheses: the number of models. `partial` is the partial-partial baseline of the "
             "same pairs and `still` no registration at all (identity rotation, centroid shift), neither ranked."]
    files = write(t, out, "agreement", "Which protocol agrees with shape quality", intro,
                  body=markdown_table(show, 3))
    return [TableResult("agreement", "Protocol agreement with shape quality", t, files, [])]
