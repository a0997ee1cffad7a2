"""Procedural road vehicles: closed, watertight, manifold triangle meshes drawn from an integer seed.

Why ~1,300 lines in one module (for now): parameter tables, geometry primitives, layout and loft of the
procedural vehicles; the split by what each part models is planned in issue 15 ("One step of
architecture") and not done yet, so that the vehicles' byte-identical output is checked once, after it.

What it makes
-------------
:func:`make_vehicle` turns a seed (and optionally a body type) into a :class:`VehicleMesh`: a sedan,
hatchback, wagon, coupe, SUV, van, pickup or small box truck with real-world proportions, four wheels
standing on the ground inside wheel arches, ground clearance, a greenhouse (cabin) that is distinct from
the lower body and carries slightly inset windows, hood and trunk slopes, bumpers and side mirrors. Every
triangle carries a part label (:data:`PART_NAMES`), so that scanners can treat glass, tyres or lamps
differently. All parameters are continuous random draws (:func:`vehicle_params`), so every seed gives a
different shape, and the same seed always gives the same arrays, byte for byte.

Frame (the vehicle body frame, the same convention as :class:`kitti_io.boxes.Box`): x forward, y left,
z up, metres, origin at the bottom centre of the vehicle's tight box, on the ground (z = 0 is where the
tyres touch). Placing a vehicle in a scene is therefore a rotation by the yaw about z followed by a
translation of the bottom centre: ``mesh.vertices @ yaw_matrix(yaw).T + (x, y, z)``, and its box is
``mesh.box(x, y, z, yaw)``. The box excludes the side mirrors, as KITTI annotations and manufacturers'
width figures do (``box(include_mirrors=True)`` gives the box around everything).

Technique, and why
------------------
The lower body and the greenhouse are *one lofted surface*: at ~100-150 stations along x, a closed
cross-section curve in the (y, z) plane is built from superellipse arcs (a rounded lower body whose
half-width, bottom and top follow smooth side and plan profiles, with a narrower greenhouse with
tumblehome on top whose height follows the windshield, roof and rear-window lines), and consecutive
curves are joined by quads; the two ends close in a pole. A loft is watertight and consistently oriented
by construction, smooth along and across the car (no voxel staircase), cheap (a few thousand numpy
operations), and its regular (station, curve-point) grid makes windows easy: glass is a rectangle of
grid cells that is pushed 1-2 cm inwards and labelled. Everything that is not a single tube (wheel
arches, bumpers, mirrors, the pickup's bed, the truck's cargo box, the wheels) is added or cut with exact
mesh booleans from ``manifold3d``, which guarantees an oriented 2-manifold result, carries per-triangle
ids through the booleans (the part labels), and takes a few milliseconds per operation.

The alternatives were weighed: signed-distance primitives with smooth unions and marching cubes give
soft blends for free, but at the 2-3 cm grid needed for wheels, pillars and mirrors the field has to be
evaluated at ~10^6 points (several hundred ms in numpy per shape), features are blurred at the grid
scale, part labels must be re-derived from the field, and skimage's output still needs cleaning of
degenerate triangles; booleans on a lofted body are faster, sharper and exact.

The four tyres (surfaces of revolution with rounded shoulders and a dished rim) are not put through a
boolean: each lies strictly inside the cylinder that cut its arch, so it cannot touch the body, and is
appended as a closed component of its own. The final arrays are put in a canonical order (vertices
sorted by position), so that they depend only on the geometry.

Guarantees, checked in tests/test_sim_vehicles.py and over thousands of seeds while developing: every
edge is shared by exactly two triangles that traverse it in opposite directions; the signed volume is
positive (outward normals); points just inside the surface have winding number 1 and points just outside
0 (no overlapping solids); proportions stay in the real-world range of each body type; the tyres touch
z = 0 and the body clears it. No two triangles cross (checked with an exact triangle-triangle test), but
the booleans leave a few zero-area slivers along their seams whose neighbours touch at a point: Open3D's
``is_self_intersecting`` counts such contacts and reports True for many meshes.

Cost: about 25 000 triangles and 50-100 ms per vehicle on one core of a 2-core CI machine (manifold3d's
booleans are most of it).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..boxes import Box, yaw_matrix

__all__ = [
    "BODY_TYPES",
    "BODY_TYPE_WEIGHTS",
    "PART_BODY",
    "PART_WINDOW",
    "PART_WHEEL",
    "PART_BUMPER",
    "PART_MIRROR",
    "PART_LIGHT",
    "PART_NAMES",
    "VehicleParams",
    "VehicleMesh",
    "vehicle_params",
    "build_vehicle",
    "make_vehicle",
]

#: The procedural body types, in a fixed order (their index is part of the random stream).
BODY_TYPES: tuple[str, ...] = ("sedan", "hatchback", "wagon", "coupe", "suv", "van", "pickup", "truck")
#: How often each body type is drawn when :func:`make_vehicle` is given no body type (an urban mix).
BODY_TYPE_WEIGHTS: dict[str, float] = {
    "sedan": 0.24, "hatchback": 0.18, "wagon": 0.10, "coupe": 0.05,
    "suv": 0.22, "van": 0.09, "pickup": 0.08, "truck": 0.04,
}

#: Per-triangle part labels (``VehicleMesh.parts``).
PART_BODY, PART_WINDOW, PART_WHEEL, PART_BUMPER, PART_MIRROR, PART_LIGHT = 0, 1, 2, 3, 4, 5
#: Names of the part labels, indexed by label.
PART_NAMES: tuple[str, ...] = ("body", "window", "wheel", "bumper", "mirror", "light")

_LABEL_BITS = 8  # face ids handed to manifold3d are triangle_index * 8 + label


# ----------------------------------------------------------------------------------------------------
# Parameters
# ----------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class VehicleParams:
    """Every number that defines one procedural vehicle (metres, degrees for angles).

    Positions along the car are given as lengths from its ends; the builder derives the stations
    (axles, windshield base, roof edges, ...) from them. Values are final: :func:`vehicle_params`
    already applied the consistency fixes (arches below the hood, room for the roof, ...).
    """

    body_type: str
    seed: int
    length: float  # overall, bumper to bumper
    width: float  # body, without mirrors
    height: float  # ground to roof
    wheel_radius: float
    wheelbase: float
    front_overhang: float  # front bumper to front axle
    tire_width: float
    wheel_inset: float  # tyre outer face inside the body side
    arch_gap: float  # wheel arch radius minus tyre radius
    arch_lift: float  # arch centre above the axle
    clearance: float  # underbody between the axles
    belt_height: float  # lower-body top (shoulder line) at the windshield base
    belt_rise: float  # shoulder line rise towards the rear
    hood_length: float  # front end to windshield base
    hood_drop: float  # shoulder height minus hood height at the nose
    windshield_angle: float  # degrees from horizontal
    roof_drop_front: float  # roof peak minus roof height at the windshield header
    roof_drop_rear: float  # roof peak minus roof height at the rear-window header
    roof_peak: float  # peak position between rear header (0) and front header (1)
    rear_window_angle: float  # degrees from horizontal
    rear_length: float  # trunk deck (sedan, coupe), tail to rear-window base (others), bed or box (pickup, truck)
    tail_kick: float  # trunk lid rise towards the tail
    nose_top_round: float
    nose_bottom_round: float
    chin_height: float  # underbody height at the front end
    tail_top_round: float
    tail_bottom_round: float
    tail_bottom_height: float  # underbody height at the rear end
    plan_round_front: float  # plan-view corner rounding length at the front
    plan_exp_front: float  # superellipse exponent of that rounding (2 round ... 6 square)
    plan_round_rear: float
    plan_exp_rear: float
    exp_lower: float  # cross-section superellipse exponent below the widest line
    exp_upper: float  # above it (shoulder)
    exp_greenhouse: float
    greenhouse_ratio: float  # greenhouse base half-width / body half-width
    tumblehome: float  # relative narrowing of the greenhouse from base to roof
    bumper_half_height: float
    bumper_depth: float  # how far the bumper stands out of the body
    mirror_length: float
    mirror_reach: float  # how far the mirror housing reaches beyond the body side
    mirror_height: float
    mirror_back: float  # mirror centre behind the windshield base
    a_offset: float  # front door glass starts this far behind the windshield base
    front_glass: float  # front door glass length at the shoulder
    b_width: float
    rear_glass: float
    c_width: float
    d_offset: float  # rear quarter glass ends this far before the rear-window base
    c_offset: float  # sedan-like rear door glass end relative to the rear roof header
    bed_depth: float  # pickup bed depth
    cab_drop: float  # truck: cargo box top minus cab roof (0 for the others)
    variant: bool  # van: passenger (side windows); pickup: crew cab; others unused

    def as_dict(self) -> dict:
        return asdict(self)


# Ranges (lo, hi) of the uniform draws, in this fixed order; DEFAULT_RANGES is sedan-like and each body
# type overrides what differs. Dimensions follow manufacturers' data of typical European, Japanese and
# US vehicles of each class (length, width without mirrors, height).
_PARAM_ORDER = (
    "length", "width", "height", "wheel_radius", "wheelbase_frac", "front_share", "tire_ratio",
    "wheel_inset", "arch_gap", "arch_lift", "clearance", "belt_frac", "belt_rise", "hood_length", "hood_drop",
    "windshield_angle", "roof_drop_front", "roof_drop_rear", "roof_peak", "rear_window_angle", "rear_length",
    "tail_kick", "nose_top_round", "nose_bottom_round", "chin_height", "tail_top_round", "tail_bottom_round",
    "tail_bottom_height", "plan_round_front", "plan_exp_front", "plan_round_rear", "plan_exp_rear",
    "exp_lower", "exp_upper", "exp_greenhouse", "greenhouse_ratio", "tumblehome", "bumper_half_height",
    "bumper_depth", "mirror_length", "mirror_reach", "mirror_height", "mirror_back", "a_offset", "front_glass",
    "b_width", "rear_glass", "c_width", "d_offset", "c_offset", "bed_depth", "cab_drop", "variant",
)

_DEFAULT_RANGES: dict[str, tuple[float, float]] = {
    "length": (4.35, 4.95), "width": (1.74, 1.86), "height": (1.40, 1.50),
    "wheel_radius": (0.31, 0.335), "wheelbase_frac": (0.57, 0.61), "front_share": (0.42, 0.48),
    "tire_ratio": (0.62, 0.76), "wheel_inset": (0.005, 0.03), "arch_gap": (0.035, 0.06), "arch_lift": (0.0, 0.035),
    "clearance": (0.13, 0.16), "belt_frac": (0.63, 0.68), "belt_rise": (0.0, 0.06),
    "hood_length": (1.15, 1.40), "hood_drop": (0.12, 0.22), "windshield_angle": (24.0, 30.0),
    "roof_drop_front": (0.02, 0.05), "roof_drop_rear": (0.03, 0.08), "roof_peak": (0.5, 0.7),
    "rear_window_angle": (25.0, 33.0), "rear_length": (0.50, 0.72), "tail_kick": (-0.02, 0.04),
    "nose_top_round": (0.10, 0.20), "nose_bottom_round": (0.05, 0.12), "chin_height": (0.20, 0.27),
    "tail_top_round": (0.08, 0.16), "tail_bottom_round": (0.06, 0.14), "tail_bottom_height": (0.30, 0.40),
    "plan_round_front": (0.40, 0.70), "plan_exp_front": (2.6, 4.0), "plan_round_rear": (0.30, 0.60),
    "plan_exp_rear": (2.8, 4.5), "exp_lower": (3.0, 4.5), "exp_upper": (3.5, 6.0), "exp_greenhouse": (3.0, 4.5),
    "greenhouse_ratio": (0.80, 0.88), "tumblehome": (0.08, 0.18), "bumper_half_height": (0.07, 0.11),
    "bumper_depth": (0.02, 0.045), "mirror_length": (0.10, 0.16), "mirror_reach": (0.10, 0.19),
    "mirror_height": (0.10, 0.15), "mirror_back": (0.10, 0.22), "a_offset": (0.06, 0.16),
    "front_glass": (0.95, 1.15), "b_width": (0.07, 0.12), "rear_glass": (0.70, 0.90), "c_width": (0.08, 0.16),
    "d_offset": (0.12, 0.30), "c_offset": (-0.05, 0.12), "bed_depth": (0.42, 0.52), "cab_drop": (0.0, 0.0),
    "variant": (0.0, 1.0),
}

_TYPE_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "sedan": {},
    "hatchback": {
        "length": (3.60, 4.40), "width": (1.62, 1.80), "height": (1.42, 1.56), "wheel_radius": (0.285, 0.32),
        "wheelbase_frac": (0.60, 0.65), "front_share": (0.50, 0.58), "belt_frac": (0.61, 0.66),
        "hood_length": (0.95, 1.15), "windshield_angle": (25.0, 31.0), "roof_drop_rear": (0.04, 0.10),
        "roof_peak": (0.45, 0.65), "rear_window_angle": (48.0, 68.0), "rear_length": (0.04, 0.14),
        "tail_top_round": (0.04, 0.10), "tail_bottom_height": (0.32, 0.45), "plan_round_front": (0.35, 0.60),
        "plan_round_rear": (0.20, 0.40), "front_glass": (0.85, 1.0), "c_offset": (0.05, 0.20),
    },
    "wagon": {
        "length": (4.40, 4.95), "width": (1.76, 1.87), "height": (1.44, 1.56), "belt_frac": (0.62, 0.67),
        "rear_window_angle": (58.0, 75.0), "rear_length": (0.03, 0.10), "roof_drop_rear": (0.02, 0.06),
        "roof_peak": (0.40, 0.60), "tail_top_round": (0.04, 0.10), "plan_round_rear": (0.22, 0.42),
    },
    "coupe": {
        "length": (4.20, 4.80), "width": (1.76, 1.90), "height": (1.30, 1.40), "wheel_radius": (0.32, 0.345),
        "clearance": (0.11, 0.14), "belt_frac": (0.65, 0.70), "hood_length": (1.25, 1.50),
        "hood_drop": (0.12, 0.20), "windshield_angle": (21.0, 26.0), "roof_drop_front": (0.02, 0.04),
        "roof_drop_rear": (0.04, 0.08), "rear_window_angle": (17.0, 24.0), "rear_length": (0.30, 0.50),
        "front_glass": (1.05, 1.30), "b_width": (0.02, 0.05), "rear_glass": (0.25, 0.45),
        "chin_height": (0.17, 0.23),
    },
    "suv": {
        "length": (4.30, 5.10), "width": (1.80, 2.00), "height": (1.62, 1.86), "wheel_radius": (0.35, 0.39),
        "clearance": (0.19, 0.23), "belt_frac": (0.60, 0.66), "hood_length": (1.05, 1.30),
        "hood_drop": (0.08, 0.18), "windshield_angle": (30.0, 38.0), "rear_window_angle": (62.0, 80.0),
        "rear_length": (0.02, 0.08), "roof_drop_rear": (0.01, 0.05), "roof_peak": (0.40, 0.60),
        "chin_height": (0.30, 0.40), "tail_bottom_height": (0.40, 0.52), "tail_top_round": (0.04, 0.10),
        "plan_round_front": (0.30, 0.55), "plan_round_rear": (0.15, 0.32), "plan_exp_rear": (3.5, 5.5),
        "exp_lower": (4.0, 6.0), "exp_upper": (4.5, 7.0), "exp_greenhouse": (3.5, 5.5),
        "greenhouse_ratio": (0.84, 0.92), "tumblehome": (0.06, 0.14), "bumper_half_height": (0.08, 0.13),
    },
    "van": {
        "length": (4.80, 5.60), "width": (1.90, 2.05), "height": (1.90, 2.30), "wheel_radius": (0.33, 0.37),
        "wheelbase_frac": (0.58, 0.64), "front_share": (0.45, 0.55), "clearance": (0.15, 0.19),
        "belt_frac": (0.46, 0.53), "hood_length": (0.55, 0.90), "hood_drop": (0.12, 0.26),
        "windshield_angle": (34.0, 44.0), "rear_window_angle": (78.0, 86.0), "rear_length": (0.02, 0.06),
        "roof_drop_front": (0.02, 0.05), "roof_drop_rear": (0.0, 0.03), "roof_peak": (0.30, 0.60),
        "chin_height": (0.28, 0.38), "tail_bottom_height": (0.35, 0.48), "tail_top_round": (0.03, 0.08),
        "nose_top_round": (0.10, 0.18), "plan_round_front": (0.30, 0.50), "plan_round_rear": (0.10, 0.25),
        "plan_exp_rear": (4.0, 6.0), "exp_lower": (4.5, 7.0), "exp_upper": (5.0, 8.0),
        "exp_greenhouse": (4.5, 7.0), "greenhouse_ratio": (0.90, 0.96), "tumblehome": (0.03, 0.08),
        "front_glass": (0.80, 1.00), "rear_glass": (0.80, 1.10), "bumper_half_height": (0.08, 0.13),
    },
    "pickup": {
        "length": (5.00, 5.60), "width": (1.85, 2.05), "height": (1.75, 1.95), "wheel_radius": (0.38, 0.42),
        "wheelbase_frac": (0.58, 0.64), "front_share": (0.42, 0.50), "clearance": (0.21, 0.26),
        "belt_frac": (0.60, 0.66), "hood_length": (1.45, 1.65), "hood_drop": (0.06, 0.14),
        "windshield_angle": (30.0, 38.0), "rear_window_angle": (80.0, 88.0), "rear_length": (1.50, 1.85),
        "roof_drop_rear": (0.01, 0.04), "chin_height": (0.34, 0.45), "tail_bottom_height": (0.45, 0.60),
        "tail_top_round": (0.02, 0.05), "tail_bottom_round": (0.04, 0.08), "plan_round_front": (0.30, 0.50),
        "plan_round_rear": (0.08, 0.18), "plan_exp_rear": (4.5, 7.0), "exp_lower": (4.5, 7.0),
        "exp_upper": (5.0, 8.0), "exp_greenhouse": (4.0, 6.0), "greenhouse_ratio": (0.86, 0.93),
        "tumblehome": (0.05, 0.12), "front_glass": (0.85, 1.05), "rear_glass": (0.55, 0.75),
        "bumper_half_height": (0.09, 0.13), "bumper_depth": (0.03, 0.06),
    },
    # A small box truck (light commercial chassis cab with a cargo box): the cab is a short-hooded van
    # front, the box is cut and added with booleans. KITTI's 'Truck' class.
    "truck": {
        "length": (5.00, 5.60), "width": (1.95, 2.08), "height": (2.05, 2.30), "wheel_radius": (0.34, 0.38),
        "wheelbase_frac": (0.56, 0.62), "front_share": (0.40, 0.48), "clearance": (0.18, 0.22),
        "belt_frac": (0.50, 0.56), "hood_length": (0.45, 0.75), "hood_drop": (0.10, 0.22),
        "windshield_angle": (50.0, 62.0), "rear_window_angle": (84.0, 89.0), "rear_length": (2.9, 3.4),
        "roof_drop_front": (0.02, 0.05), "roof_drop_rear": (0.0, 0.02), "roof_peak": (0.30, 0.60),
        "chin_height": (0.30, 0.40), "tail_bottom_height": (0.40, 0.55), "tail_top_round": (0.02, 0.04),
        "tail_bottom_round": (0.03, 0.06), "nose_top_round": (0.10, 0.18), "plan_round_front": (0.25, 0.45),
        "plan_round_rear": (0.06, 0.12), "plan_exp_rear": (5.0, 8.0), "exp_lower": (5.0, 7.5),
        "exp_upper": (5.0, 8.0), "exp_greenhouse": (4.5, 7.0), "greenhouse_ratio": (0.88, 0.95),
        "tumblehome": (0.03, 0.08), "front_glass": (0.70, 0.85), "bumper_half_height": (0.09, 0.13),
        "bumper_depth": (0.03, 0.06), "cab_drop": (0.12, 0.30),
    },
}

_VARIANT_PROBABILITY = {"van": 0.5, "pickup": 0.6}


def _check_seed(seed) -> int:
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int, got {type(seed).__name__}")
    seed = int(seed)
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    return seed


def _draw_body_type(seed: int) -> str:
    rng = np.random.default_rng([seed, 0x5EED, 0])
    w = np.array([BODY_TYPE_WEIGHTS[t] for t in BODY_TYPES], dtype=np.float64)
    return BODY_TYPES[int(np.searchsorted(np.cumsum(w / w.sum()), rng.random(), side="right"))]


def vehicle_params(seed: int, body_type: str | None = None) -> VehicleParams:
    """The parameters of vehicle ``seed``.

    Args:
        seed: any integer >= 0; the same seed always gives the same parameters.
        body_type: one of :data:`BODY_TYPES`, or None to draw it from the seed (with
            :data:`BODY_TYPE_WEIGHTS`); ``vehicle_params(s)`` equals ``vehicle_params(s, t)`` where t is
            the type drawn for s.

    Returns:
        The :class:`VehicleParams`, already made consistent (see :func:`_fix_params`).
    """
    seed = _check_seed(seed)
    if body_type is None:
        body_type = _draw_body_type(seed)
    if body_type not in BODY_TYPES:
        raise ValueError(f"unknown body type {body_type!r}; expected one of {BODY_TYPES}")
    rng = np.random.default_rng([seed, 0x5EED, 1 + BODY_TYPES.index(body_type)])
    ranges = {**_DEFAULT_RANGES, **_TYPE_RANGES[body_type]}
    lo = np.array([ranges[k][0] for k in _PARAM_ORDER])
    hi = np.array([ranges[k][1] for k in _PARAM_ORDER])
    u = rng.random(len(_PARAM_ORDER))
    d = dict(zip(_PARAM_ORDER, (lo + u * (hi - lo)).tolist()))
    variant = bool(d.pop("variant") < _VARIANT_PROBABILITY.get(body_type, 0.0))
    length = d["length"]
    wheelbase = length * d.pop("wheelbase_frac")
    front_overhang = (length - wheelbase) * d.pop("front_share")
    tire_width = d["wheel_radius"] * d.pop("tire_ratio")
    belt_height = d["height"] * d.pop("belt_frac")
    if body_type == "pickup" and variant:  # crew cab: longer cabin, shorter bed
        d["rear_length"] -= 0.25
    raw = VehicleParams(body_type=body_type, seed=seed, wheelbase=wheelbase, front_overhang=front_overhang,
                        tire_width=tire_width, belt_height=belt_height, variant=variant, **d)
    return _fix_params(raw)


def _fix_params(p: VehicleParams) -> VehicleParams:
    """Make independently drawn parameters consistent; returns a corrected copy.

    - the front and rear end faces keep at least 0.2 m of height between their top and bottom roundings;
    - the front wheel arch stays at least 5 cm below the hood;
    - the roof between the windshield header and the rear header is at least 0.35 m long (the rear window
      is made steeper when needed);
    - the wheel-arch centre is lifted by at most half the arch gap, so every tyre lies inside its arch.
    """
    q = asdict(p)
    # End faces.
    z_nose = q["belt_height"] - q["hood_drop"]
    face = (z_nose - q["nose_top_round"]) - (q["chin_height"] + q["nose_bottom_round"])
    if face < 0.2:
        s = max(0.0, (z_nose - q["chin_height"] - 0.2) / (q["nose_top_round"] + q["nose_bottom_round"]))
        q["nose_top_round"] *= s
        q["nose_bottom_round"] *= s
    z_tail = q["belt_height"] + q["belt_rise"] + (q["tail_kick"] if p.body_type in ("sedan", "coupe") else 0.0)
    face = (z_tail - q["tail_top_round"]) - (q["tail_bottom_height"] + q["tail_bottom_round"])
    if face < 0.2:
        s = max(0.0, (z_tail - q["tail_bottom_height"] - 0.2) / (q["tail_top_round"] + q["tail_bottom_round"]))
        q["tail_top_round"] *= s
        q["tail_bottom_round"] *= s
    # The arch centre stays well below the tyre's clearance (tyres must lie inside their arch cutters).
    q["arch_lift"] = min(q["arch_lift"], 0.5 * q["arch_gap"])
    # Front arch below the hood: lower the hood drop until the hood clears the arch by 5 cm.
    arch_top = 2.0 * q["wheel_radius"] + q["arch_gap"] + q["arch_lift"]
    for _ in range(40):
        lay = _Layout(VehicleParams(**q))
        if float(lay.z_top(np.array([lay.x_front_axle]))[0]) >= arch_top + 0.05 or q["hood_drop"] <= 0.0:
            break
        q["hood_drop"] = max(0.0, q["hood_drop"] - 0.01)
    # Roof length.
    lay = _Layout(VehicleParams(**q))
    if lay.x_roof_front - lay.x_roof_rear < 0.35:
        run = max(0.03, (lay.x_roof_front - 0.35) - lay.x_deck)
        rise = lay.z_roof_rear - lay.z_deck
        q["rear_window_angle"] = float(np.degrees(np.arctan2(rise, run)))
    return VehicleParams(**q)


# ----------------------------------------------------------------------------------------------------
# Side and plan profiles
# ----------------------------------------------------------------------------------------------------

def _pchip(xk: np.ndarray, yk: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Monotone piecewise-cubic Hermite interpolation (Fritsch-Carlson), constant outside [xk0, xk-1]."""
    xk = np.asarray(xk, dtype=np.float64)
    yk = np.asarray(yk, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    if len(xk) == 1:
        return np.full_like(x, yk[0])
    h = np.diff(xk)
    delta = np.diff(yk) / h
    m = np.zeros_like(yk)
    if len(xk) == 2:
        m[:] = delta[0]
    else:
        w1 = 2 * h[1:] + h[:-1]
        w2 = h[1:] + 2 * h[:-1]
        same = delta[:-1] * delta[1:] > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            hm = (w1 + w2) / (w1 / delta[:-1] + w2 / delta[1:])
        m[1:-1] = np.where(same, hm, 0.0)
        for end, (d0, d1, h0, h1) in ((0, (delta[0], delta[1], h[0], h[1])), (-1, (delta[-1], delta[-2], h[-1], h[-2]))):
            e = ((2 * h0 + h1) * d0 - h0 * d1) / (h0 + h1)
            if np.sign(e) != np.sign(d0):
                e = 0.0
            elif np.sign(d0) != np.sign(d1) and abs(e) > abs(3 * d0):
                e = 3 * d0
            m[end] = e
    xc = np.clip(x, xk[0], xk[-1])
    i = np.clip(np.searchsorted(xk, xc, side="right") - 1, 0, len(xk) - 2)
    t = (xc - xk[i]) / h[i]
    t2, t3 = t * t, t * t * t
    return ((2 * t3 - 3 * t2 + 1) * yk[i] + (t3 - 2 * t2 + t) * h[i] * m[i]
            + (-2 * t3 + 3 * t2) * yk[i + 1] + (t3 - t2) * h[i] * m[i + 1])


def _end_round(d: np.ndarray, r: float, k: float) -> np.ndarray:
    """Superellipse rounding: 1 where the distance ``d`` from the end is >= r, falling to 0 at d = 0."""
    if r <= 0:
        return (d > 0).astype(np.float64)
    u = np.clip(1.0 - d / r, 0.0, 1.0)
    return (1.0 - u**k) ** (1.0 / k)


def _smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum with blend width ``k``."""
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * k * 0.25


def _sup_point(phi: np.ndarray, p: float) -> tuple[np.ndarray, np.ndarray]:
    """Point of the unit superellipse ``|u|^p + |v|^p = 1`` at polar angle ``phi`` (radians)."""
    c, s = np.cos(phi), np.sin(phi)
    r = (np.abs(c) ** p + np.abs(s) ** p) ** (-1.0 / p)
    return r * c, r * s


class _Layout:
    """Stations along the car and the side/plan profile functions of one :class:`VehicleParams`.

    All functions take (N,) arrays of x (vehicle frame, metres) and return (N,) arrays. The body loft
    spans ``[x_tail, x_nose]``; the bumpers stand ``bumper_depth`` proud of both ends so that the whole
    vehicle spans ``[-length/2, length/2]``.
    """

    SIDE_EXP = 2.4  # exponent of the side-view roundings of the nose and the tail

    def __init__(self, p: VehicleParams):
        self.p = p
        t = p.body_type
        self.x_nose = p.length / 2 - p.bumper_depth
        self.x_tail = -p.length / 2 + p.bumper_depth
        self.x_front_axle = p.length / 2 - p.front_overhang
        self.x_rear_axle = self.x_front_axle - p.wheelbase
        self.x_cowl = p.length / 2 - p.hood_length
        self.sedan_like = t in ("sedan", "coupe")
        self.boxed = t in ("pickup", "truck")  # greenhouse ends at a cab back; bed or box behind it
        # Rear-window base ("deck" point) and the lower-body top there.
        if self.sedan_like:
            self.x_deck = -p.length / 2 + p.rear_length
        elif self.boxed:
            self.x_deck = -p.length / 2 + p.rear_length  # cab back
        else:
            self.x_deck = self.x_tail + p.rear_length
        self.z_belt = p.belt_height
        self.z_nose = p.belt_height - p.hood_drop
        self.z_tail_top = p.belt_height + p.belt_rise + (p.tail_kick if self.sedan_like else 0.0)
        # Lower-body top control points (x ascending): tail, deck, windshield base, nose.
        xf0 = self.x_nose - p.nose_top_round
        xr0 = self.x_tail + p.tail_top_round
        pts = [(xr0, self.z_tail_top)]
        if self.sedan_like:
            pts.append((self.x_deck, p.belt_height + p.belt_rise))
        pts += [(self.x_cowl, p.belt_height), (xf0, self.z_nose)]
        pts = sorted(pts)
        keep = [pts[0]]
        for q in pts[1:]:
            if q[0] - keep[-1][0] > 0.05:
                keep.append(q)
        self._zt_pts = np.array(keep)
        # Underbody control points.
        xfb = self.x_nose - p.nose_bottom_round
        xrb = self.x_tail + p.tail_bottom_round
        pts = [(xrb, p.tail_bottom_height), (self.x_rear_axle, p.clearance), (self.x_front_axle, p.clearance),
               (xfb, p.chin_height)]
        self._zb_pts = np.array(sorted(pts))
        # Greenhouse top lines.
        self.tan_ws = math.tan(math.radians(p.windshield_angle))
        self.tan_rw = math.tan(math.radians(p.rear_window_angle))
        self.z_cowl = float(self.z_top(np.array([self.x_cowl]))[0])
        self.z_deck = float(self.z_top(np.array([self.x_deck]))[0])
        self.roof_height = p.height - p.cab_drop
        self.z_roof_front = self.roof_height - p.roof_drop_front
        self.z_roof_rear = self.roof_height - p.roof_drop_rear
        self.x_roof_front = self.x_cowl - (self.z_roof_front - self.z_cowl) / self.tan_ws
        self.x_roof_rear = self.x_deck + (self.z_roof_rear - self.z_deck) / self.tan_rw
        span = self.x_roof_front - self.x_roof_rear
        self.x_peak = self.x_roof_rear + p.roof_peak * span
        self._kf = p.roof_drop_front / max(self.x_roof_front - self.x_peak, 0.05) ** 2
        self._kr = p.roof_drop_rear / max(self.x_peak - self.x_roof_rear, 0.05) ** 2

    # -- lower body ------------------------------------------------------------------------------------
    def half_width(self, x: np.ndarray) -> np.ndarray:
        p = self.p
        return (0.5 * p.width * _end_round(self.x_nose - x, p.plan_round_front, p.plan_exp_front)
                * _end_round(x - self.x_tail, p.plan_round_rear, p.plan_exp_rear))

    def z_top(self, x: np.ndarray) -> np.ndarray:
        """Lower-body top at the centre line (hood, shoulder, trunk lid), with the end roundings."""
        p = self.p
        xk, zk = self._zt_pts[:, 0], self._zt_pts[:, 1]
        z = _pchip(xk, zk, x)
        z = z - p.nose_top_round * (1 - _end_round(self.x_nose - x, p.nose_top_round, self.SIDE_EXP))
        z = z - p.tail_top_round * (1 - _end_round(x - self.x_tail, p.tail_top_round, self.SIDE_EXP))
        return z

    def z_bottom(self, x: np.ndarray) -> np.ndarray:
        p = self.p
        z = _pchip(self._zb_pts[:, 0], self._zb_pts[:, 1], x)
        z = z + p.nose_bottom_round * (1 - _end_round(self.x_nose - x, p.nose_bottom_round, self.SIDE_EXP))
        z = z + p.tail_bottom_round * (1 - _end_round(x - self.x_tail, p.tail_bottom_round, self.SIDE_EXP))
        return z

    # -- greenhouse -----------------------------------------------------------------------------------
    def z_greenhouse(self, x: np.ndarray) -> np.ndarray:
        """Greenhouse top line at the centre: min of windshield, roof and rear-window lines, blended."""
        z_ws = self.z_cowl + (self.x_cowl - x) * self.tan_ws
        z_rw = self.z_deck + (x - self.x_deck) * self.tan_rw
        d = x - self.x_peak
        z_roof = self.roof_height - np.where(d > 0, self._kf, self._kr) * d * d
        return _smin(_smin(z_ws, z_roof, 0.05), z_rw, 0.05)

    def greenhouse_height(self, x: np.ndarray) -> np.ndarray:
        h = self.z_greenhouse(x) - self.z_top(x)
        h = np.where((x > self.x_deck) & (x < self.x_cowl), h, 0.0)
        return np.maximum(h, 0.0)

    # -- windows ----------------------------------------------------------------------------------------
    def side_windows(self) -> list[tuple[float, float]]:
        """x intervals of the side glass (the same on both sides), front to rear."""
        p, t = self.p, self.p.body_type
        x_sf = self.x_cowl - p.a_offset
        x_b = x_sf - p.front_glass
        x_end = self.x_deck + (0.05 if self.boxed else p.d_offset)
        out = [(x_b + p.b_width / 2, x_sf)]
        if t in ("sedan", "coupe", "hatchback"):
            back = self.x_roof_rear - p.c_offset if t != "hatchback" else self.x_roof_rear + p.c_offset
            out.append((max(back, x_end), x_b - p.b_width / 2))
        elif t in ("wagon", "suv") or (t == "van" and p.variant):
            # The rear quarter glass ends at the rear roof header: behind it the steep tailgate slope
            # is the D-pillar.
            x_end = max(x_end, self.x_roof_rear + 0.04)
            x_c = x_b - p.b_width / 2 - p.rear_glass
            out.append((x_c + p.c_width / 2, x_b - p.b_width / 2))
            if x_c - p.c_width / 2 - x_end > 0.15:
                out.append((x_end, x_c - p.c_width / 2))
        elif t == "pickup":
            if p.variant:
                out.append((max(x_b - p.b_width / 2 - p.rear_glass, self.x_deck + 0.08), x_b - p.b_width / 2))
            else:
                out = [(max(x_b, self.x_deck + 0.12), x_sf)]
        # truck and panel van: front door glass only
        lo_lim = self.x_deck + 0.03
        return [(max(a, lo_lim), b) for a, b in out if b - max(a, lo_lim) > 0.10]

    # Windshield and rear window: margins and frame bands are measured along the pane, so a steep
    # pane (a pickup's cab back at 85 degrees spans a few cm of x) keeps its glass.
    def windshield(self) -> tuple[float, float, float]:
        """(x0, x1, frame band along x) of the windshield glass."""
        c = math.cos(math.radians(self.p.windshield_angle))
        return (self.x_roof_front + 0.04 * c, self.x_cowl - 0.02 * c, max(_GLASS_GAP * c, 2 * _MIN_STEP))

    def rear_window(self) -> tuple[float, float, float] | None:
        """(x0, x1, frame band along x) of the rear window glass, None when the pane is too small."""
        c = math.cos(math.radians(self.p.rear_window_angle))
        a, b = self.x_deck + 0.04 * c, self.x_roof_rear - 0.03 * c
        gap = max(_GLASS_GAP * c, 2 * _MIN_STEP)
        return (a, b, gap) if (b - a) / c > 0.15 and b - a > 3 * gap else None


# ----------------------------------------------------------------------------------------------------
# Mesh pieces (numpy): loft, tube sweep, superellipsoid, surface of revolution
# ----------------------------------------------------------------------------------------------------

# Greenhouse cross-section samples (polar angle in degrees, 0 = shoulder, 90 = roof centre) and the
# bands that may hold glass: side glass between PSI_SIDE, windshield/rear window above PSI_TOP.
_PSI = np.array([2.5, 6.0, 7.5, 14.0, 22.0, 30.0, 37.0, 38.5, 46.0, 52.0, 53.5, 62.0, 71.0, 80.5, 90.0])
_PSI_SIDE = (6.0, 38.5)
_PSI_TOP = 52.0
_N_LOWER = 12  # samples of the lower quadrant (bottom centre .. widest line)
_N_SHOULDER = 3  # samples from the widest line up to the greenhouse base
_MIN_STEP = 0.002  # smallest distance between loft stations, metres
_GLASS_GAP = 0.015  # width of the rubber/frame band around each pane, metres along x
_GLASS_INSET = 0.012  # how far glass sits inside the body surface


def _grid_mesh(rings: np.ndarray, pole0: np.ndarray, pole1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A closed tube from (N, M, 3) rings with each end closed by a fan to a pole.

    Returns (V, 3) vertices (rings first, row-major, then pole0, pole1) and (F, 3) int64 triangles: the
    quad between ring i, points j and j+1, gives triangles 2*(i*M + j) and 2*(i*M + j) + 1, followed by
    the M fan triangles at pole0 and the M at pole1. Orientation is consistent; the caller fixes its sign.
    """
    n, m, _ = rings.shape
    idx = np.arange(n * m).reshape(n, m)
    a = idx[:-1, :]
    b = np.roll(idx, -1, axis=1)[:-1, :]
    c = np.roll(idx, -1, axis=1)[1:, :]
    d = idx[1:, :]
    quads = np.stack([np.stack([a, b, c], -1), np.stack([a, c, d], -1)], axis=2).reshape(-1, 3)
    p0, p1 = n * m, n * m + 1
    j = np.arange(m)
    j1 = (j + 1) % m
    cap0 = np.stack([np.full(m, p0), idx[0, j1], idx[0, j]], axis=1)
    cap1 = np.stack([np.full(m, p1), idx[-1, j], idx[-1, j1]], axis=1)
    V = np.concatenate([rings.reshape(-1, 3), pole0[None], pole1[None]])
    return V, np.concatenate([quads, cap0, cap1]).astype(np.int64)


def _signed_volume(V: np.ndarray, T: np.ndarray) -> float:
    a, b, c = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def _outward(V: np.ndarray, T: np.ndarray) -> np.ndarray:
    """T with its winding flipped when the closed mesh (V, T) has negative signed volume."""
    return T[:, ::-1].copy() if _signed_volume(V, T) < 0 else T


def _rounded_rect(a0, a1, b0, b1, r, n_corner: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Counter-clockwise rounded rectangle outlines, vectorised over rows.

    Args:
        a0, a1, b0, b1, r: (K,) arrays: extent along a and b and the corner radius of each outline.

    Returns:
        (K, 4 * n_corner) arrays of a and b coordinates.
    """
    a0, a1, b0, b1, r = (np.asarray(v, dtype=np.float64)[:, None] for v in (a0, a1, b0, b1, r))
    t = np.linspace(0.0, 0.5 * np.pi, n_corner)[None, :]
    corners = [(a1 - r, b0 + r, t - 0.5 * np.pi), (a1 - r, b1 - r, t), (a0 + r, b1 - r, t + 0.5 * np.pi),
               (a0 + r, b0 + r, t + np.pi)]
    A = np.concatenate([ca + r * np.cos(ang) for ca, cb, ang in corners], axis=1)
    B = np.concatenate([cb + r * np.sin(ang) for ca, cb, ang in corners], axis=1)
    return A, B


def _superellipsoid(center, radii, e: float = 0.55, n_lat: int = 9, n_lon: int = 16):
    """Closed superellipsoid (poles along z), outward-oriented. Returns (V, 3) float64, (F, 3) int64."""
    lat = np.linspace(-0.5 * np.pi, 0.5 * np.pi, n_lat + 2)[1:-1]
    lon = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    cl, sl = np.cos(lat)[:, None], np.sin(lat)[:, None]
    co, so = np.cos(lon)[None, :], np.sin(lon)[None, :]

    def sp(v):
        return np.sign(v) * np.abs(v) ** e

    rings = np.stack([radii[0] * sp(cl) * sp(co), radii[1] * sp(cl) * sp(so), radii[2] * sp(sl) + 0 * co], -1)
    rings = rings + np.asarray(center)
    V, T = _grid_mesh(rings, np.asarray(center) - [0, 0, radii[2]], np.asarray(center) + [0, 0, radii[2]])
    return V, _outward(V, T)


def _revolve_y(profile_r: np.ndarray, profile_a: np.ndarray, n_seg: int, center, side: float):
    """Closed surface of revolution about an axis parallel to y through ``center``.

    Args:
        profile_r, profile_a: (P,) the profile, radius and axial offset; the first and last points must
            have radius 0 (they become the poles).
        n_seg: segments around; the first lies at the bottom (-z), so a radius-R ring reaches
            ``center_z - R`` exactly.
        side: +1 maps axial offset a to +y, -1 to -y (mirror image).
    """
    phi = -0.5 * np.pi + 2 * np.pi * np.arange(n_seg) / n_seg
    r = profile_r[1:-1, None]
    a = profile_a[1:-1, None]
    cphi = np.cos(phi)[None, :]
    sphi = np.sin(phi)[None, :]
    sphi[:, 0] = -1.0  # exact bottom
    cphi[:, 0] = 0.0
    cx, cy, cz = center
    rings = np.stack([cx + r * cphi, cy + side * a + 0 * cphi, cz + r * sphi], -1)
    V, T = _grid_mesh(rings, np.array([cx, cy + side * profile_a[0], cz]), np.array([cx, cy + side * profile_a[-1], cz]))
    return V, _outward(V, T)


# ----------------------------------------------------------------------------------------------------
# The vehicle
# ----------------------------------------------------------------------------------------------------

@dataclass(eq=False)
class VehicleMesh:
    """A closed triangle mesh of one vehicle, in the vehicle body frame.

    Attributes:
        vertices: (V, 3) float64, vehicle body frame (x forward, y left, z up, metres; origin at the bottom
            centre of the tight box without mirrors, z = 0 the ground the wheels stand on).
        triangles: (F, 3) int32 vertex indices, counter-clockwise seen from outside (outward normals).
        parts: (F,) int8 part label of each triangle (:data:`PART_NAMES`).
        body_type: one of :data:`BODY_TYPES` (or e.g. ``"shapenet"`` for loaded models).
        seed: the seed it was made from (-1 for loaded models).
        params: the :class:`VehicleParams` it was built from (None for loaded models).
        source: where a loaded model came from ('' for procedural ones).
    """

    vertices: np.ndarray
    triangles: np.ndarray
    parts: np.ndarray
    body_type: str
    seed: int
    params: VehicleParams | None = None
    source: str = ""

    def _extent(self, include_mirrors: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(3,) min and max corner of the vertices (of triangles that are not mirrors, by default).

        Computed once per set of arrays (the arrays are treated as read-only; assigning new arrays to
        the attributes is noticed, changing them in place is not).
        """
        ids = (id(self.vertices), id(self.triangles), id(self.parts))
        cache = self.__dict__.setdefault("_extent_cache", {})
        if cache.get("ids") != ids:
            cache.clear()
            cache["ids"] = ids
        key = bool(include_mirrors)
        if key not in cache:
            mirror = self.parts == PART_MIRROR
            if include_mirrors or not np.any(mirror):
                v = self.vertices
            else:
                used = np.zeros(len(self.vertices), dtype=bool)
                used[self.triangles[~mirror].ravel()] = True
                v = self.vertices[used]
            cache[key] = (v.min(axis=0), v.max(axis=0))
        return cache[key]

    @property
    def length(self) -> float:
        """Extent along x, metres."""
        lo, hi = self._extent()
        return float(hi[0] - lo[0])

    @property
    def width(self) -> float:
        """Extent along y without the side mirrors, metres."""
        lo, hi = self._extent()
        return float(hi[1] - lo[1])

    @property
    def height(self) -> float:
        """Extent along z (ground to roof), metres."""
        lo, hi = self._extent()
        return float(hi[2] - lo[2])

    def box(self, x: float = 0.0, y: float = 0.0, z: float = 0.0, yaw: float = 0.0,
            include_mirrors: bool = False) -> Box:
        """The tight box of the vehicle placed with its frame origin at (x, y, z) and heading ``yaw``.

        Args:
            x, y, z: where the vehicle frame's origin (the bottom centre) goes, in the target frame.
            yaw: rotation about +z, radians.
            include_mirrors: box around everything instead of the body without mirrors.

        Returns:
            A :class:`kitti_io.boxes.Box` (bottom centre, l, w, h, yaw) in the target frame.
        """
        lo, hi = self._extent(include_mirrors)
        c = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
        b = yaw_matrix(yaw) @ c + np.array([x, y, z], dtype=np.float64)
        size = hi - lo
        return Box(float(b[0]), float(b[1]), float(b[2]), float(size[0]), float(size[1]), float(size[2]), float(yaw))

    def placed_vertices(self, x: float = 0.0, y: float = 0.0, z: float = 0.0, yaw: float = 0.0) -> np.ndarray:
        """(V, 3) float64: the vertices rotated by ``yaw`` about z and moved to (x, y, z)."""
        return self.vertices @ yaw_matrix(yaw).T + np.array([x, y, z], dtype=np.float64)

    def part_area(self) -> dict[str, float]:
        """Surface area per part name, square metres."""
        a, b, c = (self.vertices[self.triangles[:, k]] for k in range(3))
        area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
        return {n: float(area[self.parts == i].sum()) for i, n in enumerate(PART_NAMES)}

    def to_open3d(self):
        """An ``open3d.geometry.TriangleMesh`` (vertex normals computed, vertex colours by part)."""
        import open3d as o3d

        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.ascontiguousarray(self.vertices)),
                                      o3d.utility.Vector3iVector(np.ascontiguousarray(self.triangles, dtype=np.int32)))
        palette = np.array([[0.55, 0.58, 0.62], [0.15, 0.25, 0.35], [0.08, 0.08, 0.08], [0.35, 0.35, 0.37],
                            [0.45, 0.48, 0.52], [0.95, 0.85, 0.55]])
        col = np.tile(palette[0], (len(self.vertices), 1))
        for lab in (PART_BUMPER, PART_MIRROR, PART_LIGHT, PART_WINDOW, PART_WHEEL):
            col[self.triangles[self.parts == lab].ravel()] = palette[lab]
        m.vertex_colors = o3d.utility.Vector3dVector(col)
        m.compute_vertex_normals()
        return m


