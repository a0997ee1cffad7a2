"""Every results table, regenerated from saved runs (``harness tables``).

The analogues of the paper's tables, each recomputed from the per-item files a run saved (never copied
from its summary), as Markdown and CSV under ``<results>/tables/``:

========================  ==============================================  ==========================================
file                      content (paper)                                 made from
========================  ==============================================  ==========================================
``table1_completion``     CD-L1, CD-L2, EMD, Fidelity per model, over     ``vpcnet_eval/per_shape.csv``
                          all partials and per kind (LiDAR, depth)        (``vpcnet eval``)
                          (Table 1: comparison of methods)
``table2_ablation``       the same per model with its STN / PFE /         ``vpcnet_eval/per_shape.csv``
                          refiner flags, all partials (Table 2)
``table3_robustness``     CD by visible ratio per model (Table 3)         ``robustness/per_shape.csv``
                                                                          (``harness robustness``)
``table4_registration``   mean and median rotation / translation errors,  ``<seq>/registration/pairs.csv`` +
                          partial against completed, per run (Table 4)    ``summary.json`` (``harness registration``)
``table5_registration_``  the example pairs per run, easiest to hardest   the same files
``examples``              (Table 5)
``completeness``          overlap-ratio quantiles per sequence (the       ``<seq>/completeness/completeness.csv``
                          paper's completeness figure, as a table)        (``harness completeness``)
========================  ==============================================  ==========================================

Registration runs are found as ``<results>/*/registration/pairs.csv`` and, for ``--compare`` runs,
``<results>/*/registration/*/pairs.csv`` (one row per variant); completeness runs as
``<results>/*/completeness/completeness.csv``. A table whose inputs are missing is skipped with a note;
a file that exists but cannot be read is reported (the other tables are still made).
``<results>/tables/README.md`` lists which table came from which files and the command that made each
source (from its provenance or summary file).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import pandas as pd

from kitti_io.atomic import atomic_to_csv, atomic_write_text
from kitti_io.errors import DataError

__all__ = ["TableResult", "TablesResult", "make_tables", "completion_tables", "robustness_tables",
           "registration_tables", "completeness_table", "model_flags", "find_registration_runs",
           "find_completeness_runs"]


@dataclass
class TableResult:
    """One regenerated table: its key, title, written files, sources and their commands."""

    key: str
    title: str
    table: pd.DataFrame
    files: list[Path] = field(default_factory=list)
    sources: list[tuple[Path, str | None]] = field(default_factory=list)  # (file, command that made it)


@dataclass
class TablesResult:
    """What :func:`make_tables` made: ``tables`` (key -> TableResult), ``skipped`` and ``errors``
    (key -> reason), and the index ``readme``."""

    tables: dict[str, TableResult]
    skipped: dict[str, str]
    errors: dict[str, str]
    readme: Path


# ------------------------------------------------------------------------------------------ reading


def _read_csv(path: Path, need: list[str]) -> pd.DataFrame:
    try:
        df = pd.read_csv(path, keep_default_na=False, na_values=[""])
    except (OSError, ValueError, pd.errors.ParserError) as e:
        raise DataError(path, f"not a readable CSV ({e.__class__.__name__})") from None
    missing = [c for c in need if c not in df.columns]
    if missing:
        raise DataError(path, f"lacks the column(s) {', '.join(missing)}")
    return df


def _read_json(path: Path) -> dict | None:
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        raise DataError(path, "not a readable JSON file") from None


def _command(prov: dict | None) -> str | None:
    if not prov:
        return None
    if "command" in prov:
        return prov.get("command")
    return (prov.get("provenance") or {}).get("command")


def _rel(path: Path, root: Path) -> str:
    try:
        return str(Path(path).relative_to(root))
    except ValueError:
        return str(path)


def _write(df: pd.DataFrame, out: Path, stem: str, title: str, intro: list[str], digits: int = 3,
           body: str | None = None) -> list[Path]:
    from .report import markdown_table

    out.mkdir(parents=True, exist_ok=True)
    csv, md = out / f"{stem}.csv", out / f"{stem}.md"
    atomic_to_csv(df, csv)
    text = [f"# {title}", "", *intro, "", body if body is not None else markdown_table(df, digits), ""]
    atomic_write_text(md, "\n".join(text) + "\n")
    return [md, csv]


# ----------------------------------------------------------------------------- Tables 1 and 2


def model_flags(name: str) -> dict[str, bool] | None:
    """STN / PFE / refiner flags of a model named like its weights ('vpcnet_cpu', 'stn_pfe_paper', ...)."""
    from vpcnet.model import MODEL_FLAGS

    for key in sorted(MODEL_FLAGS, key=len, reverse=True):
        if name == key or name.startswith(key + "_") or name.startswith(key + "-"):
            return dict(MODEL_FLAGS[key])
    return None


EVAL_METRICS = ["cd_l1", "cd_l2", "emd", "fidelity"]
EVAL_LABELS = {"cd_l1": "CD-L1 x10^3", "cd_l2": "CD-L2 x10^3", "emd": "EMD x10^2", "fidelity": "Fidelity x10^3"}


def completion_tables(per_shape: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Table 1 (per model: kind all, then lidar, then depth) and Table 2 (flags, all partials; the VPC-Net
    family only: networks of another architecture have no STN / PFE / refiner flags)."""
    from vpcnet.evaluate import summary_table

    t = summary_table(per_shape)
    order = {"all": 0, "lidar": 1, "depth": 2}
    models = list(dict.fromkeys(per_shape["model"]))
    t = t.assign(_k=t["kind"].map(lambda k: order.get(k, 3)), _m=t["model"].map(models.index))
    t1 = t.sort_values(["_k", "_m"], kind="stable").drop(columns=["_k", "_m"]).reset_index(drop=True)
    allk = t1[t1["kind"] == "all"]
    rows = []
    for r in allk.itertuples(index=False):
        fl = model_flags(str(r.model))
        if fl is None:  # TopNet, 3D-EPN, ...: not an ablation of VPC-Net; they are in Table 1
            continue
        yes = (lambda f: "x" if fl[f] else "")
        rows.append({"STN": yes("stn"), "PFE": yes("pfe"), "Refiner": yes("refiner"), "model": r.model,
                     "partials": r.partials, "cd_l1": r.cd_l1, "cd_l2": r.cd_l2, "emd": r.emd,
                     "_order": sum(fl.values())})
    t2 = pd.DataFrame(rows, columns=["STN", "PFE", "Refiner", "model", "partials", "cd_l1", "cd_l2", "emd", "_order"])
    t2 = t2.sort_values("_order", kind="stable").drop(columns="_order").reset_index(drop=True)
    return t1, t2


