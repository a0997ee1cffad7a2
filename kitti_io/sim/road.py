"""Road geometry for simulated streets: paths of straight segments and circular arcs, and motion along them.

World frame: east-north-up metres, the ground at z = 0, yaw counter-clockwise from +x (east), radians.
Everything here is planar (x, y, yaw) and exact: a :class:`Path` is a chain of primitives of constant
curvature (0 for a straight, 1/r for an arc turning left, -1/r turning right) evaluated in closed form,
and a :class:`Motion` is a piecewise-constant-acceleration history of the arc length s(t) along a path.

* :class:`Path`: ``pose(s) -> (x, y, yaw)``, lateral ``offset(d)`` (left positive: a chain of arcs and
  straights offset sideways is again one, with radius r - d on a left arc), ``reversed()``, ``sub(s0, s1)``,
  ``then(other)`` and ``project(points) -> (s, d, distance)``. Outside [0, length] a path continues straight
  along its end tangents.
* :class:`Motion`: knots (t, s, v) with constant acceleration in between; ``s_at(t)``, ``v_at(t)``,
  ``time_at(s)``, ``shifted(dt)``; before the first and after the last knot it continues at constant speed.
* :func:`speed_profile`: the fastest motion along a path under piecewise-constant speed limits, stops
  with dwell times and acceleration / deceleration limits; :func:`curvature_limits` gives the speed
  limits that keep the lateral acceleration v^2 |k| and the yaw rate v |k| within bounds.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

__all__ = ["Path", "Motion", "Sway", "speed_profile", "curvature_limits", "s_curve", "wrap_angle"]


def wrap_angle(a):
    """Angle(s) wrapped to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=np.float64), 2 * np.pi)


def _advance(x, y, yaw, k, ds):
    """Pose after ``ds`` metres of constant curvature ``k`` from (x, y, yaw); arrays broadcast.

    Closed form: the chord has length ds * sinc(k ds / 2) and points along yaw + k ds / 2, which holds
    for straights (k = 0) too.
    """
    half = 0.5 * k * ds
    chord = ds * np.sinc(half / np.pi)
    return x + chord * np.cos(yaw + half), y + chord * np.sin(yaw + half), yaw + 2 * half


