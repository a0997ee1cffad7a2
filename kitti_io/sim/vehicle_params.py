"""The parameters of a procedural vehicle: body-type tables, the random draw and its consistency fixes.

:func:`vehicle_params` turns a seed (and optionally a body type) into a :class:`VehicleParams`: every
number that defines one vehicle, drawn uniformly from per-body-type ranges (:data:`BODY_TYPES`, in a
fixed order that is part of the random stream) and then made consistent with the side profile of
:mod:`kitti_io.sim.vehicle_layout`. :mod:`kitti_io.sim.vehicles` builds the mesh from it.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .vehicle_layout import VehicleLayout

__all__ = ["BODY_TYPES", "BODY_TYPE_WEIGHTS", "VehicleParams", "vehicle_params"]

#: The procedural body types, in a fixed order (their index is part of the random stream).
BODY_TYPES: tuple[str, ...] = ("sedan", "hatchback", "wagon", "coupe", "suv", "van", "pickup", "truck")
#: How often each body type is drawn when :func:`~kitti_io.sim.vehicles.make_vehicle` is given no body type
#: (an urban mix).
BODY_TYPE_WEIGHTS: dict[str, float] = {
    "sedan": 0.24, "hatchback": 0.18, "wagon": 0.10, "coupe": 0.05,
    "suv": 0.22, "van": 0.09, "pickup": 0.08, "truck": 0.04,
}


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
        lay = VehicleLayout(VehicleParams(**q))
        if float(lay.z_top(np.array([lay.x_front_axle]))[0]) >= arch_top + 0.05 or q["hood_drop"] <= 0.0:
            break
        q["hood_drop"] = max(0.0, q["hood_drop"] - 0.01)
    # Roof length.
    lay = VehicleLayout(VehicleParams(**q))
    if lay.x_roof_front - lay.x_roof_rear < 0.35:
        run = max(0.03, (lay.x_roof_front - 0.35) - lay.x_deck)
        rise = lay.z_roof_rear - lay.z_deck
        q["rear_window_angle"] = float(np.degrees(np.arctan2(rise, run)))
    return VehicleParams(**q)

