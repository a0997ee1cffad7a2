"""Completeness of the input crops: the overlap ratio ``R_o = S_p / S_c`` (``harness completeness``).

docs/design.md: S_c is the area of the completed surface, S_p the area of the part of it the input observes.
Two estimators (``CompletenessConfig.estimator``):

- ``visible`` (the default, :func:`harness.metrics.overlap.visible_overlap`): the area share of the completed
  surface that is visible from the sensor (the velodyne origin) and lies inside the angular footprint of
  the crop's returns. It measures area, not input points: on the simulated drive sim_00, against the
  ray-cast truth of the known meshes, its median absolute error is at most 0.031 on the shipped VPC-Net's
  completions (0.033 on the true shapes) in every range bin (5-45 m) and points-per-crop bin (10 and up)
  (``bench/overlap_truth.py``, ``results/overlap/overlap_truth.md``).
- ``coverage`` (:func:`overlap_ratio`, the estimator of earlier runs): the share of completion points
  within a coverage radius ``r`` of some input point, ``r = radius_factor * s`` (``s`` the completion's
  median nearest-neighbour spacing, ``radius_factor = 2``) or a fixed radius in metres. It counts input
  points rather than area: an input sparser than ``r`` leaves gaps counted as unobserved, so it grows
  with the number of returns. On a hemisphere of true ratio 0.5 with 1,024 completion points it gives
  0.026 / 0.063 / 0.232 / 0.429 / 0.527 for 10 / 30 / 100 / 300 / 1,000 input points, and 0.04 to 0.09
  too much with dense input (a band of width r beyond the observed part counts as observed). On sim_00's
  VPC-Net completions its median error is +0.21 / +0.29 for crops of 300-1,000 / over 1,000 points and
  -0.12 for 10-30 points (``results/overlap/overlap_truth.md``).

Every run writes both: ``overlap_ratio`` is the chosen estimator, ``coverage_ratio`` the coverage one.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from harness.inputs.box_sources import BoxSource, config_dict
from harness.metrics.overlap import VisibleParams, visible_overlap
from harness.runs.run_context import RunContext
from harness.runs.run_folder import claim_run_folder, guarded, write_csv, write_json, write_text
from kitti_io.crops import DEFAULT_CLASSES
from kitti_io.drive import Drive
from kitti_io.errors import SettingError

_VP = VisibleParams()

from harness.completion.spec import COMPLETION
from harness.metrics.stats import quantile_table

__all__ = ["OverlapResult", "overlap_ratio", "point_spacing", "CompletenessConfig", "CompletenessResult",
           "run_completeness", "COMPLETENESS_COLUMNS", "quantile_table", "ESTIMATORS", "estimator_text",
           "completeness_settings", "MANIFEST"]

#: the settings of a run (:func:`completeness_settings`); a re-run with other settings is refused.
MANIFEST = "completeness_run.json"

DEFAULT_RADIUS_FACTOR = 2.0
#: ``visible``: :func:`harness.metrics.overlap.visible_overlap` (default); ``coverage``: :func:`overlap_ratio`.
ESTIMATORS = ("visible", "coverage")
COMPLETENESS_COLUMNS = ["frame", "track_id", "num_points", "range", "overlap_ratio", "coverage_radius", "note",
                        "coverage_ratio", "visible_share", "footprint_share"]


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
    """R_o by coverage (the ``coverage`` estimator): the share of completion points within ``radius`` of an
    input point.

    It depends on the number of input points (module docstring: 0.026 to 0.527 on a hemisphere of true
    ratio 0.5 as the input grows from 10 to 1,000 points; on sim_00 from -0.12 at 10-30 points to +0.29
    over 1,000 points) and reads 0.04 to 0.09 high with dense input on the hemisphere;
    :func:`harness.metrics.overlap.visible_overlap` measures area instead.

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
        estimator: ``visible`` (default) or ``coverage`` (:data:`ESTIMATORS`), the one in ``overlap_ratio``.
        depth_factor, normal_k, sd_k, step_factor, closing_factor, dilation_factor, weight_k: the
            ``visible`` estimator's parameters (:class:`harness.metrics.overlap.VisibleParams`, chosen on sim_00).
    """

    model: str = COMPLETION.model
    preset: str = COMPLETION.preset
    box_source: BoxSource = field(default_factory=BoxSource)
    classes: tuple[str, ...] = DEFAULT_CLASSES
    radius: float | None = None
    radius_factor: float = DEFAULT_RADIUS_FACTOR
    batch: int = COMPLETION.batch
    template_points: int = COMPLETION.template_points
    estimator: str = "visible"
    depth_factor: float = _VP.depth_factor
    normal_k: int = _VP.normal_k
    sd_k: int = _VP.sd_k
    step_factor: float = _VP.step_factor
    closing_factor: float = _VP.closing_factor
    dilation_factor: float = _VP.dilation_factor
    weight_k: int = _VP.weight_k

    def __post_init__(self):
        """Raises :class:`kitti_io.errors.SettingError` naming the bad setting (``--estimator``, ``--radius``, ...
        on the command line)."""
        if self.estimator not in ESTIMATORS:
            shown = SettingError.literal(self.estimator)
            raise SettingError(f"unknown {{}} '{shown}'; choose one of {', '.join(ESTIMATORS)}", "estimator")
        if self.radius is not None and not self.radius > 0:
            raise SettingError(f"{{}} must be > 0, got {self.radius}", "radius")
        if not self.radius_factor > 0:
            raise SettingError(f"{{}} must be > 0, got {self.radius_factor}", "radius_factor")
        if self.batch < 1:
            raise SettingError(f"{{}} must be >= 1, got {self.batch}", "batch")
        self.visible_params()  # checks the visible estimator's values (the same field names)

    def visible_params(self) -> VisibleParams:
        return VisibleParams(self.depth_factor, self.normal_k, self.sd_k, self.step_factor, self.closing_factor,
                             self.dilation_factor, self.weight_k)

    def to_dict(self) -> dict:
        return config_dict(self)


@dataclass
class CompletenessResult:
    """``table``: completeness.csv (:data:`COMPLETENESS_COLUMNS`); ``summary``: completeness.json."""

    table: pd.DataFrame
    summary: dict
    out: Path






def _binned(table: pd.DataFrame, col: str, edges: list[float]) -> pd.DataFrame:
    ok = table[table["overlap_ratio"].notna()]
    labels = [f"{edges[i]:g}-{edges[i + 1]:g}" if np.isfinite(edges[i + 1]) else f">= {edges[i]:g}"
              for i in range(len(edges) - 1)]
    cut = pd.cut(ok[col], edges, right=False, labels=labels)
    g = ok.groupby(cut, observed=False)["overlap_ratio"]
    return pd.DataFrame({col: labels, "crops": g.count().to_numpy(), "median R_o": g.median().to_numpy(),
                         "mean R_o": g.mean().to_numpy()})


def completeness_settings(drive: Drive, frames: list[int], config: CompletenessConfig, completer) -> dict:
    """The settings that change a completeness run's results (as JSON reads them back): the sequence, its
    source, the first and last frame, ``config`` and the completer's name and fingerprint."""
    return json.loads(json.dumps({"seq": drive.name, "source": str(drive.root),
                                  "frames": [frames[0], frames[-1]] if frames else [], **config.to_dict(),
                                  "completer": completer.name, "completer_sha256": completer.fingerprint}))


