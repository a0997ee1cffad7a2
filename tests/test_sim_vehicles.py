"""Procedural vehicles (kitti_io.sim.vehicles), the ShapeNet loader and uniform surface sampling.

Every property is checked against an independent computation made here: edge manifoldness from the raw
index arrays, volume by the divergence theorem, inside/outside by winding numbers and by ray parity,
proportions against published real-world ranges, sampling against areas and Poisson statistics.
"""
from __future__ import annotations

import functools
import hashlib
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from kitti_io.boxes import points_in_boxes
from kitti_io.errors import DataError
from kitti_io.sim import shapenet as SN
from kitti_io.sim import vehicles as V
from kitti_io.sim.sampling import sample_surface, sample_vehicle_canonical, triangle_areas

REPO = Path(__file__).resolve().parents[1]
SEEDS = range(6)  # per body type; 48 meshes, built once (cached)

# Real-world dimensions per class (length, width without mirrors, height; metres) from manufacturers'
# data of common models, a little wider than what the generator draws from.
REAL_RANGES = {
    "sedan": ((4.30, 5.00), (1.70, 1.90), (1.38, 1.52)),
    "hatchback": ((3.50, 4.45), (1.60, 1.82), (1.40, 1.60)),
    "wagon": ((4.35, 5.00), (1.72, 1.90), (1.42, 1.60)),
    "coupe": ((4.10, 4.85), (1.72, 1.92), (1.28, 1.42)),
    "suv": ((4.20, 5.20), (1.78, 2.02), (1.58, 1.90)),
    "van": ((4.70, 5.60), (1.88, 2.08), (1.88, 2.30)),
    "pickup": ((4.95, 5.60), (1.82, 2.08), (1.72, 1.98)),
    "truck": ((4.95, 5.60), (1.92, 2.10), (2.00, 2.30)),
}
OVERALL = ((3.5, 5.6), (1.6, 2.1), (1.3, 2.3))


@functools.lru_cache(maxsize=None)
def vehicle(seed: int, body_type: str) -> V.VehicleMesh:
    """Shared, read-only meshes (tests must not modify them)."""
    return V.make_vehicle(seed, body_type)


ALL = [(s, t) for t in V.BODY_TYPES for s in SEEDS]


def signed_volume(Vv: np.ndarray, T: np.ndarray) -> float:
    """Divergence theorem: sum over triangles of a . (b x c) / 6."""
    a, b, c = Vv[T[:, 0]], Vv[T[:, 1]], Vv[T[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def winding_numbers(P: np.ndarray, Vv: np.ndarray, T: np.ndarray, chunk: int = 32) -> np.ndarray:
    """Generalized winding number of each point (van Oosterom-Strackee solid angles / 4 pi)."""
    A, B, C = Vv[T[:, 0]], Vv[T[:, 1]], Vv[T[:, 2]]
    out = np.empty(len(P))
    for s in range(0, len(P), chunk):
        p = P[s:s + chunk, None, :]
        a, b, c = A[None] - p, B[None] - p, C[None] - p
        la, lb, lc = (np.linalg.norm(v, axis=-1) for v in (a, b, c))
        num = np.einsum("ijk,ijk->ij", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("ijk,ijk->ij", a, b) * lc + np.einsum("ijk,ijk->ij", b, c) * la
               + np.einsum("ijk,ijk->ij", c, a) * lb)
        out[s:s + chunk] = np.arctan2(num, den).sum(axis=1) / (2.0 * np.pi)
    return out


def surface_points_and_normals(m, n, seed):
    pts, tri = sample_surface(m.vertices, m.triangles, n, seed=seed, return_index=True)
    a, b, c = (m.vertices[m.triangles[tri, k]] for k in range(3))
    nrm = np.cross(b - a, c - a)
    return pts, nrm / np.linalg.norm(nrm, axis=1, keepdims=True), tri


# ----------------------------------------------------------------------------------------------------
# Watertight, oriented, outward
# ----------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("seed,body_type", ALL)
def test_closed_two_manifold_outward(seed, body_type):
    m = vehicle(seed, body_type)
    Vv, T = m.vertices, m.triangles.astype(np.int64)
    assert Vv.dtype == np.float64 and Vv.shape[1] == 3 and m.triangles.dtype == np.int32
    assert m.parts.shape == (len(T),) and m.parts.dtype == np.int8
    assert np.isfinite(Vv).all()
    assert np.all((T[:, 0] != T[:, 1]) & (T[:, 1] != T[:, 2]) & (T[:, 2] != T[:, 0]))
    assert np.array_equal(np.unique(T), np.arange(len(Vv)))  # every vertex used
    n = len(Vv)
    e = np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]])
    key = e[:, 0] * n + e[:, 1]
    uniq, count = np.unique(key, return_counts=True)
    # No directed edge twice: at most two triangles per edge, consistently oriented ...
    assert count.max() == 1
    # ... and every directed edge has its reverse: exactly two triangles per edge, opposite directions.
    assert np.isin(e[:, 1] * n + e[:, 0], uniq).all()
    # Euler characteristic: V - E + F = 2 per sphere-like component (body with tunnels allowed: <= 2*comp).
    E = len(uniq) // 2
    assert E * 2 == 3 * len(T)
    vol = signed_volume(Vv, T)
    assert vol > 0
    # A plausible fill of the tight box (sanity; a sedan fills about 55 %).
    assert 0.40 < vol / (m.length * m.width * m.height) < 0.80


