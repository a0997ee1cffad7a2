"""Does a completion follow its vehicle or its box? (``harness follow``)

Every crop with at least ``min_points`` points is moved inside its labelled box by each motion of
:data:`harness.metrics.follow_metrics.MOTIONS` (yaw +-5 and +-10 deg about the box's vertical axis, shifts of +-0.05
car lengths along the length and across, scale x0.9 and x1.1 about the box centre, and a 180-degree turn),
completed again in the same box, and the completion's own motion is estimated against the completion of the
unmoved crop (:func:`harness.metrics.follow_metrics.follow_ratio`; the turn: :func:`~harness.metrics.follow_metrics.turned_with_points`).
A ratio of 1 means the completion moves with the points, 0 that it stays on the box.

Rows: ``input`` (the crop itself: 1 by construction), each model (networks by name, ``NAME@WEIGHTS``, plugins,
``template``: 0 by construction, and ``template_fit``). ``files:DIR`` completions were made once by an outside
method for the exported crops and cannot be made for moved crops: such a model is refused.

Completions are compared in the canonical frame of the box, each thinned to at most ``max_points`` points
(the same fixed random subset for equal sizes, so the input's moved completion is exactly its moved self).

Outputs under ``out``: ``follow.csv`` (one row per crop, model and motion: ``ratio``, or ``turned`` for the
turn), ``summary.json`` / ``summary.md`` (mean ratio per model and family, share of turned completions,
95% intervals resampling whole tracks, by range and points bins), ``follow.json`` (the settings; a re-run
with other settings is refused), ``.rows/<model>.csv`` (finished models: a re-run continues),
``completions/`` (the cache).
"""  # noqa: E501
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from harness.completion.spec import COMPLETION
from harness.metrics.follow_metrics import MOTIONS, follow_ratio, move, turned_with_points
from harness.reports.follow_report import (  # noqa: F401  TURN_MIN_POINTS, the bins: the old names here
    POINT_BINS,
    RANGE_BINS,
    TURN_MIN_POINTS,
    follow_report,
    summarize_follow,
)
from harness.runs.run_context import RunContext
from harness.runs.run_folder import ROWS_DIR, claim_run_folder, guarded, rows_stem, write_csv, write_json, write_text
from kitti_io.canonical import from_canonical, to_canonical
from kitti_io.crops import DEFAULT_CLASSES
from kitti_io.drive import Drive
from kitti_io.errors import DataError, SettingError

__all__ = ["FollowConfig", "FollowResult", "run_follow", "summarize_follow", "DEFAULT_MODELS", "MANIFEST",
           "COLUMNS"]

MANIFEST = "follow.json"
DEFAULT_MODELS = ("vpcnet", "pcn", "topnet", "3depn", "stn", "stn_pfe", "template", "template_fit")
COLUMNS = ["seq", "frame", "track_id", "type", "num_points", "range", "model", "family", "amount", "ratio", "turned"]


@dataclass(frozen=True)
class FollowConfig:
    """Settings of ``harness follow``.

    Attributes:
        models: completion models (``input`` is always scored first).
        preset: the preset of the shipped weights.
        classes: object classes.
        min_points: fewest crop points for a crop to be moved and scored.
        max_points: completions are thinned to this many points before comparing.
        batch: crops per network forward pass; template_points: points of the template car.
    """

    models: tuple[str, ...] = DEFAULT_MODELS
    preset: str = COMPLETION.preset
    classes: tuple[str, ...] = DEFAULT_CLASSES
    min_points: int = 100
    max_points: int = 1024
    batch: int = COMPLETION.batch
    template_points: int = COMPLETION.template_points

    def __post_init__(self) -> None:
        from harness.completion.methods import FILES_PREFIX

        if not self.models:
            raise SettingError("{} is empty: name one or more models", "models=model")
        if len(set(self.models)) != len(self.models):
            raise SettingError("{} names a model twice: give each model once", "models=model")
        for m in self.models:
            if m.startswith(FILES_PREFIX):
                raise SettingError(f"{{}} {m}: the completions of files:DIR were made once for the exported crops "
                                   "and cannot be made again for moved crops; score the method as a plugin "
                                   "(package.module:factory) instead", "models=model")
        for k in ("min_points", "max_points", "batch", "template_points"):
            if getattr(self, k) < 1:
                raise SettingError(f"{{}} must be >= 1, got {getattr(self, k)}", k)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["models"], d["classes"] = list(self.models), list(self.classes)
        return d


@dataclass
class FollowResult:
    rows: pd.DataFrame
    summary: dict
    out: Path


def _thin(q: np.ndarray, n: int) -> np.ndarray:
    """At most ``n`` points; the same subset for every cloud of the same size (seed 0)."""
    if len(q) <= n:
        return q
    return q[np.sort(np.random.default_rng(0).choice(len(q), n, replace=False))]