#: the Markdown summary of a run, ``summary.md`` as every other command's (runs before issue 33 wrote
#: ``completeness.md``; nothing reads either back: the tables read ``completeness.csv`` / ``.json``).
SUMMARY_MD = "summary.md"
#: the bins of summary.md's "By points per crop" and "By range" tables.
POINT_BINS = [1, 10, 30, 100, 300, 1000, np.inf]
RANGE_BINS = [0, 10, 20, 30, 50, np.inf]


@guarded("completeness")
def run_completeness(drive: Drive, ctx: RunContext | str | Path, config: CompletenessConfig | None = None,
                     model=None, frames: list[int] | None = None) -> CompletenessResult:
    """Overlap ratio of every crop of ``drive`` with its completion.

    Writes ``completeness.csv`` (one row per crop; an empty crop keeps its row with an empty ratio and a
    note), ``completeness.json``, ``summary.md`` (quantiles, R_o by points and by range, settings,
    provenance), ``completeness_hist.png`` and ``completeness_vs_points_range.png`` into ``ctx.out``, and
    the settings as :data:`MANIFEST` first. Completions are cached in ``ctx.cache`` (default
    ``out/completions``), as in registration, so an interrupted run continues with the crops not yet
    completed; a re-run with other settings is refused.

    Args:
        drive: the sequence (crops in the velodyne frame of each scan).
        ctx: the :class:`harness.runs.run_context.RunContext` (output folder, completion cache, progress,
            figures, command line and KITTI root of the provenance), or an output folder path (the default
            context there).
        config: the settings (None: ``CompletenessConfig()``).
        model: a model object, a weights path, or None (shipped weights), as in :func:`run_registration`.
        frames: the frames to measure (None: every frame with a scan).
    """
    from harness.completion.completer import completer_for
    from harness.inputs.crops import load_crops
    from harness.reports.summary_verdicts import completeness_verdict

    ctx = RunContext.of(ctx)
    config = config or CompletenessConfig()
    completer = completer_for(config, model, ctx.cache)
    cs = load_crops(drive, frames, config.classes, 1, ctx.progress, box_source=config.box_source)
    claim_run_folder(ctx.out, MANIFEST, completeness_settings(drive, cs.frames, config, completer), "completeness")
    completions = _complete(cs, config, completer, ctx)
    table = _overlap_table(cs, completions, config)
    write_csv(table, ctx.out / "completeness.csv")
    prov = ctx.provenance(_run_config(drive, cs.frames, config, completer, ctx))
    summary = _summary(drive, table, config, completer, prov)
    summary["verdict"] = completeness_verdict(summary["overlap_ratio_intervals"], config.model, summary["box_source"])
    summary["figures"] = _figures(table, summary["measured"], ctx)
    write_json(ctx.out / "completeness.json", summary)
    write_text(ctx.out / SUMMARY_MD, _markdown(drive, table, summary, config, completer))
    return CompletenessResult(table, summary, ctx.out)


