"""``harness robustness``: partials of exact visible ratio, determinism, the Table 3 run and its files."""
import hashlib
import json

import numpy as np
import pandas as pd
import pytest
import torch
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from harness.cli import main
from harness.protocols import robustness as rb
from harness.protocols.robustness import (
    RobustnessConfig,
    robustness_table,
    run_robustness,
    view_direction,
    visible_partial,
)
from harness.runs.run_context import RunContext
from kitti_io.sim.sampling import sample_vehicle_canonical
from kitti_io.sim.vehicles import make_vehicle
from vpcnet.weights import save_weights
from vpcnet.zoo import build_model, config_for

RATIOS = (0.25, 0.40, 0.60, 0.80)
SEEDS = (20_000_000, 20_000_001, 20_000_002)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def shapes():
    """Complete clouds of three test vehicles (16,384 points) and, for each, an independent resampling."""
    out = []
    for s in SEEDS:
        mesh = make_vehicle(s)
        out.append((sample_vehicle_canonical(mesh, 16384, seed=s), sample_vehicle_canonical(mesh, 16384, seed=s + 777)))
    return out


def test_partials_show_the_requested_share_of_the_surface(shapes):
    for seed, (gt, other) in zip(SEEDS, shapes):
        owner = cKDTree(gt).query(other)[1]  # each independent sample -> the GT point whose cell it lies in
        for v in RATIOS:
            full = visible_partial(gt, v, seed, n_points=None)
            # share of GT points within a small radius of an input point
            share_pts = np.isfinite(cKDTree(full).query(gt, distance_upper_bound=1e-6)[0]).mean()
            assert abs(share_pts - v) < 1.0 / len(gt) + 1e-12
            # share of the surface, measured on an independent uniform sampling of the same mesh
            in_input = cKDTree(full).query(gt[owner])[0] < 1e-6
            assert abs(in_input.mean() - v) < 0.03, (seed, v, in_input.mean())


def test_subsampled_partials_are_the_visible_part_at_the_input_size(shapes):
    gt, _ = shapes[0]
    seed = SEEDS[0]
    for v in RATIOS:
        sub = visible_partial(gt, v, seed)  # default 1024 points
        full = visible_partial(gt, v, seed, n_points=None)
        assert sub.shape == (1024, 3) and sub.dtype == np.float32
        assert cKDTree(full).query(sub)[0].max() < 1e-6          # every input point is a visible GT point
        assert len(np.unique(sub, axis=0)) == 1024               # without repeats
        # the coverage of the GT by the sparse input, at a radius of 2.5 input spacings, is near v too
        spacing = np.median(cKDTree(sub).query(sub, k=2)[0][:, 1])
        cov = np.isfinite(cKDTree(sub).query(gt, distance_upper_bound=2.5 * spacing)[0]).mean()
        assert abs(cov - v) < 0.05, (v, cov)
    # fewer visible points than the input size: all of them
    small = gt[:2000]
    assert len(visible_partial(small, 0.25, seed)) == 500


def test_the_cut_keeps_the_viewer_side_and_is_nested(shapes):
    gt, _ = shapes[1]
    front = visible_partial(gt, 0.5, 1, n_points=None, direction=np.array([1.0, 0.0, 0.0]))
    assert len(front) == 8192
    assert front[:, 0].min() >= np.median(gt[:, 0]) - 1e-6  # the front half along +x
    a = visible_partial(gt, 0.25, SEEDS[1], n_points=None)
    b = visible_partial(gt, 0.60, SEEDS[1], n_points=None)
    assert cKDTree(b).query(a)[0].max() < 1e-6  # the same direction at every ratio: 0.25 part of 0.60


def test_partials_are_deterministic_per_shape_seed(shapes):
    gt, _ = shapes[0]
    a = visible_partial(gt, 0.4, 123)
    assert np.array_equal(a, visible_partial(gt, 0.4, 123))
    assert not np.array_equal(a, visible_partial(gt, 0.4, 124))
    dirs = np.array([view_direction(s) for s in range(300)])
    assert np.allclose(np.linalg.norm(dirs, axis=1), 1.0)
    elev = np.degrees(np.arcsin(dirs[:, 1]))  # y is up
    assert elev.min() >= 0.0 and elev.max() <= 30.0 and elev.max() > 25.0
    az = np.arctan2(dirs[:, 2], dirs[:, 0])
    assert np.histogram(az, bins=4, range=(-np.pi, np.pi))[0].min() > 40  # every azimuth quadrant


def test_bad_arguments():
    with pytest.raises(ValueError):
        visible_partial(np.zeros((10, 3)), 0.0, 1)
    with pytest.raises(ValueError):
        RobustnessConfig(ratios=(0.5, 1.5))


def _models():
    return [(build_model(config_for(n, "cpu")).eval(), {"name": n}) for n in ("pcn", "vpcnet")]


