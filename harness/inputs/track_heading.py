"""Which way a vehicle faces, voted by its own track: a tracker's orientation correction (issue 31).

A box fitted to a sparse crop often faces the wrong way: with detected boxes, ``harness pose`` finds 44% of the
crops under 20 points turned round even in the learned corrector's boxes (``+canon``), against 0% of those with 500
points or more. A vehicle does not turn round between frames a few tenths of a second apart, so the boxes of one
track should agree about it, and the dense crops of a track can settle it for the sparse ones.

For each crop, the other crops of its track at most ``window`` frames away vote: each says whether the crop's
heading agrees with its own (less than 90 deg apart), with the weight ``min(n, FULL_POINTS) / FULL_POINTS`` of its
point count ``n``. The crop is turned round (yaw + pi, nothing else changed) when the weighted votes against it
exceed those for it by more than its own weight. Every decision reads the boxes as given, so the answer does not
depend on the order of the crops and one wrong box cannot carry a chain of turns. It is the orientation correction
of trackers such as AB3DMOT (a detection more than 90 deg from its track's heading is turned round), with the
track's heading replaced by the point-weighted vote of its neighbours, since no motion model is run here. Headings
are compared in each frame's sensor coordinates, so the ego vehicle's own turn over the window must stay well
under 90 deg (at 10 Hz a window of 10 frames is one second). No label is read: the tracks are what a tracker gives.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from kitti_io.boxes import Box

__all__ = ["FULL_POINTS", "track_heading_turns", "vote_track_headings"]

#: a crop with this many points or more votes with the full weight 1 (``harness pose``: none of them turned round)
FULL_POINTS = 500


def track_heading_turns(frames, track_ids, yaws, num_points, window: int) -> np.ndarray:
    """Which crops their track turns round: (K,) bool.

    Args:
        frames, track_ids: (K,) ints, each crop's frame and track.
        yaws: (K,) its box's yaw (radians, its frame's sensor coordinates).
        num_points: (K,) its point count (the weight of its vote).
        window: the crops of the same track at most this many frames away vote (>= 1).
    """
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    frames, tracks = np.asarray(frames, dtype=np.int64), np.asarray(track_ids, dtype=np.int64)
    yaws = np.asarray(yaws, dtype=np.float64)
    w = np.minimum(np.asarray(num_points, dtype=np.float64), FULL_POINTS) / FULL_POINTS
    turn = np.zeros(len(yaws), dtype=bool)
    for t in np.unique(tracks):
        idx = np.flatnonzero(tracks == t)
        near = (np.abs(frames[idx, None] - frames[None, idx]) <= window) & ~np.eye(len(idx), dtype=bool)
        agree = np.where(np.cos(yaws[idx, None] - yaws[None, idx]) >= 0.0, 1.0, -1.0)
        vote = (near * agree * w[None, idx]).sum(axis=1)
        turn[idx] = vote < -w[idx]
    return turn


def vote_track_headings(keys, boxes: list[Box], num_points, window: int) -> tuple[list[Box], np.ndarray]:
    """``boxes`` of the crops ``keys`` ((frame, track_id) each) with the ones their track turns round
    (:func:`track_heading_turns`) turned by 180 deg; and which were turned ((K,) bool)."""
    keys = list(keys)
    turn = track_heading_turns([k[0] for k in keys], [k[1] for k in keys], [b.yaw for b in boxes], num_points,
                               window)
    out = [replace(b, yaw=float(np.arctan2(-np.sin(b.yaw), -np.cos(b.yaw)))) if f else b  # yaw + pi, wrapped
           for b, f in zip(boxes, turn)]
    return out, turn
