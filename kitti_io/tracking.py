"""KITTI tracking sequences (``training/`` or ``testing/``): velodyne scans, ``label_02`` and ``calib``.

Written here rather than through pykitti, whose tracking module fails under numpy 2 and pandas 2.
Labels are converted to the velodyne frame as docs/design.md says: the bottom centre
``p_velo = inv(Tr_velo_to_cam) @ inv(R_rect_00) @ p_rect`` and ``rz = -rotation_y - pi/2``.
The tracking benchmark ships no timestamps: frame f is given time ``f / 10`` s (the 10 Hz scan rate).
"""
from __future__ import annotations

from pathlib import Path

from .calib import CameraCalib, read_tracking_calib
from .drive import Drive, ObjectLabel, frame_span, scan_files
from .errors import DataError

LABEL_COLUMNS = (
    "frame track_id type truncated occluded alpha bbox_left bbox_top bbox_right bbox_bottom "
    "h w l x y z rotation_y"
).split()

SCAN_RATE_HZ = 10.0


def read_tracking_labels(path: str | Path, calib: CameraCalib) -> dict[int, list[ObjectLabel]]:
    """Parse ``label_02/SSSS.txt`` into velodyne-frame labels per frame, DontCare skipped.

    Each line has 17 columns (an 18th, a detection score, is tolerated). A track is one object of one
    class with one box a frame: a track labelled twice in one frame, or labelled with two classes, is
    refused (its crops would be paired with another object's).

    Raises:
        DataError: missing file, a line with the wrong number of columns or a bad number, a track id
            on two lines of one frame, or a track whose class changes (naming the frames of each class).
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError:
        raise DataError(path, "label file not found") from None
    rows, rects = [], []
    line_of: dict[tuple[int, int], int] = {}  # (frame, track_id) -> its line
    classes: dict[int, dict[str, list[int]]] = {}  # track_id -> class -> frames, in order of appearance
    for lineno, line in enumerate(lines, 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) not in (17, 18):
            raise DataError(path, f"line {lineno}: {len(parts)} columns, expected 17")
        if parts[2] == "DontCare":
            continue
        try:
            frame, track_id = int(parts[0]), int(parts[1])
            trunc, occ = float(parts[3]), int(float(parts[4]))
            h, w, l, x, y, z, ry = (float(v) for v in parts[10:17])
        except ValueError:
            raise DataError(path, f"line {lineno}: bad number") from None
        if (frame, track_id) in line_of:
            raise DataError(path,
                            f"frame {frame}: track {track_id} is labelled twice (lines {line_of[frame, track_id]} "
                            f"and {lineno}); a track has one box a frame")
        line_of[frame, track_id] = lineno
        classes.setdefault(track_id, {}).setdefault(parts[2], []).append(frame)
        rows.append((frame, track_id, parts[2], trunc, occ, h, w, l, ry))
        rects.append((x, y, z))
    for track_id, seen in classes.items():
        if len(seen) > 1:
            spans = ", ".join(f"{c} in {frame_span(f)}" for c, f in seen.items())
            raise DataError(path, f"track {track_id} changes class ({spans}); a track is one object of one class")
    out: dict[int, list[ObjectLabel]] = {}
    if not rows:
        return out
    boxes = calib.label_boxes(rects, [r[5:8] for r in rows], [r[8] for r in rows])
    for (frame, track_id, typ, trunc, occ, *_), box in zip(rows, boxes):
        out.setdefault(frame, []).append(ObjectLabel(frame, track_id, typ, box, occ, trunc))
    return out


class TrackingSequence(Drive):
    """One KITTI tracking sequence under ``<tracking_root>/<split>/``.

    Args:
        tracking_root: the folder holding ``training/`` (``$KITTI_ROOT/tracking``).
        seq: sequence number (0 .. 20 for training).
        split: 'training' (labels present) or 'testing' (no labels).
    """

    def __init__(self, tracking_root: str | Path, seq: int, split: str = "training"):
        self.seq = int(seq)
        self.split = split
        self.root = Path(tracking_root) / split
        self.name = f"tracking_{self.seq:04d}"
        self._velo_dir = self.root / "velodyne" / f"{self.seq:04d}"
        if not self._velo_dir.is_dir():
            raise DataError(
                self._velo_dir,
                "tracking sequence not found (expected <KITTI_ROOT>/tracking/training/velodyne/SSSS/FFFFFF.bin)",
            )
        self._scan_paths = scan_files(self._velo_dir)
        self.calib = read_tracking_calib(self.root / "calib" / f"{self.seq:04d}.txt")
        label_path = self.root / "label_02" / f"{self.seq:04d}.txt"
        if split == "training":
            self._labels = read_tracking_labels(label_path, self.calib)
        else:
            self._labels = read_tracking_labels(label_path, self.calib) if label_path.exists() else {}

    def _expected_scan_path(self, frame: int) -> Path:
        return self._velo_dir / f"{frame:06d}.bin"

    def timestamp(self, frame: int) -> float:
        return frame / SCAN_RATE_HZ
