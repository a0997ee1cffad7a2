"""The body loft of a procedural vehicle: lower body and greenhouse as one lofted, watertight surface
with inset, labelled windows (see :mod:`kitti_io.sim.vehicles` for the technique).

Building block of :mod:`kitti_io.sim.vehicles`; its names are internal to the simulator (import the
public ones from there).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .mesh_primitives import grid_mesh, signed_volume
from .vehicle_layout import GLASS_GAP, MIN_STEP, VehicleLayout
from .vehicle_mesh import PART_BODY, PART_WINDOW
from .vehicle_params import VehicleParams

# Greenhouse cross-section samples (polar angle in degrees, 0 = shoulder, 90 = roof centre) and the
# bands that may hold glass: side glass between PSI_SIDE, windshield/rear window above PSI_TOP.
_PSI = np.array([2.5, 6.0, 7.5, 14.0, 22.0, 30.0, 37.0, 38.5, 46.0, 52.0, 53.5, 62.0, 71.0, 80.5, 90.0])
_PSI_SIDE = (6.0, 38.5)
_PSI_TOP = 52.0
_N_LOWER = 12  # samples of the lower quadrant (bottom centre .. widest line)
_N_SHOULDER = 3  # samples from the widest line up to the greenhouse base
_GLASS_INSET = 0.012  # how far glass sits inside the body surface


def _sup_point(phi: np.ndarray, p: float) -> tuple[np.ndarray, np.ndarray]:
    """Point of the unit superellipse ``|u|^p + |v|^p = 1`` at polar angle ``phi`` (radians)."""
    c, s = np.cos(phi), np.sin(phi)
    r = (np.abs(c) ** p + np.abs(s) ** p) ** (-1.0 / p)
    return r * c, r * s


@dataclass
class BodyLoft:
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


def _stations(p: VehicleParams, lay: VehicleLayout, features: list[float]) -> np.ndarray:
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
    # No two stations closer than MIN_STEP: nearly coincident rings would be merged by manifold3d's
    # tolerance into folded triangles. Features and both ends are kept; others give way.
    is_feat = np.isin(x, feats) | (x == x0) | (x == x1)
    keep = np.ones(len(x), dtype=bool)
    last = x[0]
    for i in range(1, len(x) - 1):
        if x[i] - last < MIN_STEP and not is_feat[i]:
            keep[i] = False
        else:
            last = x[i]
    x = x[keep]
    if x[-1] - x[-2] < MIN_STEP and not is_feat[-2]:
        x = np.delete(x, -2)
    return x


def body_loft(p: VehicleParams, lay: VehicleLayout):
    """The lower body + greenhouse loft with inset, labelled windows.

    Each station's closed cross-section runs counter-clockwise in (y, z) seen from +x: from the bottom
    centre along the lower superellipse quadrant to the widest line, up the shoulder to the greenhouse
    base (at ``greenhouse_ratio`` of the half-width), over the greenhouse to the roof centre, and back
    down the mirror image. Where the greenhouse height is 0 (hood, trunk) its points lie on the shoulder
    superellipse, so the point count is the same at every station and the grid stays regular.

    Returns:
        V (V, 3) float64 and T (F, 3) int64 (outward), labels (F,) int64 (PART_BODY / PART_WINDOW), and
        the :class:`BodyLoft` description the other parts are fitted to.
    """
    side_w = lay.side_windows()
    ws = lay.windshield()
    rw = lay.rear_window()
    glass_x = [(a, b, GLASS_GAP) for a, b in side_w] + [ws] + ([rw] if rw else [])
    feats = [lay.x_cowl, lay.x_roof_front, lay.x_roof_rear, lay.x_deck, lay.x_peak]
    for a, b, gap in glass_x:
        feats += [a, a + gap, b - gap, b]
    xs = _stations(p, lay, feats)
    ring_x = xs[1:-1]  # xs[0], xs[-1] are the poles
    N = len(ring_x)
    Yh, Zh, psi_h, loft = _half_contour(p, lay, ring_x)

    # Full loop: half contour, then its mirror image back down (without the two centre points).
    Y = np.concatenate([Yh, -Yh[:, -2:0:-1]], axis=1)
    Z = np.concatenate([Zh, Zh[:, -2:0:-1]], axis=1)
    psi = np.concatenate([psi_h, psi_h[-2:0:-1]])
    M = Y.shape[1]
    vin, cell_glass = _glass_grid(ring_x, psi, loft.hg, side_w, ws, rw)
    rings = np.stack([np.broadcast_to(ring_x[:, None], Y.shape), Y, Z], axis=-1)
    rings = _inset_glass(rings, Y, vin, loft.hg)

    pole0 = np.array([xs[0], 0.0, float(0.5 * (lay.z_top(xs[:1]) + lay.z_bottom(xs[:1]))[0])])
    pole1 = np.array([xs[-1], 0.0, float(0.5 * (lay.z_top(xs[-1:]) + lay.z_bottom(xs[-1:]))[0])])
    V, T = grid_mesh(rings, pole0, pole1)
    labels = np.full(len(T), PART_BODY, dtype=np.int64)
    nq = 2 * (N - 1) * M
    labels[:nq] = np.repeat(np.where(cell_glass, PART_WINDOW, PART_BODY).reshape(-1), 2)
    if signed_volume(V, T) < 0:
        T = T[:, ::-1].copy()
    return V, T, labels, loft


def _half_contour(p: VehicleParams, lay: VehicleLayout, ring_x: np.ndarray):
    """The half cross-sections (bottom centre .. roof centre, y >= 0) at the stations ``ring_x``.

    Returns:
        ``(Yh, Zh, psi_h, loft)``: (N, H) y and z of each station's half contour, (H,) the greenhouse
        polar angle of each contour point (nan below the greenhouse), and the :class:`BodyLoft`.
    """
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
    k_sh = _N_LOWER + _N_SHOULDER - 1
    # psi per half-contour point (nan outside the greenhouse)
    psi_h = np.concatenate([np.full(_N_LOWER + _N_SHOULDER, np.nan), _PSI])
    loft = BodyLoft(ring_x, Yh, Zh, zc, hh, hw, k_sh, hg, (p.exp_lower, p.exp_upper))
    return Yh, Zh, psi_h, loft


def _glass_grid(ring_x: np.ndarray, psi: np.ndarray, hg: np.ndarray, side_w, ws, rw):
    """Which grid vertices (N, M) and cells (N - 1, M) of the full loop are glass.

    Glass regions are grid cells (station interval i, contour segment j) inside a window's x interval
    (``side_w`` on the side band of ``psi``, the windshield ``ws`` and rear window ``rw`` on the top
    band) where the greenhouse is higher than 2 cm.
    """
    N = len(ring_x)
    M = len(psi)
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
    return vin, cell_glass


def _inset_glass(rings: np.ndarray, Y: np.ndarray, vin: np.ndarray, hg: np.ndarray) -> np.ndarray:
    """The (N, M, 3) loop ``rings`` with the glass vertices ``vin`` moved into the body.

    Glass vertices move along the outward surface normal (3D: on a steep rear window the normal points
    along x, and moving along the cross-section's own normal would slide vertices along the pane instead
    of into it).
    """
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
    return rings - d[..., None] * n3
