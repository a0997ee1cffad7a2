"""KITTI raw drives: ``<raw_root>/<date>/<date>_drive_<nnnn>_sync/`` with the date's calibration beside it.

Calibration, oxts packets and poses come through ``pykitti.raw``; velodyne scans through
:func:`kitti_io.velodyne.read_bin` (which checks the file size); objects from ``tracklet_labels.xml``
(:mod:`kitti_io.tracklets`), which must be there. Track ids are the tracklets' indices in the file.
"""
from __future__ import annotations

from functools import cached_property
from pathlib import Path

import numpy as np

from .drive import Drive, ObjectLabel, scan_files
from .errors import DataError
from .tracklets import Tracklet, read_tracklets

CALIB_FILES = ("calib_cam_to_cam.txt", "calib_imu_to_velo.txt", "calib_velo_to_cam.txt")


def read_timestamps(path: str | Path) -> np.ndarray:
    """KITTI ``timestamps.txt`` (``YYYY-MM-DD HH:MM:SS.fffffffff`` per line) as (F,) float64 POSIX seconds.

    Raises:
        DataError: missing file or a line that is not a timestamp.
    """
    path = Path(path)
    try:
        lines = [s.strip() for s in path.read_text().splitlines() if s.strip()]
    except OSError:
        raise DataError(path, "timestamps file not found") from None
    try:
        ns = np.array([np.datetime64(s.replace(" ", "T"), "ns") for s in lines], dtype="datetime64[ns]")
    except ValueError:
        raise DataError(path, "a line is not a 'YYYY-MM-DD HH:MM:SS.f' timestamp") from None
    return ns.astype(np.int64) / 1e9


class RawDrive(Drive):
    """One KITTI raw drive.

    Args:
        raw_root: the folder holding the date folders (``$KITTI_ROOT/raw``).
        date: e.g. '2011_09_26'.
        drive: drive number, e.g. 5 or '0005'.
        name: display name (defaults to the full drive name).
    """

    def __init__(self, raw_root: str | Path, date: str, drive: int | str, name: str | None = None):
        self.date = date
        self.drive = f"{int(drive):04d}"
        self.drive_name = f"{date}_drive_{self.drive}"
        self.name = name or self.drive_name
        self.raw_root = Path(raw_root)
        self.root = self.raw_root / date / f"{self.drive_name}_sync"
        if not self.root.is_dir():
            raise DataError(
                self.root,
                "raw drive not found (expected <KITTI_ROOT>/raw/<date>/<date>_drive_<nnnn>_sync/ "
                "with the date's calib_*.txt in <KITTI_ROOT>/raw/<date>/)",
            )
        for f in CALIB_FILES:
            if not (self.raw_root / date / f).is_file():
                raise DataError(self.raw_root / date / f, "calibration file missing")
        self._velo_dir = self.root / "velodyne_points" / "data"
        self._scan_paths = scan_files(self._velo_dir)
        tracklet_path = self.root / "tracklet_labels.xml"
        if not tracklet_path.is_file():
            # Without it every frame has no objects: extract and the harness would make 0 crops and exit 0.
            raise DataError(tracklet_path, f"tracklet labels not found (KITTI ships them for some raw drives "
                                           f"only, as {self.drive_name}_tracklets.zip; without them there is "
                                           "nothing to crop)")
        self.tracklets: list[Tracklet] = read_tracklets(tracklet_path)
        self._labels = {}
        for track_id, t in enumerate(self.tracklets):
            for frame, pose in zip(t.frames, t.poses):
                self._labels.setdefault(frame, []).append(
                    ObjectLabel(frame, track_id, t.object_type, t.box(frame), pose.occlusion, float(pose.truncation))
                )
        ts_path = self.root / "velodyne_points" / "timestamps.txt"
        self._timestamps = read_timestamps(ts_path) if ts_path.exists() else None

    @cached_property
    def pykitti(self):
        """The ``pykitti.raw`` dataset of this drive (calibration loaded; oxts on first access)."""
        import pykitti

        try:
            return pykitti.raw(str(self.raw_root), self.date, self.drive)
        except (OSError, ValueError) as e:
            raise DataError(self.root, f"pykitti could not load the drive ({e})") from None

    @property
    def calib(self):
        """pykitti's calibration namedtuple (T_cam0_velo, T_velo_imu, P_rect_00, R_rect_00, ...)."""
        return self.pykitti.calib

    @property
    def oxts(self):
        """pykitti's oxts list: one (packet, T_w_imu) per frame with an oxts file."""
        try:
            return self.pykitti.oxts
        except (OSError, ValueError, IndexError) as e:
            raise DataError(self.root / "oxts", f"oxts could not be read ({e})") from None

    def _expected_scan_path(self, frame: int) -> Path:
        return self._velo_dir / f"{frame:010d}.bin"

    def timestamp(self, frame: int) -> float:
        if self._timestamps is None:
            raise DataError(self.root / "velodyne_points" / "timestamps.txt", "timestamps file not found")
        if not 0 <= frame < len(self._timestamps):
            raise DataError(self.root / "velodyne_points" / "timestamps.txt", f"no timestamp for frame {frame}")
        return float(self._timestamps[frame])
