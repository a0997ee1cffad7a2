"""The completeness and shape-quality tables of ``harness tables`` (:mod:`harness.reports.tables`), recomputed from
every sequence's ``completeness.csv`` and ``shape.csv``.
"""
from __future__ import annotations

from pathlib import Path

import pandas as pd

from harness.reports.tables_io import TableResult, read_json, saved_runs, write

__all__ = ["find_completeness_runs", "completeness_table", "COMPLETENESS_STATS", "find_shape_runs", "shape_table",
           "find_follow_runs", "follow_table", "completeness", "shape", "follow"]


# ------------------------------------------------------------------------------------ completeness


def find_completeness_runs(results: Path) -> list[tuple[str, Path]]:
    """(label, folder) of every ``<results>/<seq>/completeness`` run with a completeness.csv."""
    return [(p.parent.parent.name, p.parent) for p in sorted(Path(results).glob("*/completeness/completeness.csv"))]


COMPLETENESS_STATS = [("count", "crops measured"), ("mean", "mean"), ("q00", "min"), ("q10", "q10"),
                      ("q25", "q25"), ("q50", "median"), ("q75", "q75"), ("q90", "q90"), ("q100", "max"),
                      ("share_below_0.5", "share < 0.5")]


def completeness_table(runs: list[tuple[str, pd.DataFrame, dict | None]]) -> pd.DataFrame:
    """Overlap-ratio quantiles per run (:func:`harness.metrics.stats.quantile_table`) from (label, table, json)."""
    from harness.metrics.stats import describe, quantile_table

    rows = []
    for label, table, summary in runs:
        q = quantile_table(table["overlap_ratio"])
        summary = summary or {}
        row = {"run": label, "seq": summary.get("seq", label), "estimator": summary.get("estimator", "coverage"),
               "crops": int(len(table)), "empty": int(table["overlap_ratio"].isna().sum())}
        for k, name in COMPLETENESS_STATS:
            row[name] = q.get(k)
        if "track_id" in table:  # mean and median with intervals that resample whole tracks
            d = describe(table["overlap_ratio"].to_numpy(dtype=float), table["track_id"].to_numpy())
            for stat, name in (("mean", "mean"), ("median", "median")):
                row[f"{name} CI lo"], row[f"{name} CI hi"] = d[stat]["lo"], d[stat]["hi"]
        rows.append(row)
    return pd.DataFrame(rows)


def completeness(results: Path, out: Path) -> list[TableResult]:
    saved, sources = saved_runs(results, find_completeness_runs, "completeness", "completeness.csv", ["overlap_ratio"],
                                "completeness.json")
    t = completeness_table([(label, table, summary) for label, _, table, summary in saved])
    intro = ["Overlap ratio R_o = S_p / S_c of every crop with its completion, by the estimator each run names "
             "(`visible`, the default: the area share of the completed surface that faces and is visible from the "
             "sensor and lies inside the angular footprint of the input returns; `coverage`: the share of "
             "completion points within a coverage radius of an input point, which counts points rather than "
             "area, see results/overlap/overlap_truth.md); quantiles over the measured crops of each run (empty "
             "crops have no ratio), mean and median with 95% intervals that resample whole tracks, recomputed "
             "from its `completeness.csv`. The paper shows these as a histogram (its completeness figure); each "
             "run's completeness_hist.png is that figure."]
    from harness.reports.report import markdown_table, merge_interval_columns

    files = write(t, out, "completeness", "Completeness: overlap-ratio quantiles per sequence", intro,
                  body=markdown_table(merge_interval_columns(t, 3), 3))
    return [TableResult("completeness", "Completeness (overlap ratio quantiles)", t, files, sources)]


# ------------------------------------------------------------------------------------ shape


def _interval_columns(row: dict, name: str, iv: dict | None, scale: float) -> None:
    """``row[name]``, ``row[name CI lo]``, ``row[name CI hi]`` from an interval dict (None where absent), scaled."""
    for col, key in ((name, "estimate"), (f"{name} CI lo", "lo"), (f"{name} CI hi", "hi")):
        row[col] = None if not iv or iv.get(key) is None else iv[key] * scale


def find_shape_runs(results: Path) -> list[tuple[str, Path]]:
    """(label, folder) of every ``<results>/<seq>/shape`` run with a shape.csv and its shape.json."""
    return [(p.parent.parent.name, p.parent) for p in sorted(Path(results).glob("*/shape/shape.csv"))
            if (p.parent / "shape.json").is_file()]