class Path:
    """A planar path: a start pose and a chain of constant-curvature primitives, parametrised by arc length.

    Args:
        start: (x, y, yaw) of the path at s = 0, world frame (metres, radians).
        lengths: (n,) primitive lengths, metres, >= 0.
        curvatures: (n,) primitive curvatures, 1/m (positive: turning left, counter-clockwise).

    Attributes:
        knots: (n + 1,) arc length at the start of each primitive, then the total length.
        starts: (n + 1, 3) pose (x, y, yaw) at each knot.
    """

    def __init__(self, start: Sequence[float], lengths=(), curvatures=()):
        self.start = tuple(float(v) for v in start)
        self.lengths = np.asarray(lengths, dtype=np.float64).reshape(-1)
        self.curvatures = np.asarray(curvatures, dtype=np.float64).reshape(-1)
        if self.lengths.shape != self.curvatures.shape or np.any(self.lengths < 0):
            raise ValueError("a path needs as many non-negative lengths as curvatures")
        self.knots = np.concatenate([[0.0], np.cumsum(self.lengths)])
        starts = np.empty((len(self.lengths) + 1, 3))
        starts[0] = self.start
        for i, (L, k) in enumerate(zip(self.lengths, self.curvatures)):
            starts[i + 1] = _advance(*starts[i], k, L)
        self.starts = starts

    @property
    def length(self) -> float:
        return float(self.knots[-1])

    @property
    def end(self) -> tuple[float, float, float]:
        """(x, y, yaw) at s = length."""
        return tuple(float(v) for v in self.starts[-1])

    def __len__(self) -> int:
        return len(self.lengths)

    def pose(self, s):
        """(x, y, yaw) at arc length(s) ``s`` (scalar or any shape; the outputs have that shape).

        Beyond the ends the path continues straight along the end tangent. yaw is not wrapped.
        """
        s = np.asarray(s, dtype=np.float64)
        n = len(self.lengths)
        if n == 0:
            return _advance(*self.start, 0.0, s)
        i = np.clip(np.searchsorted(self.knots, s, side="right") - 1, 0, n - 1)
        ds = s - self.knots[i]
        k = np.where((s < 0) | (s > self.length), 0.0, self.curvatures[i])
        after = s > self.length
        base = np.where(after[..., None], self.starts[-1], self.starts[i])
        ds = np.where(after, s - self.length, ds)
        return _advance(base[..., 0], base[..., 1], base[..., 2], k, ds)

    def curvature(self, s):
        """Curvature (1/m) at arc length(s) ``s`` (0 beyond the ends); same shape as ``s``."""
        s = np.asarray(s, dtype=np.float64)
        if not len(self.lengths):
            return np.zeros(s.shape)
        i = np.clip(np.searchsorted(self.knots, s, side="right") - 1, 0, len(self.lengths) - 1)
        return np.where((s < 0) | (s > self.length), 0.0, self.curvatures[i])

    def points(self, s) -> np.ndarray:
        """(..., 2) x, y at arc lengths ``s``."""
        x, y, _ = self.pose(s)
        return np.stack([x, y], axis=-1)

    def offset(self, d: float) -> "Path":
        """The parallel path ``d`` metres to the left (negative: right), same direction.

        Each primitive of curvature k keeps its centre: its length scales by (1 - k d), its curvature
        becomes k / (1 - k d). Raises ValueError when an arc's radius would drop to zero or below.
        """
        scale = 1.0 - self.curvatures * d
        if np.any(scale <= 1e-9):
            raise ValueError(f"offset {d} m is beyond the centre of an arc of the path")
        x, y, yaw = self.start
        return Path((x - d * np.sin(yaw), y + d * np.cos(yaw), yaw), self.lengths * scale, self.curvatures / scale)

    def reversed(self) -> "Path":
        """The same curve driven the other way: starts at the end pose turned by pi."""
        x, y, yaw = self.end
        return Path((x, y, yaw + np.pi), self.lengths[::-1], -self.curvatures[::-1])

    def sub(self, s0: float, s1: float) -> "Path":
        """The part from arc length ``s0`` to ``s1`` (s0 <= s1; either may lie beyond the ends, where the
        straight continuations become primitives)."""
        if s1 < s0:
            raise ValueError("sub needs s0 <= s1")
        cuts = np.unique(np.concatenate([[s0, s1], self.knots[(self.knots > s0) & (self.knots < s1)]]))
        mids = 0.5 * (cuts[:-1] + cuts[1:])
        return Path(tuple(float(v) for v in self.pose(s0)), np.diff(cuts), self.curvature(mids))

    def then(self, other: "Path", tol: float = 1e-6) -> "Path":
        """This path followed by ``other``, which must start where this one ends (within ``tol`` metres
        and radians)."""
        ex, ey, eyaw = self.end
        ox, oy, oyaw = other.start
        if np.hypot(ex - ox, ey - oy) > tol or abs(wrap_angle(eyaw - oyaw)) > tol:
            raise ValueError(f"paths do not join: end {self.end} vs start {other.start}")
        return Path(self.start, np.concatenate([self.lengths, other.lengths]),
                    np.concatenate([self.curvatures, other.curvatures]))

    def extended(self, lengths, curvatures) -> "Path":
        """This path followed by more primitives."""
        return Path(self.start, np.concatenate([self.lengths, np.atleast_1d(lengths)]),
                    np.concatenate([self.curvatures, np.atleast_1d(curvatures)]))

    def transformed(self, x: float, y: float, yaw: float) -> "Path":
        """The path moved rigidly: rotated by ``yaw`` about the origin, then shifted by (x, y)."""
        c, s = np.cos(yaw), np.sin(yaw)
        x0, y0, a0 = self.start
        return Path((c * x0 - s * y0 + x, s * x0 + c * y0 + y, a0 + yaw), self.lengths, self.curvatures)

    def project(self, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closest points on the path (its finite extent [0, length]) to ``points``.

        Args:
            points: (N, 2) x, y, world frame.

        Returns:
            ``(s, d, dist)``, each (N,): the arc length of the closest point, the signed lateral offset of
            the point from the path there (left positive; the point minus the closest point, along the
            left normal) and the distance to it.
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        best_s = np.zeros(len(p))
        best = np.full(len(p), np.inf)
        if not len(self.lengths):
            best = np.hypot(p[:, 0] - self.start[0], p[:, 1] - self.start[1])
        for i, (L, k) in enumerate(zip(self.lengths, self.curvatures)):
            x0, y0, a0 = self.starts[i]
            if abs(k) < 1e-12:
                u = np.clip((p[:, 0] - x0) * np.cos(a0) + (p[:, 1] - y0) * np.sin(a0), 0.0, L)
            else:
                r = 1.0 / k  # signed: the centre lies r along the left normal
                cx, cy = x0 - r * np.sin(a0), y0 + r * np.cos(a0)
                ang = np.arctan2(p[:, 1] - cy, p[:, 0] - cx) - np.arctan2(y0 - cy, x0 - cx)
                sweep = abs(k) * L
                phi = np.mod(ang * np.sign(k), 2 * np.pi)  # swept angle from the primitive's start
                phi = np.where(phi > sweep, np.where(phi - sweep < 2 * np.pi - phi, sweep, 0.0), phi)
                u = phi / abs(k)
            qx, qy, _ = _advance(x0, y0, a0, k, u)
            dist = np.hypot(p[:, 0] - qx, p[:, 1] - qy)
            better = dist < best
            best = np.where(better, dist, best)
            best_s = np.where(better, self.knots[i] + u, best_s)
        qx, qy, yaw = self.pose(best_s)
        d = -(p[:, 0] - qx) * np.sin(yaw) + (p[:, 1] - qy) * np.cos(yaw)
        return best_s, d, best

    def stations(self, s0: float, s1: float, max_step: float, max_angle: float = np.radians(3.0)) -> np.ndarray:
        """(M,) increasing arc lengths from ``s0`` to ``s1`` (both included, and every knot between) at most
        ``max_step`` metres and ``max_angle`` radians of heading change apart."""
        cuts = np.unique(np.concatenate([[s0, s1], self.knots[(self.knots > s0) & (self.knots < s1)]]))
        out = [cuts[:1]]
        for a, b in zip(cuts[:-1], cuts[1:]):
            k = abs(float(self.curvature(0.5 * (a + b))))
            step = min(max_step, max_angle / k) if k > 0 else max_step
            n = max(1, int(np.ceil((b - a) / step - 1e-9)))
            out.append(np.linspace(a, b, n + 1)[1:])
        return np.concatenate(out)


def s_curve(start: Sequence[float], forward: float, lateral: float) -> Path:
    """Two opposite arcs of one radius that shift a path ``lateral`` metres sideways (left positive)
    over ``forward`` metres along the start heading, ending parallel to it (a lane change, pulling out of
    a parking place).

    Each arc turns by theta with tan(theta / 2) = |lateral| / forward and has radius
    forward / (2 sin theta).
    """
    theta = 2.0 * np.arctan2(abs(lateral), forward)
    if lateral == 0:
        return Path(start, [forward], [0.0])
    r = forward / (2.0 * np.sin(theta))
    k = np.sign(lateral) / r
    return Path(start, [r * theta, r * theta], [k, -k])


@dataclass(frozen=True)
class Motion:
    """Arc length along a path over time: knots with constant acceleration between them.

    Attributes:
        t: (K,) knot times, seconds, increasing.
        s: (K,) arc length at each knot, metres, non-decreasing.
        v: (K,) speed at each knot, m/s, >= 0; between knots the speed changes linearly in time.
    """

    t: np.ndarray
    s: np.ndarray
    v: np.ndarray

    @staticmethod
    def standstill(s: float = 0.0) -> "Motion":
        """Standing at ``s`` at all times."""
        return Motion(np.array([0.0]), np.array([float(s)]), np.array([0.0]))

    @staticmethod
    def constant(v: float, s0: float = 0.0) -> "Motion":
        """At ``s0`` at t = 0, moving at ``v`` m/s forever."""
        return Motion(np.array([0.0]), np.array([float(s0)]), np.array([float(v)]))

    def _locate(self, t):
        t = np.asarray(t, dtype=np.float64)
        K = len(self.t)
        if K == 1:
            i = np.zeros(t.shape, dtype=np.int64)
            return t, i, t - self.t[0], np.zeros(t.shape)
        i = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, K - 2)
        dt = t - self.t[i]
        a = (self.v[i + 1] - self.v[i]) / (self.t[i + 1] - self.t[i])
        before, after = t < self.t[0], t > self.t[-1]
        i = np.where(after, K - 1, i)
        dt = np.where(after, t - self.t[-1], dt)
        a = np.where(before | after, 0.0, a)
        return t, i, dt, a

    def s_at(self, t):
        """Arc length at time(s) ``t`` (same shape); constant speed before the first / after the last knot."""
        t, i, dt, a = self._locate(t)
        return self.s[i] + self.v[i] * dt + 0.5 * a * dt * dt

    def v_at(self, t):
        """Speed at time(s) ``t`` (same shape)."""
        t, i, dt, a = self._locate(t)
        return self.v[i] + a * dt

    def a_at(self, t):
        """Longitudinal acceleration at time(s) ``t`` (same shape)."""
        return self._locate(t)[3]

    def time_at(self, s: float) -> float:
        """The first time the arc length reaches ``s`` (-inf / inf when it never does going back / forward)."""
        s = float(s)
        if s < self.s[0]:
            return float(self.t[0] - (self.s[0] - s) / self.v[0]) if self.v[0] > 0 else -np.inf
        if s > self.s[-1]:
            return float(self.t[-1] + (s - self.s[-1]) / self.v[-1]) if self.v[-1] > 0 else np.inf
        i = int(np.searchsorted(self.s, s, side="left"))
        if i == 0 or self.s[i] == s:
            return float(self.t[i])
        i -= 1
        dt_seg = self.t[i + 1] - self.t[i]
        a = (self.v[i + 1] - self.v[i]) / dt_seg
        ds = s - self.s[i]
        if abs(a) < 1e-12:
            return float(self.t[i] + ds / self.v[i])
        disc = max(self.v[i] ** 2 + 2 * a * ds, 0.0)
        return float(self.t[i] + (np.sqrt(disc) - self.v[i]) / a)

    def shifted(self, dt: float) -> "Motion":
        """The same motion ``dt`` seconds later."""
        return Motion(self.t + dt, self.s, self.v)


