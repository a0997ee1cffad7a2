"""Layers and batching shared by the completion networks (`vpcnet.model`, `vpcnet.topnet`, `vpcnet.epn3d`).

- `MaskedBatchNorm1d`: BatchNorm1d over (..., C) features whose training statistics skip padded rows.
- `PointMLP`: a shared MLP (Linear, optional masked BN, ReLU per layer) on the last axis.
- `TNet`: PointNet's spatial transformer, (B, N, 3) -> (B, 3, 3), the identity at initialisation.
- `masked_max`: max-pool over the valid points of a padded batch.
- `split_first`: the column blocks of a Linear weight that reads a concatenated input.
- `widths`: validation of a tuple of layer widths (the network configurations use it).
- `prepare_points` and `pad_batch`: the padded-batch convention of every network, (B, N, 3) points with
  a (B, N) bool mask of valid rows; `prepare_points` checks a batch the same way for all of them.

All point tensors are in the canonical vehicle frame of docs/design.md; nothing here knows the frame.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from torch import nn

__all__ = [
    "MaskedBatchNorm1d",
    "PointMLP",
    "TNet",
    "masked_max",
    "split_first",
    "widths",
    "prepare_points",
    "pad_batch",
]


def widths(value: Sequence[int], name: str, min_len: int = 1) -> tuple[int, ...]:
    """``value`` as a tuple of ints, checked: at least ``min_len`` widths, all positive.

    Raises:
        ValueError: naming the field ``name``.
    """
    out = tuple(int(v) for v in value)
    if len(out) < min_len or any(v <= 0 for v in out):
        raise ValueError(f"{name} must hold at least {min_len} positive widths, got {value!r}")
    return out


# --------------------------------------------------------------------------------------------- layers


class MaskedBatchNorm1d(nn.BatchNorm1d):
    """BatchNorm over the last axis of (..., C) features whose training statistics skip masked rows.

    ``mask`` (same shape as the leading axes) marks valid rows. In training mode the batch mean/variance
    and the running-statistics update use the valid rows only; padded rows are normalised with the same
    statistics (their values are never used). In eval mode it is the plain per-channel affine map.
    """

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:  # type: ignore[override]
        c = x.shape[-1]
        if mask is None or not self.training or bool(mask.all()):
            return super().forward(x.reshape(-1, c)).reshape(x.shape)
        valid = x[mask]
        if valid.shape[0] < 2:
            raise ValueError("batch norm in training mode needs at least 2 valid points in the batch")
        mean = valid.mean(0)
        var = valid.var(0, unbiased=False)
        with torch.no_grad():  # the update nn.BatchNorm1d makes, on the valid rows
            self.num_batches_tracked.add_(1)
            m = self.momentum if self.momentum is not None else 1.0 / float(self.num_batches_tracked)
            n = valid.shape[0]
            self.running_mean.mul_(1 - m).add_(m * mean)
            self.running_var.mul_(1 - m).add_(m * var * n / (n - 1))
        return (x - mean) * torch.rsqrt(var + self.eps) * self.weight + self.bias


class PointMLP(nn.Module):
    """A stack of Linear layers applied on the last axis of (..., C_in) features (a shared MLP).

    Each layer is Linear, then BN (optional, masked), then ReLU; ``last_act=False`` leaves the last
    layer linear (no BN, no ReLU), as PCN's ``mlp_conv``.
    """

    def __init__(self, in_dim: int, widths: Sequence[int], *, bn: bool, last_act: bool) -> None:
        super().__init__()
        dims = [in_dim, *widths]
        self.linears = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))
        n = len(widths)
        self.has_act = [i < n - 1 or last_act for i in range(n)]
        self.norms = nn.ModuleList(
            MaskedBatchNorm1d(b) if (bn and act) else nn.Identity() for b, act in zip(widths, self.has_act)
        )

    def post(self, i: int, h: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """BN and ReLU of layer ``i`` on its Linear output ``h``."""
        if not self.has_act[i]:
            return h
        norm = self.norms[i]
        if isinstance(norm, MaskedBatchNorm1d):
            h = norm(h, mask)
        return torch.relu(h)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None, start: int = 0) -> torch.Tensor:
        """Apply layers ``start..`` to ``x`` (..., C); ``mask`` (leading shape) for the BN statistics."""
        for i in range(start, len(self.linears)):
            x = self.post(i, self.linears[i](x), mask)
        return x


def masked_max(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Max over points of (B, N, C) features, padded rows (mask False) excluded: (B, C)."""
    # max() rather than amax(): its backward scatters into the arg-max rows instead of comparing the
    # whole (B, N, C) input with the maximum again.
    return x.masked_fill(~mask.unsqueeze(-1), float("-inf")).max(dim=1).values


