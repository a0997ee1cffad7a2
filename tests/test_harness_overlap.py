"""harness.metrics.overlap (the area overlap ratio R_o) against independent truths: analytic visible fractions of a
sphere and a box, a ray-cast scene with an occluder, and the independence from the number of returns."""
import numpy as np
import pytest

from harness.metrics.overlap import (
    ScanGrid,
    VisibleParams,
    angular_footprint,
    solid_visibility,
    spherical,
    visible_overlap,
)


def _sphere(n, seed, radius=1.0, centre=(0.0, 0.0, 0.0)):
    """n points uniform by area on a sphere: a Fibonacci lattice (equal-area, low discrepancy, so a cap holds
    its area share of the points to within a few points) in a random orientation drawn from ``seed``."""
    from scipy.spatial.transform import Rotation

    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = np.pi * (1 + 5 ** 0.5) * k
    v = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], axis=1)
    v = v @ Rotation.random(random_state=seed).as_matrix().T
    return radius * v + np.asarray(centre)


def _box_surface(n, seed, lo, hi):
    """Points uniform by area on the surface of the axis-aligned box [lo, hi]: each face gets its area
    share of the n points (rounded), uniform within it."""
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    size = hi - lo
    areas = np.array([size[1] * size[2], size[0] * size[2], size[0] * size[1]] * 2)
    face = np.repeat(np.arange(6), np.round(n * areas / areas.sum()).astype(int))
    n = len(face)
    p = lo + rng.random((n, 3)) * size
    axis = face % 3
    p[np.arange(n), axis] = np.where(face < 3, lo[axis], hi[axis])
    return p


# ------------------------------------------------------------------------------------------- geometry


