"""Chamfer and EMD: torch training losses and numpy evaluation metrics against brute force."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

from vpcnet import losses, metrics
from vpcnet.model import CompletionOutput

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def brute_chamfer(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(CD-L1, CD-L2) by a double loop over the points, straight from the definitions."""
    def nearest(a, b):
        out = []
        for p in a:
            best = math.inf
            for q in b:
                best = min(best, math.sqrt(sum((pi - qi) ** 2 for pi, qi in zip(p, q))))
            out.append(best)
        return np.array(out)

    d_xy, d_yx = nearest(x, y), nearest(y, x)
    return (d_xy.mean() + d_yx.mean()) / 2, (d_xy ** 2).mean() + (d_yx ** 2).mean()


def brute_emd(x: np.ndarray, y: np.ndarray) -> float:
    """Mean matched distance minimised over every permutation (n <= 7)."""
    d = np.linalg.norm(x[:, None] - y[None], axis=-1)
    n = len(x)
    return min(d[np.arange(n), list(p)].mean() for p in itertools.permutations(range(n)))


def box_surface(n: int, rng: np.random.Generator, dims=(1.0, 0.35, 0.4)) -> np.ndarray:
    """n points uniformly on the surface of a box (a car-sized shape in the canonical frame)."""
    d = np.asarray(dims)
    areas = np.array([d[1] * d[2], d[0] * d[2], d[0] * d[1]]).repeat(2)
    face = rng.choice(6, n, p=areas / areas.sum())
    p = (rng.random((n, 3)) - 0.5) * d
    axis = face // 2
    p[np.arange(n), axis] = np.where(face % 2 == 0, -0.5, 0.5) * d[axis]
    return p


# --------------------------------------------------------------------------------------- Chamfer


def test_chamfer_torch_kdtree_and_brute_force_agree():
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(2, 30, 3)), rng.normal(size=(2, 45, 3)) + 0.3
    l1_t = losses.chamfer_l1(torch.from_numpy(x), torch.from_numpy(y))
    l2_t = losses.chamfer_l2(torch.from_numpy(x), torch.from_numpy(y))
    for b in range(2):
        l1_b, l2_b = brute_chamfer(x[b], y[b])
        res = metrics.chamfer(x[b], y[b])
        assert res.l1 == pytest.approx(l1_b, rel=1e-12) and res.l2 == pytest.approx(l2_b, rel=1e-12)
        assert metrics.chamfer_l1(x[b], y[b]) == res.l1 and metrics.chamfer_l2(x[b], y[b]) == res.l2
        assert float(l1_t[b]) == pytest.approx(l1_b, rel=1e-10)
        assert float(l2_t[b]) == pytest.approx(l2_b, rel=1e-10)


def test_chamfer_chunking_and_float32_are_consistent():
    rng = np.random.default_rng(1)
    x = torch.from_numpy(rng.normal(size=(3, 257, 3)).astype(np.float32))
    y = torch.from_numpy(rng.normal(size=(3, 123, 3)).astype(np.float32))
    whole = losses.chamfer_l2(x, y)
    chunked = losses.chamfer_l2(x, y, chunk_elems=500)  # one or two rows at a time
    assert torch.allclose(whole, chunked, rtol=1e-6)
    ref = [metrics.chamfer_l2(x[b].numpy(), y[b].numpy()) for b in range(3)]
    assert np.allclose(whole.numpy(), ref, rtol=1e-5)
    idx_xy, idx_yx = losses.nearest_neighbors(x, y, chunk_elems=500)
    d = torch.cdist(x.double(), y.double())
    assert torch.equal(idx_xy, d.argmin(2)) and torch.equal(idx_yx, d.argmin(1))


