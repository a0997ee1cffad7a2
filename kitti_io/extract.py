"""``kitti-io extract`` and ``kitti-io info`` as library functions.

``extract`` writes, under an output folder:
  * ``crops.csv``: one row per (frame, vehicle) with the columns of :data:`kitti_io.crops.CROP_COLUMNS`
    (``cx, cy, cz``: the box's geometric centre in the velodyne frame; ``yaw``: the box yaw about +z);
  * ``crops/<frame>_<track_id>.pcd``: the crop's points (velodyne frame; none for an empty crop);
  * ``pairs.csv``: ``track_id, frame_a, frame_b``;
  * ``extract.json``: the sequence, frames, classes and interval it was made with.
It is resumable: finished frames are logged to ``.progress.jsonl`` as they complete, and a re-run with
the same settings continues from there.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from .progress import progress as progress_bar

from .crops import CROP_COLUMNS, DEFAULT_CLASSES, frame_crops, make_pairs
from .drive import Drive
from .errors import DataError
from .pointio import write_points

MANIFEST = "extract.json"
PROGRESS = ".progress.jsonl"


def parse_frames(text: str | None, drive: Drive) -> list[int]:
    """'A-B' (inclusive) or 'A' -> frame list; None -> every frame with a scan.

    Raises:
        DataError: malformed range, or a requested frame whose scan is missing (names the file).
    """
    if not text:
        if not drive.frames:
            raise DataError(drive.scan_path(0).parent, "no velodyne scans found for this drive")
        return drive.frames
    try:
        a, _, b = text.partition("-")
        lo, hi = int(a), int(b) if b else int(a)
    except ValueError:
        raise DataError(None, f"--frames '{text}': expected A-B or A (frame indices)") from None
    if hi < lo or lo < 0:
        raise DataError(None, f"--frames '{text}': empty or negative range")
    have = set(drive.frames)
    for f in range(lo, hi + 1):
        if f not in have:
            raise DataError(drive.scan_path(f), f"frame {f} requested but its scan is missing")
    return list(range(lo, hi + 1))


def _atomic_csv(df: pd.DataFrame, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    df.to_csv(tmp, index=False)
    os.replace(tmp, path)


def _prepare_out(out: Path, settings: dict) -> tuple[list[dict], set[int]]:
    """Create or reuse the output folder; return the rows and frames finished by an earlier run."""
    if out.exists() and not out.is_dir():
        raise DataError(out, "output path exists and is not a folder")
    manifest = out / MANIFEST
    if out.is_dir() and any(out.iterdir()):
        if not manifest.is_file():
            raise DataError(out, "output folder is not empty and holds no earlier extract; choose another --out")
        old = json.loads(manifest.read_text())
        if old != settings:
            raise DataError(manifest, f"holds an extract with other settings {old}; choose another --out")
    try:
        (out / "crops").mkdir(parents=True, exist_ok=True)
        manifest.write_text(json.dumps(settings, indent=1))
    except OSError as e:
        raise DataError(out, f"cannot write the output folder ({e.strerror})") from None
    rows, done = _read_progress(out / PROGRESS)
    # Rewrite the log with only its complete records, so that new records never follow a cut-off line.
    with open(out / PROGRESS, "w") as log:
        for frame in sorted(done):
            log.write(json.dumps({"frame": frame, "rows": [r for r in rows if r["frame"] == frame]}) + "\n")
    return rows, done


def _read_progress(progress: Path) -> tuple[list[dict], set[int]]:
    """Rows and frame indices logged by an earlier run; a line cut short by an interruption ends it."""
    rows: list[dict] = []
    done: set[int] = set()
    if progress.is_file():
        for line in progress.read_text().splitlines():
            try:
                rec = json.loads(line)
                frame, frame_rows = int(rec["frame"]), rec["rows"]
            except (json.JSONDecodeError, KeyError, TypeError, ValueError):
                break  # that frame and any after it are redone
            rows.extend(frame_rows)
            done.add(frame)
    return rows, done


@dataclass
class ExtractResult:
    crops: pd.DataFrame
    pairs: pd.DataFrame
    out: Path


def extract(drive: Drive, out: str | Path, frames: list[int] | None = None,
            classes: tuple[str, ...] = DEFAULT_CLASSES, interval: int = 1,
            progress: bool | None = None) -> ExtractResult:
    """Cut every vehicle of ``classes`` out of ``frames`` and write crops, point files and pairs.

    ``progress``: show a bar (None: only when stderr is a terminal).
    """
    out = Path(out)
    frames = drive.frames if frames is None else list(frames)
    settings = {"seq": drive.name, "source": str(drive.root), "frames": [frames[0], frames[-1]] if frames else [],
                "classes": list(classes), "interval": interval}
    rows, done = _prepare_out(out, settings)
    with open(out / PROGRESS, "a") as log:
        for frame in progress_bar(frames, desc=f"extract {drive.name}", unit="frame", progress=progress):
            if frame in done:
                continue
            frame_rows = []
            for crop in frame_crops(drive, frame, classes):
                if len(crop.points):
                    write_points(out / "crops" / f"{crop.key}.pcd", crop.points[:, :3])
                frame_rows.append(crop.row())
            log.write(json.dumps({"frame": frame, "rows": frame_rows}) + "\n")
            log.flush()
            rows.extend(frame_rows)
    crops = pd.DataFrame(rows, columns=CROP_COLUMNS)
    crops = crops[crops["frame"].isin(frames)].sort_values(["frame", "track_id"]).reset_index(drop=True)
    pairs = make_pairs(crops, interval)
    _atomic_csv(crops, out / "crops.csv")
    _atomic_csv(pairs, out / "pairs.csv")
    return ExtractResult(crops, pairs, out)


def info(drive: Drive, classes: tuple[str, ...] | None = None, progress: bool | None = None) -> dict:
    """Frames, tracks by class and quantiles of points per crop (per class) of a drive."""
    types = drive.object_types()
    result = {
        "seq": drive.name, "source": str(drive.root), "frames_with_scans": len(drive.frames),
        "first_frame": drive.frames[0] if drive.frames else None,
        "last_frame": drive.frames[-1] if drive.frames else None,
        "frames_with_labels": len(drive.label_frames), "tracks_by_class": types, "points_per_crop": {},
    }
    classes = tuple(types) if classes is None else classes
    counts: dict[str, list[int]] = {c: [] for c in classes}
    for frame in progress_bar(drive.frames, desc=f"info {drive.name}", unit="frame", progress=progress):
        for crop in frame_crops(drive, frame, classes):
            counts[crop.type].append(len(crop.points))
    for c, n in counts.items():
        if n:
            q = np.quantile(np.array(n), [0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 1.0])
            result["points_per_crop"][c] = {"crops": len(n), **{f"q{int(p*100):02d}": float(v) for p, v in
                                                                 zip([0, .1, .25, .5, .75, .9, 1], q)}}
    return result
