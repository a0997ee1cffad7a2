"""Registration of each vehicle between frames, partial against completed (``harness registration``).

For every pair ``(track, frame_a, frame_b)`` of a drive (:func:`kitti_io.crops.make_pairs`: adjacent
frames by default, or ``pairs='first'``, the published script's pairing of each track's first crop with
every later one), the crop at frame_a (source) is registered onto the crop at frame_b (target) twice
with the ICP protocol of :mod:`harness.protocols.icp` (back-end and method from the configuration): once on the
partial crops (their xyz as scanned) and once on their completions (:mod:`harness.completion.completer`, each
made in the box chosen by :mod:`harness.inputs.box_sources`). Both estimates are compared with the motion of
the labelled boxes (:func:`harness.metrics.rotations.gt_motion`).

Outputs under ``out`` (see :func:`run_registration`):

- ``pairs.csv``: one row per pair (:data:`PAIR_COLUMNS`, the protocol's own columns, the stability rerun's
  :data:`STABILITY_COLUMNS`, the still baseline's, then the transforms :data:`TRANSFORM_COLUMNS` and the
  protocol's extra estimates as ``T_<name>``: 4x4 row-major, 16 numbers, :func:`transform_text`); a pair with
  fewer than ``min_points`` (3) points in a crop keeps its row with empty errors and transforms and a ``note``
  saying why;
- ``summary.json``, ``summary.md``: means and medians per input, improvement in %, counts, the
  per-example table in the form of the paper's Table 5, configuration and provenance;
- ``examples.csv`` (the Table 5 rows), ``registration_examples.png``, ``error_distributions.png``;
- ``registration.json`` (the settings; a re-run with other settings is refused), ``.progress.jsonl``
  (finished pairs, one JSON line each, so an interrupted run continues), ``completions/<key>.npy``;
- ``timings.json``: wall seconds and peak resident memory of the stages load / complete / icp / write
  (:mod:`harness.runs.timing`), also as a small table at the end of ``summary.md``.

Several sequences in one run (one folder each, a pooled summary, one process pool) are
:mod:`harness.protocols.multi`.
"""
from __future__ import annotations

from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from harness.completion.spec import COMPLETION
from harness.inputs.box_sources import BoxSource, config_dict
from harness.inputs.crops import load_crops, require_pairs, require_tracks
from harness.metrics.box_metrics import summarize_box_errors
from harness.metrics.registration_stats import (
    INPUTS,
    LEVEL,
    METRICS,
    MIN_FITNESS,
    N_BOOT,
    ROT_THRESHOLDS_DEG,
    STILL_COLUMNS,
    TRANS_THRESHOLDS_M,
    add_still_baseline,
    pick_examples,
    registration_statistics,
    scan_to_model_statistics,
    still_below_statistics,
    still_statistics,
    summarize,
)
from harness.metrics.rotations import gt_motion
from harness.protocols.icp import BACKENDS, GLOBAL_MAX_TURN_DEG, METHODS, MIN_POINTS, NORMAL_NEIGHBORS, describe_icp
from harness.protocols.pair_task import (
    EXTRA_ESTIMATES,
    S2M_COLUMNS,
    STABILITY_COLUMNS,
    STABILITY_SETTINGS,
    TWO_STAGE_COLUMNS,
    pair_task,
    register_pair,
)
from harness.protocols.pair_transforms import transform_from_list, transform_from_text, transform_text
from harness.reports.report import write_registration_report
from harness.runs.executor import InlineExecutor, as_executor, make_executor
from harness.runs.pair_log import MANIFEST, PROGRESS, PairLog, prepare_registration_folder, registration_finished
from harness.runs.run_context import RunContext
from harness.runs.run_folder import guarded, write_csv
from harness.runs.timing import write_timings
from kitti_io.crops import DEFAULT_CLASSES, PAIR_MODES
from kitti_io.drive import Drive
from kitti_io.errors import DataError, SettingError
from kitti_io.progress import progress as progress_bar

