"""The numbers of a registration run's ``pairs.csv``: means, medians, track-resampled intervals, paired
tests, success rates, and the still and scan-to-model baselines (docs/design.md, Registration; Statistics).

Pure functions of the pairs table (and, for the still baseline, of the crops), kept apart from the run in
:mod:`harness.protocols.registration`, which re-exports them.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from harness.metrics.rotations import gt_motion

__all__ = ["pick_examples", "compare_completed", "PAIR_KEY", "summarize", "registration_statistics",
           "add_still_baseline", "still_statistics", "gate_to_still", "still_below_statistics",
           "STILL_NOTE_PREFIX", "still_note",
           "scan_to_model_statistics", "correspondence_counts", "note_counts", "s2m_source_points", "STILL_COLUMNS",
           "MIN_FITNESS", "ROT_THRESHOLDS_DEG", "TRANS_THRESHOLDS_M", "N_BOOT", "LEVEL", "INPUTS", "METRICS"]

INPUTS = ("partial", "complete")
METRICS = ("rot_err", "trans_err")

# Pairs whose partial ICP fitness is below this are left out of the fitness-filtered numbers of
# summary["statistics"]. results/bench/icp_outliers.md (tracking_0000, 232 registered pairs): 8 pairs with
# fitness 0.01-0.14, flipped by Open3D, make 99% of the gap between the Open3D and small_gicp partial mean
# rotation errors; on the 159 pairs with fitness >= 0.2 the two agree (1.595 vs 1.601 deg).
MIN_FITNESS = 0.2
ROT_THRESHOLDS_DEG = (1.0, 2.0, 5.0)  # success rates: E_R strictly below these
TRANS_THRESHOLDS_M = (0.1, 0.2, 0.5)  # and E_T strictly below these
from harness.metrics.stats import N_BOOT  # noqa: E402  the one default of every interval

LEVEL = 0.95


STILL_COLUMNS = ["rot_err_still", "trans_err_still"]


def add_still_baseline(pairs: pd.DataFrame, cs) -> pd.DataFrame:
    """``pairs`` with :data:`STILL_COLUMNS`: the errors of the motion that assumes the car did not turn
    (identity rotation) and moved by the shift of its partial crop's centroid, no registration at all.

    Adjacent frames of a car turn by about a degree, so on them a rotation error is only worth something
    below this baseline's. Registered pairs only (NaN elsewhere); it depends on the crops and pairs alone.
    """
    from harness.metrics.rotations import rotation_error_deg, translation_error

    out = pairs.copy()
    rot, trans = [], []
    for r in out.itertuples():
        if pd.isna(r.rot_err_partial):
            rot.append(np.nan)
            trans.append(np.nan)
            continue
        a, b = cs.crops[(int(r.frame_a), int(r.track_id))], cs.crops[(int(r.frame_b), int(r.track_id))]
        R_gt, t_gt = gt_motion(a.box, b.box)
        shift = b.points[:, :3].astype(np.float64).mean(axis=0) - a.points[:, :3].astype(np.float64).mean(axis=0)
        rot.append(rotation_error_deg(np.eye(3), R_gt))
        trans.append(translation_error(shift, t_gt))
    out["rot_err_still"], out["trans_err_still"] = rot, trans
    return out


def gate_to_still(pairs: pd.DataFrame, still_below: int, inputs=INPUTS) -> pd.DataFrame:
    """``pairs`` (with :data:`STILL_COLUMNS`) as a run with ``--still-below still_below`` would have scored it: on
    every registered pair whose sparser crop has fewer than ``still_below`` points, each input's ``rot_err_*`` and
    ``trans_err_*`` become the still baseline's (what :func:`harness.protocols.pair_task.still_row` gives those
    pairs); every other cell unchanged. 0: the table as it is."""
    out = pairs.copy()
    n = np.minimum(out["n_points_a"].to_numpy(dtype=float), out["n_points_b"].to_numpy(dtype=float))
    gated = (n < still_below) & out["rot_err_partial"].notna().to_numpy()
    for inp in inputs:
        for m in METRICS:
            out.loc[gated, f"{m}_{inp}"] = out.loc[gated, f"{m}_still"]
    return out


#: how the ``note`` of a pair the ``--still-below`` gate gave the still estimate begins (:func:`still_note`;
#: :func:`harness.protocols.pair_task.still_row` writes it)
STILL_NOTE_PREFIX = "still estimate: "


def still_note(still_below: int) -> str:
    """The ``note`` of a pair the ``still_below`` gate gave the still estimate."""
    return f"{STILL_NOTE_PREFIX}a crop has fewer than {still_below} points (--still-below)"


def still_below_statistics(pairs: pd.DataFrame, still_below: int) -> dict:
    """``summary.json`` ``still_below`` of a run made with ``--still-below still_below``: the gate, the pairs it gave
    the still estimate (their note, :func:`still_note`) and a sentence saying so."""
    gated = int((pairs["note"] == still_note(still_below)).sum())
    return {"points": still_below, "pairs": gated,
            "description": f"{gated} pairs whose sparser crop has fewer than {still_below} points took the still "
                           "estimate (identity rotation, the partial crops' centroid shift) on every input, no ICP "
                           "(--still-below)"}


def still_statistics(pairs: pd.DataFrame, groups=None) -> dict:
    """Track intervals of the still baseline (:func:`add_still_baseline`) and the paired differences
    complete - still and partial - still: {rot_err, trans_err} -> {"still": describe(), "complete_minus_still",
    "partial_minus_still": mean / median intervals}. ``groups``: (len(pairs),) labels (default track_id)."""
    from harness.metrics.stats import describe, paired_difference_ci

    if "rot_err_still" not in pairs:
        return {}
    labels = pairs["track_id"].to_numpy(dtype=object) if groups is None else np.asarray(groups, dtype=object)
    keep = (pairs["rot_err_partial"].notna() & pairs["rot_err_still"].notna()).to_numpy()
    reg, g = pairs[keep], labels[keep]
    out: dict = {}
    for m in METRICS:
        still = reg[f"{m}_still"].to_numpy(dtype=float)
        out[m] = {"still": describe(still, g, N_BOOT, LEVEL)}
        for inp in INPUTS:
            v = reg[f"{m}_{inp}"].to_numpy(dtype=float)
            ok = np.isfinite(v)
            out[m][f"{inp}_minus_still"] = {stat: paired_difference_ci(v[ok], still[ok], g[ok], stat, N_BOOT,
                                                                       LEVEL).to_dict() for stat in ("mean", "median")}
    return out


def scan_to_model_statistics(pairs: pd.DataFrame, min_points_rotation: int) -> dict:
    """Track-resampled intervals of the scan-to-model columns of a ``pairs.csv`` (registered pairs only):
    ``partial_4dof``, ``ab``, ``ba`` -> {rot_err, trans_err} -> describe(); ``paired_vs_partial_4dof``: the
    differences complete - partial_4dof (mean, median intervals and Wilcoxon); ``best_is_ab``: share of pairs
    whose kept direction is ab. ``min_points_rotation``: the solver's
    (:attr:`harness.protocols.scan_to_model.ScanToModelParams.min_points_rotation`)."""
    from harness.metrics.stats import describe, paired_difference_ci, wilcoxon_paired

    reg = pairs[pairs["rot_err_partial"].notna() & pairs["rot_err_complete"].notna()]
    g = reg["track_id"].to_numpy()
    out: dict = {}
    for name, suffix in (("partial_4dof", "partial_4dof"), ("ab", "s2m_ab"), ("ba", "s2m_ba")):
        out[name] = {m: describe(reg[f"{m}_{suffix}"].to_numpy(dtype=float), g, N_BOOT, LEVEL) for m in METRICS}
    # Below min_points_rotation source points the solver keeps the start's zero yaw (translation only): on a
    # straight drive such a pair scores exactly 0 deg without any rotation having been estimated.
    min_rot = min_points_rotation
    kept_src, p4_src = s2m_source_points(reg)
    fixed_kept, fixed_p4 = kept_src < min_rot, p4_src < min_rot
    both = ~fixed_kept & ~fixed_p4
    out["rotation_not_estimated"] = {
        "min_points_rotation": int(min_rot), "kept": int(fixed_kept.sum()), "partial_4dof": int(fixed_p4.sum()),
        "zero_rotation": {"kept": int((reg["rot_err_complete"] == 0).sum()),
                          "partial_4dof": int((reg["rot_err_partial_4dof"] == 0).sum())},
        "estimated_in_both": {"pairs": int(both.sum()), "tracks": int(len(set(g[both]))),
                              "kept": {m: describe(reg[f"{m}_complete"].to_numpy(dtype=float)[both], g[both], N_BOOT,
                                                   LEVEL) for m in METRICS},
                              "partial_4dof": {m: describe(reg[f"{m}_partial_4dof"].to_numpy(dtype=float)[both],
                                                           g[both], N_BOOT, LEVEL) for m in METRICS}}}
    out["paired_vs_partial_4dof"] = {}
    for m in METRICS:
        c, p = reg[f"{m}_complete"].to_numpy(dtype=float), reg[f"{m}_partial_4dof"].to_numpy(dtype=float)
        out["paired_vs_partial_4dof"][m] = {
            "difference": "complete - partial_4dof",
            **{stat: paired_difference_ci(c, p, g, stat, N_BOOT, LEVEL).to_dict() for stat in ("mean", "median")},
            "wilcoxon": wilcoxon_paired(c, p)}
    out["best_is_ab"] = float((reg["direction_s2m_best"] == "ab").mean()) if len(reg) else None
    return out


def s2m_source_points(reg: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Source point counts of the scan-to-model registrations of each row: (n,) of the kept direction
    (``n_points_a`` for 'ab', ``n_points_b`` for 'ba') and (n,) of ``*_partial_4dof`` (partial a)."""
    a, b = reg["n_points_a"].to_numpy(dtype=float), reg["n_points_b"].to_numpy(dtype=float)
    return np.where(reg["direction_s2m_best"].to_numpy() == "ba", b, a), a


