"""The eval-mode fast path of VPC-Net / PCN behind :meth:`vpcnet.model.VPCNet.infer`.

It computes what `VPCNet.forward` computes in eval mode, without autograd and faster on CPU (measured
in bench/inference.py):

- Each Linear that reads [per-point x, tiled global g] (second PointNet layer, first folding layer,
  first layer after the refiner's bottleneck) is evaluated as ``x @ W_x.T + (g @ W_g.T + b)``, the
  bracket once per shape (B rows instead of B*M). In the first folding layer the grid term is computed
  once per grid cell and the coarse-point term once per coarse point.
- Eval-mode BN is folded into the Linear before it (``W' = s W``, ``b' = s (b - mean) + beta``,
  ``s = gamma / sqrt(var + eps)``); the folded weights are cached on the model until a parameter or
  buffer changes (identity, storage and version of each tensor): `folded_weights`.
- The encoder runs on the valid points only (padded rows are packed out, not computed and masked), so
  a batch of mixed sizes costs what its points cost.
- Every point-wise MLP runs in chunks of ~4 MB of activations (1-2 thousand rows) through buffers reused
  across chunks (``addmm`` / ``mm`` with ``out=``, in-place ReLU / tanh), so no (B, M, 1024) activation is
  ever materialised, and a max-pool after a layer is taken on the chunk while it is in cache, with the
  layer's bias (and ReLU) applied after the max: exact, as both are monotone (and a BN scale of either
  sign is already folded into the weights): `chunks`, `run_mlp`.

Rows are grouped in segments, one segment per cloud: the encoder's rows are the valid points of each
cloud packed one after the other (R = sum of the valid counts), the decoder's and the refiner's are the
M = u*u*Nc dense points of each cloud (R = B*M). A chunk is ``(r0, r1, parts, equal)``: rows r0:r1 hold
the ``parts`` (segment, a, e) of consecutive segments, and ``equal`` says all parts have one length (then
they are handled as one (S, rows/S, C) view).

Results equal `forward` to float32 rounding (summation order only). FPS near-ties aside: see
docs/design.md §7 and the module docstring of :mod:`vpcnet.model`. Layout: folded weights, chunked MLPs,
the three stages (`encode`, `decode_dense`, `refine`), and `fast_forward`, which chains them.
"""
from __future__ import annotations

from functools import partial
from typing import Callable, Sequence

import numpy as np
import torch
from torch import nn

from .layers import PointMLP

__all__ = ["fast_forward", "folded_weights", "chunk_rows", "chunks", "run_mlp", "encode", "decode_dense",
           "refine"]

Layer = tuple[torch.Tensor, torch.Tensor, bool]  # (W'^T (C_in, C_out), b' (C_out,), ReLU after it?)
Chunk = tuple[int, int, list[tuple[int, int, int]], bool]  # (r0, r1, parts (segment, a, e), equal)


# ------------------------------------------------------------------------------------ folded weights


