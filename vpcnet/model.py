"""VPC-Net (Xia et al., "VPC-Net: Completion of 3D Vehicles from MLS Point Clouds") and its PCN ablation.

Why ~760 lines in one module (for now): the model, the layers TopNet and 3D-EPN share, and the
inference fast path ``VPCNet.infer``; moving the fast path and the shared layers into modules of their
own is planned in issue 15 ("One step of architecture") and not done yet.

All point tensors are in the canonical vehicle frame of docs/design.md (box centre at the origin, x along the
length, y up, car length 1); the network neither knows nor changes the frame, it maps partial clouds in
that frame to completions in the same frame.

Structure (paper widths; `ModelConfig` holds every width, `PRESETS` the paper and CPU sizes):

- Encoder.
  - Spatial transformer (flag ``stn``): T-Net = shared MLP 64-128-1024 (Linear, BN, ReLU on each),
    max-pool, FC 512-256 (Linear, BN, ReLU), Linear 256 -> 9 whose weights and bias start at zero and to
    which the identity is added, so the 3x3 matrix is exactly I at initialisation. Its output really
    transforms the input, ``x' = x @ T`` (row vectors, as PointNet), before feature extraction.
  - Two stacked PointNet layers (as PCN's encoder, which has no BN): shared MLP 128-256 on x', max-pool
    to F1 (256); F1 tiled back onto every point and joined to its 256-wide point feature (512); shared
    MLP 512-1024; max-pool to F2 (1024). ReLU between layers, none after the last layer of each MLP.
  - Point feature enhancement (flag ``pfe``): F3 = [F1, F2] (1280); without it F3 = F2 (1024).
- Decoder: FC 1024-1024-3*Nc (ReLU between) on F3, reshaped to the coarse cloud (B, Nc, 3); folding: each
  coarse point is repeated u*u times and joined to a u x u grid on [-s, s]^2 (s = ``grid_scale``) and to
  F3, [grid (2), coarse point (3), F3] -> shared MLP 512-512-3 (ReLU between), plus the coarse point,
  gives the dense cloud (B, u*u*Nc, 3); dense point ``c*u*u + k`` belongs to coarse point ``c``.
- Refiner (flag ``refiner``; how the paper's section "Refiner" is read here):
  - the valid input points are joined to the dense points and farthest point sampling picks u*u*Nc of
    them (P'_dense). With ``refine_with_input=False`` the refiner works on the dense points alone, the
    variant the paper uses on KITTI "since it would bring this noise into the final completed results".
  - "It first encodes each point into multiple dimensions [64, 128, 1024]": a point-wise MLP
    3-64-128-1024. "We combine the feature with dimensions of 64 and the bottleneck layer with a size
    of 1024": the 1024-wide point features are max-pooled to one global feature per shape (the
    bottleneck of this encoder-decoder, PointNet-segmentation style) and tiled onto every point next to
    its 64-wide feature, 64 + 1024 = 1088 per point. "We then decode it ... [512, 256, 128, 3]": a
    point-wise MLP 1088-512-256-128-3.
  - Normalisation: every layer but the last is Linear, BN, ReLU ("other MLPs are followed by a batch
    normalization layer"; the ReLU, left implicit there, is what makes the stack more than one linear
    map). The last layer is Linear then tanh with no ReLU in between, so offsets lie in (-1, 1) and can
    be negative (the public code puts BN and ReLU before the tanh, so its offsets never are). The
    sentence can also be read as putting a BN right before the tanh; in training that BN would
    standardise each offset channel over the batch (offsets of order 0.6 car lengths from the start,
    and a per-batch mean offset of zero), so it is left out. P_refined = P'_dense + offsets.
  - BN statistics are updated in training mode and the running ones are used in eval mode (standard
    ``nn.BatchNorm1d``); in the T-Net only valid (unpadded) points enter the statistics.

With all flags off the network is PCN (encoder 256 -> 1024 global feature, same decoder). Ablations of the
paper's Table 2: :func:`vpcnet.zoo.config_for` ``(name, preset)`` for name in `MODEL_FLAGS`.

Inputs of any size are batched by padding: ``points`` (B, N, 3) with a (B, N) bool ``mask`` of valid
points (or ``lengths``); padded rows never reach a max-pool (they are set to -inf first), a BN statistic,
or the refiner's FPS. `pad_batch` builds the pair from a list of clouds.

`VPCNet.forward` is the training reference. `VPCNet.infer` is the CPU fast path for eval mode: wherever
a per-shape global feature g is tiled onto every point and concatenated (second PointNet layer, first
folding layer, first layer after the refiner's bottleneck), ``W @ [x; g] = W_x x + W_g g``, so ``W_g g``
is computed once per shape and added as a bias instead of being multiplied for every point; in the
folding layer the grid and coarse-point parts are likewise computed once per grid cell / coarse point.
It gives the forward's numbers to float32 rounding (tests check 1e-5 without FPS and 1e-10 in float64
with it). FPS is discontinuous: where dense points nearly coincide (typical of an untrained model), a
float32 rounding difference of ~1e-8 can flip which of two near-twins is picked, and the refined output
then differs at those points; in float64 such flips do not occur in practice.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
import torch
from torch import nn

from vpcnet.fps import farthest_point_sampling

__all__ = [
    "ModelConfig",
    "PRESETS",
    "MODEL_FLAGS",
    "CompletionOutput",
    "VPCNet",
    "MaskedBatchNorm1d",
    "pad_batch",
    "prepare_points",
]


def _widths(value: Sequence[int], name: str, min_len: int = 1) -> tuple[int, ...]:
    out = tuple(int(v) for v in value)
    if len(out) < min_len or any(v <= 0 for v in out):
        raise ValueError(f"{name} must hold at least {min_len} positive widths, got {value!r}")
    return out


@dataclass(frozen=True)
class ModelConfig:
    """Sizes and switches of one VPC-Net / PCN variant. Widths are output sizes of successive layers.

    Attributes:
        num_coarse: Nc, points of the coarse cloud.
        grid_size: u; the folding grid is u x u, so the dense cloud has u*u*Nc points.
        grid_scale: the grid spans [-grid_scale, grid_scale]^2 (canonical units, car length 1).
        stn, pfe, refiner: the three VPC-Net components; all False is PCN.
        refine_with_input: the refiner samples from input + dense points (True, the paper's ShapeNet
            model) or refines the dense points alone (False, the paper's KITTI setting).
        tnet_mlp, tnet_fc: T-Net shared MLP and FC widths (the 3x3 output layer comes after them).
        pointnet1: first PointNet layer; its last width is F1.
        pointnet2: second PointNet layer; its last width is F2.
        coarse_fc: hidden FC widths of the coarse decoder (the 3*Nc output layer comes after them).
        folding: hidden widths of the folding MLP (the 3-wide output layer comes after them).
        refiner_encoder: point-wise widths up to the refiner's bottleneck; the first is the per-point
            feature joined to the max-pooled last one.
        refiner_decoder: hidden widths after the join (the 3-wide tanh layer comes after them).
        num_output: points of the final output, u*u*Nc; derived (not an argument), kept as a field so
            that it shows in ``repr`` and ``to_dict``.
    """

    num_coarse: int = 1024
    grid_size: int = 4
    grid_scale: float = 0.05
    stn: bool = True
    pfe: bool = True
    refiner: bool = True
    refine_with_input: bool = True
    tnet_mlp: tuple[int, ...] = (64, 128, 1024)
    tnet_fc: tuple[int, ...] = (512, 256)
    pointnet1: tuple[int, ...] = (128, 256)
    pointnet2: tuple[int, ...] = (512, 1024)
    coarse_fc: tuple[int, ...] = (1024, 1024)
    folding: tuple[int, ...] = (512, 512)
    refiner_encoder: tuple[int, ...] = (64, 128, 1024)
    refiner_decoder: tuple[int, ...] = (512, 256, 128)
    num_output: int = field(init=False)

    def __post_init__(self) -> None:
        if int(self.num_coarse) < 1 or int(self.grid_size) < 1:
            raise ValueError(f"num_coarse and grid_size must be >= 1, got {self.num_coarse}, {self.grid_size}")
        if not float(self.grid_scale) > 0:
            raise ValueError(f"grid_scale must be > 0, got {self.grid_scale}")
        for name, min_len in [("tnet_mlp", 1), ("tnet_fc", 0), ("pointnet1", 1), ("pointnet2", 1),
                              ("coarse_fc", 0), ("folding", 0), ("refiner_encoder", 2),
                              ("refiner_decoder", 0)]:
            object.__setattr__(self, name, _widths(getattr(self, name), name, min_len))
        object.__setattr__(self, "num_output", self.num_dense)

    @property
    def num_dense(self) -> int:
        """u*u*Nc: points of the dense and of the refined cloud."""
        return int(self.grid_size) ** 2 * int(self.num_coarse)

    @property
    def feature_dim(self) -> int:
        """Width of F3, the feature the decoder reads: F1 + F2 with PFE, F2 without."""
        return self.pointnet2[-1] + (self.pointnet1[-1] if self.pfe else 0)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping) -> "ModelConfig":
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items() if k != "num_output"})


# The cpu preset keeps every layer of the paper and halves every width; Nc = 256 with u = 2 gives 1024
# output points (the paper: 1024 x 16 = 16,384). grid_scale grows with the spacing of the coarse points,
# which scales as 1/sqrt(Nc): 0.05 * sqrt(1024 / 256) = 0.1. Sized so that a training step of batch 8
# (forward, backward, completion_loss with exact-assignment EMD and CD-L1, Adam) takes about 0.4 s with
# torch.set_num_threads(2) on the project's 2-core machine for inputs of 64-1024 points (~0.6 s for inputs
# of up to 2048 points); quartered widths would take ~0.24 s. 1.8M parameters for vpcnet (paper: 8.9M).
PRESETS: dict[str, ModelConfig] = {
    "paper": ModelConfig(),
    "cpu": ModelConfig(
        num_coarse=256,
        grid_size=2,
        grid_scale=0.1,
        tnet_mlp=(32, 64, 512),
        tnet_fc=(256, 128),
        pointnet1=(64, 128),
        pointnet2=(256, 512),
        coarse_fc=(512, 512),
        folding=(256, 256),
        refiner_encoder=(32, 64, 512),
        refiner_decoder=(256, 128, 64),
    ),
}

MODEL_FLAGS: dict[str, dict[str, bool]] = {
    "vpcnet": {"stn": True, "pfe": True, "refiner": True},
    "pcn": {"stn": False, "pfe": False, "refiner": False},
    "stn": {"stn": True, "pfe": False, "refiner": False},
    "stn_pfe": {"stn": True, "pfe": True, "refiner": False},
}
@dataclass
class CompletionOutput:
    """What `VPCNet.forward` / `VPCNet.infer` return; all in the canonical frame.

    Attributes:
        coarse: (B, Nc, 3) coarse cloud; None for networks without a coarse stage (TopNet, 3D-EPN).
        dense: (B, u*u*Nc, 3) folded dense cloud.
        refined: (B, u*u*Nc, 3) refiner output, None when the refiner is off.
        sampled: (B, u*u*Nc, 3) the refiner's input P'_dense (FPS of input + dense points), so that
            ``refined - sampled`` are the offsets; None when the refiner is off.
        transform: (B, 3, 3) T-Net matrix applied as ``x @ transform``, None without STN.
        field: (B, R, R, R) predicted log(1 + distance field) of a volumetric network (3D-EPN), else None.
    """

    coarse: torch.Tensor | None
    dense: torch.Tensor
    refined: torch.Tensor | None = None
    sampled: torch.Tensor | None = None
    transform: torch.Tensor | None = None
    field: torch.Tensor | None = None

    @property
    def output(self) -> torch.Tensor:
        """The final completion (B, u*u*Nc, 3): ``refined`` when present, else ``dense``."""
        return self.refined if self.refined is not None else self.dense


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


def _masked_max(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Max over points of (B, N, C) features, padded rows (mask False) excluded: (B, C)."""
    # max() rather than amax(): its backward scatters into the arg-max rows instead of comparing the
    # whole (B, N, C) input with the maximum again.
    return x.masked_fill(~mask.unsqueeze(-1), float("-inf")).max(dim=1).values


def _split_first(linear: nn.Linear, sizes: Sequence[int]) -> list[torch.Tensor]:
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
        g = _masked_max(self.mlp(points, mask), mask)
        if self.fc is not None:
            g = self.fc(g)
        return (self.out(g) + self.identity.to(g.dtype)).reshape(-1, 3, 3)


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


# ---------------------------------------------------------------------------------------------- model


class VPCNet(nn.Module):
    """VPC-Net with switchable STN / PFE / refiner (all off: PCN). See the module docstring."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = c = config
        self.tnet = TNet(c.tnet_mlp, c.tnet_fc) if c.stn else None
        f1 = c.pointnet1[-1]
        self.pointnet1 = PointMLP(3, c.pointnet1, bn=False, last_act=False)
        self.pointnet2 = PointMLP(2 * f1, c.pointnet2, bn=False, last_act=False)
        feat = c.feature_dim
        self.coarse_mlp = PointMLP(feat, (*c.coarse_fc, 3 * c.num_coarse), bn=False, last_act=False)
        self.folding = PointMLP(2 + 3 + feat, (*c.folding, 3), bn=False, last_act=False)
        lin = torch.linspace(-c.grid_scale, c.grid_scale, c.grid_size)
        # Cell k of the u x u grid is (lin[k % u], lin[k // u]), the order of PCN's tf.meshgrid + reshape.
        grid = torch.stack([lin.repeat(c.grid_size), lin.repeat_interleave(c.grid_size)], dim=1)
        self.register_buffer("grid", grid, persistent=False)
        if c.refiner:
            enc, dec = c.refiner_encoder, c.refiner_decoder
            self.refiner_encoder = PointMLP(3, enc, bn=True, last_act=True)
            self.refiner_decoder = PointMLP(enc[0] + enc[-1], dec, bn=True, last_act=True) if dec else None
            self.refiner_out = nn.Linear(dec[-1] if dec else enc[0] + enc[-1], 3)
            # Offsets start at exactly zero, so the refiner begins as the identity on the sampled points
            # and learns corrections; with PyTorch's default init the tanh starts with offsets of about
            # +-0.2 car lengths, and in a CPU-sized training run the refined cloud stayed worse than the
            # dense one it refines. Gradients still flow (tanh'(0) = 1), and offsets can be negative.
            nn.init.zeros_(self.refiner_out.weight)
            nn.init.zeros_(self.refiner_out.bias)
        else:
            self.refiner_encoder = self.refiner_decoder = self.refiner_out = None

    # ------------------------------------------------------------------------------------ inputs

    def _prepare(self, points: torch.Tensor, mask: torch.Tensor | None,
                 lengths: torch.Tensor | Sequence[int] | None) -> tuple[torch.Tensor, torch.Tensor]:
        return prepare_points(points, mask, lengths, self.grid)

    # ----------------------------------------------------------------------------------- forward

    def forward(self, points: torch.Tensor, mask: torch.Tensor | None = None,
                lengths: torch.Tensor | Sequence[int] | None = None) -> CompletionOutput:
        """Complete a batch of partial clouds (training reference path).

        Args:
            points: (B, N, 3) canonical-frame coordinates, padded rows arbitrary.
            mask: optional (B, N) bool, True for valid rows (default: all valid).
            lengths: optional (B,) valid counts (rows 0..len-1 valid), instead of ``mask``.

        Returns:
            `CompletionOutput` with coarse (B, Nc, 3), dense and refined (B, u*u*Nc, 3).

        Raises:
            ValueError: bad shapes, NaN/inf in valid rows, or a cloud without valid points.
        """
        points, mask = self._prepare(points, mask, lengths)
        x, transform = self._align(points, mask)
        f1_points = self.pointnet1(x)
        f1 = _masked_max(f1_points, mask)
        h = torch.cat([f1_points, f1.unsqueeze(1).expand_as(f1_points)], dim=-1)
        f2 = _masked_max(self.pointnet2(h), mask)
        feature = torch.cat([f1, f2], dim=-1) if self.config.pfe else f2
        coarse = self.coarse_mlp(feature).reshape(-1, self.config.num_coarse, 3)
        dense = self._fold(coarse, feature)
        refined = sampled = None
        if self.config.refiner:
            sampled = self._refiner_input(dense, points, mask)
            refined = sampled + self._offsets(sampled)
        return CompletionOutput(coarse=coarse, dense=dense, refined=refined, sampled=sampled, transform=transform)

    def _align(self, points: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        if self.tnet is None:
            return points, None
        transform = self.tnet(points, mask)
        return torch.bmm(points, transform), transform

    def _fold(self, coarse: torch.Tensor, feature: torch.Tensor) -> torch.Tensor:
        b, nc, _ = coarse.shape
        uu = self.grid.shape[0]
        centres = coarse.unsqueeze(2).expand(b, nc, uu, 3)
        feat = torch.cat([
            self.grid.expand(b, nc, uu, 2),
            centres,
            feature[:, None, None, :].expand(b, nc, uu, feature.shape[-1]),
        ], dim=-1).reshape(b, nc * uu, -1)
        return self.folding(feat) + centres.reshape(b, nc * uu, 3)

    def _refiner_input(self, dense: torch.Tensor, points: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """P'_dense (B, M, 3): FPS of M = u*u*Nc points from [valid input points, dense points]."""
        if not self.config.refine_with_input:
            return dense
        b, n, _ = points.shape
        m = dense.shape[1]
        merged = torch.cat([points, dense], dim=1)  # (B, N + M, 3)
        valid = torch.cat([mask, torch.ones(b, m, dtype=torch.bool, device=mask.device)], dim=1)
        merged_np = merged.detach().cpu().numpy()
        valid_np = valid.cpu().numpy()
        index = np.empty((b, m), dtype=np.int64)
        for i in range(b):
            rows = np.flatnonzero(valid_np[i])
            index[i] = rows[farthest_point_sampling(merged_np[i, rows], m)]
        index_t = torch.from_numpy(index).to(merged.device)
        return torch.gather(merged, 1, index_t.unsqueeze(-1).expand(b, m, 3))

    def _offsets(self, sampled: torch.Tensor) -> torch.Tensor:
        enc = self.refiner_encoder
        local = enc.post(0, enc.linears[0](sampled))
        g = enc(local, start=1).max(dim=1).values  # (B, C_bottleneck): the refiner's global feature
        h = torch.cat([local, g.unsqueeze(1).expand(-1, local.shape[1], -1)], dim=-1)
        if self.refiner_decoder is not None:
            h = self.refiner_decoder(h)
        return torch.tanh(self.refiner_out(h))

    def loss(self, output: CompletionOutput, gt: torch.Tensor, gt_coarse: torch.Tensor,
             weight: float | torch.Tensor = 1.0, emd: str = "assignment") -> dict[str, torch.Tensor]:
        """The training loss of the paper, :func:`vpcnet.losses.completion_loss`."""
        from .losses import completion_loss

        return completion_loss(output, gt, gt_coarse, weight=weight, emd=emd)

    # -------------------------------------------------------------------------------- fast path

    @torch.no_grad()
    def infer(self, points: torch.Tensor, mask: torch.Tensor | None = None,
              lengths: torch.Tensor | Sequence[int] | None = None) -> CompletionOutput:
        """Eval-mode completion with the per-shape global terms factored out; same numbers as `forward`.

        Each Linear that reads [per-point x, tiled global g] is evaluated as ``x @ W_x.T + (g @ W_g.T +
        b)``, the bracket once per shape (B rows instead of B*M). In the first folding layer the grid
        term is computed once per grid cell and the coarse-point term once per coarse point. Arguments and
        result as `forward`; no autograd. Beyond that, for speed on CPU (measured in bench/inference.py):

        - eval-mode BN is folded into the Linear before it (``W' = s W``, ``b' = s (b - mean) + beta``,
          ``s = gamma / sqrt(var + eps)``); the folded weights are cached until a parameter or buffer
          changes (identity and version of each tensor);
        - the encoder runs on the valid points only (padded rows are packed out, not computed and
          masked), so a batch of mixed sizes costs what its points cost;
        - every point-wise MLP runs in chunks of ~4 MB of activations (1-2 thousand rows) through buffers
          reused across chunks (``addmm`` / ``mm`` with ``out=``, in-place ReLU / tanh), so no (B, M, 1024)
          activation is ever materialised, and a max-pool after a layer is taken on the chunk while it
          is in cache, with the layer's bias (and ReLU) applied after the max: exact, as both are
          monotone (and a BN scale of either sign is already folded into the weights).

        Results equal `forward` to float32 rounding (summation order only; FPS near-ties aside, see the
        module docstring).

        Raises:
            RuntimeError: in training mode (BN would use batch statistics; call ``model.eval()``).
        """
        if self.training:
            raise RuntimeError("VPCNet.infer is the eval-mode fast path; call model.eval() first")
        c = self.config
        points, mask = self._prepare(points, mask, lengths)
        b, n, _ = points.shape

        # ---- folded weights: (W'^T, b', relu?) per layer, cached on the identity, storage and version of
        # every parameter and buffer (read from the modules' own dicts: walking self.parameters() costs
        # more than a small call's arithmetic); the cache keeps the source tensors alive, so a storage
        # address cannot be reused while it is held.
        cache = self.__dict__.get("_infer_cache")
        if cache is not None:
            for d, name, t, ptr, ver in cache["sources"]:
                x = d.get(name)
                if x is not t or x._version != ver or x.data_ptr() != ptr:
                    cache = None
                    break
        if cache is None:
            sources = [(d, name, t, t.data_ptr(), t._version) for mod in self.modules()
                       for d in (mod._parameters, mod._buffers) for name, t in d.items() if t is not None]

            def fold(mlp: PointMLP, i: int) -> tuple[torch.Tensor, torch.Tensor]:
                lin, norm = mlp.linears[i], mlp.norms[i]
                w, bias = lin.weight, lin.bias
                if isinstance(norm, nn.BatchNorm1d):
                    s = torch.rsqrt(norm.running_var + norm.eps)
                    if norm.weight is not None:
                        s = s * norm.weight
                    bias = (bias - norm.running_mean) * s
                    if norm.bias is not None:
                        bias = bias + norm.bias
                    w = w * s[:, None]
                return w, bias

            def layers(mlp: PointMLP | None, start: int = 0) -> list:
                if mlp is None:
                    return []
                return [(w.t().contiguous(), bias, mlp.has_act[i])
                        for i in range(start, len(mlp.linears)) for w, bias in [fold(mlp, i)]]

            def split(mlp: PointMLP, sizes: Sequence[int]) -> tuple:
                w, bias = fold(mlp, 0)
                return (*[p.t().contiguous() for p in torch.split(w, list(sizes), dim=1)], bias, mlp.has_act[0])

            f1w, featw = c.pointnet1[-1], c.feature_dim
            fw = {"pn1": layers(self.pointnet1), "pn2_0": split(self.pointnet2, [f1w, f1w]),
                  "pn2": layers(self.pointnet2, 1), "coarse": layers(self.coarse_mlp),
                  "fold_0": split(self.folding, [2, 3, featw]), "fold": layers(self.folding, 1)}
            fw["grid_term"] = self.grid @ fw["fold_0"][0]  # (u*u, H): the grid's part of the first layer
            if self.tnet is not None:
                fw["tnet"] = layers(self.tnet.mlp)
                fw["tnet_fc"] = layers(self.tnet.fc)
                fw["tnet_out"] = (self.tnet.out.weight.t().contiguous(), self.tnet.out.bias + self.tnet.identity.to(points.dtype))
            if c.refiner:
                enc = self.refiner_encoder
                fw["ref_enc"] = layers(enc)
                head = [(self.refiner_out.weight.t().contiguous(), self.refiner_out.bias, False)]
                e0, e1 = c.refiner_encoder[0], c.refiner_encoder[-1]
                if self.refiner_decoder is not None:
                    fw["ref_0"] = split(self.refiner_decoder, [e0, e1])
                    fw["ref"] = layers(self.refiner_decoder, 1) + head
                else:
                    w_l, w_g = torch.split(self.refiner_out.weight, [e0, e1], dim=1)
                    fw["ref_0"] = (w_l.t().contiguous(), w_g.t().contiguous(), self.refiner_out.bias, False)
                    fw["ref"] = []
            cache = {"sources": sources, "w": fw}
            self.__dict__["_infer_cache"] = cache
        fw = cache["w"]

        # ---- chunked point-wise MLPs over rows grouped in segments (one segment = one cloud)
        widest = max([*c.tnet_mlp, *c.pointnet1, *c.pointnet2, *c.folding, *c.refiner_encoder,
                      *c.refiner_decoder])
        uu = self.grid.shape[0]
        # About 1M floats (4 MB) per activation buffer: measured here, chunks of 512-4096 rows run the
        # matmuls within 10% of each other and 2-4x faster than whole (B, 16384, C) tensors, whose fresh
        # allocations and DRAM passes dominated; larger chunks mean fewer ops, smaller ones more cache hits.
        rows = max(512, (1 << 20) // widest)
        rows = -(-rows // uu) * uu  # a multiple of u*u, so that folding chunks hold whole coarse points

        def chunks(seg_lengths: Sequence[int]) -> list:
            """(r0, r1, parts, equal): rows r0:r1 hold parts (segment, a, e) of consecutive segments;
            ``equal`` when all parts have the same length (then they are handled as one view)."""
            out, parts, r0, pos = [], [], 0, 0

            def close(r1):
                out.append((r0, r1, parts, len({e - a for _, a, e in parts}) == 1))

            for s, length in enumerate(seg_lengths):
                a, e = pos, pos + length
                while a < e:
                    take = min(e - a, r0 + rows - a)
                    parts.append((s, a, a + take))
                    a += take
                    if a - r0 == rows:
                        close(a)
                        parts, r0 = [], a
                pos = e
            if parts:
                close(pos)
            return out

        def add_seg(h, r0, parts, equal, term):
            """h (rows, C) += term[segment of the row] (term (S, C))."""
            if equal:
                s0, s1 = parts[0][0], parts[-1][0] + 1
                h.view(s1 - s0, -1, h.shape[1]).add_(term[s0:s1, None])
            else:
                for s, a, e in parts:
                    h[a - r0:e - r0].add_(term[s])
            return h

        def max_seg(acc, h, r0, parts, equal):
            """acc[segment] = max(acc[segment], max over the segment's rows of h)."""
            if equal:
                s0, s1 = parts[0][0], parts[-1][0] + 1
                torch.maximum(acc[s0:s1], h.view(s1 - s0, -1, h.shape[1]).amax(1), out=acc[s0:s1])
            else:
                for s, a, e in parts:
                    torch.maximum(acc[s], h[a - r0:e - r0].amax(0), out=acc[s])

        def run(ch, n_seg, first, width0, act0, rest, *, reduce=False, out=None, post=None):
            """Layer 0 (``first(r0, r1, parts, equal, buf)`` writes its pre-activation into buf and returns
            it), its ReLU when ``act0``, then the layers ``rest`` [(W'^T, b', relu?)], chunk by chunk.
            reduce: return the per-segment max of the last layer (its bias and ReLU applied after the
            max); else the last layer's rows go to ``out`` (R, C), then ``post(r0, r1, y)``."""
            n_max = max(r1 - r0 for r0, r1, _, _ in ch)
            widths = [width0, *[w.shape[1] for w, _, _ in rest]]
            bufs = [points.new_empty(n_max, w) for w in (widths if reduce else widths[:-1])]
            acc = points.new_full((n_seg, widths[-1]), float("-inf")) if reduce else None
            for r0, r1, parts, equal in ch:
                m = r1 - r0
                h = first(r0, r1, parts, equal, bufs[0][:m] if (reduce or rest) else out[r0:r1])
                if act0:
                    h.relu_()
                for j, (w, bias, act) in enumerate(rest):
                    if j == len(rest) - 1 and reduce:
                        h = torch.mm(h, w, out=bufs[j + 1][:m])
                    else:
                        h = torch.addmm(bias, h, w, out=out[r0:r1] if j == len(rest) - 1 else bufs[j + 1][:m])
                        if act:
                            h.relu_()
                if reduce:
                    max_seg(acc, h, r0, parts, equal)
                elif post is not None:
                    post(r0, r1, h)
            if reduce and rest:
                _, bias, act = rest[-1]
                acc += bias
                if act:
                    acc.relu_()
            return acc if reduce else out

        def dense_mlp(x, layer_list):
            for w, bias, act in layer_list:
                x = torch.addmm(bias, x, w)
                if act:
                    x.relu_()
            return x

        # ---- encoder on the valid points only
        counts = mask.sum(1).tolist()
        xs = points.reshape(b * n, 3) if all(k == n for k in counts) else points[mask]
        ch = chunks(counts)
        starts = np.concatenate([[0], np.cumsum(counts)]).tolist()
        transform = None
        if self.tnet is not None:
            (w0, b0, a0), *rest = fw["tnet"]
            g = run(ch, b, lambda r0, r1, p, e, buf: torch.addmm(b0, xs[r0:r1], w0, out=buf), w0.shape[1], a0,
                    rest, reduce=True)
            transform = torch.addmm(fw["tnet_out"][1], dense_mlp(g, fw["tnet_fc"]), fw["tnet_out"][0]).reshape(-1, 3, 3)
            if len(set(counts)) == 1:
                xs = torch.bmm(xs.view(b, -1, 3), transform).reshape(-1, 3)
            else:
                xt = torch.empty_like(xs)
                for i in range(b):
                    torch.mm(xs[starts[i]:starts[i + 1]], transform[i], out=xt[starts[i]:starts[i + 1]])
                xs = xt
        (w0, b0, a0), *rest = fw["pn1"]
        f1_points = run(ch, b, lambda r0, r1, p, e, buf: torch.addmm(b0, xs[r0:r1], w0, out=buf), w0.shape[1],
                        a0, rest, out=xs.new_empty(xs.shape[0], c.pointnet1[-1]))
        f1 = points.new_full((b, f1_points.shape[1]), float("-inf"))
        for r0, r1, parts, equal in ch:
            max_seg(f1, f1_points[r0:r1], r0, parts, equal)
        w_p, w_g, b2, a2 = fw["pn2_0"]
        g_term = torch.addmm(b2, f1, w_g)
        f2 = run(ch, b, lambda r0, r1, p, e, buf: add_seg(torch.mm(f1_points[r0:r1], w_p, out=buf), r0, p, e, g_term),
                 w_p.shape[1], a2, fw["pn2"], reduce=True)
        feature = torch.cat([f1, f2], dim=-1) if c.pfe else f2
        nc = c.num_coarse
        coarse = dense_mlp(feature, fw["coarse"]).reshape(b, nc, 3)

        # ---- folding, chunked over the B * Nc * u*u dense rows
        w_grid, w_pt, w_feat, bf, af = fw["fold_0"]
        m_dense = nc * uu
        pt_term = torch.mm(coarse.reshape(b * nc, 3), w_pt)
        pt_term.view(b, nc, -1).add_(torch.addmm(bf, feature, w_feat)[:, None])
        grid_term = fw["grid_term"]
        coarse_rows = coarse.reshape(b * nc, 1, 3)

        def fold_first(r0, r1, p, e, buf):
            q0, q1 = r0 // uu, r1 // uu
            torch.add(pt_term[q0:q1, None, :], grid_term[None], out=buf.view(q1 - q0, uu, -1))
            return buf

        ch_dense = chunks([m_dense] * b)
        dense = run(ch_dense, b, fold_first, grid_term.shape[1], af, fw["fold"], out=points.new_empty(b * m_dense, 3),
                    post=lambda r0, r1, y: y.view(-1, uu, 3).add_(coarse_rows[r0 // uu:r1 // uu])).view(b, m_dense, 3)

        refined = sampled = None
        if c.refiner:
            sampled = self._refiner_input(dense, points, mask)
            s_rows = sampled.reshape(b * m_dense, 3)
            refined = points.new_empty(b * m_dense, 3)
            (w0, b0, a0), *rest = fw["ref_enc"]
            w_l, w_g, b3, a3 = fw["ref_0"]
            # Both passes (bottleneck max-pool, then the decoder) on a group of shapes at a time, so that
            # the per-point 'local' features are reused while they are still in cache.
            k = max(1, rows // m_dense)
            local = points.new_empty(min(b, k) * m_dense, w0.shape[1])
            for s0 in range(0, b, k):
                s1 = min(b, s0 + k)
                src, dst = s_rows[s0 * m_dense:s1 * m_dense], refined[s0 * m_dense:s1 * m_dense]
                ch_g = chunks([m_dense] * (s1 - s0))
                g = run(ch_g, s1 - s0, lambda r0, r1, p, e, buf: torch.addmm(b0, src[r0:r1], w0, out=local[r0:r1]),
                        w0.shape[1], a0, rest, reduce=True)
                g_term = torch.addmm(b3, g, w_g)
                run(ch_g, s1 - s0,
                    lambda r0, r1, p, e, buf: add_seg(torch.mm(local[r0:r1], w_l, out=buf), r0, p, e, g_term),
                    w_l.shape[1], a3, fw["ref"], out=dst, post=lambda r0, r1, y: y.tanh_().add_(src[r0:r1]))
            refined = refined.view(b, m_dense, 3)
        return CompletionOutput(coarse=coarse, dense=dense, refined=refined, sampled=sampled, transform=transform)


# ---------------------------------------------------------------------------------------- batching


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
