"""harness.metrics.stats: track-resampled bootstrap intervals and the paired Wilcoxon test, against hand-worked cases
and independent computations (scipy, explicit resampling)."""
import math

import numpy as np
import pytest
from scipy import stats as sps

from harness.metrics.stats import (
    Interval,
    _boot_stats,
    _draw_counts,
    bootstrap_ci,
    describe,
    paired_difference_ci,
    ratio_of_means_ci,
    success_rates,
    wilcoxon_paired,
)

# ------------------------------------------------------------------------------- hand-worked cases


def test_two_tracks_by_hand():
    # Track A = [0, 0, 0], track B = [1]. A draw of 2 tracks is AA (mean 0), AB or BA (1/4) or BB (1),
    # with probabilities 1/4, 1/2, 1/4: the 95% interval is [0, 1]; at level 0.4 (quantiles 0.3 and 0.7)
    # both ends fall on 1/4.
    v, g = [0.0, 0.0, 0.0, 1.0], ["A", "A", "A", "B"]
    ci = bootstrap_ci(v, g)
    assert (ci.estimate, ci.lo, ci.hi, ci.n, ci.groups, ci.level) == (0.25, 0.0, 1.0, 4, 2, 0.95)
    narrow = bootstrap_ci(v, g, level=0.4)
    assert (narrow.lo, narrow.hi) == (0.25, 0.25)
    # the draws' means take only these three values, with about these frequencies
    counts = _draw_counts(2, 20000, 0)
    means = _boot_stats(np.array(v), np.array([0, 0, 0, 1]), counts, "mean")
    vals, freq = np.unique(means, return_counts=True)
    assert vals.tolist() == [0.0, 0.25, 1.0]
    assert freq / freq.sum() == pytest.approx([0.25, 0.5, 0.25], abs=0.015)
    # median: AA -> 0, AB -> median(0, 0, 0, 1) = 0, BB -> 1
    med = bootstrap_ci(v, g, "median")
    assert (med.estimate, med.lo, med.hi) == (0.0, 0.0, 1.0)


def test_boot_stats_equal_explicit_resamples():
    rng = np.random.default_rng(5)
    sizes = rng.integers(1, 7, size=12)
    codes = np.repeat(np.arange(12), sizes)
    v = rng.normal(size=len(codes)).round(1)  # ties on purpose
    counts = _draw_counts(12, 200, 1)
    assert (counts.sum(axis=1) == 12).all()
    for stat, fn in (("mean", np.mean), ("median", np.median)):
        got = _boot_stats(v, codes, counts, stat)
        ref = [fn(np.concatenate([np.repeat(v[codes == j], c[j]) for j in range(12)])) for c in counts]
        assert got == pytest.approx(ref, abs=1e-12)


@pytest.mark.parametrize("statistic", ["mean", "median"])
def test_singleton_groups_match_the_ordinary_percentile_bootstrap(statistic):
    rng = np.random.default_rng(3)
    x = rng.lognormal(size=150)
    ours = bootstrap_ci(x, np.arange(len(x)), statistic, n_boot=4000, seed=1)
    ref = sps.bootstrap((x,), getattr(np, statistic), method="percentile", n_resamples=4000, confidence_level=0.95,
                        random_state=np.random.default_rng(2)).confidence_interval
    se = np.std(x) / math.sqrt(len(x))
    assert ours.estimate == pytest.approx(getattr(np, statistic)(x))
    assert ours.lo == pytest.approx(ref.low, abs=0.25 * se) and ours.hi == pytest.approx(ref.high, abs=0.25 * se)


def test_correlated_tracks_give_a_wider_interval_than_pairs():
    # 8 tracks of 25 pairs; the track offsets dominate the within-track noise
    rng = np.random.default_rng(0)
    g = np.repeat(np.arange(8), 25)
    v = rng.normal(0.0, 1.0, size=8)[g] + rng.normal(0.0, 0.05, size=len(g))
    track = bootstrap_ci(v, g)
    pair = bootstrap_ci(v, np.arange(len(v)))
    assert track.estimate == pair.estimate
    assert (track.hi - track.lo) > 3 * (pair.hi - pair.lo)
    # the track interval is close to that of the 8 track means resampled alone (equal sizes: the same statistic)
    means = v.reshape(8, 25).mean(axis=1)
    alone = bootstrap_ci(means, np.arange(8))
    assert (track.lo, track.hi) == pytest.approx((alone.lo, alone.hi), abs=1e-9)


