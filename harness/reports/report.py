"""summary.json / summary.md of registration runs, and the side-by-side table of ``--compare``."""
from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd

from harness.metrics.verdict import MIN_TRACKS
from harness.reports.report_baselines import (
    box_caveat,
    box_error_lines,
    interval_text,
    registration_verdict,
    scan_to_model_lines,
    still_lines,
)
from kitti_io.atomic import atomic_write_json, atomic_write_text
from kitti_io.provenance import provenance_markdown

__all__ = ["write_registration_report", "reason_counts", "box_caveat", "write_compare_report", "markdown_table",
           "error_columns",
           "interval_text", "merge_interval_columns", "statistics_section", "correspondence_columns",
           "correspondence_text", "correspondence_section", "not_registered_section", "warning_lines"]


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


def error_columns(summary: dict, intervals: bool = False) -> dict:
    """The registration errors of a run's summary as table columns: mean and median rotation (degrees)
    and translation (metres) error, partial and complete, and the improvements of the means (%).

    ``intervals``: after each mean and median also its track-resampled interval, as the columns
    ``"<name> CI lo"`` and ``"<name> CI hi"`` (from ``summary["statistics"]``; None when the summary has
    none or there is a single track); :func:`merge_interval_columns` joins them for Markdown.
    After them the counts of registered pairs without an ICP correspondence and with an exact 0 deg
    rotation error, per input (:func:`correspondence_columns`, no errors).
    """
    e, imp = summary["errors"], summary["improvement_pct"]
    st = (summary.get("statistics") or {}).get("errors", {})
    cols = {}
    for q, unit in (("rot_err", "rot (deg)"), ("trans_err", "trans (m)")):
        for stat in ("mean", "median"):
            for side in ("partial", "complete"):
                name = f"{side} {stat} {unit}"
                cols[name] = e[side][q][stat]
                if intervals:
                    ci = st.get(side, {}).get(q, {}).get(stat, {})
                    cols[f"{name} CI lo"], cols[f"{name} CI hi"] = ci.get("lo"), ci.get("hi")
    return {**cols, "rot improvement (%)": imp["rot_err_mean"], "trans improvement (%)": imp["trans_err_mean"],
            **correspondence_columns(summary, errors=False)}


def correspondence_columns(summary: dict, intervals: bool = False, counts: bool = True, errors: bool = True) -> dict:
    """Table columns of the registered pairs without an ICP correspondence (``statistics.with_correspondences``
    of :func:`harness.metrics.registration_stats.registration_statistics`); None where a summary lacks them.

    ``counts``: per input the pairs with fitness 0 (``"<side> no correspondence"``) and with a rotation error of
    exactly 0 deg (``"<side> E_R exactly 0"``). ``errors``: the pairs and tracks left when the pairs without a
    correspondence on either input are dropped, and their mean and median errors per input
    (``"with corr.: <side> <stat> <unit>"``, with ``CI lo`` / ``CI hi`` columns when ``intervals``).
    """
    wc = (summary.get("statistics") or {}).get("with_correspondences") or {}
    cols: dict = {}
    if counts:
        n_reg = wc.get("pairs", 0) + wc.get("dropped", 0)
        for side in ("partial", "complete"):
            unknown = (wc.get("unknown_fitness") or {}).get(side)
            known = not (n_reg and unknown == n_reg)  # a pairs.csv without fitness cannot tell
            cols[f"{side} no correspondence"] = (wc.get("no_correspondence") or {}).get(side) if known else None
        for side in ("partial", "complete"):
            cols[f"{side} E_R exactly 0"] = (wc.get("zero_rotation") or {}).get(side)
    if errors:
        cols["with corr.: pairs"], cols["with corr.: tracks"] = wc.get("pairs"), wc.get("tracks")
        e = wc.get("errors") or {}
        for q, unit in (("rot_err", "rot (deg)"), ("trans_err", "trans (m)")):
            for stat in ("mean", "median"):
                for side in ("partial", "complete"):
                    name = f"with corr.: {side} {stat} {unit}"
                    ci = e.get(side, {}).get(q, {}).get(stat) or {}
                    cols[name] = ci.get("estimate")
                    if intervals:
                        cols[f"{name} CI lo"], cols[f"{name} CI hi"] = ci.get("lo"), ci.get("hi")
    return cols


