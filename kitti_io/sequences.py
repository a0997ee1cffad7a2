"""Sequence names and the KITTI root.

Names:
  * ``city_00`` .. ``city_27``: the KITTI raw 'City' drives in the official listing order
    (the table is ``kitti_io/data/city_drives.csv``);
  * ``tracking_0000`` .. ``tracking_0020``: KITTI tracking training sequences;
  * a full raw drive name such as ``2011_09_26_drive_0005`` (``_sync`` suffix allowed);
  * ``object`` (every frame) or ``object:A-B`` / ``object:A`` (the ids from A to B, both included, that
    have a scan): the annotated training frames of the KITTI 3D object benchmark
    (:class:`kitti_io.object_frames.ObjectFrames`), single frames with no tracks, so no pairs; they are
    independent, so the ids may be any subset (no gap is a missing scan);
  * ``sim_00`` .. ``sim_99``: simulated drives (:mod:`kitti_io.sim.drive`), stored as raw drive
    ``2099_01_01_drive_00NN`` and made with seed NN. With a root given they are read from it (write them
    there with ``kitti-io simulate --seq sim_NN --out ROOT``); without one, from the simulation cache
    (:func:`sim_cache_root`);
  * ``pcn:DIR``: a folder in PCN's KITTI car layout (``cars/``, ``bboxes/``, ``tracklets/``, as PCN's
    ``process_kitti_raw.py`` and ``harness export`` write it; :class:`kitti_io.pcn_set.PcnCarSet`), DIR
    absolute or relative to the current folder, not under the KITTI root (which it does not need).

This module only reads: it never imports :mod:`kitti_io.sim`. A simulated drive missing from the cache is
made by :func:`kitti_io.sim.ensure_sim_drive` (``kitti-io simulate --seq sim_NN``, or the commands that
do it on first use); :func:`open_sequence` is handed that function as ``make_sim`` by callers that may
simulate, and otherwise refuses a missing drive with the command that makes it.

The KITTI root comes from ``--kitti-root`` or the ``KITTI_ROOT`` environment variable and is laid out as
``<root>/raw/<date>/<date>_drive_<nnnn>_sync/...``, ``<root>/tracking/training/...`` and
``<root>/object/training/...``.
"""
from __future__ import annotations

import csv
import json
import os
import re
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Callable

from .drive import Drive
from .errors import DataError

TRACKING_TRAINING_SEQUENCES = 21
_DRIVE_RE = re.compile(r"^(\d{4}_\d{2}_\d{2})_drive_(\d{4})(_sync)?$")
_TRACKING_RE = re.compile(r"^tracking_(\d{4})$")
_SIM_RE = re.compile(r"^sim_(\d{2})$")
_OBJECT_RE = re.compile(r"^object(?::(\d+)(?:-(\d+))?)?$")
OBJECT_ID_MAX = 999_999  # object-benchmark files are named by 6-digit ids
PCN_PREFIX = "pcn:"
_OBJECT_FORMS = "object, object:A or object:A-B with object ids 0 <= A <= B (e.g. object:0-99)"
SIM_DEFAULT_FRAMES = 100
SIM_DATE = "2099_01_01"  # the raw-drive date of sim_NN (kitti_io.sim.drive writes it)
SIM_MANIFEST = "sim.json"  # written last by the simulator; "complete": true once the drive is whole

ROOT_LAYOUT = ("<root>/raw/<date>/<date>_drive_<nnnn>_sync/, <root>/tracking/training/{velodyne,label_02,calib}/ "
               "and <root>/object/training/{velodyne,label_2,calib}/")


@dataclass(frozen=True)
class SequenceRef:
    """A resolved sequence name: ``kind`` is 'raw' or 'sim' (date, drive set), 'tracking' (tracking_seq set),
    'object' (object_ids: the first and last id, or None for every frame) or 'pcn' (folder: DIR of ``pcn:DIR``,
    as given)."""

    name: str
    kind: str
    date: str | None = None
    drive: int | None = None
    tracking_seq: int | None = None
    object_ids: tuple[int, int] | None = None
    folder: str | None = None


