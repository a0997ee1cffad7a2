"""TopNet (Tchapmi et al., "TopNet: Structural Point Cloud Decoder", CVPR 2019), the tree-decoder baseline.

Points in and out are in the canonical vehicle frame of docs/design.md, as for VPC-Net.

- Encoder: PCN's two stacked PointNet layers, exactly the VPC-Net encoder without STN and PFE
  (shared MLP 128-256, max-pool F1, F1 tiled and joined, shared MLP 512-1024, max-pool to the code).
- Decoder: a rooted tree of L levels with arities a_1..a_L, prod(a) = the output size.
  - Root: MLP on the code, widths ``root_mlp`` then a_1 * C (C = ``node_features``), tanh, reshaped to
    a_1 child features of width C.
  - Level l = 2..L: every node's feature joined to the code, [node (C), code (D)], goes through the
    shared MLP (D + C) -> (D + C)/2 -> (D + C)/4 -> (D + C)/8 -> a_l * C_out, reshaped to a_l children
    of width C_out; tanh on every level but the last, whose C_out = 3 gives the points (the leaves).
    The hidden widths halve as in the public TopNet code (``create_level``).
  - BN on every hidden layer of the decoder (the public code's ``bn=True``), none on the encoder (PCN).
- Loss: Chamfer distance between the leaves and the ground truth; the public code trains on the squared
  Chamfer distance (CD-L2), which is the default here (``chamfer='l2'``); ``'l1'`` is the variant PCN's
  and VPC-Net's dense terms use.

Presets: 'paper' (code 1024, C = 8, arities 4-8-8-8-8 = 16,384 points, the output size of the paper's
VPC-Net) and 'cpu' (code 512 from the halved PCN encoder of VPC-Net's cpu preset, C = 8, arities
4-4-4-4-4 = 1024 points, the output size of VPC-Net's cpu preset).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import torch
from torch import nn

from .layers import PointMLP, masked_max, prepare_points, widths
from .model import CompletionOutput

__all__ = ["TopNetConfig", "TOPNET_PRESETS", "TopNet"]


@dataclass(frozen=True)
class TopNetConfig:
    """Sizes of one TopNet.

    Attributes:
        arities: children per node at each level; their product is the number of output points.
        node_features: C, the width of every inner node's feature.
        pointnet1, pointnet2: the PCN encoder's layers; the last width of pointnet2 is the code size D.
        root_mlp: hidden widths of the root MLP (the a_1 * C output layer comes after them).
        chamfer: 'l2' (the public code's loss) or 'l1'.
        num_output: prod(arities); derived.
    """

    arities: tuple[int, ...] = (4, 8, 8, 8, 8)
    node_features: int = 8
    pointnet1: tuple[int, ...] = (128, 256)
    pointnet2: tuple[int, ...] = (512, 1024)
    root_mlp: tuple[int, ...] = (256, 64)
    chamfer: str = "l2"
    num_output: int = field(init=False)

    arch = "topnet"

    def __post_init__(self) -> None:
        for name, min_len in [("arities", 2), ("pointnet1", 1), ("pointnet2", 1), ("root_mlp", 0)]:
            object.__setattr__(self, name, widths(getattr(self, name), name, min_len))
        if int(self.node_features) < 1:
            raise ValueError(f"node_features must be >= 1, got {self.node_features}")
        if self.chamfer not in ("l1", "l2"):
            raise ValueError(f"chamfer must be 'l1' or 'l2', got {self.chamfer!r}")
        object.__setattr__(self, "num_output", int(math.prod(self.arities)))

    @property
    def num_coarse(self) -> int:
        """TopNet has no coarse output; the training batch still asks for a coarse ground-truth size."""
        return self.arities[0]

    def to_dict(self) -> dict:
        return {"arch": self.arch, **dataclasses.asdict(self)}

    @classmethod
    def from_dict(cls, d: Mapping) -> "TopNetConfig":
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()
                      if k not in ("num_output", "arch")})


TOPNET_PRESETS: dict[str, TopNetConfig] = {
    "paper": TopNetConfig(),
    "cpu": TopNetConfig(arities=(4, 4, 4, 4, 4), pointnet1=(64, 128), pointnet2=(256, 512)),
}


class TopNet(nn.Module):
    """TopNet: (B, N, 3) partial clouds -> (B, prod(arities), 3) completions. See the module docstring."""

    def __init__(self, config: TopNetConfig) -> None:
        super().__init__()
        self.config = c = config
        f1 = c.pointnet1[-1]
        code = c.pointnet2[-1]
        self.pointnet1 = PointMLP(3, c.pointnet1, bn=False, last_act=False)
        self.pointnet2 = PointMLP(2 * f1, c.pointnet2, bn=False, last_act=False)
        self.root = PointMLP(code, (*c.root_mlp, c.arities[0] * c.node_features), bn=True, last_act=False)
        levels = []
        for i, a in enumerate(c.arities[1:], start=1):
            nin = code + c.node_features
            out = 3 if i == len(c.arities) - 1 else c.node_features
            hidden = [max(1, nin // 2 ** k) for k in range(1, 4)]
            levels.append(PointMLP(nin, (*hidden, a * out), bn=True, last_act=False))
        self.levels = nn.ModuleList(levels)
        self.register_buffer("_device_probe", torch.zeros(0), persistent=False)

    def encode(self, points: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """(B, N, 3) valid-masked points -> (B, D) code (PCN encoder)."""
        f1_points = self.pointnet1(points)
        f1 = masked_max(f1_points, mask)
        h = torch.cat([f1_points, f1.unsqueeze(1).expand_as(f1_points)], dim=-1)
        return masked_max(self.pointnet2(h), mask)

    def decode(self, code: torch.Tensor) -> torch.Tensor:
        """(B, D) code -> (B, prod(arities), 3) leaves; leaf ``n`` descends from root child ``n // prod(a_2..)``."""
        c = self.config
        b = code.shape[0]
        nodes = torch.tanh(self.root(code)).reshape(b, c.arities[0], c.node_features)
        for i, level in enumerate(self.levels):
            last = i == len(self.levels) - 1
            h = torch.cat([nodes, code.unsqueeze(1).expand(b, nodes.shape[1], code.shape[-1])], dim=-1)
            h = level(h).reshape(b, nodes.shape[1] * c.arities[i + 1], 3 if last else c.node_features)
            nodes = h if last else torch.tanh(h)
        return nodes

    def forward(self, points: torch.Tensor, mask: torch.Tensor | None = None,
                lengths: torch.Tensor | Sequence[int] | None = None) -> CompletionOutput:
        """Complete a batch; arguments and errors as :meth:`vpcnet.model.VPCNet.forward`.

        Returns:
            `CompletionOutput` with ``dense`` (B, prod(arities), 3) and no coarse cloud.
        """
        points, mask = prepare_points(points, mask, lengths, self._device_probe)
        return CompletionOutput(coarse=None, dense=self.decode(self.encode(points, mask)))

    @torch.no_grad()
    def infer(self, points: torch.Tensor, mask: torch.Tensor | None = None,
              lengths: torch.Tensor | Sequence[int] | None = None) -> CompletionOutput:
        """Eval-mode completion (the forward without autograd)."""
        if self.training:
            raise RuntimeError("TopNet.infer is the eval-mode path; call model.eval() first")
        return self.forward(points, mask, lengths)

    def loss(self, output: CompletionOutput, gt: torch.Tensor, gt_coarse: torch.Tensor | None = None,
             weight: float = 1.0, emd: str = "assignment") -> dict[str, torch.Tensor]:
        """Chamfer distance of the leaves to ``gt`` (B, G, 3); ``gt_coarse``, ``weight`` and ``emd`` are
        unused (TopNet has neither a coarse stage nor a schedule). Returns {'total', 'cd_dense'}."""
        from .losses import chamfer_l1, chamfer_l2

        cd = (chamfer_l2 if self.config.chamfer == "l2" else chamfer_l1)(output.dense, gt).mean()
        return {"total": cd, "cd_dense": cd}