def correspondence_counts(reg: pd.DataFrame) -> dict:
    """Registered pairs whose ICP found no correspondence, per input, from the ``fitness_*`` columns.

    Fitness 0 means that no source point ended within the maximum correspondence distance: the estimate is
    the start pose (the centroid alignment for centred ICP), whose rotation is the identity, so its rotation
    error is the true relative rotation; an exact 0 deg error there only says that the car did not turn.

    Args:
        reg: registered rows of a pairs table (``rot_err_*``; ``fitness_*`` may be missing or empty).

    Returns:
        ``{"no_correspondence", "unknown_fitness", "zero_rotation", "zero_rotation_no_correspondence"}``, each
        {partial, complete} -> count: fitness exactly 0; fitness missing; ``rot_err`` exactly 0; both.
    """
    out: dict = {k: {} for k in ("no_correspondence", "unknown_fitness", "zero_rotation",
                                 "zero_rotation_no_correspondence")}
    for inp in INPUTS:
        fit = _fitness(reg, inp)
        zero = (reg[f"rot_err_{inp}"].astype(float) == 0).to_numpy()
        out["no_correspondence"][inp] = int((fit == 0).sum())
        out["unknown_fitness"][inp] = int(np.isnan(fit).sum())
        out["zero_rotation"][inp] = int(zero.sum())
        out["zero_rotation_no_correspondence"][inp] = int((zero & (fit == 0)).sum())
    return out