def test_labels_of_any_kind_and_determinism():
    rng = np.random.default_rng(9)
    v = rng.normal(size=40)
    ints = np.repeat(np.arange(10), 4)
    strs = [f"seq/{t}" for t in ints]
    a, b = bootstrap_ci(v, ints, seed=4), bootstrap_ci(v, strs, seed=4)
    assert a == b == bootstrap_ci(v, list(ints), seed=4)
    assert bootstrap_ci(v, ints, seed=5) != a
    assert a.to_dict() == {"estimate": a.estimate, "lo": a.lo, "hi": a.hi, "n": 40, "groups": 10, "level": 0.95}


def test_nan_values_are_dropped_with_their_labels():
    v = np.array([1.0, np.nan, 3.0, 5.0, np.nan, np.inf])
    g = ["a", "b", "a", "c", "d", "e"]  # b, d and e hold only non-finite values
    ci = bootstrap_ci(v, g)
    assert (ci.n, ci.groups, ci.estimate) == (3, 2, 3.0)
    assert ci == bootstrap_ci([1.0, 3.0, 5.0], ["a", "a", "c"])


def test_one_group_and_no_values():
    one = bootstrap_ci([1.0, 2.0, 6.0], [7, 7, 7], "median")
    assert (one.estimate, one.lo, one.hi, one.n, one.groups) == (2.0, None, None, 3, 1)
    none = bootstrap_ci([np.nan], [1])
    assert none == Interval(None, None, None, 0, 0, 0.95)


def test_bad_arguments():
    with pytest.raises(ValueError, match="statistic"):
        bootstrap_ci([1.0, 2.0], [0, 1], "mode")
    with pytest.raises(ValueError, match="length"):
        bootstrap_ci([1.0, 2.0], [0])
    with pytest.raises(ValueError, match="level"):
        bootstrap_ci([1.0, 2.0], [0, 1], level=1.0)


# ----------------------------------------------------------------------------------------- paired


def test_paired_difference_keeps_finite_pairs_and_tracks():
    a = np.array([2.0, 3.0, np.nan, 10.0, 4.0])
    b = np.array([1.0, 1.0, 5.0, 4.0, np.nan])
    g = [1, 1, 2, 3, 3]
    d = paired_difference_ci(a, b, g)
    # finite pairs: (2-1, 3-1) in track 1, (10-4) in track 3
    assert (d.n, d.groups, d.estimate) == (3, 2, pytest.approx(3.0))
    assert d == bootstrap_ci([1.0, 2.0, 6.0], [1, 1, 3])
    med = paired_difference_ci(a, b, g, "median")
    assert med.estimate == 2.0


def test_ratio_of_means_against_explicit_resamples():
    """The ratio's interval equals quantiles of mean(a*)/mean(b*) over explicit group resamples drawn the
    way bootstrap_ci draws them (same seed: integers(0, G, (n_boot, G))); pairs with a NaN are dropped."""
    rng = np.random.default_rng(5)
    groups = np.repeat(np.arange(12), 3)
    b = rng.uniform(1.0, 2.0, len(groups))
    a = 0.8 * b + rng.normal(0, 0.1, len(groups))
    a[4] = np.nan
    iv = ratio_of_means_ci(a, b, groups, n_boot=300, seed=9)
    ok = np.isfinite(a)
    assert iv.estimate == pytest.approx(a[ok].mean() / b[ok].mean(), rel=1e-12)
    assert iv.n == 35 and iv.groups == 12
    picks = np.random.default_rng(9).integers(0, 12, size=(300, 12))
    ratios = []
    for row in picks:
        idx = np.concatenate([np.nonzero((groups == g) & ok)[0] for g in row])
        ratios.append(a[idx].mean() / b[idx].mean())
    lo, hi = np.quantile(ratios, [0.025, 0.975])
    assert iv.lo == pytest.approx(lo, rel=1e-12) and iv.hi == pytest.approx(hi, rel=1e-12)
    assert ratio_of_means_ci(a[:3], b[:3], groups[:3]).lo is None  # one group: no interval
    with pytest.raises(ValueError):
        ratio_of_means_ci(a, -b, groups)


