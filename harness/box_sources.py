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
- ``detected``: what a pipeline without labels could have (:mod:`harness.detection`): a detector
  stand-in region (the labelled box shifted and turned by a stated, seeded offset) enlarged by a margin,
  ground removed, DBSCAN, the cluster that best matches the region kept as the crop, and a box fitted to
  it with KITTI class-mean sizes. The crop itself changes (it is the cluster), so these boxes come with
  the crops (:meth:`harness.inputs.CropSet.completion_box`), not from :meth:`BoxSource.box_for`. The
  headline numbers of the downstream tables use this source; ``gt``, ``noisy`` and ``estimated`` are
  the labelled variants.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from kitti_io.boxes import Box

from .box_fit import estimate_box, lshape_angle, min_area_rectangle
from .detection import DetectionParams

__all__ = ["BOX_SOURCES", "BoxSource", "noisy_box", "min_area_rectangle", "lshape_angle", "estimate_box"]

BOX_SOURCES = ("gt", "noisy", "estimated", "detected")


@dataclass(frozen=True)
class BoxSource:
    """Settings of the box a completion is made in.

    Attributes:
        name: 'gt', 'noisy', 'estimated' or 'detected'.
        sigma_xy: noisy: standard deviation of the x and y offsets, metres.
        sigma_yaw_deg: noisy: standard deviation of the yaw offset, degrees.
        seed: noisy: base seed; crop (frame, track_id) draws from ``default_rng([seed, frame, track_id])``.
        heading_prior: estimated: resolve the 180-degree heading ambiguity of the fitted box towards the
            labelled heading; detected: towards the region's (the detector's) heading (off by default:
            the ambiguity is kept, see :func:`estimate_box`).
        detection: detected: the pipeline's settings (:class:`harness.detection.DetectionParams`).
    """

    name: str = "gt"
    sigma_xy: float = 0.2
    sigma_yaw_deg: float = 5.0
    seed: int = 0
    heading_prior: bool = False
    detection: DetectionParams = field(default_factory=DetectionParams)

    def __post_init__(self) -> None:
        if self.name not in BOX_SOURCES:
            raise ValueError(f"unknown box source {self.name!r}; choose one of {', '.join(BOX_SOURCES)}")
        if self.sigma_xy < 0 or self.sigma_yaw_deg < 0:
            raise ValueError("noise sigmas must be >= 0")

    def settings(self) -> dict:
        """Only the settings that apply to this source (for manifests and summaries)."""
        d = asdict(self)
        if self.name != "noisy":
            for k in ("sigma_xy", "sigma_yaw_deg", "seed"):
                d.pop(k)
        if self.name not in ("estimated", "detected"):
            d.pop("heading_prior")
        if self.name == "detected":
            d["detection"] = self.detection.to_dict()
        else:
            d.pop("detection")
        return d

    def describe(self) -> str:
        """One sentence for the summary."""
        if self.name == "gt":
            return "the labelled (ground-truth) boxes"
        if self.name == "noisy":
            return (f"labelled boxes with pose noise, sigma {self.sigma_xy:g} m in x and y and "
                    f"{self.sigma_yaw_deg:g} deg in yaw (seed {self.seed}, drawn per crop)")
        if self.name == "detected":
            return ("crops and boxes from " + self.detection.describe() + "; heading "
                    + ("resolved towards the region's heading" if self.heading_prior else
                       "ambiguity of 180 deg kept, not resolved"))
        return ("boxes fitted to the partial points alone (minimum-area rectangle of the xy footprint, "
                "labelled sizes as prior; heading "
                + ("resolved towards the labelled heading" if self.heading_prior else
                   "ambiguity of 180 deg kept, not resolved") + ")")

    def box_for(self, points: np.ndarray, box: Box, frame: int, track_id: int) -> Box:
        """The box to complete crop ``(frame, track_id)`` in; ``points`` (N, >=3) velodyne frame.

        Not for ``detected``, whose boxes come with its crops (:meth:`harness.inputs.CropSet.completion_box`).
        """
        if self.name == "detected":
            raise ValueError("detected boxes come with the detected crops: use CropSet.completion_box")
        if self.name == "gt":
            return box
        if self.name == "noisy":
            rng = np.random.default_rng([int(self.seed), int(frame), int(track_id)])
            return noisy_box(box, self.sigma_xy, self.sigma_yaw_deg, rng)
        return estimate_box(points, box, heading_prior=self.heading_prior)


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
