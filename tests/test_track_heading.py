"""harness.inputs.track_heading: a track's dense crops turn its sparse, wrongly facing ones, worked by hand."""
import numpy as np
import pytest

from harness.inputs.track_heading import FULL_POINTS, track_heading_quarters, vote_track_headings
from kitti_io.boxes import Box


def test_a_sparse_crop_facing_against_or_across_its_track_is_turned():
    # track 1: four dense crops face 0.1 rad, the sparse one at frame 2 the other way; track 2's crop alone;
    # track 3: the same with the sparse crop's axes swapped (a quarter turn off)
    frames = [0, 1, 2, 3, 4, 2, 0, 1, 2, 3]
    tracks = [1, 1, 1, 1, 1, 2, 3, 3, 3, 3]
    yaws = [0.1, 0.12, 0.1 + np.pi, 0.08, 0.1, 0.1 + np.pi, 0.5, 0.5, 0.5 + np.pi / 2, 0.5]
    n = [600, 600, 15, 600, 600, 15, 600, 600, 15, 600]
    q = track_heading_quarters(frames, tracks, yaws, n, window=2)
    # frame 2 of track 1: four voters of weight 1 for the turn round against its own weight 0.03; track 2: no voter;
    # frame 2 of track 3: three voters for a turn by 270 deg (back onto 0.5 rad)
    assert q.tolist() == [0, 0, 2, 0, 0, 0, 0, 0, 3, 0]


def test_the_crops_own_weight_and_the_window_decide_by_hand():
    # a crop of 300 points (weight 0.6) at 0 rad and one of 400 (0.8) at 3.0 rad, one frame apart. For the first,
    # the scores of no turn / a turn round are 0.8 cos 3.0 + 0.6 = -0.192 and -0.8 cos 3.0 - 0.6 = +0.192 (quarter
    # turns: +-0.8 sin 3.0 = +-0.113): turned round; the second keeps its box (0.8 + 0.6 cos 3.0 = +0.206 best)
    assert track_heading_quarters([0, 1], [7, 7], [0.0, 3.0], [300, 400], 1).tolist() == [2, 0]
    # with 250 points (0.5) for the second: the first keeps its box (+0.105 against -0.105 and +0.071), the second
    # turns round (+0.094 against -0.094 and +-0.085)
    assert track_heading_quarters([0, 1], [7, 7], [0.0, 3.0], [300, 250], 1).tolist() == [0, 2]
    # the same two crops 3 frames apart with window 2: no voter, nothing turned
    assert not track_heading_quarters([0, 3], [7, 7], [0.0, 3.0], [300, 400], 2).any()
    # a sparse crop (10 points, weight 0.02) against one full voter 30, 80, 100 and 170 deg away
    got = [int(track_heading_quarters([0, 1], [1, 1], [0.0, np.radians(d)], [10, FULL_POINTS], 1)[0])
           for d in (30.0, 80.0, 100.0, 170.0, -80.0)]
    assert got == [0, 1, 1, 2, 3]
    with pytest.raises(ValueError):
        track_heading_quarters([0], [1], [0.0], [5], 0)


def test_boxes_turned_about_their_centres_and_the_order_of_the_crops_does_not_matter():
    keys = [(0, 1), (1, 1), (2, 1), (1, 5)]
    boxes = [Box(10.0, 2.0, -1.6, 4.0, 1.7, 1.5, 3.0), Box(10.5, 2.0, -1.6, 4.0, 1.7, 1.5, 3.05),
             Box(11.0, 2.0, -1.6, 4.0, 1.7, 1.5, 3.1 - np.pi), Box(5.0, 0.0, -1.6, 4.0, 1.7, 1.5, 0.3)]
    n = [800, 800, 12, 50]
    out, q = vote_track_headings(keys, boxes, n, 3)
    assert q.tolist() == [0, 0, 2, 0]
    assert out[2].yaw == pytest.approx(3.1) and (out[2].x, out[2].y, out[2].l, out[2].w) == (11.0, 2.0, 4.0, 1.7)
    assert out[0] is boxes[0] and out[3] is boxes[3]
    order = [3, 1, 2, 0]
    _, q2 = vote_track_headings([keys[i] for i in order], [boxes[i] for i in order], [n[i] for i in order], 3)
    assert q2.tolist() == q[order].tolist()
