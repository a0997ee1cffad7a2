"""Figures of the harness (matplotlib, Agg backend): registration examples, error distributions, completeness."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

__all__ = ["plot_registration_examples", "plot_error_distributions", "plot_completeness"]

_TARGET = "#1f77b4"
_SOURCE = "#d62728"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _to_box_frame(points: np.ndarray, box) -> np.ndarray:
    """(N, 3) velodyne points -> the box's frame (x along the car, y across, z up, origin the box centre)."""
    return (np.asarray(points, dtype=np.float64)[:, :3] - box.center) @ box.rotation


def plot_registration_examples(examples: list[dict], path: str | Path) -> Path:
    """Example pairs after registration, as the paper's registration figure.

    Args:
        examples: dicts with ``title``, ``box_b`` (target box) and, for ``partial`` and ``complete``, a
            tuple ``(source (N, 3) frame_a velodyne, target (M, 3) frame_b velodyne, (R, t) estimate,
            rotation error deg, translation error m)``.
        path: PNG to write.

    Each row is one pair; columns: partial bird's-eye (x-y), partial side (x-z), completed bird's-eye,
    completed side, all in the target box's frame. Target points in blue, the source moved by the
    estimate in red.
    """
    plt = _pyplot()
    n = len(examples)
    fig, axes = plt.subplots(n, 4, figsize=(16, 3.2 * n), squeeze=False)
    for i, ex in enumerate(examples):
        box = ex["box_b"]
        for j, name in enumerate(("partial", "complete")):
            src, tgt, (R, t), er, et = ex[name]
            moved = _to_box_frame(np.asarray(src)[:, :3] @ R.T + t, box)
            tg = _to_box_frame(tgt, box)
            size = 4 if name == "partial" else 1
            for k, (a, b, lab) in enumerate(((0, 1, "bird's-eye (x, y)"), (0, 2, "side (x, z)"))):
                ax = axes[i, 2 * j + k]
                ax.scatter(tg[:, a], tg[:, b], s=size, c=_TARGET, label="target (frame b)", linewidths=0)
                ax.scatter(moved[:, a], moved[:, b], s=size, c=_SOURCE, label="source, registered", linewidths=0)
                ax.set_aspect("equal", adjustable="datalim")
                ax.set_title(f"{name} {lab}\nE_R {er:.2f} deg, E_T {et:.3f} m", fontsize=8)
                ax.tick_params(labelsize=6)
                if k == 0 and j == 0:
                    ax.set_ylabel(ex["title"], fontsize=8)
    axes[0, 0].legend(fontsize=6, loc="upper right", markerscale=3)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_error_distributions(pairs: pd.DataFrame, path: str | Path) -> Path:
    """Histograms (log-spaced bins) and box plots of rotation and translation errors, partial vs completed."""
    plt = _pyplot()
    reg = pairs[pairs["rot_err_partial"].notna()]
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5))
    for col, (m, unit) in enumerate((("rot_err", "deg"), ("trans_err", "m"))):
        p = reg[f"{m}_partial"].to_numpy(dtype=float)
        c = reg[f"{m}_complete"].to_numpy(dtype=float)
        ax = axes[0, col]
        both = np.concatenate([p, c]) if len(p) else np.array([1.0])
        lo = max(float(np.min(both[both > 0])) if np.any(both > 0) else 1e-3, 1e-6)
        hi = max(float(np.max(both)), lo * 10)
        bins = np.geomspace(lo, hi, 30)
        ax.hist(np.clip(p, lo, None), bins=bins, alpha=0.6, label=f"partial (mean {np.mean(p) if len(p) else 0:.3g})")
        ax.hist(np.clip(c, lo, None), bins=bins, alpha=0.6, label=f"completed (mean {np.mean(c) if len(c) else 0:.3g})")
        ax.set_xscale("log")
        ax.set_xlabel(f"{'rotation' if m == 'rot_err' else 'translation'} error ({unit})")
        ax.set_ylabel("pairs")
        ax.legend(fontsize=8)
        ax = axes[1, col]
        if len(p):
            ax.boxplot([np.clip(p, lo, None), np.clip(c, lo, None)])
            ax.set_xticks([1, 2], ["partial", "completed"])
        ax.set_yscale("log")
        ax.set_ylabel(f"error ({unit})")
    fig.suptitle(f"Registration errors over {len(reg)} registered pairs")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_completeness(table: pd.DataFrame, hist_path: str | Path, scatter_path: str | Path) -> tuple[Path, Path]:
    """The overlap-ratio histogram (as the paper's completeness figure) and R_o against points and range."""
    plt = _pyplot()
    r = table["overlap_ratio"].dropna().to_numpy(dtype=float)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.hist(r, bins=np.linspace(0, 1, 21), edgecolor="black", weights=np.full(len(r), 100.0 / max(len(r), 1)))
    ax.set_xlabel("overlap ratio R_o = S_p / S_c")
    ax.set_ylabel("crops (%)")
    ax.set_title(f"Completeness of {len(r)} crops (median {np.median(r) if len(r) else float('nan'):.2f})")
    fig.tight_layout()
    hist_path = Path(hist_path)
    fig.savefig(hist_path, dpi=110)
    plt.close(fig)
    ok = table[table["overlap_ratio"].notna()]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    axes[0].scatter(ok["num_points"], ok["overlap_ratio"], s=8)
    axes[0].set_xscale("log")
    axes[0].set_xlabel("points per crop")
    axes[1].scatter(ok["range"], ok["overlap_ratio"], s=8)
    axes[1].set_xlabel("range (m, box centre, xy)")
    for ax in axes:
        ax.set_ylabel("overlap ratio R_o")
        ax.set_ylim(0, 1)
    fig.tight_layout()
    scatter_path = Path(scatter_path)
    fig.savefig(scatter_path, dpi=110)
    plt.close(fig)
    return hist_path, scatter_path
