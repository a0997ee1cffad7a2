"""Several sequences in one ``harness registration`` / ``harness completeness`` run, and a pooled summary.

``--seq`` takes one name or several (:func:`parse_sequences`):

- a comma list: ``--seq city_00,city_05,sim_00`` (any names :func:`kitti_io.sequences.parse_sequence`
  knows, raw drive names included);
- ranges ``FIRST..LAST`` over the numbered families ``city_NN``, ``tracking_NNNN`` and ``sim_NN``,
  both ends included; ``LAST`` is a name of the same family or just its number, written with the
  family's digits: ``sim_00..sim_03``, ``city_00..05``, ``tracking_0000..0003``;
- both mixed: ``--seq city_00..02,sim_00``.

A range that runs backwards, mixes families, has a missing end, numbers of the wrong width or names
past the family's last member, an empty item and a name given twice are refused with a one-line
:class:`~kitti_io.errors.DataError`.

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
every sequence's ICP (``--scheduler ADDRESS``: one Dask cluster instead, :mod:`harness.executor`); per-pair
results do not depend on N or on the executor (ICP runs single-threaded per pair).
"""
from __future__ import annotations

import json
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from kitti_io.errors import DataError

from .run_folder import MULTI_MANIFEST, SEVERAL, check_run_folder, guarded, write_json, write_text

__all__ = ["parse_sequences", "RANGE_FAMILIES", "MULTI_MANIFEST", "MultiResult", "open_sequences",
           "run_registration_sequences", "combine_registration", "pooled_track_labels",
           "run_completeness_sequences", "combine_completeness"]

#: family -> digits of its number, for ``FIRST..LAST`` ranges.
RANGE_FAMILIES = {"city": 2, "tracking": 4, "sim": 2}
_FAMILY_NAME = re.compile(r"^(city|tracking|sim)_([0-9]+)$")
_NUMBER = re.compile(r"^[0-9]+$")
_RANGE_HELP = "a range is FIRST..LAST, e.g. sim_00..sim_03, city_00..05 or tracking_0000..0003"


# ------------------------------------------------------------------------------------- --seq parsing


def _expand_range(item: str) -> list[str]:
    from kitti_io.sequences import parse_sequence

    parts = [p.strip() for p in item.split("..")]
    if len(parts) != 2 or not parts[0] or not parts[1]:
        raise DataError(None, f"--seq '{item}': {_RANGE_HELP}")
    first, last = parts
    m = _FAMILY_NAME.match(first)
    if not m:
        raise DataError(None, f"--seq '{item}': a range starts at a city_NN, tracking_NNNN or sim_NN name, "
                              f"not '{first}'")
    family, a = m.groups()
    width = RANGE_FAMILIES[family]
    ml = _FAMILY_NAME.match(last)
    if ml:
        if ml.group(1) != family:
            raise DataError(None, f"--seq '{item}': both ends of a range must be {family}_ names, not '{last}'")
        b = ml.group(2)
    elif _NUMBER.match(last):
        b = last
    else:
        raise DataError(None, f"--seq '{item}': the end '{last}' is neither a {family}_ name nor a number; "
                              f"{_RANGE_HELP}")
    for digits in (a, b):
        if len(digits) != width:
            raise DataError(None, f"--seq '{item}': {family} numbers have {width} digits, got '{digits}'")
    lo, hi = int(a), int(b)
    if hi < lo:
        raise DataError(None, f"--seq '{item}': the range runs backwards ({lo} > {hi})")
    names = [f"{family}_{i:0{width}d}" for i in range(lo, hi + 1)]
    for n in names:
        try:
            parse_sequence(n)
        except DataError as e:
            raise DataError(None, f"--seq '{item}': {e.reason}") from None
    return names


def parse_sequences(text: str) -> list[str]:
    """The sequence names of a ``--seq`` value: one name, a comma list, ``FIRST..LAST`` ranges, or a mix.

    Ranges run over the numbered families of :data:`RANGE_FAMILIES` (``city_NN``, ``tracking_NNNN``,
    ``sim_NN``), both ends included; the end is a name of the same family or its bare number with the
    family's digits (``city_00..05`` = city_00, ..., city_05). Names come back normalised by
    :func:`kitti_io.sequences.parse_sequence` (a raw drive's ``_sync`` suffix dropped), in the order given.

    Raises:
        DataError: an empty value or item, a malformed or backwards range, an unknown name, or a name
            given twice (two runs would share ``OUT/<seq>/``).
    """
    from kitti_io.sequences import parse_sequence

    if text is None or not str(text).strip():
        raise DataError(None, "--seq is empty: give a sequence name, a comma list or a range such as sim_00..sim_03")
    names: list[str] = []
    for raw in str(text).split(","):
        item = raw.strip()
        if not item:
            raise DataError(None, f"--seq '{text}': an empty name between commas")
        if ".." in item:
            names += _expand_range(item)
        else:
            names.append(parse_sequence(item).name)
    seen: set[str] = set()
    for n in names:
        if n in seen:
            raise DataError(None, f"--seq '{text}': sequence '{n}' is named twice")
        seen.add(n)
    return names


