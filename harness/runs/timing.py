"""Wall time and peak resident memory of the stages of a harness run (``OUT/timings.json``).

A ``harness registration`` run goes through four stages, timed by :class:`StageTimer`:

- ``load``: opening the sequence and cutting the crops of its frames (:func:`harness.inputs.crops.load_crops`);
- ``complete``: making the completer (reading the weights) and completing the crops (network or
  template, through the on-disk cache);
- ``icp``: registering the pairs (in this process or in the worker pool, spawning it included);
- ``write``: ``pairs.csv``, ``examples.csv``, the figures and the summaries.

For each stage ``timings.json`` holds ``wall_s`` (seconds, summed when a stage runs several times, e.g.
once per sequence), ``peak_rss_mb`` (the process's resident-memory high-water mark at the end of the
stage, :func:`peak_rss_mb`: the peak *so far*, so it never decreases from one stage to the next),
``peak_rss_growth_mb`` (how much that high-water mark rose during the stage: a stage with 0 did not set
a new peak) and, for ``icp``, ``workers_peak_rss_mb`` (the largest high-water mark that a worker process
reported after one of its pairs; in-process ICP reports this process). The run's ``total_s`` is its
wall time from start to end; the stages run one after the other, so their wall times add up to at most
the total (the rest is set-up: output folder, provenance). ``children_peak_rss_mb`` is
``getrusage(RUSAGE_CHILDREN).ru_maxrss``, kept for reference only: the largest ``ru_maxrss`` among ended
child processes, git for the provenance included, and inflated by the fork artefact below.

The high-water mark is ``VmHWM`` of ``/proc/self/status`` on Linux and ``getrusage(RUSAGE_SELF)
.ru_maxrss`` elsewhere. On Linux ``ru_maxrss`` survives ``fork`` + ``exec``: a process started from a
big parent (a spawned ICP worker, a harness run started by a bench script) reports at least the
parent's size at the fork, whatever it uses itself; ``VmHWM`` belongs to the process's own memory map.

Cheap by design: two ``perf_counter`` calls and two reads of the high-water mark per stage, no tracing.
:func:`read_timings` reads the file back (for bench scripts); :func:`timings_markdown` renders it.
"""
from __future__ import annotations

import json
import resource
import sys
import time
from contextlib import contextmanager
from pathlib import Path

__all__ = ["STAGES", "StageTimer", "peak_rss_mb", "children_peak_rss_mb", "read_timings", "timings_markdown",
           "write_timings", "TIMINGS"]

STAGES = ("load", "complete", "icp", "write")
TIMINGS = "timings.json"
_STAGE_TEXT = {"load": "loading frames and crops", "complete": "completion (weights and network, or template)",
               "icp": "ICP of the pairs", "write": "writing tables, figures and summaries"}


def _maxrss_mb(who: int) -> float:
    # ru_maxrss is in kilobytes on Linux, in bytes on macOS.
    v = float(resource.getrusage(who).ru_maxrss)
    return v / (1024.0 * 1024.0) if sys.platform == "darwin" else v / 1024.0


def peak_rss_mb() -> float:
    """This process's resident-memory high-water mark so far, MiB.

    ``VmHWM`` of ``/proc/self/status`` where there is one (Linux), else ``getrusage(RUSAGE_SELF).ru_maxrss``
    (see the module notes on why not ``ru_maxrss`` on Linux).
    """
    try:
        with open("/proc/self/status", "rb") as f:
            for line in f:
                if line.startswith(b"VmHWM:"):
                    return float(line.split()[1]) / 1024.0  # kB
    except (OSError, ValueError, IndexError):
        pass
    return _maxrss_mb(resource.RUSAGE_SELF)


def children_peak_rss_mb() -> float:
    """The largest high-water mark among ended, waited-for child processes, MiB (``RUSAGE_CHILDREN``)."""
    return _maxrss_mb(resource.RUSAGE_CHILDREN)


