"""Which way a vehicle faces, voted by its own track: a tracker's orientation correction (issue 31).

A box fitted to a sparse crop often faces the wrong way: with detected boxes, ``harness pose`` finds 44% of the
crops under 20 points turned round even in the learned corrector's boxes (``+canon``), against 0% of those with 500
points or more. A vehicle does not turn round between frames a few tenths of a second apart, so the boxes of one
track should agree about it, and the dense crops of a track can settle it for the sparse ones.

For each crop, the other crops of its track at most ``window`` frames away vote on four headings, the crop's own
and its turns by 90, 180 and 270 deg: each voter scores a heading by the cosine of its difference to the voter's
own, with the weight ``min(n, FULL_POINTS) / FULL_POINTS`` of its point count ``n``; the crop's own box adds its
weight times the cosine of the turn itself (a prior for keeping it: +w for no turn, -w for the turn round, 0 for a
quarter turn), and the heading with the highest score is kept (no turn on a tie). A turn round settles the
180-deg ambiguity of a fit; a quarter turn a box whose axes were swapped (its length laid along the vehicle's
width; 12-13% of the detected boxes, most of them on crops under 100 points). Only the heading changes: the box
turns about its centre, its sizes stay. Every decision reads the boxes as given, so the answer does not depend on
the order of the crops and one wrong box cannot carry a chain of turns. It is the orientation correction of
trackers such as AB3DMOT (a detection more than 90 deg from its track's heading is turned round), with the track's
heading replaced by the point-weighted vote of its neighbours, since no motion model is run here. Headings are
compared in each frame's sensor coordinates, so the ego vehicle's own turn over the window must stay well under
45 deg (at 10 Hz a window of 10 frames is one second either way). No label is read: the tracks are what a tracker
gives.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from kitti_io.boxes import Box

__all__ = ["FULL_POINTS", "track_heading_quarters", "vote_track_headings"]

#: a crop with this many points or more votes with the full weight 1 (``harness pose``: none of them turned round)
FULL_POINTS = 500


def track_heading_quarters(frames, track_ids, yaws, num_points, window: int) -> np.ndarray:
    """By how many quarter turns (counter-clockwise, 0-3) each crop's track turns its box: (K,) int.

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
    quarters = np.zeros(len(yaws), dtype=np.int64)
    turns = np.arange(4) * (np.pi / 2)
    for t in np.unique(tracks):
        idx = np.flatnonzero(tracks == t)
        near = (np.abs(frames[idx, None] - frames[None, idx]) <= window) & ~np.eye(len(idx), dtype=bool)
        diff = yaws[idx, None, None] + turns[None, None, :] - yaws[None, idx, None]  # (crop, voter, turn)
        score = (near[:, :, None] * w[None, idx, None] * np.cos(diff)).sum(axis=1)
        score = score + w[idx, None] * np.round(np.cos(turns))[None, :]
        best = np.argmax(score, axis=1)
        keep = score[np.arange(len(idx)), best] <= score[:, 0] + 1e-12  # a tie keeps the box
        quarters[idx] = np.where(keep, 0, best)
    return quarters


def vote_track_headings(keys, boxes: list[Box], num_points, window: int) -> tuple[list[Box], np.ndarray]:
    """``boxes`` of the crops ``keys`` ((frame, track_id) each) turned about their centres by the quarter turns
    their tracks choose (:func:`track_heading_quarters`), sizes kept; and those quarter turns ((K,) int)."""
    keys = list(keys)
    q = track_heading_quarters([k[0] for k in keys], [k[1] for k in keys], [b.yaw for b in boxes], num_points,
                               window)
    out = [replace(b, yaw=float(np.arctan2(np.sin(b.yaw + k * np.pi / 2), np.cos(b.yaw + k * np.pi / 2)))) if k else b
           for b, k in zip(boxes, q)]
    return out, q
