"""Vehicle pose by box refinement from the completion (``harness pose``): the run.

For every crop, a box is first estimated from the partial points alone (the run's box source:
``estimated``, or ``detected`` where it exists; :meth:`harness.inputs.crops.CropSet.completion_box`), then refined
with a completion: complete the crop in the current box (:func:`harness.completion.completer.complete_cached`; the
cache key holds the box, so every iteration's box has its own entry), align the completion to the partial
points by a 4-DoF ICP from several yaw starts, keep the start with the lowest label-free criterion (the
capped one-sided fit plus the share of completion points in observed free space), move the box by that
motion (sizes unchanged) and repeat. The per-box numbers (:class:`RefineParams`, :func:`align_completion`,
:func:`free_space_share`, :func:`refine_step`, :func:`refine_box`) live in :mod:`harness.completion.pose_refine`, whose
docstring states the steps exactly; they are re-exported here.

:func:`run_pose` runs this for every crop and model of a sequence and writes, under ``ctx.out``:
``pose.csv`` (one row per crop and row model: the box, every error of :mod:`harness.metrics.box_metrics` against
the labelled box, the iterations and the criterion), ``summary.json`` / ``summary.md``
(:mod:`harness.reports.pose_report`), ``pose.json`` (the settings; a re-run with other settings is refused),
``.rows/<model>.csv`` (finished models; a re-run continues) and ``completions/`` (or the context's cache).

Rows: ``partial`` (the starting box, no refinement), ``template`` (refined with the template car), each
network, and on simulated drives ``truth`` (refined with the vehicle's true shape placed in the box: the
best any completion could do with this procedure). A model that estimates each crop's box itself before it
completes (``NAME+rebox``, ``NAME+canon``: a method with ``boxes(crops)``) is not refined: its own box is its pose
(a completion that already follows its points leaves the refinement nothing to correct).

With ``track_heading`` (``--track-heading N``) every row's boxes are afterwards turned where their track says so
(:mod:`harness.inputs.track_heading`): the crops of a track within N frames vote by point count on which way the
vehicle faces (a turn round, or a quarter turn for swapped axes); the row's note says which were turned.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

from harness.completion.pose_refine import RefineParams, align_completion, free_space_share, refine_box, refine_step
from harness.completion.spec import COMPLETION
from harness.inputs.box_sources import BoxSource
from harness.metrics.box_metrics import box_errors
from harness.protocols.icp import MIN_POINTS
from harness.runs.run_context import RunContext
from harness.runs.run_folder import ROWS_DIR, SEVERAL, claim_run_folder, guarded, rows_stem, write_csv
from kitti_io.boxes import Box
from kitti_io.crops import DEFAULT_CLASSES
from kitti_io.drive import Drive
from kitti_io.errors import SettingError
from kitti_io.progress import progress as progress_bar

__all__ = ["RefineParams", "PoseConfig", "PoseResult", "align_completion", "free_space_share", "refine_step",
           "refine_box", "run_pose", "run_pose_sequences", "pose_columns", "DEFAULT_MODELS", "BASE_ROWS", "MANIFEST"]

MANIFEST = "pose.json"
#: the template and the shipped networks, refined by default.
DEFAULT_MODELS = ("template", "vpcnet", "pcn", "topnet", "3depn")
#: rows that are not completion models: the unrefined start box, and (simulated drives) the true shape.
BASE_ROWS = ("partial", "truth")


@dataclass(frozen=True)
class PoseConfig:
    """Settings of ``harness pose``.

    Attributes:
        models: 'template' and/or networks of :mod:`vpcnet.zoo`; ``partial`` (and ``truth`` on simulated
            drives, when ``truth``) are always added.
        preset: the preset of the shipped weights.
        box_source: the starting boxes (:class:`harness.inputs.box_sources.BoxSource`; ``estimated`` or ``detected``).
        classes: object classes.
        min_points: crops with fewer points are not scored at all (counted in the summary).
        refine: :class:`RefineParams`.
        truth: on simulated drives, add the ``truth`` row (refined with the true shape).
        truth_points: the true shape is thinned (FPS) to this many points.
        batch: crops per network forward pass.
        template_points: points of the template car.
        track_heading: when >= 1, every row's boxes are then turned (by 90, 180 or 270 deg) where the other crops
            of their track within this many frames say so (:mod:`harness.inputs.track_heading`, a tracker's orientation
            correction; no label is read); 0: off.
    """

    models: tuple[str, ...] = DEFAULT_MODELS
    preset: str = COMPLETION.preset
    box_source: BoxSource = field(default_factory=lambda: BoxSource("estimated"))
    classes: tuple[str, ...] = DEFAULT_CLASSES
    min_points: int = MIN_POINTS
    refine: RefineParams = field(default_factory=RefineParams)
    truth: bool = True
    truth_points: int = 1024
    batch: int = COMPLETION.batch
    template_points: int = COMPLETION.template_points
    track_heading: int = 0

    def __post_init__(self) -> None:
        """Raises :class:`kitti_io.errors.SettingError` naming the bad setting (``models`` is ``--model`` on
        the command line; :class:`RefineParams` checks its own)."""
        shown = SettingError.literal(",".join(str(m) for m in self.models))
        if not self.models:
            raise SettingError("{} is empty: name one or more models", "models=model")
        if len(set(self.models)) != len(self.models):
            raise SettingError(f"{{}} '{shown}': give each model once", "models=model")
        if set(self.models) & set(BASE_ROWS):
            raise SettingError(f"{{}} '{shown}': {' and '.join(BASE_ROWS)} are the run's own rows, not models",
                               "models=model")
        for name in ("min_points", "batch"):
            v = getattr(self, name)
            if v < 1:
                raise SettingError(f"{{}} must be >= 1, got {v}", name)
        if self.track_heading < 0:
            raise SettingError(f"{{}} must be >= 0, got {self.track_heading}", "track_heading")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["box_source"] = self.box_source.settings()
        d["classes"] = list(self.classes)
        d["models"] = list(self.models)
        if not self.track_heading:  # off: the manifests of runs made before the setting existed still match
            d.pop("track_heading")
        return json.loads(json.dumps(d))  # tuples -> lists, as the manifest reads back


def pose_columns() -> list[str]:
    """The columns of ``pose.csv``."""
    from harness.metrics.box_metrics import ERROR_COLUMNS

    return ["seq", "frame", "track_id", "model", "num_points", "range",
            "box_x", "box_y", "box_z", "box_l", "box_w", "box_h", "box_yaw",
            *ERROR_COLUMNS, "dz", "iterations", "criterion", "fit", "free_space", "start_deg",
            "shift_xy", "dyaw_deg", "note"]


@dataclass
class PoseResult:
    """``rows``: pose.csv; ``summary``: summary.json; ``out``: the folder."""

    rows: pd.DataFrame
    summary: dict
    out: Path


def _row(cs, key, model: str, box: Box, start: Box, diag: dict) -> dict:
    from harness.metrics.box_metrics import heading_error_deg

    c = cs.crops[key]
    row = {"seq": c.seq, "frame": key[0], "track_id": key[1], "model": model, "num_points": int(len(c.points)),
           "range": float(np.hypot(c.box.x, c.box.y))}
    row.update(dict(zip(["box_x", "box_y", "box_z", "box_l", "box_w", "box_h", "box_yaw"], box.as_array().tolist())))
    row.update(box_errors(box, c.box))
    row.update({"iterations": diag.get("iterations", 0), "criterion": diag.get("criterion", np.nan),
                "fit": diag.get("fit", np.nan), "free_space": diag.get("free_space", np.nan),
                "start_deg": diag.get("start_deg", np.nan),
                "shift_xy": float(np.hypot(box.x - start.x, box.y - start.y)),
                "dyaw_deg": heading_error_deg(box.yaw, start.yaw, 360.0), "note": diag.get("note", "")})
    return row


def _refine_all(cs, keys, starts: dict, complete_many: Callable, params: RefineParams, name: str = "",
                progress: bool | None = None) -> dict:
    """:func:`refine_box` for every crop of ``keys`` at once, round by round, so that each round's
    completions are made in one batched, cached call: ``complete_many(keys, [(points, box)]) -> [(M, 3)]``.
    Returns {key: (box, diagnostics)}. ``progress``: :func:`kitti_io.progress.progress` of the refinement
    (``name``: the model it names; one line every 30 s when not on a terminal)."""
    pts = {k: np.asarray(cs.crops[k].points, dtype=np.float64)[:, :3] for k in keys}
    out = {}
    todo = []
    for k in keys:
        if len(pts[k]) < params.min_align_points:
            out[k] = refine_box(pts[k], starts[k], None, params)  # no completion is needed
        else:
            todo.append(k)
    boxes = {k: starts[k] for k in todo}
    diags = {k: {"iterations": 0, "note": ""} for k in todo}
    bar = progress_bar(total=params.iterations * len(todo), desc=f"refine boxes ({name})" if name else "refine boxes",
                       unit="crop", progress=progress if todo else False)
    for _ in range(params.iterations):
        comps = complete_many(todo, [(cs.crops[k].points[:, :3], boxes[k]) for k in todo])
        for k, comp in zip(todo, comps):
            boxes[k], res = refine_step(pts[k], comp, boxes[k], params)
            diags[k] = {"iterations": diags[k]["iterations"] + 1, "criterion": res["criterion"], "fit": res["fit"],
                        "free_space": res["free_space"], "start_deg": res["start_deg"], "note": ""}
            bar.update()
    bar.close()
    out.update({k: (boxes[k], diags[k]) for k in todo})
    return out


def _truth_shapes(drive: Drive, track_ids, n_points: int) -> dict[int, np.ndarray]:
    from harness.protocols.shape import truth_shapes as truths

    return truths(drive, track_ids, n_points)


@dataclass
class _PoseInputs:
    """What every row model of a run shares: the crops (a :class:`harness.inputs.crops.CropSet`), the scored
    crops ``keys`` (frame, track_id), the completers by model, the true shapes by track (empty unless every
    scored crop has one) and the settings of the manifest."""

    cs: object
    keys: list
    completers: dict
    truths: dict[int, np.ndarray]
    settings: dict


def _pose_inputs(drive: Drive, ctx: RunContext, config: PoseConfig, frames: list[int] | None) -> _PoseInputs:
    """Make the completers (before any crop is read), load the crops and the true shapes, and gather the
    settings of the run's manifest."""
    from harness.completion.completer import completers_for
    from harness.inputs.crops import load_crops

    completers = completers_for(config, ctx.cache)
    cs = load_crops(drive, frames, config.classes, 1, ctx.progress, box_source=config.box_source)
    keys = sorted(k for k, c in cs.crops.items() if len(c.points) >= config.min_points)
    truths = _truth_shapes(drive, [k[1] for k in keys], config.truth_points) if config.truth else {}
    truths = truths if truths and all(k[1] in truths for k in keys) else {}
    settings = {"seq": drive.name, "source": str(drive.root),
                "frames": [cs.frames[0], cs.frames[-1]] if cs.frames else [], **config.to_dict(),
                "completers": {m: c.fingerprint for m, c in completers.items()}, "has_truth": bool(truths)}
    settings.pop("batch")
    return _PoseInputs(cs, keys, completers, truths, json.loads(json.dumps(settings)))