def test_wilcoxon_by_hand_and_against_scipy():
    # five positive differences: W- = 0; of the 2^5 equally likely sign patterns under H0, one gives W- = 0 and
    # one W+ = 0, so the exact two-sided p-value is 2 / 32
    w = wilcoxon_paired([1.5, 2.0, 3.5, 4.0, 6.0], [1.0, 1.0, 1.0, 1.0, 1.0])
    assert (w["n"], w["n_nonzero"], w["statistic"]) == (5, 5, 0.0)
    assert w["p_value"] == pytest.approx(2 / 32) and w["median_diff"] == 2.5
    assert "two-sided" in w["test"]
    # the zero is dropped; ranks of |d| = 1, 2, 3, 4 with signs + - + +: W- = 2. The subsets of {1, 2, 3, 4}
    # with rank sum <= 2 are {}, {1}, {2}: 3 of 16 sign patterns, two-sided 6 / 16
    w = wilcoxon_paired([1.0, -2.0, 3.0, 4.0, 0.0], [0, 0, 0, 0, 0])
    assert (w["n"], w["n_nonzero"], w["statistic"]) == (5, 4, 2.0)
    assert w["p_value"] == pytest.approx(6 / 16)
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=80), rng.normal(0.3, 1.0, size=80)
    a[3], b[7] = np.nan, np.inf
    w = wilcoxon_paired(a, b)
    keep = np.isfinite(a) & np.isfinite(b)
    ref = sps.wilcoxon(a[keep] - b[keep], zero_method="wilcox", alternative="two-sided")
    assert w["n"] == 78 and w["p_value"] == pytest.approx(ref.pvalue) and w["statistic"] == pytest.approx(ref.statistic)
    assert w["median_diff"] == pytest.approx(np.median(a[keep] - b[keep]))


def test_wilcoxon_without_nonzero_differences():
    w = wilcoxon_paired([1.0, 2.0, np.nan], [1.0, 2.0, 3.0])
    assert (w["n"], w["n_nonzero"], w["p_value"], w["statistic"], w["median_diff"]) == (2, 0, None, None, 0.0)
    w = wilcoxon_paired([np.nan], [1.0])
    assert (w["n"], w["p_value"], w["median_diff"]) == (0, None, None)


# ---------------------------------------------------------------------------------- rates, describe


def test_success_rates_are_strict_shares_with_track_intervals():
    v = np.array([0.5, 1.0, 1.5, 4.0, np.nan, 7.0])
    g = np.array([1, 1, 2, 2, 3, 3])
    r = success_rates(v, [1, 2, 5], g)
    assert list(r) == ["<1", "<2", "<5"]
    assert r["<1"].estimate == pytest.approx(1 / 5)  # 1.0 is not below 1; the NaN is in neither count
    assert r["<2"].estimate == pytest.approx(3 / 5) and r["<5"].estimate == pytest.approx(4 / 5)
    assert r["<2"] == bootstrap_ci([1.0, 1.0, 1.0, 0.0, 0.0], [1, 1, 2, 2, 3], "share")
    assert list(success_rates(v, [0.1, 0.25], g)) == ["<0.1", "<0.25"]


def test_describe():
    rng = np.random.default_rng(4)
    v, g = rng.normal(size=30), np.repeat(np.arange(6), 5)
    d = describe(v, g, seed=2)
    assert d == {"mean": bootstrap_ci(v, g, "mean", seed=2).to_dict(),
                 "median": bootstrap_ci(v, g, "median", seed=2).to_dict()}
    assert d["median"]["estimate"] == pytest.approx(np.median(v))


