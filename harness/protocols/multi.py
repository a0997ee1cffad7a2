"""Several sequences in one ``harness registration`` / ``harness completeness`` run, and a pooled summary.

``--seq`` takes one name or several (:func:`harness.runs.sequence_list.parse_sequences`: comma lists and
``FIRST..LAST`` ranges).

With one sequence a run writes into ``OUT`` as it always did. With more than one, each sequence runs
into ``OUT/<seq>/`` exactly as a single run would (its own ``pairs.csv``, summaries, figures,
``timings.json`` and, unless ``--cache`` is given, its own ``completions/``), and ``OUT/summary.json``
/ ``OUT/summary.md`` combine them: one row per sequence and an overall row computed from the pooled
per-pair (per-crop) rows of every sequence, so the overall means and medians weight each pair once
(not a mean of means). ``--frames A-B`` applies to every sequence: each must have those frames.
Every sequence is opened, and its frames checked, before any is run.

A re-run of the same command continues: a sequence whose folder holds a finished run with the same
settings is not run again (its tables are read back for the pooled summary); an unfinished one
continues from its finished pairs. ``--workers N`` makes one process pool for the whole run, shared by
every sequence's ICP (``--scheduler ADDRESS``: one Dask cluster instead, :mod:`harness.runs.executor`); per-pair
results do not depend on N or on the executor (ICP runs single-threaded per pair).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from harness.completion.completer import TEMPLATES
from harness.runs.run_context import RunContext
from harness.runs.run_folder import MULTI_MANIFEST, SEVERAL, guarded, write_json, write_text
from harness.runs.sequence_runs import OpenedSequence, prepare_multi_out, run_sequences
from kitti_io.errors import DataError

__all__ = ["MULTI_MANIFEST", "MultiResult", "run_registration_sequences", "combine_registration",
           "run_completeness_sequences", "combine_completeness", "prepare_multi_out"]

@dataclass
class MultiResult:
    """What a multi-sequence run made.

    Attributes:
        names: the sequences, in order.
        tables: seq -> its per-pair (registration, ``pairs.csv``) or per-crop (completeness,
            ``completeness.csv``) table, as read back from ``OUT/<seq>/``.
        summary: the content of ``OUT/summary.json`` (``per_sequence``, ``overall``, ``table``, ...).
        skipped: sequences found finished by an earlier run and not run again.
        timings: ``OUT/timings.json`` (registration only; ``{}`` for completeness).
        out: the output folder.
    """

    names: list[str]
    tables: dict[str, pd.DataFrame]
    summary: dict
    skipped: list[str]
    out: Path
    timings: dict = field(default_factory=dict)


# ------------------------------------------------------------------------------------- registration


def combine_registration(tables: dict[str, pd.DataFrame]) -> dict:
    """Per-sequence and pooled statistics of several ``pairs.csv`` tables.

    Args:
        tables: seq -> pairs table (:data:`harness.protocols.registration.PAIR_COLUMNS`).

    Returns:
        ``{"per_sequence": {seq: summarize(pairs)}, "overall": summarize(all pairs pooled),
        "table": rows}``: the overall pair counts are sums, its means and medians are those of the
        pooled per-pair errors (:func:`harness.protocols.registration.summarize` on the concatenated rows), and its
        intervals resample the tracks of all sequences with the labels ``"seq/track_id"``, so that equal
        track ids of different sequences stay different tracks.
    """
    from harness.metrics.stats import track_groups
    from harness.protocols.registration import PAIR_COLUMNS, summarize

    per = {seq: summarize(p) for seq, p in tables.items()}
    pooled = pd.concat([p.assign(seq=seq) for seq, p in tables.items()], ignore_index=True) if tables else \
        pd.DataFrame(columns=[*PAIR_COLUMNS, "seq"])
    from harness.metrics.registration_stats import still_statistics

    overall = summarize(pooled, groups=list(track_groups(pooled)))
    overall["statistics"]["groups"] = "seq/track_id"
    overall["still"] = still_statistics(pooled, groups=list(track_groups(pooled)))
    rows = [_reg_row(seq, s) for seq, s in per.items()] + [_reg_row("all (pooled)", overall)]
    return {"per_sequence": per, "overall": overall, "table": rows}


def _reg_row(label: str, s: dict) -> dict:
    from harness.reports.report import error_columns

    return {"sequence": label, "pairs": s["pairs"], "registered": s["registered"],
            "not registered": s["not_registered"],
            **error_columns(s)}


@guarded("registration" + SEVERAL)
def run_registration_sequences(names: list[str], ctx: RunContext | str | Path, config=None, model=None,
                               frames=None) -> MultiResult:
    """Register every sequence of ``names`` into ``ctx.out/<seq>/`` and write the pooled summary into ``ctx.out``.

    Args:
        names: two or more sequence names (:func:`harness.runs.sequence_list.parse_sequences`); one works too (into ``out/<seq>/``).
        ctx: the run context (:class:`harness.runs.run_context.RunContext`, or a path: the default context).
            ``ctx.out`` holds ``sequences.json`` (the kind of run and its sequences), ``summary.json``,
            ``summary.md``, ``timings.json`` and one folder per sequence; each sequence runs with
            ``ctx.sub(ctx.out / seq)``. One pool of ``ctx.workers`` processes
            (:func:`harness.runs.executor.make_executor`), or ``ctx.executor`` (left open), serves all sequences;
            ``ctx.cache_dir`` is a completion cache shared by all (default: each ``out/<seq>/completions``);
            ``ctx.timer`` times the whole run.
        config: :class:`harness.protocols.registration.RegistrationConfig` (default settings when None).
        model: as :func:`harness.protocols.registration.run_registration`; a network is loaded once for all.
        frames: ``--frames`` text (``'A-B'``), a frame list, or None; the same for every sequence.

    Returns:
        :class:`MultiResult` (``timings`` = ``out/timings.json``: stages summed over the sequences run now,
        the one-off model load under ``complete``, the pooled summary under ``write``; per sequence
        under ``sequences``).

    Raises:
        DataError: bad names, frames, weights or output folder (before any sequence runs), or bad data.
    """  # noqa: E501
    from harness.completion.completer import completer_for
    from harness.inputs.crops import require_tracks
    from harness.protocols import registration as reg
    from harness.runs.timing import write_timings

    ctx = RunContext.of(ctx)
    config = config or reg.RegistrationConfig()
    timer = ctx.timer
    if not names:
        raise DataError(None, "no sequences to run")
    with timer.stage("complete"):
        completer = completer_for(config, model)
    network = completer if config.model not in TEMPLATES else None
    per_timings: dict[str, dict] = {}

    def finished(s: OpenedSequence, folder: Path) -> bool:
        return reg.registration_finished(folder, reg.run_settings(s.drive, s.frames, config, completer))

    def on_skip(s: OpenedSequence) -> None:
        per_timings[s.name] = {"skipped": "finished by an earlier run with the same settings"}
        timer.add("load", s.open_s, s.open_mb, before=False)

    def run_one(s: OpenedSequence, sub: RunContext):
        sub.timer.add("load", s.open_s, s.open_mb)
        res = reg.run_registration(s.drive, sub, config, model=network, frames=s.frames)
        per_timings[s.name] = res.timings
        timer.merge(res.timings)
        return res

    runs = run_sequences("registration", names, ctx, frames, run_one, check=require_tracks, finished=finished,
                         on_skip=on_skip, shared_executor=True)
    ctx, skipped = runs.ctx, runs.skipped
    with timer.stage("write"):
        tables = {name: reg.read_pairs(ctx.out / name / "pairs.csv") for name in names}
        combined = combine_registration(tables)
        summary = _registration_summary(names, frames, skipped, combined, config, completer, ctx)
        summary["verdict"] = _pooled_verdict(summary)
        write_json(ctx.out / "summary.json", summary)
        _write_registration_md(ctx.out, summary, timer.result(), per_timings)
    timings = {**timer.result(), "sequences": per_timings, "workers": ctx.workers,
               "executor": ctx.describe_executor(), "pairs": combined["overall"]["pairs"]}
    write_timings(ctx.out, timings)
    return MultiResult(names, tables, summary, skipped, ctx.out, timings)


def _registration_summary(names, frames, skipped, combined: dict, config, completer, ctx: RunContext) -> dict:
    """The content of the pooled ``summary.json``."""
    run_config = {"sequences": names, "frames": frames if frames is None or isinstance(frames, str) else
                  [int(f) for f in frames], **config.to_dict(), "completer": completer.name,
                  "completer_sha256": completer.fingerprint, "workers": ctx.workers,
                  "executor": ctx.describe_executor(),
                  "kitti_root": None if ctx.kitti_root is None else str(ctx.kitti_root),
                  "cache_dir": None if ctx.cache_dir is None else str(ctx.cache_dir)}
    return {"kind": "registration", "sequences": names, "skipped": skipped, **combined,
            "model": config.model, "box_source": config.box_source.settings(),
            "box_source_description": config.box_source.describe(),
            "weights": {"name": completer.info.get("name"), "path": completer.info.get("path"),
                        "sha256": completer.fingerprint},
            "provenance": ctx.provenance(run_config)}


def _icp_words(cfg: dict) -> str:
    from harness.protocols.icp import describe_icp

    return describe_icp(cfg.get("icp", "open3d"), cfg.get("icp_method", "point_to_point"))


def _pooled_verdict(summary: dict) -> dict:
    """The verdict of the pooled pairs (:func:`harness.reports.report_baselines.registration_verdict`)."""
    from harness.reports.report_baselines import registration_verdict

    return registration_verdict({**summary["overall"], "model": summary["model"], "box_source": summary["box_source"]})


def _write_registration_md(out: Path, summary: dict, timings: dict, per_timings: dict) -> None:
    from harness.reports.report import (
        box_caveat,
        correspondence_section,
        markdown_table,
        not_registered_section,
        statistics_section,
    )
    from harness.runs.timing import STAGES, timings_markdown
    from kitti_io.provenance import provenance_markdown

    names = summary["sequences"]
    pooled_verdict = summary.get("verdict") or _pooled_verdict(summary)
    cfg = summary["provenance"]["config"]
    w = summary["weights"]
    md = [f"# Registration over {len(names)} sequences: {', '.join(names)}", "",
          pooled_verdict["sentence"], "",
          f"Each sequence ran into its own folder (`<seq>/summary.md`, `<seq>/pairs.csv`) with the same settings: "
          f"interval {cfg['interval']}, {cfg.get('pairs', 'adjacent')} pairs, protocol "
          f"{cfg.get('protocol', 'completed')}, {_icp_words(cfg)} from the identity, max correspondence distance "
          f"{cfg['icp_max_dist']:g} m, at most {cfg['icp_max_iter']} iterations; frames "
          f"`{cfg['frames'] or 'all'}` of every sequence. Completions: **{summary['model']}** ({w['name']}, sha256 "
          f"`{w['sha256']}`), made in {summary['box_source_description']}.", "",
          "The last row pools the per-pair rows of every sequence: its counts are sums and its means and medians "
          "are over all registered pairs together (each pair weighs the same), not means of the per-sequence "
          "numbers. Rotation error: geodesic angle from unit quaternions (deg); translation error (m); "
          "improvement: (partial - complete) / partial of the means.", "",
          markdown_table(pd.DataFrame(summary["table"])), ""]
    if summary["skipped"]:
        md += [f"Finished by an earlier run and read back, not run again: {', '.join(summary['skipped'])}.", ""]
    md += statistics_section(summary["overall"], "## All sequences pooled, with 95% intervals")
    items = [(q, summary["per_sequence"][q]) for q in names]
    md += correspondence_section(items + [("all (pooled)", summary["overall"])],
                                 "## Pairs without an ICP correspondence, per sequence", label="sequence")
    md += not_registered_section(items, "## Pairs not registered, per sequence")
    md += ["## Where the gain comes from", "", box_caveat(summary["box_source"], summary["model"]), "",
           "## Stage timings", "",
           "This run, the stages summed over the sequences it ran (`timings.json`; the write stage here excludes "
           "writing this file). Peak RSS: the process's high-water mark at the end of the stage.", "",
           *timings_markdown(timings), "", "| sequence | " + " | ".join(f"{s} (s)" for s in STAGES) + " | total (s) |",
           "|---|" + "---:|" * (len(STAGES) + 1)]
    for name in names:
        t = per_timings.get(name, {})
        if "stages" in t:
            md.append(f"| {name} | " + " | ".join(f"{t['stages'][s]['wall_s']:.2f}" for s in STAGES)
                      + f" | {t['total_s']:.2f} |")
        else:
            md.append(f"| {name} | " + " | ".join("" for _ in STAGES) + " | (finished earlier) |")
    md += ["", provenance_markdown({**summary["provenance"], "config": {}})]
    write_text(out / "summary.md", "\n".join(md) + "\n")


# ------------------------------------------------------------------------------------- completeness


def combine_completeness(tables: dict[str, pd.DataFrame]) -> dict:
    """Per-sequence and pooled overlap-ratio statistics of several ``completeness.csv`` tables.

    Returns:
        ``{"per_sequence": {seq: {crops, measured, empty, overlap_ratio: quantile_table}}, "overall":
        the same over all crops pooled, "table": rows}``.
    """
    from harness.metrics.stats import quantile_table

    def stats(t: pd.DataFrame) -> dict:
        r = t["overlap_ratio"].astype(float)
        return {"crops": int(len(t)), "measured": int(r.notna().sum()), "empty": int(r.isna().sum()),
                "overlap_ratio": quantile_table(r)}

    per = {seq: stats(t) for seq, t in tables.items()}
    pooled = pd.concat(list(tables.values()), ignore_index=True) if tables else pd.DataFrame(columns=["overlap_ratio"])
    overall = stats(pooled)

    def row(label, s):
        q = s["overlap_ratio"]
        return {"sequence": label, "crops": s["crops"], "measured": s["measured"], "empty": s["empty"],
                "mean R_o": q.get("mean"), "median R_o": q.get("q50"), "q10": q.get("q10"), "q90": q.get("q90"),
                "share < 0.5": q.get("share_below_0.5")}

    return {"per_sequence": per, "overall": overall,
            "table": [row(k, v) for k, v in per.items()] + [row("all (pooled)", overall)]}


def _completeness_finished(seq_out: Path, settings: dict) -> bool:
    try:
        old = json.loads((seq_out / "completeness.json").read_text())["provenance"]["config"]
    except (OSError, json.JSONDecodeError, KeyError, TypeError):
        return False
    if not (seq_out / "completeness.csv").is_file():
        return False
    return {k: v for k, v in old.items() if k not in ("kitti_root", "cache_dir")} == settings


@guarded("completeness" + SEVERAL)
def run_completeness_sequences(names: list[str], ctx: RunContext | str | Path, config=None, model=None,
                               frames=None) -> MultiResult:
    """``harness completeness`` over several sequences: each into ``ctx.out/<seq>/``, pooled summary in ``ctx.out``.

    As :func:`run_registration_sequences` (same ``names``, ``frames`` and shared-cache rules); a sequence
    whose folder holds a finished run with the same settings is read back, not run again.
    ``ctx.out/summary.json``: ``per_sequence`` and ``overall`` (count, mean, quantiles of R_o over every
    crop pooled), ``table``.

    Args:
        names: the sequences (:func:`harness.runs.sequence_list.parse_sequences`).
        ctx: the run context (:class:`harness.runs.run_context.RunContext`, or a path: the default context);
            each sequence runs with ``ctx.sub(ctx.out / seq)``, so ``ctx.cache_dir`` is a completion cache
            shared by all (default: each ``out/<seq>/completions``).
        config: :class:`harness.protocols.completeness.CompletenessConfig` (default settings when None).
        model: as :func:`harness.protocols.completeness.run_completeness`; a network is loaded once for all.
        frames: ``--frames`` text (``'A-B'``), a frame list, or None; the same for every sequence.

    Raises:
        DataError: bad names, frames, weights or output folder (before any sequence runs), or bad data.
    """
    from harness.completion.completer import completer_for
    from harness.protocols.completeness import CompletenessConfig, completeness_settings, run_completeness
    from harness.reports.summary_verdicts import completeness_intervals, completeness_verdict

    ctx = RunContext.of(ctx)
    config = config or CompletenessConfig()
    if not names:
        raise DataError(None, "no sequences to run")
    completer = completer_for(config, model)
    network = completer if config.model not in TEMPLATES else None

    def finished(s: OpenedSequence, folder: Path) -> bool:
        return _completeness_finished(folder, completeness_settings(s.drive, s.frames, config, completer))

    def run_one(s: OpenedSequence, sub: RunContext):
        return run_completeness(s.drive, sub, config, model=network, frames=s.frames)

    skipped = run_sequences("completeness", names, ctx, frames, run_one, finished=finished).skipped
    tables = {name: _read_completeness(ctx.out / name / "completeness.csv") for name in names}
    combined = combine_completeness(tables)
    summary = _completeness_summary(names, frames, skipped, combined, config, completer, ctx)
    summary["overall_intervals"] = completeness_intervals(tables)  # resampling seq/track
    summary["verdict"] = completeness_verdict(summary["overall_intervals"], config.model, summary["box_source"])
    write_json(ctx.out / "summary.json", summary)
    _write_completeness_md(ctx.out, summary, config, completer)
    return MultiResult(names, tables, summary, skipped, ctx.out)


def _read_completeness(path: Path) -> pd.DataFrame:
    try:
        return pd.read_csv(path)
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as e:
        raise DataError(path, f"cannot read the completeness table ({e})") from None


def _completeness_summary(names, frames, skipped, combined: dict, config, completer, ctx: RunContext) -> dict:
    """The content of the pooled ``summary.json``."""
    run_config = {"sequences": names, "frames": frames if frames is None or isinstance(frames, str) else
                  [int(f) for f in frames], **config.to_dict(), "completer": completer.name,
                  "completer_sha256": completer.fingerprint,
                  "kitti_root": None if ctx.kitti_root is None else str(ctx.kitti_root),
                  "cache_dir": None if ctx.cache_dir is None else str(ctx.cache_dir)}
    return {"kind": "completeness", "sequences": names, "skipped": skipped, **combined,
            "model": config.model, "box_source": config.box_source.settings(),
            "weights": {"name": completer.info.get("name"), "sha256": completer.fingerprint},
            "provenance": ctx.provenance(run_config)}


def _write_completeness_md(out: Path, summary: dict, config, completer) -> None:
    """The pooled ``summary.md``: the per-sequence and pooled table, the sequences read back."""
    from harness.reports.report import markdown_table
    from kitti_io.provenance import provenance_markdown

    names, skipped, prov = summary["sequences"], summary["skipped"], summary["provenance"]
    md = [f"# Completeness (overlap ratio) over {len(names)} sequences: {', '.join(names)}", "",
          summary["verdict"]["sentence"], "",
          f"R_o = S_p / S_c of every crop, per sequence in `<seq>/summary.md`; completions: {config.model} "
          f"({completer.info.get('name')}) in {config.box_source.describe()}; frames "
          f"`{prov['config']['frames'] or 'all'}` of every sequence. The last row pools the crops of every sequence "
          "(counts summed, statistics over all measured crops together, not means of the per-sequence numbers).", "",
          markdown_table(pd.DataFrame(summary["table"]), 3), ""]
    if skipped:
        md += [f"Finished by an earlier run and read back, not run again: {', '.join(skipped)}.", ""]
    md.append(provenance_markdown({**prov, "config": {}}))
    write_text(out / "summary.md", "\n".join(md) + "\n")