__all__ = ["RegistrationConfig", "RegistrationResult", "PAIR_COLUMNS", "register_pair", "run_registration",
           "summarize", "pick_examples", "make_executor", "transform_from_list", "MANIFEST", "PROGRESS",
           "run_settings", "registration_finished", "read_pairs", "registration_statistics", "MIN_FITNESS",
           "ROT_THRESHOLDS_DEG", "TRANS_THRESHOLDS_M", "N_BOOT", "LEVEL", "INPUTS", "METRICS", "STILL_COLUMNS",
           "PAIRING_LABELS",
           "registration_protocol", "plan_pairs", "PairPlan", "TRANSFORM_COLUMNS", "STABILITY_COLUMNS",
           "transform_text", "transform_from_text", "transform_columns"]

PAIR_COLUMNS = [
    "track_id", "frame_a", "frame_b", "n_points_a", "n_points_b",
    "rot_err_partial", "trans_err_partial", "rot_err_complete", "trans_err_complete",
    "fitness_partial", "inlier_rmse_partial", "fitness_complete", "inlier_rmse_complete",
    "rot_err_paper_form_partial", "rot_err_paper_form_complete", "note",
]
"""The columns every ``pairs.csv`` has (those :func:`read_pairs` requires). A run's table adds, in this order: the
protocol's own (:data:`harness.protocols.pair_task.S2M_COLUMNS`,
:data:`harness.protocols.pair_task.TWO_STAGE_COLUMNS`), the stability
rerun's :data:`STABILITY_COLUMNS` (``rot_err_{partial,complete}_perturbed`` in degrees, ``unstable_*`` 1 / 0),
the still baseline's :data:`STILL_COLUMNS`, then :data:`TRANSFORM_COLUMNS` and the protocol's extra estimates
(:func:`transform_columns`).

The transform columns ``T_gt`` (the labelled motion, :func:`harness.metrics.rotations.gt_motion`), ``T_partial``,
``T_complete`` (the two inputs' estimates; scan-to-model adds ``T_partial_4dof``, ``T_s2m_ab``, ``T_s2m_ba``,
two-stage ``T_coarse``) each hold one 4x4 homogeneous matrix ``[[R, t], [0, 0, 0, 1]]`` written row-major as 16
numbers joined by single spaces, each ``repr(float)`` (exact: it reads back to the same float64). Every one maps
a point ``p`` of the source crop, in the velodyne coordinates of frame_a as the crops are stored (the crop at
frame_a, not moved or centred), onto ``T @ [p, 1]`` in the velodyne coordinates of frame_b, the target crop's
frame; ``rot_err_x = rotation_error_deg(T_x[:3, :3], T_gt[:3, :3])`` and
``trans_err_x = translation_error(T_x[:3, 3], T_gt[:3, 3])`` (:mod:`harness.metrics.rotations`) recompute the errors.
Read one back with :func:`transform_from_text`. A pair not registered keeps these cells empty.
"""
TRANSFORM_COLUMNS = ["T_gt", "T_partial", "T_complete"]

# How the summaries name each pairing mode (kitti_io.crops.make_pairs).
PAIRING_LABELS = {
    "adjacent": "adjacent frames (the paper's protocol): the crop at frame_a onto the crop at frame_a + interval",
    "first": ("the published script's pairing: every crop paired with the track's first crop, not the paper's "
              "adjacent-frame protocol (as in the script, the first crop, frame_a, is the source and each later "
              "crop, frame_b, the target)"),
}
PROTOCOLS = ("completed", "scan-to-model", "two-stage")
PROTOCOL_LABELS = {
    "completed": "completed-to-completed (the paper's protocol): the completion at frame_a onto the completion at "
                 "frame_b, the same ICP as the partial crops",
    "scan-to-model": "scan-to-model: each frame's raw partial crop onto the other frame's completion (a dense model of "
                     "the car; the partial side carries no box), yaw-only ICP (x, y, z, yaw) started from the "
                     "centroid of the model's sensor-facing part (hidden point removal), point-to-plane through gates "
                     "0.5/0.2/0.1/0.05 m, translation only below 100 points, the direction with the higher fitness "
                     "kept (harness/protocols/scan_to_model.py, parameters chosen on sim_00); the partial crops are "
                     "registered with the same solver too (`*_partial_4dof`), the like-for-like baseline",
    "two-stage": "two-stage: the completions give the coarse alignment (completion at frame_a onto completion at "
                 "frame_b, yaw-only ICP from start yaws of up to +-15 deg, gates 0.5/0.2/0.1 m down to the max "
                 "correspondence distance, the lowest truncated cost kept), the partial crops the fine one (partial "
                 "a onto partial b, yaw-only ICP from the coarse estimate, gates 0.1 m and the max correspondence "
                 "distance); the complete rows are the fine estimate, `*_coarse` the coarse one",
}