def fold_bn(mlp: PointMLP, i: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Layer ``i`` of ``mlp`` with its eval-mode BN folded in: W' (C_out, C_in) and b' (C_out,)."""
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


def folded_layers(mlp: PointMLP | None, start: int = 0) -> list[Layer]:
    """Layers ``start..`` of ``mlp`` as [(W'^T (C_in, C_out), b' (C_out,), relu?)]; [] for None."""
    if mlp is None:
        return []
    return [(w.t().contiguous(), bias, mlp.has_act[i])
            for i in range(start, len(mlp.linears)) for w, bias in [fold_bn(mlp, i)]]


def split_layer(mlp: PointMLP, sizes: Sequence[int]) -> tuple:
    """Layer 0 of ``mlp``, which reads a concatenated input of blocks ``sizes``, split by block:
    (W'_1^T (sizes[0], C_out), ..., W'_k^T (sizes[-1], C_out), b' (C_out,), relu?)."""
    w, bias = fold_bn(mlp, 0)
    return (*[p.t().contiguous() for p in torch.split(w, list(sizes), dim=1)], bias, mlp.has_act[0])


def _sources(model: nn.Module) -> list:
    """(dict, name, tensor, storage address, version) of every parameter and buffer of ``model``, read
    from the modules' own dicts (walking ``model.parameters()`` costs more than a small call's arithmetic)."""
    return [(d, name, t, t.data_ptr(), t._version) for mod in model.modules()
            for d in (mod._parameters, mod._buffers) for name, t in d.items() if t is not None]


def _cache_valid(cache: dict) -> bool:
    """True when no parameter or buffer the cache was built from was replaced or changed in place."""
    for d, name, t, ptr, ver in cache["sources"]:
        x = d.get(name)
        if x is not t or x._version != ver or x.data_ptr() != ptr:
            return False
    return True


def build_folded(model, dtype: torch.dtype) -> dict:
    """Every folded layer the fast path reads, by stage (``pn1``, ``pn2_0`` split [F1 points, F1 global],
    ``pn2``, ``coarse``, ``fold_0`` split [grid, coarse point, F3], ``fold``, ``grid_term`` (u*u, H),
    ``tnet``, ``tnet_fc``, ``tnet_out`` with the identity in its bias, ``ref_enc``, ``ref_0`` split
    [local, bottleneck], ``ref`` with the tanh head last). ``model`` is a `VPCNet`; ``dtype`` that of its
    points (the T-Net identity is cast to it)."""
    c = model.config
    f1w, featw = c.pointnet1[-1], c.feature_dim
    fw = {"pn1": folded_layers(model.pointnet1), "pn2_0": split_layer(model.pointnet2, [f1w, f1w]),
          "pn2": folded_layers(model.pointnet2, 1), "coarse": folded_layers(model.coarse_mlp),
          "fold_0": split_layer(model.folding, [2, 3, featw]), "fold": folded_layers(model.folding, 1)}
    fw["grid_term"] = model.grid @ fw["fold_0"][0]  # (u*u, H): the grid's part of the first layer
    if model.tnet is not None:
        tnet = model.tnet
        fw["tnet"] = folded_layers(tnet.mlp)
        fw["tnet_fc"] = folded_layers(tnet.fc)
        fw["tnet_out"] = (tnet.out.weight.t().contiguous(), tnet.out.bias + tnet.identity.to(dtype))
    if c.refiner:
        fw["ref_enc"] = folded_layers(model.refiner_encoder)
        head = [(model.refiner_out.weight.t().contiguous(), model.refiner_out.bias, False)]
        e0, e1 = c.refiner_encoder[0], c.refiner_encoder[-1]
        if model.refiner_decoder is not None:
            fw["ref_0"] = split_layer(model.refiner_decoder, [e0, e1])
            fw["ref"] = folded_layers(model.refiner_decoder, 1) + head
        else:
            w_l, w_g = torch.split(model.refiner_out.weight, [e0, e1], dim=1)
            fw["ref_0"] = (w_l.t().contiguous(), w_g.t().contiguous(), model.refiner_out.bias, False)
            fw["ref"] = []
    return fw


def folded_weights(model, dtype: torch.dtype) -> dict:
    """`build_folded` of ``model``, cached in ``model.__dict__['_infer_cache']`` on the identity, storage
    and version of every parameter and buffer; the cache keeps the source tensors alive, so a storage
    address cannot be reused while it is held."""
    cache = model.__dict__.get("_infer_cache")
    if cache is not None and not _cache_valid(cache):
        cache = None
    if cache is None:
        sources = _sources(model)
        cache = {"sources": sources, "w": build_folded(model, dtype)}
        model.__dict__["_infer_cache"] = cache
    return cache["w"]


# -------------------------------------------------------------------------------------- chunked MLPs


def chunk_rows(config, uu: int) -> int:
    """Rows per chunk: about 1M floats (4 MB) per activation buffer of the widest layer, a multiple of
    u*u so that folding chunks hold whole coarse points.

    Measured here: chunks of 512-4096 rows run the matmuls within 10% of each other and 2-4x faster than
    whole (B, 16384, C) tensors, whose fresh allocations and DRAM passes dominated; larger chunks mean
    fewer ops, smaller ones more cache hits.
    """
    c = config
    widest = max([*c.tnet_mlp, *c.pointnet1, *c.pointnet2, *c.folding, *c.refiner_encoder, *c.refiner_decoder])
    rows = max(512, (1 << 20) // widest)
    return -(-rows // uu) * uu


def chunks(seg_lengths: Sequence[int], rows: int) -> list[Chunk]:
    """Consecutive segments of ``seg_lengths`` rows cut into chunks of ``rows`` rows (the last shorter):
    [(r0, r1, parts, equal)], ``parts`` the (segment, a, e) pieces of rows r0:r1, ``equal`` when all
    parts have the same length."""
    out, parts, r0, pos = [], [], 0, 0
    for s, length in enumerate(seg_lengths):
        a, e = pos, pos + length
        while a < e:
            take = min(e - a, r0 + rows - a)
            parts.append((s, a, a + take))
            a += take
            if a - r0 == rows:
                out.append((r0, a, parts, len({q1 - q0 for _, q0, q1 in parts}) == 1))
                parts, r0 = [], a
        pos = e
    if parts:
        out.append((r0, pos, parts, len({q1 - q0 for _, q0, q1 in parts}) == 1))
    return out


def add_seg(h: torch.Tensor, r0: int, parts: list, equal: bool, term: torch.Tensor) -> torch.Tensor:
    """In place ``h`` (rows, C) += term[segment of the row], ``term`` (S, C); returns ``h``."""
    if equal:
        s0, s1 = parts[0][0], parts[-1][0] + 1
        h.view(s1 - s0, -1, h.shape[1]).add_(term[s0:s1, None])
    else:
        for s, a, e in parts:
            h[a - r0:e - r0].add_(term[s])
    return h


def max_seg(acc: torch.Tensor, h: torch.Tensor, r0: int, parts: list, equal: bool) -> None:
    """In place acc[segment] = max(acc[segment], max over the segment's rows of h); acc (S, C), h (rows, C)."""
    if equal:
        s0, s1 = parts[0][0], parts[-1][0] + 1
        torch.maximum(acc[s0:s1], h.view(s1 - s0, -1, h.shape[1]).amax(1), out=acc[s0:s1])
    else:
        for s, a, e in parts:
            torch.maximum(acc[s], h[a - r0:e - r0].amax(0), out=acc[s])


def run_mlp(ch: list[Chunk], n_seg: int, first: Callable, width0: int, act0: bool, rest: list[Layer], *,
            like: torch.Tensor, reduce: bool = False, out: torch.Tensor | None = None,
            post: Callable | None = None) -> torch.Tensor:
    """A point-wise MLP over the chunks ``ch`` of R rows in ``n_seg`` segments.

    Layer 0: ``first(r0, r1, parts, equal, buf)`` writes its pre-activation (rows, width0) into ``buf``
    and returns it; its ReLU when ``act0``. Then the layers ``rest``, chunk by chunk, through buffers of
    the dtype and device of ``like``.

    Returns:
        with ``reduce``: (n_seg, C_last) the per-segment max of the last layer (its bias and ReLU applied
        after the max); else ``out`` (R, C_last), which receives the last layer's rows, each chunk then
        passed to ``post(r0, r1, y)`` (y the chunk's rows of ``out``).
    """
    n_max = max(r1 - r0 for r0, r1, _, _ in ch)
    widths = [width0, *[w.shape[1] for w, _, _ in rest]]
    bufs = [like.new_empty(n_max, w) for w in (widths if reduce else widths[:-1])]
    acc = like.new_full((n_seg, widths[-1]), float("-inf")) if reduce else None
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


def dense_mlp(x: torch.Tensor, layers: list[Layer]) -> torch.Tensor:
    """Folded ``layers`` on (B, C_in) rows (per-shape features, no chunking): (B, C_out)."""
    for w, bias, act in layers:
        x = torch.addmm(bias, x, w)
        if act:
            x.relu_()
    return x


# Layer-0 and post callbacks of run_mlp (bound with functools.partial; the last five arguments are
# run_mlp's: r0, r1, parts, equal, buf, or r0, r1, y for a post).

def _first_linear(x: torch.Tensor, w: torch.Tensor, bias: torch.Tensor, r0: int, r1: int, parts, equal,
                  buf: torch.Tensor, into: torch.Tensor | None = None) -> torch.Tensor:
    """bias + x[r0:r1] @ w, into ``buf`` (or rows r0:r1 of ``into``, to keep them after the pass)."""
    return torch.addmm(bias, x[r0:r1], w, out=buf if into is None else into[r0:r1])


def _first_with_term(x: torch.Tensor, w: torch.Tensor, term: torch.Tensor, r0: int, r1: int, parts, equal,
                     buf: torch.Tensor) -> torch.Tensor:
    """x[r0:r1] @ w + term[segment], into ``buf``: the per-point part plus the per-shape (global) part."""
    return add_seg(torch.mm(x[r0:r1], w, out=buf), r0, parts, equal, term)


def _first_fold(pt_term: torch.Tensor, grid_term: torch.Tensor, uu: int, r0: int, r1: int, parts, equal,
                buf: torch.Tensor) -> torch.Tensor:
    """First folding layer of dense rows r0:r1: pt_term (B*Nc, H) of their coarse point + grid_term (u*u, H)."""
    q0, q1 = r0 // uu, r1 // uu
    torch.add(pt_term[q0:q1, None, :], grid_term[None], out=buf.view(q1 - q0, uu, -1))
    return buf


def _post_add_centres(coarse_rows: torch.Tensor, uu: int, r0: int, r1: int, y: torch.Tensor) -> None:
    """Dense rows r0:r1 (in place): the folding output plus its coarse point, coarse_rows (B*Nc, 1, 3)."""
    y.view(-1, uu, 3).add_(coarse_rows[r0 // uu:r1 // uu])


def _post_offsets(src: torch.Tensor, r0: int, r1: int, y: torch.Tensor) -> None:
    """Refined rows r0:r1 (in place): tanh of the head's output plus the sampled point, src (R, 3)."""
    y.tanh_().add_(src[r0:r1])


# -------------------------------------------------------------------------------------------- stages


def _align(fw: dict, xs: torch.Tensor, counts: list[int], ch: list[Chunk], like: torch.Tensor
           ) -> tuple[torch.Tensor, torch.Tensor]:
    """T-Net on the packed valid points xs (R, 3): (x' = x @ T packed (R, 3), T (B, 3, 3))."""
    b = len(counts)
    (w0, b0, a0), *rest = fw["tnet"]
    g = run_mlp(ch, b, partial(_first_linear, xs, w0, b0), w0.shape[1], a0, rest, like=like, reduce=True)
    transform = torch.addmm(fw["tnet_out"][1], dense_mlp(g, fw["tnet_fc"]), fw["tnet_out"][0]).reshape(-1, 3, 3)
    if len(set(counts)) == 1:
        return torch.bmm(xs.view(b, -1, 3), transform).reshape(-1, 3), transform
    starts = np.concatenate([[0], np.cumsum(counts)]).tolist()
    xt = torch.empty_like(xs)
    for i in range(b):
        torch.mm(xs[starts[i]:starts[i + 1]], transform[i], out=xt[starts[i]:starts[i + 1]])
    return xt, transform


def encode(fw: dict, points: torch.Tensor, mask: torch.Tensor, rows: int, pfe: bool
           ) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Encoder on the valid points only: (B, N, 3) points and (B, N) mask -> F3 (B, F), T (B, 3, 3) or
    None without STN. F3 = [F1, F2] with ``pfe``, else F2."""
    b, n, _ = points.shape
    counts = mask.sum(1).tolist()
    xs = points.reshape(b * n, 3) if all(k == n for k in counts) else points[mask]
    ch = chunks(counts, rows)
    transform = None
    if "tnet" in fw:
        xs, transform = _align(fw, xs, counts, ch, points)
    (w0, b0, a0), *rest = fw["pn1"]
    f1_points = run_mlp(ch, b, partial(_first_linear, xs, w0, b0), w0.shape[1], a0, rest, like=points,
                        out=xs.new_empty(xs.shape[0], fw["pn1"][-1][0].shape[1]))
    f1 = points.new_full((b, f1_points.shape[1]), float("-inf"))
    for r0, r1, parts, equal in ch:
        max_seg(f1, f1_points[r0:r1], r0, parts, equal)
    w_p, w_g, b2, a2 = fw["pn2_0"]
    g_term = torch.addmm(b2, f1, w_g)
    f2 = run_mlp(ch, b, partial(_first_with_term, f1_points, w_p, g_term), w_p.shape[1], a2, fw["pn2"],
                 like=points, reduce=True)
    feature = torch.cat([f1, f2], dim=-1) if pfe else f2
    return feature, transform


def decode_dense(fw: dict, coarse: torch.Tensor, feature: torch.Tensor, rows: int) -> torch.Tensor:
    """Folding, chunked over the B*Nc*u*u dense rows: coarse (B, Nc, 3), F3 (B, F) -> dense (B, u*u*Nc, 3);
    dense point ``c*u*u + k`` belongs to coarse point ``c`` and grid cell ``k``."""
    b, nc, _ = coarse.shape
    grid_term = fw["grid_term"]
    uu = grid_term.shape[0]
    w_grid, w_pt, w_feat, bf, af = fw["fold_0"]
    m_dense = nc * uu
    pt_term = torch.mm(coarse.reshape(b * nc, 3), w_pt)
    pt_term.view(b, nc, -1).add_(torch.addmm(bf, feature, w_feat)[:, None])
    coarse_rows = coarse.reshape(b * nc, 1, 3)
    ch_dense = chunks([m_dense] * b, rows)
    dense = run_mlp(ch_dense, b, partial(_first_fold, pt_term, grid_term, uu), grid_term.shape[1], af, fw["fold"],
                    like=coarse, out=coarse.new_empty(b * m_dense, 3),
                    post=partial(_post_add_centres, coarse_rows, uu))
    return dense.view(b, m_dense, 3)


def refine(fw: dict, sampled: torch.Tensor, rows: int) -> torch.Tensor:
    """Refiner: P'_dense (B, M, 3) -> P_refined = P'_dense + tanh offsets (B, M, 3).

    Both passes (the bottleneck max-pool, then the decoder) run on a group of shapes at a time, so that
    the per-point 'local' features (first encoder layer) are reused while they are still in cache.
    """
    b, m_dense, _ = sampled.shape
    s_rows = sampled.reshape(b * m_dense, 3)
    refined = sampled.new_empty(b * m_dense, 3)
    (w0, b0, a0), *rest = fw["ref_enc"]
    w_l, w_g, b3, a3 = fw["ref_0"]
    k = max(1, rows // m_dense)
    local = sampled.new_empty(min(b, k) * m_dense, w0.shape[1])
    for s0 in range(0, b, k):
        s1 = min(b, s0 + k)
        src, dst = s_rows[s0 * m_dense:s1 * m_dense], refined[s0 * m_dense:s1 * m_dense]
        ch_g = chunks([m_dense] * (s1 - s0), rows)
        g = run_mlp(ch_g, s1 - s0, partial(_first_linear, src, w0, b0, into=local), w0.shape[1], a0, rest,
                    like=sampled, reduce=True)
        g_term = torch.addmm(b3, g, w_g)
        run_mlp(ch_g, s1 - s0, partial(_first_with_term, local, w_l, g_term), w_l.shape[1], a3, fw["ref"],
                like=sampled, out=dst, post=partial(_post_offsets, src))
    return refined.view(b, m_dense, 3)


@torch.no_grad()
def fast_forward(model, points: torch.Tensor, mask: torch.Tensor) -> dict[str, torch.Tensor | None]:
    """The eval-mode forward of a `VPCNet` on a batch checked by :func:`vpcnet.layers.prepare_points`:
    points (B, N, 3) in the model's dtype with padded rows zeroed, mask (B, N) bool.

    Returns:
        the fields of a `CompletionOutput`: coarse (B, Nc, 3), dense (B, u*u*Nc, 3), refined and sampled
        (B, u*u*Nc, 3) or None without the refiner, transform (B, 3, 3) or None without STN.
    """
    c = model.config
    fw = folded_weights(model, points.dtype)
    rows = chunk_rows(c, model.grid.shape[0])
    feature, transform = encode(fw, points, mask, rows, c.pfe)
    coarse = dense_mlp(feature, fw["coarse"]).reshape(points.shape[0], c.num_coarse, 3)
    dense = decode_dense(fw, coarse, feature, rows)
    refined = sampled = None
    if c.refiner:
        sampled = model.refiner_input(dense, points, mask)
        refined = refine(fw, sampled, rows)
    return {"coarse": coarse, "dense": dense, "refined": refined, "sampled": sampled, "transform": transform}
