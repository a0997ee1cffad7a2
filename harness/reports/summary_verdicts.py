"""The verdicts that open the summaries of ``harness shape``, ``pose``, ``completeness`` and ``follow``.

Each is made from numbers its summary already holds (paired differences whose intervals resample whole
tracks, :mod:`harness.metrics.stats`) by :func:`harness.metrics.verdict.verdict`, or, where a command measures without a
baseline to beat (``completeness``) or against a fixed target (``follow``), by a small variant in the same
words: below :data:`harness.metrics.verdict.MIN_TRACKS` tracks no interval is printed and no verdict made. Paired
differences a summary does not hold (against ``template_fit`` when it is a row) are computed here from the
per-crop rows with the same track resampling (:func:`harness.metrics.stats.paired_comparison`).

Pure: summary dicts (and row tables) in, ``{"sentence", "outcome", "tracks", ...}`` dicts and Markdown
lines out; the writers put them into summary.json and right under the title of summary.md.
"""
from __future__ import annotations

import pandas as pd

from harness.inputs.box_sources import is_labelled, source_of
from harness.metrics.verdict import MIN_TRACKS, Against, enough_tracks, too_few_text, verdict
from harness.reports.report_baselines import interval_text

__all__ = ["shape_verdicts", "shape_verdict_lines", "shape_caveat", "shape_tau", "pose_verdicts", "pose_verdict_lines",
           "completeness_verdict", "completeness_intervals", "follow_verdicts", "follow_verdict_lines",
           "follow_target_text", "verdict_lines", "FOLLOW_TARGET", "TURN_TARGET", "SHAPE_LABEL_CAVEAT", "NO_BASELINE"]

#: issue 31's targets: a follow ratio of at least this in every family ...
FOLLOW_TARGET = 0.9
#: ... and the 180-degree turn followed on at least this share of crops with >= 300 points
TURN_TARGET = 0.8
#: the outcome of a verdict on a run that measures and has nothing to beat (completeness)
NO_BASELINE = "no baseline"
#: appended to a shape verdict whose completions were made in the labelled boxes
SHAPE_LABEL_CAVEAT = ("Every model is placed in the same labelled box, so these differences are differences of "
                      "shape; but the box is the label's, which no detector gives (`--box-source detected` puts "
                      "the box's own error into every score).")
#: rows of a shape or pose run that are not completions judged against the baselines
_NOT_JUDGED = ("input", "partial", "template", "template_fit", "other half", "truth")


def _get(d, *keys):
    for k in keys:
        if not isinstance(d, dict):
            return None
        d = d.get(k)
    return d


def _subjects(order: list[str]) -> list[str]:
    """The rows a verdict is made for: every network (any model not a baseline row), else the templates."""
    nets = [m for m in order if m not in _NOT_JUDGED]
    return nets or [m for m in ("template_fit", "template") if m in order]


def _tracks(against: list[Against], fallback) -> int | None:
    """The fewest tracks any paired interval of ``against`` rests on (``fallback`` when none has a count)."""
    groups = [a.difference["groups"] for a in against if a.difference and a.difference.get("groups") is not None]
    return min(groups) if groups else fallback


def _paired_with(rows: pd.DataFrame | None, model: str, base: str, col: str) -> dict | None:
    """The paired mean difference ``model - base`` of ``col`` over the crops both have (track resampled)."""
    if rows is None or base not in set(rows["model"]):
        return None
    from harness.metrics.stats import paired_comparison

    res = paired_comparison(rows, model, base, [col], finite_only=True)
    return _get(res, col, "difference_mean")


_TALLY = {"helped": "better than every baseline", "did not help": "worse than a baseline",
          "not shown": "not distinguishable from a baseline", "too few tracks": "no verdict (too few tracks)",
          "no data": "no data", "follows": "follow", "does not follow": "do not follow"}


