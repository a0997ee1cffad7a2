"""Box-error training: the same draw of box error applied to a training partial and its complete shape.

A completion is made in the canonical frame of a box (kitti_io/canonical.py). Trained only in perfect boxes,
a network learns to put the car on the box's axes whatever its points say, and so carries the box's error
into every downstream task (issue 31). Here a training sample is moved as it would sit in a wrong box:
partial and truth alike, ``q' = scale * R(dyaw) q + shift`` (:func:`kitti_io.canonical.apply_box_change`), so
that the network learns to complete the car where its points are.

The draw (``vpcnet train --box-error detected``) resamples the errors the ``detected`` box source makes on
simulated validation drives, where the truth is known (``box_errors/detected_sim.csv``, made by
``scripts/box_error_distribution.py``; never from the real samples), with a wider tail:

* a measured crop is drawn uniformly; its turn modulo 180 deg, its shift and its log length ratio, each
  taken about the table's median (the median length ratio, 1.18 on the procedural vehicles against KITTI's
  class-mean car, is a property of the simulator's fleet, not of a detector, and is left out), are
  multiplied by a factor drawn uniformly in ``[1, tail]``;
* it is mirrored left-right with probability 1/2 (turn and cross shift change sign) and front-back with
  probability 1/2 (the shift along the length changes sign);
* it is turned by 180 deg with probability ``flip`` (default: the table's share of flipped boxes;
  ``--box-error detected_noflip``: never, so that the network keeps the box's heading and follows the rest,
  and the stretched turn is clipped to +-90 deg (``max_turn_deg``), so that no stretched axis swap becomes a
  turn round; with ``detected`` a turn near 90 deg can be stretched up to 135 deg);
* ``detected_wide`` adds to every turn a uniform one in +-``yaw_spread_deg`` = 15 deg: the measured turns are
  mostly tiny (median 2.2 deg), and a network trained on them alone hardly follows a turn of 5-10 deg
  (PCN trained with ``detected``: follow ratio 0.01 for yaw against 0.76 and 0.85 for shifts on the real
  sample, results/tracking_0000/follow); ``detected_wide30`` adds one in +-30 deg (PCN with ``detected_wide``
  followed half of a turn: does a wider prior let it follow more?);
* ``detected_swap`` is ``detected_wide`` with, on a share ``any_turn`` = 0.25 of the samples, the turn replaced by
  one drawn uniformly in +-90 deg (the turn round still drawn apart): the ``detected`` source swaps the box's
  axes on 12-13% of the crops of sim_01 and tracking_0000 (turns of 45-90 deg mod 180, most of them crops under
  100 points, 2.5-4.8% of those with 100-499), the table holds such turns on 5% of its crops, and a corrector
  trained on ``detected_wide`` undoes none of them (a 90 deg turn of a whole validation partial: median residual
  57-65 deg, session 10);
* with probability ``clean`` the sample keeps its perfect box.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from kitti_io.canonical import apply_box_change

TABLES_DIR = Path(__file__).parent / "box_errors"
#: TrainConfig.box_error / BoxTrainConfig.box_error
BOX_ERRORS = ("none", "detected", "detected_noflip", "detected_wide", "detected_wide30", "detected_swap")
TABLE_OF = {name: "detected_sim.csv" for name in BOX_ERRORS[1:]}
#: the draw's settings per name beyond its table (``detected_noflip``: the same errors, never turned by 180 deg)
DRAW_OF = {"detected": {}, "detected_noflip": {"flip": 0.0, "max_turn_deg": 90.0},
           "detected_wide": {"yaw_spread_deg": 15.0}, "detected_wide30": {"yaw_spread_deg": 30.0},
           "detected_swap": {"yaw_spread_deg": 15.0, "any_turn": 0.25}}


@dataclass(frozen=True)
class BoxErrorDraw:
    """Settings of the draw (module docstring). ``table``: a CSV of scripts/box_error_distribution.py."""

    table: str = str(TABLES_DIR / "detected_sim.csv")
    tail: float = 1.5
    flip: float | None = None
    clean: float = 0.1
    max_turn_deg: float | None = None
    yaw_spread_deg: float = 0.0
    any_turn: float = 0.0

    def __post_init__(self) -> None:
        if not self.tail >= 1.0:
            raise ValueError(f"tail must be >= 1, got {self.tail}")
        for k in ("flip", "clean", "any_turn"):
            v = getattr(self, k)
            if v is not None and not 0.0 <= v <= 1.0:
                raise ValueError(f"{k} must be in [0, 1], got {v}")


@lru_cache(maxsize=4)
def _table(path: str) -> dict[str, np.ndarray]:
    """The measured errors, centred: turn mod 180 deg (rad), shift (3,), log length ratio; and the flipped share."""
    import pandas as pd

    t = pd.read_csv(path)
    dyaw = t["dyaw"].to_numpy(np.float64)
    flipped = np.abs(dyaw) > np.pi / 2
    turn = np.mod(dyaw + np.pi / 2, np.pi) - np.pi / 2
    shift = t[["shift_x", "shift_y", "shift_z"]].to_numpy(np.float64)
    log_scale = np.log(t["scale"].to_numpy(np.float64))
    return {"turn": turn - np.median(turn), "shift": shift - np.median(shift, axis=0),
            "log_scale": log_scale - np.median(log_scale), "flipped_share": np.array(flipped.mean())}


def draw_box_errors(rng: np.random.Generator, n: int, draw: BoxErrorDraw = BoxErrorDraw()):
    """``n`` box errors.

    Returns:
        ``(dyaw (n,), scale (n,), shift (n, 3))``, canonical frame, for :func:`apply_box_errors`.
    """
    t = _table(draw.table)
    rows = rng.integers(0, len(t["turn"]), n)
    f = rng.uniform(1.0, draw.tail, n)
    lr = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    fb = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    p_flip = float(t["flipped_share"]) if draw.flip is None else draw.flip
    flip = rng.random(n) < p_flip
    clean = rng.random(n) < draw.clean
    turn = t["turn"][rows] * f * lr
    if draw.yaw_spread_deg:
        turn = turn + np.radians(draw.yaw_spread_deg) * rng.uniform(-1.0, 1.0, n)
    if draw.max_turn_deg is not None:
        turn = np.clip(turn, -np.radians(draw.max_turn_deg), np.radians(draw.max_turn_deg))
    if draw.any_turn:  # drawn only when asked, so that the other draws keep their random streams
        anyt = rng.random(n) < draw.any_turn
        turn = np.where(anyt, rng.uniform(-np.pi / 2, np.pi / 2, n), turn)
    dyaw = turn + np.where(flip, np.pi, 0.0)
    shift = t["shift"][rows] * f[:, None] * np.stack([fb, np.ones(n), lr], axis=1)
    scale = np.exp(t["log_scale"][rows] * f)
    dyaw[clean], scale[clean], shift[clean] = 0.0, 1.0, 0.0
    return dyaw, scale, shift


def apply_box_errors(clouds: list[np.ndarray], dyaw: np.ndarray, scale: np.ndarray,
                     shift: np.ndarray) -> list[np.ndarray]:
    """Each (N_i, 3) canonical cloud moved by its error (float32 out)."""
    return [apply_box_change(q, a, s, t).astype(np.float32) for q, a, s, t in zip(clouds, dyaw, scale, shift)]
