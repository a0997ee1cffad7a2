"""What the street modules share: the object ids, the limits every path and speed keeps, and the
dataclasses of a street (:class:`StaticPart`, :class:`CrossSection`, :class:`Junction`, :class:`VehiclePlan`).

World frame: east-north-up metres, the ground at z = 0, yaw counter-clockwise from +x (see
:mod:`kitti_io.sim.road`). :mod:`kitti_io.sim.street` draws the route and the ego and puts the street
together, :mod:`kitti_io.sim.street_geometry` sweeps the static geometry along the roads and
:mod:`kitti_io.sim.traffic` plans the vehicles; all three import from here, and this module imports none
of them, so that the street modules have no import cycle. Import these names from
:mod:`kitti_io.sim.street`, which re-exports them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .road import Motion, Path, Sway, wrap_angle

__all__ = ["GROUND_ID", "KERB_ID", "BUILDING_ID", "CLUTTER_ID", "VEHICLE_ID_BASE", "EGO_LENGTH", "EGO_WIDTH",
           "LATERAL_ACC", "YAW_RATE", "STATIC_RANGE", "STOP_BACK", "SWAY_YAW_RATE", "SWAY_SEED", "StaticPart",
           "CrossSection", "Junction", "VehiclePlan", "route_ranges"]

# Object ids in a scanned scene: 0 ground, 1 kerbs and pavements, 2 buildings, 3 poles and trees;
# vehicles are VEHICLE_ID_BASE + track id.
GROUND_ID, KERB_ID, BUILDING_ID, CLUTTER_ID = 0, 1, 2, 3
VEHICLE_ID_BASE = 100

EGO_LENGTH, EGO_WIDTH = 4.6, 1.8  # the ego car's box, centred on the velodyne
LATERAL_ACC = 2.5  # m/s^2, the most any vehicle's path and speed give
YAW_RATE = np.radians(30.0)  # rad/s, likewise
STATIC_RANGE = 140.0  # static geometry farther than this from every ego position is left out
STOP_BACK = 3.0  # a stopping vehicle's centre halts this far before the junction box
# Lane-keeping sway (road.Sway) of the ego and of the lane traffic: RMS yaw rate from the sway alone at
# 10 m/s. One degree per second is a steady driver's steering noise; it keeps a straight drive's
# frame-to-frame relative yaw off exact zero (real labels have none there: bench/sim_realism.py).
SWAY_YAW_RATE = np.radians(1.0)
SWAY_SEED = 0x5A7  # the sways are drawn from their own generators, so the street's other draws stay as they were


@dataclass(frozen=True)
class StaticPart:
    """A piece of static geometry: (V, 3) float64 vertices (world frame), (F, 3) triangles, object id,
    and a reflectivity in [0, 1], scalar or (F,) per triangle."""

    vertices: np.ndarray
    triangles: np.ndarray
    object_id: int
    reflectivity: float | np.ndarray


@dataclass(frozen=True)
class CrossSection:
    """The cross-section shared by every road of a street, metres."""

    lane_width: float
    lanes: int  # driving lanes per direction
    parking_width: float
    kerb_height: float
    pavement_width: float

    @property
    def road_half(self) -> float:
        """Centreline to the outer edge of the driving lanes."""
        return self.lanes * self.lane_width

    @property
    def kerb(self) -> float:
        """Centreline to the kerb (the parking lane's outer edge)."""
        return self.road_half + self.parking_width

    @property
    def parking(self) -> float:
        """Centreline to the middle of the parking lane."""
        return self.road_half + self.parking_width / 2

    def lane(self, k: int) -> float:
        """Centreline to the middle of lane k (0: next to the centreline)."""
        return (k + 0.5) * self.lane_width


@dataclass(frozen=True)
class Junction:
    """An intersection of the route with a cross street.

    Attributes:
        centre: (x, y) world, where the centrelines cross.
        heading: the route's yaw entering it.
        turn: 0 straight across, +1 left, -1 right (the route's).
        radius: its half-size along every arm, metres, which is also the radius of the route's
            centreline through a turn; kerb corners are rounded with radius ``radius - kerb``.
        primitive: index of its primitive in the route centreline.
        s_in, s_out: the route centreline's arc length entering and leaving its box.
    """

    centre: tuple[float, float]
    heading: float
    turn: int
    radius: float
    primitive: int
    s_in: float
    s_out: float

    @property
    def arms(self) -> tuple[float, float, float, float]:
        """Outward yaw of its four arms: the route's entry arm, its exit arm, then the two stubs."""
        h = self.heading
        out = h + self.turn * np.pi / 2
        stubs = [a for a in (h, h + np.pi / 2, h - np.pi / 2) if abs(wrap_angle(a - out)) > 1e-6]
        return (float(h + np.pi), float(out), float(stubs[0]), float(stubs[1]))


@dataclass(frozen=True)
class VehiclePlan:
    """A vehicle of the street and how it moves.

    Its bottom centre is at ``sway.pose(path, motion.s_at(t - t_shift))`` (world frame) at time t; many
    vehicles of one lane share a path and a motion and differ in ``t_shift``.

    Attributes:
        track_id: its index in ``Street.vehicles`` (the street vehicle id).
        seed: the procedural-vehicle seed (``kitti_io.sim.vehicles.make_vehicle(seed, body_type)``).
        body_type: the body type drawn for it.
        parked: True for a vehicle standing in a parking place for the whole drive.
        speed: its nominal (cruising) speed, m/s (0 when parked).
        path, motion, t_shift: its motion, as above.
        kind: "parked", "lane" (a lane's traffic), "ego_lane" (traffic on the ego's own path), "cross"
            (through a junction off the route's lanes), "pull_out" or "park_in".
        length, width: its body box (``vehicle_params``; the mesh's box, mirrors left out), metres.
        sway: its lane-keeping sway about the path (none for parked, crossing, pulling-out and parking-in
            vehicles).
    """

    track_id: int
    seed: int
    body_type: str
    parked: bool
    speed: float
    path: Path
    motion: Motion
    t_shift: float = 0.0
    kind: str = "parked"
    length: float = 0.0
    width: float = 0.0
    sway: Sway = Sway()

    def pose(self, t):
        """(x, y, yaw) of its bottom centre at time(s) ``t`` seconds (world frame; yaw in (-pi, pi]):
        floats for a scalar t, arrays of t's shape otherwise."""
        x, y, yaw = self.sway.pose(self.path, self.motion.s_at(np.asarray(t, dtype=np.float64) - self.t_shift))
        yaw = wrap_angle(yaw)
        if np.ndim(t) == 0:
            return float(x), float(y), float(yaw)
        return x, y, yaw


# ------------------------------------------------------------------------------------------- route


def route_ranges(centre: Path, junctions: list[Junction], margin: float = 0.0) -> list[tuple[float, float]]:
    """Arc-length ranges of the route centreline outside the junction boxes (shrunk by ``margin``)."""
    out, a = [], 0.0
    for jn in junctions:
        out.append((a + margin, jn.s_in - margin))
        a = jn.s_out
    out.append((a + margin, centre.length))
    return [(lo, hi) for lo, hi in out if hi > lo]
