"""Robustness to missing content (``harness robustness``): the analogue of the paper's Table 3.

The paper completes test cars whose inputs show a share v = 0.25, 0.40, 0.60, 0.80 of the ground-truth
surface (docs/design.md, *visible ratio*) and reports the Chamfer distance of PCN and VPC-Net at each v. Here
the test shapes are the held-out test split of :mod:`vpcnet.data` (procedural vehicles, seeds from
20,000,000), and the partial inputs are cut out of their complete clouds so that v is exact:

1. **Viewing direction.** For each shape a direction ``d`` (unit vector, canonical frame, y up) is
   drawn from its seed: azimuth uniform in [0, 360) deg about the y axis, elevation uniform in
   ``elevation_deg`` (default 0 to 30 deg above the horizon, i.e. from the side and slightly above, as
   a street-level sensor sees a car; never from below). The same ``d`` is used at every v, so the
   partial at a smaller v is a part of the partial at a larger one.
2. **Planar cut.** The ground-truth cloud (G = 16,384 uniform, area-weighted surface samples) is
   ranked by its projection ``p . d`` and the ``k = round(v * G)`` points with the largest projection
   are kept: everything on the viewer's side of a plane normal to ``d``. Because the samples are
   uniform over the surface, the share of points k / G is the share of surface area (up to sampling
   noise, about 0.01 on these shapes; tests measure it on an independent resampling).
3. **Input size.** The kept points are subsampled without replacement to ``n_points`` (default 1,024,
   the order of a real vehicle crop and of the training partials); when k <= n_points all are kept.

Everything is deterministic per shape seed (``numpy.random.SeedSequence([seed, tag])``). A planar
cut hides a connected far side; it is not a self-occlusion render (the test split's depth and LiDAR
partials are what ``vpcnet eval`` measures), but it is the one construction in which v is exactly
what the table says.

Metrics: CD-L1 and CD-L2 (x10^3, :func:`vpcnet.metrics.chamfer`) of each completion against the
complete cloud, canonical frame (car length 1). Outputs under ``out`` (:func:`write_robustness`):
``per_shape.csv`` (one row per model, shape and v), ``table.csv`` / ``table.md`` (rows: models, columns:
visible ratios, one block per metric), ``robustness.png`` (CD against v per model), ``provenance.json``.
Finished models are kept in ``out/.models/`` (keyed by the weights' sha256 and the settings), so an
interrupted run continues with the next model.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import pandas as pd

from harness.completion.spec import COMPLETION
from harness.reports.robustness_table import METRICS, ratio_label, robustness_table, table_markdown
from harness.runs.run_context import RunContext
from harness.runs.run_folder import guarded, write_csv, write_json, write_text
from kitti_io.errors import DataError, SettingError
from kitti_io.progress import progress as progress_bar

__all__ = ["VISIBLE_RATIOS", "RobustnessConfig", "RobustnessResult", "view_direction", "visible_partial",
           "evaluate_robustness", "robustness_table", "table_markdown", "write_robustness", "run_robustness",
           "plot_robustness", "resolve_models", "ratio_label", "METRICS", "PER_SHAPE_COLUMNS"]

VISIBLE_RATIOS = (0.25, 0.40, 0.60, 0.80)
PER_SHAPE_COLUMNS = ["model", "shape", "seed", "body_type", "visible_ratio", "visible_points", "n_points",
                     "dir_x", "dir_y", "dir_z", "cd_l1", "cd_l2"]
_DIR_TAG = 0x5EE0  # seed tags: direction, and subsampling (with the ratio in per mille)
_SUB_TAG = 0x5AB0


@dataclass(frozen=True)
class RobustnessConfig:
    """Settings of a robustness run.

    Attributes:
        ratios: visible ratios v, each in (0, 1].
        shapes: test shapes used (the first ones of the split).
        n_points: input size after subsampling (None: keep every visible point).
        elevation_deg: range of the viewing direction's elevation above the horizon, degrees.
        batch: partials per network forward pass.
    """

    ratios: tuple[float, ...] = VISIBLE_RATIOS
    shapes: int = 50
    n_points: int | None = 1024
    elevation_deg: tuple[float, float] = (0.0, 30.0)
    batch: int = COMPLETION.batch

    def __post_init__(self) -> None:
        """Raises :class:`kitti_io.errors.SettingError` naming the bad setting as ``harness robustness``
        spells it (``--ratios``, ``--shapes``, ``--points``, ``--elevation``, ``--batch``)."""
        if not self.ratios:
            raise SettingError("{} is empty: give one or more visible ratios", "ratios")
        if any(not 0 < r <= 1 for r in self.ratios):
            shown = ",".join(f"{r:g}" for r in self.ratios)
            raise SettingError(f"{{}} '{shown}': each visible ratio must lie in (0, 1]", "ratios")
        if self.shapes < 1:
            raise SettingError(f"{{}} must be >= 1, got {self.shapes}", "shapes")
        if self.n_points is not None and self.n_points < 1:
            raise SettingError(f"{{}} must be >= 1 (or none: every visible point), got {self.n_points}",
                               "n_points=points")
        if len(self.elevation_deg) != 2:
            raise SettingError(f"{{}} takes two angles, lo and hi, got {len(self.elevation_deg)}",
                               "elevation_deg=elevation")
        lo, hi = self.elevation_deg
        if not -90 <= lo <= hi <= 90:
            raise SettingError(f"{{}} '{lo:g},{hi:g}': need -90 <= lo <= hi <= 90", "elevation_deg=elevation")
        if self.batch < 1:
            raise SettingError(f"{{}} must be >= 1, got {self.batch}", "batch")

    def settings(self) -> dict:
        """What changes the numbers (not ``batch``)."""
        d = asdict(self)
        d.pop("batch")
        d["ratios"] = [float(r) for r in self.ratios]
        d["elevation_deg"] = [float(e) for e in self.elevation_deg]
        return d


@dataclass
class RobustnessResult:
    """``per_shape``: per_shape.csv; ``table``: table.csv; ``out``: the folder; ``models``: infos."""

    per_shape: pd.DataFrame
    table: pd.DataFrame
    out: Path | None
    models: list[dict]




# ----------------------------------------------------------------------------------- the partials


def view_direction(seed: int, elevation_deg: tuple[float, float] = (0.0, 30.0)) -> np.ndarray:
    """The viewing direction of a shape (unit (3,), canonical frame, y up), deterministic in ``seed``."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), _DIR_TAG]))
    az = rng.uniform(0.0, 2 * np.pi)
    el = np.radians(rng.uniform(*elevation_deg))
    return np.array([np.cos(el) * np.cos(az), np.sin(el), np.cos(el) * np.sin(az)])


