"""The crops and pairs a harness run works on, read through kitti_io."""
from __future__ import annotations

from dataclasses import dataclass

import pandas as pd
from tqdm import tqdm

from kitti_io.crops import DEFAULT_CLASSES, Crop, frame_crops, make_pairs
from kitti_io.drive import Drive
from kitti_io.extract import parse_frames

__all__ = ["CropSet", "load_crops", "parse_frames"]


@dataclass
class CropSet:
    """Every crop of the chosen frames and classes, and the adjacent-frame pairs among them.

    Attributes:
        crops: (frame, track_id) -> :class:`kitti_io.crops.Crop` (points (N, 4), velodyne frame).
        table: one row per crop (``kitti_io.crops.CROP_COLUMNS``), sorted by frame, track_id.
        pairs: ``track_id, frame_a, frame_b`` (kitti_io.crops.make_pairs), sorted by track, frame_a.
        frames: the frames read.
    """

    crops: dict[tuple[int, int], Crop]
    table: pd.DataFrame
    pairs: pd.DataFrame
    frames: list[int]


def load_crops(drive: Drive, frames: list[int] | None = None, classes: tuple[str, ...] = DEFAULT_CLASSES,
               interval: int = 1, progress: bool | None = None) -> CropSet:
    """Cut the crops of ``frames`` (default: every frame with a scan) and pair them.

    Raises:
        kitti_io.errors.DataError: from the readers (missing scans, bad labels).
        ValueError: interval < 1.
    """
    from kitti_io.crops import CROP_COLUMNS

    frames = parse_frames(None, drive) if frames is None else list(frames)
    crops: dict[tuple[int, int], Crop] = {}
    for f in tqdm(frames, desc=f"crops {drive.name}", unit="frame", disable=None if progress is None else not progress):
        for c in frame_crops(drive, f, classes):
            crops[(c.frame, c.track_id)] = c
    table = pd.DataFrame([c.row() for c in crops.values()], columns=CROP_COLUMNS)
    table = table.sort_values(["frame", "track_id"]).reset_index(drop=True)
    pairs = make_pairs(table, interval)
    return CropSet(crops, table, pairs, frames)
