"""Completing vehicle crops: canonicalise by the box, run the network, map back (``vpcnet complete``).

Crops come in sensor (velodyne) coordinates with their boxes; the network works in each box's
canonical frame (docs/design.md), and completions are returned in the sensor frame again. Crops are run in
batches through the eval-mode fast path :meth:`vpcnet.model.VPCNet.infer`. A completion that is not
finite (NaN or inf: diverged or damaged weights that got past the loader) is a DataError naming the
weights file, never a silent cloud of NaN.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from kitti_io.boxes import Box
from kitti_io.canonical import from_canonical, to_canonical
from kitti_io.crops import MIN_POINTS  # noqa: F401  (re-exported: the fewest input points `vpcnet complete` accepts)
from kitti_io.errors import DataError

from .layers import pad_batch
from .model import VPCNet


@torch.no_grad()
def complete_canonical(model: VPCNet, clouds: Sequence[np.ndarray], batch: int = 32) -> list[np.ndarray]:
    """Complete partial clouds already in the canonical frame.

    Args:
        clouds: K arrays (N_i, 3), canonical frame, N_i >= 1.
        batch: crops per forward pass.

    Returns:
        K arrays (M, 3) float64, canonical frame (M = the model's output size).

    Raises:
        DataError: a completion holds NaN or inf, naming the model's weights file (``model.source``, set
            by :func:`vpcnet.weights.load_model`) or, for an in-memory model, its name.
    """
    model.eval()
    # Similar sizes in one batch keep padding small; results go back in the input order.
    order = np.argsort([len(c) for c in clouds], kind="stable")
    results: dict[int, np.ndarray] = {}
    for lo in range(0, len(order), batch):
        idx = order[lo:lo + batch]
        pts, mask = pad_batch([np.asarray(clouds[i], dtype=np.float32) for i in idx])
        res = model.infer(pts, mask).output.numpy().astype(np.float64)
        finite = np.isfinite(res).all(axis=(1, 2))
        if not finite.all():
            _not_finite(model, int(idx[np.flatnonzero(~finite)[0]]), int((~finite).sum()), len(idx))
        for k, i in enumerate(idx):
            results[int(i)] = res[k]
    return [results[i] for i in range(len(clouds))]


def _not_finite(model, first: int, bad: int, of: int):
    from .zoo import name_of

    source = getattr(model, "source", None)
    what = "" if source else f"{name_of(model.config)} model (in memory): "
    raise DataError(source, f"{what}the completion of cloud {first} holds NaN or inf ({bad} of the {of} clouds "
                            "of its batch): diverged or damaged weights, or an input far outside the canonical frame")


def complete_crops(model: VPCNet, crops: Sequence[tuple[np.ndarray, Box]], batch: int = 32) -> list[np.ndarray]:
    """Complete crops given in sensor coordinates with their boxes.

    Args:
        crops: K pairs ``(points (N_i, >=3) velodyne frame, box)``, N_i >= 1.

    Returns:
        K arrays (M, 3) float64 in the velodyne frame of each crop.
    """
    canon = [to_canonical(p, b) for p, b in crops]
    done = complete_canonical(model, canon, batch)
    return [from_canonical(q, b) for q, (_, b) in zip(done, crops)]
