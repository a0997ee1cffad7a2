"""The calibrated LiDAR return model for vehicles, shared by simulated drives and training scans.

The constants were tuned so that simulated Car crops match the real KITTI sample in points per car
against range (``bench/sim_realism.py``, results in ``results/sim_realism/``): glass returns few
points (KITTI's windows are nearly empty), tyres fewer than paint, car paint ranges from dark to
bright, and weak echoes are missed with the range-squared detection model of :class:`HDL64E`.
"""
from __future__ import annotations

import numpy as np

from .hdl64e import HDL64E

BODY_KEEP = 0.55  # glossy paint: many beams are reflected away rather than back
WINDOW_KEEP = 0.1
WHEEL_KEEP = 0.5
PAINT_REFLECTIVITY = (0.1, 0.8)
DETECTION_RANGE = 120.0  # metres, R0 of HDL64E's weak-echo model
DROPOUT = 0.03


def kitti_hdl64e() -> HDL64E:
    """The HDL-64E as calibrated against KITTI."""
    return HDL64E(dropout=DROPOUT, detection_range=DETECTION_RANGE)


def vehicle_keep_prob(mesh) -> np.ndarray:
    """(F,) chance that a return from each triangle of a :class:`~kitti_io.sim.vehicle_mesh.VehicleMesh` survives."""
    from .vehicle_mesh import PART_WHEEL, PART_WINDOW

    keep = np.full(len(mesh.triangles), BODY_KEEP)
    keep[mesh.parts == PART_WINDOW] = WINDOW_KEEP
    keep[mesh.parts == PART_WHEEL] = WHEEL_KEEP
    return keep


def paint_reflectivity(rng: np.random.Generator) -> float:
    return float(rng.uniform(*PAINT_REFLECTIVITY))
