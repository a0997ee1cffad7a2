"""Learning-rate and Chamfer-weight schedules of a training run, and the named recipes that bundle them.

A recipe is a set of :class:`~vpcnet.train.TrainConfig` field values; ``vpcnet train --recipe NAME`` sets
them and single options (``--lr``, ``--schedule`` ...) override one. Schedules scale to the run's length S.

lr schedules (``TrainConfig.schedule``):
  * ``step``: the paper's: ``lr * decay^(step // (S/2))`` (x0.7 at 50k of 100k steps), no warm-up.
  * ``cosine``: linear warm-up from ``lr/warmup`` to ``lr`` over ``warmup`` steps, then half a cosine from
    ``lr`` to the floor at step S (the decay of PoinTr's and SnowflakeNet's later recipes, and of most
    short-budget recipes: the rate is high while the loss falls fast and reaches the floor at the end).
  * ``constant``: ``lr`` throughout (after the warm-up), for learning-rate range tests and ablations.
Every schedule stays at or above ``lr_floor``.

Chamfer-weight (alpha) schedules (``TrainConfig.alpha``), (fraction of S, alpha) steps:
  * ``paper``: 0.01, 0.1, 0.5, 1.0 from 0, S/10, S/5, S/2 (PCN's 10k / 20k / 50k of 100k);
  * ``fast``: the same values from 0, S/40, S/20, S/10: the dense output gets its full weight while most of
    a short run is left;
  * ``one``: 1.0 throughout.
"""
from __future__ import annotations

import math

ALPHA_SCHEDULES: dict[str, tuple[tuple[float, float], ...]] = {
    "paper": ((0.0, 0.01), (0.1, 0.1), (0.2, 0.5), (0.5, 1.0)),
    "fast": ((0.0, 0.01), (0.025, 0.1), (0.05, 0.5), (0.1, 1.0)),
    "one": ((0.0, 1.0),),
}
LR_SCHEDULES = ("step", "cosine", "constant")

# The fields a recipe sets. "paper" is the paper's, and the recipe of every run made before recipes
# existed (a checkpoint whose configuration lacks these fields is read as the paper's).
RECIPES: dict[str, dict] = {
    "paper": {"schedule": "step", "lr": 1e-4, "lr_decay": 0.7, "lr_floor": 1e-6, "warmup": 0, "ema": 0.0,
              "alpha": "paper"},
    # The short-budget recipe of results/training/recipe/ (1,000-step VPC-Net runs on the validation split,
    # one change of the paper's recipe at a time): cosine decay from 2e-3 after a 5% warm-up, which gave the
    # lowest CD-L1 of the final output (13.47 against the paper recipe's 14.40); the fast alpha schedule did
    # not help the final output (14.46; with cosine 1e-3: 13.79 against 13.72) and is left out.
    "budget": {"schedule": "cosine", "lr": 2e-3, "lr_decay": 0.7, "lr_floor": 1e-6, "warmup": "5%", "ema": 0.0,
               "alpha": "paper"},
}
RECIPE_FIELDS = tuple(RECIPES["paper"])
DEFAULT_RECIPE = "budget"  # of vpcnet train


def recipe_fields(name: str, steps: int) -> dict:
    """The TrainConfig fields of recipe ``name`` for a run of ``steps`` steps (a warm-up given as a share
    of the run, e.g. ``"5%"``, becomes a number of steps: at least 1, and 0 for a one-step run).

    Raises:
        KeyError: an unknown recipe.
    """
    fields = dict(RECIPES[name])
    w = fields.get("warmup")
    if isinstance(w, str) and w.endswith("%"):
        share = float(w[:-1]) / 100
        fields["warmup"] = min(max(1, round(steps * share)), max(0, steps - 1)) if share > 0 else 0
    return fields


def recipe_of(train_config: dict) -> str:
    """The name of the recipe whose fields a training config (``TrainConfig.to_dict()``, e.g. the
    ``train_config`` of a weights file's JSON) has, or ``"custom"``. A field the config lacks counts as the
    paper's: configs written before the recipes existed trained with the paper's recipe."""
    steps = int(train_config.get("steps", 0))
    for name in RECIPES:
        want = recipe_fields(name, steps)
        if all(train_config.get(k, RECIPES["paper"][k]) == v for k, v in want.items()):
            return name
    return "custom"


def alpha_at(step: int, total: int, schedule: str = "paper") -> float:
    """The Chamfer weight at ``step`` of ``total`` steps under the named alpha schedule."""
    steps = ALPHA_SCHEDULES[schedule]
    a = steps[0][1]
    for frac, value in steps:
        if step >= frac * total:
            a = value
    return a


def lr_at(step: int, cfg) -> float:
    """The learning rate at ``step`` (0-based) of a run with configuration ``cfg`` (a TrainConfig)."""
    if cfg.schedule == "step":
        period = max(1, cfg.steps // 2)
        return max(cfg.lr_floor, cfg.lr * cfg.lr_decay ** (step // period))
    if step < cfg.warmup:
        return max(cfg.lr_floor, cfg.lr * (step + 1) / cfg.warmup)
    if cfg.schedule == "constant":
        return cfg.lr
    span = max(1, cfg.steps - cfg.warmup)
    t = min(1.0, (step - cfg.warmup) / span)
    return cfg.lr_floor + (cfg.lr - cfg.lr_floor) * 0.5 * (1.0 + math.cos(math.pi * t))


def check_schedule(cfg) -> None:
    """Raise ValueError naming the first schedule field of ``cfg`` out of range."""
    if cfg.schedule not in LR_SCHEDULES:
        raise ValueError(f"schedule must be one of {', '.join(LR_SCHEDULES)}, got {cfg.schedule!r}")
    if cfg.alpha not in ALPHA_SCHEDULES:
        raise ValueError(f"alpha must be one of {', '.join(ALPHA_SCHEDULES)}, got {cfg.alpha!r}")
    if not (cfg.lr > 0 and 0 <= cfg.lr_floor <= cfg.lr):
        raise ValueError(f"lr must be > 0 and lr_floor in [0, lr], got lr={cfg.lr}, lr_floor={cfg.lr_floor}")
    if not 0 < cfg.lr_decay <= 1:
        raise ValueError(f"lr_decay must be in (0, 1], got {cfg.lr_decay}")
    if not 0 <= cfg.warmup < max(cfg.steps, 1):
        raise ValueError(f"warmup must be in [0, steps), got {cfg.warmup}")
    if not 0 <= cfg.ema < 1:
        raise ValueError(f"ema must be in [0, 1) (0: off), got {cfg.ema}")