# ------------------------------------------------------------------------------------- opening


def _frames_for(frames, drive) -> list[int]:
    from kitti_io.extract import check_frames

    from .inputs import parse_frames

    if frames is None or isinstance(frames, str):
        return parse_frames(frames, drive)
    out = [int(f) for f in frames]
    check_frames(drive, out)
    return out


def open_sequences(names: list[str], kitti_root=None, frames=None) -> list[tuple[str, object, list[int], float, float]]:
    """Open every sequence and choose its frames before any is run (bad input fails early).

    Args:
        names: from :func:`parse_sequences`.
        kitti_root: ``--kitti-root`` (None: ``$KITTI_ROOT``; sim drives without a root are made in the
            simulation cache on first use).
        frames: the ``--frames`` text (``'A-B'``, parsed per sequence), a list of frames, or None (every
            frame with a scan); the same for every sequence.

    Returns:
        one ``(name, drive, frames, open_seconds, peak_rss_growth_mb)`` per sequence, in order.
    """
    from kitti_io.sequences import open_sequence

    from .timing import peak_rss_mb

    out = []
    for name in names:
        t, m = time.perf_counter(), peak_rss_mb()
        from kitti_io.sim import ensure_sim_drive  # a sim_NN name: made in the cache on first use
        drive = open_sequence(name, kitti_root, make_sim=ensure_sim_drive)
        fr = _frames_for(frames, drive)
        out.append((name, drive, fr, time.perf_counter() - t, peak_rss_mb() - m))
    return out


