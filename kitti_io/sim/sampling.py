"""Uniform, area-weighted point sampling of triangle-mesh surfaces.

:func:`sample_surface` draws points uniformly over a mesh's surface: a triangle is chosen with
probability proportional to its area, then a point uniformly inside it with the square-root trick
(barycentric ``(1 - sqrt(r1), sqrt(r1) (1 - r2), sqrt(r1) r2)`` for r1, r2 uniform on [0, 1)), which
has constant density over the triangle. :func:`sample_vehicle_canonical` does this for a
:class:`~kitti_io.sim.vehicle_mesh.VehicleMesh` and maps the points into the canonical vehicle frame of
docs/design.md (box centre at the origin, x along the length, y up, z across, car length 1), the frame in
which completion ground truth and all shape metrics live.

Both are deterministic per seed (``numpy.random.default_rng(seed)``).
"""
from __future__ import annotations

import numpy as np

from ..canonical import to_canonical

__all__ = ["triangle_areas", "sample_surface", "sample_vehicle_canonical"]


def triangle_areas(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(F,) float64 areas of the triangles, in the squared unit of ``vertices``."""
    V = np.asarray(vertices, dtype=np.float64)
    T = np.asarray(triangles)
    a = V[T[:, 0]]
    return 0.5 * np.linalg.norm(np.cross(V[T[:, 1]] - a, V[T[:, 2]] - a), axis=1)


def sample_surface(vertices: np.ndarray, triangles: np.ndarray, n: int = 16384, seed: int = 0,
                   return_index: bool = False):
    """Points drawn uniformly (by area) from the surface of a triangle mesh.

    Args:
        vertices: (V, 3) float, any frame; the points come out in the same frame.
        triangles: (F, 3) int vertex indices. Degenerate (zero-area) triangles are never chosen.
        n: number of points (>= 0).
        seed: seed of ``numpy.random.default_rng``; same inputs and seed, same points.
        return_index: also return which triangle each point lies on.

    Returns:
        (n, 3) float64 points, and with ``return_index`` also (n,) int64 triangle indices.

    Raises:
        ValueError: bad shapes, indices out of range, or a mesh with zero total area.
    """
    V = np.asarray(vertices, dtype=np.float64)
    T = np.asarray(triangles)
    if V.ndim != 2 or V.shape[1] != 3:
        raise ValueError(f"vertices must be (V, 3), got shape {V.shape}")
    if T.ndim != 2 or T.shape[1] != 3:
        raise ValueError(f"triangles must be (F, 3), got shape {T.shape}")
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    if len(T) and (T.min() < 0 or T.max() >= len(V)):
        raise ValueError("triangle indices out of range")
    area = triangle_areas(V, T) if len(T) else np.zeros(0)
    total = float(area.sum())
    if not total > 0:
        raise ValueError("mesh has zero surface area")
    rng = np.random.default_rng(seed)
    cdf = np.cumsum(area)
    cdf /= cdf[-1]
    # side="right" never picks a zero-area triangle (its cdf step is empty).
    tri = np.minimum(np.searchsorted(cdf, rng.random(n), side="right"), len(T) - 1)
    r1 = np.sqrt(rng.random(n))[:, None]
    r2 = rng.random(n)[:, None]
    a, b, c = V[T[tri, 0]], V[T[tri, 1]], V[T[tri, 2]]
    pts = (1.0 - r1) * a + r1 * (1.0 - r2) * b + r1 * r2 * c
    return (pts, tri.astype(np.int64)) if return_index else pts


def sample_vehicle_canonical(mesh, n: int = 16384, seed: int = 0) -> np.ndarray:
    """Uniform surface points of a vehicle mesh in its canonical frame (docs/design.md).

    Args:
        mesh: a :class:`~kitti_io.sim.vehicle_mesh.VehicleMesh` (vertices in its body frame).
        n: number of points.
        seed: sampling seed.

    Returns:
        (n, 3) float64 in the canonical frame of ``mesh.box()``: centre of the box at the origin, x
        along the length (spanning [-0.5, 0.5]), y up, z across, divided by the box length.
    """
    pts = sample_surface(mesh.vertices, mesh.triangles, n=n, seed=seed)
    return to_canonical(pts, mesh.box())
