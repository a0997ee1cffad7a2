"""One run per output folder at a time: a lock file holding the holder's pid, host and command.

Two identical runs started on the same ``--out`` used to both do all the work (and race on every
file). :func:`run_lock` creates ``<folder>/.lock`` with ``O_CREAT | O_EXCL`` and writes into it the
holder's pid, host and ``what`` (the command it runs, e.g. ``harness registration run``); a second run
finds it and is refused with one line naming the holder: its command, pid and host (a lock written
before the command was recorded is named "another run"). A lock left by a process that no longer exists on
this host (kill -9, a power cut) is stale: it is taken over, and the caller is told so (a note on
stderr), because refusing forever would poison the folder. A lock from another host is never
judged stale: that host may still be running.
"""
from __future__ import annotations

import contextlib
import json
import os
import socket
import sys
from pathlib import Path

from .errors import DataError

__all__ = ["run_lock", "LOCK_NAME"]

LOCK_NAME = ".lock"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def _holder(path: Path) -> dict | None:
    try:
        held = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return held if isinstance(held, dict) else None


def _holder_words(held: dict) -> str:
    """How a refusal names the holder of a lock: its recorded command (``what``), else 'run'."""
    what = held.get("what")
    return what.strip() if isinstance(what, str) and what.strip() else "run"


@contextlib.contextmanager
def run_lock(folder: str | Path, what: str = "run"):
    """Hold ``folder/.lock`` for the block (the folder must exist); remove it at the end.

    Args:
        what: the command taking the lock, recorded in the lock file (``"what"``) so that a refusal of
            another run names it (e.g. ``"harness registration run"``, ``"kitti-io extract"``).

    Raises:
        DataError: another live process on this host, or any process on another host, holds it (the
            refusal names the holder's command, pid and host, not the command refused).
    """
    folder = Path(folder)
    path = folder / LOCK_NAME
    me = {"pid": os.getpid(), "host": socket.gethostname(), "what": str(what)}
    for _ in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            held = _holder(path)
            if held is None:
                # Being written this very moment by the other run, or a cut-off file: judge by age.
                import time
                try:
                    if time.time() - path.stat().st_mtime < 10:
                        raise DataError(folder, "another run is starting in this folder; wait for it or choose "
                                                "another --out")
                except FileNotFoundError:
                    continue
            elif held.get("host") != me["host"] or _alive(int(held.get("pid", -1))):
                raise DataError(folder, f"another {_holder_words(held)} (pid {held.get('pid')} on {held.get('host')}) "
                                        "is writing this folder; wait for it to finish or choose another --out")
            print(f"note: {folder}: taking over a stale lock of pid {None if held is None else held.get('pid')} "
                  f"(no such process)", file=sys.stderr)
            path.unlink(missing_ok=True)
            continue
        except OSError as e:
            raise DataError(folder, f"cannot write the output folder ({e.strerror})") from None
        with os.fdopen(fd, "w") as f:
            json.dump(me, f)
        break
    else:
        raise DataError(folder, f"cannot take the lock of this folder ({path})")
    try:
        yield path
    finally:
        if _holder(path) == me:
            path.unlink(missing_ok=True)