def merge_interval_columns(df: pd.DataFrame, digits: int = 3, tracks: str = "tracks") -> pd.DataFrame:
    """``df`` with every column ``X`` that has ``"X CI lo"`` / ``"X CI hi"`` beside it replaced by the text
    ``"v [lo, hi]"`` in a column ``"X [95% CI]"`` (for Markdown; the CSV keeps the numbers). Where ``df`` has
    a column ``tracks``, a row over fewer than :data:`harness.metrics.verdict.MIN_TRACKS` tracks shows the estimate
    and why there is no interval (:func:`interval_text`); a column ``"X tracks"`` beside ``X`` gives that column's
    own track counts instead (a subset of the row's crops: fewer tracks than the row) and is not shown."""
    def num(x):
        return None if x is None or pd.isna(x) else float(x)

    def counts(col: str) -> list:
        return [None if pd.isna(n) else int(n) for n in df[col]] if col in df.columns else [None] * len(df)

    groups = counts(tracks)
    out = {}
    for c in df.columns:
        if c.endswith(" CI lo") or c.endswith(" CI hi") or (c.endswith(" tracks") and c[:-7] in df.columns):
            continue
        if f"{c} CI lo" in df.columns and f"{c} CI hi" in df.columns:
            own = counts(f"{c} tracks") if f"{c} tracks" in df.columns else groups
            out[f"{c} [95% CI]"] = [interval_text({"estimate": num(v), "lo": num(lo), "hi": num(hi), "groups": n},
                                                  digits)
                                    for v, lo, hi, n in zip(df[c], df[f"{c} CI lo"], df[f"{c} CI hi"], own)]
        else:
            out[c] = df[c]
    return pd.DataFrame(out, index=df.index)


def _p_text(w: dict) -> str:
    return "" if w.get("p_value") is None else f"{w['p_value']:.3g}"