def _fitness(table: pd.DataFrame, inp: str) -> np.ndarray:
    col = f"fitness_{inp}"
    if col not in table:
        return np.full(len(table), np.nan)
    return pd.to_numeric(table[col], errors="coerce").to_numpy(dtype=float)


def note_counts(notes) -> dict[str, int]:
    """Each warning of a ``note`` column ("; "-separated) with its count, most frequent first."""
    out: dict[str, int] = {}
    for note in notes:
        for part in str(note).split("; ") if isinstance(note, str) else ():
            if part:
                out[part] = out.get(part, 0) + 1
    return dict(sorted(out.items(), key=lambda kv: (-kv[1], kv[0])))


def summarize(pairs: pd.DataFrame, groups=None, min_fitness: float = MIN_FITNESS) -> dict:
    """Means, medians and improvements of a ``pairs.csv`` table, the pair counts, and their statistics.

    Args:
        pairs: the table (:data:`PAIR_COLUMNS`), one row per pair.
        groups: (len(pairs),) labels of the tracks whose pairs are resampled together, aligned with the rows
            (default the ``track_id`` column; pooled sequences pass ``"seq/track_id"`` labels so that tracks
            of different sequences never merge).
        min_fitness: the partial-fitness threshold of the fitness-filtered numbers (:data:`MIN_FITNESS`).

    Returns:
        dict with ``pairs`` (total), ``registered``, ``not_registered``, ``not_registered_reasons``
        (note -> count), ``registered_notes`` (each warning of a registered pair's note -> count, e.g. no
        ICP correspondence), ``errors`` ({partial, complete} x {rot_err, trans_err, rot_err_paper_form} x
        {mean, median}), ``improvement_pct`` ((partial - complete) / partial * 100 for the mean and
        median of rotation and translation) and ``complete_better_share`` (share of registered pairs
        where the completed input's error is lower), and ``statistics``
        (:func:`registration_statistics`: intervals, the paired test, success rates, fitness-filtered numbers).
    """
    reg = pairs[pairs["rot_err_partial"].notna()]
    unreg = pairs[pairs["rot_err_partial"].isna()]
    errors: dict = {}
    for inp in INPUTS:
        errors[inp] = {}
        for m in ("rot_err", "trans_err", "rot_err_paper_form"):
            col = reg[f"{m}_{inp}"].astype(float)
            errors[inp][m] = {"mean": float(col.mean()) if len(col) else None,
                              "median": float(col.median()) if len(col) else None}
    imp: dict = {}
    for m in ("rot_err", "trans_err"):
        for stat in ("mean", "median"):
            p, c = errors["partial"][m][stat], errors["complete"][m][stat]
            imp[f"{m}_{stat}"] = None if p is None or not p > 0 else float(100.0 * (p - c) / p)
    better = {m: (float((reg[f"{m}_complete"] < reg[f"{m}_partial"]).mean()) if len(reg) else None)
              for m in ("rot_err", "trans_err")}
    return {"pairs": int(len(pairs)), "registered": int(len(reg)), "not_registered": int(len(unreg)),
            "not_registered_reasons": {str(k): int(v) for k, v in unreg["note"].value_counts().items()},
            "registered_notes": note_counts(reg["note"]),
            "errors": errors, "improvement_pct": imp, "complete_better_share": better,
            "statistics": registration_statistics(pairs, groups, min_fitness)}