def verdict_lines(verdicts: dict[str, dict], lead: str, caveat: str | None = None,
                  tally_words: dict[str, str] | None = None) -> list[str]:
    """The block that follows the title of a summary with several judged rows: ``lead`` (bold, opening with
    "Verdict") with the count of each outcome (``tally_words``: how to name an outcome) and ``caveat`` once,
    then one bullet per verdict (its sentence without the caveat, which :func:`harness.metrics.verdict.verdict`
    appends last), then a blank line."""
    counts: dict[str, int] = {}
    for v in verdicts.values():
        counts[v["outcome"]] = counts.get(v["outcome"], 0) + 1
    words = {**_TALLY, **(tally_words or {})}
    tally = ", ".join(f"{n} {words.get(o, o)}" for o, n in counts.items()) or "nothing to judge"
    head = f"**{lead}: {tally}.**" + (f" {caveat}" if caveat else "")
    tail = f" {caveat}" if caveat else None
    bullets = [v["sentence"][:-len(tail)] if tail and v["sentence"].endswith(tail) else v["sentence"]
               for v in verdicts.values()]
    return [head, *[f"- {b}" for b in bullets], ""]


# ------------------------------------------------------------------------------------------ shape


def shape_tau(taus) -> float:
    """The hidden-recall threshold a shape verdict reads: 0.02 car lengths (the README's) when scored, else the
    smallest."""
    taus = [float(t) for t in taus]
    return 0.02 if any(abs(t - 0.02) < 1e-12 for t in taus) else min(taus)


def shape_caveat(summary: dict) -> str:
    """What the box does to a shape verdict: the label's in labelled boxes, else its error is in every score."""
    if is_labelled(summary.get("box_source")):
        return SHAPE_LABEL_CAVEAT
    return (f"Completions were made in {summary.get('box_source_description') or 'boxes that are not the labels'} "
            "and are scored in the labelled box's frame, so each score holds the box's error as well as the shape's.")


def _template_baselines(models: dict, paired: dict, rows, m: str, col: str, est) -> list[Against]:
    """The fixed and the fitted template as baselines of model ``m`` (where they are rows of the run): paired
    differences of ``col`` from ``paired``, against ``template_fit`` from ``rows`` when the summary has none."""
    out = []
    if "template" in models and m != "template":
        out.append(Against("the template", est("template"), _get(paired, "vs template", m, col, "difference_mean")))
    if "template_fit" in models and m not in ("template_fit", "template"):
        diff = _get(paired, "vs template_fit", m, col, "difference_mean") or _paired_with(rows, m, "template_fit", col)
        out.append(Against("the fitted template", est("template_fit"), diff))
    return out


def shape_verdicts(summary: dict, rows: pd.DataFrame | None = None) -> dict[str, dict]:
    """Model -> its verdict on the mean hidden recall @0.02 (higher is better) against the input crop, the
    template and, when it is a row, the fitted template, as paired per-crop differences over tracks
    (``summary["paired"]``; against ``template_fit`` from ``rows``, shape.csv). One per network row, or per
    template row when the run has no network."""
    tau = shape_tau(summary.get("taus") or (0.02,))
    col = f"hidden_recall_{tau:g}"
    models, paired = summary.get("models") or {}, summary.get("paired") or {}
    labelled = is_labelled(summary.get("box_source"))
    caveat = shape_caveat(summary)

    def est(m):
        return _get(models, m, col, "mean", "estimate")

    out = {}
    for m in _subjects(list(models)):
        against = []
        if "input" in models and m != "input":
            against.append(Against("the input crop", est("input"), _get(paired, "vs input", m, col, "difference_mean")))
        against += _template_baselines(models, paired, rows, m, col, est)
        missing = () if "template" in models else ("the template (add `template` to `--model`)",)
        out[m] = verdict(f"the {m} completions", f"hidden recall @{tau:g} mean", est(m), against,
                         _tracks(against, _get(models, m, "tracks")), lower_is_better=False, missing=missing,
                         caveat=caveat, qualifier="in labelled boxes" if labelled else None)
    return out


def shape_verdict_lines(summary: dict) -> list[str]:
    """The verdict block of a shape summary.md (``summary["verdicts"]``)."""
    tau = shape_tau(summary.get("taus") or (0.02,))
    return verdict_lines(summary.get("verdicts") or {},
                         f"Verdicts on the mean hidden recall @{tau:g} (higher is better), one per completion",
                         shape_caveat(summary))