def statistics_section(summary: dict, title: str = "## Headline numbers with 95% intervals") -> list[str]:
    """Markdown lines of ``summary["statistics"]`` (:func:`harness.protocols.registration.registration_statistics`):
    means and medians with track-resampled intervals, the fitness-filtered ones, those without the pairs that
    flipped (``without_flips``, rows after the others), success rates, the paired test and one sentence on the
    stability rerun (``stability``); ``[]`` when the summary has no statistics or no registered pair."""
    st = summary.get("statistics")
    if not st or not st.get("pairs"):
        return []
    pct = int(round(100 * st["level"]))
    ff = st["fitness_filtered"]
    wc = st.get("with_correspondences")
    blocks = [(st["errors"], "", st["pairs"], st["tracks"])]
    if _knows_fitness(wc):
        blocks.append((wc["errors"], ", with correspondences", wc["pairs"], wc["tracks"]))
    blocks.append((ff["errors"], f", fitness >= {ff['min_fitness']:g}", ff["pairs"], ff["tracks"]))
    rows = []
    for block, tag, n, tracks in blocks:
        for inp, label in (("partial", "Partial"), ("complete", "Complete")):
            e = block[inp]
            rows.append([label + tag, n, tracks, interval_text(e["rot_err"]["mean"]),
                         interval_text(e["rot_err"]["median"]), interval_text(e["trans_err"]["mean"]),
                         interval_text(e["trans_err"]["median"])])
    nf = st.get("without_flips")
    for inp, label in (("partial", "Partial"), ("complete", "Complete")) if nf else ():
        e, k = nf["errors"][inp], nf["dropped"][inp]
        rows.append([f"{label}, without flips ({k} pair{'' if k == 1 else 's'} > {nf['threshold_deg']:g} deg dropped)",
                     nf["pairs"][inp], nf["tracks"][inp], interval_text(e["rot_err"]["mean"]),
                     interval_text(e["rot_err"]["median"]), interval_text(e["trans_err"]["mean"]),
                     interval_text(e["trans_err"]["median"])])
    errors = pd.DataFrame(rows, dtype=object,
                          columns=["Inputs", "pairs", "tracks", "E_R mean (deg)", "E_R median (deg)",
                                   "E_T mean (m)", "E_T median (m)"])
    sr = st["success"]
    extra = [(wc, ", with correspondences")] if _knows_fitness(wc) and "success" in wc else []
    rates = pd.DataFrame([[label + tag] + [interval_text(b["success"][inp][m][k], 1, percent=True)
                                           for m in ("rot_err", "trans_err") for k in b["success"][inp][m]]
                          for b, tag in [(st, "")] + extra
                          for inp, label in (("partial", "Partial"), ("complete", "Complete"))],
                         columns=["Inputs"] + [f"E_R {k} deg" for k in sr["partial"]["rot_err"]]
                         + [f"E_T {k} m" for k in sr["partial"]["trans_err"]])
    paired = pd.DataFrame([[name + tag, interval_text(pr[m]["mean"]), interval_text(pr[m]["median"]),
                            _p_text(pr[m]["wilcoxon"]), f"{pr[m]['wilcoxon']['n']} ({pr[m]['wilcoxon']['n_nonzero']})"]
                           for pr, tag in [(st["paired"], "")] + [(b["paired"], t) for b, t in extra]
                           for m, name in (("rot_err", "rotation (deg)"), ("trans_err", "translation (m)"))],
                          columns=["error", "mean difference complete - partial", "median difference",
                                   "Wilcoxon p", "pairs (nonzero)"])
    one = st["tracks"] < 2
    return [title, "",
            f"Estimate [{pct}% interval]. The intervals are percentile bootstraps ({st['n_boot']} draws) that resample "
            f"whole tracks: the {st['pairs']} registered pairs come from **{st['tracks']} tracks**"
            + ("" if st.get("groups", "track_id") == "track_id" else f" (labelled {st['groups']})")
            + f", and a draw takes "
            f"{st['tracks']} tracks with replacement with all their pairs, because the pairs of one car are not "
            "independent." + (" With a single track no interval can be drawn; only the estimates are shown."
                              if one else ""), "",
            markdown_table(errors), "",
            *([correspondence_text(wc, st["pairs"], _max_dist(summary), _protocol(summary)), ""] if wc else []),
            f"The fitness rows leave out the {ff['dropped']} pairs whose partial ICP fitness is below "
            f"{ff['min_fitness']:g} (or unknown), from both inputs alike: on tracking_0000 a handful of pairs with "
            "fitness under 0.15, which Open3D's ICP flips by up to 180 deg, make most of the partial mean rotation "
            "error (results/bench/icp_outliers.md).", "",
            *([_flips_text(nf), ""] if nf else []),
            *([_stability_text(st["stability"]), ""] if st.get("stability") else []),
            "Success rates (share of pairs with the error strictly below the threshold):", "",
            markdown_table(rates), "",
            "Paired test, partial against complete on the same pairs:", "",
            markdown_table(paired), "",
            "The Wilcoxon signed-rank p-value (two-sided, zero differences dropped) treats every pair as independent, "
            "which the pairs of one track are not, so it is optimistic; the track-resampled interval of the "
            "difference is the number to trust.", ""]


def _flips_text(nf: dict) -> str:
    """The sentence under the headline table on its *without flips* rows (``statistics.without_flips``)."""
    d = nf["dropped"]
    return (f"The *without flips* rows leave out, on each input alone, the pairs whose rotation error exceeds "
            f"{nf['threshold_deg']:g} deg (ICP turned the car round): {d['partial']} partial and {d['complete']} "
            "complete; a few such pairs can carry a mean, so read the mean beside these rows and the median.")