def make_vehicle(seed: int, body_type: str | None = None) -> VehicleMesh:
    """The procedural vehicle of ``seed`` (and ``body_type``; drawn from the seed when None).

    Same arguments, same arrays (byte for byte). See :func:`vehicle_params` for the random draw and
    :func:`build_vehicle` for the construction.
    """
    return build_vehicle(vehicle_params(seed, body_type))


def build_vehicle(p: VehicleParams) -> VehicleMesh:
    """Build the closed mesh of a :class:`VehicleParams` (see the module docstring for the technique)."""
    import manifold3d as m3d

    lay = _Layout(p)
    body_V, body_T, body_L, loft = _body_loft(p, lay)

    solids = [_manifold(m3d, body_V, body_T, body_L)]
    for front in (True, False):
        V, T = _bumper(p, lay, loft, front)
        solids.append(_manifold(m3d, V, T, PART_BUMPER))
    for side in (1.0, -1.0):
        for V, T in _mirror(p, lay, loft, side):
            solids.append(_manifold(m3d, V, T, PART_MIRROR))
    if p.body_type == "truck":
        V, T = _cargo_box(p, lay)
        solids.append(_manifold(m3d, V, T, PART_BODY))
    shape = m3d.Manifold.batch_boolean(solids, m3d.OpType.Add)

    wheels = _wheel_layout(p, lay, loft)
    if p.body_type == "pickup":
        bed, tubs = _pickup_bed(p, lay, wheels)
        shape = m3d.Manifold.batch_boolean([shape - bed] + tubs, m3d.OpType.Add)
    cutters = [_arch_cutter(m3d, p, w) for w in wheels]
    shape = m3d.Manifold.batch_boolean([shape] + cutters, m3d.OpType.Subtract)
    if shape.status() != m3d.Error.NoError or shape.is_empty():
        raise RuntimeError(f"vehicle {p.body_type} seed {p.seed}: boolean failed ({shape.status()})")

    mesh = shape.to_mesh64()
    Vs = [np.array(mesh.vert_properties, dtype=np.float64)[:, :3]]
    Ts = [np.array(mesh.tri_verts, dtype=np.int64)]
    Ls = [(np.array(mesh.face_id, dtype=np.uint64) % _LABEL_BITS).astype(np.int8)]
    # Each tyre lies strictly inside its arch cutter (radius R < R + arch_gap about a centre only
    # arch_lift < arch_gap higher, inner face 3.5 cm outside the cutter's inner face), so it cannot touch
    # what is left of the body: appending it keeps the mesh closed and free of intersections, and saves
    # a boolean.
    n = len(Vs[0])
    for w in wheels:
        Vw, Tw = _wheel(p, w)
        Vs.append(Vw)
        Ts.append(Tw + n)
        Ls.append(np.full(len(Tw), PART_WHEEL, dtype=np.int8))
        n += len(Vw)
    V, T, L = np.concatenate(Vs), np.concatenate(Ts), np.concatenate(Ls)
    V, T, L = _canonical_order(V, T, L)
    _label_lights(p, lay, V, T, L)
    # Origin at the bottom centre of the tight box without mirrors.
    body = np.unique(T[L != PART_MIRROR])
    lo, hi = V[body].min(axis=0), V[body].max(axis=0)
    V = V - np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    return VehicleMesh(np.ascontiguousarray(V), np.ascontiguousarray(T, dtype=np.int32), L, p.body_type, p.seed, p)


