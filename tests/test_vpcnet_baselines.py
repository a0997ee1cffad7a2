"""The Table 1 baselines TopNet and 3D-EPN, and the model registry that puts them beside VPC-Net and PCN."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.distance import cdist

from vpcnet.epn3d import (
    EPNConfig,
    distance_field,
    estimate_viewpoint,
    input_grid,
    known_mask,
    surface_points,
    voxel_centres,
)
from vpcnet.layers import pad_batch
from vpcnet.model import CompletionOutput, ModelConfig
from vpcnet.topnet import TopNetConfig
from vpcnet.zoo import build_model, config_for, config_from_dict, model_names, name_of

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _clouds(seed: int, sizes=(40, 90, 17)) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [(rng.uniform(-0.5, 0.5, (n, 3)) * [1.0, 0.4, 0.4]).astype(np.float32) for n in sizes]


def _sphere(n: int, radius: float) -> np.ndarray:
    """Fibonacci-sphere points, an even sampling of a sphere (independent of the code under test)."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = math.pi * (1 + 5 ** 0.5) * i
    return radius * np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)


# ------------------------------------------------------------------------------------------ registry


def test_registry_round_trips_every_model_and_preset():
    assert model_names == ("vpcnet", "pcn", "stn", "stn_pfe", "topnet", "3depn")
    for name in model_names:
        for preset in ("cpu", "paper"):
            cfg = config_for(name, preset)
            assert name_of(cfg) == name
            assert config_from_dict(cfg.to_dict()) == cfg
    # Files written before the registry carry VPC-Net configurations without an 'arch' key.
    old = config_for("pcn", "cpu").to_dict()
    assert "arch" not in old and config_from_dict(old) == config_for("pcn", "cpu")
    with pytest.raises(ValueError, match="unknown model"):
        config_for("pointr", "cpu")
    with pytest.raises(ValueError, match="unknown network architecture"):
        config_from_dict({"arch": "pointr"})


def test_cpu_presets_share_the_output_size_and_fit_the_weights_cap():
    outputs = {n: config_for(n, "cpu").num_output for n in ("vpcnet", "pcn", "topnet", "3depn")}
    assert set(outputs.values()) == {1024}
    assert config_for("topnet", "paper").num_output == 16384 == config_for("vpcnet", "paper").num_output
    for name in ("topnet", "3depn"):
        n_params = sum(p.numel() for p in build_model(config_for(name, "cpu")).parameters())
        assert 2 * n_params < 20e6  # fp16 storage under the 20 MB cap of shipped weights


# -------------------------------------------------------------------------------------------- TopNet


def test_topnet_output_shape_and_tree_structure():
    cfg = config_for("topnet", "cpu")
    assert cfg.num_output == math.prod(cfg.arities) == 1024
    torch.manual_seed(0)  # the initial weights, not the global RNG state left by earlier tests, decide the test
    model = build_model(cfg).eval()
    pts, mask = pad_batch(_clouds(0))
    out = model.infer(pts, mask)
    assert out.coarse is None and out.dense.shape == (3, 1024, 3) and out.output is out.dense

    # A change to root child 0 reaches exactly its subtree: leaves 0 .. prod(arities[1:]) - 1.
    def bump_child0(module, inputs, output):
        output = output.clone()
        output[:, : cfg.node_features] += 0.5
        return output

    handle = model.root.register_forward_hook(bump_child0)
    try:
        bumped = model.infer(pts, mask).dense
    finally:
        handle.remove()
    subtree = math.prod(cfg.arities[1:])
    changed = (bumped - out.dense).abs().amax(dim=(0, 2)) > 0
    # (a leaf behind a saturated tanh or a dead ReLU may not move, hence "most" inside the subtree)
    assert changed[:subtree].float().mean() > 0.9 and not changed[subtree:].any()