def _stability_text(stab: dict) -> str:
    """One sentence on the stability rerun (``statistics.stability``,
    :func:`harness.metrics.registration_robust.stability_counts`)."""
    if not stab["pairs"]:
        return (f"Stability: not measured (--no-stability) on the {stab['not_measured']} registered pairs, so "
                "chaotic pairs are not marked.")
    u = stab["unstable"]
    return (f"Stability: with every frame_a point moved by {stab['perturbation_m']:g} m (seeded directions), "
            f"{u['partial']} of {stab['pairs']} pairs change their partial rotation error by more than "
            f"{stab['threshold_deg']:g} deg and {u['complete']} their complete one (`unstable_*` = 1 in pairs.csv; "
            f"largest changes {_fmt(stab['max_change_deg']['partial'], 3)} and "
            f"{_fmt(stab['max_change_deg']['complete'], 3)} deg)"
            + (f"; {stab['not_measured']} registered pairs were not measured" if stab["not_measured"] else "")
            + ": such pairs are chaotic, equivalent inputs can give them any error.")


def _knows_fitness(wc: dict | None) -> bool:
    """Whether a ``with_correspondences`` block has any known fitness (old pairs tables have none)."""
    if not wc:
        return False
    n = wc["pairs"] + wc["dropped"]
    return not (n and wc["unknown_fitness"]["partial"] == n and wc["unknown_fitness"]["complete"] == n)


def _max_dist(summary: dict) -> float | None:
    return ((summary.get("provenance") or {}).get("config") or {}).get("icp_max_dist")


def _protocol(summary: dict) -> str:
    return (summary.get("protocol") or {}).get("name", "completed")


def correspondence_text(wc: dict, registered: int, max_dist: float | None = None, protocol: str = "completed") -> str:
    """The paragraph that counts the registered pairs without an ICP correspondence and says what their
    zeros mean; ``wc``: ``statistics["with_correspondences"]``, ``registered``: the registered pairs."""
    nc, zero, zero_nc = wc["no_correspondence"], wc["zero_rotation"], wc["zero_rotation_no_correspondence"]
    unknown = wc["unknown_fitness"]
    within = f"within {max_dist:g} m" if max_dist is not None else "within the maximum correspondence distance"
    if unknown["partial"] == registered and unknown["complete"] == registered:
        return (f"**Pairs without an ICP correspondence** cannot be told apart: this pairs table has no ICP fitness. "
                f"{zero['partial']} partial and {zero['complete']} complete pairs have a rotation error of exactly 0 "
                "deg, which only says that the true rotation is also zero (the car did not turn).")
    text = (f"**Pairs without an ICP correspondence.** Of the {registered} registered pairs, {nc['partial']} (partial) "
            f"and {nc['complete']} (complete) found no point {within} (ICP fitness 0; `no ICP correspondence` in the "
            "`note` column of pairs.csv). Such an estimate is the start pose (the centroid alignment), not a "
            "registration: its rotation is the identity, so its rotation error is the true relative rotation "
            f"itself. {zero['partial']} partial and {zero['complete']} complete pairs have a rotation error of "
            f"exactly 0 deg ({zero_nc['partial']} and {zero_nc['complete']} of them without a correspondence): an "
            "exact 0 only says that the true rotation is also zero (the car did not turn), not that a rotation was "
            f"found. The rows *with correspondences* leave out the {wc['dropped']} pairs without a correspondence on "
            "either input" + (" or with an unknown fitness" if unknown["partial"] or unknown["complete"] else "")
            + ", from both inputs alike.")
    if protocol == "scan-to-model":
        text += (" Here the complete rows are scan-to-model estimates: their fitness 0 means no partial point within "
                 "the last gate of the model after its ICP, and their exact zeros come from crops too small for a "
                 "rotation (see the scan-to-model section).")
    return text


