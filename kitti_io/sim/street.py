"""An urban street for simulated drives: static geometry, parked and moving vehicles, the ego path.

World frame: east-north-up metres, the street running along +x (east), the ground at z = 0. The ego
car drives the right-hand lane of the carriageway heading +x at a constant speed; its velodyne sits
:data:`~kitti_io.sim.hdl64e.KITTI_VELODYNE_HEIGHT` above the road. Cross-section, from the ego side
(y < 0) outwards: driving lanes, a parking lane, a kerb, the pavement with poles and trees, then the
building fronts; mirrored on the other side. Vehicles move along x at constant speed in their lane
(same direction as the ego on y < 0, the opposite one on y > 0); parked ones stand in the parking lanes.
Everything is drawn from one ``numpy`` generator seeded by the caller, so a seed fixes the street.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..boxes import Box
from .hdl64e import KITTI_VELODYNE_HEIGHT, sensor_pose
from .scene import box_mesh

# Object ids in a scanned scene: 0 ground, 1 kerbs and pavements, 2 buildings, 3 poles and trees;
# vehicles are VEHICLE_ID_BASE + track id.
GROUND_ID, KERB_ID, BUILDING_ID, CLUTTER_ID = 0, 1, 2, 3
VEHICLE_ID_BASE = 100


@dataclass(frozen=True)
class StaticPart:
    """A piece of static geometry: (V, 3) float64 vertices (world frame), (F, 3) triangles, object id."""

    vertices: np.ndarray
    triangles: np.ndarray
    object_id: int
    reflectivity: float


@dataclass(frozen=True)
class VehiclePlan:
    """A vehicle of the street and how it moves.

    Attributes:
        track_id: its id in the drive's tracklets.
        seed: the procedural-vehicle seed (``kitti_io.sim.vehicles.make_vehicle(seed, body_type)``).
        body_type: the body type drawn for it.
        x0, y: position of its bottom centre at t = 0 (world frame, metres).
        heading: yaw (0 = +x, pi = -x).
        speed: metres per second along the heading (0 when parked).
        parked: True for vehicles in a parking lane.
    """

    track_id: int
    seed: int
    body_type: str
    x0: float
    y: float
    heading: float
    speed: float
    parked: bool

    def position(self, t: float) -> tuple[float, float]:
        """(x, y) of the bottom centre at time t (seconds)."""
        return self.x0 + np.cos(self.heading) * self.speed * t, self.y + np.sin(self.heading) * self.speed * t


@dataclass
class Street:
    """The whole street: static parts, vehicle plans, the ego's speed and lane."""

    static: list[StaticPart]
    vehicles: list[VehiclePlan]
    ego_speed: float
    ego_y: float
    length: tuple[float, float]
    lane_width: float
    lanes_per_direction: int
    params: dict = field(default_factory=dict)

    def ego_pose(self, t: float) -> np.ndarray:
        """(4, 4) world-from-velodyne pose of the ego sensor at time t."""
        return sensor_pose((self.ego_speed * t, self.ego_y), yaw=0.0, z=KITTI_VELODYNE_HEIGHT)


def _cylinder(x: float, y: float, z0: float, radius: float, height: float, resolution: int = 12):
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_cylinder(radius=radius, height=height, resolution=resolution, split=1)
    v = np.asarray(m.vertices) + [x, y, z0 + height / 2]
    return v, np.asarray(m.triangles)


def _sphere(x: float, y: float, z: float, radius: float, resolution: int = 8):
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_sphere(radius=radius, resolution=resolution)
    return np.asarray(m.vertices) * [1.0, 1.0, 0.8] + [x, y, z], np.asarray(m.triangles)


def _box(x0, x1, y0, y1, z0, z1):
    return box_mesh(Box((x0 + x1) / 2, (y0 + y1) / 2, z0, x1 - x0, y1 - y0, z1 - z0, 0.0))


def _body_type(rng: np.random.Generator, body_types: tuple[str, ...]) -> str:
    from .vehicle_params import BODY_TYPE_WEIGHTS

    w = np.array([BODY_TYPE_WEIGHTS.get(n, 0.05) for n in body_types])
    return str(rng.choice(list(body_types), p=w / w.sum()))


def make_street(seed: int, frames: int, rate_hz: float = 10.0, body_types: tuple[str, ...] | None = None) -> Street:
    """Draw a street for a drive of ``frames`` scans at ``rate_hz``.

    Args:
        seed: fixes everything (layout, vehicles, speeds).
        frames: number of scans; the street is long enough for the ego's whole path plus 80 m each end.
        body_types: the procedural body types to draw from (default: all of kitti_io.sim.vehicles).
    """
    if body_types is None:
        from .vehicle_params import BODY_TYPES as body_types
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x57EE7]))
    duration = frames / rate_hz
    ego_speed = float(rng.uniform(5.0, 15.0))
    lane_w = float(rng.uniform(3.0, 3.6))
    lanes = int(rng.choice([1, 1, 2]))
    park_w = 2.3
    kerb_h = float(rng.uniform(0.10, 0.16))
    walk_w = float(rng.uniform(2.0, 4.5))
    x_lo, x_hi = -80.0, ego_speed * duration + 80.0
    road_half = lanes * lane_w
    kerb_y = road_half + park_w  # |y| of the kerb line
    static = _static_parts(rng, x_lo, x_hi, kerb_y, walk_w, kerb_h)
    vehicles = _vehicle_plans(rng, tuple(body_types), x_lo, x_hi, road_half, park_w, lanes, lane_w,
                              ego_speed)
    params = {"ego_speed": ego_speed, "lane_width": lane_w, "lanes_per_direction": lanes, "kerb_height": kerb_h,
              "pavement_width": walk_w, "parking_lane_width": park_w, "street_x": [x_lo, x_hi]}
    return Street(static, vehicles, ego_speed, -0.5 * lane_w, (x_lo, x_hi), lane_w, lanes, params)


