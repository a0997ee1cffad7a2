"""The verdict sentence atop every summary (harness.metrics.verdict), checked on hand-worked intervals and on a
synthetic pairs table whose differences are known exactly."""
import numpy as np
import pandas as pd
import pytest

from harness.metrics.registration_stats import registration_statistics, still_statistics
from harness.metrics.verdict import MIN_TRACKS, Against, verdict
from harness.reports.report_baselines import interval_text, registration_verdict


def iv(est, lo, hi, groups=9):
    return {"estimate": est, "lo": lo, "hi": hi, "n": 30, "groups": groups, "level": 0.95}


def test_every_baseline_beaten_is_helped():
    v = verdict("pcn completions", "E_R mean", 0.5, [Against("the still baseline", 0.7, iv(-0.2, -0.3, -0.1)),
                                                     Against("the partial crops", 2.0, iv(-1.5, -2.0, -1.0))],
                9, unit="deg")
    assert v["outcome"] == "helped"
    assert v["against"] == {"the still baseline": "beaten", "the partial crops": "beaten"}
    assert v["sentence"].startswith("**Verdict: better than every baseline of this run.**")
    assert "difference -0.200 [-0.300, -0.100]" in v["sentence"]


def test_one_baseline_not_beaten_is_named_in_the_opening():
    v = verdict("pcn completions", "E_R mean", 1.45, [Against("the still baseline", 0.71, iv(0.74, 0.58, 0.95)),
                                                      Against("the partial crops", 7.7, iv(-6.2, -11.3, -2.2))], 9)
    assert v["outcome"] == "did not help"
    assert v["sentence"].startswith("**Verdict: worse than the still baseline.**")


def test_an_interval_over_zero_is_not_shown():
    v = verdict("x", "E_R mean", 1.0, [Against("the still baseline", 1.1, iv(-0.1, -0.3, 0.1))], 9)
    assert v["outcome"] == "not shown"
    assert v["against"]["the still baseline"] == "not distinguishable"
    assert "not distinguishable from the still baseline" in v["sentence"]


def test_higher_is_better_reverses_the_sides():
    up = verdict("pcn", "recall", 0.3, [Against("the template", 0.2, iv(0.1, 0.05, 0.15))], 9,
                 lower_is_better=False)
    down = verdict("pcn", "recall", 0.3, [Against("the template", 0.2, iv(0.1, 0.05, 0.15))], 9)
    assert (up["outcome"], down["outcome"]) == ("helped", "did not help")


@pytest.mark.parametrize("tracks", [None, 0, 2, MIN_TRACKS - 1])
def test_too_few_tracks_gives_no_interval_and_no_verdict(tracks):
    v = verdict("x", "E_R mean", 1.0, [Against("the still baseline", 2.0, iv(-1.0, -1.5, -0.5, groups=2))],
                tracks)
    assert v["outcome"] == "too few tracks" and v["against"] == {}
    assert "so no verdict" in v["sentence"] and "[" not in v["sentence"]
    assert f"too few tracks for an interval ({int(tracks or 0)} < {MIN_TRACKS})" in v["sentence"]


def test_interval_text_drops_intervals_below_the_minimum():
    assert interval_text(iv(1.0, 0.5, 1.5, groups=MIN_TRACKS)) == "1.000 [0.500, 1.500]"
    assert interval_text(iv(1.0, 0.5, 1.5, groups=2)) == f"1.000 (too few tracks for an interval (2 < {MIN_TRACKS}))"
    assert interval_text(iv(1.0, None, None, groups=1)) == "1.000"


def _pairs(n_tracks: int, complete_shift: float) -> pd.DataFrame:
    """Pairs whose still error is s and completed error is s + complete_shift exactly, partial 2 s."""
    rng = np.random.default_rng(0)
    rows = []
    for t in range(n_tracks):
        for f in range(4):
            s = float(rng.uniform(0.5, 1.5))
            rows.append({"track_id": t, "frame_a": f, "frame_b": f + 1, "rot_err_partial": 2 * s,
                         "trans_err_partial": 0.2, "rot_err_complete": s + complete_shift, "trans_err_complete": 0.1,
                         "fitness_partial": 0.5, "fitness_complete": 0.5, "rot_err_still": s,
                         "trans_err_still": 0.3})
    return pd.DataFrame(rows)


@pytest.mark.parametrize("shift, outcome", [(-0.25, "helped"), (0.25, "did not help")])
def test_registration_verdict_reads_the_paired_differences(shift, outcome):
    pairs = _pairs(10, shift)
    summary = {"statistics": registration_statistics(pairs), "still": still_statistics(pairs), "model": "pcn",
               "box_source": {"name": "detected"}}
    v = registration_verdict(summary)
    assert v["outcome"] == outcome and v["tracks"] == 10
    # every pair differs from the still by exactly `shift`, so the interval collapses onto it
    diff = summary["still"]["rot_err"]["complete_minus_still"]["mean"]
    assert diff["estimate"] == pytest.approx(shift) and diff["lo"] == pytest.approx(shift)
    assert f"difference {shift:+.3f} [{shift:+.3f}, {shift:+.3f}]" in v["sentence"]
    assert "Not in this run: the template" in v["sentence"]


def test_registration_verdict_in_labelled_boxes_says_so():
    pairs = _pairs(10, -0.25)
    summary = {"statistics": registration_statistics(pairs), "still": still_statistics(pairs), "model": "template",
               "box_source": {"name": "gt"}}
    v = registration_verdict(summary)
    assert v["sentence"].startswith("**Verdict, in labelled boxes:")
    assert "what the label gives, not what completion buys" in v["sentence"]
    assert "Not in this run" not in v["sentence"]  # the run is the template's own


def test_registration_verdict_with_three_tracks_makes_none():
    pairs = _pairs(3, -0.25)
    summary = {"statistics": registration_statistics(pairs), "still": still_statistics(pairs), "model": "pcn",
               "box_source": {"name": "detected"}}
    assert registration_verdict(summary)["outcome"] == "too few tracks"
