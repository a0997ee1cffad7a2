"""harness.inputs.track_heading: a track's dense crops turn its sparse, wrongly facing ones round, worked by hand."""
import numpy as np
import pytest

from harness.inputs.track_heading import FULL_POINTS, track_heading_turns, vote_track_headings
from kitti_io.boxes import Box


def test_a_sparse_crop_facing_against_its_track_is_turned_round():
    # track 1: four dense crops face 0.1 rad, the sparse one at frame 2 faces the other way; track 2 alone
    frames = [0, 1, 2, 3, 4, 2]
    tracks = [1, 1, 1, 1, 1, 2]
    yaws = [0.1, 0.12, 0.1 + np.pi, 0.08, 0.1, 0.1 + np.pi]
    n = [600, 600, 15, 600, 600, 15]
    turn = track_heading_turns(frames, tracks, yaws, n, window=2)
    # frame 2 of track 1: four voters of weight 1 against it, its own weight 0.03; track 2's crop has no voter
    assert turn.tolist() == [False, False, True, False, False, False]
    # each dense crop: three dense voters for it (weight 3 or fewer in the window), the sparse one against (0.03)
    assert not turn[[0, 1, 3, 4]].any()


def test_the_crops_own_weight_and_the_window_decide_by_hand():
    # a crop of 300 points (weight 0.6) against one voter of 400 points (0.8) one frame away: 0.8 > 0.6, turned;
    # against one of 250 points (0.5): kept
    assert track_heading_turns([0, 1], [7, 7], [0.0, 3.0], [300, 400], 1).tolist() == [True, False]
    assert track_heading_turns([0, 1], [7, 7], [0.0, 3.0], [300, 250], 1).tolist() == [False, True]
    # the same two crops 3 frames apart with window 2: no voter, nothing turned
    assert not track_heading_turns([0, 3], [7, 7], [0.0, 3.0], [300, 400], 2).any()
    # a heading 80 deg away agrees (less than 90 deg apart), 100 deg away disagrees
    a, b = np.radians(80.0), np.radians(100.0)
    assert not track_heading_turns([0, 1], [1, 1], [0.0, a], [10, FULL_POINTS], 1)[0]
    assert track_heading_turns([0, 1], [1, 1], [0.0, b], [10, FULL_POINTS], 1)[0]
    with pytest.raises(ValueError):
        track_heading_turns([0], [1], [0.0], [5], 0)


def test_boxes_turned_round_and_the_order_of_the_crops_does_not_matter():
    keys = [(0, 1), (1, 1), (2, 1), (1, 5)]
    boxes = [Box(10.0, 2.0, -1.6, 4.0, 1.7, 1.5, 3.0), Box(10.5, 2.0, -1.6, 4.0, 1.7, 1.5, 3.05),
             Box(11.0, 2.0, -1.6, 4.0, 1.7, 1.5, 3.1 - np.pi), Box(5.0, 0.0, -1.6, 4.0, 1.7, 1.5, 0.3)]
    n = [800, 800, 12, 50]
    out, turned = vote_track_headings(keys, boxes, n, 3)
    assert turned.tolist() == [False, False, True, False]
    assert out[2].yaw == pytest.approx(3.1) and (out[2].x, out[2].l, out[2].w) == (11.0, 4.0, 1.7)
    assert out[0] is boxes[0] and out[3] is boxes[3]
    order = [3, 1, 2, 0]
    out2, turned2 = vote_track_headings([keys[i] for i in order], [boxes[i] for i in order], [n[i] for i in order], 3)
    assert turned2.tolist() == turned[order].tolist()