def _manifold(m3d, V: np.ndarray, T: np.ndarray, labels) -> "object":
    """A manifold3d.Manifold from numpy arrays, carrying per-triangle labels in its face ids."""
    lab = np.broadcast_to(np.asarray(labels, dtype=np.uint64), (len(T),))
    fid = np.arange(len(T), dtype=np.uint64) * _LABEL_BITS + lab
    mesh = m3d.Mesh64(np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(T, dtype=np.uint64),
                      face_id=np.ascontiguousarray(fid))
    out = m3d.Manifold(mesh)
    if out.status() != m3d.Error.NoError:
        raise RuntimeError(f"invalid input mesh for manifold3d: {out.status()}")
    return out


def _canonical_order(V, T, L):
    """Renumber vertices in (x, y, z) order, start each triangle at its smallest index (keeping its
    winding) and sort the triangles, so that the arrays depend on the geometry only, not on the order
    manifold3d's (possibly parallel) kernels emit them in."""
    T = np.asarray(T)
    # Sort vertices by position (x, y, z) and renumber.
    order = np.lexsort((V[:, 2], V[:, 1], V[:, 0]))
    rank = np.empty(len(V), dtype=np.int64)
    rank[order] = np.arange(len(V))
    V = V[order]
    T = rank[T]
    r = np.argmin(T, axis=1)
    T = np.stack([T[np.arange(len(T)), r], T[np.arange(len(T)), (r + 1) % 3], T[np.arange(len(T)), (r + 2) % 3]], 1)
    o = np.lexsort((T[:, 2], T[:, 1], T[:, 0]))
    return V, T[o], L[o]