def shape_table(runs: list[tuple[str, pd.DataFrame, dict]]) -> pd.DataFrame:
    """Per run and model, the headline shape scores recomputed from shape.csv with their track intervals
    (:func:`harness.reports.shape_report.summarize_shape`); ``runs``: (label, shape.csv rows, shape.json settings)."""
    from types import SimpleNamespace

    from harness.reports.shape_report import summarize_shape

    rows = []
    for label, table, settings in runs:
        # the run's scoring settings as summarize_shape reads them (a report does not rebuild the protocol's config)
        cfg = SimpleNamespace(models=tuple(settings["models"]), taus=tuple(settings["taus"]),
                              hidden_radius=settings["hidden_radius"], voxel=settings["voxel"],
                              min_hidden=settings["min_hidden"], min_points=settings["min_points"],
                              mmd_forms=tuple(settings.get("mmd_forms", ("l1", "l2"))))
        order = list(dict.fromkeys(table["model"]))
        summary = summarize_shape(table, cfg, order)
        for m, e in summary["models"].items():
            row = {"run": label, "model": m, "crops": e["crops"], "tracks": e["tracks"],
                   "hidden scored": e["hidden_scored"]}
            for col, name, scale in ([(f"hidden_recall_{t:g}", f"hidden recall @{t:g}", 1.0) for t in cfg.taus]
                                     + [("hidden_mean_dist", "hidden mean dist x10^3", 1e3),
                                        ("fidelity_l1", "Fidelity L1 x10^3", 1e3), ("mmd_l1", "MMD L1 x10^3", 1e3),
                                        ("mmd_l2", "MMD L2 x10^4", 1e4),
                                        ("consistency_l1", "Consistency L1 x10^3", 1e3)]
                                     + [(f"truth_hidden_recall_{t:g}", f"true hidden recall @{t:g}", 1.0)
                                        for t in cfg.taus]
                                     + [("truth_cd_l1", "true CD-L1 x10^3", 1e3)]):
                _interval_columns(row, name, e.get(col, {}).get("mean"), scale)
            rows.append(row)
    return pd.DataFrame(rows)


def shape(results: Path, out: Path) -> list[TableResult]:
    saved, sources = saved_runs(results, find_shape_runs, "shape", "shape.csv",
                                ["model", "seq", "track_id", "hidden_recall_0.05"])
    runs = []
    for label, folder, table, _ in saved:
        table["note"] = table["note"].astype(object).fillna("").astype(str) if "note" in table else ""
        runs.append((label, table, read_json(folder / "shape.json") or {}))
    t = shape_table(runs)
    intro = ["Shape quality on real and simulated crops without the box doing the work (`harness shape`): "
             "hidden-surface recall = share of the track-aggregated surface that this frame did not see but "
             "other frames did (H_t) within tau car lengths of the completion, every model in the same labelled "
             "box; Fidelity, MMD and Consistency as PCN (L1 forms; the L2 forms are in each run's summary); "
             "`true` columns against the true shape (simulated drives only). Means over crops with 95% intervals "
             "that resample whole tracks, recomputed from each run's shape.csv. `input` is the raw crop, `other "
             "half` the reference against itself (its floor), `truth` the true shape thinned to 1,024 points."]
    from harness.reports.report import markdown_table, merge_interval_columns

    md = markdown_table(merge_interval_columns(t.dropna(axis=1, how="all"), 3), 3)
    files = write(t, out, "shape", "Shape quality without ground truth (hidden-surface recall, PCN's KITTI metrics)",
                  intro, body=md)
    return [TableResult("shape", "Shape quality (hidden-surface recall, Fidelity, MMD, Consistency)", t, files,
                        sources)]


# ------------------------------------------------------------------------------------ follow


def find_follow_runs(results: Path) -> list[tuple[str, Path]]:
    """(label, folder) of every ``<results>/<seq>/follow`` run with a follow.csv."""
    return [(p.parent.parent.name, p.parent) for p in sorted(Path(results).glob("*/follow/follow.csv"))]


def follow_table(runs: list[tuple[str, pd.DataFrame]]) -> pd.DataFrame:
    """Per run and model: the mean follow ratio of each family and the turned shares, recomputed from
    follow.csv with their track intervals (:func:`harness.reports.follow_report.summarize_follow`)."""
    from harness.reports.follow_report import summarize_follow

    rows = []
    for label, table in runs:
        summary = summarize_follow(table, list(dict.fromkeys(table["model"])))
        for m, e in summary["models"].items():
            row = {"run": label, "model": m, "crops": e["crops"]}
            for key, name, scale in ([(f, f"{f} ratio", 1.0) for f in summary["families"]]
                                     + [("turned", "turned %", 100.0),
                                        ("turned_big", f"turned % (>= {summary['turn_min_points']} pts)", 100.0)]):
                _interval_columns(row, name, e[key], scale)
                row[f"{name} tracks"] = (e[key] or {}).get("groups")  # its own crops' tracks (merge_interval_columns)
            rows.append(row)
    return pd.DataFrame(rows)


def follow(results: Path, out: Path) -> list[TableResult]:
    saved, sources = saved_runs(results, find_follow_runs, "follow", "follow.csv",
                                ["seq", "track_id", "model", "family", "ratio", "turned", "num_points", "range"])
    t = follow_table([(label, table) for label, _, table, _ in saved])
    intro = ["Does a completion follow its vehicle or its box (`harness follow`)? Each crop's points are moved "
             "inside its labelled box (yaw +-5 and +-10 deg, shift +-0.05 car lengths along and across, scale "
             "x0.9 / x1.1, a 180-deg turn) and completed again in the same box; the follow ratio is the "
             "completion's own motion over the points' (1: it follows the points, 0: it stays on the box; "
             "`input` 1 and `template` 0 by construction), turned the share of completions that turn with the "
             "points. Means over crops with 95% intervals that resample whole tracks, recomputed from each run's "
             "follow.csv."]
    from harness.reports.report import markdown_table, merge_interval_columns

    files = write(t, out, "follow", "Follow: do completions move with their points?", intro,
                  body=markdown_table(merge_interval_columns(t, 2), 2))
    return [TableResult("follow", "Follow (completions that move with their points)", t, files, sources)]
