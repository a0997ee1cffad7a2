"""Training losses on torch tensors: Chamfer (L1 and L2), EMD (exact assignment and Sinkhorn), and the
paper's total loss. Pure functions; batched (B, N, 3) inputs in the canonical frame; each returns a (B,)
tensor of per-shape values unless stated otherwise. Evaluation versions on numpy are in `vpcnet.metrics`.

Chamfer definitions (docs/design.md "Metrics"), with d(x, Y) = min_{y in Y} ||x - y||_2:

- CD-L1, as in the PCN / VPC-Net code: ``(mean_{x in X} d(x, Y) + mean_{y in Y} d(y, X)) / 2``.
- CD-L2, the paper's equation (its "d_chamfer") with squared distances, made per point as its tables
  ("Mean Chamfer Distance per point"): each of the equation's two sums is divided by the number of points
  it runs over, and the two are added, not halved: ``mean_x d(x, Y)^2 + mean_y d(y, X)^2``.

Nearest neighbours are searched without autograd in row chunks (memory bounded by ``chunk_elems``
distances at a time, whatever N and M), then distances to the found neighbours are recomputed with
autograd, so gradients are those of the min (zero subgradient where a distance is exactly 0).

EMD is the mean Euclidean distance under the optimal bijection (paper Eq. for d_EMD divided by N, as its
tables "per point", and as PCN's ``earth_mover``). Two differentiable versions:

- `emd_assignment` (the default of `completion_loss`): the exact optimal bijection from
  scipy.optimize.linear_sum_assignment on the detached cost matrix, then the mean distance of the
  matched pairs with autograd. Its value *is* the EMD and its gradient the exact (sub)gradient: the
  construction of MSN's auction EMD, with an exact solver in place of the auction. Chosen because on
  CPU it is both exact and the cheapest: forward + backward for a batch of 8 coarse clouds of 256 points
  (cpu preset) takes ~35 ms here, `emd_sinkhorn` ~1.1 s. At Nc = 1024 (paper preset) the assignment
  costs ~80-100 ms per shape; on a GPU use `emd_sinkhorn` there.
- `emd_sinkhorn`: geomloss ``SamplesLoss("sinkhorn", p=1, blur, scaling)``, the debiased Sinkhorn
  divergence with cost ||x - y||, whose value approaches the EMD as blur -> 0 (p=1 so that the value is a
  mean distance, like EMD; p=2 would give half a mean squared distance). It underestimates EMD; measured
  here against exact assignment (mean of 8 pairs; box-surface clouds of unit length against a resized,
  noisy box): blur 0.005 / scaling 0.9: -10% at 256 points (EMD ~0.086), -17% at 1024 points (EMD
  ~0.058); blur 0.002: -7% and -11%, i.e. a fairly constant 0.006-0.010 absolute; uniform-cube pairs of
  200 points (EMD ~0.17): -3 to -4% at blur 0.005. On procedural car surfaces (bench/kernels.py,
  results/bench/kernels.md) the default underestimates more: about -12% at 256 points and -20% at 1024.
  A loss, not a metric: report EMD with `vpcnet.metrics.emd`.
"""
from __future__ import annotations

import numpy as np
import torch

__all__ = [
    "nearest_neighbors",
    "chamfer_l1",
    "chamfer_l2",
    "emd_assignment",
    "emd_sinkhorn",
    "completion_loss",
]

_CHUNK_ELEMS = 1 << 22  # distances held at once by the neighbour search (16 MB in float32)


def _check_pair(x: torch.Tensor, y: torch.Tensor, name: str, same_size: bool = False) -> None:
    if x.dim() != 3 or y.dim() != 3 or x.shape[-1] != y.shape[-1] or x.shape[0] != y.shape[0]:
        raise ValueError(f"{name} expects (B, N, D) and (B, M, D) tensors, got {tuple(x.shape)} and {tuple(y.shape)}")
    if x.shape[1] == 0 or y.shape[1] == 0:
        raise ValueError(f"{name} needs non-empty point sets, got {tuple(x.shape)} and {tuple(y.shape)}")
    if same_size and x.shape[1] != y.shape[1]:
        raise ValueError(f"{name} needs sets of equal size, got {x.shape[1]} and {y.shape[1]} points")