# -- body loft -----------------------------------------------------------------------------------------

@dataclass
class _Loft:
    """What the other parts need to know about the body loft."""

    x: np.ndarray  # (N,) station positions
    Y: np.ndarray  # (N, H) half contour y (bottom centre .. roof centre), y >= 0
    Z: np.ndarray  # (N, H) half contour z
    zc: np.ndarray  # (N,) centre height of the lower body
    hh: np.ndarray  # (N,) half-height of the lower body
    hw: np.ndarray  # (N,) half-width
    k_shoulder: int  # index (in the half contour) of the greenhouse base
    hg: np.ndarray  # (N,) greenhouse height
    exps: tuple[float, float]  # cross-section exponents below and above the widest line

    def outline_y(self, z: float, idx: np.ndarray) -> np.ndarray:
        """Half-width of the lower body at height z for stations idx (0 where z is outside it)."""
        p_lo, p_up = self.exps
        t = (z - self.zc[idx]) / self.hh[idx]
        pe = np.where(t < 0, p_lo, p_up)
        inside = np.abs(t) < 1
        return np.where(inside, self.hw[idx] * (1 - np.minimum(np.abs(t), 1) ** pe) ** (1 / pe), 0.0)


def _stations(p: VehicleParams, lay: _Layout, features: list[float]) -> np.ndarray:
    """Station positions: equal steps of arc length of the profiles, plus exact feature positions."""
    x0, x1 = lay.x_tail, lay.x_nose
    fine = np.arange(x0, x1, 0.01)
    ends = 0.6 ** np.arange(1, 12) * 0.5  # geometric refinement towards both ends, down to ~2 mm
    fine = np.unique(np.concatenate([fine, x0 + ends, x1 - ends, [x0, x1]]))
    fine = fine[(fine >= x0) & (fine <= x1)]
    hw = lay.half_width(fine)
    zt = lay.z_top(fine)
    zb = lay.z_bottom(fine)
    zg = zt + lay.greenhouse_height(fine)
    ds = np.sqrt(np.diff(fine) ** 2 + np.diff(hw) ** 2 + np.diff(zt) ** 2 + np.diff(zb) ** 2 + np.diff(zg) ** 2)
    s = np.concatenate([[0.0], np.cumsum(ds)])
    n = max(int(math.ceil(s[-1] / 0.045)), 16)
    x = np.interp(np.linspace(0.0, s[-1], n + 1), s, fine)
    feats = np.array(sorted(f for f in features if x0 + 0.01 < f < x1 - 0.01))
    if len(feats):
        near = np.min(np.abs(x[:, None] - feats[None, :]), axis=1) < 0.006
        near[0] = near[-1] = False
        x = np.unique(np.concatenate([x[~near], feats]))
    # No two stations closer than _MIN_STEP: nearly coincident rings would be merged by manifold3d's
    # tolerance into folded triangles. Features and both ends are kept; others give way.
    is_feat = np.isin(x, feats) | (x == x0) | (x == x1)
    keep = np.ones(len(x), dtype=bool)
    last = x[0]
    for i in range(1, len(x) - 1):
        if x[i] - last < _MIN_STEP and not is_feat[i]:
            keep[i] = False
        else:
            last = x[i]
    x = x[keep]
    if x[-1] - x[-2] < _MIN_STEP and not is_feat[-2]:
        x = np.delete(x, -2)
    return x


