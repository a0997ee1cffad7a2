"""``kitti-io extract`` and ``kitti-io info`` as library functions, and the one ``--frames`` parser.

``extract`` writes, under an output folder:
  * ``crops.csv``: one row per (frame, vehicle) with the columns of :data:`kitti_io.crops.CROP_COLUMNS`
    (``cx, cy, cz``: the box's geometric centre in the velodyne frame; ``yaw``: the box yaw about +z);
  * ``crops/<frame>_<track_id>.pcd``: the crop's points (velodyne frame; none for an empty crop);
  * ``pairs.csv``: ``track_id, frame_a, frame_b``;
  * ``extract.json``: the sequence, frames, classes and interval it was made with, and
    ``nonfinite_points`` ({frame: count} of scan points with NaN/inf coordinates that were dropped).
It is resumable: finished frames are logged to ``.progress.jsonl`` as they complete, each with the size
and SHA-256 of its crop files; a re-run with the same settings checks those files and continues,
redoing any frame whose files are missing or differ. Every file is written atomically
(:mod:`kitti_io.atomic`), and one extract at a time holds the folder (:func:`kitti_io.runlock.run_lock`).
"""
from __future__ import annotations

import contextlib
import json
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .atomic import atomic_open, atomic_to_csv, atomic_write_json, file_record, verify_file
from .crops import CROP_COLUMNS, DEFAULT_CLASSES, frame_crops, make_pairs
from .drive import Drive
from .errors import DataError
from .pointio import write_points
from .progress import progress as progress_bar
from .runlock import LOCK_NAME, run_lock

MANIFEST = "extract.json"
PROGRESS = ".progress.jsonl"
_RANGE = re.compile(r"(\d*)-(\d*)|(\d+)")
_LISTED = 5  # missing frames named in an error


def frame_runs(frames: list[int], most: int = 4) -> str:
    """[0, 1, 2, 5, 6] -> '0-2, 5-6' (the first ``most`` runs, then how many more)."""
    runs: list[list[int]] = []
    for f in frames:
        if runs and f == runs[-1][1] + 1:
            runs[-1][1] = f
        else:
            runs.append([f, f])
    text = ", ".join(f"{a}-{b}" if b > a else str(a) for a, b in runs[:most])
    return text + (f" and {len(runs) - most} more runs" if len(runs) > most else "")


def check_frames(drive: Drive, frames: list[int], default: bool = False) -> list[int]:
    """``frames`` when every one has a scan; else a DataError naming the first missing scan file and
    listing the missing frames (``default``: the range was not asked for but is the drive's default).
    """
    have = set(drive.frames)
    missing = [f for f in frames if f not in have]
    if not missing:
        return frames
    listed = (", ".join(map(str, missing[:_LISTED]))
              + (f", ... ({len(missing)} in all)" if len(missing) > _LISTED else ""))
    one = len(missing) == 1
    what = f"frame {listed}" if one else f"frames {listed}"
    if default:
        what += (f" {'has no scan' if one else 'have no scans'} but lie{'s' if one else ''} inside the default "
                 f"range {frames[0]}-{frames[-1]} (first to last scan)")
    else:
        what += " requested but " + ("its scan is missing" if one else "their scans are missing")
    raise DataError(drive.scan_path(missing[0]), f"{what}; scans present: {frame_runs(drive.frames) or 'none'}; "
                                                 f"pass --frames A-B to stay clear of {'it' if one else 'them'}")


def parse_frames(text: str | None, drive: Drive) -> list[int]:
    """The ``--frames`` option of every command -> an ascending list of frame indices.

    ``'A-B'``: A to B inclusive; ``'A-'``: A to the drive's last scan; ``'-B'``: its first scan to B;
    ``'A'``: frame A alone. None: the default range, the first to the last frame with a scan (labels
    past the scans, as in a partial download, are not part of it). A drive of independent frames (not
    ``drive.sequential``: the KITTI object benchmark) has no gaps: a range is the frames of it that
    have a scan, and the default every frame with a scan.

    Raises:
        DataError: anything else (a malformed or empty range, B < A), no scans at all, or a frame of
            the range whose scan is missing, inside an asked or the default range (names the file); for
            independent frames, a range without a scan.
    """
    have = drive.frames
    if text is None:
        if not have:
            raise DataError(drive.scan_path(0).parent, "no velodyne scans found for this drive")
        if not drive.sequential:
            return list(have)
        return check_frames(drive, list(range(have[0], have[-1] + 1)), default=True)
    m = _RANGE.fullmatch(text.strip())
    if not m or text.strip() == "-":
        raise DataError(None, f"--frames '{text}': expected A-B, A- (to the last scan), -B (from the first) "
                              "or A, with frame indices >= 0")
    if m.group(3) is not None:
        lo = hi = int(m.group(3))
    else:
        if not have and "" in (m.group(1), m.group(2)):
            raise DataError(drive.scan_path(0).parent, "no velodyne scans found for this drive")
        lo = int(m.group(1)) if m.group(1) else have[0]
        hi = int(m.group(2)) if m.group(2) else have[-1]
        if hi < lo:
            raise DataError(None, f"--frames '{text}': empty range {lo}-{hi} (scans: {frame_runs(have) or 'none'})")
    if not drive.sequential:
        inside = [f for f in have if lo <= f <= hi]
        if not inside:
            raise DataError(drive.scan_path(lo), f"--frames '{text}': no frame of {drive.name} in {lo}-{hi} has a "
                                                 f"scan; scans present: {frame_runs(have) or 'none'}")
        return inside
    return check_frames(drive, list(range(lo, hi + 1)))


