"""Evaluation on the held-out test split (``vpcnet eval``): the analogues of the paper's Tables 1 and 2.

For each model and each evaluated partial: CD-L1 and CD-L2 (x10^3) against the complete cloud
(16,384 points), EMD (x10^2) against the complete cloud subsampled to the output size (exact linear
assignment up to 2,048 points, :func:`vpcnet.metrics.emd`), and Fidelity (mean distance from each
input point to its nearest output point, x10^3), all in the canonical frame (car length 1).
"""
from __future__ import annotations


import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from kitti_io.progress import progress as progress_bar

from .complete import complete_canonical
from .data import SplitData
from .metrics import chamfer, emd

KIND_NAMES = {0: "depth", 1: "lidar"}


def pick_partials(split: SplitData, shapes: int, per_shape: int) -> np.ndarray:
    """Indices of the evaluated partials: the first ``per_shape`` of each kind in turn, per shape."""
    chosen = []
    for s in range(min(shapes, len(split.gt))):
        idx = np.flatnonzero(split.shape_index == s)
        by_kind = [idx[split.kinds[idx] == k] for k in (1, 0)]
        order = [i for pair in zip(*[list(b) + [None] * per_shape for b in by_kind]) for i in pair if i is not None]
        chosen += order[:per_shape]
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
        cd = chamfer(out, gt)
        gt_sub = gt[rng.choice(len(gt), len(out), replace=len(out) > len(gt))]
        part = split.partial(i).astype(np.float64)
        rows.append({"model": name, "partial": int(i), "seed": int(split.seeds[split.shape_index[i]]),
                     "body_type": str(split.body_types[split.shape_index[i]]), "kind": KIND_NAMES[int(split.kinds[i])],
                     "n_points": len(part), "range": float(split.ranges[i]),
                     "cd_l1": cd.l1 * 1e3, "cd_l2": cd.l2 * 1e3, "emd": emd(out, gt_sub) * 1e2,
                     "fidelity": float(cKDTree(out).query(part)[0].mean() * 1e3)})
    return pd.DataFrame(rows)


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
