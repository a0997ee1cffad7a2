"""An outside completion method, as a user would bring one: mirror the car across its plane of symmetry.

Cars are left-right symmetric, so the classic completion without a network reflects the seen half across
the car's vertical mid-plane (canonical z -> -z, in the box's canonical frame) and keeps both. The method
reads only what ``harness export`` writes (cars/<id>.pcd, bboxes/<id>.txt, normalised by the box as
PoinTr's and GRNet's ``NormalizeObjectPose`` do) and writes its completions as ``<id>.npy`` in that
normalised frame, which is the project's canonical frame (README, *Exporting crops*). It is here to show,
and to test, the two ways an outside method enters the harness:

  # 1. files: complete the exported crops elsewhere, then evaluate the files
  harness export --seq S --out EXPORT
  python scripts/mirror_completion.py EXPORT EXPORT/mirror        # writes EXPORT/mirror/<id>.npy
  harness registration --seq S --model files:EXPORT/mirror --out DIR

  # 2. a plugin: the same method inside the harness, no files between
  PYTHONPATH=scripts harness registration --seq S --model mirror_completion:factory --out DIR

Both give the same completions (tests/test_completion_methods.py checks it). The crops' own points are
all kept; the mirror adds their reflections (2N points).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

MIRROR = np.array([1.0, 1.0, -1.0])  # canonical frame: x along the length, y up, z across


class Mirror:
    """The protocol of harness.completion.methods: canonical clouds in, canonical completions out."""

    name = "mirror"
    fingerprint = "mirror-symmetry-v1"

    def complete(self, clouds, boxes):
        return [np.vstack([c, c * MIRROR]) for c in clouds]


def factory() -> Mirror:
    return Mirror()


def normalize(points: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """PoinTr's NormalizeObjectPose, written again from its description: centre on the corners' (min + max)
    / 2, turn by the heading from corner 0 to corner 3, divide by that edge's length, swap y and z."""
    center = (corners.min(0) + corners.max(0)) / 2
    d = corners[3] - corners[0]
    yaw = np.arctan2(d[1], d[0])
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    q = (points - center) @ rot / np.linalg.norm(d[:2])
    return q[:, [0, 2, 1]]


def complete_export(export: Path, out: Path) -> int:
    """Complete every crop of the export folder ``export`` into ``out/<id>.npy``; returns how many."""
    import open3d as o3d

    out.mkdir(parents=True, exist_ok=True)
    method = Mirror()
    n = 0
    for pcd in sorted((export / "cars").glob("*.pcd")):
        points = np.asarray(o3d.io.read_point_cloud(str(pcd)).points, dtype=np.float64)
        corners = np.loadtxt(export / "bboxes" / f"{pcd.stem}.txt")
        (done,) = method.complete([normalize(points, corners)], [None])
        np.save(out / f"{pcd.stem}.npy", done)
        n += 1
    return n


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: python scripts/mirror_completion.py EXPORT_DIR OUT_DIR")
    print(f"{complete_export(Path(sys.argv[1]), Path(sys.argv[2]))} completions -> {sys.argv[2]}")