def _static_parts(rng: np.random.Generator, x_lo: float, x_hi: float, kerb_y: float, walk_w: float,
                  kerb_h: float) -> list[StaticPart]:
    """Ground, kerbs and pavements, building fronts, poles and trees along both sides (drawn from ``rng``)."""
    static: list[StaticPart] = []
    ground = _box(x_lo - 40, x_hi + 40, -kerb_y - walk_w - 30, kerb_y + walk_w + 30, -0.2, 0.0)
    static.append(StaticPart(*ground, GROUND_ID, 0.25))
    for side in (-1.0, 1.0):
        y_in, y_out = sorted((side * kerb_y, side * (kerb_y + walk_w)))
        static.append(StaticPart(*_box(x_lo - 40, x_hi + 40, y_in, y_out, -0.1, kerb_h), KERB_ID, 0.35))
        # Building fronts: segments of 8-30 m with setbacks, gaps for side streets now and then.
        x = x_lo - 40
        while x < x_hi + 40:
            seg = float(rng.uniform(8.0, 30.0))
            if rng.random() < 0.12:
                x += float(rng.uniform(6.0, 14.0))  # a gap: side street or yard
                continue
            setback = float(rng.uniform(0.0, 2.5))
            height = float(rng.uniform(6.0, 22.0))
            y0 = side * (kerb_y + walk_w + setback)
            ya, yb = sorted((y0, y0 + side * 8.0))
            static.append(StaticPart(*_box(x, x + seg, ya, yb, 0.0, height), BUILDING_ID, float(rng.uniform(0.3, 0.6))))
            x += seg
        # Poles (lamps, signs) near the kerb and trees on the pavement.
        x = x_lo + float(rng.uniform(0, 20))
        while x < x_hi:
            yk = side * (kerb_y + 0.5)
            static.append(StaticPart(*_cylinder(x, yk, kerb_h, 0.08, float(rng.uniform(3.0, 7.0))), CLUTTER_ID, 0.5))
            if rng.random() < 0.5:
                yt = side * (kerb_y + float(rng.uniform(1.0, max(1.2, walk_w - 0.8))))
                xt = x + float(rng.uniform(3, 9))
                h = float(rng.uniform(2.0, 3.5))
                static.append(StaticPart(*_cylinder(xt, yt, kerb_h, 0.15, h), CLUTTER_ID, 0.4))
                static.append(StaticPart(*_sphere(xt, yt, kerb_h + h + 1.2, float(rng.uniform(1.5, 2.5))), CLUTTER_ID, 0.3))
            x += float(rng.uniform(12.0, 35.0))
    return static


def _vehicle_plans(rng: np.random.Generator, body_types: tuple[str, ...], x_lo: float, x_hi: float,
                   road_half: float, park_w: float, lanes: int, lane_w: float,
                   ego_speed: float) -> list[VehiclePlan]:
    """Parked vehicles on both sides, then the moving traffic of every lane (drawn from ``rng``, in this order)."""
    vehicles: list[VehiclePlan] = []

    def add(x0, y, heading, speed, parked):
        tid = len(vehicles)
        vehicles.append(VehiclePlan(tid, int(rng.integers(0, 2**31 - 1)), _body_type(rng, body_types),
                                    float(x0), float(y), float(heading), float(speed), parked))

    # Parked vehicles: bumper-to-bumper with gaps, facing the traffic direction of their side.
    for side in (-1.0, 1.0):
        x = x_lo + float(rng.uniform(0, 10))
        density = float(rng.uniform(0.4, 0.9))
        while x < x_hi:
            if rng.random() < density:
                heading = 0.0 if side < 0 else np.pi
                if rng.random() < 0.1:
                    heading += np.pi  # parked the other way round
                heading += float(rng.normal(0, 0.03))
                y = side * (road_half + park_w / 2 + float(rng.normal(0, 0.12)))
                add(x + 2.5, y, heading, 0.0, True)
                x += 5.0 + float(rng.uniform(0.6, 3.0))
            else:
                x += float(rng.uniform(3.0, 12.0))
    # Moving vehicles: every lane, both directions, one speed per lane (so no one drives through another);
    # the ego's own lane moves at the ego's speed with a clear gap around it.
    for lane in range(lanes):
        for direction in (1.0, -1.0):
            y = -direction * (lane + 0.5) * lane_w
            own_lane = direction > 0 and lane == 0
            speed = ego_speed if own_lane else float(rng.uniform(6.0, 14.0))
            x = x_lo - 200.0 + float(rng.uniform(0, 40))
            while x < x_hi + 200.0:
                if not (own_lane and abs(x) < 15.0):
                    add(x, y, 0.0 if direction > 0 else np.pi, speed, False)
                x += float(rng.uniform(20.0, 70.0))
    return vehicles
