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
``against_template``      each completion's run minus the template's in   the same files + ``registration.json``
                          the same boxes, on the same pairs
``completeness``          overlap-ratio quantiles per sequence (the       ``<seq>/completeness/completeness.csv``
                          paper's completeness figure, as a table)        (``harness completeness``)
``follow``                follow ratio per model and transformation       ``<seq>/follow/follow.csv``
                          family, turned share (not in the paper)         (``harness follow``)
========================  ==============================================  ==========================================

Registration runs are found as ``<results>/*/registration/pairs.csv`` and, for ``--compare`` runs,
``<results>/*/registration/*/pairs.csv`` (one row per variant); completeness runs as
``<results>/*/completeness/completeness.csv``. A table whose inputs are missing is skipped with a note;
a file that exists but cannot be read is reported (the other tables are still made).
``<results>/tables/README.md`` lists which table came from which files and the command that made each
source (from its provenance or summary file).

This module makes Tables 1-3 and the index; the other tables are made in :mod:`harness.reports.tables_registration`
(Tables 4, 5), :mod:`harness.reports.tables_shape` (completeness, shape) and :mod:`harness.reports.tables_downstream`
(pose,
agreement), all with the readers and writer of :mod:`harness.reports.tables_io`; the functions of the first two and of
:mod:`harness.reports.tables_io` are importable from here too.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import pandas as pd

from harness.metrics.stats import N_BOOT
from harness.reports.tables_io import TableResult, command, read_csv, read_json, rel, write
from harness.reports.tables_registration import find_registration_runs, registration, registration_tables
from harness.reports.tables_shape import (
    completeness,
    completeness_table,
    find_completeness_runs,
    find_shape_runs,
    follow,
    shape,
    shape_table,
)
from kitti_io.atomic import atomic_write_text
from kitti_io.errors import DataError

__all__ = ["TableResult", "TablesResult", "make_tables", "completion_tables", "robustness_tables",
           "registration_tables", "completeness_table", "model_flags", "find_registration_runs",
           "find_completeness_runs", "find_shape_runs", "shape_table"]


@dataclass
class TablesResult:
    """What :func:`make_tables` made: ``tables`` (key -> TableResult), ``skipped`` and ``errors``
    (key -> reason), and the index ``readme``."""

    tables: dict[str, TableResult]
    skipped: dict[str, str]
    errors: dict[str, str]
    readme: Path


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


def against_reference(per_shape: pd.DataFrame, reference: str = "pcn_cpu",
                      metrics=("cd_l1", "cd_l2", "emd", "fidelity"),
                      n_boot: int = N_BOOT) -> list[str]:
    """Markdown lines: each model's mean of each metric over all partials divided by ``reference``'s on the
    same partials, with 95% intervals from resampling whole test shapes (``seed``;
    :func:`harness.metrics.stats.ratio_of_means_ci`). No lines when the reference or the shape column is missing."""
    from harness.metrics.stats import ratio_of_means_ci

    need = {"model", "partial", "seed", *metrics}
    if not need <= set(per_shape.columns) or reference not in set(per_shape["model"]):
        return []
    key = ["seed", "partial"]
    ref = per_shape[per_shape["model"] == reference].set_index(key)
    lines = ["", f"Each model's mean over all partials divided by {reference}'s on the same partials, with 95% "
             "intervals over test shapes (bootstrap of whole shapes):", "",
             "| model | " + " | ".join(f"{m} / {reference}" for m in metrics) + " |",
             "|---|" + "---|" * len(metrics)]
    for model in dict.fromkeys(per_shape["model"]):
        if model == reference:
            continue
        mine = per_shape[per_shape["model"] == model].set_index(key)
        both = mine.join(ref, suffixes=("", "_ref"), how="inner")
        cells = []
        for m in metrics:
            iv = ratio_of_means_ci(both[m], both[f"{m}_ref"], both.index.get_level_values("seed"), n_boot=n_boot)
            cells.append(f"{iv.estimate:.3f} [{iv.lo:.3f}, {iv.hi:.3f}]" if iv.lo is not None else
                         (f"{iv.estimate:.3f}" if iv.estimate is not None else "-"))
        lines.append(f"| {model} | " + " | ".join(cells) + " |")
    return lines


def _eval_tables(results: Path, out: Path) -> list[TableResult]:
    from harness.reports.report import markdown_table

    src = results / "vpcnet_eval" / "per_shape.csv"
    if not src.is_file():
        raise FileNotFoundError(src)
    per = read_csv(src, ["model", "kind", *EVAL_METRICS])
    prov = read_json(results / "vpcnet_eval" / "provenance.json")
    cmd = command(prov)
    t1, t2 = completion_tables(per)
    training = ((prov or {}).get("config") or {}).get("training") or {}
    if training:  # older evaluations did not record it
        from vpcnet.evaluate import budget_text

        t1 = t1.assign(training=t1["model"].map(lambda m: budget_text(training.get(m))))
        t2 = t2.assign(training=t2["model"].map(lambda m: budget_text(training.get(m))))
    n_shapes = per["seed"].nunique() if "seed" in per.columns else None
    intro = [f"{int((per['model'] == per['model'].iloc[0]).sum()) if len(per) else 0} partials per model"
             + (f" of {n_shapes} test shapes" if n_shapes is not None else "") +
             ", canonical frame (car length 1). CD-L1 and CD-L2 x10^3 against the complete cloud, EMD x10^2, "
             "Fidelity x10^3 (input to nearest output point); means. Recomputed from "
             f"`{rel(src, results)}`."]
    sources = [(src, cmd)]
    res = []
    t1_out = t1.rename(columns=EVAL_LABELS)
    res.append(TableResult("table1", "Table 1: completion on the test split", t1_out,
                           write(t1_out, out, "table1_completion", "Table 1: completion on the held-out test split",
                                 intro + ["", "Rows: models, over all partials (kind `all`) and per kind of partial "
                                          "(`lidar`: HDL-64E scans; `depth`: depth-camera views)."
                                          + (" `training`: each network's own budget (steps x batch, recipe, "
                                             "wall time on the machine that trained it, with whatever ran beside "
                                             "it: not a speed comparison)." if "training" in t1.columns else "")],
                                 body="\n".join([markdown_table(t1_out, 3), *against_reference(per)])), sources))
    t2_out = t2.rename(columns={k: v for k, v in EVAL_LABELS.items() if k in t2.columns})
    res.append(TableResult("table2", "Table 2: ablation of the modules", t2_out,
                           write(t2_out, out, "table2_ablation", "Table 2: ablation (STN, PFE, refiner)",
                                 intro + ["", "All partials; module flags from the model name of the weights "
                                          "(PCN: none; VPC-Net: all three)."
                                          + (" Rows of different `training` budgets are not an ablation at equal "
                                             "training." if "training" in t2.columns else "")]), sources))
    return res


# ------------------------------------------------------------------------------------- Table 3


def robustness_tables(per_shape: pd.DataFrame) -> pd.DataFrame:
    """Table 3 from a robustness per_shape.csv (:func:`harness.reports.robustness_table.robustness_table`)."""
    from harness.reports.robustness_table import robustness_table

    return robustness_table(per_shape)


def _robustness(results: Path, out: Path) -> list[TableResult]:
    from harness.reports.robustness_table import table_markdown

    src = results / "robustness" / "per_shape.csv"
    if not src.is_file():
        raise FileNotFoundError(src)
    per = read_csv(src, ["model", "seed", "visible_ratio", "cd_l1", "cd_l2"])
    try:
        t = robustness_tables(per)
    except ValueError as e:
        raise DataError(src, str(e)) from None
    prov = read_json(results / "robustness" / "provenance.json")
    cfg = (prov or {}).get("config", {})
    n_text = cfg.get("n_points")
    intro = [f"{per['seed'].nunique()} test shapes, canonical frame (car length 1). Partials show the share v of the "
             "ground-truth surface (planar cut along a per-shape viewing direction"
             + (f", subsampled to {n_text} points" if n_text else "") + "); CD-L1 and CD-L2 x10^3 against the "
             f"complete cloud, means. Recomputed from `{rel(src, results)}`."]
    files = write(t, out, "table3_robustness", "Table 3: robustness to missing content (visible ratio)", intro,
                  body=table_markdown(t))
    return [TableResult("table3", "Table 3: robustness by visible ratio", t, files, [(src, command(prov))])]


# ---------------------------------------------------------------------------------- pose, agreement


def _pose(results: Path, out: Path) -> list[TableResult]:
    from harness.reports.tables_downstream import pose_tables

    return pose_tables(results, out)


def _agreement(results: Path, out: Path) -> list[TableResult]:
    from harness.reports.tables_downstream import agreement_tables

    return agreement_tables(results, out)


# ------------------------------------------------------------------------------------------ all


BUILDERS: list[tuple[str, Callable[[Path, Path], list[TableResult]], tuple[str, ...]]] = [
    ("Tables 1 and 2 (completion, ablation)", _eval_tables, ("table1", "table2")),
    ("Table 3 (robustness)", _robustness, ("table3",)),
    ("Tables 4 and 5 (registration)", registration, ("table4", "table5", "against_template")),
    ("Completeness (overlap ratio)", completeness, ("completeness",)),
    ("Shape quality", shape, ("shape",)),
    ("Follow", follow, ("follow",)),
    ("Pose by box refinement", _pose, ("pose",)),
    ("Protocol agreement", _agreement, ("agreement",)),
]
SOURCE_COMMANDS = {"table1": "vpcnet eval --update-weights-json", "table2": "vpcnet eval --update-weights-json",
                   "table3": "harness robustness",
                   "table4": "harness registration --seq SEQ --out results/SEQ/registration",
                   "table5": "harness registration --seq SEQ --out results/SEQ/registration",
                   "against_template": "harness registration --seq SEQ --out results/SEQ/registration",
                   "completeness": "harness completeness --seq SEQ --out results/SEQ/completeness",
                   "shape": "harness shape --seq SEQ --out results/SEQ/shape",
                   "follow": "harness follow --seq SEQ --out results/SEQ/follow",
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
                log(f"{t.title}: {', '.join(rel(f, results) for f in t.files)}")
        except FileNotFoundError as e:
            reason = f"no {rel(Path(str(e)), results)} (made by `{SOURCE_COMMANDS[keys[0]]}`)"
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
                src = "<br>".join(f"`{rel(p, results)}`" for p, _ in t.sources)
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
