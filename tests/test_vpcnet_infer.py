"""The eval-mode fast path `VPCNet.infer` (:mod:`vpcnet.infer`) against the training reference `forward`.

Tolerances: 1e-5 in float32 where FPS is out of the way (``refine_with_input=False``, or no refiner), and
1e-10 in float64 with it. FPS is discontinuous: in float32 a rounding difference of ~1e-8 in the dense
points can flip a pick between near-coincident points, so float32 runs with FPS are not compared.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from vpcnet.infer import chunks, run_mlp
from vpcnet.layers import pad_batch
from vpcnet.zoo import build_model, config_for

from .test_vpcnet_model import cloud, randomise_bn, tiny

pytestmark = pytest.mark.usefixtures("one_torch_thread")

KEYS = ("coarse", "dense", "sampled", "refined", "transform")


def assert_close(ref, fast, atol: float) -> None:
    for key in KEYS:
        a, b = getattr(ref, key), getattr(fast, key)
        if a is None:
            assert b is None, key
        else:
            assert a.dtype == b.dtype and a.shape == b.shape, key
            assert torch.allclose(a, b, atol=atol, rtol=0), (key, float((a - b).abs().max()))


@pytest.mark.parametrize("n_points", [1, 9, 150, 1200])
@pytest.mark.parametrize("name", ["vpcnet", "pcn", "stn_pfe"])
def test_infer_equals_forward_float32(name, n_points):
    # refine_with_input=False keeps FPS out: FPS is discontinuous, so in float32 a 1e-8 difference of
    # the dense points can flip a pick among near-coincident ones (checked in float64 below).
    torch.manual_seed(5)
    model = build_model(tiny(name, refine_with_input=False)).eval()
    randomise_bn(model)
    pts, mask = pad_batch([cloud(n_points, 11), cloud(max(1, n_points // 3), 12)])
    with torch.no_grad():
        ref = model(pts, mask)
    assert_close(ref, model.infer(pts, mask), 1e-5)


@pytest.mark.parametrize("n_points", [3, 64, 700])
def test_infer_equals_forward_with_fps_in_float64(n_points):
    torch.manual_seed(6)
    model = build_model(tiny()).double().eval()
    randomise_bn(model)
    pts, mask = pad_batch([cloud(n_points, 13), cloud(n_points + 5, 14)], dtype=torch.float64)
    with torch.no_grad():
        ref = model(pts, mask)
    assert_close(ref, model.infer(pts, mask), 1e-10)


@pytest.mark.parametrize("refine_with_input,merge", [(True, "fps"), (True, "thin"), (True, "swap"), (False, "fps")])
@pytest.mark.parametrize("preset", ["cpu", "paper"])
def test_infer_equals_forward_at_each_preset_on_padded_batches(preset, refine_with_input, merge):
    """The presets' real sizes (the paper's 16,384 dense points run in 16 chunks per cloud, the refiner one
    cloud at a time; the cpu preset's 1024 in groups of two clouds), on small inputs of different lengths."""
    dtype = torch.float64 if refine_with_input else torch.float32
    torch.manual_seed(8)
    model = build_model(config_for("vpcnet", preset, refine_with_input=refine_with_input, merge=merge)).to(dtype).eval()
    randomise_bn(model, seed=3)
    sizes = (40, 9) if preset == "paper" else (1, 40, 9, 120, 40)
    pts, mask = pad_batch([cloud(n, 30 + i) for i, n in enumerate(sizes)], dtype=dtype)
    pts[~mask] = 1e4  # padding must not matter
    with torch.no_grad():
        ref = model(pts, mask)
    fast = model.infer(pts, mask)
    assert_close(ref, fast, 1e-10 if dtype == torch.float64 else 1e-5)
    assert fast.refined.shape == (len(sizes), model.config.num_output, 3)
    by_lengths = model.infer(pts, lengths=list(sizes))
    for key in KEYS:
        assert torch.equal(getattr(fast, key), getattr(by_lengths, key)), key
    if preset == "cpu":  # each cloud alone gives its rows of the batch (the batched path packs them)
        for i, n in enumerate(sizes):
            alone = model.infer(pts[i:i + 1, :n])
            assert torch.allclose(alone.refined[0], fast.refined[i], atol=1e-10 if dtype == torch.float64 else 1e-5)