def split_first(linear: nn.Linear, sizes: Sequence[int]) -> list[torch.Tensor]:
    """Column blocks of a Linear weight (out, sum(sizes)) matching a concatenated input."""
    return list(torch.split(linear.weight, list(sizes), dim=1))


class TNet(nn.Module):
    """T-Net: (B, N, 3) points -> (B, 3, 3) matrix, exactly the identity at initialisation."""

    def __init__(self, mlp: Sequence[int], fc: Sequence[int]) -> None:
        super().__init__()
        self.mlp = PointMLP(3, mlp, bn=True, last_act=True)
        self.fc = PointMLP(mlp[-1], fc, bn=True, last_act=True) if fc else None
        self.out = nn.Linear(fc[-1] if fc else mlp[-1], 9)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        self.register_buffer("identity", torch.eye(3).reshape(9), persistent=False)

    def forward(self, points: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        g = masked_max(self.mlp(points, mask), mask)
        if self.fc is not None:
            g = self.fc(g)
        return (self.out(g) + self.identity.to(g.dtype)).reshape(-1, 3, 3)


# ---------------------------------------------------------------------------------------- batching


def prepare_points(points: torch.Tensor, mask: torch.Tensor | None, lengths: torch.Tensor | Sequence[int] | None,
                   like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Validate (B, N, 3) points and build the (B, N) mask; padded rows are zeroed.

    The points are moved to the device and dtype of ``like`` (a tensor of the model). Every network
    of the project checks its input here, so all of them refuse the same bad batches.
    """
    if not isinstance(points, torch.Tensor):
        raise TypeError(f"points must be a torch.Tensor (B, N, 3), got {type(points).__name__}; "
                        "see pad_batch for lists of arrays")
    if points.dim() != 3 or points.shape[-1] != 3:
        raise ValueError(f"points must have shape (B, N, 3), got {tuple(points.shape)}")
    b, n, _ = points.shape
    if b == 0:
        raise ValueError("empty batch: points has B = 0 clouds")
    if mask is not None and lengths is not None:
        raise ValueError("give mask or lengths, not both")
    if lengths is not None:
        lengths = torch.as_tensor(lengths, device=points.device)
        if lengths.shape != (b,):
            raise ValueError(f"lengths must have shape ({b},), got {tuple(lengths.shape)}")
        if bool((lengths > n).any()) or bool((lengths < 0).any()):
            raise ValueError(f"lengths must lie in 0..{n}, got {lengths.tolist()}")
        mask = torch.arange(n, device=points.device)[None, :] < lengths[:, None]
    elif mask is None:
        mask = torch.ones(b, n, dtype=torch.bool, device=points.device)
    else:
        if mask.shape != (b, n):
            raise ValueError(f"mask must have shape ({b}, {n}), got {tuple(mask.shape)}")
        mask = mask.to(device=points.device, dtype=torch.bool)
    counts = mask.sum(1)
    if bool((counts == 0).any()):
        empty = torch.nonzero(counts == 0).flatten().tolist()
        raise ValueError(f"cloud(s) {empty} of the batch have no valid points; a completion needs at least one")
    points = points.to(device=like.device, dtype=like.dtype)
    mask = mask.to(like.device)
    bad = mask & ~torch.isfinite(points).all(-1)
    if bool(bad.any()):
        which = torch.nonzero(bad.any(1)).flatten().tolist()
        raise ValueError(f"cloud(s) {which} of the batch hold NaN or inf coordinates")
    points = points.masked_fill(~mask.unsqueeze(-1), 0.0)
    return points, mask


def pad_batch(clouds: Sequence[np.ndarray | torch.Tensor], dtype: torch.dtype = torch.float32
              ) -> tuple[torch.Tensor, torch.Tensor]:
    """Stack clouds of different sizes into a padded batch.

    Args:
        clouds: B arrays or tensors of shape (N_i, 3) (N_i may be 0; the model rejects such a cloud).

    Returns:
        points (B, N_max, 3) with zeros in padded rows, and mask (B, N_max) bool, True for valid rows.
    """
    if len(clouds) == 0:
        raise ValueError("pad_batch needs at least one cloud")
    arrays = []
    for i, cloud in enumerate(clouds):
        t = cloud.detach().cpu() if isinstance(cloud, torch.Tensor) else torch.from_numpy(np.asarray(cloud))
        if t.dim() != 2 or t.shape[1] != 3:
            raise ValueError(f"cloud {i} must have shape (N, 3), got {tuple(t.shape)}")
        arrays.append(t.to(dtype))
    n_max = max(a.shape[0] for a in arrays)
    points = torch.zeros(len(arrays), n_max, 3, dtype=dtype)
    mask = torch.zeros(len(arrays), n_max, dtype=torch.bool)
    for i, a in enumerate(arrays):
        points[i, : a.shape[0]] = a
        mask[i, : a.shape[0]] = True
    return points, mask
