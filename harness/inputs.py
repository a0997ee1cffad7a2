"""The crops and pairs a harness run works on, read through kitti_io.

With the ``detected`` box source (:mod:`harness.detection`) a crop is not the set of points in its
labelled box: it is the cleaned cluster a pipeline would have found in a detector's region, and the
box its completion is made in is fitted to that cluster. Every other source keeps the labelled crops.
Either way ``Crop.box`` stays the labelled box: it gives the ground-truth motion and the errors.

A drive of single annotated frames (the KITTI object benchmark, :class:`kitti_io.object_frames.ObjectFrames`)
gives crops but no pairs; :func:`require_tracks` refuses it for the commands that need pairs.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import pandas as pd

from kitti_io.boxes import Box
from kitti_io.crops import DEFAULT_CLASSES, Crop, frame_crops, make_pairs
from kitti_io.drive import Drive
from kitti_io.extract import parse_frames
from kitti_io.progress import progress as progress_bar

__all__ = ["CropSet", "load_crops", "parse_frames", "require_tracks"]


@dataclass
class CropSet:
    """Every crop of the chosen frames and classes, and the pairs among them.

    Attributes:
        crops: (frame, track_id) -> :class:`kitti_io.crops.Crop` (points (N, 4), velodyne frame; with the
            ``detected`` source the cleaned cluster, else the points in the labelled box).
        table: one row per crop (``kitti_io.crops.CROP_COLUMNS``), sorted by frame, track_id.
        pairs: ``track_id, frame_a, frame_b`` (kitti_io.crops.make_pairs), sorted by track, frame_a.
        frames: the frames read.
        detections: (frame, track_id) -> :class:`harness.detection.Detection`, only when the crops were
            cut with the ``detected`` source (empty otherwise).
        box_source: the source the crops were cut for (None: labelled crops).
    """

    crops: dict[tuple[int, int], Crop]
    table: pd.DataFrame
    pairs: pd.DataFrame
    frames: list[int]
    detections: dict = field(default_factory=dict)
    box_source: object = None

    def completion_box(self, key: tuple[int, int], box_source) -> Box:
        """The box crop ``key`` = (frame, track_id) is completed in under ``box_source``.

        ``detected`` takes the box fitted at cutting time (the crops must have been cut with it);
        the other sources derive it from the crop (:meth:`harness.box_sources.BoxSource.box_for`).
        """
        c = self.crops[key]
        if box_source.name == "detected":
            if key not in self.detections:
                raise ValueError("the crops were not cut with the detected box source; "
                                 "pass box_source to load_crops")
            return self.detections[key].box
        return box_source.box_for(c.points, c.box, c.frame, c.track_id)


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


def load_crops(drive: Drive, frames: list[int] | None = None, classes: tuple[str, ...] = DEFAULT_CLASSES,
               interval: int = 1, progress: bool | None = None, box_source=None, pairs: str = "adjacent") -> CropSet:
    """Cut the crops of ``frames`` (default: every frame with a scan) and pair them.

    Args:
        box_source: a :class:`harness.box_sources.BoxSource`; with ``detected`` the crops are the
            clusters of :func:`harness.detection.detect_frame` (other sources, or None: labelled crops).
        pairs: 'adjacent' (frame_b = frame_a + interval) or 'first' (every crop of a track against the
            track's first crop, the published script's pairing; :func:`kitti_io.crops.make_pairs`).

    Raises:
        kitti_io.errors.DataError: from the readers (missing scans, bad labels), or when the drive has
            labelled objects but none of ``classes`` (the message lists the classes it has).
        ValueError: interval < 1.
    """
    from kitti_io.crops import CROP_COLUMNS

    detected = box_source is not None and box_source.name == "detected"
    frames = parse_frames(None, drive) if frames is None else list(frames)
    crops: dict[tuple[int, int], Crop] = {}
    detections: dict = {}
    for f in progress_bar(frames, desc=f"crops {drive.name}", unit="frame", progress=progress):
        if detected:
            from .detection import detect_frame

            for c, d in detect_frame(drive, f, classes, box_source.detection,
                                     box_source.heading_prior):
                crops[(c.frame, c.track_id)] = c
                detections[(c.frame, c.track_id)] = d
        else:
            for c in frame_crops(drive, f, classes):
                crops[(c.frame, c.track_id)] = c
    if not crops:
        present = drive.object_types()
        if present and not set(classes) & set(present):
            from kitti_io.errors import DataError

            have = ", ".join(f"{k} ({v} tracks)" for k, v in present.items())
            raise DataError(drive.root, f"no object of class {', '.join(classes)} in {drive.name}; its classes: {have}")
    table = pd.DataFrame([c.row() for c in crops.values()], columns=CROP_COLUMNS)
    table = table.sort_values(["frame", "track_id"]).reset_index(drop=True)
    pair_table = make_pairs(table, interval, mode=pairs)
    return CropSet(crops, table, pair_table, frames, detections, box_source if detected else None)