def curvature_limits(path: Path, v_max: float, lateral_acc: float, yaw_rate: float) -> list[tuple[float, float, float]]:
    """Speed limits ``(s0, s1, v)`` on the arcs of ``path`` keeping v^2 |k| <= lateral_acc (m/s^2) and
    v |k| <= yaw_rate (rad/s), capped at ``v_max``."""
    out = []
    for a, L, k in zip(path.knots[:-1], path.lengths, path.curvatures):
        if abs(k) > 0:
            out.append((float(a), float(a + L), float(min(v_max, np.sqrt(lateral_acc / abs(k)), yaw_rate / abs(k)))))
    return out


def speed_profile(length: float, v_max: float, limits: Sequence[tuple[float, float, float]] = (),
                  stops: Sequence[tuple[float, float]] = (), accel: float = 1.2, decel: float = 1.8,
                  v_start: float | None = None, v_end: float | None = None, ds: float = 0.5) -> Motion:
    """The fastest motion from s = 0 (at t = 0) to s = ``length`` under speed limits and stops.

    Args:
        length: metres of path to cover.
        v_max: the speed limit everywhere, m/s (> 0).
        limits: ``(s0, s1, v)``: at most ``v`` m/s on [s0, s1].
        stops: ``(s, dwell)``: come to a standstill at ``s`` and stay ``dwell`` seconds.
        accel, decel: the largest acceleration and deceleration, m/s^2.
        v_start: speed at s = 0 (None: ``v_max``, or the limit there).
        v_end: speed at s = length (None: free).
        ds: grid spacing, metres; between grid nodes the acceleration is constant, and a node's limit is
            the lowest of the limits that overlap its neighbouring cells, so the limits hold everywhere.

    Returns:
        A :class:`Motion` (speed at or below every limit at all times, exactly).
    """
    n = max(1, int(np.ceil(length / ds)))
    s = np.unique(np.concatenate([np.linspace(0.0, length, n + 1), [st for st, _ in stops if 0 <= st <= length]]))
    lim = np.full(len(s), float(v_max))
    lo = np.concatenate([[s[0]], s[:-1]])
    hi = np.concatenate([s[1:], [s[-1]]])
    for a, b, v in limits:
        lim[(hi >= a) & (lo <= b)] = np.minimum(lim[(hi >= a) & (lo <= b)], v)
    dwell = np.zeros(len(s))
    for st, dw in stops:
        j = int(np.argmin(np.abs(s - st)))
        lim[j], dwell[j] = 0.0, dwell[j] + dw
    if v_start is not None:
        lim[0] = min(lim[0], v_start)
    if v_end is not None:
        lim[-1] = min(lim[-1], v_end)
    v = _forward_backward(s, lim, accel, decel)
    return _knots(s, v, dwell)


