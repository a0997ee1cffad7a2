"""Table 3 of the paper from a robustness ``per_shape.csv``: mean CD per model and visible ratio, and its Markdown
(:mod:`harness.protocols.robustness` makes the rows; ``harness tables`` and ``harness robustness`` print them).
"""
from __future__ import annotations

import pandas as pd

__all__ = ["METRICS", "ratio_label", "robustness_table", "table_markdown"]


METRICS = {"cd_l1": "CD-L1 x10^3", "cd_l2": "CD-L2 x10^3"}


def ratio_label(v: float) -> str:
    """Column name of a visible ratio in the tables: '0.25', '0.40', ..."""
    return f"{float(v):.2f}"


def robustness_table(per_shape: pd.DataFrame) -> pd.DataFrame:
    """Mean CD per model and visible ratio: the paper's Table 3.

    Returns:
        Columns ``metric`` ('cd_l1', 'cd_l2'), ``model``, ``shapes`` (distinct shapes of the model) and
        one column per visible ratio (:func:`ratio_label`); rows metric-major, models in the order they
        first appear.
    """
    for c in ("model", "visible_ratio", "seed", *METRICS):
        if c not in per_shape.columns:
            raise ValueError(f"per-shape table lacks the column '{c}'")
    models = list(dict.fromkeys(per_shape["model"]))
    ratios = sorted({round(float(v), 6) for v in per_shape["visible_ratio"]})
    rv = per_shape["visible_ratio"].astype(float).round(6)
    rows = []
    for metric in METRICS:
        for m in models:
            sel = per_shape["model"] == m
            row = {"metric": metric, "model": m, "shapes": int(per_shape.loc[sel, "seed"].nunique())}
            for v in ratios:
                vals = per_shape.loc[sel & (rv == v), metric].astype(float)
                row[ratio_label(v)] = float(vals.mean()) if len(vals) else float("nan")
            rows.append(row)
    return pd.DataFrame(rows, columns=["metric", "model", "shapes", *[ratio_label(v) for v in ratios]])


def table_markdown(table: pd.DataFrame, digits: int = 3) -> str:
    """One Markdown block per metric: rows models, columns visible ratios."""
    from harness.reports.report import markdown_table

    parts = []
    for metric, label in METRICS.items():
        t = table[table["metric"] == metric].drop(columns=["metric"])
        if len(t) == 0:
            continue
        parts += [f"**{label}**, mean over shapes; columns: visible ratio v", "",
                  markdown_table(t.reset_index(drop=True), digits), ""]
    return "\n".join(parts)
