"""VPC-Net / PCN model: configuration, parameter counts, shared layers, T-Net, refiner, masking, errors, FPS.

The fast path `VPCNet.infer` against `forward`: tests/test_vpcnet_infer.py.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from vpcnet.fps import coverage_radius, farthest_point_sampling, fps_reference
from vpcnet.layers import pad_batch
from vpcnet.losses import completion_loss
from vpcnet.model import MODEL_FLAGS, CompletionOutput, ModelConfig
from vpcnet.zoo import build_model, config_for

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def tiny(name: str = "vpcnet", **kw) -> ModelConfig:
    """The cpu preset's structure with a small decoder, for fast tests."""
    base = dict(num_coarse=32, grid_size=2, grid_scale=0.1)
    base.update(kw)
    return config_for(name, "cpu", **base)


def randomise_bn(model: torch.nn.Module, seed: int = 0) -> None:
    """Non-trivial BN running statistics and affine parameters, so that eval-mode BN is not ~identity,
    and a non-zero refiner head (it starts at zero, which would make the refined comparison trivial)."""
    g = torch.Generator().manual_seed(seed)
    head = getattr(model, "refiner_out", None)
    if head is not None:
        with torch.no_grad():
            head.weight.copy_(torch.randn(head.weight.shape, generator=g, dtype=head.weight.dtype) * 0.3)
            head.bias.copy_(torch.randn(head.bias.shape, generator=g, dtype=head.bias.dtype) * 0.1)
    for mod in model.modules():
        if isinstance(mod, torch.nn.BatchNorm1d):
            c = mod.num_features
            with torch.no_grad():
                mod.running_mean.copy_(torch.randn(c, generator=g) * 0.3)
                mod.running_var.copy_(torch.rand(c, generator=g) + 0.5)
                mod.weight.copy_(torch.rand(c, generator=g) + 0.5)
                mod.bias.copy_(torch.randn(c, generator=g) * 0.2)


def cloud(n: int, seed: int) -> np.ndarray:
    """A partial 'car side': points on two faces of a unit-length box, plus noise."""
    rng = np.random.default_rng(seed)
    p = (rng.random((n, 3)) - 0.5) * np.array([1.0, 0.35, 0.4])
    side = rng.random(n) < 0.6
    p[side, 2] = 0.2
    p[~side, 1] = 0.175
    return p + rng.normal(0, 0.003, p.shape)


# --------------------------------------------------------------------------------- configuration


def test_model_names_give_the_ablations_of_table_2():
    assert tuple(MODEL_FLAGS) == ("vpcnet", "pcn", "stn", "stn_pfe")
    flags = {n: (c.stn, c.pfe, c.refiner) for n in MODEL_FLAGS for c in [config_for(n, "paper")]}
    assert flags == {"vpcnet": (True, True, True), "pcn": (False, False, False),
                     "stn": (True, False, False), "stn_pfe": (True, True, False)}
    paper = config_for("vpcnet", "paper")
    assert (paper.num_coarse, paper.grid_size, paper.grid_scale, paper.num_output) == (1024, 4, 0.05, 16384)
    cpu = config_for("pcn", "cpu")
    assert cpu.num_output == cpu.grid_size ** 2 * cpu.num_coarse
    assert 1024 <= cpu.num_output <= 2048
    with pytest.raises(ValueError, match="unknown model"):
        config_for("pointr", "paper")
    with pytest.raises(ValueError, match="unknown preset"):
        config_for("pcn", "gpu")


def test_config_round_trips_and_rejects_bad_widths():
    cfg = config_for("stn_pfe", "cpu", num_coarse=64)
    assert cfg.num_output == 64 * cfg.grid_size ** 2  # derived again after the override
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="pointnet2"):
        ModelConfig(pointnet2=())
    with pytest.raises(ValueError, match="grid_scale"):
        ModelConfig(grid_scale=0.0)


def _linear(a: int, b: int) -> int:
    return a * b + b


def _bn(b: int) -> int:
    return 2 * b


