"""Atomic file writes: write a temporary file beside the target, then ``os.replace`` it.

A reader (or a resumed run) therefore sees the old file or the new one, never a cut-off one. The
temporary name carries the process id, so two processes writing the same target never share a
temporary file. Every file the project writes goes through this module: a full disk (ENOSPC) or a
kill mid-write leaves no cut-off file under the target's name, only a removed temporary.

:func:`file_record` and :func:`verify_file` let a resumed run check what it reuses (size and SHA-256
as written in its manifest) and redo what does not verify.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
from pathlib import Path

import numpy as np

__all__ = ["atomic_open", "atomic_write_text", "atomic_write_bytes", "atomic_write_json", "atomic_save_npy",
           "atomic_to_csv", "atomic_savefig", "file_record", "verify_file"]


def _tmp(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "w", **kwargs):
    """``open`` a temporary file beside ``path`` for writing (``mode`` "w" or "wb"); when the block ends
    without an exception the file is flushed, synced and moved onto ``path``; otherwise it is removed
    and ``path`` is left as it was. Errors (ENOSPC included) propagate as OSError."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open writes whole files (mode 'w' or 'wb'), not {mode!r}")
    path = Path(path)
    tmp = _tmp(path)
    try:
        with open(tmp, mode, **kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically; returns the path."""
    path = Path(path)
    with atomic_open(path, "w") as f:
        f.write(text)
    return path


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    path = Path(path)
    with atomic_open(path, "wb") as f:
        f.write(data)
    return path


def atomic_write_json(path: str | Path, obj, indent: int = 1) -> Path:
    """``obj`` as JSON (non-JSON values through ``str``), atomically."""
    return atomic_write_text(path, json.dumps(obj, indent=indent, default=str))


def atomic_save_npy(path: str | Path, array: np.ndarray) -> Path:
    """``numpy.save`` to ``path`` (which should end in .npy) atomically."""
    path = Path(path)
    with atomic_open(path, "wb") as f:
        np.save(f, np.asarray(array))
    return path


def atomic_to_csv(df, path: str | Path) -> Path:
    """A pandas DataFrame to CSV (no index) atomically."""
    path = Path(path)
    with atomic_open(path, "w", newline="") as f:
        df.to_csv(f, index=False)
    return path


def atomic_savefig(fig, path: str | Path, **kwargs) -> Path:
    """A matplotlib Figure's ``savefig`` to ``path`` atomically (the figure is not closed); the format is the
    suffix of ``path`` unless ``format`` is given, as ``savefig`` takes it from a file name, so the bytes are
    those ``fig.savefig(path, **kwargs)`` writes."""
    path = Path(path)
    kwargs.setdefault("format", path.suffix[1:] or None)
    with atomic_open(path, "wb") as f:
        fig.savefig(f, **kwargs)
    return path


def file_record(path: str | Path) -> dict:
    """``{"bytes": size, "sha256": hex digest}`` of a file, for a manifest that a resume verifies."""
    path = Path(path)
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return {"bytes": path.stat().st_size, "sha256": h.hexdigest()}


def verify_file(path: str | Path, record: dict | None) -> bool:
    """Whether ``path`` exists and matches ``record`` (from :func:`file_record`; a record without a
    digest checks the size only). False for a missing file or a missing record."""
    path = Path(path)
    if not record or not path.is_file():
        return False
    if path.stat().st_size != record.get("bytes"):
        return False
    return "sha256" not in record or file_record(path)["sha256"] == record["sha256"]