def _eval_tables(results: Path, out: Path) -> list[TableResult]:
    src = results / "vpcnet_eval" / "per_shape.csv"
    if not src.is_file():
        raise FileNotFoundError(src)
    per = _read_csv(src, ["model", "kind", *EVAL_METRICS])
    cmd = _command(_read_json(results / "vpcnet_eval" / "provenance.json"))
    t1, t2 = completion_tables(per)
    n_shapes = per["seed"].nunique() if "seed" in per.columns else None
    intro = [f"{int((per['model'] == per['model'].iloc[0]).sum()) if len(per) else 0} partials per model"
             + (f" of {n_shapes} test shapes" if n_shapes is not None else "") +
             ", canonical frame (car length 1). CD-L1 and CD-L2 x10^3 against the complete cloud, EMD x10^2, "
             "Fidelity x10^3 (input to nearest output point); means. Recomputed from "
             f"`{_rel(src, results)}`."]
    sources = [(src, cmd)]
    res = []
    t1_out = t1.rename(columns=EVAL_LABELS)
    res.append(TableResult("table1", "Table 1: completion on the test split", t1_out,
                           _write(t1_out, out, "table1_completion", "Table 1: completion on the held-out test split",
                                  intro + ["", "Rows: models, over all partials (kind `all`) and per kind of partial "
                                           "(`lidar`: HDL-64E scans; `depth`: depth-camera views)."]), sources))
    t2_out = t2.rename(columns={k: v for k, v in EVAL_LABELS.items() if k in t2.columns})
    res.append(TableResult("table2", "Table 2: ablation of the modules", t2_out,
                           _write(t2_out, out, "table2_ablation", "Table 2: ablation (STN, PFE, refiner)",
                                  intro + ["", "All partials; module flags from the model name of the weights "
                                           "(PCN: none; VPC-Net: all three)."]), sources))
    return res


