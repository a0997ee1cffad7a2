"""Procedural road vehicles: closed, watertight, manifold triangle meshes drawn from an integer seed.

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

Modules
-------
This module assembles the vehicle (:func:`build_vehicle`) and is the public entry point; every name of
``__all__`` is importable from here. The pieces, by what they model:

- :mod:`kitti_io.sim.vehicle_params`: body-type tables, :class:`VehicleParams`, the random draw and its
  consistency fixes (:func:`vehicle_params`);
- :mod:`kitti_io.sim.vehicle_layout`: stations along the car and the side and plan profiles;
- :mod:`kitti_io.sim.vehicle_loft`: the lofted lower body and greenhouse with inset windows;
- :mod:`kitti_io.sim.vehicle_parts`: bumpers, mirrors, wheels, arch cutters, pickup bed, cargo box, lamps;
- :mod:`kitti_io.sim.mesh_primitives`: numpy mesh primitives and the ``manifold3d`` bridge;
- :mod:`kitti_io.sim.vehicle_mesh`: :class:`VehicleMesh` and the part labels (:data:`PART_NAMES`).
"""
from __future__ import annotations

import numpy as np

from .mesh_primitives import LABEL_BITS, to_manifold
from .vehicle_layout import VehicleLayout
from .vehicle_loft import body_loft
from .vehicle_mesh import (
    PART_BODY,
    PART_BUMPER,
    PART_LIGHT,
    PART_MIRROR,
    PART_NAMES,
    PART_WHEEL,
    PART_WINDOW,
    VehicleMesh,
)
from .vehicle_params import BODY_TYPE_WEIGHTS, BODY_TYPES, VehicleParams, vehicle_params
from .vehicle_parts import arch_cutter, bumper, cargo_box, label_lights, mirror, pickup_bed, wheel, wheel_layout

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


def make_vehicle(seed: int, body_type: str | None = None) -> VehicleMesh:
    """The procedural vehicle of ``seed`` (and ``body_type``; drawn from the seed when None).

    Same arguments, same arrays (byte for byte). See :func:`vehicle_params` for the random draw and
    :func:`build_vehicle` for the construction.
    """
    return build_vehicle(vehicle_params(seed, body_type))


def build_vehicle(p: VehicleParams) -> VehicleMesh:
    """Build the closed mesh of a :class:`VehicleParams` (see the module docstring for the technique)."""
    import manifold3d as m3d

    lay = VehicleLayout(p)
    body_V, body_T, body_L, loft = body_loft(p, lay)

    solids = [to_manifold(m3d, body_V, body_T, body_L)]
    for front in (True, False):
        V, T = bumper(p, lay, loft, front)
        solids.append(to_manifold(m3d, V, T, PART_BUMPER))
    for side in (1.0, -1.0):
        for V, T in mirror(p, lay, loft, side):
            solids.append(to_manifold(m3d, V, T, PART_MIRROR))
    if p.body_type == "truck":
        V, T = cargo_box(p, lay)
        solids.append(to_manifold(m3d, V, T, PART_BODY))
    shape = m3d.Manifold.batch_boolean(solids, m3d.OpType.Add)

    wheels = wheel_layout(p, lay, loft)
    if p.body_type == "pickup":
        bed, tubs = pickup_bed(p, lay, wheels)
        shape = m3d.Manifold.batch_boolean([shape - bed] + tubs, m3d.OpType.Add)
    cutters = [arch_cutter(m3d, p, w) for w in wheels]
    shape = m3d.Manifold.batch_boolean([shape] + cutters, m3d.OpType.Subtract)
    if shape.status() != m3d.Error.NoError or shape.is_empty():
        raise RuntimeError(f"vehicle {p.body_type} seed {p.seed}: boolean failed ({shape.status()})")

    mesh = shape.to_mesh64()
    Vs = [np.array(mesh.vert_properties, dtype=np.float64)[:, :3]]
    Ts = [np.array(mesh.tri_verts, dtype=np.int64)]
    Ls = [(np.array(mesh.face_id, dtype=np.uint64) % LABEL_BITS).astype(np.int8)]
    # Each tyre lies strictly inside its arch cutter (radius R < R + arch_gap about a centre only
    # arch_lift < arch_gap higher, inner face 3.5 cm outside the cutter's inner face), so it cannot touch
    # what is left of the body: appending it keeps the mesh closed and free of intersections, and saves
    # a boolean.
    n = len(Vs[0])
    for w in wheels:
        Vw, Tw = wheel(p, w)
        Vs.append(Vw)
        Ts.append(Tw + n)
        Ls.append(np.full(len(Tw), PART_WHEEL, dtype=np.int8))
        n += len(Vw)
    V, T, L = np.concatenate(Vs), np.concatenate(Ts), np.concatenate(Ls)
    V, T, L = _canonical_order(V, T, L)
    label_lights(p, lay, V, T, L)
    # Origin at the bottom centre of the tight box without mirrors.
    body = np.unique(T[L != PART_MIRROR])
    lo, hi = V[body].min(axis=0), V[body].max(axis=0)
    V = V - np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    return VehicleMesh(np.ascontiguousarray(V), np.ascontiguousarray(T, dtype=np.int32), L, p.body_type, p.seed, p)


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