@dataclass(frozen=True)
class RegistrationConfig:
    """Settings of one registration run (those that change results; ``workers`` does not).

    Attributes:
        model: a completion model of :data:`harness.completion.completer.COMPLETION_MODELS`: a network of
            :mod:`vpcnet.zoo` ('vpcnet', 'pcn', 'topnet', '3depn' with shipped cpu weights; 'stn', 'stn_pfe'
            with weights given), 'template' (a fixed car placed in the box, no network) or 'template_fit' (the same
            car fitted to the crop's points inside the box).
        preset: preset the network weights must have ('cpu' or 'paper').
        box_source: the boxes completions are made in (:class:`harness.inputs.box_sources.BoxSource`).
        classes: object classes to crop.
        interval: frame gap of a pair (must be 1 with ``pairs='first'``).
        icp_max_dist: ICP maximum correspondence distance, metres.
        icp_max_iter: ICP maximum iterations.
        icp: ICP back-end, 'open3d' (the published protocol), 'small_gicp' or 'yaw' (the yaw-only solver of
            the scan-to-model protocol) (:data:`harness.protocols.icp.BACKENDS`).
        icp_method: 'point_to_point' (the published protocol) or 'point_to_plane'.
        icp_max_turn: the global back-end (and the two-stage protocol's coarse stage) drops estimates that
            turn by more than this many degrees (:data:`harness.protocols.icp.GLOBAL_MAX_TURN_DEG`).
        pairs: 'adjacent' (the paper's protocol) or 'first' (the published script's pairing,
            :func:`kitti_io.crops.make_pairs`).
        protocol: 'completed' (completion onto completion, the paper's) or 'scan-to-model' (partial onto
            the other frame's completion, :mod:`harness.protocols.scan_to_model`; ICP settings apply to the partial
            crops only).
        min_points: a crop with fewer points cannot be registered (at least 3).
        n_examples: rows of the Table-5 style example table.
        n_figure_examples: example pairs drawn in ``registration_examples.png``.
        template_points: points of the template car (``model='template'``).
        batch: crops per network forward pass.
        stability: register every pair a second time per input with the frame_a clouds moved by a seeded
            micrometre (:func:`harness.protocols.pair_task.perturbation`) and record ``rot_err_*_perturbed`` and
            ``unstable_*`` (:data:`STABILITY_COLUMNS`); ``False`` (``--no-stability``) leaves those cells empty.
            About 15% more CPU time on a default run, 65% with ``scan-to-model`` (tracking_0000, template).
        still_below: a pair whose sparser crop has fewer points than this is given the still estimate
            (identity rotation, the shift of the partial crops' centroids) for every input alike, no ICP
            (``--still-below``; :func:`harness.protocols.pair_task.still_row`); 0 (the default): off.
    """

    model: str = COMPLETION.model
    preset: str = COMPLETION.preset
    box_source: BoxSource = field(default_factory=BoxSource)
    classes: tuple[str, ...] = DEFAULT_CLASSES
    interval: int = 1
    icp_max_dist: float = 0.05
    icp_max_iter: int = 100
    min_points: int = MIN_POINTS
    n_examples: int = 10
    n_figure_examples: int = 4
    template_points: int = COMPLETION.template_points
    batch: int = COMPLETION.batch
    icp: str = "open3d"
    icp_method: str = "point_to_point"
    pairs: str = "adjacent"
    protocol: str = "completed"
    icp_max_turn: float = GLOBAL_MAX_TURN_DEG
    stability: bool = True
    still_below: int = 0

    def __post_init__(self) -> None:
        choices = {"protocol": PROTOCOLS, "icp": BACKENDS, "icp_method": METHODS, "pairs": PAIR_MODES}
        for name, allowed in choices.items():
            value = getattr(self, name)
            if value not in allowed:
                shown = allowed if name != "icp_method" else [m.replace("_", "-") for m in allowed]
                raise SettingError(f"unknown {{}} '{SettingError.literal(value)}'; choose one of {', '.join(shown)}",
                                   name)
        if self.interval < 1:
            raise SettingError(f"{{}} must be >= 1, got {self.interval}", "interval")
        if self.pairs == "first" and self.interval != 1:
            raise SettingError(f"{{}} first takes no {{}} (got {self.interval}): every later crop pairs with the "
                               "track's first one", "pairs", "interval")
        if self.min_points < MIN_POINTS:
            raise SettingError(f"{{}} must be >= {MIN_POINTS}, got {self.min_points}", "min_points")
        if not self.icp_max_dist > 0 or self.icp_max_iter < 1:
            raise SettingError("{} must be > 0 and {} >= 1", "icp_max_dist", "icp_max_iter")
        if self.batch < 1:
            raise SettingError(f"{{}} must be >= 1, got {self.batch}", "batch")
        if self.n_examples < 0:
            raise SettingError(f"{{}} must be >= 0, got {self.n_examples}", "n_examples=examples")
        if self.still_below < 0:
            raise SettingError(f"{{}} must be >= 0 (0: off), got {self.still_below}", "still_below")
        if not 0 < self.icp_max_turn <= 180:
            raise SettingError(f"{{}} must be in (0, 180] degrees, got {self.icp_max_turn}", "icp_max_turn")

    def to_dict(self) -> dict:
        return config_dict(self)

    def uses_max_turn(self) -> bool:
        """Whether ``icp_max_turn`` applies: the global back-end, or the two-stage protocol's coarse stage."""
        return self.icp == "global" or self.protocol == "two-stage"