def _chain(dims, bn_layers: int = 0) -> int:
    """Linear layers dims[0]->dims[1]->...; the first ``bn_layers`` of them carry a BN."""
    total = 0
    for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
        total += _linear(a, b) + (_bn(b) if i < bn_layers else 0)
    return total


def expected_parameters(c: ModelConfig) -> int:
    """Parameter count from the layer widths, written out layer by layer from the architecture."""
    f1, f2 = c.pointnet1[-1], c.pointnet2[-1]
    f3 = f1 + f2 if c.pfe else f2
    n = 0
    if c.stn:
        n += _chain((3, *c.tnet_mlp), bn_layers=len(c.tnet_mlp))          # shared MLP, BN on each
        n += _chain((c.tnet_mlp[-1], *c.tnet_fc), bn_layers=len(c.tnet_fc))  # FC, BN on each
        n += _linear(c.tnet_fc[-1], 9)                                      # 3x3 output
    n += _chain((3, *c.pointnet1)) + _chain((2 * f1, *c.pointnet2))          # PCN encoder, no BN
    n += _chain((f3, *c.coarse_fc, 3 * c.num_coarse))
    n += _chain((2 + 3 + f3, *c.folding, 3))
    if c.refiner:
        enc, dec = c.refiner_encoder, c.refiner_decoder
        n += _chain((3, *enc), bn_layers=len(enc))
        n += _chain((enc[0] + enc[-1], *dec), bn_layers=len(dec))
        n += _linear(dec[-1], 3)
    return n


@pytest.mark.parametrize("preset", ["paper", "cpu"])
@pytest.mark.parametrize("name", list(MODEL_FLAGS))
def test_parameter_counts_follow_the_layer_widths(preset, name):
    cfg = config_for(name, preset)
    model = build_model(cfg)
    assert sum(p.numel() for p in model.parameters()) == expected_parameters(cfg)


def test_paper_pcn_parameter_count_by_hand():
    # pointnet 3-128-256: 512 + 33,024; 512-512-1024: 262,656 + 525,312; FC 1024-1024-1024-3072:
    # 1,049,600 * 2 + 3,148,800; folding 1029-512-512-3: 527,360 + 262,656 + 1,539.
    assert sum(p.numel() for p in build_model(config_for("pcn", "paper")).parameters()) == 6_861_059


def test_layer_shapes_and_output_sizes():
    model = build_model(config_for("vpcnet", "cpu")).eval()
    c = model.config
    assert model.tnet.mlp.linears[-1].weight.shape == (c.tnet_mlp[-1], c.tnet_mlp[-2])
    assert model.coarse_mlp.linears[-1].out_features == 3 * c.num_coarse
    assert model.folding.linears[0].in_features == 2 + 3 + c.pointnet1[-1] + c.pointnet2[-1]
    assert model.refiner_decoder.linears[0].in_features == c.refiner_encoder[0] + c.refiner_encoder[-1]
    pts, mask = pad_batch([cloud(40, 0), cloud(7, 1)])
    out = model(pts, mask)
    assert isinstance(out, CompletionOutput)
    assert out.coarse.shape == (2, c.num_coarse, 3)
    assert out.dense.shape == out.refined.shape == out.sampled.shape == (2, c.num_output, 3)
    assert out.output is out.refined
    pcn = build_model(config_for("pcn", "cpu")).eval()
    out = pcn(pts, mask)
    assert out.refined is None and out.transform is None and out.output is out.dense


def test_paper_preset_output_shapes():
    model = build_model(config_for("vpcnet", "paper")).eval()
    out = model.infer(torch.from_numpy(cloud(60, 2)).float()[None])
    assert out.coarse.shape == (1, 1024, 3)
    assert out.dense.shape == out.refined.shape == (1, 16384, 3)
    # the dense points of coarse point c are rows c*16 .. c*16+15, spread by the grid around it
    spread = (out.dense.reshape(1, 1024, 16, 3) - out.coarse[:, :, None]).abs().amax()
    assert float(spread) < 1.0