# ------------------------------------------------------------------- the harness summaries that use them


def _pairs_table(seed: int = 0, tracks: int = 6, per_track: int = 5, unregistered: int = 2):
    """A pairs.csv-like table: ``tracks`` tracks of ``per_track`` pairs, fitness spread over [0, 1), and
    ``unregistered`` extra rows without errors."""
    import pandas as pd

    from harness.protocols.registration import PAIR_COLUMNS

    rng = np.random.default_rng(seed)
    rows = []
    for t in range(tracks):
        for k in range(per_track):
            rp = float(rng.exponential(3.0))
            rows.append({"track_id": t, "frame_a": k, "frame_b": k + 1, "n_points_a": 50, "n_points_b": 50,
                         "rot_err_partial": rp, "trans_err_partial": rp / 5,
                         "rot_err_complete": rp * rng.uniform(0.2, 1.2),
                         "trans_err_complete": float(rng.exponential(0.3)), "fitness_partial": float(rng.uniform()),
                         "note": ""})
    for k in range(unregistered):
        rows.append({"track_id": tracks + k, "frame_a": 0, "frame_b": 1, "n_points_a": 1, "n_points_b": 2,
                     "note": "not registered: fewer than 3 points in a crop"})
    return pd.DataFrame(rows, columns=PAIR_COLUMNS)


def test_summarize_intervals_equal_the_stats_functions_on_the_same_columns():
    from harness.protocols.registration import LEVEL, N_BOOT, summarize

    pairs = _pairs_table()
    reg = pairs[pairs["rot_err_partial"].notna()]
    s = summarize(pairs)
    st = s["statistics"]
    assert (st["pairs"], st["tracks"], st["level"], st["groups"]) == (30, 6, 0.95, "track_id")
    g = reg["track_id"].to_numpy()
    for inp in ("partial", "complete"):
        for m in ("rot_err", "trans_err"):
            col = reg[f"{m}_{inp}"].to_numpy(dtype=float)
            for stat in ("mean", "median"):
                assert st["errors"][inp][m][stat] == bootstrap_ci(col, g, stat, N_BOOT, LEVEL).to_dict()
                assert st["errors"][inp][m][stat]["estimate"] == pytest.approx(s["errors"][inp][m][stat])
    for inp in ("partial", "complete"):
        assert list(st["success"][inp]["rot_err"]) == ["<1", "<2", "<5"]
        assert list(st["success"][inp]["trans_err"]) == ["<0.1", "<0.2", "<0.5"]
        col = reg[f"rot_err_{inp}"].to_numpy(dtype=float)
        assert st["success"][inp]["rot_err"]["<2"]["estimate"] == pytest.approx(np.mean(col < 2))
    for m in ("rot_err", "trans_err"):
        c, p = reg[f"{m}_complete"].to_numpy(dtype=float), reg[f"{m}_partial"].to_numpy(dtype=float)
        pr = st["paired"][m]
        assert pr["mean"] == bootstrap_ci(c - p, g).to_dict()
        assert pr["median"]["estimate"] == pytest.approx(np.median(c - p))
        assert pr["wilcoxon"]["p_value"] == pytest.approx(sps.wilcoxon(c - p).pvalue)
    # summary.json must take it
    import json
    json.dumps(s)


def test_fitness_filter_drops_exactly_the_pairs_below_the_threshold():
    from harness.protocols.registration import MIN_FITNESS, summarize

    pairs = _pairs_table(seed=1)
    pairs.loc[0, "fitness_partial"] = MIN_FITNESS  # at the threshold: kept
    pairs.loc[1, "fitness_partial"] = np.nan  # unknown: dropped
    pairs.loc[len(pairs) - 1, "fitness_partial"] = 0.9  # an unregistered row: never counted
    reg = pairs[pairs["rot_err_partial"].notna()]
    kept = reg[reg["fitness_partial"] >= MIN_FITNESS]
    assert 0 < len(kept) < len(reg) - 1 and 0 in kept.index and 1 not in kept.index
    ff = summarize(pairs)["statistics"]["fitness_filtered"]
    assert (ff["min_fitness"], ff["pairs"], ff["dropped"]) == (MIN_FITNESS, len(kept), len(reg) - len(kept))
    assert ff["tracks"] == kept["track_id"].nunique()
    for inp in ("partial", "complete"):
        for m in ("rot_err", "trans_err"):
            assert ff["errors"][inp][m] == describe(kept[f"{m}_{inp}"].to_numpy(dtype=float), kept["track_id"])
            assert ff["errors"][inp][m]["mean"]["estimate"] == pytest.approx(kept[f"{m}_{inp}"].mean())
    stricter = summarize(pairs, min_fitness=0.5)["statistics"]["fitness_filtered"]
    assert stricter["pairs"] == int((reg["fitness_partial"] >= 0.5).sum())


