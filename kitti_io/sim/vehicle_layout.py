"""Side and plan profiles of a procedural vehicle: the stations along the car and the outline functions
(lower-body top and bottom, half-width, greenhouse top line, window intervals) of one
:class:`~kitti_io.sim.vehicle_params.VehicleParams`. The body loft (:mod:`kitti_io.sim.vehicle_loft`)
and the add-on parts (:mod:`kitti_io.sim.vehicle_parts`) are fitted to them.

Building block of :mod:`kitti_io.sim.vehicles`; its names are internal to the simulator (import the
public ones from there).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # annotations only: vehicle_params imports this module
    from .vehicle_params import VehicleParams

MIN_STEP = 0.002  # smallest distance between loft stations, metres
GLASS_GAP = 0.015  # width of the rubber/frame band around each pane, metres along x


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
        for end, (d0, d1, h0, h1) in ((0, (delta[0], delta[1], h[0], h[1])),
                                      (-1, (delta[-1], delta[-2], h[-1], h[-2]))):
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


class VehicleLayout:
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
        return (self.x_roof_front + 0.04 * c, self.x_cowl - 0.02 * c, max(GLASS_GAP * c, 2 * MIN_STEP))

    def rear_window(self) -> tuple[float, float, float] | None:
        """(x0, x1, frame band along x) of the rear window glass, None when the pane is too small."""
        c = math.cos(math.radians(self.p.rear_window_angle))
        a, b = self.x_deck + 0.04 * c, self.x_roof_rear - 0.03 * c
        gap = max(GLASS_GAP * c, 2 * MIN_STEP)
        return (a, b, gap) if (b - a) / c > 0.15 and b - a > 3 * gap else None