def moved_crop(points: np.ndarray, box, family: str, amount: float) -> np.ndarray:
    """(N, 3) the crop's points (velodyne frame) moved inside ``box`` (:func:`harness.metrics.follow_metrics.move`)."""
    return from_canonical(move(to_canonical(points, box), family, amount), box)


def _score(c0: np.ndarray, c1: np.ndarray, family: str, amount: float, max_points: int) -> tuple[float, float]:
    a, b = _thin(c0, max_points), _thin(c1, max_points)
    if family == "turn":
        return float("nan"), float(turned_with_points(a, b))
    return follow_ratio(a, b, family, amount), float("nan")


def _model_rows(crops: list, name: str, completer, config: FollowConfig, ctx: RunContext) -> pd.DataFrame:
    """The rows of one model (``input``: the crop itself) over every crop and motion."""
    from harness.completion.completer import complete_cached

    items = []  # (crop, family, amount, points): the unmoved crop first, then each motion
    for c in crops:
        p = np.asarray(c.points, dtype=np.float64)[:, :3]
        items.append((c, None, 0.0, p))
        items += [(c, fam, a, moved_crop(p, c.box, fam, a)) for fam, a in MOTIONS]
    if completer is None:
        comps = [p for *_, p in items]
    else:
        comps = complete_cached(completer, [(p, c.box) for c, _, _, p in items], ctx.cache, "gt",
                                chunk=max(config.batch, 1) * 2, progress=ctx.progress)
    rows, per = [], 1 + len(MOTIONS)
    for i in range(0, len(items), per):
        c = items[i][0]
        c0 = to_canonical(comps[i], c.box)
        for (_, fam, a, _), comp in zip(items[i + 1:i + per], comps[i + 1:i + per]):
            ratio, turned = _score(c0, to_canonical(comp, c.box), fam, a, config.max_points)
            rows.append({"seq": c.seq, "frame": c.frame, "track_id": c.track_id, "type": c.type,
                         "num_points": len(c.points), "range": float(np.hypot(c.box.x, c.box.y)), "model": name,
                         "family": fam, "amount": a, "ratio": ratio, "turned": turned})
    return pd.DataFrame(rows, columns=COLUMNS)


@guarded("follow")
def run_follow(drive: Drive, ctx: RunContext | str | Path, config: FollowConfig | None = None,
               frames: list[int] | None = None) -> FollowResult:
    """Score how every model of ``config`` follows the crops of ``drive`` (module docstring); write ``ctx.out``.

    Raises:
        DataError: bad output folder, models, weights or data; no crop with ``min_points`` points.
    """
    from harness.completion.completer import make_completer
    from harness.inputs.crops import load_crops
    from harness.reports.summary_verdicts import follow_verdicts

    ctx = RunContext.of(ctx)
    config = config or FollowConfig()
    completers = {m: make_completer(m, None, config.preset, config.batch, config.template_points, ctx.cache)
                  for m in config.models}
    cs = load_crops(drive, frames, config.classes, 1, ctx.progress)
    crops = [cs.crops[k] for k in sorted(cs.crops) if len(cs.crops[k].points) >= config.min_points]
    if not crops:
        raise DataError(drive.root, f"no crop of {', '.join(config.classes)} with >= {config.min_points} points in "
                                    f"{drive.name} (frames {cs.frames[0]}-{cs.frames[-1]}); lower --min-points")
    settings = {"seq": drive.name, "source": str(drive.root), "frames": [cs.frames[0], cs.frames[-1]],
                **config.to_dict(), "completers": {m: c.fingerprint for m, c in completers.items()}}
    settings.pop("batch")
    claim_run_folder(ctx.out, MANIFEST, settings, "follow", make=(ROWS_DIR,))
    parts = []
    for name in ("input", *config.models):
        path = ctx.out / ROWS_DIR / f"{rows_stem(name)}.csv"
        if path.is_file():
            try:
                parts.append(pd.read_csv(path))
                continue
            except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError):
                pass  # a damaged file is redone
        df = _model_rows(crops, name, completers.get(name), config, ctx)
        write_csv(df, path)
        parts.append(df)
    rows = pd.concat(parts, ignore_index=True)
    write_csv(rows, ctx.out / "follow.csv")
    summary = summarize_follow(rows, ["input", *config.models])
    summary.update({"seq": drive.name, "crops": len(crops), "min_points": config.min_points,
                    "weights": {m: {"name": c.info.get("name"), "sha256": c.fingerprint}
                                for m, c in completers.items()},
                    "provenance": ctx.provenance(settings)})
    summary["verdicts"] = follow_verdicts(summary)  # the opening of summary.md
    write_json(ctx.out / "summary.json", summary)
    write_text(ctx.out / "summary.md", "\n".join(follow_report(summary)) + "\n")
    return FollowResult(rows, summary, ctx.out)


# ------------------------------------------------------------------------------------------ summary