def test_summarize_takes_group_labels_and_one_track_gives_no_interval():
    from harness.protocols.registration import summarize

    pairs = _pairs_table(seed=2)
    # every pair its own group: the ordinary bootstrap over pairs
    st = summarize(pairs, groups=np.arange(len(pairs)))["statistics"]
    reg = pairs[pairs["rot_err_partial"].notna()]
    assert st["tracks"] == len(reg) and st["groups"] == "given labels"
    assert (st["errors"]["partial"]["rot_err"]["mean"]
            == bootstrap_ci(reg["rot_err_partial"], np.arange(len(reg))).to_dict())
    with pytest.raises(ValueError, match="labels"):
        summarize(pairs, groups=[1, 2])
    one = summarize(_pairs_table(tracks=1, unregistered=0))["statistics"]
    assert one["tracks"] == 1 and one["errors"]["complete"]["rot_err"]["mean"]["lo"] is None


def test_pooled_sequences_keep_equal_track_ids_apart():
    from harness.protocols.multi import combine_registration
    from harness.protocols.registration import LEVEL, N_BOOT

    a, b = _pairs_table(seed=3, tracks=4), _pairs_table(seed=4, tracks=4)  # track ids 0..3 in both
    o = combine_registration({"seq_a": a, "seq_b": b})["overall"]["statistics"]
    assert o["tracks"] == 8 and o["groups"] == "seq/track_id"
    reg = [p[p["rot_err_partial"].notna()] for p in (a, b)]
    col = np.concatenate([r["rot_err_partial"].to_numpy(dtype=float) for r in reg])
    labels = [f"seq_a/{t}" for t in reg[0]["track_id"]] + [f"seq_b/{t}" for t in reg[1]["track_id"]]
    assert o["errors"]["partial"]["rot_err"]["mean"] == bootstrap_ci(col, labels, "mean", N_BOOT, LEVEL).to_dict()
    merged = bootstrap_ci(col, np.concatenate([r["track_id"] for r in reg]))
    assert merged.groups == 4 and (merged.lo, merged.hi) != (o["errors"]["partial"]["rot_err"]["mean"]["lo"],
                                                             o["errors"]["partial"]["rot_err"]["mean"]["hi"])


def test_compare_completed_matches_pairs_by_key():
    from harness.protocols.compare import compare_completed, compare_variants, template_partners
    from harness.protocols.registration import RegistrationConfig

    net = _pairs_table(seed=5)
    tpl = net.copy()
    tpl["rot_err_complete"] = net["rot_err_complete"] * 0.5 + 0.1
    tpl["trans_err_complete"] = net["trans_err_complete"] + 0.05
    tpl = tpl.drop(index=3).sample(frac=1.0, random_state=0)  # a pair missing, the rows shuffled
    c = compare_completed(net, tpl)
    reg = net[net["rot_err_partial"].notna()].drop(index=3)
    d = (reg["rot_err_complete"] - (reg["rot_err_complete"] * 0.5 + 0.1)).to_numpy()
    assert c["pairs"] == len(reg) and c["tracks"] == reg["track_id"].nunique()
    assert c["rot_err"]["mean"] == bootstrap_ci(d, reg["track_id"]).to_dict()
    assert c["rot_err"]["wilcoxon"]["p_value"] == pytest.approx(sps.wilcoxon(d).pvalue)
    assert c["trans_err"]["mean"]["estimate"] == pytest.approx(-0.05)  # variant - template
    assert c["trans_err"]["wilcoxon"]["median_diff"] == pytest.approx(-0.05)
    assert template_partners(compare_variants(RegistrationConfig())) == {
        "gt": "template-gt", "noisy": "template-noisy", "estimated": "template-estimated",
        "detected": "template-detected"}
    assert template_partners(compare_variants(RegistrationConfig(model="template"))) == {}


