"""Completeness of the input crops: the overlap ratio ``R_o = S_p / S_c`` (``harness completeness``).

DESIGN.md: S_c is the area of the completed surface, S_p the area of the part of it the input observes.
A completion's points are (close to) uniform on its surface, so each stands for an equal share of S_c,
and ``R_o`` is the share of completion points within a coverage radius ``r`` of some input point
(area-weighted coverage). The default radius is tied to the completion's own point spacing:
``r = radius_factor * s`` with ``s`` the median distance from a completion point to its nearest other
completion point and ``radius_factor = 2`` (for uniform points on a surface, 2 s is about the side of
the patch each point stands for). A fixed radius in metres can be given instead.

Known biases, both of the order of ``r`` over the size of the shape: points just beyond the boundary of
the observed part count as observed (up to a band of width r), and an input sparser than r leaves gaps
counted as unobserved. On a unit sphere seen from one side, sampled densely, the result is 0.5 within
0.03 (tests).
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from kitti_io.crops import DEFAULT_CLASSES
from kitti_io.drive import Drive
from kitti_io.errors import DataError

from .box_sources import BoxSource, config_dict

__all__ = ["OverlapResult", "overlap_ratio", "point_spacing", "CompletenessConfig", "CompletenessResult",
           "run_completeness", "COMPLETENESS_COLUMNS", "quantile_table"]

DEFAULT_RADIUS_FACTOR = 2.0
COMPLETENESS_COLUMNS = ["frame", "track_id", "num_points", "range", "overlap_ratio", "coverage_radius", "note"]


@dataclass(frozen=True)
class OverlapResult:
    """Overlap of one input with its completion.

    Attributes:
        ratio: R_o in [0, 1], the share of completion points within ``radius`` of an input point.
        radius: the coverage radius used (units of the inputs).
        spacing: median nearest-neighbour distance among the completion points.
        covered: number of completion points within the radius.
        total: number of completion points.
    """

    ratio: float
    radius: float
    spacing: float
    covered: int
    total: int


def point_spacing(points: np.ndarray) -> float:
    """Median distance from each point of (N >= 2, 3) ``points`` to its nearest other point."""
    p = np.asarray(points, dtype=np.float64)[:, :3]
    if len(p) < 2:
        raise ValueError("point spacing needs at least 2 points")
    d, _ = cKDTree(p).query(p, k=2)
    return float(np.median(d[:, 1]))


def overlap_ratio(partial: np.ndarray, completion: np.ndarray, radius: float | None = None,
                  radius_factor: float = DEFAULT_RADIUS_FACTOR) -> OverlapResult:
    """R_o = S_p / S_c by area-weighted coverage.

    Args:
        partial: (N, >=3) input points (any frame, the same as ``completion``); N = 0 gives 0.
        completion: (M >= 2, >=3) completed points, uniform over the completed surface.
        radius: coverage radius; None: ``radius_factor * point_spacing(completion)``.
        radius_factor: see ``radius``.

    Returns:
        :class:`OverlapResult`.
    """
    c = np.asarray(completion, dtype=np.float64)[:, :3]
    p = np.asarray(partial, dtype=np.float64)
    p = p.reshape(0, 3) if p.size == 0 else p[:, :3]
    spacing = point_spacing(c)
    r = float(radius) if radius is not None else float(radius_factor) * spacing
    if not r > 0:
        raise ValueError(f"coverage radius must be > 0, got {r}")
    if len(p) == 0:
        return OverlapResult(0.0, r, spacing, 0, len(c))
    d, _ = cKDTree(p).query(c, k=1, distance_upper_bound=r)
    covered = int(np.count_nonzero(np.isfinite(d)))
    return OverlapResult(covered / len(c), r, spacing, covered, len(c))


@dataclass(frozen=True)
class CompletenessConfig:
    """Settings of ``harness completeness``.

    Attributes:
        model, preset, box_source, classes, batch, template_points: as :class:`RegistrationConfig`.
        radius: fixed coverage radius in metres (None: ``radius_factor`` times the completion's spacing).
        radius_factor: see :func:`overlap_ratio`.
    """

    model: str = "vpcnet"
    preset: str = "cpu"
    box_source: BoxSource = field(default_factory=BoxSource)
    classes: tuple[str, ...] = DEFAULT_CLASSES
    radius: float | None = None
    radius_factor: float = DEFAULT_RADIUS_FACTOR
    batch: int = 32
    template_points: int = 1024

    def to_dict(self) -> dict:
        return config_dict(self)


@dataclass
class CompletenessResult:
    """``table``: completeness.csv (:data:`COMPLETENESS_COLUMNS`); ``summary``: completeness.json."""

    table: pd.DataFrame
    summary: dict
    out: Path


QUANTILES = (0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 1.0)


def quantile_table(values: pd.Series) -> dict:
    """count, mean, the quantiles of :data:`QUANTILES` (q00 .. q100) and the share below 0.5."""
    v = values.dropna().to_numpy(dtype=float)
    if len(v) == 0:
        return {"count": 0}
    q = np.quantile(v, QUANTILES)
    return {"count": int(len(v)), "mean": float(v.mean()), **{f"q{int(round(p * 100)):02d}": float(x) for p, x in zip(QUANTILES, q)},
            "share_below_0.5": float(np.mean(v < 0.5))}


def _binned(table: pd.DataFrame, col: str, edges: list[float]) -> pd.DataFrame:
    ok = table[table["overlap_ratio"].notna()]
    labels = [f"{edges[i]:g}-{edges[i + 1]:g}" if np.isfinite(edges[i + 1]) else f">= {edges[i]:g}"
              for i in range(len(edges) - 1)]
    cut = pd.cut(ok[col], edges, right=False, labels=labels)
    g = ok.groupby(cut, observed=False)["overlap_ratio"]
    return pd.DataFrame({col: labels, "crops": g.count().to_numpy(), "median R_o": g.median().to_numpy(),
                         "mean R_o": g.mean().to_numpy()})


def run_completeness(drive: Drive, out: str | Path, config: CompletenessConfig | None = None, model=None,
                     frames: list[int] | None = None, progress: bool | None = None,
                     cache_dir: str | Path | None = None, figures: bool = True, argv: list[str] | None = None,
                     kitti_root: str | Path | None = None) -> CompletenessResult:
    """Overlap ratio of every crop of ``drive`` with its completion.

    Writes ``completeness.csv`` (one row per crop; an empty crop keeps its row with an empty ratio and a
    note), ``completeness.json``, ``completeness.md`` (quantiles, R_o by points and by range, settings,
    provenance), ``completeness_hist.png`` and ``completeness_vs_points_range.png`` into ``out``.
    Completions are cached in ``cache_dir`` (default ``out/completions``), as in registration.

    Args:
        model: a model object, a weights path, or None (shipped weights), as in :func:`run_registration`.
    """
    from kitti_io.provenance import provenance, provenance_markdown

    from .completions import complete_cached, make_completer
    from .inputs import load_crops
    from .report import markdown_table

    config = config or CompletenessConfig()
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise DataError(out, "output path exists and is not a folder")
    cache = Path(cache_dir) if cache_dir is not None else out / "completions"
    completer = make_completer(config.model, model, config.preset, config.batch, config.template_points, cache)
    cs = load_crops(drive, frames, config.classes, 1, progress)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise DataError(out, f"cannot write the output folder ({e.strerror})") from None
    bs = config.box_source
    keys = [k for k in sorted(cs.crops) if len(cs.crops[k].points) >= 1]
    items = [(cs.crops[k].points[:, :3], bs.box_for(cs.crops[k].points, cs.crops[k].box, k[0], k[1])) for k in keys]
    done = complete_cached(completer, items, cache, json.dumps(bs.settings(), sort_keys=True), progress=progress)
    comp = dict(zip(keys, done))
    rows = []
    for key in sorted(cs.crops):
        c = cs.crops[key]
        rng = float(np.hypot(c.box.center[0], c.box.center[1]))
        row = {"frame": c.frame, "track_id": c.track_id, "num_points": len(c.points), "range": rng,
               "overlap_ratio": np.nan, "coverage_radius": np.nan, "note": ""}
        if key in comp:
            res = overlap_ratio(c.points, comp[key], config.radius, config.radius_factor)
            row.update(overlap_ratio=res.ratio, coverage_radius=res.radius)
        else:
            row["note"] = "empty crop: nothing to complete"
        rows.append(row)
    table = pd.DataFrame(rows, columns=COMPLETENESS_COLUMNS)
    tmp = out / "completeness.csv.tmp"
    table.to_csv(tmp, index=False)
    os.replace(tmp, out / "completeness.csv")

    run_config = {"seq": drive.name, "source": str(drive.root), "kitti_root": None if kitti_root is None else str(kitti_root),
                  "frames": [cs.frames[0], cs.frames[-1]] if cs.frames else [], **config.to_dict(),
                  "completer": completer.name, "completer_sha256": completer.fingerprint, "cache_dir": str(cache)}
    prov = provenance(run_config, argv)
    radius_text = (f"a fixed {config.radius:g} m" if config.radius is not None else
                   f"{config.radius_factor:g} x the completion's median nearest-neighbour spacing")
    by_points = _binned(table, "num_points", [1, 10, 30, 100, 300, 1000, np.inf])
    by_range = _binned(table, "range", [0, 10, 20, 30, 50, np.inf])
    summary = {"seq": drive.name, "crops": int(len(table)), "measured": int(table["overlap_ratio"].notna().sum()),
               "empty": int(table["overlap_ratio"].isna().sum()), "overlap_ratio": quantile_table(table["overlap_ratio"]),
               "coverage_radius": radius_text,
               "coverage_radius_m": quantile_table(table["coverage_radius"]),
               "by_points": by_points.to_dict(orient="records"), "by_range": by_range.to_dict(orient="records"),
               "weights": {"name": completer.info.get("name"), "sha256": completer.fingerprint},
               "box_source": bs.settings(), "provenance": prov}
    figs = {}
    if figures and summary["measured"]:
        from .figures import plot_completeness

        h, s = plot_completeness(table, out / "completeness_hist.png", out / "completeness_vs_points_range.png")
        figs = {"histogram": h.name, "vs_points_range": s.name}
    summary["figures"] = figs
    (out / "completeness.json").write_text(json.dumps(summary, indent=1, default=str))
    q = summary["overlap_ratio"]
    qt = pd.DataFrame([{k: q.get(k) for k in ("count", "mean", "q00", "q10", "q25", "q50", "q75", "q90", "q100",
                                               "share_below_0.5")}])
    qt.columns = ["crops", "mean", "min", "q10", "q25", "median", "q75", "q90", "max", "share < 0.5"]
    md = [f"# Completeness (overlap ratio) of the crops of {drive.name}", "",
          "R_o = S_p / S_c: the share of the completed surface that the input observes, measured as the share of "
          f"(uniform) completion points within a coverage radius of an input point; radius: {radius_text} "
          f"(median radius {_num(summary['coverage_radius_m'].get('q50'))} m). Completions: {config.model} "
          f"({completer.info.get('name')}, sha256 `{completer.fingerprint}`) in {bs.describe()}.", "",
          f"{summary['crops']} crops, {summary['measured']} measured, {summary['empty']} empty (no points: no ratio).", "",
          "## Quantiles", "", markdown_table(qt, 3), "", "## By points per crop", "", markdown_table(by_points, 3), "",
          "## By range", "", markdown_table(by_range, 3), ""]
    if figs:
        md += ["## Figures", "", f"![overlap ratio histogram]({figs['histogram']})", "",
               f"![overlap ratio against points and range]({figs['vs_points_range']})", ""]
    md.append(provenance_markdown(prov))
    (out / "completeness.md").write_text("\n".join(md) + "\n")
    return CompletenessResult(table, summary, out)


def _num(v) -> str:
    return "" if v is None else f"{v:.3f}"