@pytest.mark.parametrize("seed,body_type", [(2, "pickup"), (4, "sedan")])
def test_winding_numbers_inside_one_outside_zero(seed, body_type):
    """Points 3 mm inside the surface have winding number 1, 3 mm outside 0: outward orientation and
    no overlapping solids. The tyres (appended without a boolean) lie outside the rest of the mesh."""
    m = vehicle(seed, body_type)
    pts, nrm, _ = surface_points_and_normals(m, 40, seed=1)
    w_in = winding_numbers(pts - 0.003 * nrm, m.vertices, m.triangles)
    w_out = winding_numbers(pts + 0.003 * nrm, m.vertices, m.triangles)
    np.testing.assert_allclose(w_in, 1.0, atol=1e-6)
    np.testing.assert_allclose(w_out, 0.0, atol=1e-6)
    wheel = m.parts == V.PART_WHEEL
    wv = m.vertices[np.unique(m.triangles[wheel])][::40]
    np.testing.assert_allclose(winding_numbers(wv, m.vertices, m.triangles[~wheel]), 0.0, atol=1e-6)


@pytest.mark.parametrize("body_type", V.BODY_TYPES)
def test_ray_parity_inside_odd_outside_even(body_type):
    """Open3D ray casting (an independent kernel): rays from just inside cross the surface an odd number
    of times, rays from just outside an even number."""
    import open3d as o3d

    m = vehicle(0, body_type)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(m.vertices.astype(np.float32)), o3d.core.Tensor(m.triangles.astype(np.uint32)))
    pts, nrm, _ = surface_points_and_normals(m, 2000, seed=2)
    d = np.random.default_rng(3).normal(size=(2000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for sign, parity in ((-1.0, 1), (1.0, 0)):
        rays = np.hstack([pts + sign * 0.004 * nrm, d]).astype(np.float32)
        c = scene.count_intersections(o3d.core.Tensor(rays)).numpy()
        assert np.mean(c % 2 == parity) > 0.995


def test_open3d_agrees_manifold():
    """Open3D's own checks (its is_watertight also runs a self-intersection test that counts touching
    triangles along boolean seams as intersecting; crossings are excluded by the winding-number test)."""
    m = vehicle(1, "suv")
    o = m.to_open3d()
    assert len(o.triangles) == len(m.triangles) and len(o.vertices) == len(m.vertices)
    assert o.is_edge_manifold(allow_boundary_edges=False) and o.is_vertex_manifold() and o.is_orientable()
    assert o.has_vertex_normals() and o.has_vertex_colors()


# ----------------------------------------------------------------------------------------------------
# Proportions, parts
# ----------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("seed,body_type", ALL)
def test_proportions_in_real_world_ranges(seed, body_type):
    m = vehicle(seed, body_type)
    dims = (m.length, m.width, m.height)
    for value, (lo, hi), (olo, ohi) in zip(dims, REAL_RANGES[body_type], OVERALL):
        assert lo <= value <= hi and olo <= value <= ohi, (body_type, seed, dims)
    # Properties are the extents of the vertices (mirrors left out of the width only).
    body = np.unique(m.triangles[m.parts != V.PART_MIRROR])
    ext = np.ptp(m.vertices[body], axis=0)
    np.testing.assert_allclose(dims, ext, atol=1e-12)
    assert np.ptp(m.vertices[:, 2]) == pytest.approx(m.height, abs=1e-12)
    # The parameters it was built from match what came out.
    p = m.params
    assert p.body_type == body_type and p.seed == seed
    assert m.length == pytest.approx(p.length, abs=1e-3)
    assert m.width == pytest.approx(p.width, abs=2e-3)
    assert m.height == pytest.approx(p.height, abs=0.02)


def test_parameters_spread_over_many_seeds():
    """300 seeds: continuous, distinct parameters; the drawn mix contains every body type; ranges hold."""
    ps = [V.vehicle_params(s) for s in range(300)]
    assert {p.body_type for p in ps} == set(V.BODY_TYPES)
    assert len({(p.length, p.width, p.height) for p in ps}) == 300
    for p in ps:
        for value, (lo, hi) in zip((p.length, p.width, p.height), REAL_RANGES[p.body_type]):
            assert lo <= value <= hi
    # make_vehicle(seed) is make_vehicle(seed, the type drawn for seed).
    assert V.make_vehicle(7).body_type == V.vehicle_params(7).body_type


def test_body_types_differ_in_shape():
    """Vans and trucks are tall, coupes low, pickups have an open bed (less volume per box)."""
    def mean(f, t):
        return np.mean([f(vehicle(s, t)) for s in SEEDS])

    fill = lambda m: signed_volume(m.vertices, m.triangles) / (m.length * m.width * m.height)  # noqa: E731
    assert (mean(lambda m: m.height, "van") > mean(lambda m: m.height, "suv") + 0.2
            > mean(lambda m: m.height, "sedan") + 0.4)
    assert mean(lambda m: m.height, "coupe") < mean(lambda m: m.height, "sedan")
    assert mean(fill, "pickup") < mean(fill, "sedan") - 0.03
    assert mean(lambda m: m.length, "hatchback") < mean(lambda m: m.length, "sedan") - 0.3


@pytest.mark.parametrize("seed,body_type", ALL)
def test_wheels_on_the_ground_in_arches_body_clears(seed, body_type):
    import open3d as o3d

    m = vehicle(seed, body_type)
    p = m.params
    wheel = m.parts == V.PART_WHEEL
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(m.vertices.astype(np.float32)),
                        o3d.core.Tensor(m.triangles[~wheel].astype(np.uint32)))
    wv = m.vertices[np.unique(m.triangles[wheel])]
    xm = 0.5 * (wv[:, 0].min() + wv[:, 0].max())
    groups = [wv[((wv[:, 0] > xm) == front) & ((wv[:, 1] > 0) == left)] for front in (True, False)
              for left in (True, False)]
    for g in groups:
        assert len(g) > 100
        assert abs(g[:, 2].min()) < 0.003  # touches the ground plane z = 0
        assert np.ptp(g[:, 2]) == pytest.approx(2 * p.wheel_radius, abs=0.005)
        assert np.ptp(g[:, 0]) == pytest.approx(2 * p.wheel_radius, abs=0.005)
        assert np.ptp(g[:, 1]) == pytest.approx(p.tire_width, abs=0.005)
        # Sits in an arch: straight above the tyre's top the body (wheel well) is a few cm away, and
        # looking in from the side at axle height the body does not cover the tyre.
        top = np.array([[g[:, 0].mean(), g[:, 1].mean(), g[:, 2].max() + 1e-3, 0.0, 0.0, 1.0]], np.float32)
        gap = float(scene.cast_rays(o3d.core.Tensor(top))["t_hit"].numpy()[0])
        assert 0.01 < gap < 0.12
        side = np.sign(g[:, 1].mean())
        ray = np.array([[g[:, 0].mean(), side * 3.0, p.wheel_radius, 0.0, -side, 0.0]], np.float32)
        hit = float(scene.cast_rays(o3d.core.Tensor(ray))["t_hit"].numpy()[0])
        assert 3.0 - hit < np.abs(g[:, 1]).min() + 0.01  # the first body surface is inboard of the tyre
    # Wheelbase as drawn.
    assert wv[:, 0].max() - wv[:, 0].min() == pytest.approx(p.wheelbase + 2 * p.wheel_radius, abs=0.01)
    # Nothing but the tyres comes near the ground.
    other = m.vertices[np.unique(m.triangles[~wheel])]
    assert other[:, 2].min() >= min(0.1, p.clearance - 0.005)


@pytest.mark.parametrize("seed,body_type", ALL)
def test_parts_windows_mirrors_bumpers_lights(seed, body_type):
    m = vehicle(seed, body_type)
    p = m.params
    area = triangle_areas(m.vertices, m.triangles)
    frac = {lab: area[m.parts == lab].sum() / area.sum() for lab in range(len(V.PART_NAMES))}
    assert set(np.unique(m.parts)) <= set(range(len(V.PART_NAMES)))
    assert 0.015 < frac[V.PART_WINDOW] < 0.20
    assert all(frac[lab] > 0 for lab in (V.PART_WHEEL, V.PART_BUMPER, V.PART_MIRROR, V.PART_LIGHT))
    cen = m.vertices[m.triangles].mean(axis=1)
    win = cen[m.parts == V.PART_WINDOW]
    assert win[:, 2].min() > p.belt_height - 0.08  # glass is in the greenhouse, above the beltline
    mir = cen[m.parts == V.PART_MIRROR]
    assert (mir[:, 1] > 0).any() and (mir[:, 1] < 0).any()
    assert 0.15 < m.box(include_mirrors=True).w - m.box().w < 0.45
    bump = cen[m.parts == V.PART_BUMPER]
    assert bump[:, 0].max() > m.length / 2 - 0.01 and bump[:, 0].min() < -m.length / 2 + 0.01
    light = cen[m.parts == V.PART_LIGHT]
    assert (light[:, 0] > 0.3 * m.length).any() and (light[:, 0] < -0.3 * m.length).any()


def test_box_and_placement():
    m = vehicle(3, "sedan")
    b0 = m.box()
    assert (b0.x, b0.y, b0.z, b0.yaw) == (0.0, 0.0, 0.0, 0.0)
    assert (b0.l, b0.w, b0.h) == (m.length, m.width, m.height)
    x, y, z, yaw = 12.5, -3.25, -1.73, 2.2
    b = m.box(x, y, z, yaw)
    placed = m.placed_vertices(x, y, z, yaw)
    body = np.unique(m.triangles[m.parts != V.PART_MIRROR])
    eps = 1e-4  # points_in_boxes works in float32
    grown = type(b)(b.x, b.y, b.z - eps, b.l + 2 * eps, b.w + 2 * eps, b.h + 2 * eps, b.yaw)
    assert points_in_boxes(placed[body], [grown]).all()
    # Tight: in the box frame the body reaches all six faces.
    local = (placed[body] - b.bottom) @ b.rotation
    np.testing.assert_allclose(local.min(axis=0), [-b.l / 2, -b.w / 2, 0.0], atol=1e-9)
    np.testing.assert_allclose(local.max(axis=0), [b.l / 2, b.w / 2, b.h], atol=1e-9)
    # Mirrors stick out of the default box only sideways.
    mir = placed[np.unique(m.triangles[m.parts == V.PART_MIRROR])]
    assert not points_in_boxes(mir, [grown]).all()
    assert points_in_boxes(placed, [m.box(x, y, z, yaw, include_mirrors=True)]).mean() > 0.999


# ----------------------------------------------------------------------------------------------------
# Determinism
# ----------------------------------------------------------------------------------------------------

def _digest(m) -> str:
    h = hashlib.sha256()
    for a in (m.vertices, m.triangles, m.parts):
        h.update(a.tobytes())
    return h.hexdigest()


def test_same_seed_same_bytes_different_seed_different_shape():
    a, b = V.make_vehicle(42, "wagon"), V.make_vehicle(42, "wagon")
    for x, y in ((a.vertices, b.vertices), (a.triangles, b.triangles), (a.parts, b.parts)):
        assert x.dtype == y.dtype and x.tobytes() == y.tobytes()
    c = V.make_vehicle(43, "wagon")
    assert c.params != a.params
    assert len(c.vertices) != len(a.vertices) or not np.array_equal(c.vertices, a.vertices)
    assert abs(c.length - a.length) + abs(c.height - a.height) > 1e-4
    # No body type given: the type is drawn from the seed, and the mesh is that type's mesh.
    d = V.make_vehicle(42)
    assert _digest(d) == _digest(V.make_vehicle(42, d.body_type))


def test_same_bytes_in_a_fresh_process():
    code = ("import hashlib; from kitti_io.sim.vehicles import make_vehicle; m = make_vehicle(1234567);"
            "h = hashlib.sha256(); [h.update(a.tobytes()) for a in (m.vertices, m.triangles, m.parts)];"
            "print(h.hexdigest())")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == _digest(V.make_vehicle(1234567))


def test_bad_arguments():
    with pytest.raises(ValueError, match="unknown body type"):
        V.make_vehicle(0, "tank")
    with pytest.raises(ValueError):
        V.vehicle_params(-1)
    with pytest.raises(TypeError):
        V.vehicle_params(1.5)


# ----------------------------------------------------------------------------------------------------
# ShapeNet loader
# ----------------------------------------------------------------------------------------------------

# A tetrahedral "car" in the vehicle frame (x forward, y left, z up): nose F, rear-left L, rear-right R,
# roof T. Outward winding (checked below by the signed volume).
CAR_V = {"F": (2.0, 0.0, 0.1), "L": (-1.0, 0.5, 0.1), "R": (-1.0, -0.8, 0.1), "T": (-0.5, 0.0, 1.6)}
CAR_F = [("F", "R", "L"), ("F", "L", "T"), ("L", "R", "T"), ("R", "F", "T")]


def write_obj(path: Path, to_file_axes) -> None:
    names = list(CAR_V)
    lines = ["# test car", "mtllib model_normalized.mtl"]
    lines += ["v %.6f %.6f %.6f" % tuple(to_file_axes(np.array(CAR_V[k]))) for k in names]
    lines += ["vt 0 0", "usemtl body"]
    lines += ["f " + " ".join(f"{names.index(k) + 1}/1" for k in f) for f in CAR_F]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


def v2_axes(p):  # vehicle -> ShapeNetCore v2 file axes: up +y, front -z, left -x
    x, y, z = p
    return np.array([-y, z, -x])


def v1_axes(p):  # vehicle -> ShapeNetCore v1 file axes: up +y, front +x, left -z
    x, y, z = p
    return np.array([x, z, -y])


def expected_vertices(scale=1.0):
    P = np.array(list(CAR_V.values()))
    lo, hi = P.min(axis=0), P.max(axis=0)
    P = P - [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]]  # bottom centre of the tight box at 0
    return P * scale


