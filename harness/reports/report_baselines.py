"""The paragraphs that put a registration run beside its baselines: the box caveat (what the box
alone gives), the still baseline, the scan-to-model like-for-like baseline and the box errors, and the interval
format they share with the summaries.

Apart from :mod:`harness.reports.report` (which writes the summaries and re-exports these) so that the
writer module stays under 600 lines; these functions only turn summary dicts into Markdown lines.
"""
from __future__ import annotations

from harness.inputs.box_sources import is_labelled, source_class
from harness.metrics.verdict import Against, enough_tracks, too_few_text, verdict

__all__ = ["box_caveat", "still_lines", "scan_to_model_lines", "box_error_lines", "interval_text",
           "registration_verdict", "LABEL_CAVEAT"]

#: appended to a verdict made in labelled boxes
LABEL_CAVEAT = ("The boxes are the labels, which carry the ground-truth pose into every completion: this measures "
                "what the label gives, not what completion buys (`--box-source detected` is label-free).")


def interval_text(ci: dict | None, digits: int = 3, percent: bool = False, scale: float = 1.0,
                  signed: bool = False, empty: str = "") -> str:
    """``"4.659 [2.389, 7.270]"`` of an :meth:`harness.metrics.stats.Interval.to_dict`; just the estimate when the
    interval has no ends (one track), ``empty`` when there is no estimate. ``percent``: shares as %;
    ``scale``: multiplies every number (e.g. 1e3); ``signed``: ``+`` on positive numbers. An interval over
    fewer than :data:`harness.metrics.verdict.MIN_TRACKS` groups (its ``groups``) is not printed: the estimate and
    ``"(too few tracks for an interval (2 < 8))"`` instead. The one formatter of intervals in every report."""
    if not ci or ci.get("estimate") is None:
        return empty
    k = (100.0 if percent else 1.0) * scale
    unit = "%" if percent else ""
    fmt = f"{{:{'+' if signed else ''}.{digits}f}}"
    text = fmt.format(k * ci["estimate"]) + unit
    if ci.get("groups") is not None and ci.get("lo") is not None and not enough_tracks(ci["groups"]):
        return f"{text} ({too_few_text(ci['groups'])})"
    if ci.get("lo") is not None and ci.get("hi") is not None:
        text += f" [{fmt.format(k * ci['lo'])}, {fmt.format(k * ci['hi'])}]"
    return text


def box_caveat(box_source: dict, model: str) -> str:
    """The paragraph that says how much of the completed result may come from the box.

    ``box_source``: a run's recorded :meth:`harness.inputs.box_sources.BoxSource.settings`; where its completions were
    made is its source's :meth:`harness.inputs.box_sources.Source.caveat`.
    """
    source = source_class(box_source["name"])
    where = source.caveat(box_source)
    if model == "template":
        text = ("This is the **template baseline**: every completion is the same fixed car shape (no network) "
                "stretched into its box, so whatever it gains over the partial crops comes from the box, not from "
                "the crop. " + where)
        if source.labelled:
            text += (" Two copies of one shape placed by the labelled boxes differ by exactly the labelled motion, "
                     "so ICP recovers the ground truth up to its own error: this is what the labelled box alone "
                     "gives.")
        return text
    if source.labelled:
        return where + (" A completion therefore sits where its labelled box says, so registering completions partly "
                        "recovers the ground truth by construction: read the completed errors as an upper bound of "
                        "what completion buys. `--box-source noisy` and `--box-source estimated` take the labelled "
                        "pose away, and `--model template` (a fixed car in the box, no network) measures what the "
                        "box alone gives; `--compare` runs them side by side.")
    return where


def still_lines(st: dict | None) -> list[str]:
    """Markdown lines of the still baseline: no rotation, the partial centroids' shift, no registration."""
    if not st:
        return []
    r, t = st["rot_err"], st["trans_err"]
    return ["**Still baseline** (no registration: identity rotation, translation = shift of the partial crops' "
            f"centroids): E_R mean {interval_text(r['still']['mean'])} deg, median "
            f"{interval_text(r['still']['median'])}; "
            f"E_T mean {interval_text(t['still']['mean'])} m. Complete minus still: E_R mean "
            f"{interval_text(r['complete_minus_still']['mean'])} deg, E_T mean "
            f"{interval_text(t['complete_minus_still']['mean'])} m; partial minus still: E_R mean "
            f"{interval_text(r['partial_minus_still']['mean'])} deg. Adjacent frames of a car turn by about a "
            "degree, so a rotation error is only worth something below the still one.", ""]


