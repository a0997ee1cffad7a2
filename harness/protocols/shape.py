"""Shape quality of completions on real crops, without ground truth (``harness shape``).

For every crop of a sequence and every model (each shipped network, the template, the raw input as the
floor), the scores of :mod:`harness.metrics.shape_metrics` in the canonical frame of the crop's labelled box
(car length 1):

- ``hidden_*``: the track-aggregated reference. ``H_t`` is the union of the track's other crops, each in
  its own labelled box's frame, minus everything within ``hidden_radius`` of this frame's input, thinned
  on a ``voxel`` grid; the completion's mean distance from ``H_t`` and its recall at each tau. A crop
  whose ``H_t`` has fewer than ``min_hidden`` points gets no hidden score and a note (counted in the
  summary). Two floors go with it: ``other half`` (the reference itself: ``H_t`` made from one half of
  the other frames, "completed" by this frame's input plus the other half, both halves thinned the same
  way and thinned to the completions' size), which measures what labelled-box noise and scan skew
  leave; and, on simulated drives, ``truth``
  (the true shape, thinned to the completions' size, in the labelled box).
- ``fidelity_*``: PCN's Fidelity (mean input-to-completion distance) and PoinTr's squared form.
- ``mmd_*``: the Chamfer distance to the nearest shape of a reference car set (default: the procedural
  test-split shapes), PCN's L1 form and PoinTr's squared form, completion in its own box's frame.
- ``consistency_*``: Chamfer distance between the completions of this crop and the track's crop in the
  next frame, each in its own box's frame (also of the raw inputs, as PCN reports both).
- on simulated drives (``gt/`` present): ``truth_*``, the completion against the true shape: CD (both
  forms), recall of the true hidden surface (the true shape's points farther than ``hidden_radius``
  from the input), precision at tau and F-score.

A template placed in the labelled box can only score here by its shape, never by the box's pose: every
model is placed in the same box. The template's MMD and consistency are near-perfect by construction
(it is built from procedural cars and does not change between frames), so the summary shows them
beside the networks.

Outputs under ``out``: ``shape.csv`` (one row per crop and model), ``summary.json`` / ``summary.md``
(means with 95% intervals that resample whole tracks, paired tests against the template, the rank
correlation of the aggregated reference with the truth on simulated drives), ``shape.json`` (the
settings; a re-run with other settings is refused), ``.rows/<model>.csv`` (finished models: a re-run
continues), ``completions/``, figures. Several sequences: :func:`run_shape_sequences`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from harness.completion.spec import COMPLETION
from harness.inputs.box_sources import BoxSource, config_dict
from harness.metrics.shape_metrics import (
    aggregate_track,
    f_score,
    fidelity_from_distances,
    hidden_but_seen,
    recall_from_distances,
    shares_within,
    surface_recall,
    voxel_thin,
)
from harness.protocols.icp import MIN_POINTS
from harness.runs.run_context import RunContext
from harness.runs.run_folder import ROWS_DIR, SEVERAL, claim_run_folder, guarded, rows_stem, write_csv
from kitti_io.canonical import to_canonical
from kitti_io.crops import DEFAULT_CLASSES
from kitti_io.drive import Drive
from kitti_io.errors import DataError, SettingError
from kitti_io.progress import progress as progress_bar

__all__ = ["ShapeConfig", "ShapeResult", "run_shape", "run_shape_sequences", "DEFAULT_MODELS", "FLOOR_MODELS",
           "shape_columns", "MANIFEST", "truth_shapes"]

MANIFEST = "shape.json"
#: the networks (shipped cpu weights) and the template, scored by default.
DEFAULT_MODELS = ("vpcnet", "pcn", "topnet", "3depn", "stn", "stn_pfe", "template")
#: rows that are not models: the raw input, the reference's own floor, the true shape (simulated drives).
FLOOR_MODELS = ("input", "other half", "truth")


@dataclass(frozen=True)
class ShapeConfig:
    """Settings of ``harness shape`` (lengths in car lengths: the canonical frame).

    Attributes:
        models: networks of :mod:`vpcnet.zoo` and/or 'template'; the input and the floors are always scored.
        preset: the preset of the shipped weights.
        box_source: the boxes completions are made in (:class:`harness.inputs.box_sources.BoxSource`); every
            reference and score uses the labelled box's frame.
        classes: object classes.
        hidden_radius: aggregated points within this distance of the frame's input are "seen" here.
        voxel: side of the grid that thins ``H_t`` (and the other-half floor).
        taus: recall / precision thresholds.
        min_hidden: fewest points of ``H_t`` for a hidden score.
        min_points: fewest input points for a crop to be completed and scored.
        mmd: compute MMD against the reference set.
        mmd_refs: procedural reference shapes (the first of the test split).
        mmd_points: points per reference shape.
        mmd_folder: a folder of reference cars (e.g. ShapeNet) instead of the procedural ones.
        mmd_forms: the Chamfer forms MMD is computed in ('l1' PCN's, 'l2' PoinTr's); each is its own
            exact search (about 30 ms per completion against 200 references on 2 cores).
        truth_points: the true shape is thinned (FPS) to this many points for the truth scores.
        batch: crops per network forward pass.
        template_points: points of the template car.
    """

    models: tuple[str, ...] = DEFAULT_MODELS
    preset: str = COMPLETION.preset
    box_source: BoxSource = field(default_factory=BoxSource)
    classes: tuple[str, ...] = DEFAULT_CLASSES
    hidden_radius: float = 0.05
    voxel: float = 0.02
    taus: tuple[float, ...] = (0.02, 0.05)
    min_hidden: int = 20
    min_points: int = MIN_POINTS
    mmd: bool = True
    mmd_refs: int = 200
    mmd_points: int = 2048
    mmd_folder: str | None = None
    mmd_forms: tuple[str, ...] = ("l1", "l2")
    truth_points: int = 4096
    batch: int = COMPLETION.batch
    template_points: int = COMPLETION.template_points

    def __post_init__(self) -> None:
        """Raises :class:`kitti_io.errors.SettingError` naming the bad setting (``models`` is ``--model`` on
        the command line, the others their own options: ``--hidden-radius``, ``--taus``, ...)."""
        if not self.models:
            raise SettingError("{} is empty: name one or more models", "models=model")
        if len(set(self.models)) != len(self.models):
            raise SettingError(f"{{}} '{_listed(self.models)}': give each model once", "models=model")
        for name in ("hidden_radius", "voxel"):
            v = getattr(self, name)
            if not v > 0:
                raise SettingError(f"{{}} must be > 0, got {v}", name)
        if not self.taus:
            raise SettingError("{} is empty: give one or more thresholds", "taus")
        if not all(t > 0 for t in self.taus):
            raise SettingError(f"{{}} must each be > 0, got {','.join(f'{t:g}' for t in self.taus)}", "taus")
        for name in ("min_points", "min_hidden", "mmd_refs"):
            v = getattr(self, name)
            if v < 1:
                raise SettingError(f"{{}} must be >= 1, got {v}", name)
        forms = tuple(self.mmd_forms)
        if not forms or not set(forms) <= {"l1", "l2"} or len(set(forms)) != len(forms):
            raise SettingError(f"{{}} '{_listed(forms)}': give l1, l2 or l1,l2", "mmd_forms")
        if self.batch < 1:
            raise SettingError(f"{{}} must be >= 1, got {self.batch}", "batch")

    def to_dict(self) -> dict:
        d = config_dict(self)
        d["models"], d["taus"], d["mmd_forms"] = list(self.models), list(self.taus), list(self.mmd_forms)
        return d


def _listed(values) -> str:
    """``values`` as a comma list, for a :class:`kitti_io.errors.SettingError` text (braces kept literal)."""
    return SettingError.literal(",".join(str(v) for v in values))


def shape_columns(taus) -> list[str]:
    """The columns of ``shape.csv`` for thresholds ``taus``."""
    t = [f"{x:g}" for x in taus]
    return (["seq", "frame", "track_id", "model", "num_points", "range", "n_hidden", "hidden_mean_dist",
             *[f"hidden_recall_{x}" for x in t], "fidelity_l1", "fidelity_l2", "mmd_l1", "mmd_l2",
             "consistency_l1", "consistency_l2", "truth_cd_l1", "truth_cd_l2", "truth_hidden_mean_dist",
             *[f"truth_hidden_recall_{x}" for x in t], *[f"truth_precision_{x}" for x in t],
             *[f"truth_fscore_{x}" for x in t], "note"])


@dataclass
class ShapeResult:
    """``rows``: shape.csv; ``summary``: summary.json; ``out``: the folder."""

    rows: pd.DataFrame
    summary: dict
    out: Path


# ------------------------------------------------------------------------------------ the inputs


@dataclass
class _CropGeometry:
    """What every model's scores of one crop share (all canonical, labelled box's frame)."""

    own: np.ndarray            # (N, 3) the crop's input
    hidden: np.ndarray         # (H, 3) H_t
    halves: list[tuple[np.ndarray, np.ndarray]]  # [(H_t of one half, other half's points)] x 2
    truth: np.ndarray | None   # (T, 3) the true shape (simulated drives)
    truth_hidden: np.ndarray | None


def truth_shapes(drive: Drive, track_ids, n_points: int) -> dict[int, np.ndarray]:
    """The true canonical shapes of a simulated drive (``gt/<track_id>.npy``), FPS-thinned; {} elsewhere."""
    from vpcnet.fps import farthest_point_sampling

    gt = Path(drive.root) / "gt"
    out = {}
    for tid in sorted(set(track_ids)):
        path = gt / f"{tid}.npy"
        if not path.is_file():
            continue
        try:
            pts = np.load(path, allow_pickle=False).astype(np.float64)[:, :3]
        except (OSError, ValueError) as e:
            raise DataError(path, f"cannot read the true shape ({e})") from None
        if len(pts) > n_points:
            pts = pts[farthest_point_sampling(pts, n_points)]
        out[tid] = pts
    return out


def _geometry(cs, config: ShapeConfig, truths: dict[int, np.ndarray],
              progress: bool | None = None) -> dict[tuple[int, int], _CropGeometry]:
    from vpcnet.fps import farthest_point_sampling

    r, v = config.hidden_radius, config.voxel
    by_track: dict[int, dict[int, np.ndarray]] = {}
    for (frame, tid), c in cs.crops.items():
        if len(c.points):
            by_track.setdefault(tid, {})[frame] = to_canonical(c.points, c.box)
    geo = {}
    bar = progress_bar(total=sum(len(c) for c in by_track.values()), desc="hidden sets", unit="crop",
                       progress=progress)
    for tid, canon in by_track.items():
        agg = aggregate_track(canon)
        frames = sorted(canon)
        for f in frames:
            if len(canon[f]) < config.min_points:
                bar.update()
                continue
            own = canon[f]
            others = [g for g in frames if g != f]
            halves = []
            for a, b in ((others[0::2], others[1::2]), (others[1::2], others[0::2])):
                if a and b:
                    ha = hidden_but_seen(agg.of(a), own, r, v)
                    ref = voxel_thin(np.vstack([own, agg.of(b)]), v)
                    if len(ref) > config.template_points:  # as dense as a completion, so density is not the floor
                        ref = ref[farthest_point_sampling(ref, config.template_points)]
                    halves.append((ha, ref))
            truth = truths.get(tid)
            th = hidden_but_seen(truth, own, r, v) if truth is not None else None
            geo[(f, tid)] = _CropGeometry(own, hidden_but_seen(agg.without([f]), own, r, v), halves, truth, th)
            bar.update()
    bar.close()
    return geo


# ------------------------------------------------------------------------------------ scoring


def _hidden_scores(row: dict, hidden: np.ndarray, tree: cKDTree, config: ShapeConfig) -> None:
    """``tree``: the completion's KD-tree (one per crop and model, shared by every score)."""
    row["n_hidden"] = len(hidden)
    if len(hidden) < config.min_hidden:
        row["note"] = f"hidden set too small ({len(hidden)} < {config.min_hidden} points): no hidden score"
        return
    s = recall_from_distances(tree.query(hidden, k=1)[0], config.taus)
    row["hidden_mean_dist"] = s.mean_dist
    for t, v in s.recall.items():
        row[f"hidden_recall_{t:g}"] = v