def correspondence_section(items: list[tuple[str, dict]], title: str, label: str = "variant") -> list[str]:
    """Markdown lines: per (label, summary), the registered pairs without an ICP correspondence and the
    errors without them (:func:`correspondence_columns`); ``[]`` when no summary has the counts."""
    rows = []
    for name, s in items:
        wc = (s.get("statistics") or {}).get("with_correspondences")
        if not wc:
            continue
        cols = correspondence_columns(s, intervals=True)
        rows.append({label: name, "registered": s["registered"],
                     **{k: v for k, v in cols.items() if "exactly 0" in k or "no correspondence" in k
                        or k in ("with corr.: pairs", "with corr.: tracks") or " rot (deg)" in k
                        or "median trans" in k}})
    if not rows:
        return []
    return [title, "",
            "Registered pairs whose ICP found no point within the maximum correspondence distance (fitness 0), per "
            "input, and those with a rotation error of exactly 0 deg. Without a correspondence the estimate is the "
            "start pose (the centroid alignment), so its rotation error is the true rotation itself; an exact 0 "
            "only says that the car did not turn. `with corr.`: the errors over the pairs with a correspondence on "
            "both inputs, with 95% intervals that resample whole tracks.", "",
            markdown_table(merge_interval_columns(pd.DataFrame(rows))), ""]


def reason_lines(reasons: dict[str, int]) -> list[str]:
    """``- N x reason`` lines of grouped notes (:func:`reason_counts`)."""
    return [f"- {v} x {k}" for k, v in reason_counts(reasons).items()]


def warning_lines(summary: dict) -> list[str]:
    """Markdown lines: the warnings of registered pairs (no ICP correspondence, ...) by reason; ``[]`` if none."""
    notes = summary.get("registered_notes") or {}
    if not notes:
        return []
    return ["## Warnings on registered pairs", "",
            "Registered pairs whose note holds a warning, by warning (a pair may have several; each pair's own note is "
            "in the `note` column of pairs.csv):", "", *reason_lines(notes), ""]


def not_registered_section(items: list[tuple[str, dict]], title: str = "## Pairs not registered",
                           where: str = "`{label}/pairs.csv`") -> list[str]:
    """Markdown lines: the reasons of the unregistered pairs grouped and counted, per (label, summary);
    ``where`` names the CSV with every pair's own note (``{label}`` is replaced by the label)."""
    items = [(name, s) for name, s in items if s.get("not_registered")]
    if not items:
        return []
    md = [title, "", "By reason (each pair's own reason, with its frames and point counts, is in the `note` column of "
          "its pairs.csv):", ""]
    for name, s in items:
        md += [f"**{name}** ({s['not_registered']} of {s['pairs']} pairs, all in "
               f"{where.format(label=name)}):", "", *reason_lines(s.get("not_registered_reasons") or {}), ""]
    return md


def _improvement(p, c):
    return None if p is None or c is None or not p > 0 else 100.0 * (p - c) / p


def _errors_table(summary: dict) -> pd.DataFrame:
    """Table 4: the means and medians per input, the pairs they are over, the pairs without an ICP correspondence
    and with an exact 0 deg rotation error; then the same over the pairs with a correspondence on both inputs."""
    e, imp = summary["errors"], summary["improvement_pct"]
    wc = (summary.get("statistics") or {}).get("with_correspondences")
    counts = correspondence_columns(summary, errors=False)
    rows = []
    for inp, label in (("partial", "Partial inputs"), ("complete", "Complete inputs")):
        rows.append([label, e[inp]["rot_err"]["mean"], e[inp]["rot_err"]["median"], e[inp]["trans_err"]["mean"],
                     e[inp]["trans_err"]["median"], summary["registered"], counts[f"{inp} no correspondence"],
                     counts[f"{inp} E_R exactly 0"]])
    rows.append(["Improvement (%)", imp["rot_err_mean"], imp["rot_err_median"], imp["trans_err_mean"],
                 imp["trans_err_median"], None, None, None])
    if _knows_fitness(wc):
        est = {inp: [wc["errors"][inp][m][stat]["estimate"] for m in ("rot_err", "trans_err")
                     for stat in ("mean", "median")] for inp in ("partial", "complete")}
        for inp, label in (("partial", "Partial inputs, with correspondences"),
                           ("complete", "Complete inputs, with correspondences")):
            rows.append([label, *est[inp], wc["pairs"], 0, (wc.get("zero_rotation_kept") or {}).get(inp)])
        rows.append(["Improvement with correspondences (%)",
                     *[_improvement(p, c) for p, c in zip(est["partial"], est["complete"])], None, None, None])
    return pd.DataFrame(rows, columns=["Inputs", "mean rotation (deg)", "median rotation (deg)",
                                       "mean translation (m)", "median translation (m)", "pairs",
                                       "no ICP correspondence", "E_R exactly 0"], dtype=object)