def sorted_rows(a):
    a = np.asarray(a)
    return a[np.lexsort(a.T[::-1])]


def test_shapenet_v2_axes_converted(tmp_path):
    ids = ["1a2b3c", "ffee00"]
    for i in ids:
        write_obj(tmp_path / SN.SHAPENET_CAR_SYNSET / i / "models" / "model_normalized.obj", v2_axes)
    (tmp_path / SN.SHAPENET_CAR_SYNSET / "no_obj_here" / "models").mkdir(parents=True)
    (tmp_path / SN.SHAPENET_CAR_SYNSET / "stray.txt").write_text("x")
    assert SN.list_shapenet_models(tmp_path) == ids
    m = SN.load_shapenet_car(tmp_path, "ffee00")
    assert m.body_type == "shapenet" and m.seed == -1 and m.source.endswith("model_normalized.obj")
    np.testing.assert_allclose(sorted_rows(m.vertices), sorted_rows(expected_vertices()), atol=1e-6)
    # Front at +x (the nose F), left at +y (L is wider than R on its side), up +z (roof T).
    nose = m.vertices[np.argmax(m.vertices[:, 0])]
    roof = m.vertices[np.argmax(m.vertices[:, 2])]
    np.testing.assert_allclose(nose, expected_vertices()[0], atol=1e-6)
    np.testing.assert_allclose(roof, expected_vertices()[3], atol=1e-6)
    assert m.vertices[:, 1].max() == pytest.approx(0.65, abs=1e-6)
    # A proper rotation: the outward winding survives (positive volume), nothing is mirrored.
    assert signed_volume(m.vertices, m.triangles.astype(np.int64)) > 0
    assert np.all(m.parts == V.PART_BODY) and m.triangles.dtype == np.int32
    assert (m.length, m.width, m.height) == pytest.approx((3.0, 1.3, 1.5), abs=1e-6)
    # Scaled to a real length.
    s = SN.load_shapenet_car(tmp_path, "1a2b3c", length=4.5)
    np.testing.assert_allclose(sorted_rows(s.vertices), sorted_rows(expected_vertices(1.5)), atol=1e-6)
    assert s.box().l == pytest.approx(4.5)
    q = sample_vehicle_canonical(s, 2000, seed=0)
    assert q[:, 0].min() >= -0.5 - 1e-9 and q[:, 0].max() <= 0.5 + 1e-9


