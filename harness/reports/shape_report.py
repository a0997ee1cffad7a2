"""The summary (numbers) and the report (Markdown, figures) of ``harness shape`` runs."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from harness.reports.report import markdown_table
from harness.reports.summary_verdicts import shape_verdict_lines, shape_verdicts
from kitti_io.atomic import atomic_write_json, atomic_write_text
from kitti_io.provenance import provenance_markdown

__all__ = ["summarize_shape", "write_shape_report", "rank_agreement", "METRICS"]

#: every score column of shape.csv but the per-tau ones, with whether higher is better.
METRICS = {"hidden_mean_dist": False, "fidelity_l1": False, "fidelity_l2": False, "mmd_l1": False,
           "mmd_l2": False, "consistency_l1": False, "consistency_l2": False, "truth_cd_l1": False,
           "truth_cd_l2": False, "truth_hidden_mean_dist": False}


def _metrics(taus) -> dict[str, bool]:
    t = [f"{x:g}" for x in taus]
    out = dict(METRICS)
    for x in t:
        out[f"hidden_recall_{x}"] = True
        out[f"truth_hidden_recall_{x}"] = True
        out[f"truth_precision_{x}"] = True
        out[f"truth_fscore_{x}"] = True
    return out


#: (model, baseline) pairs compared crop by crop beside the template and the input: VPC-Net against PCN, the
#: network it extends (issue 13's target on real crops).
HEADLINE_PAIRS = (("vpcnet", "pcn"),)


def summarize_shape(rows: pd.DataFrame, config, order: list[str]) -> dict:
    """Per model: every score's mean and median with 95% track-resampled intervals; paired tests of each
    model against the template and the input, of the :data:`HEADLINE_PAIRS` and of each ``NAME@WEIGHTS`` against
    the shipped ``NAME`` (:func:`harness.completion.completer.weights_spec`), on the hidden-surface
    scores; the rank agreement of the
    aggregated reference with the truth where the truth is known.

    Args:
        rows: shape.csv (:func:`harness.protocols.shape.shape_columns`).
        config: the :class:`harness.protocols.shape.ShapeConfig`, or any object with its ``taus``, ``min_points``,
            ``hidden_radius``, ``voxel`` and ``min_hidden`` (a shape.json's settings, as ``harness tables`` gives them).
        order: the models in report order.
    """
    from harness.metrics.stats import describe, paired_comparison, track_groups

    metrics = _metrics(config.taus)
    models: dict = {}
    for m in order:
        sub = rows[rows["model"] == m]
        g = track_groups(sub)
        entry = {"crops": int(len(sub)), "tracks": int(len(set(g))),
                 "hidden_scored": int(sub[f"hidden_recall_{config.taus[0]:g}"].notna().sum()),
                 "hidden_too_small": int(sub["note"].astype(str).str.startswith("hidden set too small").sum())}
        for col in metrics:
            if sub[col].notna().any():
                entry[col] = describe(sub[col].to_numpy(dtype=float), g)
        models[m] = entry
    paired: dict = {}
    hidden_cols = [f"hidden_recall_{t:g}" for t in config.taus] + ["hidden_mean_dist"]
    if rows["truth_cd_l1"].notna().any():
        hidden_cols += [f"truth_hidden_recall_{t:g}" for t in config.taus] + ["truth_cd_l1"]
    for base in ("template", "input"):
        if base not in order:
            continue
        for m in order:
            if m in (base, "other half") or (base == "template" and m == "input"):
                continue
            paired.setdefault(f"vs {base}", {})[m] = paired_comparison(rows, m, base, hidden_cols, finite_only=True)
    from harness.completion.completer import weights_spec

    own = [(m, weights_spec(m)[0]) for m in order if weights_spec(m) is not None]
    for m, base in [*HEADLINE_PAIRS, *own]:  # the paper's own comparison; own weights against the shipped ones
        if m in order and base in order:
            paired.setdefault(f"vs {base}", {})[m] = paired_comparison(rows, m, base, hidden_cols, finite_only=True)
    out = {"models": models, "paired": paired, "taus": list(config.taus),
           "settings": {"hidden_radius": config.hidden_radius, "voxel": config.voxel,
                        "min_hidden": config.min_hidden, "min_points": config.min_points}}
    if rows["truth_cd_l1"].notna().any():
        out["rank_agreement"] = rank_agreement(rows, [m for m in order if m not in ("other half",)], config.taus)
    return out


def rank_agreement(rows: pd.DataFrame, models: list[str], taus, n_boot: int = 1000, seed: int = 0) -> dict:
    """How well the track-aggregated reference ranks models compared with the truth (simulated drives).

    For each pair (aggregated score, true score), over the models: Spearman's rho between the models'
    mean scores, with a 95% interval from resampling whole tracks (each draw recomputes every model's mean
    over the same drawn tracks, then rho), and, over every crop and model row, the pooled per-crop
    Spearman rho (rows of one track are correlated, so its p-value is optimistic).
    """
    from scipy.stats import spearmanr

    from harness.metrics.stats import draw_group_counts, track_groups

    pairs = [(f"hidden_recall_{t:g}", f"truth_hidden_recall_{t:g}") for t in taus]
    pairs += [("hidden_mean_dist", "truth_hidden_mean_dist")]
    pairs += [(f"hidden_recall_{t:g}", "truth_cd_l1") for t in taus]
    sub = rows[rows["model"].isin(models)]
    labels = track_groups(sub)
    codes, uniq = pd.factorize(pd.Series(labels, dtype=object))
    counts = draw_group_counts(len(uniq), n_boot, seed)
    out = {}
    for agg, true in pairs:
        means = {}
        boot = []
        for m in models:
            s = sub["model"].to_numpy() == m
            ok = s & np.isfinite(sub[agg].to_numpy(dtype=float)) & np.isfinite(sub[true].to_numpy(dtype=float))
            if not ok.any():
                continue
            c = codes[ok]
            sums = np.stack([np.bincount(c, weights=sub[col].to_numpy(dtype=float)[ok], minlength=len(uniq))
                             for col in (agg, true)])
            n = np.bincount(c, minlength=len(uniq)).astype(float)
            means[m] = (sums[0].sum() / n.sum(), sums[1].sum() / n.sum())
            with np.errstate(invalid="ignore", divide="ignore"):
                boot.append(np.stack([(counts @ sums[0]) / (counts @ n), (counts @ sums[1]) / (counts @ n)], axis=1))
        if len(means) < 3:
            continue
        a = np.array([v[0] for v in means.values()])
        b = np.array([v[1] for v in means.values()])
        rho = float(spearmanr(a, b).statistic)
        bs = np.stack(boot, axis=1)  # (n_boot, models, 2)
        rhos = np.array([spearmanr(d[:, 0], d[:, 1]).statistic for d in bs if np.isfinite(d).all()])
        rhos = rhos[np.isfinite(rhos)]
        ok = np.isfinite(sub[agg].to_numpy(dtype=float)) & np.isfinite(sub[true].to_numpy(dtype=float))
        pooled = spearmanr(sub[agg].to_numpy(dtype=float)[ok], sub[true].to_numpy(dtype=float)[ok])
        out[f"{agg} ~ {true}"] = {
            "models": list(means), "aggregated_means": a.tolist(), "true_means": b.tolist(),
            "rho_models": rho,
            "rho_models_ci": [float(np.quantile(rhos, 0.025)), float(np.quantile(rhos, 0.975))] if len(rhos) else None,
            "rho_crops": float(pooled.statistic), "rho_crops_p": float(pooled.pvalue), "crop_rows": int(ok.sum())}
    return out


# ------------------------------------------------------------------------------------ report


def _ci(d: dict | None, digits: int = 3, scale: float = 1.0) -> str:
    from harness.reports.report_baselines import interval_text

    return interval_text(d, digits, scale=scale)


def _headline(summary: dict, taus, truth: bool) -> pd.DataFrame:
    rows = []
    for m, e in summary["models"].items():
        r = {"model": m, "crops": e["crops"], "hidden scored": e["hidden_scored"]}
        for t in taus:
            r[f"hidden recall @{t:g}"] = _ci(e.get(f"hidden_recall_{t:g}", {}).get("mean"))
        r["hidden mean dist x10^3"] = _ci(e.get("hidden_mean_dist", {}).get("mean"), 1, 1e3)
        if truth:
            for t in taus:
                r[f"true hidden recall @{t:g}"] = _ci(e.get(f"truth_hidden_recall_{t:g}", {}).get("mean"))
            r["true CD-L1 x10^3"] = _ci(e.get("truth_cd_l1", {}).get("mean"), 2, 1e3)
        rows.append(r)
    return pd.DataFrame(rows)


def _pcn_metrics(summary: dict) -> pd.DataFrame:
    rows = []
    for m, e in summary["models"].items():
        if m in ("other half",):
            continue
        rows.append({"model": m,
                     "Fidelity L1 x10^3": _ci(e.get("fidelity_l1", {}).get("mean"), 2, 1e3),
                     "Fidelity L2 x10^4": _ci(e.get("fidelity_l2", {}).get("mean"), 2, 1e4),
                     "MMD L1 x10^3": _ci(e.get("mmd_l1", {}).get("mean"), 2, 1e3),
                     "MMD L2 x10^4": _ci(e.get("mmd_l2", {}).get("mean"), 2, 1e4),
                     "Consistency L1 x10^3": _ci(e.get("consistency_l1", {}).get("mean"), 2, 1e3),
                     "Consistency L2 x10^4": _ci(e.get("consistency_l2", {}).get("mean"), 2, 1e4)})
    return pd.DataFrame(rows)


def _paired_table(summary: dict, col: str) -> pd.DataFrame:
    rows = []
    for base, per in summary["paired"].items():
        for m, res in per.items():
            if col not in res:
                continue
            d, w = res[col]["difference_mean"], res[col]["wilcoxon"]
            p = w.get("p_value")
            rows.append({"model": m, "against": base.replace("vs ", ""), "pairs": w.get("n"),
                         "mean difference [95% CI]": _ci(d, 3),
                         "Wilcoxon p": "" if p is None else f"{p:.2g}"})
    return pd.DataFrame(rows)


def write_shape_report(out: Path, rows: pd.DataFrame, summary: dict, config, figures: bool = True) -> None:
    """``summary.json``, ``summary.md`` and the figures of a shape run (single or pooled) into ``out``."""
    out = Path(out)
    taus = list(config.taus)
    truth = bool(summary.get("has_truth"))
    figs = {}
    if figures:
        figs = _figures(out, rows, summary, taus)
    summary["figures"] = figs
    summary["verdicts"] = shape_verdicts(summary, rows)  # the opening of summary.md
    atomic_write_json(out / "summary.json", summary)
    n_tracks = summary["models"].get("input", {}).get("tracks")
    md = [f"# Shape quality of completions: {summary['seq']}", "", *shape_verdict_lines(summary),
          f"{summary['crops']} crops, {summary['scored_crops']} scored (at least {config.min_points} points; "
          f"{summary['skipped_small']} smaller ones left out), {n_tracks} tracks. Completions made in "
          f"{summary['box_source_description']}; every score in the canonical frame of the crop's labelled box "
          "(car length 1). Intervals: 95% percentile bootstrap that resamples whole tracks "
          "(crops of one track are not independent).", "",
          "## Does the completion predict surface this frame did not see?", "",
          f"Hidden-but-seen set H_t: the track's other crops, each mapped by its own labelled box, minus every "
          f"point within {config.hidden_radius:g} car lengths of this frame's input, thinned on a "
          f"{config.voxel:g} grid; recall = share of H_t within tau of the completion (tau = "
          f"{', '.join(f'{t:g}' for t in taus)} car lengths), mean dist = mean distance from H_t to the "
          f"completion. Crops whose H_t has fewer than {config.min_hidden} points get no hidden score (column "
          "'hidden scored'). Every model is placed in the same box, so these scores differ only by shape.", "",
          markdown_table(_headline(summary, taus, truth)), "",
          "- `input`: the raw crop itself, the floor a completion must beat (its recall at tau <= "
          f"{config.hidden_radius:g} "
          "is 0 by construction: H_t lies farther than that from the input).",
          "- `other half`: the reference against itself: H_t made from every other frame of one half of the "
          "track, 'completed' by this frame's input plus the other half's points, thinned to 1,024 points like a "
          "completion. It is what labelled-box "
          "noise, moving-vehicle scan skew and the reference's sampling leave: no completion can be expected "
          "to score much better.",
          "- all networks output 1,024 points (cpu preset) and the template has 1,024: with ~0.04 car lengths "
          "between neighbouring output points, recall at the smallest tau is limited by density for every model "
          "alike" + (", as the `truth` row (the true shape thinned to 1,024 points) shows." if truth else "."), ""]
    for t in taus:
        pt = _paired_table(summary, f"hidden_recall_{t:g}")
        if len(pt):
            md += [f"### Paired: hidden recall @{t:g} against the template and the input (and VPC-Net against PCN)", "",
                   "Per crop, model minus baseline; the interval resamples tracks; the Wilcoxon signed-rank p-value "
                   "treats crops as independent and is optimistic.", "", markdown_table(pt), ""]
    if truth and summary.get("rank_agreement"):
        ra = summary["rank_agreement"]
        t = pd.DataFrame([{"aggregated ~ true": k, "models": len(v["models"]),
                           "Spearman rho (models)": f"{v['rho_models']:.2f}",
                           "95% CI": "" if v["rho_models_ci"] is None else
                           f"[{v['rho_models_ci'][0]:.2f}, {v['rho_models_ci'][1]:.2f}]",
                           "rho per crop": f"{v['rho_crops']:.2f}", "crop rows": v["crop_rows"]}
                           for k, v in ra.items()])
        md += ["## Does the aggregated reference rank models as the truth does? (simulated drive)", "",
               "Spearman's rho between the models' mean aggregated-reference score and their mean score against the "
               "true shape (rho over models, interval from resampled tracks), and pooled over every crop and model "
               "(`truth_cd_l1` is lower-better, so a good reference gives a negative rho with recall).", "",
               markdown_table(t), ""]
    from harness.inputs.references import reference_sentence  # the MMD set, its sha256, and whether results/ used it

    refs_words = reference_sentence(summary.get("mmd_reference_set"), summary.get("mmd_references"))
    md += ["## PCN's KITTI metrics", "",
           "- Fidelity: mean distance from each input point to its nearest completion point (L1, PCN) and the mean "
           "squared distance (L2, PoinTr's `ChamferDistanceL2_split` first term); labelled box frame.",
           f"- MMD: Chamfer distance to the nearest car of the reference set ({refs_words}); "
           "L1 = PCN's form (mean_x d + mean_y d) / 2, L2 = PoinTr's `ChamferDistanceL2` (mean_x d^2 + mean_y d^2); "
           "each completion in its own box's frame.",
           "- Consistency: Chamfer distance (same two forms) between the completions of one track in adjacent frames, "
           "each in its own box's frame; the mean here is over adjacent pairs (PoinTr averages per car first).",
           "- The template scores near-perfect MMD (it is made of procedural cars, like the reference set) and perfect "
           "Consistency (it does not change between frames): neither number says anything about shape on its own.", "",
           markdown_table(_pcn_metrics(summary)), ""]
    md += ["## What limits the reference", "",
           "The aggregated points of other frames are placed by their labelled boxes: box noise (a few cm and "
           "about a degree on KITTI) and the scan skew of moving vehicles (up to speed x 0.1 s over a sweep) blur "
           "them, and parts that no frame saw (the far side of a car passed on one side) are never in H_t, so "
           "recall measures only the surface some frame saw. The `other half` row measures this floor on the "
           "same crops.", ""]
    if figs:
        md += ["## Figures", ""] + [f"![{k}]({v})" for k, v in figs.items()] + [""]
    md.append(provenance_markdown(summary["provenance"]))
    atomic_write_text(out / "summary.md", "\n".join(md) + "\n")


def _figures(out: Path, rows: pd.DataFrame, summary: dict, taus) -> dict:
    from harness.reports.figures import pyplot, save_figure

    plt = pyplot()
    tmid = f"{taus[0]:g}"  # the smallest threshold (0.02 by default), the hidden recall to read, as printed
    models = [m for m, e in summary["models"].items() if f"hidden_recall_{tmid}" in e]
    figs = {}
    if models:
        fig, ax = plt.subplots(figsize=(7, 3.6))
        est = [summary["models"][m][f"hidden_recall_{tmid}"]["mean"] for m in models]
        y = [e["estimate"] for e in est]
        lo = [e["estimate"] - (e["lo"] if e["lo"] is not None else e["estimate"]) for e in est]
        hi = [(e["hi"] if e["hi"] is not None else e["estimate"]) - e["estimate"] for e in est]
        ax.bar(range(len(models)), y, yerr=[lo, hi], capsize=3, color="#1f77b4")
        ax.set_xticks(range(len(models)), models, rotation=30, ha="right")
        ax.set_ylabel(f"hidden-surface recall @ {tmid} car lengths")
        ax.set_ylim(0, 1)
        ax.set_title(f"{summary['seq']}: mean over crops, 95% CI over tracks")
        fig.tight_layout()
        save_figure(fig, out / "hidden_recall.png", dpi=120)
        figs["hidden recall by model"] = "hidden_recall.png"
        fig, ax = plt.subplots(figsize=(7, 3.6))
        edges = [3, 30, 100, 300, 1000, np.inf]
        labels = [f"{a:g}-{b:g}" if np.isfinite(b) else f">= {a:g}" for a, b in zip(edges[:-1], edges[1:])]
        for m in models:
            sub = rows[rows["model"] == m]
            cut = pd.cut(sub["num_points"], edges, right=False, labels=labels)
            ax.plot(labels, sub.groupby(cut, observed=False)[f"hidden_recall_{tmid}"].mean().to_numpy(), marker="o",
                    label=m)
        ax.set_xlabel("input points per crop")
        ax.set_ylabel(f"hidden recall @ {tmid}")
        ax.set_ylim(0, 1)
        ax.legend(fontsize=7, ncol=2, loc="lower right")
        fig.tight_layout()
        save_figure(fig, out / "hidden_recall_vs_points.png", dpi=120)
        figs["hidden recall against input points"] = "hidden_recall_vs_points.png"
    return figs