def _table5(examples: pd.DataFrame) -> pd.DataFrame:
    return pd.DataFrame({
        "Example": examples["Example"], "track": examples["track_id"],
        "frames": [f"{a}->{b}" for a, b in zip(examples["frame_a"], examples["frame_b"])],
        "points a/b": [f"{a}/{b}" for a, b in zip(examples["n_points_a"], examples["n_points_b"])],
        "Partial: rotation error": examples["rot_err_partial"],
        "Partial: translation error": examples["trans_err_partial"],
        "Complete: rotation error": examples["rot_err_complete"],
        "Complete: translation error": examples["trans_err_complete"],
    })


def reason_counts(reasons: dict[str, int]) -> dict[str, int]:
    """Notes of unregistered pairs (note -> count) grouped by reason: the text before its first " ("
    (which holds the frames and point counts of one pair), most frequent first."""
    out: dict[str, int] = {}
    for note, n in reasons.items():
        key = note.split(" (", 1)[0]
        out[key] = out.get(key, 0) + int(n)
    return dict(sorted(out.items(), key=lambda kv: (-kv[1], kv[0])))


def write_registration_report(out: Path, summary: dict, examples: pd.DataFrame, timings: dict | None = None) -> None:
    """Write ``summary.json`` and ``summary.md`` of one registration run into ``out``.

    ``timings``: the stage timings so far (:meth:`harness.runs.timing.StageTimer.result`), shown as a small
    table in ``summary.md`` (``timings.json`` holds the final numbers).
    """
    out = Path(out)
    summary["verdict"] = registration_verdict(summary)
    atomic_write_json(out / "summary.json", summary)
    prov = summary["provenance"]
    cfg = prov["config"]
    w = summary["weights"]
    reasons = summary["not_registered_reasons"]
    pf = {k: summary["errors"][k]["rot_err_paper_form"]["mean"] for k in ("partial", "complete")}
    icp = summary.get("icp", {}).get("description", "centred point-to-point ICP (Open3D)")
    pairing = summary.get("pairing", {"mode": "adjacent"})
    if pairing["mode"] == "adjacent":
        which = f"the crop at frame_b of the same track (interval {cfg['interval']})"
    else:
        which = "the crop at frame_b of the same track"
    md = [f"# Registration of partial and completed vehicles: {summary['seq']}", "",
          summary["verdict"]["sentence"], "",
          f"Source crop at frame_a registered onto {which}, {icp} from the identity, max correspondence distance "
          f"{cfg['icp_max_dist']:g} m, at most {cfg['icp_max_iter']} iterations; ground truth from the labelled boxes.",
          "",
          *([f"Pairing: **{pairing['description']}**.", ""] if pairing["mode"] != "adjacent" else []),
          *([f"Protocol: **{summary['protocol']['description']}**. The `complete` rows below are this "
             "protocol's estimates.", ""] if (summary.get("protocol") or {}).get("name", "completed") != "completed"
            else []),
          *([f"Sparse pairs: **{summary['still_below']['description']}**.", ""] if summary.get("still_below") else []),
          f"Completions: **{summary['model']}** ({w['name']}, sha256 `{w['sha256']}`), made in "
          f"{summary['box_source_description']}.", "",
          f"Pairs: **{summary['pairs']}**, registered {summary['registered']}, not registered "
          f"{summary['not_registered']}" + (" (reasons below the headline)." if reasons else "."), ""]
    md += statistics_section(summary)
    md += still_lines(summary.get("still"))
    md += scan_to_model_lines(summary.get("scan_to_model"))
    if reasons:
        md += ["## Pairs not registered", "", "By reason (each pair's own reason, with its frames and point counts, "
               "is in the `note` column of pairs.csv):", ""]
        md += reason_lines(reasons) + [""]
    md += warning_lines(summary)
    md += ["## Average errors (the paper's Table 4)", "", markdown_table(_errors_table(summary)), "",
           "Rotation error: the geodesic angle `E_R = 2 arccos(|<q_est, q_gt>|)` from unit quaternions; "
           "translation error `E_T = ||t_est - t_gt||` in metres. The paper prints `2 arccos(2<q1,q2>^2 - 1)`, "
           "twice that angle; it is in pairs.csv as the labelled extra columns `rot_err_paper_form_*`"
           + (f" (means: partial {_fmt(pf['partial'])} deg, complete {_fmt(pf['complete'])} deg)"
              if pf["partial"] is not None else "") + ". Improvement: (partial - complete) / partial. `pairs`: the "
           "registered pairs each row is over; `no ICP correspondence`: those whose ICP found no point within the "
           "maximum correspondence distance (estimate = the start pose); `E_R exactly 0`: those with a rotation "
           "error of exactly 0 deg. The *with correspondences* rows leave out the pairs without a correspondence on "
           "either input.", ""]
    share = summary["complete_better_share"]
    if share["rot_err"] is not None:
        md += [f"The completed input has the lower error in {100 * share['rot_err']:.1f}% of the registered pairs "
               f"(rotation) and {100 * share['trans_err']:.1f}% (translation).", ""]
    md += ["## Where the gain comes from", "", box_caveat(summary["box_source"], summary["model"]), ""]
    md += box_error_lines(summary.get("box_errors"))
    md += [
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
                   "(x along the car, y across, z up, metres from the box centre): bird's-eye and side views, partial "
                   "and completed. A panel whose rotation error exceeds 90 deg is marked *flipped*: ICP turned the "
                   "car around, and its translation error then mostly measures that turn.", ""]
        if "error_distributions" in figs:
            md += [f"![error distributions]({figs['error_distributions']})", ""]
    if timings:
        md += _timings_section(timings)
    md += ["## Configuration", ""]
    for k, v in cfg.items():
        md.append(f"- {k}: `{json.dumps(v, default=str)}`")
    prov_short = {**prov, "config": {}}
    md.append(provenance_markdown(prov_short))
    atomic_write_text(out / "summary.md", "\n".join(md) + "\n")


