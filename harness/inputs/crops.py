"""The crops and pairs a harness run works on, read through kitti_io.

With a box source that cuts crops of its own (``cuts_crops``: ``detected``, :mod:`harness.inputs.detection`) a crop is
not the set of points in its labelled box: it is the cleaned cluster a pipeline would have found in a detector's
region, and the box its completion is made in is fitted to that cluster. Every other source keeps the labelled
crops. The source itself cuts the crops (:meth:`harness.inputs.box_sources.BoxSource.frame_crops`) and makes each box
(:meth:`harness.inputs.box_sources.BoxSource.completion_box`).
Either way ``Crop.box`` stays the labelled box: it gives the ground-truth motion and the errors.

A drive of single annotated frames (the KITTI object benchmark, :class:`kitti_io.object_frames.ObjectFrames`)
gives crops but no pairs; :func:`require_tracks` refuses it for the commands that need pairs.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass, field

import pandas as pd

from harness.inputs.box_sources import BoxSource
from kitti_io.boxes import Box
from kitti_io.crops import DEFAULT_CLASSES, Crop, make_pairs
from kitti_io.drive import Drive
from kitti_io.extract import parse_frames
from kitti_io.progress import progress as progress_bar

__all__ = ["CropSet", "load_crops", "parse_frames", "require_pairs", "require_tracks"]


@dataclass
class CropSet:
    """Every crop of the chosen frames and classes, and the pairs among them.

    Attributes:
        crops: (frame, track_id) -> :class:`kitti_io.crops.Crop` (points (N, 4), velodyne frame; with a
            source that cuts its own crops, ``detected``, the cleaned cluster, else the points in the labelled box).
        table: one row per crop (``kitti_io.crops.CROP_COLUMNS``), sorted by frame, track_id.
        pairs: ``track_id, frame_a, frame_b`` (kitti_io.crops.make_pairs), sorted by track, frame_a.
        frames: the frames read.
        detections: (frame, track_id) -> :class:`harness.inputs.detection.Detection`, only when the crops were
            cut by a source of their own (``detected``; empty otherwise).
        box_source: the source the crops were cut by (None: labelled crops).
        source_boxes: the boxes a source makes for the whole set at once (``tracked``, whose boxes need their
            tracks): its settings as sorted JSON -> (frame, track_id) -> box; filled on first use.
    """

    crops: dict[tuple[int, int], Crop]
    table: pd.DataFrame
    pairs: pd.DataFrame
    frames: list[int]
    detections: dict = field(default_factory=dict)
    box_source: object = None
    source_boxes: dict = field(default_factory=dict)

    def completion_box(self, key: tuple[int, int], box_source) -> Box:
        """The box crop ``key`` = (frame, track_id) is completed in under ``box_source``
        (:meth:`harness.inputs.box_sources.BoxSource.completion_box`).

        ``detected`` takes the box fitted at cutting time (the crops must have been cut with it);
        the other sources derive it from the crop (:meth:`harness.inputs.box_sources.BoxSource.box_for`).
        """
        return box_source.completion_box(self, key)


def require_tracks(drive: Drive, command: str = "registration") -> None:
    """Refuse, for ``command``, a drive without tracks: the KITTI object benchmark's single frames.

    Raises:
        kitti_io.errors.DataError: one line naming the drive's folder, saying that ``command`` needs
            tracks (pairs of frames) and that the object benchmark has none.
    """
    from kitti_io.errors import DataError
    from kitti_io.object_frames import ObjectFrames

    if isinstance(drive, ObjectFrames):
        raise DataError(drive.root, f"{command} needs tracks (pairs of frames of one vehicle), and {drive.name}, "
                                    "the KITTI object benchmark, has none: its frames are single annotated scans; "
                                    "run harness completeness or harness shape on it")


def _frames_text(frames: list[int]) -> str:
    """'frames 3-9 (7 frames)', 'frame 4 (1 frame)'; 'frames 0-5, 1206 (7 frames)' where there are gaps."""
    from kitti_io.extract import frame_runs

    if not frames:
        return "no frames"
    if len(frames) == 1:
        return f"frame {frames[0]} (1 frame)"
    return f"frames {frame_runs(sorted(frames))} ({len(frames)} frames)"


def _tracks_text(types: dict[str, set[int]]) -> str:
    """{'Car': {1, 2}, 'Van': {3}} -> 'Car (2 tracks), Van (1 track)'."""
    return ", ".join(f"{k} ({len(v)} track{'' if len(v) == 1 else 's'})" for k, v in sorted(types.items()))


def require_pairs(crop_set: CropSet, interval: int, drive: Drive) -> None:
    """Refuse a crop set without pairs, for the commands that register pairs: a one-frame range, an
    ``interval`` longer than the range, or tracks that are never in two frames ``interval`` apart.

    Raises:
        kitti_io.errors.DataError: one line naming the drive's folder and what the range holds (its
            frames, and its classes with their track counts).
    """
    from kitti_io.errors import DataError

    if len(crop_set.pairs):
        return
    frames = sorted(crop_set.frames)
    types: dict[str, set[int]] = {}
    for c in crop_set.crops.values():
        types.setdefault(c.type, set()).add(c.track_id)
    held = _tracks_text(types) or "no object of the classes asked for"
    if len(frames) < 2:
        why = "a pair needs two frames; pass --frames A-B with B > A"
    elif interval > frames[-1] - frames[0]:
        why = f"--interval {interval} is longer than the range; give at most {frames[-1] - frames[0]}"
    else:
        hints = (["a smaller --interval"] if interval > 1 else []) + \
            (["a wider --frames range"] if frames != drive.frames else [])
        why = (f"no track is in two frames {interval} apart" if interval > 1
               else "no track is in two frames in a row") + \
            (f"; {' or '.join(hints)} may give pairs" if hints else "")
    raise DataError(drive.root, f"no pairs to register in {_frames_text(frames)} of {drive.name}, which hold {held}: "
                                f"{why}")


def load_crops(drive: Drive, frames: list[int] | None = None, classes: tuple[str, ...] = DEFAULT_CLASSES,
               interval: int = 1, progress: bool | None = None, box_source=None, pairs: str = "adjacent",
               notes: bool = True) -> CropSet:
    """Cut the crops of ``frames`` (default: every frame with a scan) and pair them.

    Args:
        box_source: a :class:`harness.inputs.box_sources.BoxSource`, which cuts the crops
            (:meth:`~harness.inputs.box_sources.BoxSource.frame_crops`): with ``detected`` the clusters of
            :func:`harness.inputs.detection.detect_frame` (other sources, or None: labelled crops).
        pairs: 'adjacent' (frame_b = frame_a + interval) or 'first' (every crop of a track against the
            track's first crop, the published script's pairing; :func:`kitti_io.crops.make_pairs`).
        notes: say on stderr how many points with NaN/inf coordinates were dropped from the scans
            (:func:`kitti_io.extract.nonfinite_note`; False for a second read of the same frames).

    Raises:
        kitti_io.errors.DataError: from the readers (missing scans, bad labels), or when the drive has
            labelled objects but ``frames`` hold none of ``classes`` (the message lists the classes,
            with their track counts, that the frames and the drive hold).
        ValueError: interval < 1.
    """
    from kitti_io.crops import CROP_COLUMNS

    source = BoxSource() if box_source is None else box_source  # gt: the points in the labelled boxes
    frames = parse_frames(None, drive) if frames is None else list(frames)
    crops: dict[tuple[int, int], Crop] = {}
    detections: dict = {}
    for f in progress_bar(frames, desc=f"crops {drive.name}", unit="frame", progress=progress):
        for c, d in source.frame_crops(drive, f, classes):
            crops[(c.frame, c.track_id)] = c
            if d is not None:
                detections[(c.frame, c.track_id)] = d
    if notes:
        from kitti_io.extract import nonfinite_note

        note = nonfinite_note(drive, {f: drive.nonfinite_points[f] for f in frames if f in drive.nonfinite_points})
        if note:
            print(note, file=sys.stderr)
    if not crops:
        _require_classes(drive, frames, classes)
    table = pd.DataFrame([c.row() for c in crops.values()], columns=CROP_COLUMNS)
    table = table.sort_values(["frame", "track_id"]).reset_index(drop=True)
    pair_table = make_pairs(table, interval, mode=pairs)
    return CropSet(crops, table, pair_table, frames, detections, source if source.cuts_crops else None)


def _require_classes(drive: Drive, frames: list[int], classes: tuple[str, ...]) -> None:
    """Refuse frames that hold no labelled object of ``classes`` in a drive that has labelled objects
    (a drive without labels is left to the caller)."""
    present = drive.object_types()
    if not present:
        return
    from kitti_io.errors import DataError

    have = ", ".join(f"{k} ({v} track{'' if v == 1 else 's'})" for k, v in present.items())  # object_types: sorted
    if not set(classes) & set(present):
        raise DataError(drive.root, f"no object of class {', '.join(classes)} in {drive.name}; its classes: {have}")
    held: dict[str, set[int]] = {}
    for f in frames:
        for o in drive.labels(f):
            held.setdefault(o.type, set()).add(o.track_id)
    if not set(classes) & set(held):
        raise DataError(drive.root, f"no object of class {', '.join(classes)} in {_frames_text(frames)} of "
                                    f"{drive.name}, which hold {_tracks_text(held) or 'no labelled object'}; "
                                    f"the whole drive: {have}")