@dataclass
class RegistrationResult:
    """What :func:`run_registration` made.

    Attributes:
        pairs: the table of ``pairs.csv`` (:data:`PAIR_COLUMNS`), sorted by track_id, frame_a, frame_b.
        summary: the content of ``summary.json``.
        examples: the Table-5 style rows (``examples.csv``).
        out: the output folder.
        timings: the stage timings of this call (``timings.json``, :meth:`harness.runs.timing.StageTimer.result`).
    """

    pairs: pd.DataFrame
    summary: dict
    examples: pd.DataFrame
    out: Path
    timings: dict = field(default_factory=dict)


# ------------------------------------------------------------------------------------------ one pair


def transform_columns(protocol: str) -> list[str]:
    """The transform columns of a ``pairs.csv`` of ``protocol``: :data:`TRANSFORM_COLUMNS`, then ``T_<name>`` of
    the protocol's extra estimates (:data:`harness.protocols.pair_task.EXTRA_ESTIMATES`)."""
    return TRANSFORM_COLUMNS + [f"T_{name}" for name in EXTRA_ESTIMATES[protocol]]


# -------------------------------------------------------------------------------------- the run


@dataclass(frozen=True)
class PairPlan:
    """Which pairs of a crop set a run registers (:func:`plan_pairs`).

    Attributes:
        keys: every pair ``(track_id, frame_a, frame_b)``, in the crop set's order.
        todo: the pairs with enough points in both crops.
        skipped: the other pairs -> their ``pairs.csv`` row (point counts and a note saying why).
        need: the crops ``(frame, track_id)`` the ``todo`` pairs need completed, sorted.
    """

    keys: list[tuple[int, int, int]]
    todo: list[tuple[int, int, int]]
    skipped: dict[tuple[int, int, int], dict]
    need: list[tuple[int, int]]


