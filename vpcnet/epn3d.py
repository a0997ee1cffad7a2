"""3D-EPN (Dai, Qi, Niessner, "Shape Completion using 3D-Encoder-Predictor CNNs", CVPR 2017), the
volumetric baseline, with points sampled on its predicted surface so that CD and EMD compare like with like.

Everything is in the canonical vehicle frame of docs/design.md (box centre at the origin, x along the length,
y up, car length 1). The grid is a cube of R^3 = 32^3 voxels over [-h, h]^3 (h = ``half_extent``,
0.55 car lengths: a car and the slack of its box); voxel (i, j, k) has its centre at
``-h + (i + 0.5, j + 0.5, k + 0.5) * v`` with v = 2h / R. Distances are in voxel units.

Input (2, R, R, R), as 3D-EPN's signed truncated distance field split into its two parts:
  * channel 0: the truncated distance field (TDF) of the partial points, min(d / v, T) / T, T = 3 voxels
    (`distance_field`);
  * channel 1: known (1) / unknown (0) (`known_mask`): a voxel is known when it lies on a ray from an
    observed point towards the sensor (seen to be empty) or holds an observed point (the surface).
    Everything behind the surface is unknown. The sensor position is rarely passed along with a crop in
    the canonical frame, so by default it is estimated (`estimate_viewpoint`): the partial's centroid is
    pulled away from the box centre towards the side that was seen, and the viewpoint is put
    ``viewpoint_distance`` car lengths from the centre in that direction. The same estimate is made in
    training and at test time.

Network (3D-EPN's encoder-predictor, widths from ``features`` = nf; the paper uses nf = 80):
  * encoder: Conv3d 4^3 stride 2 (2 -> nf, 16^3), LeakyReLU 0.2; Conv3d 4^3 s2 (nf -> 2nf, 8^3), BN,
    LeakyReLU; Conv3d 4^3 s2 (2nf -> 4nf, 4^3), BN, LeakyReLU; Conv3d 4^3 (4nf -> 8nf, 1^3), BN,
    LeakyReLU;
  * bottleneck: FC 8nf -> 8nf -> 8nf, ReLU;
  * predictor: transposed convolutions mirroring the encoder, each reading the previous output joined to
    the encoder feature of the same size (the skip connections of 3D-EPN): 16nf -> 4nf (4^3), 8nf -> 2nf
    (8^3), 4nf -> nf (16^3), BN and ReLU on each, then 2nf -> 1 (32^3) with no activation.
  * it predicts y = log(1 + TDF) per voxel; the loss is L1 between y and log(1 + TDF of the complete
    cloud), the log transform of 3D-EPN that weights errors near the surface most.

Points from the predicted field (`surface_points`): voxels predicted within ``surface_level`` voxels of
the surface are projected onto it along the field's gradient, p = c - d * grad d / |grad d| (central
differences); when there are fewer such voxels than output points, each is spread over its tangent
plane by a fixed pattern of offsets inside the voxel; farthest point sampling then picks exactly
``num_output`` points. Left out: 3D-EPN's second stage (shape retrieval from a database of models and a
128^3 synthesis), which needs the training meshes at test time.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import nn

from .fps import farthest_point_sampling
from .layers import prepare_points
from .model import CompletionOutput

__all__ = ["EPNConfig", "EPN_PRESETS", "EPN3D", "voxel_centres", "distance_field", "known_mask",
           "estimate_viewpoint", "input_grid", "surface_points"]

RESOLUTION = 32  # the architecture's: three stride-2 convolutions and one 4^3 convolution reach 1^3


@dataclass(frozen=True)
class EPNConfig:
    """Sizes of one 3D-EPN.

    Attributes:
        features: nf, the width of the first convolution (the others are 2nf, 4nf, 8nf).
        num_output: points sampled on the predicted surface.
        half_extent: h, the grid covers [-h, h]^3 (canonical units, car length 1).
        truncation: T, distances are truncated at T voxels.
        surface_level: voxels predicted nearer than this (voxels) to the surface give points.
        viewpoint_distance: distance of the estimated viewpoint from the box centre (car lengths).
        target_points: ground-truth points the target field is computed from (the complete clouds hold
            16,384; fewer leave holes of the order of a voxel in the target).
        resolution: R, fixed at 32 by the architecture.
    """

    features: int = 80
    num_output: int = 16384
    half_extent: float = 0.55
    truncation: float = 3.0
    surface_level: float = 1.0
    viewpoint_distance: float = 2.0
    target_points: int = 16384
    resolution: int = RESOLUTION

    arch = "3depn"

    def __post_init__(self) -> None:
        if self.resolution != RESOLUTION:
            raise ValueError(f"resolution must be {RESOLUTION} (the architecture's), got {self.resolution}")
        if int(self.features) < 1 or int(self.num_output) < 1 or int(self.target_points) < 1:
            raise ValueError("features, num_output and target_points must be >= 1")
        if not (self.half_extent > 0 and self.truncation > 0 and self.surface_level > 0
                and self.viewpoint_distance > self.half_extent * math.sqrt(3)):
            raise ValueError("half_extent, truncation and surface_level must be > 0 and the viewpoint "
                             "outside the grid (viewpoint_distance > half_extent * sqrt(3))")

    @property
    def voxel(self) -> float:
        """v, the voxel edge in canonical units."""
        return 2.0 * self.half_extent / self.resolution

    @property
    def num_coarse(self) -> int:
        """3D-EPN has no coarse output; the training batch still asks for a coarse ground-truth size."""
        return 1

    @property
    def num_target(self) -> int:
        return self.target_points

    def to_dict(self) -> dict:
        return {"arch": self.arch, **dataclasses.asdict(self)}

    @classmethod
    def from_dict(cls, d: Mapping) -> "EPNConfig":
        return cls(**{k: v for k, v in d.items() if k != "arch"})


EPN_PRESETS: dict[str, EPNConfig] = {
    "paper": EPNConfig(),
    # nf = 24: 4.7 M parameters (9 MB in fp16), ~0.4 GFLOP per shape; the output size of VPC-Net's cpu preset.
    "cpu": EPNConfig(features=24, num_output=1024),
}


# ------------------------------------------------------------------------------------ distance fields


def voxel_centres(resolution: int, half_extent: float) -> np.ndarray:
    """(R, R, R, 3) float64 voxel centres; ``[i, j, k]`` is at x_i, y_j, z_k (canonical frame)."""
    v = 2.0 * half_extent / resolution
    axis = -half_extent + (np.arange(resolution) + 0.5) * v
    return np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1)


def distance_field(points: np.ndarray, cfg: EPNConfig) -> np.ndarray:
    """Truncated distance field of a cloud: (R, R, R) float32, min(distance to the nearest point / v, T).

    Args:
        points: (N, 3) canonical frame; N = 0 gives T everywhere.
    """
    r, v, t = cfg.resolution, cfg.voxel, cfg.truncation
    if len(points) == 0:
        return np.full((r, r, r), t, dtype=np.float32)
    d, _ = cKDTree(np.asarray(points, dtype=np.float64)).query(
        voxel_centres(r, cfg.half_extent).reshape(-1, 3), distance_upper_bound=t * v)
    return np.minimum(d / v, t).reshape(r, r, r).astype(np.float32)


def estimate_viewpoint(points: np.ndarray, cfg: EPNConfig) -> np.ndarray:
    """(3,) where the partial was probably seen from: ``viewpoint_distance`` from the box centre towards
    the partial's centroid (straight up when the centroid is at the centre)."""
    c = np.asarray(points, dtype=np.float64).mean(0)
    n = np.linalg.norm(c)
    direction = c / n if n > 1e-6 else np.array([0.0, 1.0, 0.0])
    return direction * cfg.viewpoint_distance