def _truth_scores(row: dict, g: _CropGeometry, comp: np.ndarray, tree: cKDTree, truth_tree: cKDTree | None,
                  config: ShapeConfig) -> None:
    """CD to the true shape (vpcnet.metrics' two forms, from the same two queries), true hidden recall,
    precision and F-score at each tau."""
    if g.truth is None:
        return
    from vpcnet.metrics import chamfer_from_distances

    d_ct = truth_tree.query(comp, k=1)[0]   # completion -> truth
    d_tc = tree.query(g.truth, k=1)[0]      # truth -> completion
    cd = chamfer_from_distances(d_ct, d_tc)
    row["truth_cd_l1"], row["truth_cd_l2"] = cd.l1, cd.l2
    if len(g.truth_hidden) >= config.min_hidden:
        s = recall_from_distances(tree.query(g.truth_hidden, k=1)[0], config.taus)
        row["truth_hidden_mean_dist"] = s.mean_dist
        for t in config.taus:
            row[f"truth_hidden_recall_{t:g}"] = s.recall[float(t)]
    prec, rec = shares_within(d_ct, config.taus), shares_within(d_tc, config.taus)
    for t in config.taus:
        row[f"truth_precision_{t:g}"] = prec[float(t)]
        row[f"truth_fscore_{t:g}"] = f_score(prec[float(t)], rec[float(t)])