def _forward_backward(s: np.ndarray, lim: np.ndarray, accel: float, decel: float) -> np.ndarray:
    """Node speeds: as fast as the limits allow, reachable with ``accel`` and stoppable with ``decel``."""
    v = lim.copy()
    step = np.diff(s)
    for i in range(len(step)):
        v[i + 1] = min(v[i + 1], np.sqrt(v[i] ** 2 + 2 * accel * step[i]))
    for i in range(len(step) - 1, -1, -1):
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * decel * step[i]))
    return v


def _knots(s: np.ndarray, v: np.ndarray, dwell: np.ndarray) -> Motion:
    """Knot times from node speeds (constant acceleration between nodes: dt = 2 ds / (v0 + v1)), with a
    repeated knot after each dwell."""
    step = np.diff(s)
    vsum = v[:-1] + v[1:]
    if np.any(vsum <= 0):
        raise ValueError("the speed limits stop the motion for good (two nodes in a row at 0)")
    dt = 2 * step / vsum
    ts, ss, vs = [0.0], [s[0]], [v[0]]
    if dwell[0] > 0:
        ts.append(dwell[0]), ss.append(s[0]), vs.append(0.0)
    for i in range(len(step)):
        ts.append(ts[-1] + dt[i]), ss.append(s[i + 1]), vs.append(v[i + 1])
        if dwell[i + 1] > 0:
            ts.append(ts[-1] + dwell[i + 1]), ss.append(s[i + 1]), vs.append(0.0)
    return Motion(np.array(ts), np.array(ss), np.array(vs))


