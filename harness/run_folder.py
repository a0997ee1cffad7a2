"""The output-folder guard of the resumable commands: a folder holds one run, named by its manifest.

A run writes its settings (those that change its results) as a JSON manifest in its folder. A later
run into the same folder continues it when the settings are equal, and is refused with one line when
they differ, when the folder holds something else, or when it cannot be written, before any work.
"""
from __future__ import annotations

import json
from pathlib import Path

from kitti_io.atomic import atomic_write_json
from kitti_io.errors import DataError

__all__ = ["claim_run_folder"]


def claim_run_folder(out: str | Path, manifest: str, settings: dict, kind: str, make: tuple[str, ...] = ()) -> Path:
    """Create ``out`` (and its subfolders ``make``) or reuse it for a run of ``kind`` with ``settings``;
    write the manifest ``out/manifest``. Returns ``out`` as a Path.

    Raises:
        DataError: ``out`` is a file; it is not empty and holds no manifest; its manifest is unreadable
            or holds other settings (their names are listed); it cannot be written.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise DataError(out, "output path exists and is not a folder")
    path = out / manifest
    if out.is_dir() and any(out.iterdir()):
        if not path.is_file():
            raise DataError(out, f"output folder is not empty and holds no earlier {kind} run; choose another --out")
        try:
            old = json.loads(path.read_text())
        except json.JSONDecodeError:
            raise DataError(path, f"not a readable {kind} manifest; choose another --out") from None
        if old != settings:
            diff = sorted(k for k in set(old) | set(settings) if old.get(k) != settings.get(k))
            raise DataError(path, f"holds a run with other settings ({', '.join(diff)}); choose another --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
        for sub in make:
            (out / sub).mkdir(exist_ok=True)
        atomic_write_json(path, settings)
    except OSError as e:
        raise DataError(out, f"cannot write the output folder ({e.strerror})") from None
    return out