def visible_partial(gt: np.ndarray, ratio: float, seed: int, n_points: int | None = 1024,
                    elevation_deg: tuple[float, float] = (0.0, 30.0), direction: np.ndarray | None = None
                    ) -> np.ndarray:
    """The partial input that shows the share ``ratio`` of a complete cloud (planar cut, module docstring).

    Args:
        gt: (G, 3) complete cloud, uniform surface samples (canonical frame).
        ratio: visible ratio v in (0, 1].
        seed: the shape's seed (direction and subsampling are drawn from it).
        n_points: subsample the kept points to this many (None: keep all).
        direction: override the viewing direction (unit (3,)); default :func:`view_direction`.

    Returns:
        (min(n_points, round(v * G)), 3) float32, rows of ``gt`` (in their original order).
    """
    g = np.asarray(gt, dtype=np.float64)
    if g.ndim != 2 or g.shape[1] != 3 or len(g) == 0:
        raise ValueError(f"gt must have shape (G >= 1, 3), got {g.shape}")
    if not 0 < ratio <= 1:
        raise ValueError(f"visible ratio must lie in (0, 1], got {ratio}")
    d = view_direction(seed, elevation_deg) if direction is None else np.asarray(direction, dtype=np.float64)
    k = max(1, int(round(ratio * len(g))))
    # Largest projection first; ties (equal projections) broken by index, so the cut is deterministic.
    keep = np.sort(np.argsort(-(g @ d), kind="stable")[:k])
    if n_points is not None and k > n_points:
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), _SUB_TAG, int(round(ratio * 1000))]))
        keep = np.sort(rng.choice(keep, n_points, replace=False))
    return np.asarray(gt, dtype=np.float32)[keep]


# ----------------------------------------------------------------------------------- evaluation


def resolve_models(models) -> list[tuple[object, dict]]:
    """(model, info) pairs from weights paths, model objects, or (model, info) pairs.

    ``info`` has at least 'name', 'sha256' and 'path'; for an in-memory model the sha256 is that of
    its configuration and parameters (:func:`harness.completion.completer.model_fingerprint`). Names that
    repeat get a suffix (``-2``, ...), so every model has its own row.

    Raises:
        DataError: a weights file that is missing or not a vpcnet weights file.
    """
    from harness.completion.completer import model_fingerprint
    from vpcnet.weights import load_model

    out = []
    for m in models:
        if isinstance(m, (str, os.PathLike)):
            model, info = load_model(m)
        elif isinstance(m, tuple):
            model, info = m[0], dict(m[1] or {})
        else:
            model, info = m, {}
        info = dict(info)
        info.setdefault("sha256", model_fingerprint(model))
        info.setdefault("name", "in-memory model")
        info.setdefault("path", None)
        out.append((model.eval(), info))
    seen: dict[str, int] = {}
    for _, info in out:
        n = seen.get(info["name"], 0) + 1
        seen[info["name"]] = n
        if n > 1:
            info["name"] = f"{info['name']}-{n}"
    return out


