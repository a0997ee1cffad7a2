"""The one multi-sequence driver (issue 32 step 2): what every ``--seq a,b`` run of a protocol does around its
single-sequence run.

:func:`run_sequences` opens every sequence and checks its frames before any runs, checks each drive
(``check``, e.g. that it has tracks), claims the output folder for ``'<kind> (several sequences)'`` with its
manifest ``sequences.json`` (:func:`prepare_multi_out`), optionally makes one ICP executor for all sequences,
then runs each sequence into ``OUT/<seq>/`` with ``ctx.sub`` — or, where ``finished`` says an earlier run with the
same settings is already there, leaves it and names it as skipped. Pooling the sequences and writing the pooled
report stay with each protocol (``multi.py`` for registration and completeness, ``shape.py``, ``pose.py``,
``export_pcn.py``): they are what differ.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from harness.runs.executor import make_executor
from harness.runs.run_context import RunContext
from harness.runs.run_folder import MULTI_MANIFEST, SEVERAL, check_run_folder, write_json
from harness.runs.sequence_list import open_sequences
from kitti_io.errors import DataError

__all__ = ["OpenedSequence", "SequenceRuns", "prepare_multi_out", "run_sequences"]


def prepare_multi_out(out: Path, kind: str, names: list[str]) -> None:
    """Claim ``out`` for a run of ``kind`` over several sequences (:func:`harness.runs.run_folder.check_run_folder`,
    kind ``'<kind> (several sequences)'``) and write its manifest ``sequences.json``."""
    check_run_folder(out, kind + SEVERAL)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / MULTI_MANIFEST, {"kind": kind, "sequences": names})


@dataclass(frozen=True)
class OpenedSequence:
    """One sequence opened before any runs: its ``name``, ``drive``, chosen ``frames``, and what opening it cost
    (``open_s`` seconds, ``open_mb`` growth of the peak RSS)."""

    name: str
    drive: object
    frames: list[int]
    open_s: float
    open_mb: float


@dataclass
class SequenceRuns:
    """What :func:`run_sequences` did: ``results`` (name -> what ``run_one`` returned, for the sequences run now,
    in order), ``skipped`` (names left as finished by an earlier run), ``opened`` (every sequence), ``ctx`` (the
    run context the sequences ran under: with the shared executor where one was made)."""

    results: dict[str, object]
    skipped: list[str]
    opened: list[OpenedSequence]
    ctx: RunContext

    def rows_and_summaries(self):
        """For results with ``rows`` and ``summary`` (shape, pose): every sequence's rows concatenated in order, and
        each one's summary by name."""
        import pandas as pd

        return (pd.concat([r.rows for r in self.results.values()], ignore_index=True),
                {name: r.summary for name, r in self.results.items()})


def run_sequences(kind: str, names: list[str], ctx: RunContext, frames,
                  run_one: Callable[[OpenedSequence, RunContext], object], *,
                  check: Callable[[object], None] | None = None,
                  finished: Callable[[OpenedSequence, Path], bool] | None = None,
                  on_skip: Callable[[OpenedSequence], None] | None = None,
                  claim: Callable[[Path, list[str]], None] | None = None,
                  start: Callable[[], None] | None = None,
                  shared_executor: bool = False) -> SequenceRuns:
    """Run ``run_one(sequence, sub_ctx)`` for every sequence of ``names`` into ``ctx.out/<name>/``.

    Args:
        kind: the protocol's folder kind (``'registration'``, ``'pose'``, ...): ``ctx.out`` is claimed for
            ``kind + ' (several sequences)'``.
        names: the sequences (:func:`harness.runs.sequence_list.parse_sequences`); none is refused.
        ctx: the run context; each sequence runs with ``ctx.sub(ctx.out / name)``.
        frames: ``--frames`` text, a frame list, or None: the same for every sequence.
        check: called with every drive before the folder is claimed (a refusal leaves no folder behind).
        finished: ``finished(sequence, folder)`` true leaves that sequence as an earlier run finished it (its
            name goes to ``skipped``, then ``on_skip(sequence)``).
        claim: ``claim(out, names)`` instead of :func:`prepare_multi_out` (``harness export`` keeps its folder).
        start: called once after the folder is claimed, before the first sequence runs.
        shared_executor: make one ICP pool of ``ctx.workers`` processes for every sequence (when ``ctx`` has
            no executor and more than one worker), closed at the end under the ``icp`` stage of ``ctx.timer``.

    Raises:
        DataError: no sequences, a bad name or frames (before anything is claimed), or what ``run_one`` raises.
    """
    if not names:
        raise DataError(None, "no sequences to run")
    opened = [OpenedSequence(*o) for o in open_sequences(names, ctx.kitti_root, frames)]
    if check is not None:
        for s in opened:  # every sequence checked before any runs
            check(s.drive)
    (claim or (lambda out, n: prepare_multi_out(out, kind, n)))(ctx.out, names)
    if start is not None:
        start()
    owned = make_executor(ctx.workers) if shared_executor and ctx.executor is None and ctx.workers > 1 else None
    if owned is not None:
        ctx = dataclasses.replace(ctx, executor=owned)
    results: dict[str, object] = {}
    skipped: list[str] = []
    try:
        for s in opened:
            folder = ctx.out / s.name
            if finished is not None and finished(s, folder):
                skipped.append(s.name)
                if on_skip is not None:
                    on_skip(s)
                continue
            results[s.name] = run_one(s, ctx.sub(folder))
    finally:
        if owned is not None:
            with ctx.timer.stage("icp"):  # the workers' exit belongs to ICP
                owned.close()
    return SequenceRuns(results, skipped, opened, ctx)
