"""The transform cells of a registration run's ``pairs.csv`` and its progress log (docs/design.md, pairs.csv): a 4x4
homogeneous matrix as 16 exact numbers, and the 12-number (R, t) form the pair log keeps. Pure numpy; re-exported by
:mod:`harness.protocols.registration`, kept apart so that the run's module holds the run."""
from __future__ import annotations

import numpy as np

__all__ = ["transform_from_list", "transform_text", "transform_from_text"]


def transform_from_list(v) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of the 12-number (R row-major, t) form stored in the progress file: (R (3, 3), t (3,))."""
    a = np.asarray(v, dtype=np.float64)
    return a[:9].reshape(3, 3), a[9:12]


def transform_text(R, t) -> str:
    """The 4x4 homogeneous matrix of ``R`` (3, 3) and ``t`` (3,) as a ``pairs.csv`` transform cell: 16 numbers,
    row-major (the last row ``0.0 0.0 0.0 1.0``), each ``repr(float)``, joined by single spaces
    (:data:`harness.protocols.registration.PAIR_COLUMNS`; :func:`transform_from_text` reads it back exactly)."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=np.float64).reshape(3, 3)
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return " ".join(repr(float(v)) for v in T.ravel())


def transform_from_text(text: str) -> np.ndarray:
    """The (4, 4) float64 matrix of a ``pairs.csv`` transform cell (:func:`transform_text`): it maps frame_a's
    velodyne coordinates onto frame_b's (``T @ [p, 1]``).

    Raises:
        ValueError: not 16 numbers separated by spaces (an empty cell, a pair not registered, included).
    """
    parts = str(text).split() if isinstance(text, str) else []
    if len(parts) != 16:
        raise ValueError(f"a transform cell holds 16 numbers separated by spaces, got {text!r}")
    return np.array([float(v) for v in parts], dtype=np.float64).reshape(4, 4)
