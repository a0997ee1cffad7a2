"""The run context: where and how a harness run works, apart from what it computes.

Every ``run_*`` function of the harness takes two objects besides its data (docs/design.md, "Runs"):

- a configuration (``RegistrationConfig``, ``CompletenessConfig``, ``ShapeConfig``, ``PoseConfig``,
  ``RobustnessConfig``): the settings that change results. They go into the run's manifest, and a
  re-run into the same folder with other settings is refused;
- a :class:`RunContext`: the output folder, the completion cache, progress display, figures, the
  command line and KITTI root for the provenance, the worker pool or cluster, and the stage timer.
  None of these changes a number in a result (the workers and the executor are checked to give
  byte-identical pairs), so a run continued with another context is the same run.

A plain path works wherever a context is taken (:meth:`RunContext.of`): ``run_registration(drive,
"runs/x", cfg)`` runs with the default context in ``runs/x``. A run that starts sub-runs (the variants of
``--compare``, the sequences of a multi-sequence run) gives each a :meth:`RunContext.sub` of its own:
the same settings in another folder.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from harness.runs.timing import StageTimer

__all__ = ["RunContext", "context_from_args"]


@dataclass(frozen=True)
class RunContext:
    """Where and how one run works (nothing here changes a result).

    Attributes:
        out: the output folder (checked, created and locked by :func:`harness.runs.run_folder.run_folder`).
        cache_dir: the completion cache folder, shareable between runs (None: ``out/completions``,
            :attr:`cache`).
        progress: show progress bars (None: when stderr is a terminal; :func:`kitti_io.progress.progress`).
        figures: write the figures.
        argv: the command line recorded in the provenance (None: ``sys.argv``).
        kitti_root: the KITTI root, recorded in the configuration only (the drive is opened by the caller).
        workers: processes for ICP when no ``executor`` is given (1: in this process).
        executor: a :class:`harness.runs.executor.Executor` (or a ``concurrent.futures`` executor) to run the
            pairs in, left open by the run (:func:`harness.runs.executor.make_executor`: a local pool or a Dask
            cluster); None: a local pool of ``workers`` made for the run.
        timer: the :class:`harness.runs.timing.StageTimer` the stages are booked in (e.g. one that already holds
            the time spent opening the sequence); a new one by default.
        on_pair_done: called with the number of pairs the run has finished, after each is logged (a test
            hook: raising from it simulates an interruption).
    """

    out: Path
    cache_dir: str | Path | None = None  # kept as given, like kitti_root
    progress: bool | None = None
    figures: bool = True
    argv: tuple[str, ...] | None = None
    kitti_root: str | Path | None = None  # kept as given: the provenance records it as typed
    workers: int = 1
    executor: object | None = field(default=None, compare=False)
    timer: StageTimer = field(default_factory=StageTimer, compare=False)
    on_pair_done: Callable[[int], None] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__  # frozen: normalise the paths once, here
        set_(self, "out", Path(self.out))
        if self.argv is not None:
            set_(self, "argv", tuple(self.argv))
        if not isinstance(self.workers, int) or self.workers < 1:
            from kitti_io.errors import DataError

            raise DataError(None, f"--workers must be >= 1, got {self.workers}")

    @classmethod
    def of(cls, ctx: "RunContext | str | Path") -> "RunContext":
        """``ctx`` itself, or the default context of the output folder ``ctx``."""
        return ctx if isinstance(ctx, RunContext) else cls(out=Path(ctx))

    @property
    def cache(self) -> Path:
        """The completion cache folder: ``cache_dir``, else ``out/completions``."""
        return Path(self.cache_dir) if self.cache_dir is not None else self.out / "completions"

    def sub(self, out: str | Path, **changes) -> "RunContext":
        """The same context for a sub-run in ``out`` (a variant, a sequence), with a timer of its own
        unless ``timer`` is given; other ``changes`` as in :func:`dataclasses.replace`."""
        changes.setdefault("timer", StageTimer())
        return dataclasses.replace(self, out=Path(out), **changes)

    def describe_executor(self) -> str:
        """The pool the pairs run in, as the summaries state it (:func:`harness.runs.executor.describe_executor`)."""
        from harness.runs.executor import describe_executor

        return describe_executor(self.executor, self.workers)

    def record(self) -> dict:
        """What the provenance records of the context: ``kitti_root``, ``workers``, ``executor`` and
        ``cache_dir`` (as strings)."""
        return {"kitti_root": None if self.kitti_root is None else str(self.kitti_root), "workers": self.workers,
                "executor": self.describe_executor(), "cache_dir": str(self.cache)}

    def provenance(self, run_config: dict) -> dict:
        """:func:`kitti_io.provenance.provenance` of ``run_config`` and this context's command line."""
        from kitti_io.provenance import provenance

        return provenance(run_config, None if self.argv is None else list(self.argv))


def context_from_args(args, argv: list[str] | None, **more) -> RunContext:
    """The context of a ``harness`` command's common options: ``--out``, and where the command has them
    ``--cache``, ``--quiet``, ``--no-figures`` and ``--kitti-root``; ``argv``: its command line; ``more``:
    other fields (``workers``, ``executor``, ``timer``)."""
    return RunContext(out=args.out, cache_dir=getattr(args, "cache", None),
                      progress=False if getattr(args, "quiet", False) else None,
                      figures=not getattr(args, "no_figures", False), argv=argv,
                      kitti_root=getattr(args, "kitti_root", None), **more)
