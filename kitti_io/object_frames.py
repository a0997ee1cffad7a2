"""The KITTI 3D object benchmark as a :class:`~kitti_io.drive.Drive` of single annotated frames.

Layout, under the KITTI root: ``<root>/object/training/velodyne/NNNNNN.bin`` (N x 4 float32),
``label_2/NNNNNN.txt`` (KITTI object labels, 15 columns: type truncated occluded alpha bbox(4) h w l
x y z rotation_y, a 16th, a detection score, tolerated) and ``calib/NNNNNN.txt`` (one calibration per
frame: ``P0..P3``, ``R0_rect``, ``Tr_velo_to_cam``, ``Tr_imu_to_velo``, read by
:func:`kitti_io.calib.read_tracking_calib`, which takes these spellings).

A frame is an object-benchmark id. Its labels are converted to the velodyne frame exactly as the
tracking reader's (:mod:`kitti_io.tracking`, docs/design.md), with that frame's own calibration: the
bottom centre ``p_velo = inv(Tr_velo_to_cam) @ inv(R0_rect) @ p_rect`` and ``yaw = -rotation_y - pi/2``.

The frames are unrelated scenes and the labels carry no track ids: box ``k`` of frame ``f`` (``k`` the
0-based line of the label file, DontCare lines counted) gets the track id :func:`object_track_id`
``f * 1000 + k``, unique over the benchmark, so that no two crops share a track and
:func:`kitti_io.crops.make_pairs` finds no pairs. There are no scan times: :meth:`ObjectFrames.timestamp`
is NaN.
"""
from __future__ import annotations

import math
from pathlib import Path

from .calib import CameraCalib, read_tracking_calib
from .drive import Drive, ObjectLabel, scan_files
from .errors import DataError

ID_DIGITS = 6
#: the track id of box k of frame f is ``f * TRACK_ID_STRIDE + k``; a label file holds at most this many lines.
TRACK_ID_STRIDE = 1000
LABEL_COLUMNS = "type truncated occluded alpha bbox_left bbox_top bbox_right bbox_bottom h w l x y z rotation_y".split()
LAYOUT = "<KITTI_ROOT>/object/training/{velodyne/NNNNNN.bin,label_2/NNNNNN.txt,calib/NNNNNN.txt}"


def object_track_id(frame: int, index: int) -> int:
    """The track id of the box on line ``index + 1`` of frame ``frame``'s label file."""
    return int(frame) * TRACK_ID_STRIDE + int(index)


def read_object_labels(path: str | Path, calib: CameraCalib, frame: int) -> list[ObjectLabel]:
    """Parse one ``label_2/NNNNNN.txt`` into velodyne-frame labels of ``frame``, DontCare skipped.

    Raises:
        DataError: a missing file; a line (named by number) with other than 15 or 16 columns, a value
            that is not a finite number, an occlusion that is not an integer or a box size <= 0; more
            than :data:`TRACK_ID_STRIDE` lines.
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError):
        raise DataError(path, "label file not found or not text") from None
    if len(lines) > TRACK_ID_STRIDE:
        raise DataError(path, f"{len(lines)} lines; at most {TRACK_ID_STRIDE} boxes per frame")
    rows, rects = [], []
    for k, line in enumerate(lines):
        parts = line.split()
        if not parts:
            continue
        where = f"line {k + 1}"
        if len(parts) not in (15, 16):
            raise DataError(path, f"{where}: {len(parts)} columns, expected 15 ({' '.join(LABEL_COLUMNS)})")
        if parts[0] == "DontCare":
            continue
        try:
            trunc, occ_value = float(parts[1]), float(parts[2])
            h, w, l, x, y, z, ry = (float(v) for v in parts[8:15])
        except ValueError:
            raise DataError(path, f"{where}: bad number") from None
        if not all(math.isfinite(v) for v in (trunc, occ_value, h, w, l, x, y, z, ry)):
            raise DataError(path, f"{where}: a value is not finite")
        if occ_value != int(occ_value):
            raise DataError(path, f"{where}: occluded must be an integer, got '{parts[2]}'")
        if min(h, w, l) <= 0:
            raise DataError(path, f"{where}: box size h w l must be > 0, got {parts[8]} {parts[9]} {parts[10]}")
        rows.append((k, parts[0], trunc, int(occ_value), h, w, l, ry))
        rects.append((x, y, z))
    if not rows:
        return []
    boxes = calib.label_boxes(rects, [r[4:7] for r in rows], [r[7] for r in rows])
    return [ObjectLabel(frame, object_track_id(frame, k), typ, box, occ, trunc)
            for (k, typ, trunc, occ, *_), box in zip(rows, boxes)]


class ObjectFrames(Drive):
    """The KITTI object benchmark's annotated frames under ``<object_root>/<split>/``, as one drive.

    Args:
        object_root: the folder holding ``training/`` (``$KITTI_ROOT/object``).
        first, last: the ids to open, both included: those of them that have a scan (both None: every
            scan). The frames are independent, so an id without a scan is no gap (:attr:`sequential`).
        name: the drive's name (default ``object``, or ``object:A-B`` / ``object:A`` for a range).
        split: 'training' (labels present).

    Attributes:
        calibs: frame -> :class:`~kitti_io.calib.CameraCalib` (each frame has its own calibration).

    Raises:
        DataError: no ``velodyne`` folder, no scan in the range, a scan without its label or
            calibration file, or a malformed label or calibration file.
    """

    sequential = False  # unrelated single scans: any subset of ids is a whole drive

    def __init__(self, object_root: str | Path, first: int | None = None, last: int | None = None,
                 name: str | None = None, split: str = "training"):
        if (first is None) != (last is None) or (first is not None and not 0 <= first <= last):
            raise ValueError(f"give both ends of an id range 0 <= first <= last, or neither (got {first}, {last})")
        self.root = Path(object_root) / split
        self.first, self.last = first, last
        if name is None:
            name = "object" if first is None else f"object:{first}" if first == last else f"object:{first}-{last}"
        self.name = name
        self._velo_dir = self.root / "velodyne"
        if not self._velo_dir.is_dir():
            raise DataError(self._velo_dir, f"KITTI object benchmark not found (expected {LAYOUT})")
        every = scan_files(self._velo_dir, digits=ID_DIGITS)
        self._scan_paths = every if first is None else {f: p for f, p in every.items() if first <= f <= last}
        if not self._scan_paths:
            have = (f"its scans are ids {min(every)}-{max(every)} ({len(every)} scans)" if every
                    else "it holds no NNNNNN.bin")
            raise DataError(self._velo_dir, f"{self.name}: no object scan in this range; {have}")
        self.calibs: dict[int, CameraCalib] = {}
        self._labels = {}
        for f in sorted(self._scan_paths):
            self.calibs[f] = read_tracking_calib(self.root / "calib" / f"{f:0{ID_DIGITS}d}.txt")
            labels = read_object_labels(self.root / "label_2" / f"{f:0{ID_DIGITS}d}.txt", self.calibs[f], f)
            if labels:
                self._labels[f] = labels

    def frame_calib(self, frame: int) -> CameraCalib:
        """The calibration of ``frame`` (DataError for an id outside the drive)."""
        if frame not in self.calibs:
            raise DataError(self._expected_scan_path(frame), f"{self.name}: no object frame {frame}")
        return self.calibs[frame]

    def _expected_scan_path(self, frame: int) -> Path:
        return self._velo_dir / f"{frame:0{ID_DIGITS}d}.bin"

    def timestamp(self, frame: int) -> float:
        """NaN: object-benchmark frames are single scans without a time."""
        return float("nan")