def test_spherical_angles_by_hand():
    az, el, r = spherical(np.array([[1.0, 1.0, 0.0], [0.0, -2.0, 2.0], [3.0, 0.0, -4.0]]))
    np.testing.assert_allclose(np.degrees(az), [45.0, -90.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(np.degrees(el), [0.0, 45.0, np.degrees(np.arctan2(-4, 3))], atol=1e-12)
    np.testing.assert_allclose(r, [np.sqrt(2), np.sqrt(8), 5.0], atol=1e-12)
    # another origin: the same points seen from (1, 1, 0)
    _, _, r = spherical(np.array([[1.0, 1.0, 3.0]]), origin=(1.0, 1.0, 0.0))
    assert r[0] == pytest.approx(3.0)


def test_ring_coordinate_of_the_hdl64e():
    g = ScanGrid.hdl64e()
    e = np.asarray(g.elevations)
    assert g.n_rings == 64 and np.degrees(e[0]) == pytest.approx(-24.8) and np.degrees(e[-1]) == pytest.approx(2.0)
    assert np.degrees(g.azimuth_step) == pytest.approx(360 / 2083)
    np.testing.assert_allclose(g.ring_coordinate(e), np.arange(64), atol=1e-9)
    # half-way between two rings, and half a spacing outside the field of view on either side
    assert g.ring_coordinate(np.array([(e[10] + e[11]) / 2]))[0] == pytest.approx(10.5)
    out = g.ring_coordinate(np.array([e[0] - (e[1] - e[0]) / 2, e[-1] + (e[-1] - e[-2]) / 2]))
    np.testing.assert_allclose(out, [-0.5, 63.5], atol=1e-9)


# ------------------------------------------------------------------------------- visibility, analytic


@pytest.mark.parametrize("d", [1.5, 3.0, 10.0, 40.0])
def test_visible_share_of_a_sphere_is_the_cap_fraction(d):
    # A sphere of radius r seen from distance d shows the cap cut by the tangent cone: height r (1 - r / d),
    # area 2 pi r^2 (1 - r / d), a fraction (1 - r / d) / 2 of the sphere (1/6 at d = 1.5 r, 0.4875 at 40 r).
    for seed in (0, 1):
        pts = _sphere(1024, seed, radius=1.0, centre=(d, 0.0, 0.0))
        assert solid_visibility(pts).mean() == pytest.approx((1 - 1 / d) / 2, abs=0.03)
    # the same, scaled to metres of a car at 20 m: only ratios matter
    pts = _sphere(1024, 2, radius=2.0, centre=(0.0, 2 * d, -1.0))
    assert solid_visibility(pts).mean() == pytest.approx((1 - 2 / np.hypot(2 * d, 1.0)) / 2, abs=0.03)


def test_visible_share_of_a_box_counts_the_faces_facing_the_sensor():
    # A face of a box is seen (entirely) exactly when the sensor is on its outer side. The plane fits of
    # points within about one spacing of a crease mix the two faces, so the tolerance is 0.035 at 8,192
    # points (the error shrinks with the spacing).
    # Cube [4.5, 5.5] x [2.5, 3.5] x [1.5, 2.5]: the sensor at the origin sees the -x, -y and -z faces,
    # half of the surface.
    pts = _box_surface(8192, 0, (4.5, 2.5, 1.5), (5.5, 3.5, 2.5))
    assert solid_visibility(pts).mean() == pytest.approx(0.5, abs=0.035)
    # Cube [4.5, 5.5] x [-0.5, 0.5] x [-0.5, 0.5]: the sensor lies between the y and z faces, so only -x
    # (1 of 6 equal faces) is seen.
    pts = _box_surface(8192, 1, (4.5, -0.5, -0.5), (5.5, 0.5, 0.5))
    assert solid_visibility(pts).mean() == pytest.approx(1 / 6, abs=0.035)
    # A car-sized box 4.5 x 1.8 x 1.5 m seen from 10 m ahead and 1 m above: front (1.8 x 1.5) and top
    # (4.5 x 1.8) faces, (2.7 + 8.1) / (2 (8.1 + 6.75 + 2.7)) = 0.3077.
    pts = _box_surface(8192, 2, (10.0, -0.9, -2.5), (14.5, 0.9, -1.0))
    assert solid_visibility(pts).mean() == pytest.approx(10.8 / 35.1, abs=0.035)
    # the depth test: a small box right behind a large one (as seen from the sensor) is hidden by it; of
    # the large box 1 x 2 x 2 only the -x face (4 of 16 m^2) is seen
    front, back = (_box_surface(4096, 3, (5.0, -1.0, -1.0), (6.0, 1.0, 1.0)),
                   _box_surface(4096, 4, (7.0, -0.5, -0.5), (8.0, 0.5, 0.5)))
    vis = solid_visibility(np.vstack([front, back]))
    assert vis[len(front):].mean() < 0.02 and vis[:len(front)].mean() == pytest.approx(0.25, abs=0.035)


# ------------------------------------------------------------------------------------------ footprint


def _beam_points(grid, cols, rings, rng_m, az0=0.3):
    """Points at range rng_m on the given beam cells (column index from az0, ring index)."""
    az = az0 + np.asarray(cols) * grid.azimuth_step
    el = np.asarray(grid.elevations)[np.asarray(rings)]
    return rng_m * np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)


def test_footprint_fills_dropout_but_keeps_a_large_occluded_gap():
    grid = ScanGrid.hdl64e()
    rng = np.random.default_rng(0)
    cc, rr = np.meshgrid(np.arange(100), np.arange(20, 40), indexing="ij")
    cells = np.stack([cc.ravel(), rr.ravel()], axis=1)
    kept = cells[rng.random(len(cells)) < 0.5]                    # half the beams return (dropout)
    kept = kept[(kept[:, 0] < 40) | (kept[:, 0] >= 60)]           # columns 40-59 are hidden by an occluder
    query = _beam_points(grid, cells[:, 0], cells[:, 1], 15.0)
    inside, info = angular_footprint(_beam_points(grid, kept[:, 0], kept[:, 1], 15.0), query, grid=grid)
    assert info["return_spacing"] == pytest.approx(1.0)
    gap = (cells[:, 0] >= 42) & (cells[:, 0] < 58)
    assert inside[~gap & ((cells[:, 0] < 40) | (cells[:, 0] >= 60))].mean() > 0.97   # dropout holes filled
    assert inside[gap].mean() < 0.05                                                # the shadow stays out
    # no returns: nothing is inside; directions outside the rings never are
    assert not angular_footprint(np.zeros((0, 3)), query, grid=grid)[0].any()
    up = _beam_points(grid, [50], [63], 15.0) + [0.0, 0.0, 2.0]   # above the highest ring
    assert not angular_footprint(_beam_points(grid, cells[:, 0], np.minimum(cells[:, 1] + 30, 63), 15.0),
                                 up, grid=grid)[0].any()


# ----------------------------------------------------------------------------- ray-cast truth and scans


def _vehicle_scene(yaw, position, pole):
    """A procedural sedan (kitti_io.sim.vehicles, seed 1) standing on the road at ``position`` (x, y) with
    heading ``yaw``, maybe behind a square pole (x, y, side), scanned by the HDL-64E with the calibrated
    return model; its ray-cast truth (share of its area the sensor sees through the scene, 40,000 area
    samples), its returns and a 1,024-point uniform sample of its surface (a perfect completion)."""
    from kitti_io.boxes import Box, yaw_matrix
    from kitti_io.sim.lidar_model import vehicle_keep_prob
    from kitti_io.sim.sampling import sample_surface
    from kitti_io.sim.scanners import HDL64E, Scene, box_mesh
    from kitti_io.sim.vehicles import make_vehicle

    car = make_vehicle(1)
    V = car.vertices @ yaw_matrix(yaw).T + [position[0], position[1], -1.73]
    scene = Scene()
    scene.add_mesh(V, car.triangles, 1, keep_prob=vehicle_keep_prob(car))
    if pole is not None:
        scene.add_mesh(*box_mesh(Box(pole[0], pole[1], -1.73, pole[2], pole[2], 4.0, 0.0)), object_id=2)
    samples = sample_surface(V, car.triangles, 40000, seed=0)
    dist = np.linalg.norm(samples, axis=1)
    hits = scene.cast_rays(np.hstack([np.zeros_like(samples), samples / dist[:, None]]))
    truth = float(np.mean((hits.object_id == 1) & (np.abs(hits.t - dist) < 0.02)))
    scan = HDL64E(dropout=0.03).scan(scene, rng=0)
    returns = scan.points[scan.object_id == 1, :3].astype(np.float64)
    return truth, returns, sample_surface(V, car.triangles, 1024, seed=1)


@pytest.mark.parametrize("yaw, position, pole",
                         [(0.4, (12.0, 1.0), (7.0, 0.2, 0.5)), (2.0, (15.0, -3.0), (8.0, -1.4, 0.6))])
def test_visible_overlap_matches_the_ray_cast_truth_behind_an_occluder(yaw, position, pole):
    """A car partly hidden by a pole: R_o of its exact shape is within 0.05 of the ray-cast truth (the
    median error per bin on sim_00 is about 0.03), and the pole's shadow is seen: without the pole both
    the truth and R_o are higher by about as much."""
    truth, returns, completion = _vehicle_scene(yaw, position, pole)
    res = visible_overlap(returns, completion)
    assert res.ratio == pytest.approx(truth, abs=0.05)
    assert res.visible > res.ratio and res.footprint < 0.8 and res.total == 1024
    free_truth, free_returns, _ = _vehicle_scene(yaw, position, None)
    free = visible_overlap(free_returns, completion)
    assert free_truth - truth > 0.05 and free.ratio - res.ratio == pytest.approx(free_truth - truth, abs=0.05)
    assert free.footprint > 0.95  # nothing hides it: the footprint covers its whole silhouette


def test_ratio_does_not_depend_on_the_number_of_returns():
    """10, 30, 100 and 1,000 returns drawn at random from the same scan of a sphere (the same angular
    footprint) give nearly the same R_o, the truth (1 - r / d) / 2 = 0.450; the coverage estimator does not."""
    import open3d as o3d

    from harness.protocols.completeness import overlap_ratio
    from kitti_io.sim.scanners import HDL64E, Scene

    m = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=60)
    V = np.asarray(m.vertices) + [10.0, 0.0, -1.0]
    F = np.asarray(m.triangles)
    scene = Scene()
    scene.add_mesh(V, F, object_id=1)
    full = HDL64E(range_noise_std=0.0, dropout=0.0).scan(scene, rng=0).points[:, :3].astype(np.float64)
    completion = _sphere(1024, 5, radius=1.0, centre=(10.0, 0.0, -1.0))
    truth = (1 - 1 / np.hypot(10.0, 1.0)) / 2
    rng = np.random.default_rng(3)
    ratios, cover = {}, {}
    for n in (10, 30, 100, 1000):
        r = []
        for _ in range(9):
            sub = full[rng.choice(len(full), size=min(n, len(full)), replace=False)]
            r.append(visible_overlap(sub, completion).ratio)
        ratios[n] = float(np.median(r))
        cover[n] = overlap_ratio(sub, completion).ratio
    assert len(full) >= 1000
    assert ratios[1000] == pytest.approx(truth, abs=0.02)
    # Within 0.1 of each other (10 random returns of 1,649 beams reach the silhouette's edge only
    # roughly); the coverage estimator moves by about 0.4 over the same range.
    assert abs(ratios[10] - ratios[1000]) < 0.1 and abs(ratios[30] - ratios[1000]) < 0.1
    assert abs(ratios[100] - ratios[1000]) < 0.05
    assert cover[1000] - cover[10] > 0.3