def evaluate_robustness(model, name: str, gt: np.ndarray, seeds: Sequence[int], config: RobustnessConfig,
                        body_types: Sequence[str] | None = None, progress: bool | None = None) -> pd.DataFrame:
    """CD of one model's completions of the visible-ratio partials of every shape.

    Args:
        model: a VPC-Net / PCN model (eval mode is set).
        gt: (S, G, 3) complete clouds; seeds: (S,) their shape seeds.

    Returns:
        One row per (shape, v): :data:`PER_SHAPE_COLUMNS`, CD x10^3.
    """
    from vpcnet.complete import complete_canonical
    from vpcnet.metrics import chamfer

    items = []
    for s in range(len(gt)):
        d = view_direction(int(seeds[s]), config.elevation_deg)
        for v in config.ratios:
            items.append((s, float(v), d, visible_partial(gt[s], v, int(seeds[s]), config.n_points, direction=d)))
    rows = []
    step = max(config.batch, 1) * 4
    with progress_bar(total=len(items), desc=f"robustness {name}", unit="partial", progress=progress) as bar:
        for lo in range(0, len(items), step):
            chunk = items[lo:lo + step]
            outs = complete_canonical(model, [p for *_, p in chunk], batch=config.batch)
            for (s, v, d, p), out in zip(chunk, outs):
                cd = chamfer(out, np.asarray(gt[s], dtype=np.float64))
                rows.append({"model": name, "shape": s, "seed": int(seeds[s]),
                             "body_type": "" if body_types is None else str(body_types[s]), "visible_ratio": v,
                             "visible_points": int(max(1, round(v * len(gt[s])))), "n_points": len(p),
                             "dir_x": float(d[0]), "dir_y": float(d[1]), "dir_z": float(d[2]),
                             "cd_l1": cd.l1 * 1e3, "cd_l2": cd.l2 * 1e3})
            bar.update(len(chunk))
    return pd.DataFrame(rows, columns=PER_SHAPE_COLUMNS)






def plot_robustness(table: pd.DataFrame, path: str | Path) -> Path:
    """CD-L1 and CD-L2 (x10^3) against the visible ratio, one line per model, the legend outside the axes
    (:func:`harness.reports.figures.robustness_figure`), written atomically to the PNG ``path``."""
    from harness.reports.figures import robustness_figure, save_figure

    return save_figure(robustness_figure(table, METRICS), path)


# ----------------------------------------------------------------------------------- the run


def _run_key(info: dict, config: RobustnessConfig, seeds: Sequence[int], gt: np.ndarray) -> str:
    h = hashlib.sha256(json.dumps({"sha256": info["sha256"], "name": info["name"], **config.settings()},
                                  sort_keys=True).encode())
    h.update(np.asarray(seeds, dtype=np.int64).tobytes())
    h.update(np.ascontiguousarray(gt[:, :64], dtype=np.float32).tobytes())  # the data, cheaply
    return h.hexdigest()[:16]


def write_robustness(out: str | Path, per_shape: pd.DataFrame, infos: list[dict], config: RobustnessConfig,
                     argv: list[str] | None = None, figures: bool = True, source: str = "") -> pd.DataFrame:
    """Write per_shape.csv, table.csv, table.md, robustness.png and provenance.json; return the table."""
    from kitti_io.provenance import provenance, provenance_markdown

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    table = robustness_table(per_shape)
    write_csv(per_shape, out / "per_shape.csv")
    write_csv(table, out / "table.csv")
    prov = provenance({**config.settings(), "partials": "planar cut along a per-shape viewing direction",
                       "test_shapes": source,
                       "weights": {i["name"]: i["sha256"] for i in infos},
                       "weights_paths": {i["name"]: i.get("path") for i in infos}}, argv)
    write_json(out / "provenance.json", prov)
    if figures and len(table):
        plot_robustness(table, out / "robustness.png")
    shapes = int(per_shape["seed"].nunique()) if len(per_shape) else 0
    n_text = "all visible points" if config.n_points is None else f"{config.n_points} points"
    md = ["# Robustness to missing content (the paper's Table 3)", "",
          f"{shapes} test shapes{' (' + source + ')' if source else ''}, canonical frame (car length 1). Each "
          "partial shows the share v of the ground-truth surface exactly: the v-fraction of the 16,384 uniform "
          "ground-truth points with the largest projection onto a per-shape viewing direction (azimuth uniform, "
          f"elevation {config.elevation_deg[0]:g} to {config.elevation_deg[1]:g} deg; a planar cut), subsampled to "
          f"{n_text}. CD-L1 and CD-L2 x10^3 of the completion against the complete cloud.", "",
          table_markdown(table), ""]
    if figures and len(table):
        md += ["![CD against visible ratio](robustness.png)", ""]
    md += ["Weights:", *[f"- {i['name']}: `{i.get('path')}` sha256 {i['sha256']}" for i in infos]]
    write_text(out / "table.md", "\n".join(md) + "\n" + provenance_markdown(prov))
    return table


