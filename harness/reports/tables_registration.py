"""Tables 4 and 5 of ``harness tables`` (:mod:`harness.reports.tables`): registration errors per run and example pairs,
recomputed from every run's ``pairs.csv``.
"""
from __future__ import annotations

from pathlib import Path

import pandas as pd

from harness.reports.tables_io import TableResult, saved_runs, write

__all__ = ["find_registration_runs", "registration_tables", "REG_COLUMNS", "registration"]


def find_registration_runs(results: Path) -> list[tuple[str, Path]]:
    """(label, folder) of every registration run under ``results``: ``<seq>/registration`` and the
    variants of a ``--compare`` run (``<seq>/registration/<variant>``, label ``<seq>/<variant>``)."""
    runs = []
    for reg in sorted(Path(results).glob("*/registration")):
        if not reg.is_dir():
            continue
        seq_dir = reg.parent.name
        if (reg / "pairs.csv").is_file():
            runs.append((seq_dir, reg))
        for sub in sorted(p for p in reg.iterdir() if p.is_dir() and (p / "pairs.csv").is_file()):
            runs.append((f"{seq_dir}/{sub.name}", sub))
    return runs


REG_COLUMNS = ["track_id", "frame_a", "frame_b", "n_points_a", "n_points_b", "rot_err_partial", "trans_err_partial",
               "rot_err_complete", "trans_err_complete"]


def _still_columns(pairs: pd.DataFrame) -> dict:
    """Mean still-baseline errors (no registration) of the registered pairs, when the run has them."""
    if "rot_err_still" not in pairs:
        return {"still mean rot (deg)": None, "still mean trans (m)": None}
    reg = pairs[pairs["rot_err_partial"].notna()]
    return {"still mean rot (deg)": float(reg["rot_err_still"].mean()) if len(reg) else None,
            "still mean trans (m)": float(reg["trans_err_still"].mean()) if len(reg) else None}