# ------------------------------------------------------------------------------------- Table 3


def robustness_tables(per_shape: pd.DataFrame) -> pd.DataFrame:
    """Table 3 from a robustness per_shape.csv (:func:`harness.robustness.robustness_table`)."""
    from .robustness import robustness_table

    return robustness_table(per_shape)


def _robustness(results: Path, out: Path) -> list[TableResult]:
    from .robustness import table_markdown

    src = results / "robustness" / "per_shape.csv"
    if not src.is_file():
        raise FileNotFoundError(src)
    per = _read_csv(src, ["model", "seed", "visible_ratio", "cd_l1", "cd_l2"])
    try:
        t = robustness_tables(per)
    except ValueError as e:
        raise DataError(src, str(e)) from None
    prov = _read_json(results / "robustness" / "provenance.json")
    cfg = (prov or {}).get("config", {})
    n_text = cfg.get("n_points")
    intro = [f"{per['seed'].nunique()} test shapes, canonical frame (car length 1). Partials show the share v of the "
             "ground-truth surface (planar cut along a per-shape viewing direction"
             + (f", subsampled to {n_text} points" if n_text else "") + "); CD-L1 and CD-L2 x10^3 against the "
             f"complete cloud, means. Recomputed from `{_rel(src, results)}`."]
    files = _write(t, out, "table3_robustness", "Table 3: robustness to missing content (visible ratio)", intro,
                   body=table_markdown(t))
    return [TableResult("table3", "Table 3: robustness by visible ratio", t, files, [(src, _command(prov))])]


