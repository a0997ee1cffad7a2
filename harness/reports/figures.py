"""Figures of the harness (matplotlib, Agg backend): registration examples, error distributions, completeness,
robustness. Each ``*_figure`` function returns the matplotlib Figure (for tests and callers that add to it);
each ``plot_*`` function draws, writes the PNG atomically and closes the figure."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from kitti_io.atomic import atomic_savefig

__all__ = ["plot_registration_examples", "plot_error_distributions", "plot_completeness", "save_figure",
           "registration_examples_figure", "error_distributions_figure", "robustness_figure", "FLIP_DEG", "pyplot"]

FLIP_DEG = 90.0  # a rotation error above this: ICP turned the car around

_TARGET = "#1f77b4"
_SOURCE = "#d62728"


def pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path, dpi: int = 110) -> Path:
    """Write ``fig`` as a PNG to ``path`` atomically (never a cut-off file) and close it; returns the path."""
    plt = pyplot()
    path = Path(path)
    try:
        atomic_savefig(fig, path, format="png", dpi=dpi)
    finally:
        plt.close(fig)
    return path


def _to_box_frame(points: np.ndarray, box) -> np.ndarray:
    """(N, 3) velodyne points -> the box's frame (x along the car, y across, z up, origin the box centre)."""
    return (np.asarray(points, dtype=np.float64)[:, :3] - box.center) @ box.rotation


def plot_registration_examples(examples: list[dict], path: str | Path) -> Path:
    """Example pairs after registration, as the paper's registration figure (:func:`registration_examples_figure`),
    written to the PNG ``path``."""
    return save_figure(registration_examples_figure(examples), path)


def _panel_title(name: str, view: str, er: float, et: float, fitness) -> tuple[str, str]:
    """(title, colour) of one panel: the errors, and a warning when ICP flipped the car or found no point."""
    words = []
    if fitness is not None and fitness == 0:
        words.append("no ICP correspondence (start pose)")
    line = f"E_R {er:.2f} deg, E_T {et:.3f} m"
    if er > FLIP_DEG:
        words.append(f"flipped (E_R {er:.1f} deg)")
        line = f"E_T {et:.3f} m (of the flip)"
    if words:
        return f"{name} {view}: {', '.join(words)}\n{line}", "#b00000"
    return f"{name} {view}\n{line}", "black"


def registration_examples_figure(examples: list[dict]):
    """The registration-examples figure.

    Args:
        examples: dicts with ``title``, ``box_b`` (target box) and, for ``partial`` and ``complete``, a
            tuple ``(source (N, 3) frame_a velodyne, target (M, 3) frame_b velodyne, (R, t) estimate,
            rotation error deg, translation error m)``; optionally ``fitness``: {partial, complete} -> the ICP
            fitness (0 marks the panel "no ICP correspondence").

    Returns:
        matplotlib Figure: each row one pair; columns partial bird's-eye (x-y), partial side (x-z), completed
        bird's-eye, completed side, all in the target box's frame (x along the car, y across, z up, metres from
        the box centre). Target points in blue, the source moved by the estimate in red; a panel with a rotation
        error above :data:`FLIP_DEG` says "flipped" in its title.
    """
    plt = pyplot()
    n = len(examples)
    fig, axes = plt.subplots(n, 4, figsize=(16, 3.2 * n), squeeze=False)
    for i, ex in enumerate(examples):
        box = ex["box_b"]
        for j, name in enumerate(("partial", "complete")):
            src, tgt, (R, t), er, et = ex[name]
            moved = _to_box_frame(np.asarray(src)[:, :3] @ R.T + t, box)
            tg = _to_box_frame(tgt, box)
            size = 4 if name == "partial" else 1
            for k, (a, b, view, ylab) in enumerate(((0, 1, "bird's-eye", "y, across (m)"),
                                                     (0, 2, "side", "z, up (m)"))):
                ax = axes[i, 2 * j + k]
                ax.scatter(tg[:, a], tg[:, b], s=size, c=_TARGET, label="target (frame b)", linewidths=0)
                ax.scatter(moved[:, a], moved[:, b], s=size, c=_SOURCE, label="source, registered", linewidths=0)
                ax.set_aspect("equal", adjustable="datalim")
                title, colour = _panel_title(name, view, er, et, (ex.get("fitness") or {}).get(name))
                ax.set_title(title, fontsize=8, color=colour)
                ax.set_xlabel("x, along the car (m)", fontsize=7)
                ax.set_ylabel(f"{ex['title']}\n{ylab}" if k == 0 and j == 0 else ylab, fontsize=7)
                ax.tick_params(labelsize=6)
    if n:
        fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="upper right", fontsize=7, markerscale=3, ncol=2)
    fig.suptitle("Source (frame a) moved by the estimate over the target (frame b), in the target box's frame "
                 "(metres from the box centre)", fontsize=9, x=0.02, ha="left")
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.35 / max(3.2 * n, 1)))
    return fig