def scan_to_model_lines(st: dict | None) -> list[str]:
    """Markdown lines of the scan-to-model extras: the like-for-like partial baseline and both directions."""
    if not st:
        return []

    def iv(d: dict, digits: int = 3) -> str:
        return interval_text(d, digits, empty="-")

    rows = ["## Scan-to-model: the like-for-like baseline and both directions", "",
            "The scan-to-model solver estimates x, y, z and yaw only, the partial and completed ICP all six degrees "
            "of freedom; `partial, same solver` registers the partial crops with the scan-to-model solver itself, so "
            "the difference to it is the completion's alone.", "",
            "| input | rotation mean (deg) | rotation median (deg) | translation mean (m) |", "|---|---|---|---|"]
    for label, key in (("partial, same solver", "partial_4dof"), ("partial a onto completion b", "ab"),
                       ("partial b onto completion a", "ba")):
        d = st[key]
        rows.append(f"| {label} | {iv(d['rot_err']['mean'])} | {iv(d['rot_err']['median'])} | "
                    f"{iv(d['trans_err']['mean'])} |")
    ne = st.get("rotation_not_estimated")
    if ne:
        both = ne["estimated_in_both"]
        for label, key in (("partial, same solver, rotation estimated", "partial_4dof"),
                           ("kept direction, rotation estimated", "kept")):
            d = both[key]
            rows.append(f"| {label} | {iv(d['rot_err']['mean'])} | {iv(d['rot_err']['median'])} | "
                        f"{iv(d['trans_err']['mean'])} |")
        rows += ["", f"The scan-to-model solver estimates no rotation for a source under {ne['min_points_rotation']} "
                 "points (translation only; the start's zero yaw is kept): "
                 f"{ne['kept']} pairs in the kept direction and {ne['partial_4dof']} for `partial, same solver`. On a "
                 "drive without turns each such pair scores exactly 0 deg, which says the car did not turn, not that a "
                 f"rotation was found ({ne['zero_rotation']['kept']} and {ne['zero_rotation']['partial_4dof']} exact "
                 f"zeros here). The rows *rotation estimated* keep the {both['pairs']} pairs ({both['tracks']} "
                 f"tracks) whose sources have at least {ne['min_points_rotation']} points in both."]
    pv = st["paired_vs_partial_4dof"]
    rows += ["", f"Kept direction (higher fitness, no label used) is a onto b in {100 * (st['best_is_ab'] or 0):.1f}% "
             f"of the pairs. Completed minus partial with the same solver: rotation mean {iv(pv['rot_err']['mean'])} "
             f"deg, translation mean {iv(pv['trans_err']['mean'])} m (95% intervals over tracks).", ""]
    return rows


def box_error_lines(be: dict | None) -> list[str]:
    """Markdown lines: how far the boxes the completions were made in lie from the labels."""
    if not be or not be.get("boxes"):
        return []

    def iv(key: str, stat: str = "median", digits: int = 3) -> str:
        return interval_text((be.get(key) or {}).get(stat), digits, empty="-")

    return [f"The {be['boxes']} boxes the completions were made in, against the labels (median, 95% interval over "
            f"{be['tracks']} tracks): centre {iv('centre_err_xy')} m in xy, heading {iv('heading_err_180', digits=2)} "
            f"deg with the 180-deg ambiguity removed, {100 * be['flipped_share']:.1f}% flipped by more than 90 deg, "
            f"BEV IoU {iv('bev_iou')} (mean {iv('bev_iou', 'mean')}), length error {iv('size_err_l')} m.", ""]


def _get(d: dict | None, *keys):
    for k in keys:
        if not isinstance(d, dict):
            return None
        d = d.get(k)
    return d


def registration_verdict(summary: dict, template: Against | None = None) -> dict:
    """The verdict of one registration run (:func:`harness.metrics.verdict.verdict`): its completed (protocol) E_R
    mean against the still baseline, the partial crops with the default ICP and, for scan-to-model, the
    partial crops with the same solver, as paired differences over tracks; ``template``: the template's
    registration on the same pairs (``--compare``), else the template is named as missing unless the run is
    a template's; the label caveat in labelled boxes."""
    from harness.completion.completer import TEMPLATES

    st = summary.get("statistics") or {}
    model = summary.get("model", "?")
    protocol = (summary.get("protocol") or {}).get("name", "completed")
    value = _get(st, "errors", "complete", "rot_err", "mean", "estimate")
    against = []
    still = _get(summary, "still", "rot_err")
    if still:
        against.append(Against("the still baseline", _get(still, "still", "mean", "estimate"),
                               still.get("complete_minus_still", {}).get("mean")))
    against.append(Against("the partial crops", _get(st, "errors", "partial", "rot_err", "mean", "estimate"),
                           _get(st, "paired", "rot_err", "mean")))
    s2m = summary.get("scan_to_model")
    if s2m:
        against.append(Against("the partial crops with the same solver",
                               _get(s2m, "partial_4dof", "rot_err", "mean", "estimate"),
                               _get(s2m, "paired_vs_partial_4dof", "rot_err", "mean")))
    if template is not None:
        against.append(template)
    missing = () if model in TEMPLATES or template is not None else (
        "the template on these pairs (`--compare` registers `template` beside the network, or run `--model "
        "template` and `--model template_fit` with the same settings)",)
    subject = f"{model} completions" + ("" if protocol == "completed" else f" ({protocol} protocol)")
    labelled = is_labelled(summary.get("box_source"))
    return verdict(subject, "E_R mean", value, against, st.get("tracks"), unit="deg", missing=missing,
                   caveat=LABEL_CAVEAT if labelled else None, qualifier="in labelled boxes" if labelled else None)