def test_parameters_are_checked_and_an_empty_crop_gives_zero():
    c = _sphere(512, 0, centre=(10.0, 0.0, 0.0))
    res = visible_overlap(np.zeros((0, 3)), c)
    assert res.ratio == 0.0 and res.footprint == 0.0 and res.visible > 0.3
    with pytest.raises(ValueError):
        VisibleParams(depth_factor=-0.1)
    with pytest.raises(ValueError):
        VisibleParams(closing_factor=-1.0)
    with pytest.raises(ValueError):
        visible_overlap(c, c[:2])


# ------------------------------------------------------------------------- harness completeness wiring


def _label(frame: int, track: int, box) -> str:
    # velodyne (x, y, z) -> camera (-y, -z, x); rotation_y = -yaw - pi/2; dimensions h w l
    return (f"{frame} {track} Car 0 0 0.0 100 100 200 200 {box.h:.9f} {box.w:.9f} {box.l:.9f} "
            f"{-box.y:.9f} {-box.z:.9f} {box.x:.9f} {-box.yaw - np.pi / 2:.12f}")


@pytest.fixture(scope="module")
def scanned_root(tmp_path_factory):
    """Tracking sequence 0005, frames 0-1: one procedural car 14 m away scanned by the HDL-64E (frame 0) and
    its box with no points at all (frame 1)."""
    from kitti_io.boxes import yaw_matrix
    from kitti_io.sim.scanners import HDL64E, Scene
    from kitti_io.sim.vehicles import make_vehicle

    from .conftest import VELO_TO_CAM_ROT, write_tracking_calib

    root = tmp_path_factory.mktemp("overlap") / "kitti"
    tr = root / "tracking" / "training"
    write_tracking_calib(tr / "calib" / "0005.txt", np.eye(3), np.hstack([VELO_TO_CAM_ROT, np.zeros((3, 1))]))
    car = make_vehicle(2, "sedan")
    box = car.box(14.0, 3.0, -1.73, 0.5)
    scene = Scene()
    scene.add_mesh(car.vertices @ yaw_matrix(0.5).T + [14.0, 3.0, -1.73], car.triangles, 1)
    pts = HDL64E().scan(scene, rng=0).points
    (tr / "velodyne" / "0005").mkdir(parents=True)
    pts.astype(np.float32).tofile(tr / "velodyne" / "0005" / "000000.bin")
    np.array([[40.0, 0.0, 0.0, 0.5]], dtype=np.float32).tofile(tr / "velodyne" / "0005" / "000001.bin")
    (tr / "label_02").mkdir(parents=True)
    (tr / "label_02" / "0005.txt").write_text(_label(0, 1, box) + "\n" + _label(1, 1, box) + "\n")
    return root