def test_chamfer_known_values_and_gradients():
    x = torch.tensor([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]], dtype=torch.float64, requires_grad=True)
    y = torch.tensor([[[0.0, 0.0, 0.0], [0.0, 3.0, 0.0], [1.0, 0.0, 4.0]]], dtype=torch.float64)
    # x->y: 0, 1 (to the origin); y->x: 0, 3, 4.  L1 = (1/2 + 7/3) / 2; L2 = 1/2 + 25/3.
    assert float(losses.chamfer_l1(x, y).detach()) == pytest.approx((0.5 + 7 / 3) / 2)
    assert float(losses.chamfer_l2(x, y).detach()) == pytest.approx(0.5 + 25 / 3)
    losses.chamfer_l1(x, y).sum().backward()
    assert torch.isfinite(x.grad).all()  # a zero distance gives a zero, not a NaN, subgradient
    rng = np.random.default_rng(2)
    a = torch.from_numpy(rng.normal(size=(2, 6, 3))).requires_grad_()
    b = torch.from_numpy(rng.normal(size=(2, 9, 3))).requires_grad_()
    assert torch.autograd.gradcheck(lambda p, q: losses.chamfer_l1(p, q), (a, b))
    assert torch.autograd.gradcheck(lambda p, q: losses.chamfer_l2(p, q), (a, b))


