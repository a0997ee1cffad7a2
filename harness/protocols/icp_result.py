"""What every ICP back-end returns (:class:`IcpResult`: one estimate, in sensor coordinates):
:mod:`harness.protocols.icp`
and :mod:`harness.protocols.scan_to_model` both import it, and it is importable from :mod:`harness.protocols.icp` too.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["IcpResult"]


@dataclass(frozen=True)
class IcpResult:
    """One ICP estimate, in sensor coordinates.

    Attributes:
        R: (3, 3) rotation, source frame -> target frame.
        t: (3,) translation, metres: a source point p maps to ``R @ p + t``.
        fitness: Open3D's fitness, the share of source points with a target point within the max
            correspondence distance after the last iteration (0 when none).
        inlier_rmse: RMSE of those correspondences' point distances, metres (0 when none).
    """

    R: np.ndarray
    t: np.ndarray
    fitness: float
    inlier_rmse: float

    @property
    def matrix(self) -> np.ndarray:
        """(4, 4) homogeneous transform."""
        T = np.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.t
        return T
