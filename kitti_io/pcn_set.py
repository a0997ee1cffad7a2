"""A folder in PCN's KITTI car layout as a :class:`~kitti_io.drive.Drive` (``--seq pcn:DIR``).

The layout (wentaoyuan/pcn ``kitti_util/process_kitti_raw.py`` writes it, and so does ``harness export``,
:mod:`harness.protocols.export_pcn`, whose docstring gives the sources of every detail):

- ``cars/<id>.pcd``: the points of one crop, xyz in the velodyne frame (read by
  :func:`kitti_io.pointio.read_points`);
- ``bboxes/<id>.txt``: the 8 corners of its box in PCN's order (:data:`CORNER_SIGNS`), one corner per line;
- ``tracklets/tracklet_<n>.txt``: the ids of one track, one per line, in frame order.

An id is ``frame_<f>_<class>_<i>``: ``id.split('_')[1]`` is the frame, as wentaoyuan/pcn
``kitti_registration.py`` reads it; the parts between the frame and the last give the class (``car`` ->
``Car``, ``van`` -> ``Van``, ``person_sitting`` -> ``Person_sitting``, any other word capitalised).

As a drive:

- the frames run from the first to the last frame of an id; a frame between them that no id names (PCN
  writes only crops with points, so a frame of the source drive whose cars were all empty has no file)
  has an empty scan, so the default frame range has no holes;
- the scan of frame ``f`` is the union of the points of that frame's crops, in id order (frame, class,
  index); a point that two crops share (their boxes overlap) is kept once: exact duplicates across
  crops are dropped, keeping the first occurrence (a point a crop holds k times, because the source scan
  held it k times, is kept k times). The intensity is 0: PCN's files hold xyz only. Points with a NaN or
  infinite coordinate are dropped from each crop before the union and counted, as a scan's are
  (:attr:`~kitti_io.drive.Drive.nonfinite_points`; the note names the PCD they came from);
- the labels: one :class:`~kitti_io.drive.ObjectLabel` per id, its box read back from its corners
  (:func:`read_bbox`), its track the number ``n`` of the tracklet file that lists it. An id in no
  tracklet file is a track of its own, numbered on from the largest ``n`` (ids in frame, class, index
  order). Occlusion and truncation are unknown (-1);
- no timestamps (:meth:`PcnCarSet.timestamp` is NaN) and no calibration: points and boxes are already
  in the velodyne frame.

Reading is strict: a folder without ``cars/`` and ``bboxes/``, an id that is not ``frame_<f>_<class>_<i>``,
a car without its box, a box file that is not 8 corners of 3 numbers or whose corners are not a box
(:func:`box_from_corners`), a tracklet file that names an id twice, an id of another track, an id
without its car, two ids of one frame or ids of two classes, or a PCD that is not a cloud: a one-line
:class:`~kitti_io.errors.DataError` naming the file. A box without a car is ignored. Without
``tracklets/`` every car is a track of its own.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .boxes import Box, yaw_matrix
from .drive import Drive, ObjectLabel, frame_span
from .errors import DataError

__all__ = ["PcnCarSet", "CORNER_SIGNS", "CORNER_TOLERANCE", "pcn_corners", "box_from_corners", "read_bbox",
           "parse_id", "LAYOUT"]

# Box-local corner signs (x along l/2, y along w/2, z along h) in PCN's order: wentaoyuan/pcn
# kitti_util/process_kitti_raw.py, load_tracklets_for_frames (trackletBox).
CORNER_SIGNS = np.array([[-1, 1, 0], [-1, -1, 0], [1, -1, 0], [1, 1, 0],
                         [-1, 1, 1], [-1, -1, 1], [1, -1, 1], [1, 1, 1]], dtype=np.float64)
#: how far (metres; for the cosines of the edges, the same number) corners may be from a box: corners
#: written with 6 decimals still read.
CORNER_TOLERANCE = 1e-4
LAYOUT = "cars/<id>.pcd, bboxes/<id>.txt and tracklets/tracklet_<n>.txt, <id> = frame_<f>_<class>_<i>"
_ID_RE = re.compile(r"^frame_(\d+)_([A-Za-z][A-Za-z_]*?)_(\d+)$")
_TRACKLET_RE = re.compile(r"^tracklet_(\d+)$")
_CLASSES = {c.lower(): c for c in ("Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc")}


def pcn_corners(box: Box) -> np.ndarray:
    """(8, 3) float64: the corners of ``box`` in PCN's order (velodyne frame; :data:`CORNER_SIGNS`)."""
    local = CORNER_SIGNS * np.array([box.l / 2.0, box.w / 2.0, box.h])
    return local @ yaw_matrix(box.yaw).T + box.bottom


