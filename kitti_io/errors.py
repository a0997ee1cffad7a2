"""The one error type that kitti_io raises for bad input.

Every reader raises :class:`DataError` with the offending path and a short reason, so that the CLIs
can print one line (``error: <path>: <reason>``) and exit with code 2 instead of a traceback.
"""
from __future__ import annotations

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


def run_command(command, args, interrupted: str) -> int:
    """Run a CLI command function with the project's error convention.

    ``DataError`` -> one line ``error: <path>: <reason>`` on stderr and exit code 2 (the traceback
    instead when ``args.debug``); Ctrl-C -> ``interrupted`` on stderr and exit code 130.
    """
    import sys

    try:
        return command()
    except DataError as e:
        if getattr(args, "debug", False):
            raise
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(interrupted, file=sys.stderr)
        return 130
