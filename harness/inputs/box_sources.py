"""Which box a crop's completion is made in: the labelled one, a noisy one, or one fitted to the points.

A completion is made in the canonical frame of a box and mapped back with the same box
(docs/design.md), so the box pose travels with the completion into the registration. The ground-truth
motion of a pair comes from the labelled boxes, so completing in the labelled boxes lets the
completed-to-completed registration partly inherit the ground truth. The other sources measure how
much of the gain that is:

- ``gt``: the labelled box, unchanged.
- ``noisy``: the labelled box with pose noise: ``x`` and ``y`` each plus ``N(0, sigma_xy^2)`` metres,
  ``yaw`` plus ``N(0, sigma_yaw^2)`` (default sigma_xy = 0.2 m, sigma_yaw = 5 deg); z and the sizes
  unchanged. The noise is drawn from ``numpy.random.default_rng([seed, frame, track_id])``, so each crop
  gets the same box on every run and the two crops of a pair get independent noise.
- ``estimated``: a box fitted to the crop's points alone (:func:`estimate_box`). Only the box's sizes
  (l, w, h) are taken from the label (a track's size does not change between frames and carries no
  pose); its centre and yaw come from the points. The crop itself was cut out of the scan with the
  labelled box, which no source can undo.
- ``detected``: what a pipeline without labels could have (:mod:`harness.inputs.detection`): a detector
  stand-in region (the labelled box shifted and turned by a stated, seeded offset) enlarged by a margin,
  ground removed, DBSCAN, the cluster that best matches the region kept as the crop, and a box fitted to
  it with KITTI class-mean sizes. The crop itself changes (it is the cluster), so these boxes come with
  the crops (:meth:`harness.inputs.crops.CropSet.completion_box`), not from :meth:`BoxSource.box_for`. The
  headline numbers of the downstream tables use this source; ``gt``, ``noisy`` and ``estimated`` are
  the labelled variants.
- ``tracked``: the ``detected`` crops, each box then corrected by the learned box corrector
  (:func:`vpcnet.box_net.correct_boxes`; the shipped ``vpcnet/weights/boxnet_cpu.pt`` or one's own file) and
  turned by a quarter or half turn where the other crops of its track within ``track_window`` frames vote so
  (:mod:`harness.inputs.track_heading`): what a detector, a box refiner and a tracker's orientation correction
  give, with no label read. Its boxes are made for the whole crop set at once (the vote needs the track), so
  every model completes in the same boxes: ``pcn+align`` here is ``pcn+canon+align`` with the track's vote, and
  the templates complete in the same corrected boxes, so the comparison stays like for like.

Each source is a class (:class:`GtSource`, :class:`NoisySource`, :class:`EstimatedSource`,
:class:`DetectedSource`, subclasses of :class:`Source`) in the registry :data:`SOURCES` (name -> class,
the order the command line and ``--compare`` list them in; :func:`register` adds one). A class holds the
settings that apply to it, cuts the crops of a frame (:meth:`Source.frame_crops`; only a source with
``cuts_crops`` cuts its own), makes the box a crop is completed in (:meth:`Source.completion_box`), says
whether its boxes are the labels (``labelled``) and describes itself: for a run (:meth:`Source.describe`)
and, from a run's recorded settings, for its reports (:meth:`Source.caveat`, :meth:`Source.pose_caveat`).
:class:`BoxSource`, the settings every configuration holds, stays the public entry: it checks its
settings (:class:`kitti_io.errors.SettingError`, naming the command-line options) and hands each
question to the class of its ``name`` (:attr:`BoxSource.source`). Code elsewhere asks these properties
and methods and never compares a source's name; code that reads a recorded summary asks
:func:`source_of` and :func:`is_labelled`.
"""
from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import ClassVar

import numpy as np

from harness.inputs.box_fit import estimate_box, lshape_angle, min_area_rectangle
from harness.inputs.detection import DetectionParams
from kitti_io.boxes import Box
from kitti_io.errors import SettingError

__all__ = ["BOX_SOURCES", "SOURCES", "BoxSource", "Source", "GtSource", "NoisySource", "EstimatedSource",
           "DetectedSource", "TrackedSource", "register", "source_class", "source_of", "is_labelled", "choices_text",
           "noisy_box", "config_dict", "min_area_rectangle", "lshape_angle", "estimate_box"]

