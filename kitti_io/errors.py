"""The one error type that kitti_io raises for bad input.

Every reader raises :class:`DataError` with the offending path and a short reason, so that the CLIs
can print one line (``error: <path>: <reason>``) and exit with code 2 instead of a traceback.
:class:`FiniteFloat` is the argparse action of every float option: ``nan``, ``inf`` or no number at all is
refused in the same one line while the command line is parsed. :func:`sigterm_as_interrupt` turns SIGTERM
into :class:`Terminated` (a ``KeyboardInterrupt``), which :func:`run_command` reports like Ctrl-C, exit code 143.
"""
from __future__ import annotations

import argparse
import contextlib
import math
from pathlib import Path


class DataError(Exception):
    """Bad or missing input data.

    Attributes:
        path: the file or folder at fault (``None`` when the problem is not tied to one file).
        reason: what is wrong, one line.
    """

    def __init__(self, path: str | Path | None, reason: str):
        self.path = None if path is None else str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}" if self.path else reason)


class SettingError(ValueError):
    """A bad setting of a configuration object (a ``*Config`` dataclass).

    ``text`` names the settings as ``{}`` fields, filled from ``names``: each a dataclass field name, or
    ``field=option`` where the command-line option is spelled otherwise (``n_points=points``). ``str()``
    spells them as the fields (``unknown icp 'foo'``), :meth:`as_options` as the command-line options they
    come from (``unknown --icp 'foo'``, ``--points must be >= 1``), so a CLI builds its configuration
    directly and its user reads the option that is wrong (:func:`run_command`).
    """

    def __init__(self, text: str, *names: str):
        self.text = text
        self.fields = tuple(n.split("=", 1)[0] for n in names)
        self.options = tuple("--" + n.split("=", 1)[-1].replace("_", "-") for n in names)
        super().__init__(text.format(*self.fields))

    def as_options(self) -> str:
        return self.text.format(*self.options)

    @staticmethod
    def literal(value) -> str:
        """``str(value)`` with its braces doubled, to put a user's value into a ``text`` (a value such as
        ``'{}'`` must not be read as a placeholder)."""
        return str(value).replace("{", "{{").replace("}", "}}")


class FiniteFloat(argparse.Action):
    """The argparse action of every float option: ``add_argument("--noise-xy", action=FiniteFloat, ...)``
    in place of ``type=float`` (the action converts the text, so text that is no number gets the same line).

    A value that is no number or not finite (``nan``, ``inf``, which ``float()`` accepts and which would
    reach ICP or a box as NaN) is refused while the command line is parsed, before any work, as argparse
    refuses a bad option, exit code 2, but in the project's one line, naming the option:
    ``error: --noise-xy must be a finite number, got 'nan'`` (no usage text). Whether a finite value is a
    good one stays the configuration's to say (:class:`SettingError`).
    """

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, finite_float(values, option_string or self.dest, parser))


def finite_float(text, option: str, parser: argparse.ArgumentParser | None = None) -> float:
    """``text`` (a string, or a number argparse made of it) as a finite float; otherwise one line
    ``error: <option> must be a finite number, got '<text>'`` on stderr and exit code 2 (``parser.exit``),
    or, without ``parser``, a :class:`DataError` of that line."""
    try:
        value = float(text)
    except (TypeError, ValueError):
        value = math.nan
    if math.isfinite(value):
        return value
    reason = f"{option} must be a finite number, got '{text}'"
    if parser is None:
        raise DataError(None, reason)
    parser.exit(2, f"error: {reason}\n")


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread by the handler of :func:`sigterm_as_interrupt`. A
    ``KeyboardInterrupt``, so every clean-up that runs on Ctrl-C runs on it too (a worker pool's
    termination, the run lock's release, the partial folder's removal)."""


@contextlib.contextmanager
def sigterm_as_interrupt():
    """For the block, SIGTERM raises :class:`Terminated` in the main thread instead of ending the process
    at once (Python's default, which skips every ``finally``: a pool's worker processes and
    multiprocessing's resource tracker outlived the parent, the lock stayed). It raises once; a second
    SIGTERM while the first one's clean-up runs is ignored. The previous handler is restored after.
    Outside the main thread (where no handler can be set) it does nothing."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    raised = []

    def handler(signum, frame):
        if not raised:  # once: a second SIGTERM must not cut the clean-up of the first short
            raised.append(signum)
            raise Terminated(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run_command(command, args, interrupted: str) -> int:
    """Run a CLI command function with the project's error convention.

    ``DataError`` -> one line ``error: <path>: <reason>`` on stderr and exit code 2 (the traceback
    instead when ``args.debug``); a :class:`SettingError` the same, naming the command-line options;
    Ctrl-C -> ``interrupted`` on stderr and exit code 130; SIGTERM (:class:`Terminated`, where the CLI
    runs its command in :func:`sigterm_as_interrupt`) -> the same line and exit code 143 (128 + 15).
    """
    import sys

    try:
        return command()
    except (DataError, SettingError) as e:
        if getattr(args, "debug", False):
            raise
        print(f"error: {e.as_options() if isinstance(e, SettingError) else e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        print(interrupted, file=sys.stderr)
        return 143 if isinstance(e, Terminated) else 130
