"""Vehicle crops along their tracks, and pairs of crops of the same track.

A crop is the set of scan points inside one labelled box in one frame (velodyne frame), with the box,
track id, frame, timestamp, occlusion and truncation. A pair is the same track in frames
``(i, i + interval)`` (the default, adjacent pairs), or in the track's first frame and each later one
(:func:`make_pairs` mode 'first'); both frames must hold the track (crops with no points still pair:
whether they can be registered is the harness's call, not ours).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Iterator

import numpy as np
import pandas as pd

from .boxes import Box, points_in_boxes
from .drive import Drive, ObjectLabel

DEFAULT_CLASSES = ("Car",)

#: the fewest points a crop needs to be registered or completed on its own: fewer and a rigid motion is
#: not determined (harness ICP, pose) and a completion has nothing to go on (``vpcnet complete``).
MIN_POINTS = 3

CROP_COLUMNS = [
    "seq", "frame", "track_id", "type", "num_points", "cx", "cy", "cz", "l", "w", "h", "yaw",
    "occlusion", "truncation", "timestamp", "range",
]


@dataclass(frozen=True)
class Crop:
    """One vehicle in one frame.

    Attributes:
        points: (N, 4) float32 x, y, z, reflectance inside the box, velodyne frame (N may be 0).
    """

    seq: str
    frame: int
    track_id: int
    type: str
    box: Box
    points: np.ndarray
    timestamp: float
    occlusion: int
    truncation: float

    @property
    def key(self) -> str:
        """File stem of the crop: ``<frame>_<track_id>``."""
        return f"{self.frame:06d}_{self.track_id}"

    def row(self) -> dict:
        """The crop's row of ``crops.csv`` (cx, cy, cz: the box's geometric centre, velodyne frame)."""
        c = self.box.center
        return {
            "seq": self.seq, "frame": self.frame, "track_id": self.track_id, "type": self.type,
            "num_points": int(len(self.points)), "cx": c[0], "cy": c[1], "cz": c[2],
            "l": self.box.l, "w": self.box.w, "h": self.box.h, "yaw": self.box.yaw,
            "occlusion": self.occlusion, "truncation": self.truncation, "timestamp": self.timestamp,
            "range": float(np.hypot(c[0], c[1])),
        }


# The object classes of KITTI's raw tracklets and tracking labels, as they are spelled there.
KITTI_CLASSES = ("Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc")


def parse_classes(text: str | None) -> tuple[str, ...]:
    """The ``--classes`` option of every command: 'Car,Van' -> ('Car', 'Van'); None (not given) -> the
    default ('Car',).

    KITTI class names match case-insensitively ('car' -> 'Car', 'person_sitting' -> 'Person_sitting');
    other names are kept as given (a dataset of one's own may have other classes).

    Raises:
        DataError: an empty name (``''``, ``'Car,,Van'``, ``'Car,'``), one line naming ``--classes``.
    """
    if text is None:
        return DEFAULT_CLASSES
    names = [s.strip() for s in text.split(",")]
    if not all(names):
        from .errors import DataError

        raise DataError(None, f"--classes '{text}': an empty class name; give comma-separated names such as Car,Van "
                              f"(KITTI's: {', '.join(KITTI_CLASSES)})")
    canon = {c.lower(): c for c in KITTI_CLASSES}
    return tuple(canon.get(s.lower(), s) for s in names)


def frame_crops(drive: Drive, frame: int, classes: tuple[str, ...] = DEFAULT_CLASSES,
                points: np.ndarray | None = None) -> list[Crop]:
    """All crops of one frame, cut in one vectorised pass over the frame's boxes.

    Args:
        points: the frame's (N, 4) scan, when the caller has read it already.
    """
    labels: list[ObjectLabel] = drive.labels(frame, classes)
    if not labels:
        return []
    pts = drive.points(frame) if points is None else points
    mask = points_in_boxes(pts, [o.box for o in labels])
    t = drive.timestamp(frame)
    return [
        Crop(drive.name, frame, o.track_id, o.type, o.box, pts[m], t, o.occlusion, o.truncation)
        for o, m in zip(labels, mask)
    ]


def iter_crops(drive: Drive, frames: Iterable[int] | None = None,
               classes: tuple[str, ...] = DEFAULT_CLASSES) -> Iterator[list[Crop]]:
    """Yield the crops of each frame in turn (default: every frame with a scan)."""
    for frame in drive.frames if frames is None else frames:
        yield frame_crops(drive, frame, classes)


PAIR_MODES = ("adjacent", "first")


def make_pairs(crops: pd.DataFrame, interval: int = 1, mode: str = "adjacent") -> pd.DataFrame:
    """Pairs of crops of the same track; frame_a is the source of the registration, frame_b the target.

    Args:
        crops: a table with at least ``track_id`` and ``frame`` (as ``crops.csv``).
        interval: frame gap between the two crops of a pair (>= 1; must be 1 with ``mode='first'``).
        mode: 'adjacent' (the paper's protocol): ``(track_id, f, f + interval)`` wherever both frames hold
            the track. 'first' (the published PCN / VPC-Net registration script, whose reference crop is
            never advanced): ``(track_id, f0, f)`` for the track's first frame ``f0`` among ``crops`` and
            every later frame ``f`` of the track. As in that script the first crop is the source and each
            later crop the target, so ``gt_motion(box at frame_a, box at frame_b)`` is the motion from the
            first frame to the later one. An empty first crop still pairs (every pair of the track then
            fails the harness's minimum point count).

    Returns:
        DataFrame with ``track_id, frame_a, frame_b`` (int), sorted by track_id, frame_a, frame_b.

    Raises:
        ValueError: interval < 1, an unknown mode, or interval != 1 with 'first' (the script's own
            ``--interval`` steps through the track's list of crops, which frame numbers cannot express).
    """
    if interval < 1:
        raise ValueError(f"interval must be >= 1, got {interval}")
    if mode not in PAIR_MODES:
        raise ValueError(f"unknown pairing mode '{mode}'; choose one of {', '.join(PAIR_MODES)}")
    keys = crops[["track_id", "frame"]].drop_duplicates()
    if mode == "first":
        if interval != 1:
            raise ValueError(f"pairing mode 'first' takes no interval (got {interval}); every later crop "
                             "pairs with the track's first one")
        first = keys.groupby("track_id", as_index=False)["frame"].min().rename(columns={"frame": "frame_a"})
        both = keys.merge(first, on="track_id")
        both = both[both["frame"] > both["frame_a"]]
        out = pd.DataFrame({"track_id": both["track_id"], "frame_a": both["frame_a"], "frame_b": both["frame"]})
    else:
        later = keys.assign(frame=keys["frame"] - interval)
        both = keys.merge(later, on=["track_id", "frame"])
        out = pd.DataFrame({"track_id": both["track_id"], "frame_a": both["frame"],
                            "frame_b": both["frame"] + interval})
    return out.sort_values(["track_id", "frame_a", "frame_b"]).reset_index(drop=True)