# ----------------------------------------------------------------------------- Tables 4 and 5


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

    Errors are recomputed from the pairs (:func:`harness.registration.summarize`); beside each mean and
    median its track-resampled 95% interval (``CI lo`` / ``CI hi`` columns, empty for a run with a single
    track) and the run's number of tracks (registered pairs' distinct track ids); per input the registered pairs
    without an ICP correspondence (fitness 0) and with a rotation error of exactly 0 deg, and the errors over the
    pairs with a correspondence on both inputs (``with corr.:`` columns,
    :func:`harness.report.correspondence_columns`); the number of example
    rows is the run's ``n_examples`` (default 10), chosen as the run chose them
    (:func:`harness.registration.pick_examples`).
    """
    from .registration import pick_examples, summarize
    from .report import correspondence_columns, error_columns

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


def _registration(results: Path, out: Path) -> list[TableResult]:
    found = find_registration_runs(results)
    if not found:
        raise FileNotFoundError(results / "<seq>" / "registration" / "pairs.csv")
    runs, sources = [], []
    for label, folder in found:
        pairs = _read_csv(folder / "pairs.csv", REG_COLUMNS)
        summary = _read_json(folder / "summary.json")
        runs.append((label, pairs, summary))
        sources.append((folder / "pairs.csv", _command(summary)))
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
    from .report import markdown_table, merge_interval_columns

    t4_files = _write(t4, out, "table4_registration", "Table 4: registration errors, partial against completed",
                      intro4, digits=4, body=markdown_table(merge_interval_columns(t4, 4), 4))

    body = []
    for label in dict.fromkeys(t5["run"]):
        part = t5[t5["run"] == label].drop(columns=["run"])
        body += [f"## {label}", "", markdown_table(part.reset_index(drop=True), 4), ""]
    intro5 = ["Per run, registered pairs at evenly spaced ranks of the partial rotation error (easiest to hardest), "
              "as each run chose them; rotation error in degrees, translation error in metres."]
    t5_files = _write(t5, out, "table5_registration_examples", "Table 5: registration examples", intro5,
                      body="\n".join(body) if body else "(no registered pairs)")
    return [TableResult("table4", "Table 4: average registration errors", t4, t4_files, sources),
            TableResult("table5", "Table 5: registration examples", t5, t5_files, sources)]


# ------------------------------------------------------------------------------------ completeness


def find_completeness_runs(results: Path) -> list[tuple[str, Path]]:
    """(label, folder) of every ``<results>/<seq>/completeness`` run with a completeness.csv."""
    return [(p.parent.parent.name, p.parent) for p in sorted(Path(results).glob("*/completeness/completeness.csv"))]


COMPLETENESS_STATS = [("count", "crops measured"), ("mean", "mean"), ("q00", "min"), ("q10", "q10"),
                      ("q25", "q25"), ("q50", "median"), ("q75", "q75"), ("q90", "q90"), ("q100", "max"),
                      ("share_below_0.5", "share < 0.5")]


def completeness_table(runs: list[tuple[str, pd.DataFrame, dict | None]]) -> pd.DataFrame:
    """Overlap-ratio quantiles per run (:func:`harness.completeness.quantile_table`) from (label, table, json)."""
    from .completeness import quantile_table

    from .stats import describe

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


def _completeness(results: Path, out: Path) -> list[TableResult]:
    found = find_completeness_runs(results)
    if not found:
        raise FileNotFoundError(results / "<seq>" / "completeness" / "completeness.csv")
    runs, sources = [], []
    for label, folder in found:
        table = _read_csv(folder / "completeness.csv", ["overlap_ratio"])
        summary = _read_json(folder / "completeness.json")
        runs.append((label, table, summary))
        sources.append((folder / "completeness.csv", _command(summary)))
    t = completeness_table(runs)
    intro = ["Overlap ratio R_o = S_p / S_c of every crop with its completion, by the estimator each run names "
             "(`visible`, the default: the area share of the completed surface that faces and is visible from the "
             "sensor and lies inside the angular footprint of the input returns; `coverage`: the share of "
             "completion points within a coverage radius of an input point, which counts points rather than "
             "area, see results/overlap/overlap_truth.md); quantiles over the measured crops of each run (empty "
             "crops have no ratio), mean and median with 95% intervals that resample whole tracks, recomputed "
             "from its `completeness.csv`. The paper shows these as a histogram (its completeness figure); each "
             "run's completeness_hist.png is that figure."]
    from .report import markdown_table, merge_interval_columns

    files = _write(t, out, "completeness", "Completeness: overlap-ratio quantiles per sequence", intro,
                   body=markdown_table(merge_interval_columns(t, 3), 3))
    return [TableResult("completeness", "Completeness (overlap ratio quantiles)", t, files, sources)]


# ------------------------------------------------------------------------------------ shape


def find_shape_runs(results: Path) -> list[tuple[str, Path]]:
    """(label, folder) of every ``<results>/<seq>/shape`` run with a shape.csv and its shape.json."""
    return [(p.parent.parent.name, p.parent) for p in sorted(Path(results).glob("*/shape/shape.csv"))
            if (p.parent / "shape.json").is_file()]


def shape_table(runs: list[tuple[str, pd.DataFrame, dict]]) -> pd.DataFrame:
    """Per run and model, the headline shape scores recomputed from shape.csv with their track intervals
    (:func:`harness.shape_report.summarize_shape`); ``runs``: (label, shape.csv rows, shape.json settings)."""
    from .shape import ShapeConfig
    from .shape_report import summarize_shape

    rows = []
    for label, table, settings in runs:
        cfg = ShapeConfig(models=tuple(settings["models"]), taus=tuple(settings["taus"]),
                          hidden_radius=settings["hidden_radius"], voxel=settings["voxel"],
                          min_hidden=settings["min_hidden"], min_points=settings["min_points"],
                          mmd_forms=tuple(settings.get("mmd_forms", ("l1", "l2"))))
        order = list(dict.fromkeys(table["model"]))
        summary = summarize_shape(table, cfg, order)
        for m, e in summary["models"].items():
            row = {"run": label, "model": m, "crops": e["crops"], "tracks": e["tracks"], "hidden scored": e["hidden_scored"]}
            for col, name, scale in ([(f"hidden_recall_{t:g}", f"hidden recall @{t:g}", 1.0) for t in cfg.taus]
                                     + [("hidden_mean_dist", "hidden mean dist x10^3", 1e3),
                                        ("fidelity_l1", "Fidelity L1 x10^3", 1e3), ("mmd_l1", "MMD L1 x10^3", 1e3),
                                        ("mmd_l2", "MMD L2 x10^4", 1e4),
                                        ("consistency_l1", "Consistency L1 x10^3", 1e3)]
                                     + [(f"truth_hidden_recall_{t:g}", f"true hidden recall @{t:g}", 1.0) for t in cfg.taus]
                                     + [("truth_cd_l1", "true CD-L1 x10^3", 1e3)]):
                iv = e.get(col, {}).get("mean")
                row[name] = None if not iv or iv.get("estimate") is None else iv["estimate"] * scale
                row[f"{name} CI lo"] = None if not iv or iv.get("lo") is None else iv["lo"] * scale
                row[f"{name} CI hi"] = None if not iv or iv.get("hi") is None else iv["hi"] * scale
            rows.append(row)
    return pd.DataFrame(rows)


def _shape(results: Path, out: Path) -> list[TableResult]:
    found = find_shape_runs(results)
    if not found:
        raise FileNotFoundError(results / "<seq>" / "shape" / "shape.csv")
    runs, sources = [], []
    for label, folder in found:
        table = _read_csv(folder / "shape.csv", ["model", "seq", "track_id", "hidden_recall_0.05"])
        table["note"] = table["note"].astype(object).fillna("").astype(str) if "note" in table else ""
        settings = _read_json(folder / "shape.json") or {}
        summary = _read_json(folder / "summary.json")
        runs.append((label, table, settings))
        sources.append((folder / "shape.csv", _command(summary)))
    t = shape_table(runs)
    intro = ["Shape quality on real and simulated crops without the box doing the work (`harness shape`): "
             "hidden-surface recall = share of the track-aggregated surface that this frame did not see but "
             "other frames did (H_t) within tau car lengths of the completion, every model in the same labelled "
             "box; Fidelity, MMD and Consistency as PCN (L1 forms; the L2 forms are in each run's summary); "
             "`true` columns against the true shape (simulated drives only). Means over crops with 95% intervals "
             "that resample whole tracks, recomputed from each run's shape.csv. `input` is the raw crop, `other "
             "half` the reference against itself (its floor), `truth` the true shape thinned to 1,024 points."]
    from .report import markdown_table, merge_interval_columns

    md = markdown_table(merge_interval_columns(t.dropna(axis=1, how="all"), 3), 3)
    files = _write(t, out, "shape", "Shape quality without ground truth (hidden-surface recall, PCN's KITTI metrics)",
                   intro, body=md)
    return [TableResult("shape", "Shape quality (hidden-surface recall, Fidelity, MMD, Consistency)", t, files,
                        sources)]


# ---------------------------------------------------------------------------------- pose, agreement


def _pose(results: Path, out: Path) -> list[TableResult]:
    from .tables_downstream import pose_tables

    return pose_tables(results, out)


def _agreement(results: Path, out: Path) -> list[TableResult]:
    from .tables_downstream import agreement_tables

    return agreement_tables(results, out)


# ------------------------------------------------------------------------------------------ all


BUILDERS: list[tuple[str, Callable[[Path, Path], list[TableResult]], tuple[str, ...]]] = [
    ("Tables 1 and 2 (completion, ablation)", _eval_tables, ("table1", "table2")),
    ("Table 3 (robustness)", _robustness, ("table3",)),
    ("Tables 4 and 5 (registration)", _registration, ("table4", "table5")),
    ("Completeness (overlap ratio)", _completeness, ("completeness",)),
    ("Shape quality", _shape, ("shape",)),
    ("Pose by box refinement", _pose, ("pose",)),
    ("Protocol agreement", _agreement, ("agreement",)),
]
SOURCE_COMMANDS = {"table1": "vpcnet eval --update-weights-json", "table2": "vpcnet eval --update-weights-json", "table3": "harness robustness",
                   "table4": "harness registration --seq SEQ --out results/SEQ/registration",
                   "table5": "harness registration --seq SEQ --out results/SEQ/registration",
                   "completeness": "harness completeness --seq SEQ --out results/SEQ/completeness",
                   "shape": "harness shape --seq SEQ --out results/SEQ/shape",
                   "pose": "harness pose --seq SEQ --out results/SEQ/pose/BOXES",
                   "agreement": "harness registration / harness pose runs under results/SEQ"}


def make_tables(results: str | Path = "results", out: str | Path | None = None, argv: list[str] | None = None,
                log: Callable[[str], None] | None = print) -> TablesResult:
    """Regenerate every table whose inputs exist under ``results`` into ``out`` (default results/tables).

    Missing inputs skip their table (a note through ``log``); unreadable ones are reported in
    ``errors`` (and the README) while the other tables are still made.
    """
    from kitti_io.provenance import provenance, provenance_markdown

    results = Path(results)
    out = Path(out) if out is not None else results / "tables"
    if not results.is_dir():
        raise DataError(results, "results folder not found")
    log = log or (lambda s: None)
    tables: dict[str, TableResult] = {}
    skipped: dict[str, str] = {}
    errors: dict[str, str] = {}
    for label, build, keys in BUILDERS:
        try:
            for t in build(results, out):
                tables[t.key] = t
                log(f"{t.title}: {', '.join(_rel(f, results) for f in t.files)}")
        except FileNotFoundError as e:
            reason = f"no {_rel(Path(str(e)), results)} (made by `{SOURCE_COMMANDS[keys[0]]}`)"
            for k in keys:
                skipped[k] = reason
            log(f"skip {label}: {reason}")
        except DataError as e:
            for k in keys:
                errors[k] = str(e)
            log(f"not made: {label}: {e}")
    out.mkdir(parents=True, exist_ok=True)
    prov = provenance({"results": str(results), "out": str(out)}, argv)
    lines = ["# Results tables", "",
             f"Regenerated from the saved runs under `{results}` by `{prov['command']}`; each table is recomputed "
             "from the per-item files of its runs (Markdown and CSV side by side).", "",
             "| table | files | made from | source made by |", "|---|---|---|---|"]
    for _, _, keys in BUILDERS:
        for k in keys:
            if k in tables:
                t = tables[k]
                files = ", ".join(f"[{f.name}]({f.name})" for f in t.files)
                src = "<br>".join(f"`{_rel(p, results)}`" for p, _ in t.sources)
                cmds = "<br>".join(f"`{c}`" if c else "(no provenance file)" for _, c in t.sources)
                lines.append(f"| {t.title} | {files} | {src} | {cmds} |")
    lines.append("")
    if skipped or errors:
        lines += ["Not made:", ""]
        for k, r in skipped.items():
            lines.append(f"- {k}: skipped, {r}")
        for k, r in errors.items():
            lines.append(f"- {k}: unreadable input, {r}")
        lines.append("")
    lines.append("Numbering follows the paper: Table 1 methods, Table 2 ablation, Table 3 robustness, Table 4 "
                 "average registration errors, Table 5 registration examples; the completeness statistics are "
                 "the paper's overlap-ratio figure in table form.")
    readme = out / "README.md"
    atomic_write_text(readme, "\n".join(lines) + "\n" + provenance_markdown(prov))
    return TablesResult(tables, skipped, errors, readme)