def test_infer_weight_cache_follows_every_change_of_the_model():
    """infer caches BN-folded weights; in-place edits, swapped tensors and loaded state must all reach it."""
    torch.manual_seed(7)
    model = build_model(tiny()).double().eval()
    randomise_bn(model, seed=1)
    pts, mask = pad_batch([cloud(50, 21), cloud(80, 22)], dtype=torch.float64)

    def check():
        with torch.no_grad():
            ref = model(pts, mask)
        fast = model.infer(pts, mask)
        for key in ("coarse", "dense", "refined"):
            assert torch.allclose(getattr(ref, key), getattr(fast, key), atol=1e-10, rtol=0), key
        return fast.refined.clone()

    first = check()
    # (a refiner BN: the T-Net's output layer starts at zero, so its BN layers change nothing yet)
    norm = next(m for m in model.refiner_encoder.modules() if isinstance(m, torch.nn.BatchNorm1d))
    with torch.no_grad():
        norm.running_mean.add_(0.3)  # in place: same tensor, new version
    second = check()
    assert not torch.allclose(first, second)
    norm.running_var = norm.running_var * 2.0  # a new tensor in the module's buffers
    check()
    with torch.no_grad():
        model.refiner_out.weight.add_(0.05)
    check()
    other = build_model(tiny()).double().eval()
    randomise_bn(other, seed=2)
    model.load_state_dict(other.state_dict())  # copies into the existing tensors
    third = check()
    with torch.no_grad():
        assert torch.allclose(third, other.infer(pts, mask).refined, atol=1e-10, rtol=0)


def test_infer_needs_eval_mode():
    model = build_model(tiny())
    with pytest.raises(RuntimeError, match="eval"):
        model.infer(torch.zeros(1, 5, 3))


# ------------------------------------------------------------------------------------ the machinery


@pytest.mark.parametrize("lengths, rows", [([5, 7, 3], 4), ([8, 8, 8], 8), ([8, 8, 8], 16), ([1], 512), ([30], 8)])
def test_chunks_cover_the_rows_in_order(lengths, rows):
    ch = chunks(lengths, rows)
    starts = np.concatenate([[0], np.cumsum(lengths)])
    assert ch[0][0] == 0 and ch[-1][1] == sum(lengths)
    for (r0, r1, parts, equal), nxt in zip(ch, [*ch[1:], None]):
        assert 0 < r1 - r0 <= rows and (nxt is None or nxt[0] == r1)
        assert parts[0][1] == r0 and parts[-1][2] == r1
        assert all(p[2] == q[1] and q[0] == p[0] + 1 for p, q in zip(parts[:-1], parts[1:]))
        assert all(starts[s] <= a < e <= starts[s + 1] for s, a, e in parts)
        assert equal == (len({e - a for _, a, e in parts}) == 1)


def test_run_mlp_equals_the_plain_mlp_and_its_per_cloud_max():
    g = torch.Generator().manual_seed(0)
    lengths = [5, 11, 2, 9]
    x = torch.randn(sum(lengths), 4, generator=g, dtype=torch.float64)
    layers = [(torch.randn(4, 6, generator=g, dtype=x.dtype), torch.randn(6, generator=g, dtype=x.dtype), True),
              (torch.randn(6, 3, generator=g, dtype=x.dtype), torch.randn(3, generator=g, dtype=x.dtype), False)]
    plain = torch.relu(x @ layers[0][0] + layers[0][1]) @ layers[1][0] + layers[1][1]
    (w0, b0, a0), *rest = layers
    ch = chunks(lengths, 4)

    def first(r0, r1, parts, equal, buf):
        return torch.addmm(b0, x[r0:r1], w0, out=buf)

    rows = run_mlp(ch, len(lengths), first, 6, a0, rest, like=x, out=x.new_empty(len(x), 3))
    assert torch.allclose(rows, plain, atol=1e-12)
    pooled = run_mlp(ch, len(lengths), first, 6, a0, rest, like=x, reduce=True)
    expect = torch.stack([seg.amax(0) for seg in torch.split(plain, lengths)])
    assert torch.allclose(pooled, expect, atol=1e-12)