def _complete(cs, config: CompletenessConfig, completer, ctx: RunContext) -> dict:
    """{(frame, track_id): (M, 3) completion in the velodyne frame} of every crop with points (cached in
    ``ctx.cache``)."""
    from harness.completion.checks import checked_completer
    from harness.completion.completer import complete_cached

    bs = config.box_source
    keys = [k for k in sorted(cs.crops) if len(cs.crops[k].points) >= 1]
    items = [(cs.crops[k].points[:, :3], cs.completion_box(k, bs)) for k in keys]
    # what the estimator needs of a completion (fewer points, or a refusal of the method: one line, the
    # folder left as it was, harness.completion.checks)
    least, need = (4, "the visible estimator") if config.estimator == "visible" else (2, "the coverage estimator")
    checked = checked_completer(completer, items, keys, least, need)
    done = complete_cached(checked, items, ctx.cache, bs.cache_tag(),
                           progress=ctx.progress)
    checked.check_all(keys, done)
    return dict(zip(keys, done))


def _overlap_table(cs, completions: dict, config: CompletenessConfig) -> pd.DataFrame:
    """completeness.csv (:data:`COMPLETENESS_COLUMNS`): one row per crop, empty crops with a note."""
    rows = []
    vp = config.visible_params()
    for key in sorted(cs.crops):
        c = cs.crops[key]
        rng = float(np.hypot(c.box.center[0], c.box.center[1]))
        row = {"frame": c.frame, "track_id": c.track_id, "num_points": len(c.points), "range": rng,
               "overlap_ratio": np.nan, "coverage_radius": np.nan, "note": "", "coverage_ratio": np.nan,
               "visible_share": np.nan, "footprint_share": np.nan}
        if key in completions:
            res = overlap_ratio(c.points, completions[key], config.radius, config.radius_factor)
            row.update(coverage_ratio=res.ratio, coverage_radius=res.radius, overlap_ratio=res.ratio)
            if config.estimator == "visible":
                v = visible_overlap(c.points, completions[key], params=vp)
                row.update(overlap_ratio=v.ratio, visible_share=v.visible, footprint_share=v.footprint)
        else:
            row["note"] = "empty crop: nothing to complete"
        rows.append(row)
    return pd.DataFrame(rows, columns=COMPLETENESS_COLUMNS)