#: name -> class of every box source, in the order the command line and ``--compare`` list them.
SOURCES: dict[str, type[Source]] = {}


def register(cls: type[Source]) -> type[Source]:
    """Class decorator: add the box source ``cls`` to :data:`SOURCES` under ``cls.name``."""
    if cls.name in SOURCES:
        raise ValueError(f"box source {cls.name!r} is registered already")
    SOURCES[cls.name] = cls
    return cls


class Source:
    """One box source: its settings, the crops it cuts, the boxes it makes, and how it describes itself.

    A subclass is a frozen dataclass of the :class:`BoxSource` settings that apply to it, in the order
    :meth:`settings` records them, made from a :class:`BoxSource` by :meth:`of` (the defaults are
    :class:`BoxSource`'s), and registered by name (:func:`register`).
    """

    #: the name of ``--box-source`` and of ``settings()["name"]``.
    name: ClassVar[str]
    #: its boxes are the labels (summaries add the label caveat; the labelled and the completion box's
    #: canonical frames coincide).
    labelled: ClassVar[bool] = False
    #: it cuts crops of its own (:func:`harness.inputs.crops.load_crops` asks it for them; its boxes come with them);
    #: the other sources keep the points in the labelled boxes.
    cuts_crops: ClassVar[bool] = False
    #: what ``--box-source``'s help says of it after its name ('' for nothing).
    cli_help: ClassVar[str] = ""
    #: ``harness registration --compare`` runs it (:func:`harness.protocols.compare.compare_variants`).
    in_compare: ClassVar[bool] = True

    @classmethod
    def of(cls, box_source: BoxSource) -> Source:
        """The source with the settings of ``box_source`` that apply to it."""
        return cls(**{f.name: getattr(box_source, f.name) for f in fields(cls)})

    def settings(self) -> dict:
        """Only the settings that apply to this source, its name first (for manifests and summaries)."""
        return {"name": self.name, **{f.name: getattr(self, f.name) for f in fields(self)}}

    def describe(self) -> str:
        """One sentence for the summary."""
        raise NotImplementedError

    def box_for(self, points: np.ndarray, box: Box, frame: int, track_id: int) -> Box:
        """The box to complete crop ``(frame, track_id)`` in; ``points`` (N, >=3) velodyne frame, ``box`` its label."""
        raise NotImplementedError

    def frame_crops(self, drive, frame: int, classes: tuple[str, ...]) -> list[tuple]:
        """``[(crop, detection)]`` of ``frame``: here the points in each labelled box, detection None."""
        from kitti_io.crops import frame_crops

        return [(c, None) for c in frame_crops(drive, frame, classes)]

    def completion_box(self, crop_set, key: tuple[int, int]) -> Box:
        """The box crop ``key`` = (frame, track_id) of ``crop_set`` (:class:`harness.inputs.crops.CropSet`) is
        completed in: here :meth:`box_for` of the crop."""
        c = crop_set.crops[key]
        return self.box_for(c.points, c.box, c.frame, c.track_id)

    @staticmethod
    def caveat(recorded: dict) -> str:
        """Where the completions of a run with these recorded settings (``summary["box_source"]``) were made
        and what of the label that lets in (:func:`harness.reports.report_baselines.box_caveat`)."""
        raise NotImplementedError

    @staticmethod
    def pose_caveat(recorded: dict) -> str | None:
        """What these start boxes (recorded settings) do to a pose verdict; None: nothing to say."""
        return None


@register
@dataclass(frozen=True)
class GtSource(Source):
    """``gt``: the labelled box, unchanged."""

    name: ClassVar[str] = "gt"
    labelled: ClassVar[bool] = True

    def describe(self) -> str:
        return "the labelled (ground-truth) boxes"

    def box_for(self, points: np.ndarray, box: Box, frame: int, track_id: int) -> Box:
        return box

    @staticmethod
    def caveat(recorded: dict) -> str:
        return ("Completions were made in the **labelled boxes**, the same boxes the ground-truth motion is "
                "computed from, and mapped back with them.")

    @staticmethod
    def pose_caveat(recorded: dict) -> str | None:
        return ("The start boxes are the labels: `partial` is the label itself, so this measures how far refinement "
                "moves a perfect box, not what completion buys (`--box-source detected` is label-free).")


