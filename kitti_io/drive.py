"""The common view of a LiDAR drive, whatever its source (KITTI raw, KITTI tracking, simulated).

A :class:`Drive` gives frame indices, one scan per frame, a timestamp per frame and the labelled
objects of each frame as :class:`ObjectLabel` with a :class:`~kitti_io.boxes.Box` in the velodyne frame.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .boxes import Box
from .velodyne import read_bin


@dataclass(frozen=True)
class ObjectLabel:
    """One labelled object in one frame.

    Attributes:
        frame: frame index within the drive.
        track_id: the object's id, stable along its track.
        type: KITTI class name ('Car', 'Van', 'Truck', 'Pedestrian', 'Cyclist', 'Tram', ...).
        box: its box in the velodyne frame of that frame.
        occlusion: KITTI occlusion state (0 visible, 1 partly, 2 largely, 3 unknown for tracking labels;
            0/1/2 for raw tracklets, -1 where unknown).
        truncation: KITTI truncation (tracking: 0, 1, 2; raw tracklets: 0 in image, 1 truncated, 2 out
            of image, 99 ignore).
    """

    frame: int
    track_id: int
    type: str
    box: Box
    occlusion: int
    truncation: float


class Drive(ABC):
    """A sequence of velodyne scans with labelled objects.

    Subclasses fill ``name``, ``root`` (the folder it was read from), ``_scan_paths`` (frame -> .bin
    path for the scans that exist) and ``_labels`` (frame -> list of ObjectLabel).

    ``sequential``: the frames are the scans of one drive in time order, so a frame between two scans
    that has no scan is a missing scan (an error, :func:`kitti_io.extract.parse_frames`). False for
    independent frames (the KITTI object benchmark), whose ids may be any subset.
    """

    sequential: bool = True
    name: str
    root: Path
    _scan_paths: dict[int, Path]
    _labels: dict[int, list[ObjectLabel]]

    @property
    def frames(self) -> list[int]:
        """Frame indices that have a scan on disk, ascending."""
        return sorted(self._scan_paths)

    @property
    def label_frames(self) -> list[int]:
        """Frame indices that have labels (may extend past the scans of a partial download)."""
        return sorted(f for f, labels in self._labels.items() if labels)

    def scan_path(self, frame: int) -> Path:
        """Path of the frame's ``.bin`` (the expected path when it is missing)."""
        return self._scan_paths.get(frame) or self._expected_scan_path(frame)

    @abstractmethod
    def _expected_scan_path(self, frame: int) -> Path: ...

    def points(self, frame: int) -> np.ndarray:
        """(N, 4) float32 x, y, z, reflectance in the velodyne frame; DataError if the scan is missing.

        Points with a NaN or infinite coordinate are dropped (no box or registration can use them);
        how many, per frame, is kept in :attr:`nonfinite_points`.
        """
        pts = read_bin(self.scan_path(frame))
        finite = np.isfinite(pts[:, :3]).all(axis=1)
        bad = int(len(pts) - np.count_nonzero(finite))
        if bad:
            self.nonfinite_points[frame] = bad
            return pts[finite]
        self.nonfinite_points.pop(frame, None)
        return pts

    @property
    def nonfinite_points(self) -> dict[int, int]:
        """frame -> number of points with NaN/inf coordinates dropped, for the scans read so far (frames
        with none are absent)."""
        if "_nonfinite" not in self.__dict__:
            self._nonfinite: dict[int, int] = {}
        return self._nonfinite

    def nonfinite_source(self, frames: list[int]) -> Path:
        """What a note on the NaN/inf points dropped from ``frames`` names: the scan of one frame, else the
        folder of the scans."""
        return self.scan_path(frames[0]) if len(frames) == 1 else self.scan_path(frames[0]).parent

    @abstractmethod
    def timestamp(self, frame: int) -> float:
        """Scan time in seconds (POSIX time for raw drives; frame / 10 Hz where the source has none)."""

    def labels(self, frame: int, classes: tuple[str, ...] | None = None) -> list[ObjectLabel]:
        """Objects of ``frame`` (optionally only those whose type is in ``classes``)."""
        out = self._labels.get(frame, [])
        if classes is not None:
            out = [o for o in out if o.type in classes]
        return list(out)

    def object_types(self) -> dict[str, int]:
        """Number of distinct tracks per class over the whole drive."""
        seen: dict[str, set[int]] = {}
        for labels in self._labels.values():
            for o in labels:
                seen.setdefault(o.type, set()).add(o.track_id)
        return {k: len(v) for k, v in sorted(seen.items())}


def frame_span(frames: list[int]) -> str:
    """[3] -> 'frame 3'; [0, 1, 2] -> 'frames 0-2' (the first to the last, for a reader's messages)."""
    lo, hi = min(frames), max(frames)
    return f"frame {lo}" if lo == hi else f"frames {lo}-{hi}"


def scan_files(folder: Path, digits: int | None = None) -> dict[int, Path]:
    """Map frame index -> path for the ``NNNN.bin`` files of a folder (empty when it is absent)."""
    if not folder.is_dir():
        return {}
    out = {}
    for p in folder.glob("*.bin"):
        if p.stem.isdigit() and (digits is None or len(p.stem) == digits):
            out[int(p.stem)] = p
    return out