def test_shapenet_v1_axes_converted(tmp_path):
    path = tmp_path / "model.obj"
    write_obj(path, v1_axes)
    m = SN.load_shapenet_obj(path, version=1)
    np.testing.assert_allclose(sorted_rows(m.vertices), sorted_rows(expected_vertices()), atol=1e-6)
    np.testing.assert_allclose(SN.shapenet_to_vehicle_frame(v1_axes(np.array([1.0, 2.0, 3.0])), version=1), [[1, 2, 3]])
    np.testing.assert_allclose(SN.shapenet_to_vehicle_frame(v2_axes(np.array([1.0, 2.0, 3.0]))), [[1, 2, 3]])
    for R in (SN.SHAPENET_V1_TO_VEHICLE, SN.SHAPENET_V2_TO_VEHICLE):
        np.testing.assert_allclose(R @ R.T, np.eye(3))
        assert np.linalg.det(R) == pytest.approx(1.0)


def test_shapenet_errors(tmp_path):
    with pytest.raises(DataError, match="not a folder") as e:
        SN.list_shapenet_models(tmp_path / "nowhere")
    assert e.value.path == str(tmp_path / "nowhere")
    with pytest.raises(DataError, match="synset"):
        SN.list_shapenet_models(tmp_path)
    missing = SN.shapenet_model_path(tmp_path, "abc")
    with pytest.raises(DataError, match="not found") as e:
        SN.load_shapenet_car(tmp_path, "abc")
    assert e.value.path == str(missing)
    bad = tmp_path / "bad.obj"
    bad.write_text("this is not an obj file\nat all\n")
    with pytest.raises(DataError, match="no triangles") as e:
        SN.load_shapenet_obj(bad)
    assert e.value.path == str(bad)
    with pytest.raises(DataError, match="not a file"):
        SN.load_shapenet_obj(tmp_path)


