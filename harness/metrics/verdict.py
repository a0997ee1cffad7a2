"""The verdict sentence that opens every summary: did the headline beat its baselines?

Pure: interval dicts in (:meth:`harness.metrics.stats.Interval.to_dict` of paired differences, headline minus
baseline, resampled over tracks), one sentence and an outcome out. A baseline is *beaten* when the whole
interval of the difference lies on the better side of 0, *not beaten* when it lies on the worse side, and
*not distinguishable* otherwise. The verdict is ``helped`` only when every baseline of the run is beaten,
``did not help`` when any is not beaten, else ``not shown``. With fewer than :data:`MIN_TRACKS` tracks the
intervals are not trusted (a track bootstrap over 2 tracks has 3 distinct resamples): the sentence gives the
estimates only, says so, and makes no verdict (outcome ``too few tracks``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["MIN_TRACKS", "Against", "verdict", "enough_tracks", "too_few_text", "VERDICT_OUTCOMES"]

#: fewest tracks (independent groups) an interval and a verdict may rest on
MIN_TRACKS = 8
VERDICT_OUTCOMES = ("helped", "did not help", "not shown", "too few tracks", "no data")


def enough_tracks(tracks: int | None, min_tracks: int = MIN_TRACKS) -> bool:
    """True when ``tracks`` (distinct groups) is at least ``min_tracks``."""
    return tracks is not None and int(tracks) >= int(min_tracks)


def too_few_text(tracks: int | None, min_tracks: int = MIN_TRACKS) -> str:
    """``"too few tracks for an interval (2 < 8)"``."""
    return f"too few tracks for an interval ({int(tracks or 0)} < {int(min_tracks)})"


@dataclass(frozen=True)
class Against:
    """One baseline of a verdict.

    Attributes:
        label: what it is, as the sentence names it ("the still baseline", "the partial crops").
        estimate: the baseline's own value of the headline statistic (None: not known).
        difference: the paired difference headline - baseline, an interval dict
            (``{"estimate", "lo", "hi", "groups", ...}``); None when the run could not pair them.
    """

    label: str
    estimate: float | None
    difference: dict | None


def _num(v, digits: int) -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


def _signed(v, digits: int) -> str:
    return "n/a" if v is None else f"{v:+.{digits}f}"


def _side(diff: dict | None, lower_is_better: bool) -> str:
    """'beaten', 'not beaten' or 'not distinguishable' from a difference interval (headline - baseline)."""
    if not diff or diff.get("lo") is None or diff.get("hi") is None:
        return "not distinguishable"
    lo, hi = float(diff["lo"]), float(diff["hi"])
    better_hi, worse_lo = (hi < 0, lo > 0) if lower_is_better else (lo > 0, hi < 0)
    return "beaten" if better_hi else "not beaten" if worse_lo else "not distinguishable"


def _join(labels: list[str]) -> str:
    if len(labels) < 2:
        return "".join(labels)
    return ", ".join(labels[:-1]) + " and " + labels[-1]


def verdict(subject: str, statistic: str, value: float | None, against: list[Against], tracks: int | None, *,
            unit: str = "", lower_is_better: bool = True, digits: int = 3, missing: tuple[str, ...] = (),
            caveat: str | None = None, qualifier: str | None = None, min_tracks: int = MIN_TRACKS) -> dict:
    """The verdict on ``subject``'s ``statistic`` (e.g. "the completed E_R mean") against its baselines.

    Args:
        subject: what is judged, as the sentence names it ("pcn completions").
        statistic: the headline statistic's name ("E_R mean").
        value: the subject's value of it.
        against: the baselines with paired differences (subject - baseline) over ``tracks`` tracks.
        tracks: the tracks the intervals resample (None or below ``min_tracks``: no verdict).
        unit: appended to numbers ("deg").
        lower_is_better: errors (True) or scores such as recall (False).
        missing: baselines the run does not hold, named with how to get them.
        caveat: a sentence appended (e.g. that labelled boxes carry the ground-truth pose).
        qualifier: a few words in the bold opening ("in labelled boxes").

    Returns:
        ``{"sentence": Markdown, "outcome": one of VERDICT_OUTCOMES, "tracks", "min_tracks",
        "against": {label: "beaten" | "not beaten" | "not distinguishable"}}``.
    """
    u = f" {unit}" if unit else ""
    head = f"{subject}: {statistic} {_num(value, digits)}{u}"
    if value is None or not against:
        outcome, sides, body = "no data", {}, f"{head}; nothing to compare it with."
    elif not enough_tracks(tracks, min_tracks):
        sides = {}
        base = "; ".join(f"{a.label} {_num(a.estimate, digits)}" for a in against)
        outcome = "too few tracks"
        body = f"{head} against {base}: {too_few_text(tracks, min_tracks)}, so no verdict."
    else:
        sides = {a.label: _side(a.difference, lower_is_better) for a in against}
        parts = []
        for a in against:
            d = a.difference or {}
            ci = (f" [{_signed(d.get('lo'), digits)}, {_signed(d.get('hi'), digits)}]"
                  if d.get("lo") is not None else "")
            word = {"beaten": "better than", "not beaten": "worse than",
                    "not distinguishable": "not distinguishable from"}[sides[a.label]]
            parts.append(f"{word} {a.label} ({_num(a.estimate, digits)}; difference "
                         f"{_signed(d.get('estimate'), digits)}{ci})")
        if all(s == "beaten" for s in sides.values()):
            outcome = "helped"
        elif any(s == "not beaten" for s in sides.values()):
            outcome = "did not help"
        else:
            outcome = "not shown"
        body = (f"{head}; paired differences with 95% intervals over {int(tracks)} tracks: " + ", ".join(parts)
                + ".")
    worse = [a.label for a in against if sides.get(a.label) == "not beaten"]
    tied = [a.label for a in against if sides.get(a.label) == "not distinguishable"]
    word = {"helped": "better than every baseline of this run",
            "did not help": f"worse than {_join(worse)}",
            "not shown": f"not distinguishable from {_join(tied)}",
            "too few tracks": "none (too few tracks)", "no data": "none (no data)"}[outcome]
    sentence = f"**Verdict{', ' + qualifier if qualifier else ''}: {word}.** {body[0].upper()}{body[1:]}"
    if missing:
        sentence += " Not in this run: " + "; ".join(missing) + "."
    if caveat:
        sentence += f" {caveat}"
    return {"sentence": sentence, "outcome": outcome, "tracks": None if tracks is None else int(tracks),
            "min_tracks": int(min_tracks), "against": sides}