def _run_config(drive: Drive, frames: list[int], config: CompletenessConfig, completer, ctx: RunContext) -> dict:
    """The configuration the provenance records: the settings, the KITTI root and the cache folder."""
    return {"seq": drive.name, "source": str(drive.root),
            "kitti_root": None if ctx.kitti_root is None else str(ctx.kitti_root),
            "frames": [frames[0], frames[-1]] if frames else [], **config.to_dict(),
            "completer": completer.name, "completer_sha256": completer.fingerprint, "cache_dir": str(ctx.cache)}


def _radius_text(config: CompletenessConfig) -> str:
    return (f"a fixed {config.radius:g} m" if config.radius is not None else
            f"{config.radius_factor:g} x the completion's median nearest-neighbour spacing")


def _summary(drive: Drive, table: pd.DataFrame, config: CompletenessConfig, completer, prov: dict) -> dict:
    """completeness.json, without its ``figures``."""
    bs = config.box_source
    params = (asdict(config.visible_params()) if config.estimator == "visible" else
              {"radius": config.radius, "radius_factor": config.radius_factor})
    return {"seq": drive.name, "crops": int(len(table)), "measured": int(table["overlap_ratio"].notna().sum()),
            "empty": int(table["overlap_ratio"].isna().sum()), "overlap_ratio": quantile_table(table["overlap_ratio"]),
            "estimator": config.estimator, "estimator_description": estimator_text(config),
            "estimator_params": params,
            "overlap_ratio_intervals": _intervals(table),
            "coverage_ratio": quantile_table(table["coverage_ratio"]),
            "coverage_radius": _radius_text(config),
            "coverage_radius_m": quantile_table(table["coverage_radius"]),
            "by_points": _binned(table, "num_points", POINT_BINS).to_dict(orient="records"),
            "by_range": _binned(table, "range", RANGE_BINS).to_dict(orient="records"),
            "weights": {"name": completer.info.get("name"), "sha256": completer.fingerprint},
            "box_source": bs.settings(), "provenance": prov}


def _figures(table: pd.DataFrame, measured: int, ctx: RunContext) -> dict:
    """The histogram and the R_o-against-points-and-range figure in ``ctx.out`` (when ``ctx.figures`` and
    some crop was measured): {"histogram": name, "vs_points_range": name}, else {}."""
    if not (ctx.figures and measured):
        return {}
    from harness.reports.figures import plot_completeness

    h, s = plot_completeness(table, ctx.out / "completeness_hist.png", ctx.out / "completeness_vs_points_range.png")
    return {"histogram": h.name, "vs_points_range": s.name}