# ----------------------------------------------------------------------------------------------------
# Sampling
# ----------------------------------------------------------------------------------------------------

def box_mesh(sx, sy, sz):
    c = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=float) * [sx, sy, sz]
    T = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return c, T


def uv_sphere(n_lat=24, n_lon=48):
    """Unit UV sphere: its triangles range from slivers at the poles to large ones at the equator."""
    lat = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    ring = np.stack([np.sin(lat)[:, None] * np.cos(lon), np.sin(lat)[:, None] * np.sin(lon),
                     np.cos(lat)[:, None] + 0 * lon], -1).reshape(-1, 3)
    Vv = np.vstack([ring, [[0, 0, 1], [0, 0, -1]]])
    top, bot = len(ring), len(ring) + 1
    T = []
    for i in range(n_lat - 2):
        for j in range(n_lon):
            a, b = i * n_lon + j, i * n_lon + (j + 1) % n_lon
            T += [[a, a + n_lon, b], [b, a + n_lon, b + n_lon]]
    for j in range(n_lon):
        T += [[top, j, (j + 1) % n_lon]]
        k = (n_lat - 2) * n_lon
        T += [[bot, k + (j + 1) % n_lon, k + j]]
    return Vv, np.array(T)


def test_samples_per_face_proportional_to_area():
    Vv, T = box_mesh(1.0, 2.0, 3.0)  # faces of area 2, 3 and 6, two triangles each
    n = 120_000
    pts, tri = sample_surface(Vv, T, n, seed=5, return_index=True)
    area = triangle_areas(Vv, T)
    expected = area / area.sum()
    observed = np.bincount(tri, minlength=len(T)) / n
    sigma = np.sqrt(expected * (1 - expected) / n)
    assert np.all(np.abs(observed - expected) < 4.5 * sigma)
    # Every point lies on the box surface: one coordinate at a face.
    on_face = np.isclose(pts, 0.0, atol=1e-12) | np.isclose(pts, [1.0, 2.0, 3.0], atol=1e-12)
    assert on_face.any(axis=1).all()