def _body_loft(p: VehicleParams, lay: _Layout):
    """The lower body + greenhouse loft with inset, labelled windows.

    Each station's closed cross-section runs counter-clockwise in (y, z) seen from +x: from the bottom
    centre along the lower superellipse quadrant to the widest line, up the shoulder to the greenhouse
    base (at ``greenhouse_ratio`` of the half-width), over the greenhouse to the roof centre, and back
    down the mirror image. Where the greenhouse height is 0 (hood, trunk) its points lie on the shoulder
    superellipse, so the point count is the same at every station and the grid stays regular.

    Returns:
        V (V, 3) float64 and T (F, 3) int64 (outward), labels (F,) int64 (PART_BODY / PART_WINDOW), and
        the :class:`_Loft` description the other parts are fitted to.
    """
    side_w = lay.side_windows()
    ws = lay.windshield()
    rw = lay.rear_window()
    glass_x = [(a, b, _GLASS_GAP) for a, b in side_w] + [ws] + ([rw] if rw else [])
    feats = [lay.x_cowl, lay.x_roof_front, lay.x_roof_rear, lay.x_deck, lay.x_peak]
    for a, b, gap in glass_x:
        feats += [a, a + gap, b - gap, b]
    xs = _stations(p, lay, feats)
    ring_x = xs[1:-1]  # xs[0], xs[-1] are the poles
    N = len(ring_x)

    hw = lay.half_width(ring_x)
    zt = lay.z_top(ring_x)
    zb = lay.z_bottom(ring_x)
    hg = lay.greenhouse_height(ring_x)
    zc = 0.5 * (zt + zb)
    hh = 0.5 * (zt - zb)
    gr = p.greenhouse_ratio
    # Lower quadrant: polar angle -90 .. 0 on the lower superellipse.
    ua, va = _sup_point(np.radians(np.linspace(-90.0, 0.0, _N_LOWER)), p.exp_lower)
    # Shoulder: from the widest line up to the point where u = greenhouse_ratio.
    v_s = (1.0 - gr**p.exp_upper) ** (1.0 / p.exp_upper)
    phi_s = math.atan2(v_s, gr)
    ub, vb = _sup_point(np.linspace(0.0, phi_s, _N_SHOULDER + 1)[1:], p.exp_upper)
    ub[-1], vb[-1] = gr, v_s
    # Greenhouse: superellipse quadrant with tumblehome, standing on the upper superellipse.
    cg, sg = _sup_point(np.radians(_PSI), p.exp_greenhouse)
    cg[-1], sg[-1] = 0.0, 1.0
    yg_rel = gr * cg * (1.0 - p.tumblehome * sg)  # y / half-width
    zg_base = (1.0 - np.minimum(yg_rel / 1.0, 1.0) ** p.exp_upper) ** (1.0 / p.exp_upper)  # (z - zc) / hh

    u = np.concatenate([ua, ub, yg_rel])
    Yh = hw[:, None] * u[None, :]
    Zh = np.concatenate([
        zc[:, None] + hh[:, None] * va[None, :],
        zc[:, None] + hh[:, None] * vb[None, :],
        zc[:, None] + hh[:, None] * zg_base[None, :] + hg[:, None] * sg[None, :],
    ], axis=1)
    Yh[:, 0] = 0.0
    Yh[:, -1] = 0.0
    H = Yh.shape[1]
    k_sh = _N_LOWER + _N_SHOULDER - 1
    # psi per half-contour point (nan outside the greenhouse)
    psi_h = np.concatenate([np.full(_N_LOWER + _N_SHOULDER, np.nan), _PSI])

    # Full loop: half contour, then its mirror image back down (without the two centre points).
    Y = np.concatenate([Yh, -Yh[:, -2:0:-1]], axis=1)
    Z = np.concatenate([Zh, Zh[:, -2:0:-1]], axis=1)
    psi = np.concatenate([psi_h, psi_h[-2:0:-1]])
    M = Y.shape[1]

    # Glass: regions of grid cells (station interval i, contour segment j).
    side_pt = (psi >= _PSI_SIDE[0] - 1e-9) & (psi <= _PSI_SIDE[1] + 1e-9)
    top_pt = psi >= _PSI_TOP - 1e-9
    seg_side = side_pt & np.roll(side_pt, -1)
    seg_top = top_pt & np.roll(top_pt, -1)
    xm = 0.5 * (ring_x[:-1] + ring_x[1:])

    def within(iv):
        return (xm > iv[0]) & (xm < iv[1])

    in_side = np.zeros(N - 1, bool)
    for iv in side_w:
        in_side |= within(iv)
    in_top = within(ws) | (within(rw) if rw else False)
    hg_m = 0.5 * (hg[:-1] + hg[1:])
    region = ((in_side[:, None] & seg_side[None, :]) | (in_top[:, None] & seg_top[None, :])) & (hg_m[:, None] > 0.02)
    # A vertex is glass when all four cells around it are; a cell is glass when its four corners are.
    vin = np.zeros((N, M), bool)
    r = region
    vin[1:-1, :] = r[:-1, :] & r[1:, :] & np.roll(r[:-1, :], 1, axis=1) & np.roll(r[1:, :], 1, axis=1)
    cell_glass = vin[:-1, :] & vin[1:, :] & np.roll(vin[:-1, :], -1, axis=1) & np.roll(vin[1:, :], -1, axis=1)

    # Inset glass vertices along the outward surface normal (3D: on a steep rear window the normal
    # points along x, and moving along the cross-section's own normal would slide vertices along
    # the pane instead of into it).
    rings = np.stack([np.broadcast_to(ring_x[:, None], Y.shape), Y, Z], axis=-1)
    t_j = np.roll(rings, -1, axis=1) - np.roll(rings, 1, axis=1)  # along the cross-section
    t_i = np.empty_like(rings)  # along the car
    t_i[1:-1] = rings[2:] - rings[:-2]
    t_i[0], t_i[-1] = rings[1] - rings[0], rings[-1] - rings[-2]
    n3 = np.cross(t_j, t_i)
    n3 /= np.linalg.norm(n3, axis=-1, keepdims=True) + 1e-15
    # The loop runs counter-clockwise in (y, z) seen from +x: (0, dZ, -dY) points outwards; the grid
    # normal has one orientation everywhere, so fix its sign once.
    out2d = np.stack([np.zeros_like(Y), t_j[..., 2], -t_j[..., 1]], axis=-1)
    if np.sum(n3 * out2d) < 0:
        n3 = -n3
    # Depth: 1.2 cm, less where the greenhouse is low or the grid cells are small (a vertex never moves
    # more than 0.3 of its shortest grid edge, so strongly sheared cells cannot fold).
    edge = np.full(Y.shape, np.inf)
    for nb in (np.roll(rings, 1, axis=1), np.roll(rings, -1, axis=1)):
        edge = np.minimum(edge, np.linalg.norm(rings - nb, axis=-1))
    step = np.linalg.norm(np.diff(rings, axis=0), axis=-1)
    edge[1:] = np.minimum(edge[1:], step)
    edge[:-1] = np.minimum(edge[:-1], step)
    d = np.minimum(np.minimum(_GLASS_INSET, 0.25 * hg)[:, None], 0.3 * edge) * vin
    rings = rings - d[..., None] * n3

    pole0 = np.array([xs[0], 0.0, float(0.5 * (lay.z_top(xs[:1]) + lay.z_bottom(xs[:1]))[0])])
    pole1 = np.array([xs[-1], 0.0, float(0.5 * (lay.z_top(xs[-1:]) + lay.z_bottom(xs[-1:]))[0])])
    V, T = _grid_mesh(rings, pole0, pole1)
    labels = np.full(len(T), PART_BODY, dtype=np.int64)
    nq = 2 * (N - 1) * M
    labels[:nq] = np.repeat(np.where(cell_glass, PART_WINDOW, PART_BODY).reshape(-1), 2)
    if _signed_volume(V, T) < 0:
        T = T[:, ::-1].copy()
    loft = _Loft(ring_x, Yh, Zh, zc, hh, hw, k_sh, hg, (p.exp_lower, p.exp_upper))
    return V, T, labels, loft