def _base_row(cs, key, model: str, n_points: int) -> dict:
    frame, tid = key
    c = cs.crops[key]
    return {"seq": c.seq, "frame": frame, "track_id": tid, "model": model, "num_points": n_points,
            "range": float(np.hypot(c.box.x, c.box.y)), "note": ""}


def _model_rows(cs, geo, model: str, comps_lab: dict, comps_box: dict, config: ShapeConfig, mmd,
                progress: bool | None = None) -> list[dict]:
    """Rows of one model: ``comps_lab`` / ``comps_box`` {key: (M, 3)} in the labelled box's and in the
    completion box's canonical frame. ``progress``: :func:`kitti_io.progress.progress` of the scoring
    (one line every 30 s when not on a terminal)."""
    from vpcnet.metrics import chamfer

    rows = {}
    truth_trees: dict[int, cKDTree] = {}
    for key, g in progress_bar(geo.items(), total=len(geo), desc=f"score ({model})", unit="crop", progress=progress):
        comp = np.asarray(comps_lab[key], dtype=np.float64)
        tree = cKDTree(comp)
        row = _base_row(cs, key, model, len(g.own))
        _hidden_scores(row, g.hidden, tree, config)
        row["fidelity_l1"], row["fidelity_l2"] = fidelity_from_distances(tree.query(g.own, k=1)[0])
        if g.truth is not None and key[1] not in truth_trees:
            truth_trees[key[1]] = cKDTree(g.truth)
        _truth_scores(row, g, comp, tree, truth_trees.get(key[1]), config)
        rows[key] = row
    for (frame, tid), row in rows.items():
        nxt = (frame + 1, tid)
        if nxt in comps_box:
            cd = chamfer(comps_box[(frame, tid)], comps_box[nxt])
            row["consistency_l1"], row["consistency_l2"] = cd.l1, cd.l2
    if mmd is not None and rows and model != "input":  # a partial is no car shape: PCN reports no MMD of inputs
        keys = list(rows)
        for form in progress_bar(config.mmd_forms, desc=f"MMD ({model})", unit="form", progress=progress):
            res = mmd([comps_box[k] for k in keys], form)
            for k, v in zip(keys, res):
                rows[k][f"mmd_{form}"] = float(v)
    return list(rows.values())