def _timings_section(timings: dict) -> list[str]:
    from harness.runs.timing import timings_markdown

    return ["## Stage timings", "",
            "Wall seconds and the process's resident-memory high-water mark at the end of each stage "
            "(`timings.json` has the final numbers; the write stage here excludes writing this file).", "",
            *timings_markdown(timings), ""]


def _comparisons_table(comparisons: dict) -> pd.DataFrame:
    rows = []
    for label, c in comparisons.items():
        row = {"variant": label, "against": c["against"], "matched pairs": c["pairs"], "tracks": c["tracks"]}
        for m, name in (("rot_err", "E_R (deg)"), ("trans_err", "E_T (m)")):
            row[f"{name} mean difference"] = interval_text(c[m]["mean"])
            row[f"{name} Wilcoxon p"] = _p_text(c[m]["wilcoxon"])
        rows.append(row)
    return pd.DataFrame(rows)


def compare_verdicts(variants: list[tuple[str, dict]], comparisons: dict | None) -> dict[str, dict]:
    """Variant label -> its verdict (:func:`registration_verdict`) against the still baseline, the partial
    crops and the template variant in the same boxes (matched pairs of ``comparisons``)."""
    from harness.reports.report_baselines import Against

    by_label = dict(variants)
    out = {}
    for label, s in variants:
        c = (comparisons or {}).get(label)
        template = None
        if c:
            partner = by_label.get(c.get("against"), {})
            est = (((partner.get("statistics") or {}).get("errors") or {}).get("complete") or {})
            template = Against("the template in these boxes",
                               (est.get("rot_err") or {}).get("mean", {}).get("estimate"), c["rot_err"]["mean"])
        out[label] = registration_verdict(s, template)
    return out


