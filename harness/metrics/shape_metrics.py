"""Shape scores of one completion, pure functions on point arrays (``harness shape`` runs them).

Every cloud is (N, 3) float in one common frame; ``harness shape`` uses the canonical vehicle frame of
a box (car length 1, y up, kitti_io/canonical.py), so distances are in car lengths. Nearest-neighbour
distances come from scipy's cKDTree.

- Track-aggregated reference (multi-frame pseudo ground truth, as in shape-tracking work such as
  Giancola et al., CVPR 2019): the union of a track's crops over its frames, each crop mapped into the
  canonical frame of its own labelled box (:func:`aggregate_track`). For the crop of frame t the
  *hidden-but-seen* set ``H_t`` (:func:`hidden_but_seen`) is the aggregate of the *other* frames, minus
  every point within ``radius`` of frame t's own input, thinned on a voxel grid so that frames close to
  the sensor (many points) do not outweigh far ones. It is surface that frame t did not see but another
  frame did.
- :func:`surface_recall`: for target points T and a completion C, the mean distance from T to C and
  the share of T within each threshold tau of C (the recall half of an F-score at tau). On ``H_t`` it
  asks whether the completion predicts the surface this frame did not see.
- :func:`fidelity`: PCN's Fidelity, the mean distance from each input point to its nearest completion
  point (``l1``), and PoinTr's form, the mean of the squared distances (``l2``, PoinTr's
  ``ChamferDistanceL2_split`` first term).
- :func:`precision`: the share of completion points within tau of a target (only meaningful where the
  target is the whole true shape, i.e. on simulated drives).
- Consistency (PCN / PoinTr) is the Chamfer distance between completions of one track in adjacent
  frames: :func:`vpcnet.metrics.chamfer` (``l1`` PCN's form, ``l2`` PoinTr's ``ChamferDistanceL2``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["nearest_distances", "voxel_thin", "TrackAggregate", "aggregate_track", "hidden_but_seen",
           "SurfaceScore", "surface_recall", "recall_from_distances", "fidelity", "fidelity_from_distances",
           "precision", "shares_within", "f_score"]


def _cloud(a, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.size == 0:
        return arr.reshape(0, 3)
    if arr.ndim != 2 or arr.shape[1] < 3:
        raise ValueError(f"{name} must have shape (N, 3), got {arr.shape}")
    arr = arr[:, :3]
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} holds NaN or inf coordinates")
    return arr


def nearest_distances(src, dst) -> np.ndarray:
    """(N,) distance from each point of ``src`` (N, 3) to its nearest point of ``dst`` (M >= 1, 3)."""
    s, d = _cloud(src, "src"), _cloud(dst, "dst")
    if len(d) == 0:
        raise ValueError("dst is empty")
    if len(s) == 0:
        return np.zeros(0)
    return cKDTree(d).query(s, k=1)[0]


def voxel_thin(points, voxel: float) -> np.ndarray:
    """One point per occupied cube of side ``voxel``: the centroid of the points in it.

    (K, 3) from (N, 3), K <= N, in the order of the sorted voxel keys (deterministic). This is what
    Open3D's ``voxel_down_sample`` computes; numpy does it here in a few lines without a round trip
    through an Open3D cloud for every crop.
    """
    p = _cloud(points, "points")
    if len(p) == 0 or not voxel > 0:
        return p.copy()
    keys = np.floor(p / voxel).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]  # one int per cube: a 1-D unique is fast
    _, inv, counts = np.unique(flat, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inv, p)
    return sums / counts[:, None]


@dataclass(frozen=True)
class TrackAggregate:
    """The union of one track's crops in their own boxes' canonical frames.

    Attributes:
        points: (K, 3) every crop's points, canonical frame of that crop's labelled box.
        frames: (K,) the frame each point came from.
    """

    points: np.ndarray
    frames: np.ndarray

    def without(self, frames) -> np.ndarray:
        """(K', 3) the points of every frame except those in ``frames``."""
        keep = ~np.isin(self.frames, np.asarray(list(frames), dtype=self.frames.dtype))
        return self.points[keep]

    def of(self, frames) -> np.ndarray:
        """(K', 3) the points of the frames in ``frames`` only."""
        return self.points[np.isin(self.frames, np.asarray(list(frames), dtype=self.frames.dtype))]


def aggregate_track(canonical_by_frame: dict[int, np.ndarray]) -> TrackAggregate:
    """Stack a track's canonical crops ``{frame: (N_f, 3)}`` into one :class:`TrackAggregate`."""
    frames = sorted(canonical_by_frame)
    parts = [_cloud(canonical_by_frame[f], f"frame {f}") for f in frames]
    pts = np.concatenate(parts, axis=0) if parts else np.zeros((0, 3))
    lab = np.concatenate([np.full(len(p), f, dtype=np.int64) for f, p in zip(frames, parts)]) if parts else \
        np.zeros(0, dtype=np.int64)
    return TrackAggregate(pts, lab)


def hidden_but_seen(others, own, radius: float, voxel: float) -> np.ndarray:
    """``H_t``: points of ``others`` (K, 3) farther than ``radius`` from every point of ``own`` (N, 3),
    thinned by :func:`voxel_thin` at ``voxel``. An empty ``own`` keeps every point. Returns (H, 3)."""
    o = _cloud(others, "others")
    if len(o) == 0:
        return o
    own_p = _cloud(own, "own")
    if len(own_p):
        d = cKDTree(own_p).query(o, k=1, distance_upper_bound=radius)[0]
        o = o[~np.isfinite(d)]  # query reports inf beyond the bound: those are the hidden points
    return voxel_thin(o, voxel)


@dataclass(frozen=True)
class SurfaceScore:
    """How well a completion covers target points.

    Attributes:
        n: number of target points.
        mean_dist: mean distance from a target point to the nearest completion point (NaN when n = 0).
        recall: {tau: share of target points within tau of the completion} (NaN when n = 0).
    """

    n: int
    mean_dist: float
    recall: dict[float, float]


def surface_recall(targets, completion, taus=(0.02, 0.05)) -> SurfaceScore:
    """Mean distance and recall at each ``tau`` from ``targets`` (T, 3) to ``completion`` (M >= 1, 3).

    A target point counts as recalled at tau when its nearest completion point is at distance <= tau.
    """
    return recall_from_distances(nearest_distances(targets, completion), taus)


def recall_from_distances(d, taus=(0.02, 0.05)) -> SurfaceScore:
    """:func:`surface_recall` from the (T,) target-to-completion distances (for callers that query one
    KD-tree of the completion for several target sets)."""
    d = np.asarray(d, dtype=np.float64)
    if len(d) == 0:
        return SurfaceScore(0, float("nan"), {float(t): float("nan") for t in taus})
    return SurfaceScore(len(d), float(d.mean()), shares_within(d, taus))


def fidelity(inputs, completion) -> tuple[float, float]:
    """``(l1, l2)``: mean distance (PCN) and mean squared distance (PoinTr) from each input point
    (N >= 1, 3) to its nearest completion point (M >= 1, 3)."""
    return fidelity_from_distances(nearest_distances(inputs, completion))


def fidelity_from_distances(d) -> tuple[float, float]:
    """:func:`fidelity` from the (N >= 1,) input-to-completion distances."""
    d = np.asarray(d, dtype=np.float64)
    if len(d) == 0:
        raise ValueError("inputs is empty")
    return float(d.mean()), float((d ** 2).mean())


def shares_within(d, taus) -> dict[float, float]:
    """{tau: share of the distances (n >= 1,) that are <= tau}: recall or precision at each tau."""
    d = np.asarray(d, dtype=np.float64)
    return {float(t): float(np.mean(d <= t)) for t in taus}


def precision(completion, target, taus=(0.02, 0.05)) -> dict[float, float]:
    """{tau: share of completion points (M >= 1, 3) within tau of ``target`` (T >= 1, 3)}."""
    return shares_within(nearest_distances(completion, target), taus)


def f_score(p: float, r: float) -> float:
    """Harmonic mean 2 p r / (p + r) of a precision and a recall (0 when both are 0)."""
    return 0.0 if p + r == 0 else 2.0 * p * r / (p + r)
