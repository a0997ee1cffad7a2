"""What the training data holds for one shape (:class:`ShapeSamples`), made by :mod:`vpcnet.data` for the
procedural and ShapeNet shapes and by :mod:`vpcnet.drive_crops` for the vehicles of simulated drives; importable
from :mod:`vpcnet.data` too.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["ShapeSamples"]


@dataclass
class ShapeSamples:
    """One shape's data. ``partials``: list of (N_i, 3) float32 canonical; ``kinds``: 0 depth, 1 lidar."""

    seed: int
    body_type: str
    gt: np.ndarray
    partials: list[np.ndarray] = field(default_factory=list)
    kinds: list[int] = field(default_factory=list)
    ranges: list[float] = field(default_factory=list)