def known_mask(points: np.ndarray, cfg: EPNConfig, viewpoint: np.ndarray | None = None) -> np.ndarray:
    """(R, R, R) bool: voxels holding an observed point, or crossed by the ray from one towards the sensor.

    Rays are marched from each point towards ``viewpoint`` (canonical frame; default
    `estimate_viewpoint`) in steps of half a voxel, starting one voxel away from the point (the voxel of the
    point itself is surface, not free space), until they leave the grid.
    """
    r, v, h = cfg.resolution, cfg.voxel, cfg.half_extent
    known = np.zeros((r, r, r), dtype=bool)
    p = np.asarray(points, dtype=np.float64)
    if len(p) == 0:
        return known
    eye = estimate_viewpoint(p, cfg) if viewpoint is None else np.asarray(viewpoint, dtype=np.float64)

    def mark(q: np.ndarray) -> None:
        idx = np.floor((q + h) / v).astype(np.int64)
        ok = ((idx >= 0) & (idx < r)).all(-1)
        idx = idx[ok]
        known[idx[:, 0], idx[:, 1], idx[:, 2]] = True

    mark(p)
    ray = eye - p
    ray /= np.maximum(np.linalg.norm(ray, axis=1, keepdims=True), 1e-12)
    steps = (1.0 + 0.5 * np.arange(int(math.ceil(2 * r * math.sqrt(3))))) * v  # out to the grid's diagonal
    mark((p[:, None, :] + steps[None, :, None] * ray[:, None, :]).reshape(-1, 3))
    return known