def nonfinite_note(drive: Drive, counts: dict[int, int]) -> str | None:
    """One line saying how many points with NaN/inf coordinates were dropped, or None when none were."""
    if not counts:
        return None
    total = sum(counts.values())
    frames = sorted(counts)
    if len(frames) == 1:
        return f"note: {drive.nonfinite_source(frames)}: {total} points with NaN/inf coordinates dropped"
    return (f"note: {drive.nonfinite_source(frames)}: {total} points with NaN/inf coordinates dropped "
            f"from {len(frames)} scans (frames {frame_runs(frames)})")


@contextlib.contextmanager
def _writing(path: Path):
    """An OSError (ENOSPC, EACCES, ...) in the block -> DataError ``cannot write: <reason>`` naming ``path``."""
    try:
        yield
    except OSError as e:
        raise DataError(path, f"cannot write: {e.strerror or e}") from None


@contextlib.contextmanager
def _appending(path: Path):
    """``path`` opened for appending; failures to open or close are DataErrors naming it. After an error
    in the block, a failing close (flushing the rest of a failed write) is ignored: the first error counts."""
    with _writing(path):
        f = open(path, "a")
    try:
        yield f
    except BaseException:
        with contextlib.suppress(OSError):
            f.close()
        raise
    with _writing(path):
        f.close()


def _check_out(out: Path, settings: dict) -> None:
    """Refuse an output path that is a file, or a folder holding something other than this extract."""
    if out.exists() and not out.is_dir():
        raise DataError(out, "output path exists and is not a folder")
    manifest = out / MANIFEST
    if out.is_dir() and any(p.name != LOCK_NAME for p in out.iterdir()):
        if not manifest.is_file():
            raise DataError(out, "output folder is not empty and holds no earlier extract; choose another --out")
        try:
            old = json.loads(manifest.read_text())
        except (OSError, ValueError):
            raise DataError(manifest, "is not a readable extract manifest; choose another --out") from None
        if not isinstance(old, dict) or {k: old.get(k) for k in settings} != settings:
            raise DataError(manifest, f"holds an extract with other settings {old}; choose another --out")


def _verified(out: Path, rec: dict) -> bool:
    """Whether every non-empty crop of a logged frame has its file, matching the size and digest logged."""
    files = rec.get("files", {})
    want = {f"{r['frame']:06d}_{r['track_id']}.pcd" for r in rec["rows"] if r["num_points"]}
    return set(files) == want and all(verify_file(out / "crops" / name, files[name]) for name in want)


def _prepare_out(out: Path, settings: dict) -> dict[int, dict]:
    """Write the manifest, keep the logged frames whose files verify; return them (frame -> record)."""
    crops_dir = out / "crops"
    # The manifest first: a folder that holds anything else but no manifest is refused as foreign.
    with _writing(out / MANIFEST):
        atomic_write_json(out / MANIFEST, settings)
    with _writing(crops_dir):
        crops_dir.mkdir(exist_ok=True)
        # Temporaries of a run killed mid-write; this run holds the lock, so no one else is writing them.
        for tmp in [*out.glob(".*.tmp"), *crops_dir.glob(".*.tmp")]:
            tmp.unlink()
    done = _read_progress(out / PROGRESS)
    bad = [f for f, rec in done.items() if not _verified(out, rec)]
    if bad:
        print(f"note: {crops_dir}: crop files of {len(bad)} finished frames are missing or differ from the "
              f"log; redoing frames {frame_runs(sorted(bad))}", file=sys.stderr)
    done = {f: rec for f, rec in sorted(done.items()) if f not in bad}
    # Rewrite the log with only its verified, complete records, so that new records never follow a
    # cut-off line.
    with _writing(out / PROGRESS), atomic_open(out / PROGRESS, "w") as log:
        for rec in done.values():
            log.write(json.dumps(rec) + "\n")
    return done


def _read_progress(progress: Path) -> dict[int, dict]:
    """Records logged by an earlier run, by frame; a line cut short by an interruption ends the log."""
    done: dict[int, dict] = {}
    if progress.is_file():
        for line in progress.read_text().splitlines():
            try:
                rec = json.loads(line)
                frame, _ = int(rec["frame"]), list(rec["rows"])
            except (json.JSONDecodeError, KeyError, TypeError, ValueError):
                break  # that frame and any after it are redone
            done[frame] = rec
    return done