# ------------------------------------------------------------------------------------------- pose

_FLIPPED = "flipped (mod 360 > 90 deg)"


def _pose_caveat(box_source: dict) -> str | None:
    """What the recorded start boxes do to a pose verdict (:meth:`harness.inputs.box_sources.Source.pose_caveat`)."""
    source = source_of(box_source)
    return None if source is None else source.pose_caveat(box_source)


def pose_verdicts(summary: dict, rows: pd.DataFrame | None = None) -> dict[str, dict]:
    """Model -> its verdict on the BEV IoU mean (higher is better) against the start box (``partial``, no
    refinement), the template and, when it is a row, the fitted template, as paired per-crop differences over
    tracks (``summary["paired"]``; against ``template_fit`` from ``rows``, pose.csv); the flipped shares
    follow the verdict. One per network row, or per template row when the run has no network."""
    models, paired = summary.get("models") or {}, summary.get("paired") or {}
    order = summary.get("order") or list(models)
    col = "bev_iou"

    def est(m):
        return _get(models, m, col, "mean", "estimate")

    def flipped(m):
        v = _get(models, m, "success", _FLIPPED, "estimate")
        return "n/a" if v is None else f"{100 * v:.0f}%"

    box = summary.get("box_source") or {}
    out = {}
    for m in _subjects(order):
        against = []
        if "partial" in models:
            against.append(Against("the unrefined start box `partial`", est("partial"),
                                   _get(paired, "vs partial", m, col, "difference_mean")))
        against += _template_baselines(models, paired, rows, m, col, est)
        bases = [b for b in ("partial", "template", "template_fit") if b in models and b != m]
        flips = (f"Flipped (heading mod 360 off by more than 90 deg): {flipped(m)} of crops ("
                 + ", ".join(f"{b} {flipped(b)}" for b in bases) + ").")
        caveat = _pose_caveat(box)
        missing = () if "template" in models else ("the template (add `template` to `--model`)",)
        out[m] = verdict(f"the {m} boxes", "BEV IoU mean", est(m), against, _tracks(against, _get(models, m, "tracks")),
                         lower_is_better=False, missing=missing, caveat=flips + (f" {caveat}" if caveat else ""),
                         qualifier="in labelled start boxes" if is_labelled(box) else None)
    return out


def pose_verdict_lines(summary: dict) -> list[str]:
    """The verdict block of a pose summary.md (``summary["verdicts"]``)."""
    return verdict_lines(summary.get("verdicts") or {}, "Verdicts on the BEV IoU mean (higher is better), one per "
                                                        "refining completion", _pose_caveat(summary.get("box_source")))


# ---------------------------------------------------------------------------------- completeness


def completeness_intervals(tables: dict[str, pd.DataFrame]) -> dict | None:
    """Mean and median R_o over every measured crop of several ``completeness.csv`` tables (seq -> table),
    with intervals that resample whole tracks (tracks of different sequences kept apart)."""
    from harness.metrics.stats import describe

    parts = [pd.DataFrame({"r": t["overlap_ratio"].astype(float),
                           "g": f"{seq}/" + t["track_id"].astype(str)}) for seq, t in tables.items()]
    ok = pd.concat(parts, ignore_index=True).dropna(subset=["r"]) if parts else pd.DataFrame()
    if ok.empty:
        return None
    return describe(ok["r"].to_numpy(dtype=float), ok["g"].to_numpy(dtype=object))


def _iv(d: dict | None, digits: int = 3) -> str:
    """``0.284 [0.246, 0.319]``, or the estimate with "too few tracks for an interval" below the minimum
    (:func:`harness.reports.report_baselines.interval_text`, which also treats a dict without ``groups`` as enough)."""
    if d and d.get("estimate") is not None and d.get("lo") is not None and not enough_tracks(d.get("groups")):
        return f"{d['estimate']:.{digits}f} ({too_few_text(d.get('groups'))})"
    return interval_text(d, digits, empty="n/a")


def _num(d: dict | None) -> str:
    return "n/a" if not d or d.get("estimate") is None else f"{d['estimate']:.3f}"