def _floor_rows(cs, geo, config: ShapeConfig, progress: bool | None = None) -> list[dict]:
    """The 'other half' floor: H_t of one half of the other frames against this input plus the other half."""
    rows = []
    for key, g in progress_bar(geo.items(), total=len(geo), desc="score (other half)", unit="crop",
                               progress=progress):
        row = _base_row(cs, key, "other half", len(g.own))
        if not g.halves:
            row["note"] = "track too short for two halves"
        else:
            scores = [surface_recall(h, ref, config.taus) for h, ref in g.halves if len(h) >= config.min_hidden]
            row["n_hidden"] = int(sum(len(h) for h, _ in g.halves) / len(g.halves))
            if scores:
                row["hidden_mean_dist"] = float(np.mean([s.mean_dist for s in scores]))
                for t in config.taus:
                    row[f"hidden_recall_{t:g}"] = float(np.mean([s.recall[float(t)] for s in scores]))
            else:
                row["note"] = f"hidden set too small (< {config.min_hidden} points) in both halves"
        rows.append(row)
    return rows


# ------------------------------------------------------------------------------------ output folder


def _prepare_out(out: Path, settings: dict) -> dict[str, pd.DataFrame]:
    """Create or reuse ``out``; return the rows of the models an earlier run with these settings finished."""
    claim_run_folder(out, MANIFEST, settings, "shape", make=(ROWS_DIR,))
    done = {}
    for path in sorted((out / ROWS_DIR).glob("*.csv")):
        try:
            done[path.stem] = pd.read_csv(path, keep_default_na=True)
        except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError):
            continue  # a damaged file is redone
    return done


# ------------------------------------------------------------------------------------ the run