def test_topnet_and_epn_ignore_padding():
    clouds = _clouds(1)
    for name in ("topnet", "3depn"):
        model = build_model(config_for(name, "cpu")).eval()
        pts, mask = pad_batch(clouds)
        pts[~mask] = 7.0  # junk in the padded rows must not matter
        # 3D-EPN: compare the predicted fields (convolutions of another batch size may round differently,
        # and a rounding difference can flip a near-tie of the farthest point sampling on the surface).
        key = "dense" if name == "topnet" else "field"
        batched = getattr(model.infer(pts, mask), key)
        for i, c in enumerate(clouds):
            alone = getattr(model.infer(torch.from_numpy(c)[None]), key)[0]
            assert torch.allclose(batched[i], alone, atol=1e-5), name


@pytest.mark.parametrize("name", ["topnet", "3depn"])
def test_a_few_steps_lower_the_loss(name):
    torch.manual_seed(0)
    overrides = {"arities": (4, 4, 4)} if name == "topnet" else {"features": 8, "num_output": 256,
                                                                   "target_points": 2048}
    model = build_model(config_for(name, "cpu", **overrides))
    rng = np.random.default_rng(3)
    gt_np = np.stack([_sphere(2048, r) * [1.0, 0.45, 0.45] for r in (0.3, 0.4)])
    partial = [g[g[:, 0] > 0][rng.choice((g[:, 0] > 0).sum(), 200, replace=False)] for g in gt_np]
    pts, mask = pad_batch([p.astype(np.float32) for p in partial])
    gt = torch.from_numpy(gt_np.astype(np.float32))
    if name == "topnet":
        gt = gt[:, rng.choice(2048, model.config.num_output, replace=False)]
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(12):
        loss = model.loss(model(pts, mask), gt)["total"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.7 * losses[0], losses


def test_topnet_loss_is_the_chamfer_distance():
    from vpcnet.losses import chamfer_l1, chamfer_l2

    rng = np.random.default_rng(4)
    a = torch.from_numpy(rng.normal(size=(2, 64, 3)).astype(np.float32))
    b = torch.from_numpy(rng.normal(size=(2, 80, 3)).astype(np.float32))
    for kind, fn in (("l2", chamfer_l2), ("l1", chamfer_l1)):
        model = build_model(config_for("topnet", "cpu", chamfer=kind))
        got = model.loss(CompletionOutput(coarse=None, dense=a), b)["total"]
        assert torch.allclose(got, fn(a, b).mean())
    # Hand-worked: one point each, 3-4-5 triangle: CD-L2 = 25 + 25, CD-L1 = 5 + 5.
    p, q = torch.tensor([[[0.0, 0.0, 0.0]]]), torch.tensor([[[3.0, 4.0, 0.0]]])
    assert (float(build_model(config_for("topnet", "cpu")).loss(CompletionOutput(None, p), q)["total"])
            == pytest.approx(50.0))


# ------------------------------------------------------------------------------ 3D-EPN distance fields


def test_voxel_centres_by_hand():
    c = voxel_centres(4, 1.0)  # voxel 0.5: centres at -0.75, -0.25, 0.25, 0.75
    assert c.shape == (4, 4, 4, 3)
    np.testing.assert_allclose(c[0, 1, 3], [-0.75, -0.25, 0.75])
    np.testing.assert_allclose(c[3, 2, 0], [0.75, 0.25, -0.75])


def test_distance_field_equals_brute_force():
    cfg = EPNConfig(features=8, num_output=256)
    pts = _clouds(5, sizes=(300,))[0].astype(np.float64)
    centres = voxel_centres(cfg.resolution, cfg.half_extent).reshape(-1, 3)
    brute = np.minimum(cdist(centres, pts).min(1) / cfg.voxel, cfg.truncation).reshape((32,) * 3)
    got = distance_field(pts, cfg)
    assert got.dtype == np.float32 and got.shape == (32, 32, 32)
    np.testing.assert_allclose(got, brute, atol=1e-5)
    assert (got < cfg.truncation).sum() > 1000  # a real test: much of the grid is within the band
    np.testing.assert_array_equal(distance_field(np.zeros((0, 3)), cfg), np.full((32,) * 3, 3.0, np.float32))


def test_known_mask_marks_the_ray_to_the_sensor_and_nothing_behind():
    cfg = EPNConfig(features=8, num_output=256)
    p = voxel_centres(32, cfg.half_extent)[10, 16, 16]
    known = known_mask(p[None], cfg, viewpoint=np.array([2.0, p[1], p[2]]))
    expect = np.zeros((32, 32, 32), bool)
    expect[10:, 16, 16] = True  # the point's voxel and every voxel towards the sensor at +x
    np.testing.assert_array_equal(known, expect)
    grid = input_grid(p[None], cfg, viewpoint=np.array([2.0, p[1], p[2]]))
    assert grid.shape == (2, 32, 32, 32)
    np.testing.assert_array_equal(grid[1], expect.astype(np.float32))
    assert grid[0, 10, 16, 16] == 0.0 and grid[0, 0, 0, 0] == 1.0


def test_viewpoint_estimate_points_to_the_seen_side():
    cfg = EPNConfig()
    side = np.array([[0.4, 0.0, 0.1], [0.5, 0.1, -0.1], [0.45, -0.05, 0.0]])
    v = estimate_viewpoint(side, cfg)
    assert np.linalg.norm(v) == pytest.approx(cfg.viewpoint_distance)
    assert v[0] > 0.95 * cfg.viewpoint_distance
    np.testing.assert_allclose(estimate_viewpoint(np.array([[1.0, 0, 0], [-1.0, 0, 0]]), cfg), [0, 2.0, 0])


@pytest.mark.parametrize("n_out", [1024, 16384])
def test_surface_points_lie_on_the_surface_of_a_field(n_out):
    cfg = EPNConfig(features=8, num_output=n_out)
    radius = 0.3
    field = distance_field(_sphere(40000, radius), cfg)
    pts = surface_points(field, cfg)
    assert pts.shape == (n_out, 3)
    err = np.abs(np.linalg.norm(pts, axis=1) - radius) / cfg.voxel
    assert err.mean() < 0.1 and err.max() < 0.5, (err.mean(), err.max())
    assert len(np.unique(pts.round(9), axis=0)) == n_out  # spread, not repeated
    # and they cover the sphere: every direction has a point within ~1.5 voxels
    gaps = cdist(_sphere(500, radius), pts).min(1) / cfg.voxel
    assert gaps.max() < 1.5, gaps.max()


def test_epn_forward_shapes_and_loss_against_its_definition():
    cfg = config_for("3depn", "cpu", features=8)
    model = build_model(cfg).eval()
    pts, mask = pad_batch(_clouds(6))
    out = model.infer(pts, mask)
    assert out.dense.shape == (3, 1024, 3) and out.field.shape == (3, 32, 32, 32) and out.coarse is None
    gt = _clouds(7, sizes=(500, 500, 500))
    target = torch.from_numpy(np.log1p(np.stack([distance_field(g, cfg) for g in gt])))
    gt_t = torch.from_numpy(np.stack(gt))
    assert (float(model.loss(CompletionOutput(None, out.dense, field=target), gt_t)["total"])
            == pytest.approx(0.0, abs=1e-7))
    shifted = CompletionOutput(None, out.dense, field=target + 0.25)
    assert float(model.loss(shifted, gt_t)["total"]) == pytest.approx(0.25, abs=1e-6)


def test_baseline_weights_round_trip_and_refusal(tmp_path):
    from harness.completion.completer import check_config
    from kitti_io.errors import DataError
    from vpcnet.weights import load_model, save_weights

    for name in ("topnet", "3depn"):
        model = build_model(config_for(name, "cpu"))
        path = save_weights(model, tmp_path / f"{name}.pt", f"{name}_cpu")
        loaded, info = load_model(path)
        assert type(loaded) is type(model) and loaded.config == model.config and not loaded.training
        assert info["name"] == f"{name}_cpu"
        check_config(loaded.config, name, "cpu", path)
        with pytest.raises(DataError, match=f"another model \\({name}\\), not vpcnet"):
            check_config(loaded.config, "vpcnet", "cpu", path)
    with pytest.raises(DataError, match="preset 'paper'"):
        check_config(config_for("topnet", "paper"), "topnet", "cpu")
    assert isinstance(config_for("topnet", "cpu"), TopNetConfig)
    assert isinstance(config_for("pcn", "cpu"), ModelConfig)