def _rest(r: float) -> str:
    """The share of the completed surface the input does not observe, ``1 - r``, as a percentage that does not
    round a small observed share away ("over 99%", not "100%")."""
    rest = 100 * (1 - r)
    return "over 99%" if r > 0 and rest > 99 else f"{rest:.0f}%"


def completeness_verdict(intervals: dict | None, model: str, box_source: dict | None = None) -> dict:
    """The opening sentence of a completeness summary: what R_o says and that the run has no baseline to beat.

    R_o (the share of the completed surface the input observes) describes the input crop, with the completion
    as the measure of the whole car: the partial crop is R_o = 1 of itself by construction, and another
    model's R_o measures that model's surface, not a better one. So the sentence states the mean and median
    with their track intervals (none below :data:`~harness.metrics.verdict.MIN_TRACKS` tracks) and makes no verdict
    (outcome :data:`NO_BASELINE`, ``too few tracks`` or ``no data``).

    Args:
        intervals: ``{"mean": Interval dict, "median": Interval dict}`` (:func:`harness.metrics.stats.describe`).
        model: the completion model.
        box_source: :meth:`harness.inputs.box_sources.BoxSource.settings` of the run.
    """
    mean, median = _get(intervals, "mean"), _get(intervals, "median")
    tracks = None if not mean else mean.get("groups")
    if not mean or mean.get("estimate") is None:
        return {"sentence": f"**Verdict: none (no data).** No crop was measured, so {model}'s R_o is not known.",
                "outcome": "no data", "tracks": tracks, "min_tracks": MIN_TRACKS, "against": {}}
    enough = enough_tracks(tracks)
    if enough:
        m_text, q_text, over = _iv(mean), _iv(median), f"95% intervals over {int(tracks)} tracks"
    else:
        m_text, q_text = f"{mean['estimate']:.3f}", _num(median)
        n = int(tracks or 0)
        over = f"{n} track{'' if n == 1 else 's'}: {too_few_text(tracks)}"
    sentence = (f"**Verdict: none; this run measures, it has no baseline to beat.** The partial crops observe a mean "
                f"R_o of {m_text} of the {model} completions' surface (median {q_text}; {over}): the "
                f"completion supplies the other {_rest(mean['estimate'])}. R_o describes the input, not a "
                "gain: the partial crop is R_o = 1 of itself by construction, and another model's R_o (`--model "
                "template`) measures that model's surface, not a better one; what completion buys is `harness shape`, "
                "`harness registration` and `harness pose`.")
    if is_labelled(box_source):
        sentence += (" The completions sit in the labelled boxes, so the completed surface's place and extent are "
                     "the label's.")
    return {"sentence": sentence, "outcome": NO_BASELINE if enough else "too few tracks",
            "tracks": None if tracks is None else int(tracks), "min_tracks": MIN_TRACKS, "against": {}}


# ----------------------------------------------------------------------------------------- follow


def _target_side(ci: dict | None, target: float) -> str:
    if not ci or ci.get("estimate") is None:
        return "not measured"
    if not enough_tracks(ci.get("groups")):
        return "too few tracks"
    if ci.get("lo") is None or ci.get("hi") is None:
        return "not distinguishable"
    return "meets" if ci["lo"] >= target else "misses" if ci["hi"] < target else "not distinguishable"


def follow_target_text(summary: dict) -> str:
    """Issue 31's target, as the follow verdicts read it."""
    return (f"issue 31's target: a follow ratio >= {FOLLOW_TARGET:g} in every family and the 180-deg turn followed "
            f"on >= {100 * TURN_TARGET:.0f}% of crops with >= {summary.get('turn_min_points', 300)} points; `input` "
            "scores 1 and `template` 0 by construction")