def box_from_corners(corners) -> Box:
    """The box of 8 corners in PCN's order (the inverse of :func:`pcn_corners`): centre ``(min + max) / 2``
    and heading ``atan2`` of corner 3 minus corner 0, as the readers take them; l, w and h the edge
    lengths 0-3, 0-1 and 0-4.

    Raises:
        ValueError: not (8, 3) finite numbers, or corners that are not an upright box in PCN's order to
            :data:`CORNER_TOLERANCE`: an edge 0-3, 0-1 or 0-4 of no length, edges that are not orthogonal,
            the top not above the bottom, or a corner away from where the box puts it.
    """
    c = np.asarray(corners, dtype=np.float64)
    if c.shape != (8, 3) or not np.all(np.isfinite(c)):
        raise ValueError(f"expected 8 corners of 3 finite numbers, got shape {c.shape}")
    d = c[3] - c[0]
    edges = {"0-3": d, "0-1": c[0] - c[1], "0-4": c[4] - c[0]}
    lengths = {k: float(np.linalg.norm(v)) for k, v in edges.items()}
    for k, n in lengths.items():
        if n <= CORNER_TOLERANCE:
            raise ValueError(f"edge {k} has length {n:.3g}, not a box")
    names = list(edges)
    for i in range(3):
        for j in range(i + 1, 3):
            a, b = names[i], names[j]
            cos = float(edges[a] @ edges[b]) / (lengths[a] * lengths[b])
            if abs(cos) > CORNER_TOLERANCE:
                raise ValueError(f"edges {a} and {b} are not orthogonal (cosine {cos:.3g}), not a box")
    if edges["0-4"][2] <= 0 or np.linalg.norm(edges["0-4"][:2]) > CORNER_TOLERANCE * max(1.0, lengths["0-4"]):
        raise ValueError("the top (corners 4-7) is not straight above the bottom (corners 0-3)")
    centre = (c.min(axis=0) + c.max(axis=0)) / 2.0
    box = Box.from_center(centre, lengths["0-3"], lengths["0-1"], lengths["0-4"], float(np.arctan2(d[1], d[0])))
    off = np.linalg.norm(pcn_corners(box) - c, axis=1)
    worst = int(np.argmax(off))
    if off[worst] > CORNER_TOLERANCE * max(1.0, box.l, box.w, box.h):
        raise ValueError(f"corner {worst} is {off[worst]:.3g} m from where the box of the others puts it "
                         f"(PCN's corner order expected)")
    return box


def read_bbox(path: str | Path) -> Box:
    """The box of a ``bboxes/<id>.txt`` file (any whitespace-separated numbers, as ``np.loadtxt`` reads them).

    Raises:
        DataError: missing, unreadable, not 8 corners of 3 numbers, or corners that are not a box
            (:func:`box_from_corners`).
    """
    path = Path(path)
    try:
        rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
    except OSError as e:
        raise DataError(path, f"cannot read ({e.strerror or e})") from None
    except UnicodeDecodeError:
        raise DataError(path, "not text: expected 8 corners, one per line, 3 numbers each") from None
    widths = sorted({len(r) for r in rows})
    if len(rows) != 8 or widths != [3]:
        raise DataError(path, f"not a box: expected 8 corners, one per line, 3 numbers each; got {len(rows)} "
                              f"lines of {'/'.join(map(str, widths)) or 'no'} values")
    try:
        values = np.array([[float(v) for v in r] for r in rows])
    except ValueError as e:
        raise DataError(path, f"not a box: a corner value is not a number ({e})") from None
    if not np.all(np.isfinite(values)):
        raise DataError(path, "not a box: a corner value is not finite")
    try:
        return box_from_corners(values)
    except ValueError as e:
        raise DataError(path, f"the 8 corners are not a box: {e}") from None


