"""Which downstream protocol ranks the models the way their shape quality does (``harness tables``).

For one sequence, every model (the shipped networks and the template) has shape scores and, under each
protocol and box source, a downstream error. This module collects both from the saved runs under
``results/`` and measures their agreement over models with Spearman's rho (docs/design.md, Protocol
agreement):

- shape scores: ``cd_l1_test`` (CD-L1 x10^3 on the procedural test split, ``results/vpcnet_eval``;
  networks only), ``hidden_recall_0.02`` (hidden-but-seen recall of ``harness shape`` on the
  sequence's crops), and on simulated drives ``truth_cd_l1`` (CD-L1 against the true shapes, also
  from ``harness shape``);
- downstream errors: per registration run (``<seq>/registration/**/pairs.csv``, grouped by protocol,
  box source, pairing and ICP back-end) the mean completed rotation error; per pose run
  (``<seq>/pose/**/pose.csv``) the mean heading error (mod 360) and the mean BEV IoU.

rho is taken between "quality" and "downstream quality", both oriented so that larger is better
(``-CD``, recall; ``-error``, IoU), so +1 means the protocol orders the models exactly as the shape
score does. Its interval resamples whole tracks of the downstream runs (the same draws for every model,
:func:`harness.metrics.stats.draw_group_counts`) with the shape scores held fixed; with four to six models
every interval is wide, and the table says how many models each rho is over.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

__all__ = ["shape_scores", "downstream_runs", "agreement_table", "spearman_with_interval"]

from harness.metrics.stats import N_BOOT  # noqa: E402  the one default of every interval

LEVEL = 0.95
MODEL_ORDER = ("still", "partial", "template", "vpcnet", "pcn", "topnet", "3depn", "stn", "stn_pfe", "truth")
BASELINES = ("still", "partial")  # shown beside the models, never ranked
SHAPE_SCORES = {"cd_l1_test": -1.0, "hidden_recall_0.02": 1.0, "truth_cd_l1": -1.0}  # sign: larger is better


def _table(path: Path, need: list[str]) -> pd.DataFrame:
    from harness.reports.tables_io import read_csv  # the one reader of results CSVs (DataError naming the file)

    return read_csv(path, need)


def _json(path: Path) -> dict | None:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError):
        return None


def shape_scores(results: Path, seq: str) -> dict[str, dict[str, float]]:
    """model -> {score name -> value} for ``seq`` (module docstring); missing scores are left out."""
    results = Path(results)
    out: dict[str, dict[str, float]] = {}
    ev = results / "vpcnet_eval" / "per_shape.csv"
    if ev.is_file():
        per = pd.read_csv(ev)
        for name, g in per.groupby("model"):
            out.setdefault(str(name).removesuffix("_cpu"), {})["cd_l1_test"] = float(g["cd_l1"].mean())
    sh = _json(results / seq / "shape" / "summary.json")
    for model, m in ((sh or {}).get("models") or {}).items():
        for key in ("hidden_recall_0.02", "truth_cd_l1"):
            est = ((m.get(key) or {}).get("mean") or {}).get("estimate")
            if est is not None:
                out.setdefault(model, {})[key] = float(est)
    return out


def downstream_runs(results: Path, seq: str) -> list[dict]:
    """Every saved downstream run of ``seq``: dicts with ``protocol`` (a label naming protocol, box
    source, pairing and ICP), ``model``, ``metric``, ``larger_is_better``, ``values`` (n,) per pair or
    crop, ``groups`` (n,) their tracks and ``folder``."""
    results = Path(results)
    runs = []
    for pairs_csv in sorted((results / seq / "registration").glob("**/pairs.csv")):
        s = _json(pairs_csv.parent / "summary.json") or {}
        if not s.get("model"):
            continue
        pairs = _table(pairs_csv, ["track_id", "rot_err_partial", "rot_err_complete"])
        reg = pairs[pairs["rot_err_partial"].notna() & pairs["rot_err_complete"].notna()]
        bs = (s.get("box_source") or {}).get("name", "?")
        protocol = (s.get("protocol") or {}).get("name", "completed")  # runs before the option: completed
        icp = (s.get("icp") or {})
        label = f"registration {protocol}, {bs} boxes, {(s.get('pairing') or {}).get('mode', 'adjacent')} pairs"
        if protocol == "completed":  # scan-to-model has a solver of its own; --icp applies to its partial row only
            label += f", {icp.get('backend', 'open3d')} {icp.get('method', 'point_to_point').replace('_', '-')}"
        runs.append({"protocol": label, "model": s["model"], "metric": "rotation error mean (deg)",
                     "larger_is_better": False, "values": reg["rot_err_complete"].to_numpy(dtype=float),
                     "groups": reg["track_id"].to_numpy(), "folder": pairs_csv.parent})
        if "rot_err_still" in reg:  # no registration at all: identity rotation, centroid shift
            ok = reg["rot_err_still"].notna()
            runs.append({"protocol": label, "model": "still", "metric": "rotation error mean (deg)",
                         "larger_is_better": False, "values": reg.loc[ok, "rot_err_still"].to_numpy(dtype=float),
                         "groups": reg.loc[ok, "track_id"].to_numpy(), "folder": pairs_csv.parent})
        # The partial baseline of the same pairs; scan-to-model's like-for-like one uses its own solver.
        base = "rot_err_partial_4dof" if "rot_err_partial_4dof" in reg else "rot_err_partial"
        if base in reg:
            runs.append({"protocol": label, "model": "partial", "metric": "rotation error mean (deg)",
                         "larger_is_better": False, "values": reg[base].to_numpy(dtype=float),
                         "groups": reg["track_id"].to_numpy(), "folder": pairs_csv.parent})
    for pose_csv in sorted((results / seq).glob("pose*/**/pose.csv")):  # ** matches no folder too
        s = _json(pose_csv.parent / "summary.json") or {}
        rows = _table(pose_csv, ["track_id", "model", "heading_err_360", "bev_iou"])
        bs = (s.get("box_source") or {}).get("name", "?")
        for model, g in rows.groupby("model"):
            for col, metric, up in (("heading_err_360", "heading error mean (deg)", False),
                                    ("bev_iou", "BEV IoU mean", True)):
                ok = g[col].notna()
                runs.append({"protocol": f"pose refinement, {bs} start boxes", "model": str(model), "metric": metric,
                             "larger_is_better": up, "values": g.loc[ok, col].to_numpy(dtype=float),
                             "groups": g.loc[ok, "track_id"].to_numpy(), "folder": pose_csv.parent})
    return runs


def spearman_with_interval(quality: dict[str, float], runs: list[dict], n_boot: int = N_BOOT, level: float = LEVEL,
                           seed: int = 0) -> dict:
    """rho between ``quality`` (model -> value, larger better) and the runs' downstream means over the models
    both have, with a track-resampled interval (module docstring). ``runs``: one per model, same metric."""
    from scipy.stats import spearmanr

    from harness.metrics.stats import draw_group_counts

    runs = [r for r in runs if r["model"] in quality and len(r["values"])]
    if len(runs) < 3:
        return {"rho": None, "lo": None, "hi": None, "models": len(runs)}
    sign = 1.0 if runs[0]["larger_is_better"] else -1.0
    q = np.array([quality[r["model"]] for r in runs])
    means = np.array([np.mean(r["values"]) for r in runs]) * sign
    rho = float(spearmanr(q, means).statistic)
    tracks = sorted({str(t) for r in runs for t in r["groups"]})
    index = {t: i for i, t in enumerate(tracks)}
    counts = draw_group_counts(len(tracks), n_boot, seed)  # (n_boot, n_tracks)
    boot = np.empty((n_boot, len(runs)))
    for j, r in enumerate(runs):
        codes = np.array([index[str(t)] for t in r["groups"]])
        w = counts[:, codes]  # (n_boot, n) weight of each pair in each draw
        tot = w.sum(axis=1)
        boot[:, j] = np.where(tot > 0, (w * r["values"][None, :]).sum(axis=1) / np.maximum(tot, 1), np.nan) * sign
    rhos = np.array([spearmanr(q, b).statistic for b in boot if np.isfinite(b).all() and np.ptp(b) > 0])
    rhos = rhos[np.isfinite(rhos)]
    a = (1 - level) / 2
    lo, hi = (float(np.quantile(rhos, a)), float(np.quantile(rhos, 1 - a))) if len(rhos) else (None, None)
    return {"rho": rho, "lo": lo, "hi": hi, "models": len(runs)}


def agreement_table(results: str | Path, seqs: list[str] | None = None) -> pd.DataFrame:
    """One row per (sequence, protocol, metric): each model's downstream mean and rho against every shape
    score (module docstring). Sequences: every ``results/<seq>`` with downstream runs (default)."""
    results = Path(results)
    if seqs is None:
        seqs = sorted(p.name for p in results.iterdir() if p.is_dir() and ((p / "registration").is_dir()
                                                                          or any(p.glob("pose*"))))
    rows = []
    for seq in seqs:
        scores = shape_scores(results, seq)
        runs = downstream_runs(results, seq)
        keys = list(dict.fromkeys((r["protocol"], r["metric"]) for r in runs))
        for protocol, metric in keys:
            group = [r for r in runs if (r["protocol"], r["metric"]) == (protocol, metric)]
            by_model = {r["model"]: r for r in group}  # one run per model (the last found)
            if len([m for m in by_model if m not in BASELINES]) < 2:
                continue
            row = {"seq": seq, "protocol": protocol, "metric": metric}
            for m, r in by_model.items():
                row[m] = float(np.mean(r["values"])) if len(r["values"]) else None
            for score in SHAPE_SCORES:
                quality = {m: SHAPE_SCORES[score] * v[score] for m, v in scores.items() if score in v}
                res = spearman_with_interval(quality, [r for m, r in by_model.items() if m not in BASELINES])
                row[f"rho {score}"] = res["rho"]
                row[f"rho {score} lo"] = res["lo"]
                row[f"rho {score} hi"] = res["hi"]
                row[f"models {score}"] = res["models"]
            rows.append(row)
    df = pd.DataFrame(rows)
    if not len(df):
        return df
    first = ["seq", "protocol", "metric", *[m for m in MODEL_ORDER if m in df]]
    return df[first + [c for c in df if c not in first]]