def _markdown(drive: Drive, table: pd.DataFrame, summary: dict, config: CompletenessConfig, completer) -> str:
    """summary.md of a run (:data:`SUMMARY_MD`)."""
    from harness.reports.report import markdown_table
    from kitti_io.provenance import provenance_markdown

    q = summary["overlap_ratio"]
    qt = pd.DataFrame([{k: q.get(k) for k in ("count", "mean", "q00", "q10", "q25", "q50", "q75", "q90", "q100",
                                               "share_below_0.5")}])
    qt.columns = ["crops", "mean", "min", "q10", "q25", "median", "q75", "q90", "max", "share < 0.5"]
    cov, figs = summary["coverage_ratio"], summary["figures"]
    md = [f"# Completeness (overlap ratio) of the crops of {drive.name}", "", summary["verdict"]["sentence"], "",
          f"R_o = S_p / S_c: the share of the completed surface that the input observes. Estimator: "
          f"{summary['estimator_description']} "
          f"Completions: {config.model} ({completer.info.get('name')}, sha256 `{completer.fingerprint}`) in "
          f"{config.box_source.describe()}.", "",
          f"{summary['crops']} crops, {summary['measured']} measured, {summary['empty']} empty (no points: no ratio).",
          "",
          _interval_text(summary["overlap_ratio_intervals"]), "",
          "## Quantiles", "", markdown_table(qt, 3), "",
          f"The `coverage` estimator on the same crops (column `coverage_ratio`; radius: {summary['coverage_radius']}, "
          f"median {_num(summary['coverage_radius_m'].get('q50'))} m): median {_num(cov.get('q50'))}, mean "
          f"{_num(cov.get('mean'))}.", "",
          "## By points per crop", "", markdown_table(_binned(table, "num_points", POINT_BINS), 3), "",
          "## By range", "", markdown_table(_binned(table, "range", RANGE_BINS), 3), ""]
    if figs:
        md += ["## Figures", "", f"![overlap ratio histogram]({figs['histogram']})", "",
               f"![overlap ratio against points and range]({figs['vs_points_range']})", ""]
    md.append(provenance_markdown(summary["provenance"]))
    return "\n".join(md) + "\n"

def _num(v) -> str:
    return "" if v is None else f"{v:.3f}"


def estimator_text(config: CompletenessConfig) -> str:
    """One sentence naming the estimator of ``config`` and its parameters (for summaries)."""
    if config.estimator == "coverage":
        radius = (f"a fixed {config.radius:g} m" if config.radius is not None else
                  f"{config.radius_factor:g} x the completion's median nearest-neighbour spacing")
        return (f"`coverage`, the share of completion points within {radius} of an input point (it grows with "
                "the number of input points; see harness.protocols.completeness).")
    v = config.visible_params()
    return ("`visible` (harness.metrics.overlap.visible_overlap): the area share (point weights from the "
            f"{v.weight_k} nearest neighbours) of the completion that is visible from the sensor (front-facing by "
            f"outward PCA normals of {v.normal_k} neighbours, and the ray from the sensor never deeper than "
            f"{v.depth_factor:g} s inside the completed solid; s the completion's point spacing) and inside the "
            "angular footprint of the returns (the HDL-64E beam cells they hit, closed with a disc of radius "
            f"{v.closing_factor:g} g and dilated by {v.dilation_factor:g} g, g the returns' spacing in cells).")


def _intervals(table: pd.DataFrame) -> dict | None:
    """Mean and median R_o with track-resampled bootstrap intervals (:func:`harness.metrics.stats.describe`)."""
    try:
        from harness.metrics.stats import describe
    except ImportError:  # pragma: no cover - harness.metrics.stats is optional
        return None
    ok = table[table["overlap_ratio"].notna()]
    if ok.empty:
        return None
    return describe(ok["overlap_ratio"].to_numpy(dtype=float), ok["track_id"].to_numpy())


def _interval_text(iv: dict | None) -> str:
    """The mean and median R_o with their track intervals; below :data:`harness.metrics.verdict.MIN_TRACKS` tracks
    the estimates only, with "too few tracks for an interval"."""
    from harness.metrics.verdict import enough_tracks, too_few_text

    if not iv:
        return ""

    def one(d):
        from harness.reports.report_baselines import interval_text

        return interval_text(d, empty="n/a")

    m, q = iv["mean"], iv["median"]
    if not enough_tracks(m["groups"]):
        return (f"Mean R_o {m['estimate'] if m['estimate'] is None else format(m['estimate'], '.3f')}, median "
                f"{q['estimate'] if q['estimate'] is None else format(q['estimate'], '.3f')} over {m['groups']} "
                f"tracks: {too_few_text(m['groups'])}.")
    return (f"Mean R_o {one(m)}, median {one(q)} ({int(m['level'] * 100)}% intervals, bootstrap over the "
            f"{m['groups']} tracks: whole tracks resampled, harness.metrics.stats).")