@guarded("shape")
def run_shape(drive: Drive, ctx: RunContext | str | Path, config: ShapeConfig | None = None,
              frames: list[int] | None = None, references=None) -> ShapeResult:
    """Score every crop of ``drive`` with every model of ``config``; write ``ctx.out`` (see the module doc).

    Args:
        drive: the sequence (crops in the velodyne frame of each scan; every score in the canonical frame
            of the crop's labelled box).
        ctx: the :class:`harness.runs.run_context.RunContext` (output folder, completion cache ``ctx.cache``,
            progress, figures, command line and KITTI root of the provenance), or an output folder path
            (the default context there).
        config: the settings (None: ``ShapeConfig()``).
        frames: the frames to score (None: every frame with a scan).
        references: MMD references already built (:class:`harness.inputs.references.MMDReferences`), shared
            by the sequences of a multi-sequence run; None: built from ``config`` when ``config.mmd``.

    Raises:
        DataError: bad output folder, weights or input data.
    """
    from harness.completion.completer import completers_for
    from harness.inputs.crops import load_crops
    from harness.reports.shape_report import summarize_shape, write_shape_report

    ctx = RunContext.of(ctx)
    config = config or ShapeConfig()
    completers = completers_for(config, ctx.cache)
    cs = load_crops(drive, frames, config.classes, 1, ctx.progress, box_source=config.box_source)
    settings = _settings(drive, cs.frames, config, completers)
    done = _prepare_out(ctx.out, settings)
    truths = truth_shapes(drive, [tid for _, tid in cs.crops], config.truth_points)
    geo = _geometry(cs, config, truths, ctx.progress)
    mmd = (references if references is not None else _references(config)) if config.mmd and geo else None
    _score_models(cs, geo, truths, config, completers, mmd, done, ctx)
    order = ["input", *config.models, "other half", *(["truth"] if truths else [])]
    rows = _write_rows(ctx.out, done, order)
    prov = ctx.provenance({**settings, "kitti_root": None if ctx.kitti_root is None else str(ctx.kitti_root),
                           "cache_dir": str(ctx.cache)})
    summary = summarize_shape(rows, config, order)
    summary.update({"seq": drive.name, "crops": int(len(cs.crops)), "scored_crops": len(geo),
                    "skipped_small": int(sum(1 for c in cs.crops.values() if len(c.points) < config.min_points)),
                    "box_source": config.box_source.settings(), "box_source_description": config.box_source.describe(),
                    "weights": {m: {"name": c.info.get("name"), "sha256": c.fingerprint}
                                for m, c in completers.items()},
                    "mmd_references": None if mmd is None else mmd.describe,
                    "mmd_reference_set": None if mmd is None else mmd.record, "has_truth": bool(truths),
                    "provenance": prov})
    write_shape_report(ctx.out, rows, summary, config, ctx.figures)
    return ShapeResult(rows, summary, ctx.out)


def _settings(drive: Drive, frames: list[int], config: ShapeConfig, completers: dict) -> dict:
    """The settings that change a run's results (the manifest :data:`MANIFEST`; ``batch`` does not)."""
    settings = {"seq": drive.name, "source": str(drive.root), "frames": [frames[0], frames[-1]] if frames else [],
                **config.to_dict(), "completers": {m: c.fingerprint for m, c in completers.items()}}
    settings.pop("batch")
    return settings


def _score_models(cs, geo, truths: dict, config: ShapeConfig, completers: dict, mmd, done: dict,
                  ctx: RunContext) -> None:
    """Score the input, every model of ``config``, the other-half floor and (simulated drives) the truth,
    each not in ``done`` yet: its rows go to ``ctx.out/.rows/<model>.csv`` and into ``done``."""
    keys = sorted(geo)
    boxes = {k: cs.completion_box(k, config.box_source) for k in keys}

    def finish(name: str, rows: list[dict]) -> None:
        df = pd.DataFrame(rows, columns=shape_columns(config.taus))
        write_csv(df, ctx.out / ROWS_DIR / f"{rows_stem(name)}.csv")
        done[rows_stem(name)] = df

    todo = [m for m in ("input", *config.models) if rows_stem(m) not in done]
    for name in todo:
        lab, box = _canonical_completions(cs, geo, keys, boxes, name, config, completers, ctx)
        finish(name, _model_rows(cs, geo, name, lab, box, config, mmd, ctx.progress))
    if rows_stem("other half") not in done:
        finish("other half", _floor_rows(cs, geo, config, ctx.progress))
    if truths and rows_stem("truth") not in done:
        from vpcnet.fps import farthest_point_sampling

        lab = {}
        for k in keys:
            t = truths[k[1]]
            lab[k] = t[farthest_point_sampling(t, min(config.template_points, len(t)))]
        finish("truth", _model_rows(cs, geo, "truth", lab, lab, config, mmd, ctx.progress))