def _describe(table: pd.DataFrame, labels: np.ndarray) -> dict:
    from harness.metrics.stats import describe

    return {inp: {m: describe(table[f"{m}_{inp}"].to_numpy(dtype=float), labels, N_BOOT, LEVEL)
                  for m in METRICS} for inp in INPUTS}


def registration_statistics(pairs: pd.DataFrame, groups=None, min_fitness: float = MIN_FITNESS) -> dict:
    """Track-resampled intervals and tests of the registered pairs of a ``pairs.csv`` table.

    Every interval is a 95% percentile bootstrap (:data:`N_BOOT` draws, seed 0) that resamples whole
    groups (:func:`harness.metrics.stats.bootstrap_ci`); the pairs of one track stay together.

    Args:
        pairs: the table (:data:`PAIR_COLUMNS`); rows with an empty ``rot_err_partial`` are not registered
            and left out.
        groups: (len(pairs),) group labels aligned with the rows (default ``pairs["track_id"]``).
        min_fitness: threshold on ``fitness_partial`` of the fitness-filtered numbers.

    Returns:
        dict with ``method``, ``level``, ``n_boot``, ``groups`` (what the labels are), ``pairs`` and
        ``tracks`` (registered pairs, distinct groups among them); ``errors``: {partial, complete} x
        {rot_err, trans_err} x {mean, median} -> :meth:`Interval.to_dict`; ``paired``: per error, the
        differences complete - partial: ``mean`` and ``median`` intervals and ``wilcoxon``
        (:func:`harness.metrics.stats.wilcoxon_paired`); ``success``: {partial, complete} x {rot_err: "<1", "<2",
        "<5" deg; trans_err: "<0.1", "<0.2", "<0.5" m} -> share intervals; ``fitness_filtered``: the
        ``errors`` block over the pairs with ``fitness_partial >= min_fitness`` only, with ``min_fitness``,
        ``pairs`` (kept), ``dropped`` (below the threshold or without a fitness) and ``tracks``;
        ``with_correspondences``: the same over the pairs whose ICP found a correspondence on both inputs
        (``fitness_partial > 0`` and ``fitness_complete > 0``): ``errors``, ``success``, ``paired`` as above,
        ``zero_rotation_kept`` (exact 0 deg errors among the kept pairs, per input), and the counts of
        :func:`correspondence_counts` of all registered pairs; ``without_flips``: each input's means and medians
        without its pairs with ``rot_err`` above :data:`harness.metrics.registration_robust.FLIP_DEG`, and their counts;
        ``stability``: the counts of the stability rerun (:func:`harness.metrics.registration_robust.stability_counts`;
        None for a table without its columns).
    """
    from harness.metrics.registration_robust import stability_counts, without_flips

    labels = pairs["track_id"].to_numpy(dtype=object) if groups is None else np.asarray(groups, dtype=object)
    if len(labels) != len(pairs):
        raise ValueError(f"groups has {len(labels)} labels for {len(pairs)} pairs")
    reg_mask = pairs["rot_err_partial"].notna().to_numpy()
    reg, g = pairs[reg_mask], labels[reg_mask]
    paired, success = _paired(reg, g), _success(reg, g)
    fit = pd.to_numeric(reg["fitness_partial"], errors="coerce") if "fitness_partial" in reg else \
        pd.Series(np.nan, index=reg.index)
    keep = (fit >= min_fitness).to_numpy()
    corr = (_fitness(reg, "partial") > 0) & (_fitness(reg, "complete") > 0)
    return {"method": "percentile bootstrap resampling whole tracks (groups) with replacement",
            "level": LEVEL, "n_boot": N_BOOT, "seed": 0, "groups": "track_id" if groups is None else "given labels",
            "pairs": int(len(reg)), "tracks": int(len(set(g))),
            "errors": _describe(reg, g), "paired": paired, "success": success,
            "fitness_filtered": {"column": "fitness_partial", "min_fitness": float(min_fitness),
                                 "pairs": int(keep.sum()), "dropped": int((~keep).sum()),
                                 "tracks": int(len(set(g[keep]))), "errors": _describe(reg[keep], g[keep])},
            "with_correspondences": {"rule": "fitness_partial > 0 and fitness_complete > 0",
                                     "pairs": int(corr.sum()), "dropped": int((~corr).sum()),
                                     "tracks": int(len(set(g[corr]))), "errors": _describe(reg[corr], g[corr]),
                                     "success": _success(reg[corr], g[corr]), "paired": _paired(reg[corr], g[corr]),
                                     "zero_rotation_kept": {inp: int((reg[corr][f"rot_err_{inp}"] == 0).sum())
                                                            for inp in INPUTS},
                                     **correspondence_counts(reg)},
            "without_flips": without_flips(reg, g, N_BOOT, LEVEL), "stability": stability_counts(reg)}