def test_completeness_uses_the_visible_estimator_and_keeps_coverage(scanned_root, tmp_path):
    import json

    import pandas as pd

    from harness.completion.template import place_template, template_canonical
    from harness.protocols.completeness import CompletenessConfig, overlap_ratio, run_completeness
    from harness.runs.run_context import RunContext
    from kitti_io.crops import frame_crops
    from kitti_io.sequences import open_sequence

    drive = open_sequence("tracking_0005", scanned_root)
    res = run_completeness(drive, RunContext(tmp_path / "c", progress=False, figures=False),
                           CompletenessConfig(model="template"))
    t = pd.read_csv(tmp_path / "c" / "completeness.csv")
    crop = frame_crops(drive, 0)[0]
    assert len(crop.points) > 300
    comp = place_template(crop.box, template_canonical(1024))
    row = t[t.frame == 0].iloc[0]
    v = visible_overlap(crop.points, comp)
    assert row["overlap_ratio"] == pytest.approx(v.ratio) and row["visible_share"] == pytest.approx(v.visible)
    assert row["coverage_ratio"] == pytest.approx(overlap_ratio(crop.points, comp).ratio)
    assert 0.1 < row["overlap_ratio"] < 0.5 and pd.isna(t[t.frame == 1].iloc[0]["overlap_ratio"])
    s = json.loads((tmp_path / "c" / "completeness.json").read_text())
    assert s["estimator"] == "visible" and s["estimator_params"]["closing_factor"] == VisibleParams().closing_factor
    assert s["provenance"]["config"]["estimator"] == "visible"
    md = (tmp_path / "c" / "summary.md").read_text()
    assert "`visible`" in md and "`coverage`" in md
    if s.get("overlap_ratio_intervals"):  # harness.metrics.stats present: mean and median with track intervals
        assert s["overlap_ratio_intervals"]["median"]["estimate"] == pytest.approx(row["overlap_ratio"])
    assert res.summary["measured"] == 1


