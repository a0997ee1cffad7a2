"""Box-error training (vpcnet.box_error) and the canonical-frame change of a wrong box (kitti_io.canonical)."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from kitti_io.boxes import Box
from kitti_io.canonical import apply_box_change, box_change, to_canonical
from vpcnet.box_error import BoxErrorDraw, apply_box_errors, draw_box_errors


def test_box_change_maps_the_labels_canonical_frame_onto_the_wrong_boxes():
    rng = np.random.default_rng(3)
    for _ in range(20):
        label = Box(*rng.uniform([-30, -30, -2], [30, 30, -1]), *rng.uniform([3, 1.5, 1.3], [5, 2, 1.8]),
                    rng.uniform(-np.pi, np.pi))
        wrong = Box(label.x + rng.normal(0, 0.3), label.y + rng.normal(0, 0.3), label.z + rng.normal(0, 0.1),
                    3.88, 1.63, 1.53, rng.uniform(-np.pi, np.pi))
        p = rng.normal(size=(40, 3)) * 2 + label.center
        np.testing.assert_allclose(apply_box_change(to_canonical(p, label), *box_change(label, wrong)),
                                   to_canonical(p, wrong), atol=1e-12)


def test_box_change_of_a_hand_worked_box():
    # The wrong box is turned +90 deg, 2 m ahead along velodyne x and half as long: the label's nose,
    # 2 m ahead of its centre, sits at the wrong box's centre.
    label = Box(0.0, 0.0, 0.0, 4.0, 2.0, 1.0, 0.0)
    wrong = Box(2.0, 0.0, 0.0, 2.0, 2.0, 1.0, np.pi / 2)
    dyaw, scale, shift = box_change(label, wrong)
    assert dyaw == pytest.approx(-np.pi / 2) and scale == 2.0
    # The label's centre (0, 0, 0.5) is 2 m behind the wrong box's centre along velodyne x = the wrong
    # box's -y axis, i.e. +1 wrong-box length along its y: canonical z = +1 (y and z swapped).
    np.testing.assert_allclose(shift, [0.0, 0.0, 1.0], atol=1e-12)
    nose = np.array([[0.5, 0.0, 0.0]])  # the label's front, canonical
    np.testing.assert_allclose(apply_box_change(nose, dyaw, scale, shift), [[0.0, 0.0, 0.0]], atol=1e-12)


def _table(tmp_path, rows):
    t = pd.DataFrame(rows, columns=["dyaw", "scale", "shift_x", "shift_y", "shift_z"])
    path = tmp_path / "errors.csv"
    t.to_csv(path, index=False)
    return str(path)


def test_draw_resamples_the_centred_table_with_its_flipped_share(tmp_path):
    # Two measured crops: a turn of +0.1 rad and a flipped box turned by pi - 0.1 (-0.1 mod pi); scales e^0.1, e^-0.1.
    path = _table(tmp_path, [[0.1, np.exp(0.1), 0.02, 0.0, 0.01], [np.pi - 0.1, np.exp(-0.1), -0.02, 0.0, -0.01]])
    dyaw, scale, shift = draw_box_errors(np.random.default_rng(0), 20000, BoxErrorDraw(path, tail=1.0, clean=0.0))
    turn = np.mod(dyaw + np.pi / 2, np.pi) - np.pi / 2
    np.testing.assert_allclose(np.abs(turn), 0.1, atol=1e-12)  # median 0: the table is already centred
    assert abs((np.abs(dyaw) > np.pi / 2).mean() - 0.5) < 0.02  # the table's flipped share
    np.testing.assert_allclose(np.abs(np.log(scale)), 0.1, atol=1e-12)
    np.testing.assert_allclose(np.abs(shift[:, 0]), 0.02, atol=1e-12)
    assert abs((turn > 0).mean() - 0.5) < 0.02 and abs(np.mean(shift[:, 2] > 0) - 0.5) < 0.02  # mirrored


def test_draw_tail_clean_and_flip_settings(tmp_path):
    path = _table(tmp_path, [[0.1, 1.0, 0.0, 0.0, 0.0], [-0.1, 1.0, 0.0, 0.0, 0.0]])
    dyaw, scale, shift = draw_box_errors(np.random.default_rng(1), 20000, BoxErrorDraw(path, tail=1.5, flip=0.0,
                                                                                        clean=0.25))
    clean = (dyaw == 0) & (scale == 1) & (shift == 0).all(axis=1)
    assert abs(clean.mean() - 0.25) < 0.02
    a = np.abs(dyaw[~clean])
    assert a.min() >= 0.1 - 1e-12 and a.max() <= 0.15 + 1e-12 and a.max() > 0.149  # factor in [1, 1.5]
    with pytest.raises(ValueError):
        BoxErrorDraw(path, tail=0.5)


def test_apply_moves_partial_and_truth_alike():
    rng = np.random.default_rng(2)
    part, truth = rng.normal(size=(30, 3)), rng.normal(size=(50, 3))
    dyaw, scale, shift = np.array([0.4]), np.array([1.1]), np.array([[0.05, 0.0, -0.02]])
    (p2,), (t2,) = apply_box_errors([part], dyaw, scale, shift), apply_box_errors([truth], dyaw, scale, shift)
    c, s = np.cos(0.4), np.sin(0.4)
    turn = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])  # a +z velodyne turn, in canonical (x, y up, z) axes
    np.testing.assert_allclose(p2, 1.1 * part @ turn.T + shift[0], atol=1e-6)
    np.testing.assert_allclose(t2, 1.1 * truth @ turn.T + shift[0], atol=1e-6)


def test_sample_batch_moves_each_partial_with_its_truth(tmp_path):
    from vpcnet.data import SplitData
    from vpcnet.train import sample_batch

    rng = np.random.default_rng(4)
    gt = rng.normal(size=(2, 64, 3)).astype(np.float32)
    parts = [gt[0, :10], gt[1, :7]]  # each partial is a subset of its truth
    split = SplitData(gt=gt, seeds=np.arange(2), body_types=np.array(["a", "b"]), points=np.concatenate(parts),
                      offsets=np.array([0, 10, 17]), shape_index=np.arange(2), kinds=np.zeros(2, np.int8),
                      ranges=np.full(2, np.nan, np.float32))
    path = _table(tmp_path, [[0.3, 1.2, 0.05, 0.0, 0.02], [0.3 + np.pi, 1.2, 0.05, 0.0, 0.02]])
    plain = sample_batch(split, np.array([0, 1]), 64, 16, np.random.default_rng(9))
    moved = sample_batch(split, np.array([0, 1]), 64, 16, np.random.default_rng(9), box_error=BoxErrorDraw(path))
    for b, n in enumerate((10, 7)):
        # The same points are drawn; one rigid-plus-scale map takes the plain batch to the moved one, for the
        # partial and both truths alike (least squares on the partial, checked on the truths).
        src, dst = plain[0][b, :n].numpy().astype(np.float64), moved[0][b, :n].numpy().astype(np.float64)
        A = np.column_stack([src, np.ones(n)])
        M = np.linalg.lstsq(A, dst, rcond=None)[0]
        for k in (2, 3):
            g0, g1 = plain[k][b].numpy().astype(np.float64), moved[k][b].numpy().astype(np.float64)
            np.testing.assert_allclose(np.column_stack([g0, np.ones(len(g0))]) @ M, g1, atol=1e-4)
    assert not np.allclose(plain[2].numpy(), moved[2].numpy())


def test_named_draws_of_the_training_config():
    from vpcnet.train import TrainConfig

    assert TrainConfig().box_error_draw() is None
    be, nf = (TrainConfig(box_error="detected").box_error_draw(),
              TrainConfig(box_error="detected_noflip").box_error_draw())
    assert be.table == nf.table and be.flip is None and nf.flip == 0.0
    dyaw, _, _ = draw_box_errors(np.random.default_rng(0), 5000, nf)
    assert np.abs(dyaw).max() <= np.pi / 2 + 1e-12  # no 180-deg turn, and the stretched turns clipped at 90 deg
    dyaw, _, _ = draw_box_errors(np.random.default_rng(0), 5000, be)
    assert 0.45 < (np.abs(dyaw) > np.pi / 2).mean() < 0.6  # the table's flipped share, 0.52
    with pytest.raises(ValueError):
        TrainConfig(box_error="sometimes")


def test_the_wide_draw_adds_a_uniform_turn(tmp_path):
    path = _table(tmp_path, [[0.0, 1.0, 0.0, 0.0, 0.0]])  # one measured crop: no error at all
    dyaw, _, _ = draw_box_errors(np.random.default_rng(3), 20000, BoxErrorDraw(path, flip=0.0, clean=0.0,
                                                                              yaw_spread_deg=15.0))
    assert np.abs(dyaw).max() <= np.radians(15.0) and np.abs(dyaw).max() > np.radians(14.9)
    assert abs(np.mean(np.abs(dyaw)) - np.radians(7.5)) < np.radians(0.2)  # uniform in +-15 deg


def test_the_named_wide_draws_spread_the_turn_by_15_and_30_deg():
    from vpcnet.train import TrainConfig

    assert TrainConfig(box_error="detected_wide").box_error_draw().yaw_spread_deg == 15.0
    w30 = TrainConfig(box_error="detected_wide30").box_error_draw()
    assert w30.yaw_spread_deg == 30.0 and w30.flip is None and w30.table == TrainConfig(
        box_error="detected").box_error_draw().table


def test_the_swap_draw_turns_a_share_of_the_samples_anywhere_and_leaves_the_others_as_the_wide_draw(tmp_path):
    from vpcnet.train import TrainConfig

    path = _table(tmp_path, [[0.0, 1.0, 0.0, 0.0, 0.0]])  # one measured crop: no error at all
    swap = BoxErrorDraw(path, flip=0.0, clean=0.0, yaw_spread_deg=15.0, any_turn=0.25)
    dyaw, _, _ = draw_box_errors(np.random.default_rng(4), 40000, swap)
    far = np.abs(dyaw) > np.radians(15.0)
    # a uniform turn in +-90 deg lands beyond +-15 deg with probability 5/6: 0.25 * 5/6 of the samples
    assert abs(far.mean() - 0.25 * 5 / 6) < 0.01
    assert np.abs(dyaw).max() <= np.pi / 2
    hist, _ = np.histogram(np.abs(dyaw[far]), bins=5, range=(np.radians(15.0), np.pi / 2))
    assert hist.min() > 0.8 * hist.mean()  # uniform beyond the spread
    # the other draws keep their random streams: no extra draw from rng unless any_turn is set
    a, _, _ = draw_box_errors(np.random.default_rng(5), 100, BoxErrorDraw(path, yaw_spread_deg=15.0))
    b, _, _ = draw_box_errors(np.random.default_rng(5), 100, BoxErrorDraw(path, yaw_spread_deg=15.0, any_turn=0.0))
    assert np.array_equal(a, b)
    named = TrainConfig(box_error="detected_swap").box_error_draw()
    assert named.any_turn == 0.25 and named.yaw_spread_deg == 15.0 and named.flip is None
    with pytest.raises(ValueError):
        BoxErrorDraw(path, any_turn=1.5)