def _finished_rows(out: Path) -> dict[str, pd.DataFrame]:
    """The row models a previous run into ``out`` finished (``.rows/<model>.csv``; a damaged file is redone)."""
    done = {}
    for path in sorted((out / ROWS_DIR).glob("*.csv")):
        try:
            done[path.stem] = pd.read_csv(path, keep_default_na=True)
        except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError):
            continue  # a damaged file is redone
    return done


def _row_order(config: PoseConfig, truths: dict) -> list[str]:
    """The row models in order: ``partial``, ``template``, the networks, and ``truth`` when there are true shapes."""
    order = ["partial", "template" if "template" in config.models else None,
             *[m for m in config.models if m != "template"], "truth" if truths else None]
    return [m for m in order if m]


def _complete_many(name: str, inp: _PoseInputs, config: PoseConfig, ctx: RunContext) -> Callable:
    """``complete_many(keys, [(points, box)]) -> [(M, 3)]`` of a refined row model (:func:`_refine_all`): the
    true shape placed in each box for ``truth``, else the model's cached completions."""
    if name == "truth":
        from kitti_io.canonical import from_canonical

        def complete_many(ks, items):
            return [from_canonical(inp.truths[k[1]], b) for k, (_, b) in zip(ks, items)]

        return complete_many
    from harness.completion.completer import complete_cached

    comp, tag = inp.completers[name], config.box_source.cache_tag()

    def complete_many(ks, items):
        return complete_cached(comp, items, ctx.cache, tag, chunk=max(config.batch, 1) * 2, progress=ctx.progress)

    return complete_many