def registration_tables(runs: list[tuple[str, pd.DataFrame, dict | None]]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Table 4 (one row per run) and Table 5 (example rows of every run) from (label, pairs, summary).

    Errors are recomputed from the pairs (:func:`harness.metrics.registration_stats.summarize`); beside each mean and
    median its track-resampled 95% interval (``CI lo`` / ``CI hi`` columns, empty for a run with a single
    track) and the run's number of tracks (registered pairs' distinct track ids); per input the registered pairs
    without an ICP correspondence (fitness 0) and with a rotation error of exactly 0 deg, and the errors over the
    pairs with a correspondence on both inputs (``with corr.:`` columns,
    :func:`harness.reports.report.correspondence_columns`); the number of example
    rows is the run's ``n_examples`` (default 10), chosen as the run chose them
    (:func:`harness.metrics.registration_stats.pick_examples`).
    """
    from harness.metrics.registration_stats import pick_examples, summarize
    from harness.reports.report import correspondence_columns, error_columns

    rows, ex = [], []
    for label, pairs, summary in runs:
        s = summarize(pairs)
        summary = summary or {}
        cfg = (summary.get("provenance") or {}).get("config", {})
        rows.append({"run": label, "seq": summary.get("seq", label.split("/")[0]), "model": summary.get("model", ""),
                     "box source": (summary.get("box_source") or {}).get("name", ""),
                     "protocol": (summary.get("protocol") or {}).get("name", "completed"),
                     "pairs (mode)": (summary.get("pairing") or {}).get("mode", "adjacent"),
                     "icp": (summary.get("icp") or {}).get("backend", "open3d"),
                     "pairs": s["pairs"], "registered": s["registered"], "tracks": s["statistics"]["tracks"],
                     **error_columns(s, intervals=True), **_still_columns(pairs),
                     **correspondence_columns(s, intervals=True, counts=False)})
        k = int(cfg.get("n_examples", 10))
        exm = pick_examples(pairs, k)
        if len(exm):
            exm = exm.copy()
            exm.insert(0, "run", label)
            ex.append(exm)
    t4 = pd.DataFrame(rows)
    cols5 = ["run", "Example", *REG_COLUMNS]
    t5 = pd.concat(ex, ignore_index=True)[cols5] if ex else pd.DataFrame(columns=cols5)
    return t4, t5


RUN_KEY = ("seq", "box_source", "protocol", "icp", "pairs")  # what a network run shares with its template run


def against_template_table(runs: list[tuple[str, pd.DataFrame, dict | None]]) -> pd.DataFrame:
    """Each completion's run minus the template's run with the same sequence, box source, protocol, ICP and
    pairs mode, on the pairs both registered (:func:`harness.metrics.registration_stats.compare_completed`: mean and
    median
    differences of the completed errors with track-resampled 95% intervals): what the shape adds beyond the box.

    ``runs``: (label, pairs, config) with ``config`` a run's registration.json (``model``, ``box_source`` as a
    name or a dict with ``name``, and the other fields of :data:`RUN_KEY`); runs without one are left out.
    """
    from harness.metrics.registration_stats import compare_completed

    def key(cfg):
        box = cfg.get("box_source")
        return tuple(str((box or {}).get("name") if isinstance(box, dict) else box) if k == "box_source"
                     else str(cfg.get(k)) for k in RUN_KEY)

    def cell(d):
        from harness.reports.report_baselines import interval_text

        return interval_text(d, signed=True)

    known = [(label, pairs, cfg) for label, pairs, cfg in runs if cfg and cfg.get("model")]
    templates = {}
    for label, pairs, cfg in known:
        if cfg["model"] == "template":
            templates.setdefault(key(cfg), (label, pairs))
    rows = []
    for label, pairs, cfg in known:
        ref = templates.get(key(cfg))
        if cfg["model"] == "template" or ref is None:
            continue
        c = compare_completed(pairs, ref[1])
        rows.append({**dict(zip(("seq", "box source", "protocol", "icp", "pairs mode"), key(cfg))),
                     "model": cfg["model"], "run": label, "template run": ref[0],
                     "pairs": c["pairs"], "tracks": c["tracks"],
                     "E_R mean difference (deg) [95% CI]": cell(c["rot_err"]["mean"]),
                     "E_R median difference (deg) [95% CI]": cell(c["rot_err"]["median"]),
                     "E_T mean difference (m) [95% CI]": cell(c["trans_err"]["mean"])})
    return pd.DataFrame(rows)


def registration(results: Path, out: Path) -> list[TableResult]:
    saved, sources = saved_runs(results, find_registration_runs, "registration", "pairs.csv", REG_COLUMNS)
    runs = [(label, pairs, summary) for label, _, pairs, summary in saved]
    t4, t5 = registration_tables(runs)
    caveat = ("Completions made in the labelled boxes carry the ground-truth pose (see each run's summary.md, "
              "*Where the gain comes from*); compare with the `noisy`, `estimated`, `detected` and `template` rows "
              "of `--compare` runs. `still`: no registration at all (identity rotation, shift of the partial "
              "crops' centroids), the floor a registration has to beat; empty for runs made before it existed. "
              "For scan-to-model runs the complete columns are that protocol's estimates.")
    intro4 = ["Rotation error: geodesic angle from unit quaternions (deg); translation error ||t_est - t_gt|| (m); "
              "over the registered pairs of each run, recomputed from its `pairs.csv`. Improvement: "
              "(partial - complete) / partial of the means. Brackets: 95% percentile-bootstrap intervals that "
              "resample whole tracks (column `tracks`), since the pairs of one car are not independent; the CSV "
              "holds them as `CI lo` / `CI hi` columns.", "",
              "`no correspondence`: registered pairs whose ICP found no point within the maximum correspondence "
              "distance (fitness 0 in pairs.csv), per input; their estimate is the start pose (the centroid "
              "alignment), so their rotation error is the true rotation itself (for scan-to-model estimates see "
              "the run's summary.md). `E_R exactly 0`: pairs with a rotation error of exactly 0 deg, which only "
              "says that the car did not turn. `with corr.` columns: "
              "the errors over the pairs with a correspondence on both inputs (empty for runs whose pairs.csv has "
              "no fitness).", "", caveat]
    from harness.reports.report import markdown_table, merge_interval_columns

    t4_files = write(t4, out, "table4_registration", "Table 4: registration errors, partial against completed",
                     intro4, digits=4, body=markdown_table(merge_interval_columns(t4, 4), 4))

    body = []
    for label in dict.fromkeys(t5["run"]):
        part = t5[t5["run"] == label].drop(columns=["run"])
        body += [f"## {label}", "", markdown_table(part.reset_index(drop=True), 4), ""]
    intro5 = ["Per run, registered pairs at evenly spaced ranks of the partial rotation error (easiest to hardest), "
              "as each run chose them; rotation error in degrees, translation error in metres."]
    t5_files = write(t5, out, "table5_registration_examples", "Table 5: registration examples", intro5,
                     body="\n".join(body) if body else "(no registered pairs)")
    from harness.reports.tables_io import read_json

    at = against_template_table([(label, pairs, read_json(folder / "registration.json"))
                                 for label, folder, pairs, _ in saved])
    intro_at = ["Each completion's completed errors minus the template's, run by run, on the pairs both registered "
                "(matched by track and frames) with the same sequence, box source, protocol, ICP and pairs mode "
                "(`harness.metrics.registration_stats.compare_completed`; 95% intervals resample whole tracks). "
                "Negative: the "
                "completion's shape did less damage than the fixed template car in the same boxes. In labelled "
                "(`gt`) boxes both carry the ground-truth pose, so only the other box sources say what the shape "
                "adds."]
    at_files = write(at, out, "against_template", "Each completion against the template in the same boxes",
                     intro_at)
    return [TableResult("table4", "Table 4: average registration errors", t4, t4_files, sources),
            TableResult("table5", "Table 5: registration examples", t5, t5_files, sources),
            TableResult("against_template", "Each completion against the template", at, at_files, sources)]