def plan_pairs(cs, min_points: int) -> PairPlan:
    """The pairs of ``cs`` (a :class:`harness.inputs.crops.CropSet`) that can be registered: both crops with at
    least ``min_points`` points."""
    keys = [(int(r.track_id), int(r.frame_a), int(r.frame_b)) for r in cs.pairs.itertuples()]
    skipped: dict[tuple, dict] = {}
    todo: list[tuple] = []
    for key in keys:
        tid, fa, fb = key
        na, nb = len(cs.crops[(fa, tid)].points), len(cs.crops[(fb, tid)].points)
        if min(na, nb) < min_points:
            which = " and ".join(f"frame {f} has {n}" for f, n in ((fa, na), (fb, nb)) if n < min_points)
            skipped[key] = {"track_id": tid, "frame_a": fa, "frame_b": fb, "n_points_a": na, "n_points_b": nb,
                            "note": f"not registered: fewer than {min_points} points in a crop ({which})"}
        else:
            todo.append(key)
    need = sorted({(fa, tid) for tid, fa, _ in todo} | {(fb, tid) for tid, _, fb in todo})
    return PairPlan(keys, todo, skipped, need)


@guarded("registration")
def run_registration(drive: Drive, ctx: RunContext | str | Path, config: RegistrationConfig | None = None,
                     model=None, frames: list[int] | None = None, crops=None) -> RegistrationResult:
    """Register every pair of ``drive`` (``config.pairs``) on partial and on completed crops.

    Args:
        drive: the sequence (:func:`kitti_io.sequences.open_sequence`).
        ctx: the output folder (created; an earlier run there with the same settings is continued), its
            completion cache, progress, figures, provenance, ICP workers or executor and stage timer
            (:class:`harness.runs.run_context.RunContext`; a path: the default context of that folder). ICP runs
            in ``ctx.executor`` (left open), else in a local pool of ``ctx.workers`` (1: this process);
            completion stays batched in this process. The timer's result is written to ``timings.json``
            and returned as ``RegistrationResult.timings``.
        config: settings (default :class:`RegistrationConfig`).
        model: for a network: a model object (used as given, its parameters hashed for the cache), a
            weights path, or None (the shipped weights of ``config.model`` / ``config.preset``).
        frames: frames to read (default: every frame with a scan).
        crops: a :class:`harness.inputs.crops.CropSet` already read with the same frames, classes, interval and
            pairing (instead of reading the drive again); ``frames`` is then ignored.

    Returns:
        :class:`RegistrationResult`.

    Raises:
        DataError: bad output folder, weights, or input data.
    """
    require_tracks(drive)  # the object benchmark's single frames have no pairs: refused before any work
    ctx = RunContext.of(ctx)
    config = config or RegistrationConfig()
    timer = ctx.timer
    with timer.stage("complete"):  # reading the weights first: bad weights fail before any frame is read
        from harness.completion.completer import completer_for  # deferred: the network code, torch

        completer = completer_for(config, model, ctx.cache)
    with timer.stage("load"):
        cs = crops if crops is not None else load_crops(drive, frames, config.classes, config.interval, ctx.progress,
                                                        box_source=config.box_source, pairs=config.pairs)
    require_pairs(cs, config.interval, drive)
    if config.box_source.cuts_crops != (cs.box_source is not None):
        raise ValueError("crops were cut for another box source: the detected source needs its own crops")
    settings = run_settings(drive, cs.frames, config, completer)
    done = prepare_registration_folder(ctx.out, settings, PAIR_COLUMNS)
    plan = plan_pairs(cs, config.min_points)
    with timer.stage("complete"):
        completions = _complete(cs, plan.need, config, completer, ctx.cache, ctx.progress)
    pending = [k for k in plan.todo if k not in done]
    with timer.stage("icp"):
        timer.note_workers_peak(_run_pairs(cs, pending, completions, config, ctx, done))
    with timer.stage("write"):
        pairs = _pair_table(plan, done, cs, config)
        write_csv(pairs, ctx.out / "pairs.csv")
        summary = _summary(drive, pairs, cs, plan, config, completer, settings, ctx)
        examples = pick_examples(pairs, config.n_examples)
        summary["figures"] = _write_figures(pairs, examples, cs, completions, done, config, ctx)
        write_csv(examples, ctx.out / "examples.csv")
        # summary.md shows the stages so far (its own writing excluded); timings.json has the final numbers.
        write_registration_report(ctx.out, summary, examples, timings=timer.result())
    timings = {**timer.result(), "seq": drive.name, "pairs": int(len(pairs)), "pairs_registered_now": len(pending),
               "frames": len(cs.frames), "workers": ctx.workers, "executor": ctx.describe_executor()}
    write_timings(ctx.out, timings)
    return RegistrationResult(pairs, summary, examples, ctx.out, timings)