def _prepare_multi_out(out: Path, kind: str, names: list[str]) -> None:
    """Claim ``out`` for a run of ``kind`` over several sequences (:func:`harness.run_folder.check_run_folder`,
    kind ``'<kind> (several sequences)'``) and write its manifest ``sequences.json``."""
    check_run_folder(out, kind + SEVERAL)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / MULTI_MANIFEST, {"kind": kind, "sequences": names})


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
        tables: seq -> pairs table (:data:`harness.registration.PAIR_COLUMNS`).

    Returns:
        ``{"per_sequence": {seq: summarize(pairs)}, "overall": summarize(all pairs pooled),
        "table": rows}``: the overall pair counts are sums, its means and medians are those of the
        pooled per-pair errors (:func:`harness.registration.summarize` on the concatenated rows), and its
        intervals resample the tracks of all sequences with the labels ``"seq/track_id"``, so that equal
        track ids of different sequences stay different tracks.
    """
    from .registration import PAIR_COLUMNS, summarize

    per = {seq: summarize(p) for seq, p in tables.items()}
    pooled = pd.concat([p.assign(seq=seq) for seq, p in tables.items()], ignore_index=True) if tables else \
        pd.DataFrame(columns=[*PAIR_COLUMNS, "seq"])
    overall = summarize(pooled, groups=pooled_track_labels(pooled))
    overall["statistics"]["groups"] = "seq/track_id"
    rows = [_reg_row(seq, s) for seq, s in per.items()] + [_reg_row("all (pooled)", overall)]
    return {"per_sequence": per, "overall": overall, "table": rows}


def pooled_track_labels(pooled: pd.DataFrame) -> list[str]:
    """``"seq/track_id"`` of every row of pooled pairs tables (columns ``seq`` and ``track_id``)."""
    return [f"{s}/{t}" for s, t in zip(pooled["seq"], pooled["track_id"])]


def _reg_row(label: str, s: dict) -> dict:
    from .report import error_columns

    return {"sequence": label, "pairs": s["pairs"], "registered": s["registered"], "not registered": s["not_registered"],
            **error_columns(s)}


@guarded("registration" + SEVERAL)
def run_registration_sequences(names: list[str], out: str | Path, config=None, model=None, frames=None,
                               workers: int = 1, progress: bool | None = None, cache_dir: str | Path | None = None,
                               figures: bool = True, argv: list[str] | None = None,
                               kitti_root: str | Path | None = None, on_pair_done=None, timer=None,
                               executor=None) -> MultiResult:
    """Register every sequence of ``names`` into ``out/<seq>/`` and write the pooled summary into ``out``.

    Args:
        names: two or more sequence names (:func:`parse_sequences`); one works too (into ``out/<seq>/``).
        out: output folder; holds ``sequences.json`` (the kind of run and its sequences), ``summary.json``,
            ``summary.md``, ``timings.json`` and one folder per sequence.
        config: :class:`harness.registration.RegistrationConfig` (default settings when None).
        model: as :func:`harness.registration.run_registration`; a network is loaded once for all.
        frames: ``--frames`` text (``'A-B'``), a frame list, or None; the same for every sequence.
        workers: ICP processes; one pool (:func:`harness.registration.make_executor`) serves all sequences.
        executor: a :class:`harness.executor.Executor` for every sequence's ICP instead of that pool (e.g. a
            Dask cluster, ``--scheduler``); left open.
        progress, figures, argv, kitti_root: as :func:`~harness.registration.run_registration`.
        cache_dir: a completion cache shared by all sequences (default: each ``out/<seq>/completions``).
        on_pair_done: passed to each sequence's run (a test hook).
        timer: a :class:`harness.timing.StageTimer` for the whole run (default a new one).

    Returns:
        :class:`MultiResult` (``timings`` = ``out/timings.json``: stages summed over the sequences run now,
        the one-off model load under ``complete``, the pooled summary under ``write``; per sequence
        under ``sequences``).

    Raises:
        DataError: bad names, frames, weights or output folder (before any sequence runs), or bad data.
    """
    from kitti_io.provenance import provenance

    from . import registration as reg
    from .completions import completer_for
    from .executor import describe_executor
    from .timing import StageTimer, write_timings

    timer = timer if timer is not None else StageTimer()
    config = config or reg.RegistrationConfig()
    out = Path(out)
    if workers < 1:
        raise DataError(None, f"--workers must be >= 1, got {workers}")
    if not names:
        raise DataError(None, "no sequences to run")
    with timer.stage("complete"):
        completer = completer_for(config, model)
    opened = open_sequences(names, kitti_root, frames)
    _prepare_multi_out(out, "registration", names)
    network = completer if config.model != "template" else None

    per_timings: dict[str, dict] = {}
    skipped: list[str] = []
    owned = reg.make_executor(workers) if executor is None and workers > 1 else None
    executor = executor if executor is not None else owned
    try:
        for name, drive, fr, open_s, open_mb in opened:
            seq_out = out / name
            if reg.registration_finished(seq_out, reg.run_settings(drive, fr, config, completer)):
                skipped.append(name)
                per_timings[name] = {"skipped": "finished by an earlier run with the same settings"}
                timer.add("load", open_s, open_mb, before=False)
                continue
            t = StageTimer()
            t.add("load", open_s, open_mb)
            res = reg.run_registration(drive, seq_out, config, model=network, frames=fr, workers=workers,
                                       progress=progress, cache_dir=cache_dir, figures=figures,
                                       on_pair_done=on_pair_done, argv=argv, kitti_root=kitti_root,
                                       executor=executor, timer=t)
            per_timings[name] = res.timings
            timer.merge(res.timings)
    finally:
        if owned is not None:
            with timer.stage("icp"):  # the workers' exit belongs to ICP
                owned.close()

    with timer.stage("write"):
        tables = {name: reg.read_pairs(out / name / "pairs.csv") for name in names}
        combined = combine_registration(tables)
        run_config = {"sequences": names, "frames": frames if frames is None or isinstance(frames, str) else
                      [int(f) for f in frames], **config.to_dict(), "completer": completer.name,
                      "completer_sha256": completer.fingerprint, "workers": workers,
                      "executor": describe_executor(executor, workers),
                      "kitti_root": None if kitti_root is None else str(kitti_root),
                      "cache_dir": None if cache_dir is None else str(cache_dir)}
        prov = provenance(run_config, argv)
        summary = {"kind": "registration", "sequences": names, "skipped": skipped, **combined,
                   "model": config.model, "box_source": config.box_source.settings(),
                   "box_source_description": config.box_source.describe(),
                   "weights": {"name": completer.info.get("name"), "path": completer.info.get("path"),
                               "sha256": completer.fingerprint},
                   "provenance": prov}
        write_json(out / "summary.json", summary)
        _write_registration_md(out, summary, timer.result(), per_timings)
    timings = {**timer.result(), "sequences": per_timings, "workers": workers,
               "executor": describe_executor(executor, workers),
               "pairs": combined["overall"]["pairs"]}
    write_timings(out, timings)
    return MultiResult(names, tables, summary, skipped, out, timings)


def _icp_words(cfg: dict) -> str:
    from .icp import describe_icp

    return describe_icp(cfg.get("icp", "open3d"), cfg.get("icp_method", "point_to_point"))


def _write_registration_md(out: Path, summary: dict, timings: dict, per_timings: dict) -> None:
    from kitti_io.provenance import provenance_markdown

    from .report import box_caveat, correspondence_section, markdown_table, not_registered_section, statistics_section
    from .timing import STAGES, timings_markdown

    names = summary["sequences"]
    cfg = summary["provenance"]["config"]
    w = summary["weights"]
    md = [f"# Registration over {len(names)} sequences: {', '.join(names)}", "",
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
    from .completeness import quantile_table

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
def run_completeness_sequences(names: list[str], out: str | Path, config=None, model=None, frames=None,
                               progress: bool | None = None, cache_dir: str | Path | None = None,
                               figures: bool = True, argv: list[str] | None = None,
                               kitti_root: str | Path | None = None) -> MultiResult:
    """``harness completeness`` over several sequences: each into ``out/<seq>/``, pooled summary in ``out``.

    As :func:`run_registration_sequences` (same ``names``, ``frames``, ``cache_dir`` rules); a sequence whose
    folder holds a finished run with the same settings is read back, not run again. ``out/summary.json``:
    ``per_sequence`` and ``overall`` (count, mean, quantiles of R_o over every crop pooled), ``table``.
    """
    from kitti_io.provenance import provenance, provenance_markdown

    from .completeness import CompletenessConfig, completeness_settings, run_completeness
    from .completions import completer_for
    from .report import markdown_table

    config = config or CompletenessConfig()
    out = Path(out)
    if not names:
        raise DataError(None, "no sequences to run")
    completer = completer_for(config, model)
    opened = open_sequences(names, kitti_root, frames)
    _prepare_multi_out(out, "completeness", names)
    network = completer if config.model != "template" else None
    skipped = []
    for name, drive, fr, _, _ in opened:
        seq_out = out / name
        if _completeness_finished(seq_out, completeness_settings(drive, fr, config, completer)):
            skipped.append(name)
            continue
        run_completeness(drive, seq_out, config, model=network, frames=fr, progress=progress, cache_dir=cache_dir,
                         figures=figures, argv=argv, kitti_root=kitti_root)
    tables = {}
    for name in names:
        path = out / name / "completeness.csv"
        try:
            tables[name] = pd.read_csv(path)
        except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as e:
            raise DataError(path, f"cannot read the completeness table ({e})") from None
    combined = combine_completeness(tables)
    run_config = {"sequences": names, "frames": frames if frames is None or isinstance(frames, str) else
                  [int(f) for f in frames], **config.to_dict(), "completer": completer.name,
                  "completer_sha256": completer.fingerprint,
                  "kitti_root": None if kitti_root is None else str(kitti_root),
                  "cache_dir": None if cache_dir is None else str(cache_dir)}
    prov = provenance(run_config, argv)
    summary = {"kind": "completeness", "sequences": names, "skipped": skipped, **combined,
               "model": config.model, "box_source": config.box_source.settings(),
               "weights": {"name": completer.info.get("name"), "sha256": completer.fingerprint}, "provenance": prov}
    write_json(out / "summary.json", summary)
    md = [f"# Completeness (overlap ratio) over {len(names)} sequences: {', '.join(names)}", "",
          f"R_o = S_p / S_c of every crop, per sequence in `<seq>/completeness.md`; completions: {config.model} "
          f"({completer.info.get('name')}) in {config.box_source.describe()}; frames `{run_config['frames'] or 'all'}` "
          "of every sequence. The last row pools the crops of every sequence (counts summed, statistics over all "
          "measured crops together, not means of the per-sequence numbers).", "",
          markdown_table(pd.DataFrame(combined["table"]), 3), ""]
    if skipped:
        md += [f"Finished by an earlier run and read back, not run again: {', '.join(skipped)}.", ""]
    md.append(provenance_markdown({**prov, "config": {}}))
    write_text(out / "summary.md", "\n".join(md) + "\n")
    return MultiResult(names, tables, summary, skipped, out)
