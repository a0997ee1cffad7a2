"""Training pairs from simulated drives: every crop of a vehicle in a ``kitti-io simulate`` drive, with the
vehicle's true shape (the drive's ``gt/<track_id>.npy``) as its ground truth.

Such crops have what the procedural partials of :mod:`vpcnet.data` lack: occlusion by other cars, parked
rows and trees, the HDL-64E pattern at every range and the box a labeller would draw, exactly as the
harness cuts real KITTI crops (:func:`kitti_io.crops.frame_crops`, then :func:`kitti_io.canonical.to_canonical`).

Drives are simulated on first use under ``<data cache>/drives`` with seeds from :data:`DRIVE_SEED_BASE`
(train) and :data:`DRIVE_SEED_BASE` + 500,000 (val), far from the seeds of the ``sim_NN`` drives (0-99),
so no drive the harness reports on is ever trained on.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

DRIVE_SEED_BASE = {"train": 1_000_000, "val": 1_500_000}
KIND_DRIVE = 2  # ShapeSamples.kinds: 0 depth view, 1 lone LiDAR scan, 2 crop of a simulated drive


def drive_seed(split: str, k: int) -> int:
    """The simulation seed of the k-th training or validation drive."""
    if split not in DRIVE_SEED_BASE:
        raise ValueError(f"simulated drives are used in the train and val splits only, not {split!r}")
    return DRIVE_SEED_BASE[split] + k


def drive_samples(root: str | Path, drive: int, gt_points: int, min_points: int, max_points: int,
                  seed_base: int = 0, classes: tuple[str, ...] = ("Car", "Van")) -> list:
    """One :class:`vpcnet.shape_samples.ShapeSamples` per labelled vehicle track of a simulated drive.

    Args:
        root: the KITTI root holding the drive (``raw/<SIM_DATE>/<SIM_DATE>_drive_<drive>_sync``).
        gt_points: points of each complete cloud (the drive's 16,384 gt points, subsampled when fewer).
        min_points, max_points: crops with fewer points are left out; larger ones are subsampled.
        seed_base: added to the track id to give each sample's ``seed`` (unique across drives and splits).

    Returns:
        ShapeSamples with ``seed`` = seed_base + the track id, ``gt`` (gt_points, 3) float32 canonical, ``partials``
        (N_i, 3) float32 canonical crops in frame order, ``kinds`` all :data:`KIND_DRIVE`, ``ranges`` the
        horizontal range of each box centre in metres. Tracks without a crop of ``min_points`` are left out.
    """
    from kitti_io.canonical import to_canonical
    from kitti_io.crops import frame_crops
    from kitti_io.raw import RawDrive
    from kitti_io.sequences import SIM_DATE
    from kitti_io.sim.drive import drive_dir

    from .shape_samples import ShapeSamples

    d = RawDrive(Path(root) / "raw", SIM_DATE, drive)
    gt_dir = drive_dir(root, drive) / "gt"
    rng = np.random.default_rng(np.random.SeedSequence([drive, 0xC409]))
    by_track: dict[int, ShapeSamples] = {}
    for f in d.frames:
        for c in frame_crops(d, f, classes):
            if len(c.points) < min_points:
                continue
            if c.track_id not in by_track:
                gt = np.load(gt_dir / f"{c.track_id}.npy", allow_pickle=False)
                if len(gt) != gt_points:
                    gt = gt[np.sort(rng.choice(len(gt), gt_points, replace=len(gt) < gt_points))]
                by_track[c.track_id] = ShapeSamples(seed_base + int(c.track_id), c.type.lower(), gt.astype(np.float32))
            p = to_canonical(c.points[:, :3].astype(np.float64), c.box)
            if len(p) > max_points:
                p = p[np.sort(rng.choice(len(p), max_points, replace=False))]
            s = by_track[c.track_id]
            s.partials.append(p.astype(np.float32))
            s.kinds.append(KIND_DRIVE)
            s.ranges.append(float(np.hypot(c.box.x, c.box.y)))
    return [by_track[t] for t in sorted(by_track)]


def ensure_drive(root: str | Path, split: str, k: int, frames: int) -> int:
    """Simulate the k-th drive of ``split`` under ``root`` unless it is there; returns its drive number."""
    from kitti_io.sim.drive import simulate_drive

    drive = 5000 + (k if split == "train" else 2500 + k)
    simulate_drive(root, drive, frames=frames, seed=drive_seed(split, k), progress=False, replace_stale=True)
    return drive
