"""Closed triangle-mesh primitives in numpy (tube grids with polar caps, rounded-rectangle outlines,
superellipsoids, surfaces of revolution, boxes) and the bridge to ``manifold3d`` (face ids that carry
per-triangle part labels through its booleans). Used by the procedural vehicles.

Building block of :mod:`kitti_io.sim.vehicles`; its names are internal to the simulator (import the
public ones from there).
"""
from __future__ import annotations

import numpy as np

LABEL_BITS = 8  # face ids handed to manifold3d are triangle_index * 8 + label


def grid_mesh(rings: np.ndarray, pole0: np.ndarray, pole1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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


def signed_volume(V: np.ndarray, T: np.ndarray) -> float:
    a, b, c = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def outward(V: np.ndarray, T: np.ndarray) -> np.ndarray:
    """T with its winding flipped when the closed mesh (V, T) has negative signed volume."""
    return T[:, ::-1].copy() if signed_volume(V, T) < 0 else T


def rounded_rect(a0, a1, b0, b1, r, n_corner: int = 4) -> tuple[np.ndarray, np.ndarray]:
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


def superellipsoid(center, radii, e: float = 0.55, n_lat: int = 9, n_lon: int = 16):
    """Closed superellipsoid (poles along z), outward-oriented. Returns (V, 3) float64, (F, 3) int64."""
    lat = np.linspace(-0.5 * np.pi, 0.5 * np.pi, n_lat + 2)[1:-1]
    lon = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    cl, sl = np.cos(lat)[:, None], np.sin(lat)[:, None]
    co, so = np.cos(lon)[None, :], np.sin(lon)[None, :]

    def sp(v):
        return np.sign(v) * np.abs(v) ** e

    rings = np.stack([radii[0] * sp(cl) * sp(co), radii[1] * sp(cl) * sp(so), radii[2] * sp(sl) + 0 * co], -1)
    rings = rings + np.asarray(center)
    V, T = grid_mesh(rings, np.asarray(center) - [0, 0, radii[2]], np.asarray(center) + [0, 0, radii[2]])
    return V, outward(V, T)


def revolve_y(profile_r: np.ndarray, profile_a: np.ndarray, n_seg: int, center, side: float):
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
    V, T = grid_mesh(rings, np.array([cx, cy + side * profile_a[0], cz]), np.array([cx, cy + side * profile_a[-1], cz]))
    return V, outward(V, T)



def to_manifold(m3d, V: np.ndarray, T: np.ndarray, labels) -> "object":
    """A manifold3d.Manifold from numpy arrays, carrying per-triangle labels in its face ids."""
    lab = np.broadcast_to(np.asarray(labels, dtype=np.uint64), (len(T),))
    fid = np.arange(len(T), dtype=np.uint64) * LABEL_BITS + lab
    mesh = m3d.Mesh64(np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(T, dtype=np.uint64),
                      face_id=np.ascontiguousarray(fid))
    out = m3d.Manifold(mesh)
    if out.status() != m3d.Error.NoError:
        raise RuntimeError(f"invalid input mesh for manifold3d: {out.status()}")
    return out


def manifold_arrays(man):
    mesh = man.to_mesh64()
    return np.array(mesh.vert_properties, dtype=np.float64)[:, :3], np.array(mesh.tri_verts, dtype=np.int64)


def aabb_mesh(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=float)
    V = lo + c * (hi - lo)
    T = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return V, outward(V, T)