def _paired(reg: pd.DataFrame, g: np.ndarray) -> dict:
    """Per error, the differences complete - partial: mean and median track intervals and the Wilcoxon test."""
    from harness.metrics.stats import paired_difference_ci, wilcoxon_paired

    out = {}
    for m in METRICS:
        c, p = reg[f"{m}_complete"].to_numpy(dtype=float), reg[f"{m}_partial"].to_numpy(dtype=float)
        out[m] = {"difference": "complete - partial",
                  **{stat: paired_difference_ci(c, p, g, stat, N_BOOT, LEVEL).to_dict() for stat in ("mean", "median")},
                  "wilcoxon": wilcoxon_paired(c, p)}
    return out


def _success(reg: pd.DataFrame, g: np.ndarray) -> dict:
    """{partial, complete} x {rot_err, trans_err} x threshold -> share intervals (:func:`success_rates`)."""
    from harness.metrics.stats import success_rates

    thresholds = {"rot_err": ROT_THRESHOLDS_DEG, "trans_err": TRANS_THRESHOLDS_M}
    return {inp: {m: {k: v.to_dict() for k, v in success_rates(reg[f"{m}_{inp}"].to_numpy(dtype=float),
                                                                thresholds[m], g, N_BOOT, LEVEL).items()}
                  for m in METRICS} for inp in INPUTS}