def plot_error_distributions(pairs: pd.DataFrame, path: str | Path) -> Path:
    """Histograms and box plots of the registration errors (:func:`error_distributions_figure`) as a PNG."""
    return save_figure(error_distributions_figure(pairs), path)


def error_distributions_figure(pairs: pd.DataFrame):
    """Histograms (log-spaced bins) and box plots of rotation (deg) and translation (m) errors, partial vs
    completed, over the registered pairs of a pairs table. A log axis has no zero: exact zeros are drawn at the
    lowest bin, and each legend entry says how many there are."""
    plt = pyplot()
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
        for v, name in ((p, "partial"), (c, "completed")):
            zeros = int(np.sum(v == 0))
            label = f"{name} (mean {np.mean(v) if len(v) else 0:.3g}" + (
                f"; {zeros} exact zeros in the first bin)" if zeros else ")")
            ax.hist(np.clip(v, lo, None), bins=bins, alpha=0.6, label=label)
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
    return fig


def robustness_figure(table: pd.DataFrame, metrics: dict[str, str]):
    """CD against the visible ratio, one line per model and one panel per metric, the legend outside the axes
    (so that it hides no point).

    Args:
        table: :func:`harness.protocols.robustness.robustness_table` (columns metric, model, shapes, then one per
        ratio).
        metrics: metric -> axis label (e.g. ``{"cd_l1": "CD-L1 x10^3"}``).
    """
    plt = pyplot()
    ratio_cols = [c for c in table.columns if c not in ("metric", "model", "shapes")]
    xs = [float(c) for c in ratio_cols]
    fig, axes = plt.subplots(1, len(metrics), figsize=(5 * len(metrics) + 2, 3.8), squeeze=False)
    for ax, (metric, label) in zip(axes[0], metrics.items()):
        for r in table[table["metric"] == metric].to_dict(orient="records"):
            ax.plot(xs, [r[c] for c in ratio_cols], marker="o", label=str(r["model"]))
        ax.set_xlabel("visible ratio v")
        ax.set_ylabel(label)
        ax.set_xticks(xs)
        ax.grid(alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.suptitle("Completion error against the visible share of the surface (planar cut)")
    fig.tight_layout(rect=(0, 0, 0.84, 1))
    if handles:
        fig.legend(handles, labels, loc="center left", bbox_to_anchor=(0.85, 0.5), fontsize=8, title="model")
    return fig


def plot_completeness(table: pd.DataFrame, hist_path: str | Path, scatter_path: str | Path) -> tuple[Path, Path]:
    """The overlap-ratio histogram (as the paper's completeness figure) and R_o against points and range."""
    plt = pyplot()
    r = table["overlap_ratio"].dropna().to_numpy(dtype=float)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.hist(r, bins=np.linspace(0, 1, 21), edgecolor="black", weights=np.full(len(r), 100.0 / max(len(r), 1)))
    ax.set_xlabel("overlap ratio R_o = S_p / S_c")
    ax.set_ylabel("crops (%)")
    ax.set_title(f"Completeness of {len(r)} crops (median {np.median(r) if len(r) else float('nan'):.2f})")
    fig.tight_layout()
    hist_path = save_figure(fig, hist_path)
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
    scatter_path = save_figure(fig, scatter_path)
    return hist_path, scatter_path