def input_grid(points: np.ndarray, cfg: EPNConfig, viewpoint: np.ndarray | None = None) -> np.ndarray:
    """The network input (2, R, R, R) float32: [TDF / T, known]."""
    return np.stack([distance_field(points, cfg) / cfg.truncation,
                     known_mask(points, cfg, viewpoint).astype(np.float32)])


# A 2-D low-discrepancy pattern (the R2 sequence) on [-0.5, 0.5)^2, offset 0 first: where points spread
# over a voxel's tangent plane.
def _tangent_offsets(k: int) -> np.ndarray:
    g = 1.32471795724474602596  # the plastic number
    i = np.arange(k)[:, None]
    return np.mod(i * np.array([1 / g, 1 / g ** 2]) + 0.5, 1.0) - 0.5


def surface_points(field: np.ndarray, cfg: EPNConfig, n_points: int | None = None) -> np.ndarray:
    """Points on the surface of a (predicted) distance field.

    Args:
        field: (R, R, R) distance in voxel units (values at or above T mean far).
        n_points: points wanted (default ``cfg.num_output``).

    Returns:
        (n_points, 3) float64, canonical frame: surface points projected from the voxels nearer than
        ``surface_level`` (at least the 8 nearest voxels when none are), spread over their tangent
        planes when there are too few, and thinned by farthest point sampling.
    """
    n = int(n_points or cfg.num_output)
    f = np.asarray(field, dtype=np.float64)
    cand = np.argwhere(f < cfg.surface_level)
    if len(cand) < 8:
        cand = np.array(np.unravel_index(np.argsort(f, axis=None, kind="stable")[:8], f.shape)).T
    grad = np.stack(np.gradient(f), axis=-1)[cand[:, 0], cand[:, 1], cand[:, 2]]
    d = f[cand[:, 0], cand[:, 1], cand[:, 2]]
    norm = np.linalg.norm(grad, axis=1, keepdims=True)
    normal = np.where(norm > 1e-6, grad / np.maximum(norm, 1e-12), 0.0)
    pos = cand + 0.5 - d[:, None] * normal  # voxel coordinates
    k = int(math.ceil(n / len(pos)))
    if k > 1:
        # Tangent basis per point: the normal crossed with the axis least parallel to it.
        axis = np.eye(3)[np.argmin(np.abs(normal), axis=1)]
        t1 = np.cross(normal, axis)
        t1_norm = np.linalg.norm(t1, axis=1, keepdims=True)
        t1 = np.where(t1_norm > 1e-6, t1 / np.maximum(t1_norm, 1e-12), np.eye(3)[[0]])
        t2 = np.cross(normal, t1)
        t2 = np.where(np.linalg.norm(t2, axis=1, keepdims=True) > 1e-6, t2, np.eye(3)[[1]])
        o = _tangent_offsets(k)
        pos = (pos[:, None, :] + o[None, :, :1] * t1[:, None, :] + o[None, :, 1:] * t2[:, None, :]).reshape(-1, 3)
    pts = -cfg.half_extent + pos * cfg.voxel
    if len(pts) > n:
        pts = pts[farthest_point_sampling(pts, n)]
    return pts


# ---------------------------------------------------------------------------------------------- model


def _conv(cin: int, cout: int, stride: int, pad: int, bn: bool) -> nn.Sequential:
    layers: list[nn.Module] = [nn.Conv3d(cin, cout, 4, stride, pad)]
    if bn:
        layers.append(nn.BatchNorm3d(cout))
    layers.append(nn.LeakyReLU(0.2))
    return nn.Sequential(*layers)


def _deconv(cin: int, cout: int, stride: int, pad: int) -> nn.Sequential:
    return nn.Sequential(nn.ConvTranspose3d(cin, cout, 4, stride, pad), nn.BatchNorm3d(cout), nn.ReLU())