def write_compare_report(out: Path, variants: list[tuple[str, dict]], prov: dict,
                         comparisons: dict | None = None) -> pd.DataFrame:
    """``summary.md`` / ``summary.json`` of ``--compare``: one row per (label, summary) of a sub-run.

    ``comparisons``: variant label -> its completed errors against a template variant's on the matched pairs
    (:func:`harness.metrics.registration_stats.compare_completed`, with ``against`` added), shown in a table of its own.
    Returns the table of the variants (numbers; intervals as ``CI lo`` / ``CI hi`` columns).
    """
    rows = []
    for label, s in variants:
        be = s.get("box_errors") or {}
        centre = ((be.get("centre_err_xy") or {}).get("median") or {}).get("estimate")
        rows.append({"variant": label, "model": s["model"], "box source": s["box_source"]["name"],
                     "registered": s["registered"], "not registered": s["not_registered"],
                     "box centre err median (m)": centre, "boxes flipped": be.get("flipped_share"),
                     **error_columns(s, intervals=True), "tracks": (s.get("statistics") or {}).get("tracks")})
    table = pd.DataFrame(rows)
    out = Path(out)
    seq = variants[0][1]["seq"] if variants else ""
    tracks = sorted({s.get("statistics", {}).get("tracks") for _, s in variants} - {None})
    verdicts = compare_verdicts(variants, comparisons)
    md = [f"# Registration: where the gain comes from ({seq})", "",
          *[line for label, v in verdicts.items() for line in (f"- **{label}**: {v['sentence']}", "")],
          "The same pairs registered on partial crops and on completions made in different boxes. The partial "
          "columns are the same ICP on the same crops in every row of labelled crops; only the completions change. "
          "The `detected` rows cut their own crops (the pipeline's clusters), so their partial columns differ. "
          "`box centre err` and `boxes flipped` say how far the completion boxes lie from the labels (median xy "
          "distance; share with the heading off by more than 90 deg). Improvement: "
          "(partial - complete) / partial of the means. Brackets: 95% percentile-bootstrap intervals that "
          f"resample whole tracks ({', '.join(map(str, tracks)) or 'no'} tracks), not single pairs, and are not "
          f"given below {MIN_TRACKS} tracks. `no "
          "correspondence`: registered pairs whose ICP found no point within the maximum correspondence distance "
          "(fitness 0), per input; `E_R exactly 0`: those with a rotation error of exactly 0 deg (next section).", "",
          markdown_table(merge_interval_columns(table)), ""]
    md += correspondence_section(variants, "## Pairs without an ICP correspondence, per variant")
    if comparisons:
        md += ["## Each network against the template in the same boxes", "",
               "Completed errors of the variant minus those of the template variant with the same box source, on "
               "the pairs both registered (matched by track, frame_a, frame_b): the mean difference with its "
               "track-resampled 95% interval, and the Wilcoxon signed-rank p-value, which treats the pairs as "
               "independent (the pairs of one track are not) and is therefore optimistic; trust the interval.", "",
               markdown_table(_comparisons_table(comparisons)), ""]
    for label, s in variants:
        md += [f"- **{label}** (`{label}/summary.md`): {box_caveat(s['box_source'], s['model'])}", ""]
    md += not_registered_section(variants, "## Pairs not registered, per variant")
    md.append(provenance_markdown(prov))
    atomic_write_text(out / "summary.md", "\n".join(md) + "\n")
    atomic_write_json(out / "summary.json", {"variants": {l: {k: v for k, v in s.items() if k != "provenance"}
                                                          for l, s in variants},
                                             "table": rows, "comparisons": comparisons or {}, "verdicts": verdicts,
                                             "provenance": prov})
    return table