def test_completeness_cli_estimator_options(scanned_root, tmp_path, capsys):
    import pandas as pd

    from harness.cli import main

    out = tmp_path / "cov"
    assert main(["completeness", "--seq", "tracking_0005", "--kitti-root", str(scanned_root), "--model", "template",
                 "--out", str(out), "--quiet", "--no-figures", "--estimator", "coverage"]) == 0
    t = pd.read_csv(out / "completeness.csv").dropna(subset=["overlap_ratio"])
    assert (t["overlap_ratio"] == t["coverage_ratio"]).all() and t["visible_share"].isna().all()
    assert "(coverage)" in capsys.readouterr().out
    rows = {}
    for name, extra in (("default", []), ("tight", ["--closing-factor", "0", "--dilation-factor", "0"])):
        assert main(["completeness", "--seq", "tracking_0005", "--kitti-root", str(scanned_root), "--model", "template",
                     "--out", str(tmp_path / name), "--quiet", "--no-figures", *extra]) == 0
        rows[name] = pd.read_csv(tmp_path / name / "completeness.csv").dropna(subset=["overlap_ratio"]).iloc[0]
    # the bare hit cells (no closing, no dilation) are a smaller footprint than the default's
    assert rows["tight"]["footprint_share"] < rows["default"]["footprint_share"]
    assert rows["tight"]["overlap_ratio"] < rows["default"]["overlap_ratio"]
    assert rows["tight"]["visible_share"] == pytest.approx(rows["default"]["visible_share"])
    assert main(["completeness", "--seq", "tracking_0005", "--kitti-root", str(scanned_root), "--model", "template",
                 "--out", str(tmp_path / "bad"), "--quiet", "--estimator", "points"]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        "error: unknown --estimator 'points'; choose one of visible, coverage"]
    assert main(["completeness", "--seq", "tracking_0005", "--kitti-root", str(scanned_root), "--model", "template",
                 "--out", str(tmp_path / "bad2"), "--quiet", "--normal-k", "2"]) == 2
    assert capsys.readouterr().err.strip().splitlines() == ["error: --normal-k must be >= 3, got 2"]