def _test_shapes(config: RobustnessConfig, gt, seeds, body_types, progress: bool | None):
    """``(gt, seeds, body_types, source)``: the given shapes (the first ``config.shapes``; seeds 0.. when
    None), or the first ``config.shapes`` of the test split with its description as ``source``.

    Raises:
        DataError: no shapes.
    """
    source = ""
    if gt is None:
        from vpcnet.data import SPLIT_BASE, DataConfig, load_split

        split = load_split(DataConfig(), "test", progress=progress)
        n = min(config.shapes, len(split.gt))
        gt, seeds, body_types = split.gt[:n], split.seeds[:n], split.body_types[:n]
        source = f"vpcnet test split, seeds {SPLIT_BASE['test']} + 0..{n - 1}"
    else:
        gt = np.asarray(gt)[:config.shapes]
        seeds = np.arange(len(gt)) if seeds is None else np.asarray(seeds)[:config.shapes]
        body_types = None if body_types is None else list(body_types)[:config.shapes]
    if len(gt) == 0:
        raise DataError(None, "no test shapes")
    return gt, seeds, body_types, source


def _per_shape(resolved: list[tuple[object, dict]], gt: np.ndarray, seeds, body_types, config: RobustnessConfig,
               done_dir: Path | None, progress: bool | None) -> pd.DataFrame:
    """Every model's :func:`evaluate_robustness` rows, one model after the other; a model finished before is
    read back from ``done_dir`` (``out/.models``; None: nothing kept) and a new one is kept there."""
    frames = []
    for model, info in resolved:
        cached = done_dir / f"{_run_key(info, config, seeds, gt)}.csv" if done_dir is not None else None
        if cached is not None and cached.is_file():
            frames.append(pd.read_csv(cached, keep_default_na=False, na_values=[""]))
            continue
        df = evaluate_robustness(model, info["name"], gt, seeds, config, body_types, progress)
        if cached is not None:
            done_dir.mkdir(parents=True, exist_ok=True)
            write_csv(df, cached)
        frames.append(df)
    per = pd.concat(frames, ignore_index=True)
    per["body_type"] = per["body_type"].fillna("").astype(str)
    return per


@guarded("robustness")
def run_robustness(models, ctx: RunContext | str | Path | None = None, config: RobustnessConfig | None = None,
                   gt: np.ndarray | None = None, seeds: Sequence[int] | None = None,
                   body_types: Sequence[str] | None = None) -> RobustnessResult:
    """Table 3 for ``models`` on the test shapes; written to ``ctx.out`` when a context is given (checked and
    locked before any model is read, :func:`harness.runs.run_folder.run_folder`).

    Args:
        models: weights paths, model objects or (model, info) pairs (:func:`resolve_models`).
        ctx: the :class:`harness.runs.run_context.RunContext` (or an output folder: its default context): the
            folder, progress bars, figures and the command line of the provenance; None: nothing is
            written or kept, progress bars when stderr is a terminal.
        config: :class:`RobustnessConfig` (default settings when None).
        gt, seeds, body_types: the test shapes (S, G, 3) and their seeds; default: the first
            ``config.shapes`` shapes of ``vpcnet.data.load_split(DataConfig(), 'test')``.

    Raises:
        DataError: missing or bad weights, no shapes.
    """
    ctx = None if ctx is None else RunContext.of(ctx)
    progress = None if ctx is None else ctx.progress
    config = config or RobustnessConfig()
    resolved = resolve_models(models)
    if not resolved:
        raise DataError(None, "no models to evaluate")
    gt, seeds, body_types, source = _test_shapes(config, gt, seeds, body_types, progress)
    per = _per_shape(resolved, gt, seeds, body_types, config, None if ctx is None else ctx.out / ".models", progress)
    infos = [i for _, i in resolved]
    if ctx is None:
        return RobustnessResult(per, robustness_table(per), None, infos)
    argv = None if ctx.argv is None else list(ctx.argv)
    table = write_robustness(ctx.out, per, infos, config, argv, ctx.figures, source)
    return RobustnessResult(per, table, ctx.out, infos)