@register
@dataclass(frozen=True)
class NoisySource(Source):
    """``noisy``: the labelled box with seeded pose noise per crop (:func:`noisy_box`)."""

    name: ClassVar[str] = "noisy"
    sigma_xy: float
    sigma_yaw_deg: float
    seed: int

    def describe(self) -> str:
        return (f"labelled boxes with pose noise, sigma {self.sigma_xy:g} m in x and y and "
                f"{self.sigma_yaw_deg:g} deg in yaw (seed {self.seed}, drawn per crop)")

    def box_for(self, points: np.ndarray, box: Box, frame: int, track_id: int) -> Box:
        rng = np.random.default_rng([int(self.seed), int(frame), int(track_id)])
        return noisy_box(box, self.sigma_xy, self.sigma_yaw_deg, rng)

    @staticmethod
    def caveat(recorded: dict) -> str:
        return (f"Completions were made in **labelled boxes with pose noise** (sigma {recorded['sigma_xy']:g} m "
                f"in x and y, {recorded['sigma_yaw_deg']:g} deg in yaw, drawn per crop from seed "
                f"{recorded['seed']}; sizes and z unchanged). The completed clouds carry the noisy pose, while "
                "the ground truth still comes from the labelled boxes.")


@register
@dataclass(frozen=True)
class EstimatedSource(Source):
    """``estimated``: a box fitted to the crop's points, the labelled sizes as prior (:func:`estimate_box`)."""

    name: ClassVar[str] = "estimated"
    heading_prior: bool

    def describe(self) -> str:
        return ("boxes fitted to the partial points alone (minimum-area rectangle of the xy footprint, "
                "labelled sizes as prior; heading "
                + ("resolved towards the labelled heading" if self.heading_prior else
                   "ambiguity of 180 deg kept, not resolved") + ")")

    def box_for(self, points: np.ndarray, box: Box, frame: int, track_id: int) -> Box:
        return estimate_box(points, box, heading_prior=self.heading_prior)

    @staticmethod
    def caveat(recorded: dict) -> str:
        return ("Completions were made in **boxes fitted to the partial points alone** (minimum-area rectangle of "
                "the xy footprint for the yaw, longer side as the length, labelled sizes as prior, box flush with "
                "the points on the sensor side, bottom at the lowest point; heading "
                + ("resolved towards the labelled heading, a use of the label" if recorded.get("heading_prior")
                   else "ambiguity of 180 deg kept, not resolved") +
                "). The crops themselves are still cut out of the scan with the labelled boxes.")

    @staticmethod
    def pose_caveat(recorded: dict) -> str | None:
        return ("The start boxes take the labelled sizes" + (" and heading prior" if recorded.get("heading_prior")
                                                             else "") + " and the crops are cut with the labelled "
                "box, so they are not leak-free (docs/design.md section 7).")


