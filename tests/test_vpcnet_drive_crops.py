"""Training pairs from simulated drives: crops of the drive's vehicles with their true shapes."""
import numpy as np
import pytest
from scipy.spatial import cKDTree

from vpcnet.data import DataConfig, load_split
from vpcnet.drive_crops import KIND_DRIVE, drive_seed

TINY = DataConfig(n_train=2, n_val=1, n_test=1, gt_points=2048, depth_views=1, lidar_views=1,
                  sim_drives=1, sim_val_drives=0, sim_frames=2)


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    return load_split(TINY, "train", root=tmp_path_factory.mktemp("data"))


def test_drive_crops_join_the_train_split_after_the_procedural_shapes(split):
    drive = np.flatnonzero(split.kinds == KIND_DRIVE)
    assert len(drive) > 0 and (split.shape_index[drive] >= TINY.n_train).all()
    assert (split.shape_index[split.kinds != KIND_DRIVE] < TINY.n_train).all()
    assert len(split.gt) == split.shape_index.max() + 1 and split.gt.shape[1:] == (2048, 3)
    # Each drive sample's seed names its drive and track, far from every procedural seed.
    assert (split.seeds[TINY.n_train:] // 10_000 == drive_seed("train", 0)).all()
    assert TINY.key() != DataConfig().key() and DataConfig(sim_frames=7).key() == DataConfig().key()


def test_drive_crops_lie_on_their_true_shape(split):
    """The simulator knows each vehicle's surface: a crop's points (canonical frame) lie on its gt cloud,
    up to the scanner's range noise and the gt sampling (2048 points: spacing ~0.03 car lengths)."""
    for i in np.flatnonzero(split.kinds == KIND_DRIVE):
        p = split.partial(i)
        d = cKDTree(split.gt[split.shape_index[i]]).query(p)[0]
        assert np.median(d) < 0.03, (i, np.median(d))
        assert (np.abs(p[:, 0]) <= 0.5 + 1e-6).all()


def test_no_drive_crops_in_the_test_split(tmp_path):
    with pytest.raises(ValueError):
        drive_seed("test", 0)
    assert TINY.drives("test") == 0


def test_a_mix_with_drives_reuses_the_procedural_chunks(tmp_path):
    """Adding drives to a config keeps its shapes' cache folder: the shape chunks built without drives are the
    ones the mix loads (not rebuilt), and the drive chunks live apart, under the whole config's key."""
    plain = DataConfig(n_train=2, n_val=1, n_test=1, gt_points=2048, depth_views=1, lidar_views=1)
    first = load_split(plain, "train", root=tmp_path)
    shape_chunks = sorted((tmp_path / plain.shape_key()).glob("train_*.npz"))
    stamps = [p.stat().st_mtime_ns for p in shape_chunks]
    mixed = load_split(TINY, "train", root=tmp_path)
    assert TINY.shape_key() == plain.shape_key() == plain.key() and TINY.key() != plain.key()
    assert [p.stat().st_mtime_ns for p in shape_chunks] == stamps
    assert sorted((tmp_path / plain.shape_key()).glob("train_*.npz")) == shape_chunks
    assert [p.name for p in (tmp_path / TINY.key()).glob("*.npz")] == ["train_drive_0000.npz"]
    proc = mixed.kinds != KIND_DRIVE
    np.testing.assert_array_equal(mixed.points[:first.offsets[-1]], first.points)
    assert proc.sum() == len(first) and (mixed.shape_index[proc] == first.shape_index).all()


def test_picked_drive_crops_span_each_track(split):
    """Up to k crops per drive track, the first and the last of the track among them, no procedural partial;
    with k at least the track's crop count, every crop."""
    from vpcnet.evaluate import pick_drive_crops

    drive = np.flatnonzero(split.kinds == KIND_DRIVE)
    tracks = {s: drive[split.shape_index[drive] == s] for s in np.unique(split.shape_index[drive])}
    np.testing.assert_array_equal(np.sort(pick_drive_crops(split, 10_000)), drive)
    two = pick_drive_crops(split, 2)
    assert (split.kinds[two] == KIND_DRIVE).all()
    for s, idx in tracks.items():
        mine = two[split.shape_index[two] == s]
        assert list(mine) == ([idx[0], idx[-1]] if len(idx) > 1 else [idx[0]])