def _pair_table(plan: PairPlan, done: dict, cs, config: RegistrationConfig) -> pd.DataFrame:
    """The table of ``pairs.csv``: every pair of ``plan`` (a logged or a skipped row), with the
    standing-still baseline, sorted by track_id, frame_a, frame_b."""
    rows = [{**plan.skipped[k]} if k in plan.skipped else done[k] for k in plan.keys]
    extra = {"scan-to-model": S2M_COLUMNS, "two-stage": TWO_STAGE_COLUMNS}.get(config.protocol, [])
    pairs = pd.DataFrame(rows, columns=PAIR_COLUMNS + extra + STABILITY_COLUMNS)
    pairs["note"] = pairs["note"].fillna("")
    for c in STABILITY_COLUMNS[2:]:
        pairs[c] = pairs[c].astype("Int64")  # 1 / 0, empty where not measured
    pairs = add_still_baseline(pairs, cs)
    cells = [_transforms(k, plan, done, cs, config.protocol) for k in plan.keys]
    for i, col in enumerate(transform_columns(config.protocol)):
        pairs[col] = [c[i] for c in cells]
    return pairs.sort_values(["track_id", "frame_a", "frame_b"]).reset_index(drop=True)


def _transforms(key: tuple, plan: PairPlan, done: dict, cs, protocol: str) -> list[str | None]:
    """The transform cells of one pair, as :func:`transform_columns` orders them: None where the pair was not
    registered or its logged row lacks that estimate (a log from before the estimate was kept)."""
    names = transform_columns(protocol)
    if key in plan.skipped:
        return [None] * len(names)
    tid, fa, fb = key
    row = done[key]
    out = [transform_text(*gt_motion(cs.crops[(fa, tid)].box, cs.crops[(fb, tid)].box))]
    for col in names[1:]:
        est = row.get("est_" + col[2:])
        out.append(None if est is None else transform_text(*transform_from_list(est)))
    return out


def _summary(drive: Drive, pairs: pd.DataFrame, cs, plan: PairPlan, config: RegistrationConfig, completer,
             settings: dict, ctx: RunContext) -> dict:
    """The content of ``summary.json`` (without ``figures``): the statistics of ``pairs``, the errors of
    the completion boxes, the protocol, the weights and the provenance."""
    run_config = {**settings, **ctx.record(),
                  "completer_info": {k: v for k, v in completer.info.items() if k != "model_config"},
                  "n_examples": config.n_examples}
    summary = summarize(pairs)
    need = plan.need
    summary["box_errors"] = summarize_box_errors([cs.completion_box(k, config.box_source) for k in need],
                                                 [cs.crops[k].box for k in need], [k[1] for k in need])
    summary["still"] = still_statistics(pairs)
    if config.still_below:
        summary["still_below"] = still_below_statistics(pairs, config.still_below)
    if config.protocol == "scan-to-model":
        from harness.protocols.scan_to_model import ScanToModelParams

        summary["scan_to_model"] = scan_to_model_statistics(pairs, ScanToModelParams().min_points_rotation)
    summary.update({"seq": drive.name, "box_source": config.box_source.settings(),
                    "box_source_description": config.box_source.describe(), "model": config.model,
                    **registration_protocol(config),
                    "weights": {"name": completer.info.get("name"), "path": completer.info.get("path"),
                                "sha256": completer.fingerprint},
                    "provenance": ctx.provenance(run_config)})
    return summary


