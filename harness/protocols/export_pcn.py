"""The crops of a sequence in PCN's KITTI car layout, for other completion methods (``harness export``).

The field's common exchange format for real LiDAR cars is the KITTI set of PCN (Yuan et al.), which
PoinTr and GRNet read too. This module writes a sequence's crops in it, so that any method with a KITTI
loader completes exactly the crops the harness measures, in exactly the box the harness would complete
them in. Into ``ctx.out``:

- ``cars/<id>.pcd``: the crop's points, xyz in the velodyne (sensor) frame, binary float32 PCD as
  Open3D writes it (:func:`kitti_io.pointio.pcd_bytes`);
- ``bboxes/<id>.txt``: the 8 corners of the box, one corner per line, 3 numbers (``%.18e``);
- ``tracklets/tracklet_<track_id>.txt``: the ids of one track, one per line, in frame order;
- ``KITTI.json``: the category file, one taxonomy per class, every id in its ``test`` list;
- ``crops.csv``: every id with its sequence, frame, track, class, points, box, canonical transform and
  the digest of its points (:data:`EXPORT_COLUMNS`; what ``--model files:DIR`` reads to use an outside
  method's completions, :class:`harness.completion.methods.FilesMethod`);
- ``export.json``: the counts (crops left out for having fewer than ``min_points`` points included),
  the settings and the provenance; ``export_run.json``: the settings manifest (a re-run with others is refused).

Where each format detail comes from (the writer and the readers the layout is made for):

- ids ``frame_<f>_car_<i>``, the three folders, ``tracklet_<n>.txt`` holding one id per line (appended
  frame by frame), only crops with points written, ``np.savetxt`` of the (8, 3) corners:
  wentaoyuan/pcn ``kitti_util/process_kitti_raw.py``. Its ``<i>`` is the object's index among the
  frame's tracklets; here it is the track id (``<f>`` is the frame number in both), so an id stays the
  same whatever ``--classes`` or ``--frames`` are, and names its track. wentaoyuan/pcn
  ``kitti_registration.py`` reads the frame back as ``id.split('_')[1]``, which holds for these ids;
  classes other than Car are spelled ``frame_<f>_<class>_<t>`` (PCN writes Cars only).
- the corner order, PCN's tracklet box in ``process_kitti_raw.py``: box-local
  ``(-l/2, +w/2, 0), (-l/2, -w/2, 0), (+l/2, -w/2, 0), (+l/2, +w/2, 0)``, then the same four at height
  ``h``, turned by the yaw and moved to the bottom centre. The readers rely on it: the centre is
  ``(min + max) / 2`` of the corners, the heading ``atan2`` of corner 3 minus corner 0, the scale the
  x extent from corner 0 to corner 3, i.e. the length (yuxumin/PoinTr ``datasets/data_transforms.py``
  and hzxie/GRNet ``utils/data_transforms.py``, ``NormalizeObjectPose``, both after wentaoyuan/pcn
  ``test_kitti.py``).
- the folder names and ``KITTI.json``: yuxumin/PoinTr ``DATASET.md`` and
  ``cfgs/dataset_configs/KITTI.yaml`` (``data/KITTI/cars/%s.pcd``, ``data/KITTI/bboxes/%s.txt``,
  ``data/KITTI/KITTI.json``); hzxie/GRNet ``config.py`` (``DATASETS.KITTI``). The JSON is a list of
  taxonomies with the keys ``taxonomy_id``, ``taxonomy_name``, ``test``, ``train``, ``val``, read by
  yuxumin/PoinTr ``datasets/KITTIDataset.py`` (which asserts the subset is ``test``) and hzxie/GRNet
  ``utils/data_loaders.py`` (``KittiDataLoader``); both only use ``test``, so every id goes there.
  ``taxonomy_id`` is a label only (the loaders group metrics and name output folders by it).

The box in ``bboxes/`` is the box of the chosen box source (:class:`harness.inputs.box_sources.BoxSource`,
:meth:`harness.inputs.crops.CropSet.completion_box`), the one a completion by the harness would be made in: the
labelled box with ``gt``, a perturbed one with ``noisy``, one fitted to the points with ``estimated``
(labelled sizes, no labelled pose), the pipeline's with ``detected`` (whose crops are its clusters).

Normalised by its box, as the loaders do, a car lands in the project's canonical frame exactly
(:mod:`kitti_io.canonical`): ``q = ((p - c) @ Rz(yaw)) / scale @ S``, ``c`` the box centre (``cx, cy, cz``
of crops.csv), ``scale`` the box length, ``S`` the swap of y and z. A completion made in that frame
goes back to the sensor frame with ``p = (q @ S) * scale @ Rz(yaw).T + c`` (:func:`kitti_io.canonical.from_canonical`).

A re-run into the same folder with the same settings rewrites nothing: every file whose bytes are
already right is left alone (an interrupted run is finished, temporaries of a killed one removed), and
``export.json`` keeps the provenance of the run that first wrote it.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harness.inputs.box_sources import BoxSource, config_dict
from harness.runs.run_context import RunContext
from harness.runs.run_folder import (
    MULTI_MANIFEST,
    SEVERAL,
    TMP_NAME,
    check_run_folder,
    claim_run_folder,
    guarded,
    writing,
)
from kitti_io.atomic import atomic_write_bytes
from kitti_io.boxes import Box
from kitti_io.crops import DEFAULT_CLASSES
from kitti_io.errors import SettingError
from kitti_io.pcn_set import box_from_corners, pcn_corners, read_bbox  # the one corner reader; re-exported
from kitti_io.pointio import pcd_bytes

__all__ = ["ExportConfig", "ExportResult", "run_export", "run_export_sequences", "export_settings", "crop_id",
           "pcn_corners", "bbox_text", "box_from_corners", "read_bbox", "EXPORT_COLUMNS", "MANIFEST", "SUMMARY",
           "CATEGORY_FILE", "DEFAULT_MIN_POINTS"]

#: the settings manifest of an export folder (:func:`export_settings`); a re-run with others is refused.
MANIFEST = "export_run.json"
#: counts, settings and provenance of the export.
SUMMARY = "export.json"
#: the category file (yuxumin/PoinTr cfgs/dataset_configs/KITTI.yaml, hzxie/GRNet config.py).
CATEGORY_FILE = "KITTI.json"
#: PCN writes every crop with at least one point (process_kitti_raw.py: ``car_points.shape[0] > 0``).
DEFAULT_MIN_POINTS = 1
FORMAT_VERSION = 1
FOLDERS = ("cars", "bboxes", "tracklets")


#: crops.csv. x, y, z: the box's bottom centre (kitti_io.boxes.Box), l, w, h, yaw, all velodyne frame,
#: metres and radians: the box in bboxes/<id>.txt. cx, cy, cz, yaw, scale: the canonical transform
#: q = ((p - (cx, cy, cz)) @ Rz(yaw)) / scale @ S (kitti_io.canonical; scale = l). crop_sha256: the digest
#: of the crop's points by which ``--model files:DIR`` finds an outside method's completion of it
#: (:func:`harness.completion.methods.crop_digest`).
EXPORT_COLUMNS = ["id", "seq", "frame", "track_id", "class", "n_points", "x", "y", "z", "l", "w", "h", "yaw",
                  "cx", "cy", "cz", "scale", "crop_sha256"]



@dataclass(frozen=True)
class ExportConfig:
    """Settings of ``harness export`` (they go into the manifest; a re-run with others is refused).

    Attributes:
        classes: the object classes exported (KITTI spelling).
        box_source: the box written to ``bboxes/`` (:class:`harness.inputs.box_sources.BoxSource`).
        min_points: crops with fewer points are left out (and counted in ``export.json``); 1, PCN's rule,
            leaves out only empty crops.
    """

    classes: tuple[str, ...] = DEFAULT_CLASSES
    box_source: BoxSource = field(default_factory=BoxSource)
    min_points: int = DEFAULT_MIN_POINTS

    def __post_init__(self) -> None:
        """Raises :class:`kitti_io.errors.SettingError` naming the bad setting (``--min-points`` on the command line)."""  # noqa: E501
        if (isinstance(self.min_points, bool) or not isinstance(self.min_points, (int, np.integer))
                or self.min_points < 1):
            raise SettingError(f"{{}} must be an integer >= 1, got {self.min_points}", "min_points")
        if not self.classes:
            raise SettingError("{} must name at least one class", "classes")
        if not isinstance(self.box_source, BoxSource):
            raise SettingError("{} must be a harness.inputs.box_sources.BoxSource", "box_source")

    def to_dict(self) -> dict:
        return config_dict(self)


@dataclass
class ExportResult:
    """``table``: crops.csv (:data:`EXPORT_COLUMNS`); ``summary``: export.json (with its provenance);
    ``written``: the files this run wrote, relative to ``out`` ([] for a re-run that found everything
    in place); ``rows`` is ``table``."""

    table: object
    summary: dict
    out: Path
    written: list[str] = field(default_factory=list)

    @property
    def rows(self):
        return self.table


# ------------------------------------------------------------------------------------- the formats


def crop_id(frame: int, track_id: int, cls: str = "Car") -> str:
    """The file id of a crop: ``frame_<frame>_car_<track_id>`` (PCN's spelling, with the track id as its
    index), ``frame_<frame>_<class, lower case>_<track_id>`` for other classes."""
    name = "car" if cls == "Car" else cls.lower()
    return f"frame_{int(frame)}_{name}_{int(track_id)}"


def bbox_text(box: Box) -> str:
    """``bboxes/<id>.txt`` of ``box``: the corners as ``np.savetxt`` writes them by default (``%.18e``,
    space separated, one corner per line), as wentaoyuan/pcn process_kitti_raw.py does."""
    return "".join(" ".join(f"{v:.18e}" for v in row) + "\n" for row in pcn_corners(box))


# ------------------------------------------------------------------------------------- the run


def export_settings(drive, frames: list[int], config: ExportConfig) -> dict:
    """The settings of an export (as JSON reads them back): the format version, the sequence and its
    source, the first and last frame and ``config``."""
    return json.loads(json.dumps({"format": FORMAT_VERSION, "seq": drive.name, "source": str(drive.root),
                                  "frames": [frames[0], frames[-1]] if frames else [], **config.to_dict()}))


@guarded("export")
def run_export(drive, ctx: RunContext | str | Path, config: ExportConfig | None = None,
               frames: list[int] | None = None) -> ExportResult:
    """Write the crops of ``drive`` in PCN's KITTI layout into ``ctx.out`` (module docstring).

    Args:
        drive: the sequence (a :class:`kitti_io.drive.Drive`).
        ctx: the :class:`harness.runs.run_context.RunContext` (output folder, progress, command line and KITTI
            root of the provenance), or an output folder path (the default context there).
        config: the settings (None: ``ExportConfig()``).
        frames: the frames to export (None: every frame with a scan).

    Raises:
        DataError: bad frames or data (:func:`harness.inputs.crops.load_crops`), an output folder that holds
            another run or an export with other settings, a failed write (naming the file).
    """
    import pandas as pd

    from harness.inputs.crops import load_crops, parse_frames
    from kitti_io.extract import check_frames

    ctx = RunContext.of(ctx)
    config = config or ExportConfig()
    frames = parse_frames(None, drive) if frames is None else check_frames(drive, [int(f) for f in frames])
    cs = load_crops(drive, frames, config.classes, 1, ctx.progress, box_source=config.box_source)
    out = _claim(ctx.out, export_settings(drive, frames, config))
    _remove_temporaries(out)
    rows, points, left_out = _exported(cs, config)
    table = pd.DataFrame(rows, columns=EXPORT_COLUMNS)
    written: list[str] = []
    for row, pts in zip(rows, points):
        box = Box(*(row[k] for k in ("x", "y", "z", "l", "w", "h", "yaw")))
        _put(out, f"cars/{row['id']}.pcd", pcd_bytes(pts), written)
        _put(out, f"bboxes/{row['id']}.txt", bbox_text(box).encode(), written)
    tracks = _tracklets(table)
    for track_id, ids in tracks.items():
        _put(out, f"tracklets/tracklet_{track_id}.txt", "".join(f"{i}\n" for i in ids).encode(), written)
    _put(out, CATEGORY_FILE, _categories(table, config.classes).encode(), written)
    _put(out, "crops.csv", table.to_csv(index=False, lineterminator="\n").encode(), written)
    summary = _summary(drive, frames, config, table, left_out, len(cs.crops), tracks)
    summary = _put_summary(out / SUMMARY, summary, lambda: ctx.provenance(_run_config(drive, frames, config, ctx)),
                           written)
    return ExportResult(table, summary, out, written)


def _holds(path: Path, obj) -> bool:
    """Whether the JSON file ``path`` holds ``obj`` (False when missing or unreadable)."""
    try:
        return path.is_file() and json.loads(path.read_text()) == obj
    except (OSError, ValueError):
        return False


def _claim(out: Path, settings: dict) -> Path:
    """:func:`harness.runs.run_folder.claim_run_folder` of ``out`` for an export, leaving a manifest that already
    holds ``settings`` untouched (a re-run rewrites nothing)."""
    if not _holds(out / MANIFEST, settings):
        return claim_run_folder(out, MANIFEST, settings, "export", make=FOLDERS)
    out = check_run_folder(out, "export")
    for sub in FOLDERS:
        with writing(out / sub):
            (out / sub).mkdir(exist_ok=True)
    return out


def _exported(cs, config: ExportConfig) -> tuple[list[dict], list[np.ndarray], dict[str, int]]:
    """crops.csv rows and the points of every crop with at least ``min_points`` points (by frame, track),
    and the crops left out by class."""
    from harness.completion.methods import crop_digest

    rows, points, left_out = [], [], {c: 0 for c in config.classes}
    for key in sorted(cs.crops):
        c = cs.crops[key]
        if len(c.points) < config.min_points:
            left_out[c.type] = left_out.get(c.type, 0) + 1
            continue
        box = cs.completion_box(key, config.box_source)
        centre = box.center
        rows.append({"id": crop_id(c.frame, c.track_id, c.type), "seq": c.seq, "frame": int(c.frame),
                     "track_id": int(c.track_id), "class": c.type, "n_points": int(len(c.points)),
                     "x": box.x, "y": box.y, "z": box.z, "l": box.l, "w": box.w, "h": box.h, "yaw": box.yaw,
                     "cx": float(centre[0]), "cy": float(centre[1]), "cz": float(centre[2]), "scale": box.l,
                     "crop_sha256": crop_digest(c.points)})
        points.append(np.asarray(c.points)[:, :3])
    return rows, points, left_out


def _tracklets(table) -> dict[int, list[str]]:
    """track id -> its ids in frame order (only tracks with an exported crop, as PCN writes them)."""
    out: dict[int, list[str]] = {}
    for row in table.sort_values(["track_id", "frame"]).itertuples(index=False):
        out.setdefault(int(row.track_id), []).append(row.id)
    return out


def _categories(table, classes: tuple[str, ...]) -> str:
    """KITTI.json: one taxonomy per class, its ids (frame, track order) in ``test``, ``train`` and ``val`` empty."""
    cats = [{"taxonomy_id": f"kitti-{c.lower()}", "taxonomy_name": c,
             "test": [str(i) for i in table.loc[table["class"] == c, "id"]], "train": [], "val": []} for c in classes]
    return json.dumps(cats, indent=4) + "\n"


def _summary(drive, frames, config: ExportConfig, table, left_out: dict, crops: int, tracks: dict) -> dict:
    """export.json without its provenance."""
    return {"seq": drive.name, "source": str(drive.root), "frames": [frames[0], frames[-1]] if frames else [],
            "classes": list(config.classes), "box_source": config.box_source.settings(),
            "box_source_description": config.box_source.describe(), "min_points": config.min_points,
            "crops": int(crops), "exported": int(len(table)), "left_out": int(sum(left_out.values())),
            "left_out_by_class": {k: int(v) for k, v in left_out.items()}, "tracks": len(tracks),
            "exported_by_class": {c: int((table["class"] == c).sum()) for c in config.classes},
            "layout": {"cars": "cars/<id>.pcd: xyz, velodyne frame, binary float32 PCD",
                       "bboxes": "bboxes/<id>.txt: 8 corners (PCN order), one per line, of the box_source box",
                       "tracklets": "tracklets/tracklet_<track_id>.txt: the track's ids, one per line, frame order",
                       "category_file": f"{CATEGORY_FILE}: one taxonomy per class, every id under 'test'",
                       "crops": "crops.csv: " + ", ".join(EXPORT_COLUMNS)},
            "canonical_frame": "q = ((p - (cx, cy, cz)) @ Rz(yaw)) / scale @ S, S swaps y and z "
                               "(kitti_io.canonical.to_canonical; NormalizeObjectPose of bboxes/<id>.txt gives it)"}


def _run_config(drive, frames, config: ExportConfig, ctx: RunContext) -> dict:
    return {**export_settings(drive, frames, config),
            "kitti_root": None if ctx.kitti_root is None else str(ctx.kitti_root)}


def _put(out: Path, rel: str, data: bytes, written: list[str]) -> None:
    """Write ``data`` to ``out/rel`` (atomically) unless the file already holds exactly these bytes."""
    path = out / rel
    if path.is_file() and path.stat().st_size == len(data) and path.read_bytes() == data:
        return
    with writing(path):
        atomic_write_bytes(path, data)
    written.append(rel)


def _put_summary(path: Path, summary: dict, provenance, written: list[str]) -> dict:
    """Write ``summary`` with ``provenance()`` to ``path``, unless the file already holds this summary
    (then it keeps the provenance of the run that wrote it). Returns what the file holds."""
    try:
        old = json.loads(path.read_text()) if path.is_file() else None
    except (OSError, ValueError):
        old = None
    new = json.loads(json.dumps(summary))
    if isinstance(old, dict) and {k: v for k, v in old.items() if k != "provenance"} == new:
        return old
    new["provenance"] = provenance()
    with writing(path):
        atomic_write_bytes(path, json.dumps(new, indent=1, default=str).encode())
    written.append(path.name)
    return new


def _remove_temporaries(out: Path) -> None:
    """Remove the temporaries a killed writer left (the folder is locked: no live writer owns them)."""
    for folder in (out, *(out / f for f in FOLDERS)):
        for p in folder.iterdir() if folder.is_dir() else ():
            if TMP_NAME.match(p.name) and p.is_file():
                p.unlink(missing_ok=True)


# ------------------------------------------------------------------------------------- several sequences


@guarded("export" + SEVERAL)
def run_export_sequences(names: list[str], ctx: RunContext | str | Path, config: ExportConfig | None = None,
                         frames=None) -> dict[str, ExportResult]:
    """:func:`run_export` for each sequence of ``names`` into ``ctx.out/<seq>/`` (each its own PCN layout:
    the ids of different sequences would collide in one), every sequence opened and its frames checked
    first; ``ctx.out/sequences.json`` names them and ``ctx.out/export.json`` holds the counts of each.

    Args:
        names: the sequences (:func:`harness.runs.sequence_list.parse_sequences`), opened under ``ctx.kitti_root``.
        frames: ``--frames`` text (``'A-B'``), a frame list, or None; the same for every sequence.
    """
    from harness.runs.sequence_runs import prepare_multi_out, run_sequences

    ctx = RunContext.of(ctx)
    config = config or ExportConfig()

    def claim(out: Path, names: list[str]) -> None:  # a finished export's folder is taken again as it is
        if not _holds(out / MULTI_MANIFEST, {"kind": "export", "sequences": names}):
            prepare_multi_out(out, "export", names)

    results = run_sequences("export", names, ctx, frames, lambda s, sub: run_export(s.drive, sub, config, s.frames),
                            claim=claim).results
    keys = ("crops", "exported", "left_out", "tracks")
    summary = {"sequences": names, "per_sequence": {n: {k: r.summary[k] for k in keys} for n, r in results.items()},
               **{k: int(sum(r.summary[k] for r in results.values())) for k in keys},
               "config": config.to_dict()}
    _put_summary(ctx.out / SUMMARY, summary, lambda: ctx.provenance({"sequences": names, **config.to_dict()}), [])
    return results