@register
@dataclass(frozen=True)
class DetectedSource(Source):
    """``detected``: the crops and boxes of the detection pipeline (:mod:`harness.inputs.detection`)."""

    name: ClassVar[str] = "detected"
    cuts_crops: ClassVar[bool] = True
    cli_help: ClassVar[str] = ("crops and boxes from a detector stand-in region, ground removal and DBSCAN, with "
                           "class-mean sizes: no labelled box reaches the crop or the completion")
    heading_prior: bool
    detection: DetectionParams

    def settings(self) -> dict:
        return {"name": self.name, "heading_prior": self.heading_prior, "detection": self.detection.to_dict()}

    def describe(self) -> str:
        return ("crops and boxes from " + self.detection.describe() + "; heading "
                + ("resolved towards the region's heading" if self.heading_prior else
                   "ambiguity of 180 deg kept, not resolved"))

    def box_for(self, points: np.ndarray, box: Box, frame: int, track_id: int) -> Box:
        raise ValueError("detected boxes come with the detected crops: use CropSet.completion_box")

    def frame_crops(self, drive, frame: int, classes: tuple[str, ...]) -> list[tuple]:
        """``[(crop, detection)]`` of ``frame`` from :func:`harness.inputs.detection.detect_frame`."""
        from harness.inputs.detection import detect_frame

        return detect_frame(drive, frame, classes, self.detection, self.heading_prior)

    def completion_box(self, crop_set, key: tuple[int, int]) -> Box:
        """The box fitted when the crops were cut (they must have been cut with this source)."""
        if key not in crop_set.detections:
            raise ValueError("the crops were not cut with the detected box source; pass box_source to load_crops")
        return crop_set.detections[key].box

    @staticmethod
    def caveat(recorded: dict) -> str:
        return ("Completions were made in **boxes from the detection pipeline** (harness/inputs/detection.py): a "
                "detector stand-in region (the labelled box shifted by a stated, seeded offset) enlarged by a "
                "margin, ground removed, DBSCAN, the clusters mostly inside the region kept as the crop, a box "
                "fitted to them (L-shape heading, KITTI class-mean sizes, bottom on the fitted ground; heading "
                + ("resolved towards the region's heading" if recorded.get("heading_prior")
                   else "ambiguity of 180 deg kept") + "). The partial crops are those clusters too. No labelled "
                "box reaches a crop or a completion except through the region, so the completed and template "
                "errors here measure shapes, not the label.")


@functools.lru_cache(maxsize=8)
def _corrector_identity(path: str, mtime_ns: int, size: int) -> dict:
    """``{"name", "sha256"}`` of a box corrector's weights file (cached by path, time and size: settings are asked
    for often and the file's hash is what keys the completion cache)."""
    from kitti_io.provenance import file_sha256

    return {"name": Path(path).stem, "sha256": file_sha256(path)}


@register
@dataclass(frozen=True)
class TrackedSource(DetectedSource):
    """``tracked``: the ``detected`` crops; each box corrected by a learned box corrector, then oriented by its
    track's vote (module docstring)."""

    name: ClassVar[str] = "tracked"
    cli_help: ClassVar[str] = ("the detected crops, each box corrected by the learned box corrector and turned "
                               "where its track's vote says: a detector, a box refiner and a tracker, no label read")
    #: not a step of ``--compare``'s ladder (gt, noisy, estimated, detected: each one less of the label); this
    #: source is the detected one after two label-free corrections, run on its own.
    in_compare: ClassVar[bool] = False
    corrector: str
    track_window: int

    @property
    def corrector_path(self) -> Path:
        """The corrector's weights file: ``corrector``, or the shipped one where it is ''."""
        from vpcnet.box_net import SHIPPED_BOX_NET

        return Path(self.corrector) if self.corrector else SHIPPED_BOX_NET

    def corrector_identity(self) -> dict:
        """``{"name", "sha256"}`` of the corrector's file.

        Raises:
            kitti_io.errors.DataError: the file is missing.
        """
        from kitti_io.errors import DataError

        p = self.corrector_path
        if not p.is_file():
            raise DataError(p, "box corrector weights file not found (--box-corrector)")
        st = p.stat()
        return _corrector_identity(str(p), st.st_mtime_ns, st.st_size)

    def settings(self) -> dict:
        from vpcnet.box_net import MIN_CORRECT_POINTS

        return {**super().settings(), "corrector": self.corrector_identity(),
                "min_points": MIN_CORRECT_POINTS, "track_window": self.track_window}

    def describe(self) -> str:
        from vpcnet.box_net import MIN_CORRECT_POINTS

        c = self.corrector_identity()
        return (super().describe() + f"; each box then corrected by the box corrector {c['name']} "
                f"(sha256 {c['sha256'][:12]}; crops under {MIN_CORRECT_POINTS} points keep theirs) and "
                f"turned where the other crops of its track within {self.track_window} frames vote so (each weighted "
                "by its point count; no label read)")

    def completion_box(self, crop_set, key: tuple[int, int]) -> Box:
        """The crop's corrected and voted box; the boxes of the whole set are made on the first call
        (:meth:`track_boxes`) and kept in ``crop_set.source_boxes``."""
        if key not in crop_set.detections:
            raise ValueError("the crops were not cut with the tracked box source; pass box_source to load_crops")
        tag = json.dumps(self.settings(), sort_keys=True)
        if tag not in crop_set.source_boxes:
            crop_set.source_boxes[tag] = self.track_boxes(crop_set)
        return crop_set.source_boxes[tag][key]

    def track_boxes(self, crop_set) -> dict:
        """(frame, track_id) -> the box of every crop of ``crop_set``: its detected box corrected
        (:func:`vpcnet.box_net.correct_boxes`, crops under ``MIN_CORRECT_POINTS`` points keep theirs), then turned
        by the vote of its track (:func:`harness.inputs.track_heading.vote_track_headings`)."""
        from harness.inputs.track_heading import vote_track_headings
        from vpcnet.box_net import MIN_CORRECT_POINTS, correct_boxes, load_box_net

        keys = sorted(crop_set.detections)
        net, info = load_box_net(self.corrector_path)
        crops = [(crop_set.crops[k].points[:, :3], crop_set.detections[k].box) for k in keys]
        corrected = correct_boxes(net, crops, mirror=info["mirror"], min_points=MIN_CORRECT_POINTS)
        voted, _ = vote_track_headings(keys, corrected, [len(p) for p, _ in crops], self.track_window)
        return dict(zip(keys, voted))

    @staticmethod
    def caveat(recorded: dict) -> str:
        c = recorded.get("corrector") or {}
        return (DetectedSource.caveat(recorded) + f" Each detected box was then **corrected by the learned box "
                f"corrector** {c.get('name', '?')} (sha256 {str(c.get('sha256', '?'))[:12]}; crops under "
                f"{recorded.get('min_points', '?')} points keep theirs) and **turned where its track's vote said "
                f"so** (the other crops of the track within {recorded.get('track_window', '?')} frames, weighted by "
                "point count; harness.inputs.track_heading). Neither step reads a label, and every model, the "
                "templates too, completes in these same boxes.")

    @staticmethod
    def pose_caveat(recorded: dict) -> str | None:
        return ("The start boxes are already the corrector's, voted along their tracks: `partial` is that box, and a "
                "`+canon` model corrects it a second time.")