def _extract_frame(drive: Drive, frame: int, classes: tuple[str, ...], out: Path) -> dict:
    """Write the crop files of one frame; its log record (rows, file records, NaN/inf points dropped)."""
    rows, files = [], {}
    for crop in frame_crops(drive, frame, classes):
        if len(crop.points):
            path = out / "crops" / f"{crop.key}.pcd"
            write_points(path, crop.points[:, :3])
            with _writing(path):
                files[path.name] = file_record(path)
        rows.append(crop.row())
    return {"frame": frame, "rows": rows, "files": files, "nonfinite": drive.nonfinite_points.get(frame, 0)}


@dataclass
class ExtractResult:
    crops: pd.DataFrame
    pairs: pd.DataFrame
    out: Path
    nonfinite: dict[int, int] = field(default_factory=dict)  # frame -> NaN/inf points dropped


def extract(drive: Drive, out: str | Path, frames: list[int] | None = None,
            classes: tuple[str, ...] = DEFAULT_CLASSES, interval: int = 1,
            progress: bool | None = None) -> ExtractResult:
    """Cut every vehicle of ``classes`` out of ``frames`` and write crops, point files and pairs.

    ``frames``: default :func:`parse_frames` ``(None, drive)``; every frame must have a scan.
    ``progress``: show a bar (None: only when stderr is a terminal).

    Raises:
        DataError: a missing scan, a foreign or differently made ``out``, another extract writing
            ``out``, or a failed write (``cannot write: No space left on device``, naming the file).
    """
    out = Path(out)
    frames = parse_frames(None, drive) if frames is None else check_frames(drive, list(frames))
    settings = {"seq": drive.name, "source": str(drive.root), "frames": [frames[0], frames[-1]] if frames else [],
                "classes": list(classes), "interval": interval}
    _check_out(out, settings)
    with _writing(out):
        out.mkdir(parents=True, exist_ok=True)
    with run_lock(out, "kitti-io extract"):
        done = _prepare_out(out, settings)
        log_path = out / PROGRESS
        with _appending(log_path) as log:
            for frame in progress_bar(frames, desc=f"extract {drive.name}", unit="frame", progress=progress):
                if frame in done:
                    continue
                rec = _extract_frame(drive, frame, classes, out)
                with _writing(log_path):
                    log.write(json.dumps(rec) + "\n")
                    log.flush()
                done[frame] = rec
        if list(done) != sorted(done):  # frames redone after later ones: the log in frame order again
            with _writing(log_path), atomic_open(log_path, "w") as log:
                log.writelines(json.dumps(done[f]) + "\n" for f in sorted(done))
        rows = [r for f in frames if f in done for r in done[f]["rows"]]
        crops = pd.DataFrame(rows, columns=CROP_COLUMNS).sort_values(["frame", "track_id"]).reset_index(drop=True)
        pairs = make_pairs(crops, interval)
        nonfinite = {f: done[f]["nonfinite"] for f in frames if done.get(f, {}).get("nonfinite")}
        for name, df in (("crops.csv", crops), ("pairs.csv", pairs)):
            with _writing(out / name):
                atomic_to_csv(df, out / name)
        with _writing(out / MANIFEST):
            atomic_write_json(out / MANIFEST,
                              {**settings, "nonfinite_points": {str(f): n for f, n in nonfinite.items()}})
    return ExtractResult(crops, pairs, out, nonfinite)


def info(drive: Drive, classes: tuple[str, ...] | None = None, progress: bool | None = None,
         frames: list[int] | None = None) -> dict:
    """Frames, tracks by class and quantiles of points per crop (per class) of a drive.

    ``frames``: those whose crops are counted (default :func:`parse_frames` ``(None, drive)``; none for
    a drive without scans).
    ``nonfinite_points``: frame -> points with NaN/inf coordinates dropped from the scans read.
    """
    if frames is None:
        frames = parse_frames(None, drive) if drive.frames else []
    frames = check_frames(drive, list(frames))
    types = drive.object_types()
    result = {
        "seq": drive.name, "source": str(drive.root), "frames_with_scans": len(drive.frames),
        "first_frame": drive.frames[0] if drive.frames else None,
        "last_frame": drive.frames[-1] if drive.frames else None,
        "frames_with_labels": len(drive.label_frames), "tracks_by_class": types, "points_per_crop": {},
        "frames": [frames[0], frames[-1]] if frames else [],
    }
    classes = tuple(types) if classes is None else classes
    counts: dict[str, list[int]] = {c: [] for c in classes}
    for frame in progress_bar(frames, desc=f"info {drive.name}", unit="frame", progress=progress):
        for crop in frame_crops(drive, frame, classes):
            counts[crop.type].append(len(crop.points))
    for c, n in counts.items():
        if n:
            q = np.quantile(np.array(n), [0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 1.0])
            result["points_per_crop"][c] = {"crops": len(n), **{f"q{int(p*100):02d}": float(v) for p, v in
                                                                 zip([0, .1, .25, .5, .75, .9, 1], q)}}
    result["nonfinite_points"] = {f: drive.nonfinite_points[f] for f in frames if f in drive.nonfinite_points}
    return result
