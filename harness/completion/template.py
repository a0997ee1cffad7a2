"""The "template" baseline: one fixed car shape put in each box, no network.

The template is a mixture of a few procedural cars (:data:`TEMPLATE_VEHICLES`, fixed seeds and body
types of :func:`kitti_io.sim.vehicles.make_vehicle`): each car's surface is sampled uniformly
(:func:`kitti_io.sim.sampling.sample_vehicle_canonical`, ``n_points / K`` points each, sampling seed =
the vehicle seed) in its canonical frame, and its body box (without mirrors) is stretched to the unit
cube (x, y, z in [-0.5, 0.5]: length, height, width). The union of these equal-size samples is a
uniform sample of the cars' mean surface density, a fixed "average car". It is made once per process
and per ``n_points`` (and, when a folder is given, cached there as ``.npy``).

:func:`place_template` stretches it into a box (length l, height h, width w) and maps it to the
velodyne frame with :func:`kitti_io.canonical.from_canonical`. Because it carries nothing of the crop
but its box, registration of templates shows how much of the completed registration comes from the
box alone.
"""
from __future__ import annotations

import hashlib
import json
from functools import lru_cache
from pathlib import Path

import numpy as np

from kitti_io.boxes import Box
from kitti_io.canonical import from_canonical

__all__ = ["TEMPLATE_VEHICLES", "template_canonical", "template_fingerprint", "place_template"]

# (seed, body type): passenger cars of the procedural generator, a fixed list.
TEMPLATE_VEHICLES: tuple[tuple[int, str], ...] = (
    (0, "sedan"), (1, "sedan"), (2, "hatchback"), (3, "wagon"), (4, "coupe"), (5, "suv"),
    (6, "sedan"), (7, "hatchback"),
)


def template_fingerprint(n_points: int = 1024) -> str:
    """Hex digest naming the template (its vehicle list and size), for cache keys."""
    text = json.dumps({"template": [list(v) for v in TEMPLATE_VEHICLES], "n_points": int(n_points), "version": 1})
    return hashlib.sha256(text.encode()).hexdigest()


@lru_cache(maxsize=4)
def _template(n_points: int) -> np.ndarray:
    from kitti_io.sim.sampling import sample_vehicle_canonical
    from kitti_io.sim.vehicles import make_vehicle

    k = len(TEMPLATE_VEHICLES)
    counts = [n_points // k + (1 if i < n_points % k else 0) for i in range(k)]
    parts = []
    for (seed, body), n in zip(TEMPLATE_VEHICLES, counts):
        mesh = make_vehicle(seed, body)
        q = sample_vehicle_canonical(mesh, n=n, seed=seed)
        # canonical: x / l, y (up) / l, z (across) / l -> unit cube of the body box
        q = q * np.array([1.0, mesh.length / mesh.height, mesh.length / mesh.width])
        parts.append(q)
    out = np.concatenate(parts, axis=0)
    out.setflags(write=False)
    return out


def template_canonical(n_points: int = 1024, cache_dir: str | Path | None = None) -> np.ndarray:
    """The template, (n_points, 3) float64, normalised canonical frame: the body box is the unit cube.

    Axes as the canonical frame (x along the length, y up, z across), each scaled so that the cars'
    body boxes span [-0.5, 0.5] (side mirrors reach a little beyond in z).
    """
    if n_points < len(TEMPLATE_VEHICLES):
        raise ValueError(f"n_points must be >= {len(TEMPLATE_VEHICLES)}, got {n_points}")
    if cache_dir is not None:
        path = Path(cache_dir) / f"template_{template_fingerprint(n_points)[:16]}.npy"
        if path.is_file():
            return np.load(path)
        from harness.runs.run_folder import save_npy, writing

        out = _template(int(n_points))
        with writing(path.parent):
            path.parent.mkdir(parents=True, exist_ok=True)
        save_npy(path, out)
        return out.copy()
    return _template(int(n_points)).copy()


def place_template(box: Box, template: np.ndarray) -> np.ndarray:
    """The template stretched into ``box``: (M, 3) float64, velodyne frame.

    Args:
        box: the box (velodyne frame); the template's body box becomes this box.
        template: (M, 3) from :func:`template_canonical` (unit-cube normalised canonical frame).
    """
    q = np.asarray(template, dtype=np.float64) * np.array([1.0, box.h / box.l, box.w / box.l])
    return from_canonical(q, box)
