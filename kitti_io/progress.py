"""Progress for long work: a tqdm bar on a terminal, a steady log line when output is piped or logged.

tqdm on its own either disables itself without a terminal (``disable=None``) or writes carriage-return
redraws that a log file turns into one endless line. A run of ``make demo`` (minutes) piped into a log
was therefore silent. :func:`progress` returns a tqdm object in both cases; without a terminal it is a
subclass that prints one whole line (stage, done/total, rate, elapsed, ETA) every ``interval`` seconds
and at the end (nothing for work shorter than one interval), so the callers keep tqdm's interface (iteration, ``update``, ``set_postfix``, ``close``).

``progress=None`` (auto, the CLIs' default): a bar on a terminal, log lines otherwise; ``False``:
nothing; ``True``: a bar. The interval defaults to 30 s and can be set with ``VPC_PROGRESS_SECONDS``.
"""  # noqa: E501
from __future__ import annotations

import os
import sys

from tqdm import tqdm

__all__ = ["progress", "LogLineProgress", "DEFAULT_INTERVAL_S"]

DEFAULT_INTERVAL_S = 30.0
_LINE = ("{desc}: {n_fmt}/{total_fmt} {unit} ({percentage:.0f}%), {rate_fmt}, elapsed {elapsed}, ETA "
         "{remaining}{postfix}")
_LINE_NO_TOTAL = "{desc}: {n_fmt} {unit}, {rate_fmt}, elapsed {elapsed}{postfix}"


class LogLineProgress(tqdm):
    """tqdm that writes whole lines (no redraws) every ``mininterval`` seconds, and a last line when it
    closes. Work shorter than one interval prints nothing, so short commands keep a clean stderr.
    Made by :func:`progress` when stderr is not a terminal."""

    def __init__(self, *args, file=None, **kwargs):
        self._printed_n = None
        self._closing = False
        super().__init__(*args, file=_WholeLines(sys.stderr if file is None else file), **kwargs)

    def close(self):
        self._closing = True
        super().close()

    def display(self, msg=None, pos=None):
        # tqdm calls display on creation, on each refresh past mininterval, and on close.
        if self._closing:
            if self._printed_n is None or self._printed_n == self.n:
                return True
        elif (getattr(self, "start_t", None) is None or self._time() - self.start_t < self.mininterval
              or self._printed_n == self.n):
            return True
        self._printed_n = self.n
        self.fp.write(self.__str__() + "\n")
        self.fp.flush()
        return True


class _WholeLines:
    """A stream that passes on whole lines only: tqdm's own bare newlines and carriage returns (its
    redraw and close sequences) are dropped."""

    def __init__(self, fp):
        self.fp = fp

    def write(self, s: str) -> int:
        if s.strip("\r\n"):
            self.fp.write(s)
        return len(s)

    def flush(self) -> None:
        self.fp.flush()


def _interval() -> float:
    try:
        return max(0.1, float(os.environ.get("VPC_PROGRESS_SECONDS", DEFAULT_INTERVAL_S)))
    except ValueError:
        return DEFAULT_INTERVAL_S


def progress(iterable=None, *, progress: bool | None = None, desc: str = "", unit: str = "it", total=None,
             initial: int = 0, file=None, **kwargs) -> tqdm:
    """A progress object over ``iterable`` (or for ``total`` manual updates), as the module doc says.

    Args:
        iterable: what to iterate over, or None for ``update``-driven use.
        progress: None (auto), False (silent) or True (a bar).
        desc, unit, total, initial: as for tqdm.
        file: where to write (default sys.stderr).
        kwargs: other tqdm arguments (e.g. ``disable=True`` to silence one rank).
    """
    file = sys.stderr if file is None else file
    if progress is False or kwargs.pop("disable", False) is True:
        return tqdm(iterable, total=total, initial=initial, desc=desc, unit=unit, disable=True, **kwargs)
    tty = bool(getattr(file, "isatty", lambda: False)())
    if progress is True or tty:
        return tqdm(iterable, total=total, initial=initial, desc=desc, unit=unit, file=file, **kwargs)
    n = total if total is not None else (len(iterable) if hasattr(iterable, "__len__") else None)
    fmt = _LINE if n else _LINE_NO_TOTAL
    interval = _interval()
    return LogLineProgress(iterable, total=total, initial=initial, desc=desc, unit=unit, file=file,
                           mininterval=interval, maxinterval=interval, bar_format=fmt, dynamic_ncols=False, **kwargs)