class EPN3D(nn.Module):
    """3D-EPN: (B, N, 3) partial clouds -> (B, num_output, 3) points on the predicted surface."""

    def __init__(self, config: EPNConfig) -> None:
        super().__init__()
        self.config = c = config
        nf = int(c.features)
        self.enc1 = _conv(2, nf, 2, 1, bn=False)
        self.enc2 = _conv(nf, 2 * nf, 2, 1, bn=True)
        self.enc3 = _conv(2 * nf, 4 * nf, 2, 1, bn=True)
        self.enc4 = _conv(4 * nf, 8 * nf, 1, 0, bn=True)
        self.fc = nn.Sequential(nn.Linear(8 * nf, 8 * nf), nn.ReLU(), nn.Linear(8 * nf, 8 * nf), nn.ReLU())
        self.dec4 = _deconv(16 * nf, 4 * nf, 1, 0)
        self.dec3 = _deconv(8 * nf, 2 * nf, 2, 1)
        self.dec2 = _deconv(4 * nf, nf, 2, 1)
        self.dec1 = nn.ConvTranspose3d(2 * nf, 1, 4, 2, 1)
        self.register_buffer("_device_probe", torch.zeros(0), persistent=False)

    def grids(self, points: torch.Tensor, mask: torch.Tensor,
              viewpoints: Sequence[np.ndarray | None] | None = None) -> torch.Tensor:
        """(B, 2, R, R, R) network inputs of a masked batch (see `input_grid`)."""
        pts = points.detach().cpu().double().numpy()
        m = mask.cpu().numpy()
        views = viewpoints if viewpoints is not None else [None] * len(pts)
        g = np.stack([input_grid(pts[i][m[i]], self.config, views[i]) for i in range(len(pts))])
        return torch.from_numpy(g).to(self._device_probe)

    def predict(self, grid: torch.Tensor) -> torch.Tensor:
        """(B, 2, R, R, R) inputs -> (B, R, R, R) predicted log(1 + TDF)."""
        e1 = self.enc1(grid)
        e2 = self.enc2(e1)
        e3 = self.enc3(e2)
        e4 = self.enc4(e3)
        z = self.fc(e4.flatten(1)).reshape(e4.shape)
        d4 = self.dec4(torch.cat([z, e4], 1))
        d3 = self.dec3(torch.cat([d4, e3], 1))
        d2 = self.dec2(torch.cat([d3, e2], 1))
        return self.dec1(torch.cat([d2, e1], 1)).squeeze(1)

    def forward(self, points: torch.Tensor, mask: torch.Tensor | None = None,
                lengths: torch.Tensor | Sequence[int] | None = None,
                viewpoints: Sequence[np.ndarray | None] | None = None) -> CompletionOutput:
        """Complete a batch; arguments and errors as :meth:`vpcnet.model.VPCNet.forward`.

        Args:
            viewpoints: optional B sensor positions (3,) in the canonical frame (None entries: estimated).

        Returns:
            `CompletionOutput` with ``dense`` (B, num_output, 3) sampled on the predicted surface (not
            differentiable) and ``field`` (B, R, R, R), the predicted log(1 + TDF).
        """
        points, mask = prepare_points(points, mask, lengths, self._device_probe)
        y = self.predict(self.grids(points, mask, viewpoints))
        tdf = torch.expm1(y.detach().clamp(min=0.0)).cpu().double().numpy()
        dense = np.stack([surface_points(f, self.config) for f in tdf])
        return CompletionOutput(coarse=None, dense=torch.from_numpy(dense).to(self._device_probe), field=y)

    @torch.no_grad()
    def infer(self, points: torch.Tensor, mask: torch.Tensor | None = None,
              lengths: torch.Tensor | Sequence[int] | None = None) -> CompletionOutput:
        """Eval-mode completion (the forward without autograd)."""
        if self.training:
            raise RuntimeError("EPN3D.infer is the eval-mode path; call model.eval() first")
        return self.forward(points, mask, lengths)

    def loss(self, output: CompletionOutput, gt: torch.Tensor, gt_coarse: torch.Tensor | None = None,
             weight: float = 1.0, emd: str = "assignment") -> dict[str, torch.Tensor]:
        """L1 between the predicted and the true log(1 + TDF); the true field is that of ``gt`` (B, G, 3).

        ``gt_coarse``, ``weight`` and ``emd`` are unused. Returns {'total', 'field_l1'}.
        """
        target = np.stack([distance_field(g, self.config) for g in gt.detach().cpu().double().numpy()])
        target = torch.log1p(torch.from_numpy(target).to(output.field))
        l1 = (output.field - target).abs().mean()
        return {"total": l1, "field_l1": l1}