class StageTimer:
    """Accumulates wall time and the memory high-water mark per stage of one run.

    Use ``with timer.stage('load'): ...``; :meth:`add` books a stage measured elsewhere (and counts it in
    the total as well, for time spent before the timer was made); :meth:`merge` adds another timer's
    stages (a sub-run's). :meth:`result` gives the dict written to ``timings.json``.
    """

    def __init__(self) -> None:
        self._t0 = time.perf_counter()
        self._extra_s = 0.0
        self._open: tuple[str, float, float] | None = None
        self.stages: dict[str, dict] = {}

    def _book(self, name: str, wall_s: float, growth_mb: float, peak_mb: float | None = None) -> dict:
        s = self.stages.setdefault(name, {"wall_s": 0.0, "peak_rss_mb": 0.0, "peak_rss_growth_mb": 0.0, "runs": 0})
        s["wall_s"] += max(float(wall_s), 0.0)
        s["peak_rss_mb"] = max(s["peak_rss_mb"], peak_rss_mb() if peak_mb is None else float(peak_mb))
        s["peak_rss_growth_mb"] += max(float(growth_mb), 0.0)
        s["runs"] += 1
        return s

    @contextmanager
    def stage(self, name: str):
        """Time the block as stage ``name`` (added to earlier runs of the same stage)."""
        if self._open is not None:
            raise RuntimeError(f"stage '{name}' started inside stage '{self._open[0]}'")
        t, m = time.perf_counter(), peak_rss_mb()
        self._open = (name, t, m)
        try:
            yield self
        finally:
            self._open = None
            self._book(name, time.perf_counter() - t, peak_rss_mb() - m)

    def add(self, name: str, wall_s: float, growth_mb: float = 0.0, before: bool = True) -> None:
        """Book ``wall_s`` seconds of stage ``name`` measured elsewhere.

        ``before``: the time was spent before this timer existed, so it is added to the total as well;
        False when it lies within the timer's lifetime (then only the stage gets it).
        """
        self._book(name, wall_s, growth_mb)
        if before:
            self._extra_s += max(float(wall_s), 0.0)

    def note_workers_peak(self, mb: float | None) -> None:
        """Record a worker process's reported high-water mark (MiB) under the ``icp`` stage."""
        if mb is None:
            return
        s = self.stages.setdefault("icp", {"wall_s": 0.0, "peak_rss_mb": peak_rss_mb(), "peak_rss_growth_mb": 0.0,
                                           "runs": 0})
        s["workers_peak_rss_mb"] = max(float(s.get("workers_peak_rss_mb", 0.0)), float(mb))

    def merge(self, other: "StageTimer | dict") -> None:
        """Add the stages of another timer (or of its :meth:`result`) to this one; the total is not changed."""
        stages = other.stages if isinstance(other, StageTimer) else other["stages"]
        for name, s in stages.items():
            mine = self.stages.setdefault(name, {"wall_s": 0.0, "peak_rss_mb": 0.0, "peak_rss_growth_mb": 0.0,
                                                 "runs": 0})
            mine["wall_s"] += s["wall_s"]
            mine["peak_rss_mb"] = max(mine["peak_rss_mb"], s["peak_rss_mb"])
            mine["peak_rss_growth_mb"] += s["peak_rss_growth_mb"]
            mine["runs"] += s["runs"]
            if "workers_peak_rss_mb" in s:
                mine["workers_peak_rss_mb"] = max(mine.get("workers_peak_rss_mb", 0.0), s["workers_peak_rss_mb"])

    def elapsed(self) -> float:
        """Seconds since the timer was made, plus the time booked with :meth:`add`."""
        return time.perf_counter() - self._t0 + self._extra_s

    def result(self) -> dict:
        """``{"total_s", "peak_rss_mb", "children_peak_rss_mb", "stages": {name: {...}}, "stage_order"}``.

        Every stage of :data:`STAGES` is present (zeros for one that did not run); a stage still open
        is included with its time so far. Numbers in seconds and MiB, rounded to 4 decimals.
        """
        stages = {k: dict(v) for k, v in self.stages.items()}
        if self._open is not None:
            name, t, m = self._open
            s = stages.setdefault(name, {"wall_s": 0.0, "peak_rss_mb": 0.0, "peak_rss_growth_mb": 0.0, "runs": 0})
            s["wall_s"] += time.perf_counter() - t
            s["peak_rss_mb"] = max(s["peak_rss_mb"], peak_rss_mb())
            s["peak_rss_growth_mb"] += max(peak_rss_mb() - m, 0.0)
            s["runs"] += 1
        for name in STAGES:
            stages.setdefault(name, {"wall_s": 0.0, "peak_rss_mb": 0.0, "peak_rss_growth_mb": 0.0, "runs": 0})
        order = [n for n in STAGES] + [n for n in stages if n not in STAGES]

        def r(v):
            return round(float(v), 4) if isinstance(v, float) else v

        return {"total_s": r(self.elapsed()), "peak_rss_mb": r(peak_rss_mb()),
                "children_peak_rss_mb": r(children_peak_rss_mb()),
                "stages": {n: {k: r(v) for k, v in stages[n].items()} for n in order}, "stage_order": order}


def write_timings(out: str | Path, timings: dict, extra: dict | None = None) -> Path:
    """Write ``timings`` (:meth:`StageTimer.result`, plus ``extra`` keys) as ``out/timings.json`` atomically."""
    from harness.runs.run_folder import write_json

    return write_json(Path(out) / TIMINGS, {**timings, **(extra or {})})


def read_timings(out: str | Path) -> dict:
    """The stage timings of a finished ``harness registration`` run in folder ``out``.

    Returns:
        the content of ``out/timings.json``: ``total_s`` (wall seconds of the run), ``peak_rss_mb`` (the
        main process's high-water mark, MiB), ``children_peak_rss_mb``, ``stages`` ({load, complete,
        icp, write} -> ``wall_s``, ``peak_rss_mb``, ``peak_rss_growth_mb``, ``runs`` and, for icp,
        ``workers_peak_rss_mb``) and, for a multi-sequence run, ``sequences`` (seq -> its own timings,
        or ``{"skipped": reason}``).

    Raises:
        FileNotFoundError: no timings.json in ``out``.
    """
    return json.loads((Path(out) / TIMINGS).read_text())


def timings_markdown(timings: dict) -> list[str]:
    """A small Markdown table of the stages (wall seconds, share of the total, peak memory)."""
    total = float(timings.get("total_s") or 0.0)
    lines = ["| stage | what | wall (s) | share | peak RSS so far (MiB) | rise of the peak (MiB) |",
             "|---|---|---:|---:|---:|---:|"]
    for name in timings.get("stage_order", list(timings["stages"])):
        s = timings["stages"][name]
        share = f"{100 * s['wall_s'] / total:.0f}%" if total > 0 else ""
        lines.append(f"| {name} | {_STAGE_TEXT.get(name, name)} | {s['wall_s']:.2f} | {share} | "
                     f"{s['peak_rss_mb']:.0f} | {s['peak_rss_growth_mb']:.0f} |")
    lines.append(f"| total | the whole run | {total:.2f} | 100% | {timings['peak_rss_mb']:.0f} | |")
    icp = timings["stages"].get("icp", {})
    if icp.get("workers_peak_rss_mb"):
        lines += ["", f"ICP workers' peak RSS: {icp['workers_peak_rss_mb']:.0f} MiB (the largest one reported)."]
    return lines