# -- bumpers, mirrors, wheels, arches, bed, cargo box ------------------------------------------------------

def _bumper_band(p: VehicleParams, lay: _Layout, front: bool) -> tuple[float, float]:
    """Centre height and half-height of a bumper: a little below the middle of the visible end face
    (for the truck's rear, the chassis face below the cargo box)."""
    x_face = np.array([lay.x_nose if front else lay.x_tail])
    z_lo, z_hi = float(lay.z_bottom(x_face)[0]), float(lay.z_top(x_face)[0])
    if p.body_type == "truck" and not front:
        z_hi = min(z_hi, _cargo_floor(p))
    return z_lo + 0.45 * (z_hi - z_lo), min(p.bumper_half_height, 0.32 * (z_hi - z_lo))


def _bumper(p: VehicleParams, lay: _Layout, loft: _Loft, front: bool):
    """A bar wrapped around one end of the body at bumper height, fading into the body at its ends."""
    x = loft.x
    if front:
        x_face = lay.x_nose
        x_start = lay.x_front_axle + p.wheel_radius + p.arch_gap + 0.06
        idx = np.nonzero(x >= x_start)[0]
        r_plan = p.plan_round_front
    else:
        x_face = lay.x_tail
        x_start = lay.x_rear_axle - p.wheel_radius - p.arch_gap - 0.06
        idx = np.nonzero(x <= x_start)[0][::-1]
        r_plan = p.plan_round_rear
    zc, hb = _bumper_band(p, lay, front)
    xs = x[idx]
    ys = loft.outline_y(zc, idx)
    ok = ys > 1e-4
    xs, ys = xs[ok], ys[ok]
    # Depth: full around the end, fading to 1.5 cm inside the body over the part near the wheel arch.
    dist = np.abs(xs - x_start)
    full = max(abs(x_face - x_start) - r_plan * 0.8, 0.08)
    f = np.clip(dist / full, 0.0, 1.0)
    f = f * f * (3 - 2 * f)
    d_out = -0.015 + (p.bumper_depth + 0.015) * f
    # Around the end through the body's tip on the centre line, so the bumper face reaches the end of
    # the vehicle (x_face + bumper_depth = +-length / 2).
    cx = np.concatenate([xs, [x_face], xs[::-1]])
    cy = np.concatenate([ys, [0.0], -ys[::-1]])
    dout = np.concatenate([d_out, [d_out[-1]], d_out[::-1]])
    tx = np.gradient(cx)
    ty = np.gradient(cy)
    tn = np.hypot(tx, ty) + 1e-12
    nx, ny = -ty / tn, tx / tn
    if ny[0] < 0:
        nx, ny = -nx, -ny
    # Inner face 3 cm inside the outline, less where the outline turns tighter than that (so the tube
    # never folds): curvature = turn of the normal per unit length.
    ang = np.unwrap(np.arctan2(ny, nx))
    seg = np.hypot(np.diff(cx), np.diff(cy))
    kappa = np.abs(np.diff(ang)) / np.maximum(seg, 1e-9)
    kappa = np.maximum(np.concatenate([kappa[:1], kappa]), np.concatenate([kappa, kappa[-1:]]))
    d_in = np.minimum(0.03, 0.6 / np.maximum(kappa, 1e-9))
    d_in = np.maximum(d_in, 0.02)
    # Never wider than the body: the outer face stays 4 mm inside |y| = width / 2.
    d_lim = (0.5 * p.width - 0.004 - np.abs(cy)) / np.maximum(np.abs(ny), 1e-6)
    dout = np.minimum(dout, d_lim)
    rc = np.minimum(0.025, 0.45 * np.minimum(dout + d_in, 2 * hb))
    A, B = _rounded_rect(-d_in, dout, np.full_like(dout, -hb), np.full_like(dout, hb), rc)
    rings = np.stack([cx[:, None] + nx[:, None] * A, cy[:, None] + ny[:, None] * A, zc + B], axis=-1)
    V, T = _grid_mesh(rings, rings[0].mean(axis=0), rings[-1].mean(axis=0))
    return V, _outward(V, T)


