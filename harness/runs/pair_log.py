"""The registration folder's resume state: the settings manifest and the log of finished pairs.

``registration.json`` holds the settings that change results (:func:`harness.protocols.registration.run_settings`);
a re-run into the same folder with other settings is refused (:func:`harness.runs.run_folder.claim_run_folder`).
``.progress.jsonl`` holds one JSON line per finished pair, in the order they finished, with the pair's
row of ``pairs.csv`` and both ICP estimates (``est_partial``, ``est_complete``: R row-major then t, 12
numbers); a re-run reads it back and registers only the pairs it lacks. A line cut short by an
interruption or a full disk ends the log: the records before it are kept, it and anything after it are
registered again.
"""
from __future__ import annotations

import errno
import json
from pathlib import Path

from harness.runs.run_folder import claim_run_folder, write_json, write_text, writing

__all__ = ["MANIFEST", "PROGRESS", "prepare_registration_folder", "read_pair_log", "registration_finished",
           "PairLog", "with_legacy_settings"]

MANIFEST = "registration.json"
PROGRESS = ".progress.jsonl"

# Manifests written before these settings existed were made with these values.
_LEGACY_SETTINGS = {"icp": "open3d", "icp_method": "point_to_point", "pairs": "adjacent", "protocol": "completed",
                    "stability": False}  # no stability rerun: continued by --no-stability only

PairKey = tuple[int, int, int]  # (track_id, frame_a, frame_b)


def with_legacy_settings(old):
    """A registration manifest read back, with the settings it predates filled in at the values it ran with."""
    if isinstance(old, dict) and "icp_max_dist" in old:
        return {**old, **{k: v for k, v in _LEGACY_SETTINGS.items() if k not in old}}
    return old


def read_pair_log(path: Path, columns: list[str]) -> dict[PairKey, dict]:
    """Rows logged by an earlier run (each with every one of ``columns`` and both estimates); a line cut
    short by an interruption ends the log."""
    done: dict[PairKey, dict] = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                row = json.loads(line)
                key = (int(row["track_id"]), int(row["frame_a"]), int(row["frame_b"]))
                _ = [row[c] for c in columns] + [row["est_partial"], row["est_complete"]]
            except (json.JSONDecodeError, KeyError, TypeError, ValueError):
                break
            done[key] = row
    return done


def prepare_registration_folder(out: Path, settings: dict, columns: list[str]) -> dict[PairKey, dict]:
    """Create or reuse ``out`` for a registration run with ``settings``; return the rows an earlier run
    with the same settings finished (``columns``: those every logged row must have)."""
    path = out / MANIFEST
    try:
        old = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        old = None
    if old is not None and old != settings and with_legacy_settings(old) == settings:
        write_json(path, settings)  # a run from before the icp / pairs settings, with their old values
    claim_run_folder(out, MANIFEST, settings, "registration")
    done = read_pair_log(out / PROGRESS, columns)
    # Rewrite the log with only its complete records, so that new records never follow a cut-off line
    # (atomically: a full disk while rewriting must not lose the records).
    write_text(out / PROGRESS, "".join(json.dumps(row) + "\n" for row in done.values()))
    return done


def registration_finished(out: str | Path, settings: dict) -> bool:
    """True when ``out`` holds a registration run with exactly ``settings``
    (:func:`harness.protocols.registration.run_settings`) that got to its end (``pairs.csv`` and ``summary.json``
    are written last)."""
    out = Path(out)
    try:
        old = with_legacy_settings(json.loads((out / MANIFEST).read_text()))
    except (OSError, json.JSONDecodeError):
        return False
    return old == settings and (out / "pairs.csv").is_file() and (out / "summary.json").is_file()


class PairLog:
    """The pair log of ``out`` opened for appending (a context manager); :meth:`append` writes one
    finished pair's row as one unbuffered line, so nothing is left to flush after a failed write."""

    def __init__(self, out: Path):
        self.path = out / PROGRESS
        with writing(self.path):
            self._file = open(self.path, "ab", buffering=0)

    def append(self, row: dict) -> None:
        line = (json.dumps(row) + "\n").encode()
        with writing(self.path):  # a line cut short by a full disk ends the log (read_pair_log)
            if self._file.write(line) != len(line):
                raise OSError(errno.ENOSPC, "short write")

    def __enter__(self) -> "PairLog":
        return self

    def __exit__(self, *exc) -> None:
        self._file.close()