#: the names of :data:`SOURCES`, in its order.
BOX_SOURCES = tuple(SOURCES)


def source_class(name: str) -> type[Source]:
    """The class of box source ``name``.

    Raises:
        kitti_io.errors.SettingError: an unknown name (``--box-source`` on the command line).
    """
    if name not in SOURCES:
        raise SettingError(f"unknown {{}} '{SettingError.literal(name)}'; choose one of {', '.join(SOURCES)}",
                           "name=box_source")
    return SOURCES[name]


def source_of(recorded: dict | None) -> type[Source] | None:
    """The class of the box source a run recorded (``summary["box_source"]``, a :meth:`BoxSource.settings`);
    None where none is recorded or its name is no source of :data:`SOURCES`."""
    return SOURCES.get((recorded or {}).get("name"))


def is_labelled(recorded: dict | None) -> bool:
    """Whether a run's recorded box source (``summary["box_source"]``) made its completions in the labels."""
    cls = source_of(recorded)
    return cls is not None and cls.labelled


def choices_text() -> str:
    """The sources as ``--box-source``'s help lists them: 'gt, noisy, estimated, or detected (...)'."""
    items = [name + (f" ({cls.cli_help})" if cls.cli_help else "") for name, cls in SOURCES.items()]
    return ", ".join(items[:-1]) + ", or " + items[-1] if len(items) > 1 else items[0]


