"""VPC-Net (Xia et al., "VPC-Net: Completion of 3D Vehicles from MLS Point Clouds") and its PCN ablation.

The layers it shares with TopNet and 3D-EPN (`PointMLP`, `MaskedBatchNorm1d`, `TNet`, `masked_max`) and
the padded-batch helpers (`prepare_points`, `pad_batch`) live in :mod:`vpcnet.layers` and are re-exported
here; the eval-mode fast path behind `VPCNet.infer` lives in :mod:`vpcnet.infer`.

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
    ``merge="thin"`` (not the paper's; ``"fps"`` is) first drops the dense points that the input covers
    (within two dense spacings of a valid input point, :func:`covered_dense`), so that where the surface
    was seen the input replaces the prediction instead of lying beside it as a second layer. FPS spreads
    its picks evenly over the support of what it samples, so a second layer a little off the seen surface
    draws picks from the unseen side; after thinning the support is one layer and the picks follow area.
    ``merge="swap"`` (not the paper's either) keeps the dense cloud's density instead of FPS's: the dense
    points the input covers are swapped one for one for input points (FPS of the input to that count,
    :func:`swap_indices`), and every other dense point is kept, so each part of the car keeps as many
    points as the network predicted there and the seen side does not draw picks from the rest.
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

`VPCNet.forward` is the training reference. `VPCNet.infer` is the CPU fast path for eval mode
(:mod:`vpcnet.infer`): wherever a per-shape global feature g is tiled onto every point and concatenated
(second PointNet layer, first folding layer, first layer after the refiner's bottleneck),
``W @ [x; g] = W_x x + W_g g``, so ``W_g g`` is computed once per shape and added as a bias instead of
being multiplied for every point; in the folding layer the grid and coarse-point parts are likewise
computed once per grid cell / coarse point.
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

from .fps import farthest_point_sampling
from .infer import fast_forward
from .layers import MaskedBatchNorm1d, PointMLP, TNet, masked_max, pad_batch, prepare_points, widths

__all__ = [
    "ModelConfig",
    "PRESETS",
    "MODEL_FLAGS",
    "CompletionOutput",
    "VPCNet",
    # re-exported from vpcnet.layers, where they live, for the callers that import them from here
    "MaskedBatchNorm1d",
    "pad_batch",
    "prepare_points",
]


MERGES = ("fps", "thin", "swap")  # ModelConfig.merge: how the refiner merges input and dense points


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
        merge: how input and dense points are merged before FPS: ``"fps"`` (all of both, the paper),
            ``"thin"`` (the input replaces the dense points it covers) or ``"swap"`` (no FPS over the
            merge: each covered dense point is swapped for an input point); see the module docstring.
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
    merge: str = "fps"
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
        if self.merge not in MERGES:
            raise ValueError(f"merge must be one of {', '.join(MERGES)}, got {self.merge!r}")
        for name, min_len in [("tnet_mlp", 1), ("tnet_fc", 0), ("pointnet1", 1), ("pointnet2", 1),
                              ("coarse_fc", 0), ("folding", 0), ("refiner_encoder", 2),
                              ("refiner_decoder", 0)]:
            object.__setattr__(self, name, widths(getattr(self, name), name, min_len))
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


# ---------------------------------------------------------------------------------------------- model


THIN_RADIUS = 2.0  # dense points within this many dense spacings of an input point are covered by it


def covered_dense(points: np.ndarray, dense: np.ndarray, keep_at_least: int = 0) -> np.ndarray:
    """Indices into ``dense`` (M, 3) of the points that the input ``points`` (N, 3) cover in the ``"thin"``
    merge: those closer to an input point than `THIN_RADIUS` times the dense cloud's spacing (the median
    distance of a dense point to its nearest dense neighbour). The radius spans a predicted surface a little
    off the seen one, which would otherwise be a second layer. At most ``N + M - keep_at_least`` are
    returned (the ones nearest to the input), so that at least ``keep_at_least`` points remain to sample.
    Sorted ascending."""
    from scipy.spatial import cKDTree

    if len(points) == 0 or len(dense) < 2:
        return np.empty(0, dtype=np.int64)
    spacing = float(np.median(cKDTree(dense).query(dense, k=2)[0][:, 1]))
    dist = cKDTree(points).query(dense, k=1)[0]
    order = np.argsort(dist, kind="stable")
    n_covered = int((dist < THIN_RADIUS * spacing).sum())
    n_covered = max(0, min(n_covered, len(points) + len(dense) - keep_at_least))
    return np.sort(order[:n_covered]).astype(np.int64)


def swap_indices(points: np.ndarray, dense: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The ``"swap"`` merge: which input and dense points make the refiner's M = len(dense) points.

    Args:
        points: (N, 3) valid input points; dense: (M, 3) dense points, the same frame.

    Returns:
        (input indices (k,), dense indices (M - k,)), int64: the n_c dense points the input covers
        (:func:`covered_dense`) are dropped and k = min(n_c, N) input points picked by FPS take their
        place; when the input has fewer points than that, FPS of the covered dense points fills the rest.
    """
    m = len(dense)
    covered = covered_dense(points, dense)
    kept = np.setdiff1d(np.arange(m), covered)
    k = min(len(covered), len(points))
    picked = farthest_point_sampling(points, k) if k else np.empty(0, dtype=np.int64)
    rest = len(covered) - k
    refill = covered[farthest_point_sampling(dense[covered], rest)] if rest else np.empty(0, dtype=np.int64)
    return picked.astype(np.int64), np.concatenate([kept, refill]).astype(np.int64)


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
        f1 = masked_max(f1_points, mask)
        h = torch.cat([f1_points, f1.unsqueeze(1).expand_as(f1_points)], dim=-1)
        f2 = masked_max(self.pointnet2(h), mask)
        feature = torch.cat([f1, f2], dim=-1) if self.config.pfe else f2
        coarse = self.coarse_mlp(feature).reshape(-1, self.config.num_coarse, 3)
        dense = self._fold(coarse, feature)
        refined = sampled = None
        if self.config.refiner:
            sampled = self.refiner_input(dense, points, mask)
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

    def refiner_input(self, dense: torch.Tensor, points: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """P'_dense (B, M, 3): FPS of M = u*u*Nc points from [valid input points, dense points]; the
        dense points themselves with ``refine_with_input=False``. Shared by `forward` and `infer`."""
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
            if self.config.merge == "swap":
                seen = rows[rows < n]
                picked, kept = swap_indices(merged_np[i, seen], merged_np[i, n:])
                index[i] = np.concatenate([seen[picked], n + kept])
                continue
            if self.config.merge == "thin":
                rows = np.setdiff1d(rows, n + covered_dense(merged_np[i, :n][valid_np[i, :n]], merged_np[i, n:], m))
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
        """Eval-mode completion by the fast path of :mod:`vpcnet.infer`; same numbers as `forward`.

        The per-shape global terms are factored out of the Linears that read tiled features, eval-mode BN
        is folded into the weights (cached until a parameter or buffer changes), the encoder runs on the
        valid points only and every point-wise MLP runs in cache-sized chunks (:mod:`vpcnet.infer`).
        Arguments and result as `forward`, to float32 rounding (summation order only; FPS near-ties
        aside, see the module docstring); no autograd.

        Raises:
            RuntimeError: in training mode (BN would use batch statistics; call ``model.eval()``).
            ValueError: the bad inputs `forward` refuses.
        """
        if self.training:
            raise RuntimeError("VPCNet.infer is the eval-mode fast path; call model.eval() first")
        points, mask = self._prepare(points, mask, lengths)
        return CompletionOutput(**fast_forward(self, points, mask))
