"""scripts/oracle_merge.py: the refiner merges applied to a known 'true shape'."""

import numpy as np

from oracle_merge import MERGES, oracle_outputs


def test_merges_of_a_grid_with_an_input_layer_above_its_left_half():
    """The thin/swap test geometry (tests/test_vpcnet_model.py): 'truth' a 32 x 32 grid of the unit square,
    the input a finer grid 0.05 above its left half. truth is returned as given; every merge returns 1,024
    points, each either a truth point or an input point; swap takes exactly the 544 covered truth points out
    and 544 input points in."""
    g = (np.arange(32) + 0.5) / 32
    truth = np.array([[x, y, 0.0] for x in g for y in g])
    f = (np.arange(48) + 0.5) / 96
    seen = np.array([[x, y * 2, 0.05] for x in f for y in f])
    outs = oracle_outputs(seen, truth)
    assert list(outs) == list(MERGES)
    assert np.array_equal(outs["truth"], truth)
    for label, out in outs.items():
        assert out.shape == (1024, 3)
        assert np.isin(np.round(out[:, 2], 6), [0.0, 0.05]).all(), label
    assert (np.isclose(outs["truth + input, swap"][:, 2], 0.05)).sum() == 544
