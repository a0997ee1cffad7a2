"""The parts of a procedural vehicle besides the body loft: bumpers, side mirrors, wheels and the
cutters of their arches, the pickup's bed, the truck's cargo box, and the lamp labels.

Building block of :mod:`kitti_io.sim.vehicles`; its names are internal to the simulator (import the
public ones from there).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .mesh_primitives import (
    aabb_mesh,
    grid_mesh,
    manifold_arrays,
    outward,
    revolve_y,
    rounded_rect,
    superellipsoid,
    to_manifold,
)
from .vehicle_layout import VehicleLayout
from .vehicle_loft import BodyLoft
from .vehicle_mesh import PART_BODY, PART_LIGHT
from .vehicle_params import VehicleParams


def _bumper_band(p: VehicleParams, lay: VehicleLayout, front: bool) -> tuple[float, float]:
    """Centre height and half-height of a bumper: a little below the middle of the visible end face
    (for the truck's rear, the chassis face below the cargo box)."""
    x_face = np.array([lay.x_nose if front else lay.x_tail])
    z_lo, z_hi = float(lay.z_bottom(x_face)[0]), float(lay.z_top(x_face)[0])
    if p.body_type == "truck" and not front:
        z_hi = min(z_hi, _cargo_floor(p))
    return z_lo + 0.45 * (z_hi - z_lo), min(p.bumper_half_height, 0.32 * (z_hi - z_lo))


def bumper(p: VehicleParams, lay: VehicleLayout, loft: BodyLoft, front: bool):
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
    A, B = rounded_rect(-d_in, dout, np.full_like(dout, -hb), np.full_like(dout, hb), rc)
    rings = np.stack([cx[:, None] + nx[:, None] * A, cy[:, None] + ny[:, None] * A, zc + B], axis=-1)
    V, T = grid_mesh(rings, rings[0].mean(axis=0), rings[-1].mean(axis=0))
    return V, outward(V, T)


def _contour_y_at(Yh: np.ndarray, Zh: np.ndarray, z: float) -> float:
    """Outermost y where the half contour (H,) crosses height z."""
    z0, z1 = Zh[:-1], Zh[1:]
    cross = (np.minimum(z0, z1) <= z) & (np.maximum(z0, z1) > z)
    if not np.any(cross):
        return float(Yh.max())
    t = (z - z0[cross]) / (z1[cross] - z0[cross])
    return float(np.max(Yh[:-1][cross] + t * (Yh[1:][cross] - Yh[:-1][cross])))


def mirror(p: VehicleParams, lay: VehicleLayout, loft: BodyLoft, side: float):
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
    housing = superellipsoid((xm, side * yc, zm), (0.5 * p.mirror_length, hw_house, 0.5 * p.mirror_height))
    y0 = ys - 0.03
    zs = zm - 0.2 * p.mirror_height
    stalk = superellipsoid((xm + 0.1 * p.mirror_length, side * 0.5 * (y0 + yc), zs),
                            (0.3 * p.mirror_length, 0.5 * (yc - y0), 0.025), e=0.7, n_lat=5, n_lon=10)
    return [housing, stalk]


@dataclass(frozen=True)
class _Wheel:
    x: float
    y: float  # wheel centre (signed), metres
    side: float  # +1 left, -1 right
    y_inner: float  # |y| of the arch cutter's inner face


def wheel_layout(p: VehicleParams, lay: VehicleLayout, loft: BodyLoft) -> list[_Wheel]:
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


def wheel(p: VehicleParams, w: _Wheel):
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
    return revolve_y(np.array(pr), np.array(pa), 36, (w.x, w.y, R), w.side)


def arch_cutter(m3d, p: VehicleParams, w: _Wheel):
    """Cylinder along y that carves the wheel arch and well out of the body."""
    Ra = p.wheel_radius + p.arch_gap
    length = p.width
    cyl = m3d.Manifold.cylinder(length, Ra, Ra, 48).rotate((-90.0, 0.0, 0.0))  # +z -> +y, y in [0, length]
    y0 = w.y_inner if w.side > 0 else -w.y_inner - length
    V, T = manifold_arrays(cyl)
    V = V + np.array([w.x, y0, p.wheel_radius + p.arch_lift])
    return to_manifold(m3d, V, T, PART_BODY)




def pickup_bed(p: VehicleParams, lay: VehicleLayout, wheels: list[_Wheel]):
    """The bed cavity (to subtract) and the wheel-well humps inside it (to add back)."""
    import manifold3d as m3d

    wall = 0.05
    x0 = lay.x_tail + max(0.07, 0.5 * p.plan_round_rear)
    x1 = lay.x_deck - 0.07
    y1 = p.width / 2 - wall
    z_floor = lay.z_tail_top - p.bed_depth
    V, T = aabb_mesh((x0, -y1, z_floor), (x1, y1, p.height + 1.0))
    bed = to_manifold(m3d, V, T, PART_BODY)
    tubs = []
    Ra = p.wheel_radius + p.arch_gap + 0.03
    for w in wheels:
        if w.x > lay.x_rear_axle + 1e-9:
            continue
        ya, yb = w.y_inner - 0.03, y1 + 0.005
        cyl = m3d.Manifold.cylinder(yb - ya, Ra, Ra, 48).rotate((-90.0, 0.0, 0.0))
        Vc, Tc = manifold_arrays(cyl)
        y0 = ya if w.side > 0 else -yb
        Vc = Vc + np.array([w.x, y0, p.wheel_radius + p.arch_lift])
        tub = to_manifold(m3d, Vc, Tc, PART_BODY)
        Vb, Tb = aabb_mesh((w.x - 2 * Ra, -p.width, z_floor - 0.02), (w.x + 2 * Ra, p.width, p.height))
        tubs.append(tub ^ to_manifold(m3d, Vb, Tb, PART_BODY))
    return bed, tubs


def _cargo_floor(p: VehicleParams) -> float:
    """Height of the truck's cargo box floor: clear of the rear wheel arches."""
    return max(p.clearance + 0.5, 2 * p.wheel_radius + p.arch_gap + p.arch_lift + 0.08)


def cargo_box(p: VehicleParams, lay: VehicleLayout):
    """The small truck's cargo box: flat ends, rounded long edges, from behind the cab to the tail."""
    x0 = -p.length / 2 + 0.02
    x1 = lay.x_deck - 0.08
    z0 = _cargo_floor(p)
    z1 = p.height
    hw = p.width / 2
    r = np.full(2, 0.05)
    A, B = rounded_rect(np.full(2, -hw), np.full(2, hw), np.full(2, z0), np.full(2, z1), r, 5)
    rings = np.stack([np.broadcast_to(np.array([x0, x1])[:, None], A.shape), A, B], axis=-1)
    zc = 0.5 * (z0 + z1)
    V, T = grid_mesh(rings, np.array([x0, 0.0, zc]), np.array([x1, 0.0, zc]))
    return V, outward(V, T)


def label_lights(p: VehicleParams, lay: VehicleLayout, V, T, L) -> None:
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