def _sq_dist_rows(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Squared distances (B, n, m) of rows a (B, n, D) to b (B, m, D) as one batched matmul.

    [a, |a|^2, 1] . [-2b, 1, |b|^2] = |a - b|^2; rounding only matters between near-ties, whose distances
    the callers recompute exactly anyway.
    """
    one_a, one_b = torch.ones_like(a[..., :1]), torch.ones_like(b[..., :1])
    a_aug = torch.cat([a, (a * a).sum(-1, keepdim=True), one_a], dim=-1)
    b_aug = torch.cat([-2.0 * b, one_b, (b * b).sum(-1, keepdim=True)], dim=-1)
    return torch.bmm(a_aug, b_aug.transpose(1, 2))


@torch.no_grad()
def _nearest(a: torch.Tensor, b: torch.Tensor, chunk_elems: int) -> torch.Tensor:
    """Index (B, n) into b of the nearest neighbour of each row of a, in chunks of rows of a."""
    bsz, n, _ = a.shape
    rows = max(1, chunk_elems // max(1, bsz * b.shape[1]))
    out = torch.empty(bsz, n, dtype=torch.int64, device=a.device)
    for s in range(0, n, rows):
        # min over the last, contiguous axis: several times faster on CPU than argmin or a strided min
        out[:, s:s + rows] = _sq_dist_rows(a[:, s:s + rows], b).min(2).indices
    return out


@torch.no_grad()
def nearest_neighbors(x: torch.Tensor, y: torch.Tensor, chunk_elems: int = _CHUNK_ELEMS
                      ) -> tuple[torch.Tensor, torch.Tensor]:
    """Index of each point's nearest neighbour in the other set, searched in bounded-memory chunks.

    Args:
        x: (B, N, D); y: (B, M, D).
        chunk_elems: at most this many distances are held at once.

    Returns:
        idx_xy (B, N) int64 into y, idx_yx (B, M) int64 into x.
    """
    _check_pair(x, y, "nearest_neighbors")
    xd, yd = x.detach(), y.detach()
    return _nearest(xd, yd, chunk_elems), _nearest(yd, xd, chunk_elems)


def _gather(points: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    return torch.gather(points, 1, idx.unsqueeze(-1).expand(*idx.shape, points.shape[-1]))


def _nn_distances(x: torch.Tensor, y: torch.Tensor, chunk_elems: int) -> tuple[torch.Tensor, torch.Tensor]:
    idx_xy, idx_yx = nearest_neighbors(x, y, chunk_elems)
    d_xy = torch.linalg.vector_norm(x - _gather(y, idx_xy), dim=-1)  # zero subgradient at distance 0
    d_yx = torch.linalg.vector_norm(y - _gather(x, idx_yx), dim=-1)
    return d_xy, d_yx


def chamfer_l1(x: torch.Tensor, y: torch.Tensor, chunk_elems: int = _CHUNK_ELEMS) -> torch.Tensor:
    """CD-L1 (PCN / VPC-Net code): ``(mean_x d(x, Y) + mean_y d(y, X)) / 2`` per shape.

    Args:
        x: (B, N, 3), y: (B, M, 3) (N and M may differ).

    Returns:
        (B,) differentiable in both inputs.
    """
    _check_pair(x, y, "chamfer_l1")
    d_xy, d_yx = _nn_distances(x, y, chunk_elems)
    return (d_xy.mean(1) + d_yx.mean(1)) / 2


def chamfer_l2(x: torch.Tensor, y: torch.Tensor, chunk_elems: int = _CHUNK_ELEMS) -> torch.Tensor:
    """CD-L2 (paper equation, per point): ``mean_x d(x, Y)^2 + mean_y d(y, X)^2`` per shape, not halved.

    Args:
        x: (B, N, 3), y: (B, M, 3) (N and M may differ).

    Returns:
        (B,) differentiable in both inputs.
    """
    _check_pair(x, y, "chamfer_l2")
    idx_xy, idx_yx = nearest_neighbors(x, y, chunk_elems)
    d_xy = ((x - _gather(y, idx_xy)) ** 2).sum(-1)
    d_yx = ((y - _gather(x, idx_yx)) ** 2).sum(-1)
    return d_xy.mean(1) + d_yx.mean(1)


def emd_assignment(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Exact EMD with its subgradient: mean ||x_i - y_sigma(i)|| under the optimal bijection sigma.

    sigma comes from scipy's linear_sum_assignment on the detached (N, N) distance matrix of each shape
    (O(N^3) worst case; ~3 ms at N = 256, ~90 ms at N = 1024 here), then the matched distances are
    recomputed with autograd.

    Args:
        x, y: (B, N, 3) with the same N.

    Returns:
        (B,) differentiable in both inputs.
    """
    from scipy.optimize import linear_sum_assignment

    _check_pair(x, y, "emd_assignment", same_size=True)
    with torch.no_grad():
        cost = torch.cdist(x.detach().double(), y.detach().double()).cpu().numpy()
    perm = np.empty(cost.shape[:2], dtype=np.int64)
    for i in range(cost.shape[0]):
        rows, cols = linear_sum_assignment(cost[i])
        perm[i, rows] = cols
    matched = _gather(y, torch.from_numpy(perm).to(y.device))
    return torch.linalg.vector_norm(x - matched, dim=-1).mean(1)


def emd_sinkhorn(x: torch.Tensor, y: torch.Tensor, blur: float = 0.005, scaling: float = 0.9) -> torch.Tensor:
    """Sinkhorn approximation of EMD (geomloss, p = 1, debiased), a mean distance like EMD.

    The value is below EMD by about 0.006-0.010 (canonical units) at blur 0.002-0.005 (see the module
    docstring for measured numbers). Cost: log(diameter / blur) / -log(scaling) Sinkhorn iterations on
    dense (B, N, M) matrices, ~55 at the defaults.

    Args:
        x: (B, N, 3), y: (B, M, 3) (uniform weights; N and M may differ).

    Returns:
        (B,) differentiable in both inputs.
    """
    from geomloss import SamplesLoss

    _check_pair(x, y, "emd_sinkhorn")
    loss = SamplesLoss("sinkhorn", p=1, blur=blur, scaling=scaling, backend="tensorized")
    return loss(x.contiguous(), y.contiguous())  # geomloss .view()s its inputs


def completion_loss(output, gt: torch.Tensor, gt_coarse: torch.Tensor, weight: float | torch.Tensor = 1.0,
                    emd: str = "assignment", chamfer: str = "l1") -> dict[str, torch.Tensor]:
    """The paper's loss: EMD(coarse, gt_coarse) + gamma CD(dense, gt) + beta CD(refined, gt), gamma = beta.

    The paper sets gamma = beta and ramps them from 0.01 to 1 over the first 50k steps; that schedule is
    the caller's (pass it as ``weight``). The refined term is dropped when the model has no refiner.

    Args:
        output: a `vpcnet.model.CompletionOutput` (coarse (B, Nc, 3), dense/refined (B, M, 3)).
        gt: (B, G, 3) complete ground truth.
        gt_coarse: (B, Nc, 3) ground truth subsampled to the coarse size (EMD needs equal sizes).
        weight: gamma = beta.
        emd: 'assignment' (`emd_assignment`) or 'sinkhorn' (`emd_sinkhorn`).
        chamfer: 'l1' (`chamfer_l1`, as the PCN/VPC-Net code trains) or 'l2' (`chamfer_l2`).

    Returns:
        dict of scalar batch means: 'total', 'emd_coarse', 'cd_dense', and 'cd_refined' when present.
    """
    emd_fn = {"assignment": emd_assignment, "sinkhorn": emd_sinkhorn}.get(emd)
    cd_fn = {"l1": chamfer_l1, "l2": chamfer_l2}.get(chamfer)
    if emd_fn is None or cd_fn is None:
        raise ValueError(f"emd must be 'assignment' or 'sinkhorn' and chamfer 'l1' or 'l2', got {emd!r}, {chamfer!r}")
    terms = {"emd_coarse": emd_fn(output.coarse, gt_coarse).mean(), "cd_dense": cd_fn(output.dense, gt).mean()}
    total = terms["emd_coarse"] + weight * terms["cd_dense"]
    if output.refined is not None:
        terms["cd_refined"] = cd_fn(output.refined, gt).mean()
        total = total + weight * terms["cd_refined"]
    return {"total": total, **terms}
