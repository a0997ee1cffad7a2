"""harness.metrics.mmd: the pruned exact MMD equals brute force (vpcnet.metrics.chamfer on every pair), its bounds
never exceed the true nearest distances; harness.inputs.references: the procedural and folder reference sets."""
import numpy as np
import pytest
from scipy.spatial import cKDTree

from harness.metrics.mmd import (
    Grid,
    ReferenceIndex,
    candidate_table,
    chamfer_pair,
    mmd,
    mmd_brute_force,
    one_sided_lower_bounds,
)
from kitti_io.errors import DataError
from vpcnet.metrics import chamfer

HALF = np.array([0.5, 0.18, 0.21])  # half extents of a car box in the canonical frame (length 1)


def _box_surface(rng, n, half=HALF):
    """n points on the surface of a box (a crude car), canonical frame."""
    p = rng.uniform(-1, 1, (n, 3))
    ax = rng.integers(0, 3, n)
    p[np.arange(n), ax] = np.sign(p[np.arange(n), ax] + 1e-12)
    return p * half


def _shape_like(rng, n_shapes, n_points):
    """Box-surface 'cars' of varied proportions with noise: a set where many references are close."""
    return [_box_surface(rng, n_points, HALF * rng.uniform(0.85, 1.15, 3)) + rng.normal(0, 0.003, (n_points, 3))
            for _ in range(n_shapes)]