def test_reports_show_the_intervals(tmp_path):
    import pandas as pd

    from harness.protocols.compare import compare_completed
    from harness.protocols.registration import summarize
    from harness.reports.report import interval_text, merge_interval_columns, statistics_section, write_compare_report

    pairs = _pairs_table(seed=6)
    s = summarize(pairs)
    st = s["statistics"]
    md = "\n".join(statistics_section(s))
    assert md.startswith("## Headline numbers with 95% intervals") and "**6 tracks**" in md
    for cell in (interval_text(st["errors"]["partial"]["rot_err"]["mean"]),
                 interval_text(st["errors"]["complete"]["trans_err"]["median"]),
                 interval_text(st["fitness_filtered"]["errors"]["partial"]["rot_err"]["mean"]),
                 interval_text(st["success"]["complete"]["rot_err"]["<2"], 1, percent=True),
                 interval_text(st["paired"]["rot_err"]["mean"]),
                 f"{st['paired']['rot_err']['wilcoxon']['p_value']:.3g}"):
        assert f"| {cell} |" in md, cell
    ci = st["errors"]["partial"]["rot_err"]["mean"]
    assert ci["groups"] == 6  # below harness.metrics.verdict.MIN_TRACKS: the estimate only, and why
    assert interval_text(ci) == f"{ci['estimate']:.3f} (too few tracks for an interval (6 < 8))"
    assert interval_text({**ci, "groups": 8}) == f"{ci['estimate']:.3f} [{ci['lo']:.3f}, {ci['hi']:.3f}]"
    assert interval_text({**ci, "lo": None}) == f"{ci['estimate']:.3f}" and interval_text(None) == ""
    df = merge_interval_columns(pd.DataFrame({"x": [1.0, np.nan], "x CI lo": [0.5, np.nan], "x CI hi": [2.0, np.nan],
                                              "y": ["a", "b"]}))
    assert list(df.columns) == ["x [95% CI]", "y"] and list(df["x [95% CI]"]) == ["1.000 [0.500, 2.000]", ""]
    # a column whose own crops come from fewer tracks than its row's ("X tracks"): its own count decides
    df = merge_interval_columns(pd.DataFrame({"tracks": [9, 9], "x": [1.0, 2.0], "x CI lo": [0.5, 1.5],
                                              "x CI hi": [2.0, 2.5], "x tracks": [7, 9], "z": [3.0, 3.0],
                                              "z CI lo": [2.0, 2.0], "z CI hi": [4.0, 4.0]}))
    assert list(df.columns) == ["tracks", "x [95% CI]", "z [95% CI]"]
    assert list(df["x [95% CI]"]) == ["1.000 (too few tracks for an interval (7 < 8))", "2.000 [1.500, 2.500]"]
    assert list(df["z [95% CI]"]) == ["3.000 [2.000, 4.000]"] * 2

    summary = {**s, "seq": "seq_x", "model": "vpcnet", "box_source": {"name": "gt"}}
    tpl = {**summary, "model": "template"}
    comparisons = {"gt": {"against": "template-gt", **compare_completed(pairs, pairs)}}
    from kitti_io.provenance import provenance

    table = write_compare_report(tmp_path, [("gt", summary), ("template-gt", tpl)], provenance({}, ["harness"]),
                                 comparisons)
    text = (tmp_path / "summary.md").read_text()
    assert table.loc[0, "partial mean rot (deg) CI lo"] == ci["lo"]
    row = next(line for line in text.splitlines() if line.startswith("| gt | vpcnet | gt | 30 | 2 |"))
    # no box errors in this summary: those two cells stay empty; 6 tracks: no interval in the table either
    assert f"|  |  | {interval_text(ci)} | " in row and "not given below 8 tracks" in text
    # against itself: zero difference, no test; over 6 tracks, no interval
    assert "| gt | template-gt | 30 | 6 | 0.000 (too few tracks for an interval (6 < 8)) |  |" in text