def _write_figures(pairs: pd.DataFrame, examples: pd.DataFrame, cs, completions, done, config: RegistrationConfig,
                   ctx: RunContext) -> dict[str, str]:
    """The figures of the run (none when ``ctx.figures`` is off): figure name -> file name."""
    if not ctx.figures:
        return {}
    from harness.reports.figures import plot_error_distributions, plot_registration_examples

    paths = {"error_distributions": plot_error_distributions(pairs, ctx.out / "error_distributions.png")}
    fig_ex = _figure_examples(examples, config.n_figure_examples, cs, completions, done)
    if fig_ex:
        paths["registration_examples"] = plot_registration_examples(fig_ex, ctx.out / "registration_examples.png")
    return {k: Path(v).name for k, v in paths.items()}


def registration_protocol(config: RegistrationConfig) -> dict:
    """The ICP and pairing of a run as the summaries state them: ``icp`` (backend, method,
    normal_neighbors (None for point-to-point), description) and ``pairing`` (mode, interval, description)."""
    return {"icp": {"backend": config.icp, "method": config.icp_method,
                    "normal_neighbors": NORMAL_NEIGHBORS if config.icp_method == "point_to_plane" else None,
                    "description": describe_icp(config.icp, config.icp_method)},
            "pairing": {"mode": config.pairs, "interval": config.interval,
                        "description": PAIRING_LABELS[config.pairs]},
            "protocol": {"name": config.protocol, "description": PROTOCOL_LABELS[config.protocol]}}


def run_settings(drive: Drive, frames: list[int], config: RegistrationConfig, completer) -> dict:
    """The settings a registration run stores in ``registration.json``: those that change its results.

    Args:
        drive: the sequence.
        frames: the frames read (only the first and last are stored).
        config: the run's settings (presentation and speed settings are left out).
        completer: the :class:`harness.completion.completer.Completer` (its name and fingerprint are stored).
    """
    settings = {"seq": drive.name, "source": str(drive.root), "frames": [frames[0], frames[-1]] if frames else [],
                "completer": completer.name, "completer_sha256": completer.fingerprint, **config.to_dict()}
    for k in ("n_examples", "n_figure_examples", "batch"):
        settings.pop(k)  # presentation and speed only
    from harness.completion.completer import TEMPLATES

    if config.model not in TEMPLATES:
        settings.pop("template_points")
    if not config.uses_max_turn():
        settings.pop("icp_max_turn")  # runs made before it existed keep their settings
    if not config.still_below:
        settings.pop("still_below")  # likewise: an ungated run's settings are those of a run before the gate
    # The stability rerun's perturbation, threshold and seed (harness.protocols.pair_task), or False when it is off; a
    # manifest from before it existed is read as False (harness.runs.pair_log), so its folder is not continued by a run
    # that measures it.
    settings["stability"] = dict(STABILITY_SETTINGS) if config.stability else False
    return settings


def read_pairs(path: str | Path) -> pd.DataFrame:
    """A ``pairs.csv`` read back: :data:`PAIR_COLUMNS`, then :data:`STABILITY_COLUMNS` when the table has them (runs
    from before the stability rerun do not); empty notes as '', empty errors as NaN."""
    try:
        pairs = pd.read_csv(path)
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as e:
        raise DataError(path, f"cannot read the pairs table ({e})") from None
    missing = [c for c in PAIR_COLUMNS if c not in pairs.columns]
    if missing:
        raise DataError(path, f"not a pairs table: missing columns {', '.join(missing)}")
    pairs["note"] = pairs["note"].astype(object).fillna("").astype(str)
    return pairs[PAIR_COLUMNS + (STABILITY_COLUMNS if all(c in pairs.columns for c in STABILITY_COLUMNS) else [])]


