"""The `VPCNet.infer` fast path as it was before the performance work (git 9151d31), kept verbatim as a
function so that the benchmarks can time "before" and "after" in the same run on the same machine.
Not used by the library.
"""
from __future__ import annotations

import torch

from vpcnet.layers import masked_max, split_first
from vpcnet.model import CompletionOutput


@torch.no_grad()
def infer_baseline(self, points, mask=None, lengths=None) -> CompletionOutput:
    """``VPCNet.infer`` of commit 9151d31 (``self`` is the model)."""
    if self.training:
        raise RuntimeError("VPCNet.infer is the eval-mode fast path; call model.eval() first")
    c = self.config
    points, mask = self._prepare(points, mask, lengths)
    x, transform = self._align(points, mask)
    f1_points = self.pointnet1(x)
    f1 = masked_max(f1_points, mask)
    pn2 = self.pointnet2
    w_p, w_g = split_first(pn2.linears[0], [f1_points.shape[-1], f1.shape[-1]])
    h = f1_points @ w_p.T + (f1 @ w_g.T + pn2.linears[0].bias).unsqueeze(1)
    f2 = masked_max(pn2(pn2.post(0, h), start=1), mask)
    feature = torch.cat([f1, f2], dim=-1) if c.pfe else f2
    coarse = self.coarse_mlp(feature).reshape(-1, c.num_coarse, 3)

    fold = self.folding
    b, nc, uu = coarse.shape[0], c.num_coarse, self.grid.shape[0]
    w_grid, w_pt, w_feat = split_first(fold.linears[0], [2, 3, feature.shape[-1]])
    h = ((self.grid @ w_grid.T)[None, None, :, :]
         + (coarse @ w_pt.T)[:, :, None, :]
         + (feature @ w_feat.T + fold.linears[0].bias)[:, None, None, :]).reshape(b, nc * uu, -1)
    centres = coarse.unsqueeze(2).expand(b, nc, uu, 3).reshape(b, nc * uu, 3)
    dense = fold(fold.post(0, h), start=1) + centres

    refined = sampled = None
    if c.refiner:
        sampled = self.refiner_input(dense, points, mask)
        enc = self.refiner_encoder
        local = enc.post(0, enc.linears[0](sampled))
        g = enc(local, start=1).max(dim=1).values
        if self.refiner_decoder is not None:
            first, rest, start = self.refiner_decoder.linears[0], self.refiner_decoder, 1
        else:
            first, rest, start = self.refiner_out, None, None
        w_l, w_g = split_first(first, [local.shape[-1], g.shape[-1]])
        h = local @ w_l.T + (g @ w_g.T + first.bias).unsqueeze(1)
        if rest is not None:
            h = self.refiner_out(rest(rest.post(0, h), start=start))
        refined = sampled + torch.tanh(h)
    return CompletionOutput(coarse=coarse, dense=dense, refined=refined, sampled=sampled, transform=transform)

