"""Atomic file writes: write a temporary file beside the target, then ``os.replace`` it.

A reader (or a resumed run) therefore sees the old file or the new one, never a cut-off one. The
temporary name carries the process id, so two processes writing the same target never share a
temporary file. New code writes through these; older modules still carry their own copies of the
same two lines (issue "One step of architecture" moves them here).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

__all__ = ["atomic_write_text", "atomic_write_json", "atomic_save_npy", "atomic_to_csv"]


def _tmp(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically; returns the path."""
    path = Path(path)
    tmp = _tmp(path)
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def atomic_write_json(path: str | Path, obj, indent: int = 1) -> Path:
    """``obj`` as JSON (non-JSON values through ``str``), atomically."""
    return atomic_write_text(path, json.dumps(obj, indent=indent, default=str))


def atomic_save_npy(path: str | Path, array: np.ndarray) -> Path:
    """``numpy.save`` to ``path`` (which should end in .npy) atomically."""
    path = Path(path)
    tmp = _tmp(path)
    try:
        with open(tmp, "wb") as f:
            np.save(f, np.asarray(array))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def atomic_to_csv(df, path: str | Path) -> Path:
    """A pandas DataFrame to CSV (no index) atomically."""
    path = Path(path)
    tmp = _tmp(path)
    try:
        df.to_csv(tmp, index=False)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