def pick_examples(pairs: pd.DataFrame, k: int = 10) -> pd.DataFrame:
    """``k`` registered pairs for the Table-5 style table, spread over the partial rotation error.

    The registered pairs are ranked by ``rot_err_partial`` (ties by track, frame) and the pairs at
    ``k`` evenly spaced ranks (first to last) are taken, so the table runs from the easiest to the
    hardest pair of the run. Returns the columns Example (1..k), track_id, frame_a, frame_b,
    n_points_a, n_points_b and the four errors.
    """
    cols = ["track_id", "frame_a", "frame_b", "n_points_a", "n_points_b", "rot_err_partial", "trans_err_partial",
            "rot_err_complete", "trans_err_complete"]
    reg = pairs[pairs["rot_err_partial"].notna()].sort_values(["rot_err_partial", "track_id", "frame_a", "frame_b"])
    if len(reg) == 0 or k < 1:
        return pd.DataFrame(columns=["Example", *cols])
    idx = np.unique(np.round(np.linspace(0, len(reg) - 1, min(k, len(reg)))).astype(int))
    ex = reg.iloc[idx][cols].reset_index(drop=True)
    ex.insert(0, "Example", np.arange(1, len(ex) + 1))
    return ex


PAIR_KEY = ["track_id", "frame_a", "frame_b"]


def compare_completed(pairs, ref_pairs) -> dict:
    """The completed errors of ``pairs`` against those of ``ref_pairs`` on the pairs both hold.

    Rows are matched by (track_id, frame_a, frame_b); a matched pair counts where both completed errors
    are finite. Differences are ``pairs - ref_pairs``.

    Returns:
        ``{"difference": "variant - reference", "pairs": matched pairs with both rotation errors, "tracks":
        their tracks, "rot_err" / "trans_err": {"mean", "median": track-resampled 95% intervals
        (:func:`harness.metrics.stats.paired_difference_ci`, groups track_id) as dicts, "wilcoxon":
        :func:`harness.metrics.stats.wilcoxon_paired`}}``.
    """
    from harness.metrics.stats import paired_difference_ci, wilcoxon_paired

    cols = ["rot_err_complete", "trans_err_complete"]
    m = pairs[PAIR_KEY + cols].merge(ref_pairs[PAIR_KEY + cols], on=PAIR_KEY, suffixes=("", "_ref"))
    both = m["rot_err_complete"].notna() & m["rot_err_complete_ref"].notna()
    out = {"difference": "variant - reference", "pairs": int(both.sum()),
           "tracks": int(m.loc[both, "track_id"].nunique())}
    g = m["track_id"].to_numpy()
    for q in ("rot_err", "trans_err"):
        a, b = m[f"{q}_complete"].to_numpy(dtype=float), m[f"{q}_complete_ref"].to_numpy(dtype=float)
        out[q] = {**{stat: paired_difference_ci(a, b, g, stat, N_BOOT, LEVEL).to_dict() for stat in ("mean", "median")},
                  "wilcoxon": wilcoxon_paired(a, b)}
    return out