@dataclass(frozen=True)
class Sway:
    """Lane-keeping sway: the small weaving of a driven car about its path, as a lateral offset
    ``d(s) = sum_k a_k sin(2 pi s / lambda_k + phi_k)`` (metres, left positive) of arc length s.

    Being a function of arc length, the sway stops with the car, and its yaw rate v (kappa + d'') grows
    with speed. :meth:`pose` places the car on the offset curve with that curve's exact heading,
    ``yaw + atan2(d', 1 - kappa d)``. No sway (the default) leaves a path's poses unchanged.

    Attributes:
        amplitude: (K,) a_k, metres.
        wavelength: (K,) lambda_k, metres.
        phase: (K,) phi_k, radians.
    """

    amplitude: tuple[float, ...] = ()
    wavelength: tuple[float, ...] = ()
    phase: tuple[float, ...] = ()

    @staticmethod
    def draw(rng: np.random.Generator, yaw_rate_rms: float, speed: float = 10.0, components: int = 2,
             wavelengths: tuple[float, float] = (25.0, 60.0), max_amplitude: float = 0.15) -> "Sway":
        """A sway whose sway-only yaw rate has RMS ``yaw_rate_rms`` (rad/s) at ``speed`` m/s, split evenly
        over ``components`` sinusoids of wavelengths drawn uniformly from ``wavelengths`` (metres) with
        uniform phases; each amplitude is capped at ``max_amplitude`` metres (which keeps the car in its
        lane), so a long wavelength may give a little less than the asked RMS."""
        lam = rng.uniform(*wavelengths, size=components)
        phase = rng.uniform(0.0, 2.0 * np.pi, size=components)
        # d'' of one component has amplitude a (2 pi / lambda)^2; the RMS of the sum is sqrt(sum / 2)
        curv = np.sqrt(2.0 / components) * yaw_rate_rms / speed
        amp = np.minimum(curv / (2.0 * np.pi / lam) ** 2, max_amplitude)
        return Sway(tuple(float(a) for a in amp), tuple(float(x) for x in lam), tuple(float(x) for x in phase))

    def offset(self, s):
        """(d, d') at arc length(s) ``s``: the lateral offset (m) and its derivative along s; s's shape."""
        s = np.asarray(s, dtype=np.float64)
        d, dd = np.zeros(s.shape), np.zeros(s.shape)
        for a, lam, ph in zip(self.amplitude, self.wavelength, self.phase):
            w = 2.0 * np.pi / lam
            d = d + a * np.sin(w * s + ph)
            dd = dd + a * w * np.cos(w * s + ph)
        return d, dd

    def pose(self, path: Path, s):
        """(x, y, yaw) on ``path`` at arc length(s) ``s``, moved sideways by the sway (yaw not wrapped)."""
        x, y, yaw = path.pose(s)
        if not self.amplitude:
            return x, y, yaw
        d, dd = self.offset(s)
        k = path.curvature(s)
        return x - d * np.sin(yaw), y + d * np.cos(yaw), yaw + np.arctan2(dd, 1.0 - k * d)

