"""The simulation cache: simulated drives made on first use, as an explicit step before opening.

:func:`kitti_io.sequences.open_sequence` only reads; :func:`ensure_sim_drive` is what makes a ``sim_NN``
drive (``SIM_DEFAULT_FRAMES`` scans, seed NN, as ``kitti-io simulate --seq sim_NN`` makes it) in the
simulation cache (:func:`kitti_io.sequences.sim_cache_root`) or a KITTI root when it is not there yet.
Callers that may simulate on first use either call it before opening or hand it to ``open_sequence``
as ``make_sim``.
"""
from __future__ import annotations

import sys
from pathlib import Path

from ..errors import DataError
from ..sequences import SIM_DEFAULT_FRAMES, parse_sequence, sim_cache_root

__all__ = ["ensure_sim_drive", "SIM_MINUTES", "SIM_MEGABYTES"]

SIM_MINUTES = 3  # about how long a SIM_DEFAULT_FRAMES-scan drive takes on 2 cores
SIM_MEGABYTES = 220  # about its size on disk (170 MB scans, 46 MB true shapes)


def ensure_sim_drive(name: str, root: str | Path | None = None, progress: bool | None = None) -> Path:
    """Make the simulated drive ``name`` unless it is already complete there; returns the KITTI root.

    Before simulating it prints one line to stderr,
    ``note: simulating sim_00 into <root> (first use, about 3 min, ~220 MB)``; an interrupted simulation
    is continued (``note: continuing ...``), and a cached drive of another simulator version is remade.

    Args:
        name: ``sim_00`` .. ``sim_99``.
        root: KITTI root to make it in (None: the simulation cache, :func:`kitti_io.sequences.sim_cache_root`).
        progress: show a progress bar (None: when stderr is a terminal).

    Raises:
        DataError: ``name`` is not a sim_NN name, the folder cannot be written, or it holds a complete
            drive of other settings (``kitti-io simulate --out`` with other ``--scans``/``--seed``).
    """
    from .drive import PARTIAL, drive_dir, drive_is_made, simulate_drive

    ref = parse_sequence(name)
    if ref.kind != "sim":
        raise DataError(None, f"'{name}' is not a simulated drive (sim_00 .. sim_99)")
    cache = root is None
    base = sim_cache_root() if cache else Path(root).expanduser()
    settings = dict(frames=SIM_DEFAULT_FRAMES, seed=ref.drive, date=ref.date, replace_stale=cache)
    if not drive_is_made(base, ref.drive, **settings):
        what = ("continuing the simulation of" if (drive_dir(base, ref.drive, ref.date) / PARTIAL).exists()
                else "simulating")
        print(f"note: {what} {name} into {base} (first use, about {SIM_MINUTES} min, ~{SIM_MEGABYTES} MB)",
              file=sys.stderr)
        simulate_drive(base, ref.drive, progress=progress, **settings)
    return base