def _model_rows(name: str, inp: _PoseInputs, starts: dict, config: PoseConfig, ctx: RunContext) -> pd.DataFrame:
    """The rows of one row model (``partial``: the start boxes; else refined), written to ``.rows/<model>.csv``."""
    own = getattr(getattr(inp.completers.get(name), "method", None), "boxes", None)
    if name == "partial":
        res = {k: (starts[k], {"iterations": 0, "note": ""}) for k in inp.keys}
    elif own is not None:  # +rebox, +canon: the method estimates the box itself, and that is its pose
        boxes = own([(inp.cs.crops[k].points[:, :3], starts[k]) for k in inp.keys])
        res = {k: (b, {"iterations": 0, "note": "the method's own box"}) for k, b in zip(inp.keys, boxes)}
    else:
        res = _refine_all(inp.cs, inp.keys, starts, _complete_many(name, inp, config, ctx), config.refine, name,
                          ctx.progress)
    if config.track_heading:
        from harness.inputs.track_heading import vote_track_headings

        boxes, quarters = vote_track_headings(inp.keys, [res[k][0] for k in inp.keys],
                                              [len(inp.cs.crops[k].points) for k in inp.keys], config.track_heading)
        for k, b, q in zip(inp.keys, boxes, quarters):
            if q:
                diag, said = res[k][1], f"turned by {90 * int(q)} deg by its track"
                res[k] = (b, {**diag, "note": "; ".join(x for x in (diag.get("note", ""), said) if x)})
    rows = [_row(inp.cs, k, name, res[k][0], starts[k], res[k][1]) for k in inp.keys]
    df = pd.DataFrame(rows, columns=pose_columns())
    write_csv(df, ctx.out / ROWS_DIR / f"{rows_stem(name)}.csv")
    return df