def _contour_y_at(Yh: np.ndarray, Zh: np.ndarray, z: float) -> float:
    """Outermost y where the half contour (H,) crosses height z."""
    z0, z1 = Zh[:-1], Zh[1:]
    cross = (np.minimum(z0, z1) <= z) & (np.maximum(z0, z1) > z)
    if not np.any(cross):
        return float(Yh.max())
    t = (z - z0[cross]) / (z1[cross] - z0[cross])
    return float(np.max(Yh[:-1][cross] + t * (Yh[1:][cross] - Yh[:-1][cross])))


def _mirror(p: VehicleParams, lay: _Layout, loft: _Loft, side: float):
    """A side mirror on the door just behind the windshield base: a housing that reaches
    ``mirror_reach`` beyond the body side, on a stalk that overlaps the body.

    Returns two closed meshes [(V, T) housing, (V, T) stalk], outward-oriented.
    """
    xm = lay.x_cowl - p.mirror_back
    i = int(np.argmin(np.abs(loft.x - xm)))
    z_sh = float(loft.Z[i, loft.k_shoulder])
    zm = z_sh + max(0.035, min(0.09, 0.45 * float(loft.hg[i])))
    ys = _contour_y_at(loft.Y[i], loft.Z[i], zm)  # body surface at the mount
    y_out = float(loft.hw.max()) + p.mirror_reach
    hw_house = 0.5 * min(0.22, y_out - ys)
    yc = y_out - hw_house
    housing = _superellipsoid((xm, side * yc, zm), (0.5 * p.mirror_length, hw_house, 0.5 * p.mirror_height))
    y0 = ys - 0.03
    zs = zm - 0.2 * p.mirror_height
    stalk = _superellipsoid((xm + 0.1 * p.mirror_length, side * 0.5 * (y0 + yc), zs),
                            (0.3 * p.mirror_length, 0.5 * (yc - y0), 0.025), e=0.7, n_lat=5, n_lon=10)
    return [housing, stalk]