def test_chamfer_rejects_bad_shapes():
    with pytest.raises(ValueError):
        losses.chamfer_l1(torch.zeros(2, 3), torch.zeros(2, 3))
    with pytest.raises(ValueError, match="non-empty"):
        losses.chamfer_l2(torch.zeros(1, 0, 3), torch.zeros(1, 4, 3))
    with pytest.raises(ValueError, match="empty"):
        metrics.chamfer(np.zeros((0, 3)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="NaN"):
        metrics.chamfer(np.full((2, 3), np.nan), np.zeros((4, 3)))


# -------------------------------------------------------------------------------------------- EMD


@pytest.mark.parametrize("n", [1, 2, 5, 7])
def test_emd_exact_matches_permutation_search(n):
    rng = np.random.default_rng(10 + n)
    x, y = rng.normal(size=(n, 3)), rng.normal(size=(n, 3)) * 0.5 + 0.2
    expected = brute_emd(x, y)
    assert metrics.emd_exact(x, y) == pytest.approx(expected, rel=1e-12)
    assert metrics.emd(x, y) == pytest.approx(expected, rel=1e-12)
    t = losses.emd_assignment(torch.from_numpy(x)[None], torch.from_numpy(y)[None])
    assert float(t[0]) == pytest.approx(expected, rel=1e-12)


def test_emd_assignment_gradient_is_that_of_the_matched_pairs():
    rng = np.random.default_rng(3)
    x = torch.from_numpy(rng.normal(size=(1, 6, 3))).requires_grad_()
    y = torch.from_numpy(rng.normal(size=(1, 6, 3)))
    losses.emd_assignment(x, y).sum().backward()
    xn, yn = x.detach().numpy()[0], y.numpy()[0]
    d = np.linalg.norm(xn[:, None] - yn[None], axis=-1)
    perm = min(itertools.permutations(range(6)), key=lambda p: d[np.arange(6), list(p)].sum())
    diff = xn - yn[list(perm)]
    expected = diff / np.linalg.norm(diff, axis=1, keepdims=True) / 6
    assert np.allclose(x.grad.numpy()[0], expected, atol=1e-12)
    with pytest.raises(ValueError, match="equal size"):
        losses.emd_assignment(torch.zeros(1, 3, 3), torch.zeros(1, 4, 3))
    with pytest.raises(ValueError, match="equal size"):
        metrics.emd_exact(np.zeros((3, 3)), np.zeros((4, 3)))


def test_sinkhorn_emd_is_close_to_exact_on_200_points():
    # Tolerance 8%: measured -3% (blur 0.005, scaling 0.9) for such pairs; the bias is about -2 * blur.
    rng = np.random.default_rng(4)
    x = rng.random((200, 3))
    y = rng.random((200, 3)) * 0.8 + 0.1
    exact = metrics.emd_exact(x, y)
    xt = torch.tensor(x, dtype=torch.float32)[None].requires_grad_()
    yt = torch.tensor(np.hstack([y, x]), dtype=torch.float32)[None, :, :3]  # a non-contiguous view
    approx = losses.emd_sinkhorn(xt, yt)
    assert float(approx[0].detach()) == pytest.approx(exact, rel=0.08)
    approx.sum().backward()
    assert torch.isfinite(xt.grad).all() and float(xt.grad.abs().sum()) > 0


def test_emd_approx_is_an_upper_bound_close_to_exact():
    rng = np.random.default_rng(5)
    errors = []
    for k in range(3):
        x = box_surface(512, rng)
        y = box_surface(512, rng, dims=(0.95, 0.37, 0.42)) + rng.normal(0, 0.005, (512, 3))
        exact = metrics.emd_exact(x, y)
        approx = metrics.emd_approx(x, y, leaf_size=128, passes=4, seed=k)
        assert approx >= exact - 1e-12  # it is the cost of a bijection
        errors.append(approx / exact - 1)
        # one block holding everything is the exact assignment
        assert metrics.emd_approx(x, y, leaf_size=512) == pytest.approx(exact, rel=1e-12)
    assert max(errors) < 0.03  # measured 0.1-1.4% at 4 blocks of 128
    assert metrics.emd(x, y, exact_max=100, leaf_size=128, passes=4, seed=2) == pytest.approx(
        metrics.emd_approx(x, y, leaf_size=128, passes=4, seed=2))


def test_emd_approx_improvement_passes_never_increase_the_cost():
    rng = np.random.default_rng(6)
    x, y = box_surface(600, rng), box_surface(600, rng) + 0.02
    costs = [metrics.emd_approx(x, y, leaf_size=64, passes=p, seed=0) for p in range(4)]
    assert all(b <= a + 1e-12 for a, b in zip(costs, costs[1:]))
    assert costs[-1] < costs[0]


# ------------------------------------------------------------------------------------ total loss


def test_completion_loss_combines_the_terms_as_the_paper():
    rng = np.random.default_rng(7)
    t = lambda *s: torch.from_numpy(rng.normal(size=s))  # noqa: E731
    out = CompletionOutput(coarse=t(2, 8, 3), dense=t(2, 32, 3), refined=t(2, 32, 3))
    gt, gt_coarse = t(2, 50, 3), t(2, 8, 3)
    terms = losses.completion_loss(out, gt, gt_coarse, weight=0.25)
    emd = np.mean([metrics.emd_exact(out.coarse[b].numpy(), gt_coarse[b].numpy()) for b in range(2)])
    cd_d = np.mean([metrics.chamfer_l1(out.dense[b].numpy(), gt[b].numpy()) for b in range(2)])
    cd_r = np.mean([metrics.chamfer_l1(out.refined[b].numpy(), gt[b].numpy()) for b in range(2)])
    assert float(terms["emd_coarse"]) == pytest.approx(emd)
    assert float(terms["cd_dense"]) == pytest.approx(cd_d)
    assert float(terms["cd_refined"]) == pytest.approx(cd_r)
    assert float(terms["total"]) == pytest.approx(emd + 0.25 * (cd_d + cd_r))
    no_refiner = CompletionOutput(coarse=out.coarse, dense=out.dense)
    terms = losses.completion_loss(no_refiner, gt, gt_coarse, weight=0.25, chamfer="l2")
    assert "cd_refined" not in terms
    cd2 = np.mean([metrics.chamfer_l2(out.dense[b].numpy(), gt[b].numpy()) for b in range(2)])
    assert float(terms["total"]) == pytest.approx(emd + 0.25 * cd2)
    with pytest.raises(ValueError, match="emd must be"):
        losses.completion_loss(out, gt, gt_coarse, emd="auction")