def _pose_summary(drive: Drive, ctx: RunContext, config: PoseConfig, inp: _PoseInputs, rows: pd.DataFrame,
                  order: list[str]) -> dict:
    """summary.json of a run (:func:`harness.reports.pose_report.summarize_pose` and the run's facts and provenance)."""
    from harness.reports.pose_report import summarize_pose

    cs, keys, bs = inp.cs, inp.keys, config.box_source
    run_config = {**inp.settings, "kitti_root": None if ctx.kitti_root is None else str(ctx.kitti_root),
                  "cache_dir": str(ctx.cache)}
    summary = summarize_pose(rows, order)
    summary.update({"seq": drive.name, "crops": int(len(cs.crops)), "scored_crops": len(keys),
                    "skipped_small": int(len(cs.crops) - len(keys)), "min_points": config.min_points,
                    "refined_crops": int(sum(1 for k in keys
                                             if len(cs.crops[k].points) >= config.refine.min_align_points)),
                    "box_source": bs.settings(), "box_source_description": bs.describe(),
                    "refine": asdict(config.refine), "refine_description": config.refine.describe(),
                    "weights": {m: {"name": c.info.get("name"), "sha256": c.fingerprint}
                                for m, c in inp.completers.items()},
                    "has_truth": bool(inp.truths), "track_heading": config.track_heading,
                    "provenance": ctx.provenance(run_config)})
    return json.loads(json.dumps(summary, default=float))