def test_shared_layers_live_in_layers_and_model_re_exports_them():
    import ast
    from pathlib import Path

    import vpcnet.layers
    import vpcnet.model

    for name in ("MaskedBatchNorm1d", "PointMLP", "TNet", "masked_max", "pad_batch", "prepare_points"):
        assert getattr(vpcnet.model, name) is getattr(vpcnet.layers, name), name  # `from vpcnet.model import` works
    # no vpcnet module imports a private name of another
    for path in sorted((Path(vpcnet.model.__file__).parent).glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module != "__future__":
                private = [a.name for a in node.names if a.name.startswith("_")]
                assert not private, f"{path.name}:{node.lineno} imports {private} from {node.module}"


# ------------------------------------------------------------------------------------------ T-Net


def test_tnet_starts_as_identity_and_transforms_the_input():
    torch.manual_seed(0)
    stn = build_model(tiny("stn")).eval()
    plain = build_model(tiny("pcn")).eval()
    shared = {k: v for k, v in stn.state_dict().items() if not k.startswith("tnet.")}
    plain.load_state_dict(shared)
    pts = torch.from_numpy(np.stack([cloud(50, 3), cloud(50, 4)])).float()
    out = stn(pts)
    assert torch.equal(out.transform, torch.eye(3).expand(2, 3, 3))
    # with T = I the transformed input equals the input, so the rest of the network sees the same
    assert torch.allclose(out.dense, plain(pts).dense, atol=1e-6)
    # a T-Net that outputs a rotation R makes the network see x @ R
    angle = 0.7
    rot = torch.tensor([[np.cos(angle), -np.sin(angle), 0.0], [np.sin(angle), np.cos(angle), 0.0], [0.0, 0.0, 1.0]],
                       dtype=torch.float32)
    with torch.no_grad():
        stn.tnet.out.bias.copy_((rot - torch.eye(3)).reshape(9))
    out = stn(pts)
    assert torch.allclose(out.transform, rot.expand(2, 3, 3))
    assert torch.allclose(out.dense, plain(pts @ rot).dense, atol=1e-5)
    assert not torch.allclose(out.dense, plain(pts).dense, atol=1e-3)


# ---------------------------------------------------------------------------------------- refiner


def test_refiner_offsets_can_be_negative():
    torch.manual_seed(1)
    model = build_model(tiny()).eval()
    randomise_bn(model)
    pts = torch.from_numpy(cloud(80, 5)).float()[None]
    with torch.no_grad():
        out = model(pts)
    assert float((out.refined - out.sampled).abs().max()) < 1.0  # tanh range
    for bias, sign in [(-3.0, -1.0), (3.0, 1.0)]:
        with torch.no_grad():
            model.refiner_out.bias.fill_(bias)
            out = model(pts)
        offsets = out.refined - out.sampled
        assert bool((offsets * sign > 0.9).all())  # tanh(+-3 + w.h), w small at init


def test_refiner_learns_negative_offsets():
    torch.manual_seed(2)
    model = build_model(tiny())
    pts = torch.from_numpy(np.stack([cloud(60, 6), cloud(60, 7)])).float()
    params = [p for n, p in model.named_parameters() if n.startswith("refiner_")]
    opt = torch.optim.Adam(params, lr=1e-2)
    for _ in range(15):
        out = model(pts)
        target = out.sampled.detach() - 0.3  # every offset should become -0.3
        loss = ((out.refined - target) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        out = model(pts)
    assert float((out.refined - out.sampled).mean()) < -0.1


def test_refiner_samples_input_and_dense_points():
    torch.manual_seed(3)
    model = build_model(tiny()).eval()
    pts = torch.from_numpy(cloud(100, 8)).float()[None]
    with torch.no_grad():
        out = model(pts)
    pool = torch.cat([pts[0], out.dense[0]])
    d = torch.cdist(out.sampled[0].double(), pool.double()).min(1).values
    assert float(d.max()) == 0.0  # every sampled point is an input or a dense point
    picked_inputs = torch.cdist(out.sampled[0], pts[0]).min(1).values == 0
    assert int(picked_inputs.sum()) > 0 and len(torch.unique(out.sampled[0], dim=0)) == model.config.num_output
    nofps = build_model(tiny(refine_with_input=False)).eval()
    out = nofps(pts)
    assert torch.equal(out.sampled, out.dense)


def test_refiner_batch_norm_uses_batch_statistics_in_training_and_running_ones_in_eval():
    torch.manual_seed(4)
    model = build_model(tiny()).double()  # float64: FPS near-ties do not flip between batch sizes
    bn = model.refiner_encoder.norms[0]
    before = bn.running_mean.clone()
    pts = torch.from_numpy(np.stack([cloud(60, 9), cloud(60, 10)]))
    model(pts)
    assert not torch.equal(bn.running_mean, before)
    model.eval()
    frozen = bn.running_mean.clone()
    a = model(pts).refined
    b = model(pts[:1]).refined  # eval: one cloud's output does not depend on the other
    assert torch.equal(bn.running_mean, frozen)
    assert torch.allclose(a[:1], b, atol=1e-10)


# ---------------------------------------------------------------------------------------- masking


def test_padded_batch_equals_each_cloud_alone():
    torch.manual_seed(7)
    model = build_model(tiny()).double().eval()
    randomise_bn(model)
    clouds = [cloud(5, 15), cloud(300, 16), cloud(40, 17)]
    pts, mask = pad_batch(clouds, dtype=torch.float64)
    pts[~mask] = torch.tensor([1e4, -1e4, float("nan")], dtype=torch.float64)  # garbage padding
    batch = model(pts, mask)
    for i, c in enumerate(clouds):
        alone = model(torch.from_numpy(c)[None])
        for key in ("coarse", "dense", "refined"):
            assert torch.allclose(getattr(batch, key)[i], getattr(alone, key)[0], atol=1e-10), (i, key)


def test_padding_does_not_change_training_mode_statistics():
    torch.manual_seed(8)
    model = build_model(tiny()).double()  # float64 so that FPS sees identical points (no near-tie flips)
    clouds = [cloud(20, 18), cloud(70, 19)]
    pts, mask = pad_batch(clouds, dtype=torch.float64)
    wide = torch.full((2, 120, 3), 50.0, dtype=torch.float64)
    wide_mask = torch.zeros(2, 120, dtype=torch.bool)
    wide[:, : pts.shape[1]] = pts
    wide_mask[:, : pts.shape[1]] = mask
    state = {k: v.clone() for k, v in model.state_dict().items()}
    a = model(pts, mask)
    stats_a = {k: v.clone() for k, v in model.state_dict().items() if "running" in k}
    model.load_state_dict(state)
    b = model(wide, wide_mask)
    stats_b = {k: v for k, v in model.state_dict().items() if "running" in k}
    assert torch.allclose(a.refined, b.refined, atol=1e-10)
    for k in stats_a:
        assert torch.allclose(stats_a[k], stats_b[k], atol=1e-10), k
    # lengths are the same as the mask they describe
    model.load_state_dict(state)
    c = model(pts, lengths=[20, 70])
    assert torch.allclose(a.refined, c.refined, atol=1e-10)


def test_pad_batch():
    pts, mask = pad_batch([np.ones((2, 3)), torch.zeros(4, 3), np.empty((0, 3))])
    assert pts.shape == (3, 4, 3) and pts.dtype == torch.float32
    assert mask.tolist() == [[True, True, False, False], [True] * 4, [False] * 4]
    assert float(pts[0, 2:].abs().sum()) == 0.0
    with pytest.raises(ValueError, match="cloud 1"):
        pad_batch([np.ones((2, 3)), np.ones((2, 2))])


# ----------------------------------------------------------------------------------------- errors


def test_bad_inputs_raise_value_errors():
    model = build_model(tiny()).eval()
    pts, mask = pad_batch([cloud(10, 20), cloud(10, 21)])
    for bad, what in [(float("nan"), "NaN"), (float("inf"), "inf")]:
        p = pts.clone()
        p[1, 3, 0] = bad
        with pytest.raises(ValueError, match=r"cloud\(s\) \[1\].*NaN or inf"):
            model(p, mask)
        with pytest.raises(ValueError, match="NaN or inf"):
            model.infer(p, mask)
    empty = mask.clone()
    empty[0] = False
    with pytest.raises(ValueError, match=r"\[0\].*no valid points"):
        model(pts, empty)
    with pytest.raises(ValueError, match="no valid points"):
        model(torch.zeros(1, 0, 3))
    with pytest.raises(ValueError, match=r"\(B, N, 3\)"):
        model(torch.zeros(10, 3))
    with pytest.raises(ValueError, match="mask must have shape"):
        model(pts, mask[:, :5])
    with pytest.raises(ValueError, match="not both"):
        model(pts, mask, lengths=[10, 10])


# -------------------------------------------------------------------------------------------- FPS


@pytest.mark.parametrize("n, k", [(50, 20), (2000, 500), (5000, 4096)])
def test_fps_matches_reference(n, k):
    rng = np.random.default_rng(n)
    pts = rng.normal(size=(n, 3)).astype(np.float32)
    idx = farthest_point_sampling(pts, k)
    assert idx.shape == (k,) and idx.dtype == np.int64 and len(np.unique(idx)) == k
    ref = fps_reference(torch.from_numpy(pts), k, start_idx=int(idx[0])).numpy()
    agree = float((idx == ref).mean())
    assert agree > 0.99  # identical except, rarely, exact float32 ties
    r_fast, r_ref = coverage_radius(pts, idx), coverage_radius(pts, ref)
    assert abs(r_fast - r_ref) <= 0.01 * r_ref


def test_fps_reference_is_farthest_point_sampling():
    pts = torch.tensor([[0.0, 0, 0], [1, 0, 0], [10, 0, 0], [5, 0, 0], [9, 0, 0]])
    # from 0: farthest is 10 (idx 2), then 5 (idx 3, min dist 5), then 1 or 9 (both at 1 from the set)
    assert fps_reference(pts, 4, 0).tolist() == [0, 2, 3, 1]


def test_fps_handles_duplicates_and_bad_arguments():
    pts = np.zeros((20, 3), np.float32)
    pts[:5] = 1.0
    idx = farthest_point_sampling(pts, 12)
    assert len(np.unique(idx)) == 12
    assert set(np.unique(pts[idx[:2]], axis=0).ravel().tolist()) == {0.0, 1.0}
    with pytest.raises(ValueError, match="cannot pick"):
        farthest_point_sampling(pts, 21)
    with pytest.raises(ValueError, match=r"\(N, D\)"):
        farthest_point_sampling(pts.ravel(), 2)


# -------------------------------------------------------------------------------------- training


def test_a_few_training_steps_lower_the_loss():
    torch.manual_seed(9)
    cfg = tiny()
    model = build_model(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    rng = np.random.default_rng(22)
    full = [cloud(400, 30 + i) for i in range(2)]
    partial = [f[f[:, 0] > 0.0][:60] for f in full]  # the front half only
    pts, mask = pad_batch(partial)
    gt = torch.from_numpy(np.stack([f[rng.permutation(400)[: cfg.num_output]] for f in full])).float()
    gt_coarse = gt[:, : cfg.num_coarse]
    losses = []
    for _ in range(20):
        out = model(pts, mask)
        loss = completion_loss(out, gt, gt_coarse)["total"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.6 * losses[0]
    assert all(np.isfinite(losses))


def test_refiner_starts_as_identity():
    model = build_model(tiny()).eval()
    pts = torch.from_numpy(cloud(80, 5)).float()[None]
    with torch.no_grad():
        out = model(pts)
    assert torch.equal(out.refined, out.sampled)  # zero-initialised head: tanh(0) = 0


def test_covered_dense_by_hand():
    from vpcnet.model import covered_dense
    dense = np.array([[x, 0, 0] for x in range(6)], float)  # spacing 1, radius 2
    pts = np.array([[0.2, 0, 0], [5.0, 1.9, 0]], float)
    # Input point 0 covers dense 0 (0.2), 1 (0.8), 2 (1.8); input point 1 covers dense 5 (1.9) and not
    # 4 (sqrt(1 + 3.61) = 2.15); dense 3 is 2.8 from the nearest input point.
    assert covered_dense(pts, dense).tolist() == [0, 1, 2, 5]
    # Keeping at least 5 of the 2 + 6 points leaves 3 to drop: the three nearest (0.2, 0.8, 1.8).
    assert covered_dense(pts, dense, keep_at_least=5).tolist() == [0, 1, 2]
    assert covered_dense(pts[:0], dense).tolist() == []


def test_thin_merge_samples_the_seen_half_like_the_unseen_one():
    """Dense points on a 32 x 32 grid of a unit square (spacing 1/32); the input: a finer grid over its left
    half, 0.05 above it (a second layer, farther off than the spacing). FPS over all of them spreads its picks
    over both layers: two thirds on the left; with merge="thin" the input replaces the dense points it covers
    and the picks follow the area: half."""
    g = (np.arange(32) + 0.5) / 32
    dense = np.array([[x, y, 0.0] for x in g for y in g])
    f = (np.arange(48) + 0.5) / 96
    seen = np.array([[x, y * 2, 0.05] for x in f for y in f])  # x in (0, 0.5), y in (0, 1)
    share = {}
    for merge in ("fps", "thin"):
        model = build_model(config_for("vpcnet", "cpu", merge=merge))
        pts, mask = pad_batch([seen.astype(np.float32)])
        sampled = model.refiner_input(torch.from_numpy(dense[None].astype(np.float32)), pts, mask)[0].numpy()
        share[merge] = float((sampled[:, 0] < 0.5).mean())
    assert share["fps"] > 0.6
    assert abs(share["thin"] - 0.5) < 0.05


def test_swap_merge_keeps_the_dense_density_and_swaps_covered_points_one_for_one():
    """The geometry of the thin test. The input covers the dense points within 2 spacings (2/32) of it: by
    brute force, the 17 columns of x < 0.532 (the 17th, x = 0.516, is 0.054 from the input's last column at
    x = 0.495, z = 0.05). With merge="swap" those 544 become 544 input points and the other 480 stay."""
    from vpcnet.model import swap_indices

    g = (np.arange(32) + 0.5) / 32
    dense = np.array([[x, y, 0.0] for x in g for y in g])
    f = (np.arange(48) + 0.5) / 96
    seen = np.array([[x, y * 2, 0.05] for x in f for y in f])
    nearest = np.sqrt(((dense[:, None, :] - seen[None, :, :]) ** 2).sum(-1)).min(axis=1)
    covered = nearest < 2 / 32
    assert covered.sum() == 17 * 32
    picked, kept = swap_indices(seen, dense)
    assert len(picked) == 544 and len(set(picked.tolist())) == 544
    assert sorted(kept.tolist()) == np.flatnonzero(~covered).tolist()
    model = build_model(config_for("vpcnet", "cpu", merge="swap"))
    pts, mask = pad_batch([seen.astype(np.float32), seen[:3].astype(np.float32)])
    both = torch.from_numpy(np.stack([dense, dense]).astype(np.float32))
    sampled = model.refiner_input(both, pts, mask).numpy()
    assert sampled.shape == (2, 1024, 3)
    assert np.isclose(sampled[0][:, 2], 0.05).sum() == 544  # the input points, each once
    assert len(np.unique(sampled[0], axis=0)) == 1024
    # Three input points cover more dense points than they can replace: all three are used, and FPS of the
    # covered dense points fills the rest; padding rows (the second cloud has 3 of 2304) are never picked.
    s1 = sampled[1]
    assert sum(np.isclose(s1, p, atol=1e-6).all(axis=1).any() for p in seen[:3]) == 3
    assert np.isclose(s1[:, 2], 0.05).sum() == 3
    assert len(np.unique(s1, axis=0)) == 1024