@lru_cache(maxsize=1)
def city_drives() -> dict[str, tuple[str, int]]:
    """``city_NN`` -> (date, drive number), from the packaged table, in listing order."""
    text = resources.files("kitti_io").joinpath("data/city_drives.csv").read_text()
    return {r["name"]: (r["date"], int(r["drive"])) for r in csv.DictReader(text.splitlines())}


def valid_names_hint() -> str:
    return ("city_00..city_27, tracking_0000..tracking_0020, sim_00..sim_99, object or object:A-B "
            "(KITTI object benchmark ids), a raw drive name such as 2011_09_26_drive_0005, or pcn:DIR (a folder in "
            "PCN's KITTI car layout)")


def cache_home(own_variable: str, what: str) -> Path:
    """The folder the project's caches go under when their own variable (``own_variable``, e.g.
    ``VPC_SIM_CACHE``) is not set: ``$XDG_CACHE_HOME``, else ``~/.cache``.

    Raises:
        DataError: ``HOME`` set but empty and no ``XDG_CACHE_HOME`` (``~`` would be ``/``, the cache
            ``/.cache``): one line naming ``what`` (e.g. 'the simulation cache') and the variables to set.
    """
    if os.environ.get("XDG_CACHE_HOME"):
        return Path(os.environ["XDG_CACHE_HOME"])
    if "HOME" in os.environ and not os.environ["HOME"].strip():
        raise DataError(None, f"HOME is empty, so {what} would go to /.cache; set HOME, XDG_CACHE_HOME or "
                              f"{own_variable} (the folder of {what})")
    return Path.home() / ".cache"


def sim_cache_root() -> Path:
    """Where ``sim_NN`` drives are made when no KITTI root is given: ``$VPC_SIM_CACHE``, else
    ``$XDG_CACHE_HOME/vpc-harness/sim`` (default ``~/.cache/vpc-harness/sim``). It is a KITTI root.

    Raises:
        DataError: none of these is set and ``HOME`` is empty (:func:`cache_home`).
    """
    if os.environ.get("VPC_SIM_CACHE"):
        return Path(os.environ["VPC_SIM_CACHE"]).expanduser()
    return cache_home("VPC_SIM_CACHE", "the simulation cache") / "vpc-harness" / "sim"


def parse_sequence(name: str) -> SequenceRef:
    """Resolve a sequence name; DataError listing the valid forms when it is unknown."""
    if name in city_drives():
        date, drive = city_drives()[name]
        return SequenceRef(name, "raw", date=date, drive=drive)
    m = _TRACKING_RE.match(name)
    if m and int(m.group(1)) < TRACKING_TRAINING_SEQUENCES:
        return SequenceRef(name, "tracking", tracking_seq=int(m.group(1)))
    m = _SIM_RE.match(name)
    if m:
        return SequenceRef(name, "sim", date=SIM_DATE, drive=int(m.group(1)))
    m = _DRIVE_RE.match(name)
    if m:
        return SequenceRef(f"{m.group(1)}_drive_{m.group(2)}", "raw", date=m.group(1), drive=int(m.group(2)))
    if name == "object" or name.startswith("object:"):
        return _object_ref(name)
    if name.startswith(PCN_PREFIX):
        folder = name[len(PCN_PREFIX):]
        if not folder.strip():
            raise DataError(None, f"sequence '{name}': give the folder of a PCN KITTI car set, pcn:DIR")
        return SequenceRef(name, "pcn", folder=folder)
    raise DataError(None, f"unknown sequence '{name}'; valid: {valid_names_hint()}")


def _object_ref(name: str) -> SequenceRef:
    """``object`` / ``object:A`` / ``object:A-B`` -> a SequenceRef named ``object``, ``object:A`` or
    ``object:A-B`` (ids without leading zeros; ``object:A-A`` is ``object:A``)."""
    m = _OBJECT_RE.match(name)
    if not m:
        raise DataError(None, f"sequence '{name}': expected {_OBJECT_FORMS}")
    if m.group(1) is None:
        return SequenceRef("object", "object")
    lo = int(m.group(1))
    hi = lo if m.group(2) is None else int(m.group(2))
    if hi < lo:
        raise DataError(None, f"sequence '{name}': the id range runs backwards ({lo} > {hi}); expected {_OBJECT_FORMS}")
    if hi > OBJECT_ID_MAX:
        raise DataError(None, f"sequence '{name}': object ids have at most 6 digits (<= {OBJECT_ID_MAX}), got {hi}")
    return SequenceRef(f"object:{lo}" if lo == hi else f"object:{lo}-{hi}", "object", object_ids=(lo, hi))