def _canonical_completions(cs, geo, keys, boxes: dict, name: str, config: ShapeConfig, completers: dict,
                           ctx: RunContext) -> tuple[dict, dict]:
    """Model ``name``'s completions (the input itself for 'input') of the crops ``keys``, {key: (M, 3)} in
    the labelled box's and in the completion box's (``boxes``) canonical frame; cached in ``ctx.cache``."""
    from harness.completion.completer import complete_cached

    bs = config.box_source
    if name == "input":
        lab = {k: geo[k].own for k in keys}
        return lab, (lab if bs.labelled else {k: to_canonical(cs.crops[k].points, boxes[k]) for k in keys})
    items = [(cs.crops[k].points[:, :3], boxes[k]) for k in keys]
    comps = complete_cached(completers[name], items, ctx.cache, bs.cache_tag(),
                            chunk=max(config.batch, 1) * 2, progress=ctx.progress)
    lab = {k: to_canonical(c, cs.crops[k].box) for k, c in zip(keys, comps)}
    return lab, {k: to_canonical(c, boxes[k]) for k, c in zip(keys, comps)}


def _write_rows(out: Path, done: dict, order: list[str]) -> pd.DataFrame:
    """``out/shape.csv``: the rows of every model of ``order``, in that order."""
    rows = pd.concat([done[rows_stem(m)] for m in order], ignore_index=True)
    rows["note"] = rows["note"].astype(object).fillna("").astype(str)
    write_csv(rows, out / "shape.csv")
    return rows


def _references(config: ShapeConfig):
    from harness.inputs.references import mmd_references

    return mmd_references(config.mmd_folder, config.mmd_refs, config.mmd_points)


# ------------------------------------------------------------------------------------ several sequences


@guarded("shape" + SEVERAL)
def run_shape_sequences(names: list[str], ctx: RunContext | str | Path, config: ShapeConfig | None = None,
                        frames=None) -> ShapeResult:
    """``run_shape`` for each sequence into ``ctx.out/<seq>/``, and a pooled ``ctx.out/summary.md`` /
    ``summary.json`` computed from every sequence's rows together (tracks of different sequences kept apart).

    Args:
        names: the sequences (:func:`harness.runs.sequence_list.parse_sequences`).
        ctx: the run context (:class:`harness.runs.run_context.RunContext`, or a path: the default context);
            each sequence runs with ``ctx.sub(ctx.out / seq)``, so ``ctx.cache_dir`` is a completion cache
            shared by all (default: each ``out/<seq>/completions``).
        config: the settings (None: ``ShapeConfig()``); one MMD reference index is built for all sequences.
        frames: ``--frames`` text (``'A-B'``), a frame list, or None; the same for every sequence.
    """
    from harness.reports.shape_report import summarize_shape, write_shape_report
    from harness.runs.sequence_runs import run_sequences

    ctx = RunContext.of(ctx)
    config = config or ShapeConfig()
    made: dict = {}  # one MMD reference index for every sequence, built once the folder is claimed

    def start() -> None:
        made["refs"] = _references(config) if config.mmd else None

    runs = run_sequences("shape", names, ctx, frames,
                         lambda s, sub: run_shape(s.drive, sub, config, s.frames, made["refs"]), start=start)
    refs = made["refs"]
    rows, per_seq = runs.rows_and_summaries()
    order = ["input", *config.models, "other half",
             *(["truth"] if any(s["has_truth"] for s in per_seq.values()) else [])]
    summary = summarize_shape(rows, config, order)
    summary.update({"sequences": names, "seq": ",".join(names), "box_source": config.box_source.settings(),
                    "box_source_description": config.box_source.describe(),
                    "mmd_references": None if refs is None else refs.describe,
                    "mmd_reference_set": None if refs is None else refs.record,
                    "has_truth": any(s["has_truth"] for s in per_seq.values()),
                    "crops": int(sum(s["crops"] for s in per_seq.values())),
                    "scored_crops": int(sum(s["scored_crops"] for s in per_seq.values())),
                    "skipped_small": int(sum(s["skipped_small"] for s in per_seq.values())),
                    "provenance": ctx.provenance({"sequences": names, **config.to_dict()})})
    write_shape_report(ctx.out, rows, summary, config, ctx.figures)
    return ShapeResult(rows, summary, ctx.out)