def _complete(cs, need, config: RegistrationConfig, completer, cache: Path,
              progress) -> dict[tuple[int, int], np.ndarray]:
    """The completions of the crops ``need`` (cached in ``cache``), each one ICP can register: a completion
    of fewer than :data:`harness.protocols.icp.MIN_POINTS` points, or any refusal of the completion method, voids the
    run (:mod:`harness.completion.checks`: one line naming the model and the crop; the run folder is left
    as it was before the command), checked before a chunk is cached and again on those read from the cache."""
    from harness.completion.checks import checked_completer

    bs = config.box_source
    items = []
    for key in need:
        c = cs.crops[key]
        items.append((c.points[:, :3], cs.completion_box(key, bs)))
    tag = bs.cache_tag()
    checked = checked_completer(completer, items, need, MIN_POINTS, "registration (ICP)")
    from harness.completion.completer import complete_cached

    done = complete_cached(checked, items, cache, tag, chunk=max(config.batch, 1) * 2, progress=progress)
    checked.check_all(need, done)
    return dict(zip(need, done))


def _run_pairs(cs, pending, completions, config: RegistrationConfig, ctx: RunContext, done: dict) -> float | None:
    """Register ``pending`` pairs (in this process, or in ``ctx.executor`` / a new local pool of
    ``ctx.workers``), logging each as it finishes into ``done`` and the pair log; returns the largest peak
    RSS (MiB) a process reported after a pair (None: no pair ran). The log gets the pairs in the order they
    finish; the caller orders the table."""
    def args_for(key):
        tid, fa, fb = key
        a, b = cs.crops[(fa, tid)], cs.crops[(fb, tid)]
        R_gt, t_gt = gt_motion(a.box, b.box)
        return (key, a.points[:, :3], b.points[:, :3], completions[(fa, tid)], completions[(fb, tid)], R_gt, t_gt,
                config.icp_max_dist, config.icp_max_iter, config.icp, config.icp_method, config.protocol,
                config.icp_max_turn, config.stability, config.still_below)

    peak: float | None = None
    bar = progress_bar(total=len(pending), desc="register pairs", unit="pair", progress=ctx.progress)
    with PairLog(ctx.out) as log:
        if pending:
            owned = None
            if ctx.executor is not None:
                ex = as_executor(ctx.executor)
            elif ctx.workers == 1 or len(pending) <= 1:
                ex = InlineExecutor()
            else:
                ex = owned = make_executor(ctx.workers)
            try:
                with closing(ex.map_unordered(pair_task, (args_for(key) for key in pending))) as results:
                    for n, (key, res, mb) in enumerate(results, 1):
                        tid, fa, fb = key
                        row = {"track_id": tid, "frame_a": fa, "frame_b": fb,
                               "n_points_a": len(cs.crops[(fa, tid)].points),
                               "n_points_b": len(cs.crops[(fb, tid)].points), **res}
                        log.append(row)
                        done[key] = row
                        if ctx.on_pair_done is not None:
                            ctx.on_pair_done(n)
                        peak = mb if peak is None else max(peak, mb)
                        bar.update()
            finally:
                if owned is not None:
                    owned.close()
    bar.close()
    return peak




def _figure_examples(examples: pd.DataFrame, k: int, cs, completions, done) -> list[dict]:
    if len(examples) == 0 or k < 1:
        return []
    idx = np.unique(np.round(np.linspace(0, len(examples) - 1, min(k, len(examples)))).astype(int))
    out = []
    for r in examples.iloc[idx].itertuples():
        tid, fa, fb = int(r.track_id), int(r.frame_a), int(r.frame_b)
        row = done[(tid, fa, fb)]
        out.append({
            "title": f"Example {r.Example}: track {tid}, frames {fa}->{fb}",
            "box_b": cs.crops[(fb, tid)].box,
            "partial": (cs.crops[(fa, tid)].points[:, :3], cs.crops[(fb, tid)].points[:, :3],
                        transform_from_list(row["est_partial"]), row["rot_err_partial"], row["trans_err_partial"]),
            "complete": (completions[(fa, tid)], completions[(fb, tid)], transform_from_list(row["est_complete"]),
                         row["rot_err_complete"], row["trans_err_complete"]),
            "fitness": {"partial": row.get("fitness_partial"), "complete": row.get("fitness_complete")},
        })
    return out