def parse_id(name: str) -> tuple[int, str, int] | None:
    """``frame_<f>_<class>_<i>`` -> (f, KITTI class, i); None for anything else."""
    m = _ID_RE.match(name)
    if not m:
        return None
    word = m.group(2).lower()
    return int(m.group(1)), _CLASSES.get(word, word[:1].upper() + word[1:]), int(m.group(3))


class PcnCarSet(Drive):
    """A folder in PCN's KITTI car layout as one drive (module docstring).

    Args:
        folder: the folder holding ``cars/``, ``bboxes/`` and (optionally) ``tracklets/``.
        name: the drive's name (default ``pcn:<folder>``).

    Attributes:
        ids: frame -> the ids of that frame, in id order.

    Raises:
        DataError: see the module docstring (raised here for everything but the PCDs, which are read
            by :meth:`points`).
    """

    def __init__(self, folder: str | Path, name: str | None = None):
        given = Path(folder).expanduser()
        self.root = given.absolute()
        self.name = name or f"pcn:{folder}"
        if not self.root.is_dir():
            raise DataError(given, f"{self.name}: not a folder (a PCN KITTI car set holds {LAYOUT})")
        cars, boxes = self.root / "cars", self.root / "bboxes"
        if not cars.is_dir() or not boxes.is_dir():
            raise DataError(given, f"not a PCN KITTI car set: no {'cars' if not cars.is_dir() else 'bboxes'}/ "
                                   f"folder (expected {LAYOUT})")
        parsed: dict[str, tuple[int, str, int]] = {}
        for p in cars.glob("*.pcd"):
            key = parse_id(p.stem)
            if key is None:
                raise DataError(p, "not a PCN car id: expected cars/frame_<f>_<class>_<i>.pcd (e.g. frame_12_car_3)")
            parsed[p.stem] = key
        if not parsed:
            raise DataError(cars, f"not a PCN KITTI car set: no <id>.pcd files (expected {LAYOUT})")
        order = sorted(parsed, key=lambda i: (parsed[i][0], parsed[i][1], parsed[i][2], i))
        tracks = self._read_tracklets(parsed)
        nxt = max(tracks.values(), default=-1) + 1
        self.ids: dict[int, list[str]] = {}
        self._pcd: dict[str, Path] = {}
        self._nonfinite_files: dict[int, list[Path]] = {}  # frame -> the PCDs of its NaN/inf points (points())
        self._labels = {}
        for i in order:
            frame, cls, _ = parsed[i]
            bbox = boxes / f"{i}.txt"
            if not bbox.is_file():
                raise DataError(bbox, f"car {i} has no box (cars/{i}.pcd needs bboxes/{i}.txt)")
            if i not in tracks:
                tracks[i], nxt = nxt, nxt + 1
            self._labels.setdefault(frame, []).append(ObjectLabel(frame, tracks[i], cls, read_bbox(bbox), -1, -1.0))
            self.ids.setdefault(frame, []).append(i)
            self._pcd[i] = cars / f"{i}.pcd"
        self.track_of = tracks
        lo, hi = min(self.ids), max(self.ids)
        self._scan_paths = {f: self._pcd[self.ids[f][0]] if f in self.ids else cars for f in range(lo, hi + 1)}

    def _read_tracklets(self, parsed: dict[str, tuple[int, str, int]]) -> dict[str, int]:
        """id -> the number of the tracklet file that lists it."""
        folder = self.root / "tracklets"
        out: dict[str, int] = {}
        files = sorted(folder.glob("tracklet_*.txt")) if folder.is_dir() else []
        for p in sorted(files, key=lambda q: (len(q.stem), q.stem)):
            m = _TRACKLET_RE.match(p.stem)
            if not m:
                raise DataError(p, "not a tracklet file name: expected tracklet_<n>.txt, n a whole number")
            n = int(m.group(1))
            try:
                ids = [line.strip() for line in p.read_text().splitlines() if line.strip()]
            except (OSError, UnicodeDecodeError) as e:
                raise DataError(p, f"cannot read as text ({getattr(e, 'strerror', None) or e})") from None
            frames: dict[int, str] = {}
            classes: dict[str, list[int]] = {}  # class -> frames of this track
            for i in ids:
                if i not in parsed:
                    raise DataError(p, f"names '{i}', which has no cars/{i}.pcd")
                if i in out:
                    raise DataError(p, f"names '{i}', which "
                                       + ("it lists twice" if out[i] == n else f"tracklet_{out[i]}.txt lists too"))
                f = parsed[i][0]
                if f in frames:
                    raise DataError(p, f"names two ids of frame {f} ({frames[f]}, {i}): a track has one box a frame")
                frames[f] = i
                out[i] = n
                classes.setdefault(parsed[i][1], []).append(f)
            if len(classes) > 1:
                spans = ", ".join(f"{c} in {frame_span(fs)}" for c, fs in classes.items())
                raise DataError(p, f"track {n} changes class ({spans}); a track is one object of one class")
        return out

    def points(self, frame: int) -> np.ndarray:
        """(N, 4) float32: the union of the frame's crops (module docstring), intensity 0; an empty scan
        for a frame inside the set's range that no id names; DataError for a PCD that is not a cloud or a
        frame outside the set."""
        from .pointio import read_points

        if frame not in self._scan_paths:
            raise DataError(self._expected_scan_path(frame), f"{self.name}: no frame {frame} (frames "
                                                             f"{min(self._scan_paths)}-{max(self._scan_paths)})")
        clouds, bad = [], {}
        for i in self.ids.get(frame, []):
            xyz = read_points(self._pcd[i]).astype(np.float32)
            finite = np.isfinite(xyz).all(axis=1)
            if not finite.all():  # dropped from each crop before the union, which would merge equal NaN rows
                bad[self._pcd[i]] = int(len(xyz) - np.count_nonzero(finite))
                xyz = xyz[finite]
            clouds.append(xyz)
        if bad:
            self.nonfinite_points[frame] = sum(bad.values())
            self._nonfinite_files[frame] = list(bad)
        else:
            self.nonfinite_points.pop(frame, None)
            self._nonfinite_files.pop(frame, None)
        xyz = _union(clouds)
        return np.hstack([xyz, np.zeros((len(xyz), 1), dtype=np.float32)])

    def nonfinite_source(self, frames: list[int]) -> Path:
        """The one PCD the NaN/inf points dropped from ``frames`` came from, else the ``cars/`` folder."""
        files = {p for f in frames for p in self._nonfinite_files.get(f, [])}
        return files.pop() if len(files) == 1 else self.root / "cars"

    def _expected_scan_path(self, frame: int) -> Path:
        return self.root / "cars" / f"frame_{frame}_*.pcd"

    def timestamp(self, frame: int) -> float:
        """NaN: PCN's car sets carry no scan times."""
        return float("nan")


def _union(clouds: list[np.ndarray]) -> np.ndarray:
    """(N, 3) float32: the rows of ``clouds`` in order, each exact row kept as many times as the one cloud
    that holds it most often holds it (so a point two crops share is kept once)."""
    if not clouds:
        return np.zeros((0, 3), dtype=np.float32)
    keys = []
    for c in clouds:
        c = np.ascontiguousarray(c, dtype=np.float32).reshape(-1, 3)
        rows = c.view(np.dtype((np.void, 12))).ravel()
        _, inverse = np.unique(rows, return_inverse=True)
        inverse = inverse.ravel()
        order = np.argsort(inverse, kind="stable")
        first = np.r_[0, np.flatnonzero(np.diff(inverse[order])) + 1]
        rank = np.empty(len(c), dtype=np.int64)
        rank[order] = np.arange(len(c)) - np.repeat(first, np.diff(np.r_[first, len(c)]))
        keys.append(np.hstack([c.view(np.uint32), rank.astype(np.uint32)[:, None]]))
    allk = np.ascontiguousarray(np.vstack(keys))
    _, index = np.unique(allk.view(np.dtype((np.void, 16))).ravel(), return_index=True)
    return np.vstack(clouds).astype(np.float32)[np.sort(index)]
