"""Evaluation on the held-out test split (``vpcnet eval``): the analogues of the paper's Tables 1 and 2.

For each model and each evaluated partial: CD-L1 and CD-L2 (x10^3) against the complete cloud
(16,384 points), EMD (x10^2) against the complete cloud subsampled to the output size (exact linear
assignment up to 2,048 points, :func:`vpcnet.metrics.emd`), and Fidelity (mean distance from each
input point to its nearest output point, x10^3), all in the canonical frame (car length 1).

:func:`run_eval` is the whole command: it writes ``per_shape.csv``, ``table.csv``, ``provenance.json``
and ``table.md`` to its folder and, when asked, the test metrics into the JSON beside each weights file
(:func:`record_test_metrics`).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from kitti_io.atomic import atomic_to_csv, atomic_write_json, atomic_write_text
from kitti_io.errors import DataError
from kitti_io.progress import progress as progress_bar
from kitti_io.provenance import provenance, provenance_markdown
from kitti_io.runlock import run_lock

from .complete import complete_canonical
from .data import DataConfig, SplitData, load_split
from .metrics import chamfer, emd
from .schedules import recipe_of
from .weights import load_model, shipped_weights

KIND_NAMES = {0: "depth", 1: "lidar", 2: "drive"}  # 2: a crop of a simulated drive (vpcnet.drive_crops)


def pick_partials(split: SplitData, shapes: int, per_shape: int) -> np.ndarray:
    """Indices of the evaluated partials: the first ``per_shape`` of each kind in turn, per shape."""
    chosen = []
    for s in range(min(shapes, len(split.gt))):
        idx = np.flatnonzero(split.shape_index == s)
        by_kind = [idx[split.kinds[idx] == k] for k in (1, 0)]
        order = [i for pair in zip(*[list(b) + [None] * per_shape for b in by_kind]) for i in pair if i is not None]
        chosen += order[:per_shape]
    return np.array(chosen, dtype=np.int64)


def pick_drive_crops(split: SplitData, per_track: int) -> np.ndarray:
    """Indices of up to ``per_track`` crops of each simulated-drive track (kind 2) of a split, evenly spaced
    along the track's frames (a track's adjacent crops are near copies of each other)."""
    from .drive_crops import KIND_DRIVE

    chosen = []
    for s in np.unique(split.shape_index[split.kinds == KIND_DRIVE]):
        idx = np.flatnonzero((split.shape_index == s) & (split.kinds == KIND_DRIVE))
        take = np.unique(np.round(np.linspace(0, len(idx) - 1, min(per_track, len(idx)))).astype(int))
        chosen += list(idx[take])
    return np.array(chosen, dtype=np.int64)


def evaluate_model(model, name: str, split: SplitData, idx: np.ndarray, progress: bool | None = None) -> pd.DataFrame:
    """Per-partial metrics of one model on the chosen partials of a split."""
    rng = np.random.default_rng(0)
    outs = []
    for lo in progress_bar(range(0, len(idx), 32), desc=f"complete {name}", unit="batch", progress=progress):
        outs += complete_canonical(model, [split.partial(i) for i in idx[lo:lo + 32]], batch=32)
    rows = []
    for i, out in progress_bar(list(zip(idx, outs)), desc=f"metrics {name}", unit="shape", progress=progress):
        gt = split.gt[split.shape_index[i]].astype(np.float64)
        gt_sub = gt[rng.choice(len(gt), len(out), replace=len(out) > len(gt))]
        part = split.partial(i).astype(np.float64)
        rows.append({"model": name, "partial": int(i), "seed": int(split.seeds[split.shape_index[i]]),
                     "body_type": str(split.body_types[split.shape_index[i]]), "kind": KIND_NAMES[int(split.kinds[i])],
                     "n_points": len(part), "range": float(split.ranges[i]),
                     **completion_scores(out, gt, gt_sub, part)})
    return pd.DataFrame(rows)


def completion_scores(out: np.ndarray, gt: np.ndarray, gt_sub: np.ndarray, partial: np.ndarray) -> dict:
    """Table 1's scores of one completion ``out`` (M, 3) against its true shape ``gt`` (G, 3), canonical frame:
    CD-L1 and CD-L2 x10^3 (against all of ``gt``), EMD x10^2 (against ``gt_sub`` (M, 3), points of ``gt``) and
    Fidelity x10^3 (mean distance from each point of ``partial`` (N, 3) to its nearest completion point)."""
    cd = chamfer(out, gt)
    return {"cd_l1": cd.l1 * 1e3, "cd_l2": cd.l2 * 1e3, "emd": emd(out, gt_sub) * 1e2,
            "fidelity": float(cKDTree(out).query(partial)[0].mean() * 1e3)}


def summary_table(per_shape: pd.DataFrame) -> pd.DataFrame:
    """Mean metrics per model, over all partials and per kind of partial."""
    metrics = ["cd_l1", "cd_l2", "emd", "fidelity"]
    allk = per_shape.groupby("model", sort=False)[metrics].mean().assign(kind="all")
    byk = per_shape.groupby(["model", "kind"], sort=False)[metrics].mean().reset_index("kind")
    out = pd.concat([allk, byk]).reset_index().sort_values(["kind", "model"], kind="stable")
    out["partials"] = [int((per_shape["model"] == m).sum()) if k == "all" else
                       int(((per_shape["model"] == m) & (per_shape["kind"] == k)).sum())
                       for m, k in zip(out["model"], out["kind"])]
    return out[["kind", "model", "partials", *metrics]].reset_index(drop=True)


@dataclass
class EvalResult:
    """One ``vpcnet eval`` run: ``per_shape`` (per_shape.csv, a row per model and partial), ``table``
    (table.csv, :func:`summary_table`), ``provenance`` (provenance.json), ``markdown`` (table.md without
    its provenance block) and the folder ``out`` they were written to."""

    per_shape: pd.DataFrame
    table: pd.DataFrame
    provenance: dict
    markdown: str
    out: Path


def run_eval(weights_paths: Sequence[str | Path] | None, out: str | Path, shapes: int, per_shape: int,
             update_weights_json: bool = False, data: DataConfig | None = None) -> EvalResult:
    """Evaluate networks on the test split of ``data`` and write the results to the folder ``out``.

    Args:
        weights_paths: weights files (default None: every shipped network, :func:`shipped_weights`).
        shapes, per_shape: the first ``shapes`` test shapes, ``per_shape`` partials of each
            (:func:`pick_partials`).
        update_weights_json: also write the test metrics into the JSON beside each weights file.
        data: the data whose test split is used (default ``DataConfig()``).

    Raises:
        DataError: a weights file that does not load (before any folder is made), ``out`` cannot be
            created or written, or it is held by another run.
    """
    paths = [str(p) for p in shipped_weights()] if weights_paths is None else weights_paths
    models = [load_model(p) for p in paths]  # bad weights fail before any work
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise DataError(out, f"cannot create the output folder ({e.strerror})") from None
    infos = [info for _, info in models]
    with run_lock(out, "vpcnet eval"):
        test = load_split(data if data is not None else DataConfig(), "test")
        idx = pick_partials(test, shapes, per_shape)
        per = pd.concat([evaluate_model(m, info["name"], test, idx) for m, info in models], ignore_index=True)
        table = summary_table(per)
        prov = provenance({"shapes": shapes, "per_shape": per_shape, "test_split_seeds": "20000000 + i",
                           "weights": {i["name"]: i["sha256"] for i in infos},
                           "training": {i["name"]: training_budget(i) for i in infos}})
        md = eval_markdown(table, infos, len(idx), min(shapes, len(test.gt)))
        try:
            atomic_to_csv(per, out / "per_shape.csv")
            atomic_to_csv(table, out / "table.csv")
            atomic_write_json(out / "provenance.json", prov)
            atomic_write_text(out / "table.md", md + "\n" + provenance_markdown(prov))
            if update_weights_json:
                record_test_metrics(infos, table, prov, out)
        except OSError as e:
            raise DataError(e.filename or out, f"cannot write: {e.strerror or e}") from None
    return EvalResult(per, table, prov, md, out)


def eval_markdown(table: pd.DataFrame, infos: list[dict], partials: int, shapes: int) -> str:
    """table.md before its provenance block: the title, what was measured, ``table`` and the weights."""
    return "\n".join([
        "# Completion on the held-out test split (procedural vehicles)", "",
        f"{partials} partials of {shapes} test shapes, canonical frame (car length 1).",
        "CD-L1 and CD-L2 x10^3 (against 16,384 ground-truth points), EMD x10^2 (exact assignment against the",
        "ground truth subsampled to the output size), Fidelity x10^3 (input to nearest output point).", "",
        table.round(3).to_markdown(index=False), "", "Weights:",
        *[f"- {i['name']}: `{i['path']}` sha256 {i['sha256'][:16]}; trained {budget_text(training_budget(i))}"
          for i in infos]])


def weights_meta(info: dict) -> dict | None:
    """The JSON beside a weights file (``info``: :func:`vpcnet.weights.load_model`'s info dict), or None
    when there is none, it does not parse, or it describes another file (another ``weights_sha256``)."""
    meta_path = Path(info["path"]).with_suffix(".json")
    if not meta_path.is_file():
        return None
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError):
        return None
    return meta if isinstance(meta, dict) and meta.get("weights_sha256") == info["sha256"] else None


def training_budget(info: dict) -> dict | None:
    """What the JSON beside a weights file says of its training (``info``: :func:`vpcnet.weights.load_model`'s
    info dict): ``{"steps", "batch", "recipe", "seconds"}`` (recipe: :func:`vpcnet.schedules.recipe_of`;
    seconds: the run's wall time, None when not recorded), or None without a JSON that describes the file."""
    meta = weights_meta(info)
    cfg = None if meta is None else meta.get("train_config")
    if not isinstance(cfg, dict):
        return None
    seconds = meta.get("training_seconds")
    return {"steps": int(cfg.get("steps", meta.get("steps", 0))), "batch": int(cfg.get("batch", 0)),
            "recipe": recipe_of(cfg), "seconds": None if seconds is None else float(seconds)}


def budget_text(budget: dict | None) -> str:
    """``"4,000 steps x batch 8, recipe budget, 1,277 s"`` for a :func:`training_budget`; "unknown" for None."""
    if not budget:
        return "unknown"
    wall = f", {budget['seconds']:,.0f} s" if budget.get("seconds") is not None else ""
    return f"{budget['steps']:,} steps x batch {budget['batch']}, recipe {budget['recipe']}{wall}"


def record_test_metrics(infos: list[dict], table: pd.DataFrame, prov: dict, out: Path) -> None:
    """Write each model's rows of ``table`` into the JSON beside its weights file (``infos``: the info
    dicts of :func:`vpcnet.weights.load_model`), when there is one and it describes that file."""
    for info in infos:
        meta = weights_meta(info)
        if meta is None:
            continue
        meta_path = Path(info["path"]).with_suffix(".json")
        rows = table[table["model"] == info["name"]]
        meta["test_metrics"] = {r["kind"]: {k: float(r[k]) for k in ("cd_l1", "cd_l2", "emd", "fidelity")} | {
            "partials": int(r["partials"])} for _, r in rows.iterrows()}
        meta["test_metrics_units"] = "CD x10^3, EMD x10^2, Fidelity x10^3, canonical frame (car length 1)"
        meta["test_metrics_command"] = prov["command"]
        meta["test_metrics_table"] = str(out / "table.md")
        atomic_write_json(meta_path, meta)