@dataclass(frozen=True)
class _Wheel:
    x: float
    y: float  # wheel centre (signed), metres
    side: float  # +1 left, -1 right
    y_inner: float  # |y| of the arch cutter's inner face


def _wheel_layout(p: VehicleParams, lay: _Layout, loft: _Loft) -> list[_Wheel]:
    out = []
    for xa in (lay.x_front_axle, lay.x_rear_axle):
        i = int(np.argmin(np.abs(loft.x - xa)))
        y_body = float(loft.outline_y(p.wheel_radius, np.array([i]))[0])
        y_out = y_body - p.wheel_inset
        yc = y_out - p.tire_width / 2
        y_in = yc - p.tire_width / 2 - 0.035
        for side in (1.0, -1.0):
            out.append(_Wheel(xa, side * yc, side, y_in))
    return out


def _wheel(p: VehicleParams, w: _Wheel):
    """Tyre with rounded shoulders and a dished rim, touching z = 0 at its bottom."""
    R, tw = p.wheel_radius, p.tire_width
    rs = 0.28 * tw
    r_rim = 0.62 * R
    dish = min(0.035, 0.3 * tw)
    hub = 0.18 * R
    th = np.linspace(0.0, 0.5 * np.pi, 5)
    pr = [0.0, R - rs]
    pa = [-tw / 2, -tw / 2]
    pr += list(R - rs + rs * np.sin(th[1:]))  # inner shoulder
    pa += list(-tw / 2 + rs - rs * np.cos(th[1:]))
    pr += list(R - rs + rs * np.cos(th))  # outer shoulder (from the tread edge)
    pa += list(tw / 2 - rs + rs * np.sin(th))
    pr += [r_rim + 0.01, r_rim, hub, hub * 0.7, 0.0]
    pa += [tw / 2 - 0.004, tw / 2 - dish, tw / 2 - dish, tw / 2 - dish + 0.012, tw / 2 - dish + 0.012]
    return _revolve_y(np.array(pr), np.array(pa), 36, (w.x, w.y, R), w.side)


def _arch_cutter(m3d, p: VehicleParams, w: _Wheel):
    """Cylinder along y that carves the wheel arch and well out of the body."""
    Ra = p.wheel_radius + p.arch_gap
    length = p.width
    cyl = m3d.Manifold.cylinder(length, Ra, Ra, 48).rotate((-90.0, 0.0, 0.0))  # +z -> +y, y in [0, length]
    y0 = w.y_inner if w.side > 0 else -w.y_inner - length
    V, T = _m3d_arrays(cyl)
    V = V + np.array([w.x, y0, p.wheel_radius + p.arch_lift])
    return _manifold(m3d, V, T, PART_BODY)


def _m3d_arrays(man):
    mesh = man.to_mesh64()
    return np.array(mesh.vert_properties, dtype=np.float64)[:, :3], np.array(mesh.tri_verts, dtype=np.int64)


def _box_mesh(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=float)
    V = lo + c * (hi - lo)
    T = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return V, _outward(V, T)


def _pickup_bed(p: VehicleParams, lay: _Layout, wheels: list[_Wheel]):
    """The bed cavity (to subtract) and the wheel-well humps inside it (to add back)."""
    import manifold3d as m3d

    wall = 0.05
    x0 = lay.x_tail + max(0.07, 0.5 * p.plan_round_rear)
    x1 = lay.x_deck - 0.07
    y1 = p.width / 2 - wall
    z_floor = lay.z_tail_top - p.bed_depth
    V, T = _box_mesh((x0, -y1, z_floor), (x1, y1, p.height + 1.0))
    bed = _manifold(m3d, V, T, PART_BODY)
    tubs = []
    Ra = p.wheel_radius + p.arch_gap + 0.03
    for w in wheels:
        if w.x > lay.x_rear_axle + 1e-9:
            continue
        ya, yb = w.y_inner - 0.03, y1 + 0.005
        cyl = m3d.Manifold.cylinder(yb - ya, Ra, Ra, 48).rotate((-90.0, 0.0, 0.0))
        Vc, Tc = _m3d_arrays(cyl)
        y0 = ya if w.side > 0 else -yb
        Vc = Vc + np.array([w.x, y0, p.wheel_radius + p.arch_lift])
        tub = _manifold(m3d, Vc, Tc, PART_BODY)
        Vb, Tb = _box_mesh((w.x - 2 * Ra, -p.width, z_floor - 0.02), (w.x + 2 * Ra, p.width, p.height))
        tubs.append(tub ^ _manifold(m3d, Vb, Tb, PART_BODY))
    return bed, tubs


def _cargo_floor(p: VehicleParams) -> float:
    """Height of the truck's cargo box floor: clear of the rear wheel arches."""
    return max(p.clearance + 0.5, 2 * p.wheel_radius + p.arch_gap + p.arch_lift + 0.08)


def _cargo_box(p: VehicleParams, lay: _Layout):
    """The small truck's cargo box: flat ends, rounded long edges, from behind the cab to the tail."""
    x0 = -p.length / 2 + 0.02
    x1 = lay.x_deck - 0.08
    z0 = _cargo_floor(p)
    z1 = p.height
    hw = p.width / 2
    r = np.full(2, 0.05)
    A, B = _rounded_rect(np.full(2, -hw), np.full(2, hw), np.full(2, z0), np.full(2, z1), r, 5)
    rings = np.stack([np.broadcast_to(np.array([x0, x1])[:, None], A.shape), A, B], axis=-1)
    zc = 0.5 * (z0 + z1)
    V, T = _grid_mesh(rings, np.array([x0, 0.0, zc]), np.array([x1, 0.0, zc]))
    return V, _outward(V, T)


def _label_lights(p: VehicleParams, lay: _Layout, V, T, L) -> None:
    """Label head lamps and tail lamps (in place): body triangles on the end faces in lamp bands."""
    cand = L == PART_BODY
    if not np.any(cand):
        return
    a, b, c = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    cen = (a + b + c) / 3.0
    n = np.cross(b - a, c - a)
    n = n / (np.linalg.norm(n, axis=1, keepdims=True) + 1e-15)
    ay = np.abs(cen[:, 1])
    hw = p.width / 2
    zf_top = float(lay.z_top(np.array([lay.x_nose - 0.25]))[0])
    zr_top = float(lay.z_top(np.array([lay.x_tail + 0.15]))[0])
    head = (cand & (n[:, 0] > 0.35) & (cen[:, 0] > lay.x_nose - 0.6) & (cen[:, 2] > zf_top - 0.16)
            & (cen[:, 2] < zf_top - 0.04) & (ay > 0.45 * hw) & (ay < 0.92 * hw))
    z0, z1 = zr_top - 0.22, zr_top - 0.07
    if p.body_type == "truck":  # on the chassis between the bumper and the cargo box floor
        zc, hb = _bumper_band(p, lay, front=False)
        z0, z1 = zc + hb + 0.005, _cargo_floor(p) - 0.005
    tail = (cand & (n[:, 0] < -0.35) & (cen[:, 0] < lay.x_tail + 0.5) & (cen[:, 2] > z0)
            & (cen[:, 2] < z1) & (ay > 0.55 * hw) & (ay < 0.95 * hw))
    L[head | tail] = PART_LIGHT