@guarded("pose")
def run_pose(drive: Drive, ctx: RunContext | str | Path, config: PoseConfig | None = None,
             frames: list[int] | None = None) -> PoseResult:
    """Refine the box of every crop of ``drive`` with every model of ``config``; write ``ctx.out`` (module doc).

    Args:
        drive: the opened sequence.
        ctx: the :class:`harness.runs.run_context.RunContext` (or an output folder: its default context): the
            folder, the completion cache (``ctx.cache``), progress bars, and the command line and KITTI
            root of the provenance.
        config: :class:`PoseConfig` (default settings when None).
        frames: the frames to use (None: every frame with a scan).

    Raises:
        DataError: bad output folder, weights or input data.
    """
    from harness.reports.pose_report import write_pose_report

    ctx = RunContext.of(ctx)
    config = config or PoseConfig()
    inp = _pose_inputs(drive, ctx, config, frames)
    claim_run_folder(ctx.out, MANIFEST, inp.settings, "pose", make=(ROWS_DIR,))
    done = _finished_rows(ctx.out)
    starts = {k: inp.cs.completion_box(k, config.box_source) for k in inp.keys}
    order = _row_order(config, inp.truths)
    for name in order:
        if rows_stem(name) not in done:
            done[rows_stem(name)] = _model_rows(name, inp, starts, config, ctx)
    rows = pd.concat([done[rows_stem(m)] for m in order], ignore_index=True)
    rows["note"] = rows["note"].astype(object).fillna("").astype(str)
    write_csv(rows, ctx.out / "pose.csv")
    summary = _pose_summary(drive, ctx, config, inp, rows, order)
    write_pose_report(ctx.out, rows, summary)
    return PoseResult(rows, summary, ctx.out)


def _pooled_summary(names: list[str], per_seq: dict, rows: pd.DataFrame, config: PoseConfig,
                    ctx: RunContext) -> tuple[pd.DataFrame, dict]:
    """The rows and summary.json of several sequences together (``truth`` only when every one has it)."""
    from harness.reports.pose_report import summarize_pose

    has_truth = all(s["has_truth"] for s in per_seq.values())
    if not has_truth:
        rows = rows[rows["model"] != "truth"]
    order = [m for m in per_seq[names[0]]["order"] if m != "truth" or has_truth]
    summary = summarize_pose(rows, order)
    first = per_seq[names[0]]
    summary.update({"sequences": names, "seq": ",".join(names), "has_truth": has_truth,
                    **{k: int(sum(s[k] for s in per_seq.values())) for k in ("crops", "scored_crops", "skipped_small",
                                                                             "refined_crops")},
                    **{k: first[k] for k in ("min_points", "box_source", "box_source_description", "refine",
                                             "refine_description", "weights")},
                    "provenance": ctx.provenance({"sequences": names, **config.to_dict()})})
    return rows, summary


@guarded("pose" + SEVERAL)
def run_pose_sequences(names: list[str], ctx: RunContext | str | Path, config: PoseConfig | None = None,
                       frames=None) -> PoseResult:
    """:func:`run_pose` for each sequence into ``ctx.out/<seq>/``, and a pooled ``ctx.out/summary.md`` /
    ``summary.json`` computed from every sequence's rows together (tracks of different sequences kept apart).

    Args:
        names: the sequences (:func:`harness.runs.sequence_list.parse_sequences`).
        ctx: the :class:`harness.runs.run_context.RunContext` (or an output folder: its default context); each
            sequence runs in ``ctx.sub(ctx.out / seq)`` (its cache: ``ctx.cache_dir`` when set, else
            ``<seq>/completions``); ``ctx.kitti_root`` opens the sequences.
        config: :class:`PoseConfig` (default settings when None).
        frames: the ``--frames`` text or a list of frames, the same for every sequence (None: every frame).
    """
    from harness.reports.pose_report import write_pose_report
    from harness.runs.sequence_runs import run_sequences

    ctx = RunContext.of(ctx)
    config = config or PoseConfig()
    runs = run_sequences("pose", names, ctx, frames, lambda s, sub: run_pose(s.drive, sub, config, s.frames))
    rows, per_seq = runs.rows_and_summaries()
    rows, summary = _pooled_summary(names, per_seq, rows, config, ctx)
    write_pose_report(ctx.out, rows, summary)
    return PoseResult(rows, summary, ctx.out)
