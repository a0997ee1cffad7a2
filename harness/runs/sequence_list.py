"""The ``--seq`` list of the harness commands: names, comma lists and ranges; opening them all at once.

``--seq`` takes one name or several (:func:`parse_sequences`):

- a comma list: ``--seq city_00,city_05,sim_00`` (any names :func:`kitti_io.sequences.parse_sequence`
  knows, raw drive names included);
- ranges ``FIRST..LAST`` over the numbered families ``city_NN``, ``tracking_NNNN`` and ``sim_NN``,
  both ends included; ``LAST`` is a name of the same family or just its number, written with the
  family's digits: ``sim_00..sim_03``, ``city_00..05``, ``tracking_0000..0003``;
- both mixed: ``--seq city_00..02,sim_00``;
- the KITTI object benchmark, ``object`` or ``object:A-B`` (its ids take a dash, not ``..``);
- a PCN KITTI car set, ``pcn:DIR`` (:class:`kitti_io.pcn_set.PcnCarSet`), alone: its name is a path, so it
  takes no comma list (a run of several sequences writes ``OUT/<seq>/``) and ``..`` in DIR is part of the path.

A range that runs backwards, mixes families, has a missing end, numbers of the wrong width or names
past the family's last member, an empty item and a name given twice are refused with a one-line
:class:`~kitti_io.errors.DataError`.

:func:`open_sequences` opens every named sequence and checks its frames before any run starts, timing
each opening for the runs' ``timings.json``.
"""
from __future__ import annotations

import re
import time

from kitti_io.errors import DataError

__all__ = ["RANGE_FAMILIES", "parse_sequences", "open_sequences", "open_one"]

#: family -> digits of its number, for ``FIRST..LAST`` ranges.
RANGE_FAMILIES = {"city": 2, "tracking": 4, "sim": 2}
_FAMILY_NAME = re.compile(r"^(city|tracking|sim)_([0-9]+)$")
_NUMBER = re.compile(r"^[0-9]+$")
_RANGE_HELP = "a range is FIRST..LAST, e.g. sim_00..sim_03, city_00..05 or tracking_0000..0003"


# ------------------------------------------------------------------------------------- --seq parsing


def _expand_range(item: str) -> list[str]:
    from kitti_io.sequences import parse_sequence

    parts = [p.strip() for p in item.split("..")]
    if len(parts) != 2 or not parts[0] or not parts[1]:
        raise DataError(None, f"--seq '{item}': {_RANGE_HELP}")
    first, last = parts
    if first == "object" or first.startswith("object:"):
        raise DataError(None, f"--seq '{item}': object-benchmark ids are a range A-B: object:A-B (e.g. object:0-99)")
    m = _FAMILY_NAME.match(first)
    if not m:
        raise DataError(None, f"--seq '{item}': a range starts at a city_NN, tracking_NNNN or sim_NN name, "
                              f"not '{first}'")
    family, a = m.groups()
    width = RANGE_FAMILIES[family]
    ml = _FAMILY_NAME.match(last)
    if ml:
        if ml.group(1) != family:
            raise DataError(None, f"--seq '{item}': both ends of a range must be {family}_ names, not '{last}'")
        b = ml.group(2)
    elif _NUMBER.match(last):
        b = last
    else:
        raise DataError(None, f"--seq '{item}': the end '{last}' is neither a {family}_ name nor a number; "
                              f"{_RANGE_HELP}")
    for digits in (a, b):
        if len(digits) != width:
            raise DataError(None, f"--seq '{item}': {family} numbers have {width} digits, got '{digits}'")
    lo, hi = int(a), int(b)
    if hi < lo:
        raise DataError(None, f"--seq '{item}': the range runs backwards ({lo} > {hi})")
    names = [f"{family}_{i:0{width}d}" for i in range(lo, hi + 1)]
    for n in names:
        try:
            parse_sequence(n)
        except DataError as e:
            raise DataError(None, f"--seq '{item}': {e.reason}") from None
    return names


def parse_sequences(text: str) -> list[str]:
    """The sequence names of a ``--seq`` value: one name, a comma list, ``FIRST..LAST`` ranges, or a mix.

    Ranges run over the numbered families of :data:`RANGE_FAMILIES` (``city_NN``, ``tracking_NNNN``,
    ``sim_NN``), both ends included; the end is a name of the same family or its bare number with the
    family's digits (``city_00..05`` = city_00, ..., city_05). Names come back normalised by
    :func:`kitti_io.sequences.parse_sequence` (a raw drive's ``_sync`` suffix dropped), in the order given.

    Raises:
        DataError: an empty value or item, a malformed or backwards range, an unknown name, a name
            given twice (two runs would share ``OUT/<seq>/``), or a ``pcn:DIR`` in a comma list.
    """
    from kitti_io.sequences import PCN_PREFIX, parse_sequence

    if text is None or not str(text).strip():
        raise DataError(None, "--seq is empty: give a sequence name, a comma list or a range such as sim_00..sim_03")
    if str(text).strip().startswith(PCN_PREFIX) or f",{PCN_PREFIX}" in str(text).replace(" ", ""):
        item = str(text).strip()
        if "," in item:
            raise DataError(None, f"--seq '{text}': a pcn:DIR set runs alone, not in a comma list (its name is a "
                                  f"folder; a folder name with a comma is not supported)")
        return [parse_sequence(item).name]
    names: list[str] = []
    for raw in str(text).split(","):
        item = raw.strip()
        if not item:
            raise DataError(None, f"--seq '{text}': an empty name between commas")
        if ".." in item:
            names += _expand_range(item)
        else:
            names.append(parse_sequence(item).name)
    seen: set[str] = set()
    for n in names:
        if n in seen:
            raise DataError(None, f"--seq '{text}': sequence '{n}' is named twice")
        seen.add(n)
    return names


# ------------------------------------------------------------------------------------- opening


def _frames_for(frames, drive) -> list[int]:
    from kitti_io.extract import check_frames, parse_frames

    if frames is None or isinstance(frames, str):
        return parse_frames(frames, drive)
    out = [int(f) for f in frames]
    check_frames(drive, out)
    return out


def open_sequences(names: list[str], kitti_root=None, frames=None) -> list[tuple[str, object, list[int], float, float]]:
    """Open every sequence and choose its frames before any is run (bad input fails early).

    Args:
        names: from :func:`parse_sequences`.
        kitti_root: ``--kitti-root`` (None: ``$KITTI_ROOT``; sim drives without a root are made in the
            simulation cache on first use).
        frames: the ``--frames`` text (``'A-B'``, parsed per sequence), a list of frames, or None (every
            frame with a scan); the same for every sequence.

    Returns:
        one ``(name, drive, frames, open_seconds, peak_rss_growth_mb)`` per sequence, in order.
    """
    from harness.runs.timing import peak_rss_mb

    out = []
    for name in names:
        t, m = time.perf_counter(), peak_rss_mb()
        drive, fr = open_one(name, kitti_root, frames)
        out.append((name, drive, fr, time.perf_counter() - t, peak_rss_mb() - m))
    return out


def open_one(name: str, kitti_root=None, frames=None):
    """Open the sequence ``name`` and choose its frames: ``(drive, frames)``.

    A ``sim_NN`` name without a KITTI root is made in the simulation cache on first use
    (:func:`kitti_io.sim.ensure_sim_drive`, which says so); ``frames`` as in :func:`open_sequences`.
    """
    from kitti_io.sequences import open_sequence
    from kitti_io.sim import ensure_sim_drive

    drive = open_sequence(name, kitti_root, make_sim=ensure_sim_drive)
    return drive, _frames_for(frames, drive)