def test_uniform_within_a_triangle():
    """The four midpoint sub-triangles (equal areas) get equal shares; without the sqrt trick the corner
    at the first vertex would get about twice its share."""
    Vv = np.array([[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [1.0, 3.0, 0.0]])
    n = 80_000
    p = sample_surface(Vv, np.array([[0, 1, 2]]), n, seed=9)
    # Barycentric coordinates of each point.
    M = np.array([Vv[1, :2] - Vv[0, :2], Vv[2, :2] - Vv[0, :2]]).T
    uv = np.linalg.solve(M, (p[:, :2] - Vv[0, :2]).T).T
    l1, l2 = uv[:, 0], uv[:, 1]
    l0 = 1 - l1 - l2
    assert (np.minimum(np.minimum(l0, l1), l2) >= -1e-12).all()
    corner = [np.mean(l0 > 0.5), np.mean(l1 > 0.5), np.mean(l2 > 0.5)]
    centre = np.mean((l0 <= 0.5) & (l1 <= 0.5) & (l2 <= 0.5))
    sigma = np.sqrt(0.25 * 0.75 / n)
    assert np.all(np.abs(np.array(corner + [centre]) - 0.25) < 4.5 * sigma)
    # Each barycentric coordinate of a uniform point has mean 1/3.
    assert np.all(np.abs(np.array([l0.mean(), l1.mean(), l2.mean()]) - 1 / 3) < 0.005)


def test_sphere_nearest_neighbour_spacing_is_poisson():
    """Uniform points on a surface are a Poisson process: nearest-neighbour distance d is Rayleigh with
    mean 1 / (2 sqrt(density)) and coefficient of variation sqrt(4 / pi - 1) = 0.523. Area weighting
    matters on a UV sphere (pole triangles are slivers), so a sampler that picked triangles uniformly
    would crowd the poles: smaller mean spacing, larger spread."""
    Vv, T = uv_sphere()
    n = 20_000
    pts = sample_surface(Vv, T, n, seed=11)
    d, _ = cKDTree(pts).query(pts, k=2)
    nn = d[:, 1]
    density = n / triangle_areas(Vv, T).sum()
    assert nn.mean() == pytest.approx(0.5 / math.sqrt(density), rel=0.03)
    cv = nn.std() / nn.mean()
    assert cv < 0.56  # stated bound (theory 0.523)
    # Archimedes: z of uniform points on a sphere is uniform on [-1, 1]; the polar caps |z| > 0.9 hold 10 %.
    assert np.mean(np.abs(pts[:, 2]) > 0.9) == pytest.approx(0.10, abs=0.01)
    # A deliberately wrong sampler (triangles picked uniformly) fails the same checks.
    rng = np.random.default_rng(0)
    tri = rng.integers(0, len(T), n)
    r1, r2 = np.sqrt(rng.random(n))[:, None], rng.random(n)[:, None]
    bad = (1 - r1) * Vv[T[tri, 0]] + r1 * (1 - r2) * Vv[T[tri, 1]] + r1 * r2 * Vv[T[tri, 2]]
    d, _ = cKDTree(bad).query(bad, k=2)
    assert d[:, 1].std() / d[:, 1].mean() > 0.56 or d[:, 1].mean() < 0.97 * 0.5 / math.sqrt(density)


def test_sample_surface_deterministic_and_checked():
    Vv, T = box_mesh(1, 1, 1)
    a = sample_surface(Vv, T, 500, seed=3)
    assert a.shape == (500, 3) and a.dtype == np.float64
    assert np.array_equal(a, sample_surface(Vv, T, 500, seed=3))
    assert not np.array_equal(a, sample_surface(Vv, T, 500, seed=4))
    # Zero-area triangles are never chosen.
    Vd = np.vstack([Vv, [[5, 5, 5]]])
    Td = np.vstack([T, [[8, 8, 0]]])
    _, tri = sample_surface(Vd, Td, 2000, seed=0, return_index=True)
    assert tri.max() < len(T)
    with pytest.raises(ValueError):
        sample_surface(Vv, T[:, :2], 10)
    with pytest.raises(ValueError):
        sample_surface(Vv, T + 10, 10)
    with pytest.raises(ValueError):
        sample_surface(np.zeros((3, 3)), np.array([[0, 1, 2]]), 10)


def test_sample_vehicle_canonical_frame():
    m = vehicle(2, "suv")
    q = sample_vehicle_canonical(m, 16384, seed=7)
    assert q.shape == (16384, 3)
    # Independent mapping for a box at the origin with yaw 0: centre (0, 0, h/2), x/l, up -> y, left -> z.
    p = sample_surface(m.vertices, m.triangles, 16384, seed=7)
    ref = np.column_stack([p[:, 0], p[:, 2] - m.height / 2, p[:, 1]]) / m.length
    np.testing.assert_allclose(q, ref, atol=1e-12)
    assert q[:, 0].min() >= -0.5 - 1e-12 and q[:, 0].max() <= 0.5 + 1e-12
    assert q[:, 0].min() < -0.48 and q[:, 0].max() > 0.48  # spans the whole length
    h = m.height / m.length / 2
    assert q[:, 1].min() >= -h - 1e-12 and q[:, 1].max() <= h + 1e-12
    assert np.abs(q[:, 2]).max() <= m.box(include_mirrors=True).w / m.length / 2 + 1e-12
    assert np.array_equal(q, sample_vehicle_canonical(m, 16384, seed=7))


def test_training_data_reads_shapenet_cars_through_the_same_path(tmp_path):
    """DataConfig(shapenet_root=...) takes its shapes from the ShapeNet folder, by seed modulo the model count."""
    from vpcnet.data import DataConfig, _shape_mesh

    ids = ["1a2b3c", "ffee00"]
    for i in ids:
        write_obj(tmp_path / SN.SHAPENET_CAR_SYNSET / i / "models" / "model_normalized.obj", v2_axes)
    cfg = DataConfig(shapenet_root=str(tmp_path))
    for seed in (0, 3):
        m = _shape_mesh(cfg, seed)
        assert m.source.endswith(f"{ids[seed % 2]}/models/model_normalized.obj")
        np.testing.assert_allclose(sorted_rows(m.vertices), sorted_rows(expected_vertices()), atol=1e-6)
    empty = tmp_path / "empty"
    (empty / SN.SHAPENET_CAR_SYNSET).mkdir(parents=True)
    with pytest.raises(DataError):
        _shape_mesh(DataConfig(shapenet_root=str(empty)), 0)