def kitti_root(explicit: str | Path | None = None) -> Path:
    """The KITTI root from the argument or ``KITTI_ROOT``; DataError when neither is set or it is absent."""
    value = explicit if explicit is not None else os.environ.get("KITTI_ROOT")
    if not value:
        raise DataError(None, f"KITTI root not set: pass --kitti-root DIR or set KITTI_ROOT (layout: {ROOT_LAYOUT})")
    root = Path(value).expanduser()
    if not root.is_dir():
        raise DataError(root, f"KITTI root is not a folder (layout: {ROOT_LAYOUT})")
    return root


def open_sequence(name: str, root: str | Path | None = None, *,
                  make_sim: Callable[[str], Path] | None = None) -> Drive:
    """Open a sequence by name under the KITTI root (``root`` or ``KITTI_ROOT``); it only reads.

    A ``sim_NN`` name is read from ``root`` when one is given, else from the simulation cache
    (:func:`sim_cache_root`, ``KITTI_ROOT`` is not used for it). A ``pcn:DIR`` name reads DIR (absolute
    or relative to the current folder) and ignores ``root``.

    Args:
        name: a sequence name (:func:`parse_sequence`).
        root: the KITTI root (None: ``KITTI_ROOT``; for ``sim_NN``, the simulation cache).
        make_sim: for a ``sim_NN`` name without ``root``: the function that makes the drive in the cache
            when it is missing or unfinished there and returns the cache (pass
            :func:`kitti_io.sim.ensure_sim_drive`, which says so in one note line first). None: such a
            drive is refused.

    Raises:
        DataError: an unknown name, no KITTI root, a missing or unreadable drive (for ``object``: no
            ``<root>/object/training/velodyne``, or no scan in the ids of ``object:A-B``); for ``sim_NN`` without
            ``root`` and ``make_sim``, a drive not (completely) in the cache, naming the command that
            makes it (``kitti-io simulate --seq sim_NN``).
    """
    from .object_frames import ObjectFrames
    from .raw import RawDrive
    from .tracking import TrackingSequence

    ref = parse_sequence(name)
    if ref.kind == "pcn":
        from .pcn_set import PcnCarSet

        return PcnCarSet(ref.folder, name=ref.name)
    if ref.kind == "sim":
        return RawDrive(_sim_root(ref, root, make_sim) / "raw", ref.date, ref.drive, name=ref.name)
    base = kitti_root(root)
    if ref.kind == "tracking":
        return TrackingSequence(base / "tracking", ref.tracking_seq)
    if ref.kind == "object":
        first, last = ref.object_ids or (None, None)
        return ObjectFrames(base / "object", first, last, name=ref.name)
    return RawDrive(base / "raw", ref.date, ref.drive, name=ref.name)


def sim_drive_dir(root: str | Path, ref: SequenceRef) -> Path:
    """The folder of the simulated drive ``ref`` under the KITTI root ``root``."""
    return Path(root) / "raw" / ref.date / f"{ref.date}_drive_{ref.drive:04d}_sync"


def sim_drive_complete(root: str | Path, ref: SequenceRef) -> bool:
    """Whether the simulated drive ``ref`` is complete under ``root`` (its manifest says so)."""
    try:
        manifest = json.loads((sim_drive_dir(root, ref) / SIM_MANIFEST).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(manifest, dict) and manifest.get("complete") is True


def _sim_root(ref: SequenceRef, root: str | Path | None, make_sim) -> Path:
    """The KITTI root to read the simulated drive ``ref`` from (see :func:`open_sequence`)."""
    if root is not None:
        return kitti_root(root)
    if make_sim is not None:
        return Path(make_sim(ref.name))
    cache = sim_cache_root()
    if not sim_drive_complete(cache, ref):
        state = "holds an unfinished simulation of" if sim_drive_dir(cache, ref).exists() else "does not hold"
        raise DataError(sim_drive_dir(cache, ref), f"the simulation cache {state} {ref.name}; make it with "
                                                   f"`kitti-io simulate --seq {ref.name}`")
    return cache