def follow_verdicts(summary: dict) -> dict[str, dict]:
    """Model -> its verdict on following the points: the mean follow ratio of every family against issue 31's
    target (:data:`FOLLOW_TARGET`) and the share of crops with >= ``turn_min_points`` points whose completion
    turns with a 180-deg turn against :data:`TURN_TARGET`, each by its interval over tracks. A target is met
    when the whole interval lies at or above it, missed when it lies below. ``follows`` when every target is
    met, ``does not follow`` when any is missed, else ``not shown``. With the family ratios over fewer than
    :data:`~harness.metrics.verdict.MIN_TRACKS` tracks, the estimates only and no verdict (``too few tracks``); a turn
    share over too few tracks (the large crops may come from fewer tracks) is given as an estimate and not
    judged. The baselines hold by construction (``input`` 1, ``template`` 0), so they get no verdict."""
    fams = summary.get("families") or []
    big = summary.get("turn_min_points", 300)
    short = f"the target (ratio >= {FOLLOW_TARGET:g}, turn >= {100 * TURN_TARGET:.0f}%)"
    words = {"meets": "meets it", "misses": "misses it", "not distinguishable": "not distinguishable from it",
             "not measured": "not measured (no such crop)"}
    out = {}
    for m, e in (summary.get("models") or {}).items():
        if m in ("input", "template"):
            continue
        items = [(f, e.get(f) or {}, FOLLOW_TARGET, False) for f in fams]
        items.append((f"turned (>= {big} points)", e.get("turned_big") or {}, TURN_TARGET, True))
        groups = [e[f]["groups"] for f in fams if (e.get(f) or {}).get("estimate") is not None]
        tracks = min(groups) if groups else None
        if not groups:
            out[m] = {"sentence": f"**Verdict: none (no data).** {m}: no follow ratio was measured.",
                      "outcome": "no data", "tracks": None, "min_tracks": MIN_TRACKS, "against": {}}
            continue
        if not enough_tracks(tracks):
            vals = ", ".join(f"{name} {_share(ci, pct, False)}" for name, ci, _, pct in items)
            out[m] = {"sentence": f"**Verdict: none (too few tracks).** {m} against {short}: {vals}; "
                                  f"{too_few_text(tracks)}, so no verdict.",
                      "outcome": "too few tracks", "tracks": int(tracks), "min_tracks": MIN_TRACKS, "against": {}}
            continue
        sides = {name: _target_side(ci, t) for name, ci, t, _ in items}
        missed = [n for n, s in sides.items() if s == "misses"]
        open_ = [n for n, s in sides.items() if s not in ("meets", "misses")]
        if missed:
            outcome, head = "does not follow", f"does not follow the points (misses the target in {_and(missed)})"
        elif open_:
            outcome, head = "not shown", f"not shown (not judged or not clear in {_and(open_)})"
        else:
            outcome, head = "follows", "follows the points in every family and the turn"
        parts = [f"{name} {_share(ci, pct, True)} "
                 + (f"({too_few_text(ci.get('groups'))}, not judged)" if sides[name] == "too few tracks"
                    else words[sides[name]]) for name, ci, _, pct in items]
        out[m] = {"sentence": f"**Verdict: {head}.** {m} over {int(tracks)} tracks (95% intervals) against {short}: "
                              + ", ".join(parts) + ".",
                  "outcome": outcome, "tracks": int(tracks), "min_tracks": MIN_TRACKS, "against": sides}
    return out


def _share(ci: dict, pct: bool, with_ci: bool) -> str:
    """``0.92 [0.88, 0.95]`` or ``58% [46, 74]``; the estimate alone when ``with_ci`` is False or the interval
    rests on too few tracks."""
    if not ci or ci.get("estimate") is None:
        return "n/a"

    def f(v):
        return f"{100 * v:.0f}%" if pct else f"{v:.2f}"

    if with_ci and ci.get("lo") is not None and enough_tracks(ci.get("groups")):
        return f"{f(ci['estimate'])} [{f(ci['lo'])}, {f(ci['hi'])}]"
    return f(ci["estimate"])


def _and(labels: list[str]) -> str:
    return labels[0] if len(labels) < 2 else ", ".join(labels[:-1]) + " and " + labels[-1]


def follow_verdict_lines(summary: dict) -> list[str]:
    """The verdict block of a follow summary.md (``summary["verdicts"]``)."""
    lines = verdict_lines(summary.get("verdicts") or {}, "Verdicts on following the points, one per model",
                          tally_words={"not shown": "not shown"})
    lines[0] += f" Against {follow_target_text(summary)}."
    return lines