def test_run_writes_table3_with_the_per_shape_means(shapes, tmp_path, monkeypatch):
    gt = np.stack([g for g, _ in shapes[:2]]).astype(np.float32)
    seeds = np.array(SEEDS[:2])
    models = _models()
    cfg = RobustnessConfig(shapes=2)
    res = run_robustness(models, RunContext(tmp_path / "rob", progress=False), cfg, gt=gt, seeds=seeds,
                         body_types=["a", "b"])
    per, table = res.per_shape, res.table
    assert len(per) == 2 * 2 * 4
    assert list(table.columns) == ["metric", "model", "shapes", "0.25", "0.40", "0.60", "0.80"]
    assert list(zip(table["metric"], table["model"])) == [("cd_l1", "pcn"), ("cd_l1", "vpcnet"),
                                                         ("cd_l2", "pcn"), ("cd_l2", "vpcnet")]
    assert (table["shapes"] == 2).all()
    # one row recomputed by hand: brute-force Chamfer of the model's completion of the partial
    model = models[1][0]
    p = visible_partial(gt[1], 0.6, int(seeds[1]))
    with torch.no_grad():
        out = model.infer(torch.from_numpy(p)[None]).output[0].double().numpy()
    d = cdist(out, gt[1].astype(np.float64))
    l1 = (d.min(1).mean() + d.min(0).mean()) / 2 * 1e3
    l2 = ((d.min(1) ** 2).mean() + (d.min(0) ** 2).mean()) * 1e3
    row = per[(per["model"] == "vpcnet") & (per["seed"] == seeds[1]) & np.isclose(per["visible_ratio"], 0.6)].iloc[0]
    assert row["cd_l1"] == pytest.approx(l1, rel=1e-4) and row["cd_l2"] == pytest.approx(l2, rel=1e-4)
    assert row["n_points"] == 1024 and row["visible_points"] == round(0.6 * 16384)
    # the table is the mean over shapes
    for metric in ("cd_l1", "cd_l2"):
        for m in ("pcn", "vpcnet"):
            for v in RATIOS:
                want = np.mean([r[metric] for r in per.to_dict(orient="records")
                                if r["model"] == m and abs(r["visible_ratio"] - v) < 1e-9])
                got = table[(table["metric"] == metric) & (table["model"] == m)][f"{v:.2f}"].iloc[0]
                assert got == pytest.approx(want, rel=1e-12)
    out = tmp_path / "rob"
    for f in ("per_shape.csv", "table.csv", "table.md", "robustness.png", "provenance.json"):
        assert (out / f).is_file(), f
    assert pd.read_csv(out / "table.csv").shape == (4, 7)
    md = (out / "table.md").read_text()
    assert "| vpcnet | 2 |" in md and "0.25" in md and "## Provenance" in md
    # a re-run takes the finished models from out/.models instead of completing again
    monkeypatch.setattr(rb, "evaluate_robustness", lambda *a, **k: (_ for _ in ()).throw(AssertionError("rerun")))
    again = run_robustness(models, RunContext(out, progress=False, figures=False), cfg, gt=gt, seeds=seeds,
                           body_types=["a", "b"])
    pd.testing.assert_frame_equal(again.table, table)


def test_weights_files_and_their_sha256_in_the_provenance(shapes, tmp_path):
    path = save_weights(build_model(config_for("vpcnet", "cpu")).eval(), tmp_path / "w.pt", "vpcnet_cpu")
    gt = shapes[0][0][None].astype(np.float32)
    res = run_robustness([str(path)], RunContext(tmp_path / "rob", progress=False, figures=False),
                         RobustnessConfig(shapes=1, ratios=(0.4,)), gt=gt, seeds=[SEEDS[0]])
    assert list(res.table["model"]) == ["vpcnet_cpu", "vpcnet_cpu"]
    prov = json.loads((tmp_path / "rob" / "provenance.json").read_text())
    assert prov["config"]["weights"] == {"vpcnet_cpu": hashlib.sha256(path.read_bytes()).hexdigest()}


def test_robustness_table_rejects_foreign_tables():
    with pytest.raises(ValueError, match="visible_ratio"):
        robustness_table(pd.DataFrame({"model": ["a"], "seed": [1], "cd_l1": [1.0], "cd_l2": [1.0]}))


def test_cli_errors(tmp_path, capsys):
    assert main(["robustness", "--ratios", "0.2,1.2", "--out", str(tmp_path / "r")]) == 2
    assert (capsys.readouterr().err.strip().splitlines()
            == ["error: --ratios '0.2,1.2': each visible ratio must lie in (0, 1]"])
    assert main(["robustness", "--weights", str(tmp_path / "none.pt"), "--out", str(tmp_path / "r")]) == 2
    assert "weights file not found" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