def test_table4_holds_the_track_intervals(tmp_path):
    import pandas as pd

    from harness.reports.tables import make_tables

    from .test_harness_tables import PAIRS_A, _pairs

    # two runs of PAIRS_A's tracks 1-3 (5 registered pairs)
    for sub in ("seq_a/registration", "seq_c/registration"):
        (tmp_path / sub).mkdir(parents=True)
        _pairs(PAIRS_A).to_csv(tmp_path / sub / "pairs.csv", index=False)
    make_tables(tmp_path, log=None)
    t4 = pd.read_csv(tmp_path / "tables" / "table4_registration.csv")
    reg = [p for p in PAIRS_A if p[2] is not None]
    g = [p[0] for p in reg]
    for col, i, stat in (("partial mean rot (deg)", 2, "mean"), ("complete median trans (m)", 5, "median")):
        ci = bootstrap_ci([p[i] for p in reg], g, stat)
        assert t4.loc[0, col] == pytest.approx(ci.estimate)
        assert (t4.loc[0, f"{col} CI lo"], t4.loc[0, f"{col} CI hi"]) == pytest.approx((ci.lo, ci.hi))
    assert list(t4["tracks"]) == [3, 3]
    md = (tmp_path / "tables" / "table4_registration.md").read_text()
    ci = bootstrap_ci([p[2] for p in reg], g)
    # 3 tracks: the CSV keeps the interval, the Markdown gives the estimate and why it has no interval
    assert f"| {ci.estimate:.4f} (too few tracks for an interval (3 < 8)) |" in md
    assert "CI lo" not in md.split("\n| run")[1]


def test_difference_of_medians_against_a_brute_force_bootstrap():
    from harness.metrics.stats import difference_of_statistics_ci, draw_group_counts

    rng = np.random.default_rng(5)
    groups = np.repeat(np.arange(6), 5)
    a = rng.normal(2.0, 1.0, 30)
    b = a.copy()
    b[::3] += 1.5  # a third of the pairs differ: the median of the differences is 0, the medians are not
    iv = difference_of_statistics_ci(a, b, groups, "median", n_boot=300, seed=2)
    assert iv.estimate == pytest.approx(np.median(a) - np.median(b))
    counts = draw_group_counts(6, 300, 2)
    boot = []
    for c in counts:  # each draw: the picked tracks' pairs, as often as picked, on both sides alike
        idx = np.concatenate([np.flatnonzero(groups == g) for g in range(6) for _ in range(c[g])])
        boot.append(np.median(a[idx]) - np.median(b[idx]))
    lo, hi = np.quantile(boot, [0.025, 0.975])
    assert (iv.lo, iv.hi) == pytest.approx((lo, hi))
    assert np.median(a - b) == 0.0 and iv.estimate < 0


def test_default_draws_are_n_boot_and_steadier_than_2000():
    """Every interval defaults to harness.metrics.stats.N_BOOT (10,000) draws; the spread of an interval's upper end
    over seeds shrinks with the draws as 1/sqrt(n) would have it (here: below 0.7 of the 2,000-draw spread)."""
    from harness.metrics.stats import N_BOOT, bootstrap_ci

    rng = np.random.default_rng(3)
    groups = np.repeat(np.arange(9), 20)
    values = rng.gamma(0.6, 4.0, size=len(groups)) * (1 + (groups == 4) * 5)  # one heavy track
    assert N_BOOT == 10_000
    assert bootstrap_ci(values, groups) == bootstrap_ci(values, groups, n_boot=N_BOOT)
    spread = {n: np.std([bootstrap_ci(values, groups, n_boot=n, seed=s).hi for s in range(12)])
              for n in (2000, 10_000)}
    assert spread[10_000] < 0.7 * spread[2000]