@dataclass(frozen=True)
class BoxSource:
    """Settings of the box a completion is made in; each question goes to the class of ``name`` (:attr:`source`).

    Attributes:
        name: a name of :data:`SOURCES`: 'gt', 'noisy', 'estimated', 'detected' or 'tracked'.
        sigma_xy: noisy: standard deviation of the x and y offsets, metres.
        sigma_yaw_deg: noisy: standard deviation of the yaw offset, degrees.
        seed: noisy: base seed; crop (frame, track_id) draws from ``default_rng([seed, frame, track_id])``.
        heading_prior: estimated: resolve the 180-degree heading ambiguity of the fitted box towards the
            labelled heading; detected: towards the region's (the detector's) heading (off by default:
            the ambiguity is kept, see :func:`estimate_box`).
        detection: detected and tracked: the pipeline's settings (:class:`harness.inputs.detection.DetectionParams`).
        corrector: tracked: the box corrector's weights file ('' for the shipped ``vpcnet/weights/boxnet_cpu.pt``).
        track_window: tracked: the crops of a track at most this many frames away vote on each box's heading
            (>= 1; 20 was chosen on the validation drive sim_01 by rule (5) of docs/results.md).
    """

    name: str = "gt"
    sigma_xy: float = 0.2
    sigma_yaw_deg: float = 5.0
    seed: int = 0
    heading_prior: bool = False
    detection: DetectionParams = field(default_factory=DetectionParams)
    corrector: str = ""
    track_window: int = 20

    def __post_init__(self) -> None:
        """Raises :class:`kitti_io.errors.SettingError` naming the bad setting (as ``--box-source``,
        ``--noise-xy``, ``--noise-yaw`` and ``--track-window`` on the command line)."""
        source_class(self.name)
        if self.sigma_xy < 0 or self.sigma_yaw_deg < 0:
            raise SettingError("{} and {} must be >= 0", "sigma_xy=noise_xy", "sigma_yaw_deg=noise_yaw")
        if not self.track_window >= 1:
            raise SettingError(f"{{}} must be >= 1, got {self.track_window}", "track_window")

    @property
    def source(self) -> Source:
        """The :class:`Source` of ``name`` with the settings that apply to it."""
        return SOURCES[self.name].of(self)

    @property
    def labelled(self) -> bool:
        """Its boxes are the labels (:attr:`Source.labelled`)."""
        return SOURCES[self.name].labelled

    @property
    def cuts_crops(self) -> bool:
        """It cuts crops of its own (:attr:`Source.cuts_crops`)."""
        return SOURCES[self.name].cuts_crops

    def settings(self) -> dict:
        """Only the settings that apply to this source (for manifests and summaries)."""
        return self.source.settings()

    def cache_tag(self) -> str:
        """The part of every completion cache key that names the source: its settings as sorted JSON, the same in
        every command, so that runs of one source with one cache share their completions."""
        return json.dumps(self.settings(), sort_keys=True)

    def describe(self) -> str:
        """One sentence for the summary."""
        return self.source.describe()

    def box_for(self, points: np.ndarray, box: Box, frame: int, track_id: int) -> Box:
        """The box to complete crop ``(frame, track_id)`` in; ``points`` (N, >=3) velodyne frame.

        Not for ``detected``, whose boxes come with its crops (:meth:`harness.inputs.crops.CropSet.completion_box`).
        """
        return self.source.box_for(points, box, frame, track_id)

    def frame_crops(self, drive, frame: int, classes: tuple[str, ...]) -> list[tuple]:
        """``[(crop, detection)]`` of ``frame`` (:meth:`Source.frame_crops`; detection None unless
        :attr:`cuts_crops`)."""
        return self.source.frame_crops(drive, frame, classes)

    def completion_box(self, crop_set, key: tuple[int, int]) -> Box:
        """The box crop ``key`` of ``crop_set`` is completed in (:meth:`Source.completion_box`)."""
        return self.source.completion_box(crop_set, key)


def noisy_box(box: Box, sigma_xy: float, sigma_yaw_deg: float, rng: np.random.Generator) -> Box:
    """``box`` with x, y + N(0, sigma_xy^2) m and yaw + N(0, sigma_yaw^2) (degrees given); rest unchanged.

    Draws exactly three normals from ``rng`` (dx, dy, dyaw), in that order.
    """
    dx, dy, dyaw = rng.standard_normal(3)
    return Box(box.x + sigma_xy * dx, box.y + sigma_xy * dy, box.z, box.l, box.w, box.h,
               box.yaw + np.radians(sigma_yaw_deg) * dyaw)


def config_dict(config) -> dict:
    """A run configuration dataclass holding a ``box_source`` and ``classes`` as plain JSON-ready data."""
    from dataclasses import asdict

    d = asdict(config)
    d["box_source"] = config.box_source.settings()
    d["classes"] = list(config.classes)
    return d