def _assert_same(res, bf):
    np.testing.assert_allclose(res.values, bf.values, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(res.nearest, bf.nearest)


@pytest.mark.parametrize("form", ["l2", "l1"])
def test_equals_brute_force_random_and_shape_like(form):
    rng = np.random.default_rng(1)
    refs = _shape_like(rng, 40, 300)
    comps = ([r[rng.choice(300, 150, replace=False)] * rng.uniform(0.97, 1.03, 3) + rng.normal(0, 0.006, (150, 3))
              for r in refs[:6]] + _shape_like(rng, 4, 200) + [rng.uniform(-0.5, 0.5, (120, 3))])
    index = ReferenceIndex(np.stack(refs), spacing=0.03)
    res = mmd(comps, index, form=form)
    bf, mat = mmd_brute_force(comps, np.stack(refs), form=form, return_matrix=True)
    _assert_same(res, bf)
    assert res.pairs_total == len(comps) * len(refs) and 1 <= res.pairs_evaluated < res.pairs_total
    assert res.mmd == pytest.approx(bf.values.mean(), abs=1e-15)
    # the brute-force matrix is chamfer on every pair, in the requested form
    assert mat[2, 7] == getattr(chamfer(comps[2], refs[7]), form)
    assert chamfer_pair(comps[2], refs[7], form) == mat[2, 7]


def test_equals_brute_force_procedural_cars():
    from harness.inputs.references import procedural_reference

    cars = [procedural_reference(20_000_000 + i, points=384) for i in range(5)]
    rng = np.random.default_rng(2)
    refs = cars + [c * rng.uniform(0.96, 1.04, 3) for c in cars for _ in range(2)]
    comps = [c[rng.choice(384, 200, replace=False)] + rng.normal(0, 0.004, (200, 3)) for c in cars[:4]]
    for form in ("l2", "l1"):
        _assert_same(mmd(comps, ReferenceIndex(refs), form=form), mmd_brute_force(comps, refs, form=form))


def test_adversarial_cases():
    rng = np.random.default_rng(3)
    base = _shape_like(rng, 12, 256)
    refs = list(base)
    refs.append(base[4].copy())                                   # exact duplicate of reference 4
    refs += [base[7] + rng.normal(0, 1e-9, base[7].shape) for _ in range(3)]   # near-identical to 7
    refs += [base[7] * (1 + 1e-10)]
    comps = [base[4].copy(),                                      # identical to references 4 and 12
             base[7] + rng.normal(0, 1e-9, base[7].shape),         # among the near-identical ones
             base[2] + np.array([3.0, -2.0, 1.5]),                 # all points far outside the grid
             np.concatenate([base[5][:200], rng.uniform(-4, 4, (20, 3))]),  # some points outside
             base[9][:5]]                                         # very few points
    index = ReferenceIndex(refs, spacing=0.025, margin=0.01)
    for form in ("l2", "l1"):
        res = mmd(comps, index, form=form)
        bf = mmd_brute_force(comps, refs, form=form)
        _assert_same(res, bf)
        assert res.values[0] == 0.0 and res.nearest[0] == 4        # lowest index of the exact tie


def test_variable_sizes_and_tiny_clouds():
    rng = np.random.default_rng(4)
    refs = [_box_surface(rng, n) for n in (3, 50, 333, 120, 4, 700)]
    comps = [_box_surface(rng, n) + rng.normal(0, 0.01, (n, 3)) for n in (1, 2, 40, 511)]
    for form in ("l2", "l1"):
        _assert_same(mmd(comps, ReferenceIndex(refs, k=4), form=form), mmd_brute_force(comps, refs, form=form))


def test_deterministic_and_independent_of_workers_and_chunks():
    rng = np.random.default_rng(5)
    refs = np.stack(_shape_like(rng, 30, 256))
    comps = np.stack(_shape_like(rng, 8, 256))
    a = mmd(comps, ReferenceIndex(refs), workers=1)
    b = mmd(comps, ReferenceIndex(refs), workers=2)
    c = mmd(comps, ReferenceIndex(refs, reverse_chunk=64), forward_chunk=32)
    for other in (b, c):
        np.testing.assert_array_equal(a.values, other.values)
        np.testing.assert_array_equal(a.nearest, other.nearest)
    assert a.pairs_evaluated == b.pairs_evaluated


def test_bounds_never_exceed_true_distances():
    rng = np.random.default_rng(6)
    cloud = _box_surface(rng, 500) + rng.normal(0, 0.002, (500, 3))
    grid = Grid.covering(cloud, 0.03, 0.02)
    pts = np.concatenate([_box_surface(rng, 3000) + rng.normal(0, 0.02, (3000, 3)),   # near the surface
                          rng.uniform(-0.7, 0.7, (3000, 3)),                            # anywhere, some outside
                          rng.uniform(-3, 3, (500, 3)),                                 # far outside
                          cloud[:200],                                                  # on the points (d = 0)
                          grid.coords(rng.integers(0, grid.size, 300))])                # on grid nodes
    true = cKDTree(cloud).query(pts)[0]
    for k in (1, 2, 4):
        tight, cheap = one_sided_lower_bounds(pts, cloud, grid, k=k, cap=0.1)
        assert (tight <= true).all() and (cheap <= true).all()
        assert (tight >= 0).all() and (cheap >= 0).all()
        near = true < 0.03
        assert np.median(tight[near] / np.maximum(true[near], 1e-12)) > 0.5   # and they are not trivial
    # the index's forward tables, every reference at once
    refs = [cloud, _box_surface(rng, 300) * 1.1, cloud[:7], cloud[:2]]
    index = ReferenceIndex(refs, spacing=0.03, k=3)
    tight, cheap = index.forward_lower_bounds(pts)
    for r, ref in enumerate(refs):
        d = cKDTree(ref).query(pts)[0]
        assert (tight[r] <= d).all() and (cheap[r] <= d).all()


@pytest.mark.parametrize("n", [400, 4, 3, 1])
def test_candidate_table_invariant(n):
    # every point outside a node's candidates is at least L away; D1 is at most the nearest distance;
    # clouds of no more than k points included (all candidates, L infinite only if all lie within cap)
    rng = np.random.default_rng(7)
    cloud = rng.uniform(-0.5, 0.5, (n, 3))
    nodes = rng.uniform(-0.8, 0.8, (300, 3))
    k, cap = 3, 0.15
    idx, L, D1 = candidate_table(cKDTree(cloud), nodes, k, cap)
    assert idx.shape == (300, k) and idx.min() >= 0 and idx.max() < n
    dist = np.linalg.norm(nodes[:, None, :] - cloud[None, :, :], axis=2)
    for m in range(len(nodes)):
        others = np.setdiff1d(np.arange(n), idx[m])
        assert L[m] <= (dist[m, others].min() if len(others) else np.inf)
        assert D1[m] <= dist[m].min()


def test_rejects_bad_input():
    with pytest.raises(ValueError):
        mmd_brute_force([np.zeros((3, 3))], [np.zeros((3, 3))], form="l3")
    with pytest.raises(ValueError):
        ReferenceIndex([np.zeros((0, 3))])
    with pytest.raises(ValueError):
        ReferenceIndex([np.full((4, 3), np.nan)])


# ----------------------------------------------------------------------------------- references


def test_procedural_references_cached_and_as_the_data_split(tmp_path):
    from harness.inputs.references import procedural_references
    from vpcnet.data import DataConfig, make_shape
    from vpcnet.fps import farthest_point_sampling

    a = procedural_references(2, points=256, seed_base=20_000_000, root=tmp_path)
    assert a.shape == (2, 256, 3) and a.dtype == np.float32
    files = list(tmp_path.glob("*.npy"))
    assert len(files) == 1
    b = procedural_references(2, points=256, seed_base=20_000_000, root=tmp_path)
    np.testing.assert_array_equal(a, b)
    # the test split's ground truth of seed 20,000,001 (vpcnet.data), thinned by the project's FPS
    gt = make_shape(DataConfig(depth_views=0, lidar_views=0), 20_000_001).gt
    np.testing.assert_array_equal(a[1], gt[farthest_point_sampling(gt, 256)])
    assert np.abs(a[..., 0]).max() <= 0.5 + 1e-6                 # canonical: car length 1


def test_folder_references(tmp_path):
    from harness.inputs.references import folder_references
    from kitti_io.pointio import write_points

    rng = np.random.default_rng(8)
    # ShapeNet v2 axes: y up, length along z
    car = _box_surface(rng, 3000, np.array([0.9, 0.3, 2.0])) + np.array([0.1, 0.2, 0.3])
    np.save(tmp_path / "a.npy", car)
    write_points(tmp_path / "sub" / "b.ply", car[:100])
    V = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 4)], float)   # a box mesh, v2 axes
    faces = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1), (2, 3, 7), (2, 7, 6),
             (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]
    (tmp_path / "c.obj").write_text("".join(f"v {a} {b} {c}\n" for a, b, c in V)
                                    + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces))
    refs = folder_references(tmp_path, points=512)
    assert [len(r) for r in refs] == [512, 512, 100]              # sorted: a.npy, c.obj, sub/b.ply
    for r in refs:
        assert r.dtype == np.float32
        np.testing.assert_allclose(r.max(0) + r.min(0), 0, atol=2e-3)   # centred on the tight box
        assert r[:, 0].max() - r[:, 0].min() == pytest.approx(1, abs=2e-3)  # length 1 along x
    # the box mesh: height 1 (v2 y) and width 1 (v2 x) over length 4, so y and z span 1/4
    assert np.ptp(refs[1][:, 1:], axis=0) == pytest.approx([0.25, 0.25], abs=2e-3)

    with pytest.raises(DataError):
        folder_references(tmp_path / "empty_missing")
    (tmp_path / "e").mkdir()
    with pytest.raises(DataError):
        folder_references(tmp_path / "e")
    (tmp_path / "e" / "bad.npy").write_bytes(b"not an array")
    with pytest.raises(DataError):
        folder_references(tmp_path / "e")
