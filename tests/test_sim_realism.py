"""The realism bench's statistics (bench/sim_realism.py, issue 17 part 4) on hand-made inputs with known answers.

Truths are independent of the code under test: yaw steps chosen by hand (the wrap-around at +-pi included),
points placed at the nominal HDL-64E beam elevations (upper block +2 deg down in 1/3 deg steps, lower block
-8.83 deg to -24.8 deg), hand-made per-bin tables whose pass / fail is decided here, and two identical
samples for the KS test. One test runs the measurement on the real sample against itself: every target met.
"""
from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def sr():
    spec = importlib.util.spec_from_file_location("sim_realism_bench", REPO / "bench" / "sim_realism.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# The HDL-64E's nominal beams (datasheet: +2.0 to -24.8 deg; upper block spaced 1/3 deg, lower ~1/2 deg).
NOMINAL_DEG = np.concatenate([2.0 - np.arange(32) / 3.0, np.linspace(-8.83, -24.8, 32)])


def points_at(elev_deg, ranges, azimuths_deg) -> np.ndarray:
    """(N, 3) points at the given elevations (deg), horizontal ranges (m) and azimuths (deg), sensor frame."""
    e, r, a = (np.radians(np.asarray(v, dtype=float)) if i != 1 else np.asarray(v, dtype=float)
               for i, v in enumerate((elev_deg, ranges, azimuths_deg)))
    return np.stack([r * np.cos(a), r * np.sin(a), r * np.tan(e)], axis=1)


# ----------------------------------------------------------------------------------------------- rings

def test_ring_estimate_recovers_every_nominal_beam(sr):
    k = np.arange(64)
    for r, az in ((5.0, 0.0), (15.0, 90.0), (37.0, -135.0)):
        p = points_at(NOMINAL_DEG, np.full(64, r), np.full(64, az))
        assert (sr.estimate_rings(p, NOMINAL_DEG) == k).all()
        # the default table (the simulator's beam layout) is the nominal one to well within a beam spacing
        assert (sr.estimate_rings(p) == k).all()


def test_ring_estimate_nearest_beam_and_beyond_the_fan(sr):
    table = [0.0, -10.0]
    p = points_at([5.0, -4.9, -5.1, -30.0, 0.0], [10, 10, 10, 10, 10], [0, 0, 0, 0, 0])
    assert sr.estimate_rings(p, table).tolist() == [0, 0, 1, 1, 0]
    # a point 0.1 deg off a beam of the upper block (1/3 deg spacing) still belongs to it
    p = points_at(NOMINAL_DEG[:32] + 0.1, np.full(32, 12.0), np.zeros(32))
    assert (sr.estimate_rings(p, NOMINAL_DEG) == np.arange(32)).all()
    assert sr.estimate_rings(np.zeros((0, 4)), NOMINAL_DEG).shape == (0,)
    with pytest.raises(ValueError, match=r"points must be \(N, >=3\)"):
        sr.estimate_rings(np.zeros((4, 2)))


def test_ring_stats_counts_points_and_rings(sr):
    # two points on each of beams 3, 10 and 40, at different ranges and azimuths
    elev = np.repeat(NOMINAL_DEG[[3, 10, 40]], 2)
    p = points_at(elev, [8, 9, 12, 12.5, 15, 16], [0, 1, 2, 3, 4, 5])
    n, rings, per_ring = sr.ring_stats(p, NOMINAL_DEG)
    assert (n, rings, per_ring) == (6, 3, 2.0)
    n, rings, per_ring = sr.ring_stats(np.zeros((0, 3)), NOMINAL_DEG)
    assert (n, rings) == (0, 0) and math.isnan(per_ring)


# ------------------------------------------------------------------------------------------ relative yaw

def tracks(rows):
    return pd.DataFrame(rows, columns=["seq", "track_id", "frame", "yaw", "range"])


def test_relative_yaw_known_steps_and_gaps(sr):
    t = tracks([("a", 1, 0, 0.0, 10.0), ("a", 1, 1, 0.1, 11.0), ("a", 1, 2, 0.3, 12.0),
                ("a", 2, 5, 1.0, 20.0), ("a", 2, 7, 1.5, 20.0),           # a gap: no pair
                ("b", 1, 3, -0.2, 30.0)])                                 # same id, other drive: no pair
    out = sr.relative_yaw(t)
    assert out[["seq", "track_id", "frame"]].values.tolist() == [["a", 1, 0], ["a", 1, 1]]
    assert np.allclose(out["dyaw_deg"], [math.degrees(0.1), math.degrees(0.2)])
    assert out["range"].tolist() == [10.0, 11.0]


def test_relative_yaw_wraps_around_pi(sr):
    e = 0.05
    t = tracks([("s", 1, 0, math.pi - e, 9.0), ("s", 1, 1, -math.pi + e, 9.0),   # +0.1 rad across +pi
                ("s", 1, 2, math.pi - 3 * e, 9.0),                              # -0.2 rad back across -pi
                ("s", 2, 0, 0.0, 9.0), ("s", 2, 1, math.pi, 9.0),               # a half turn: 180 deg
                ("s", 3, 0, 3.0, 9.0), ("s", 3, 1, 3.0 + 2 * math.pi, 9.0)])    # a full turn: 0
    out = sr.relative_yaw(t)
    assert np.allclose(out["dyaw_deg"], [math.degrees(0.1), math.degrees(0.2), 180.0, 0.0], atol=1e-9)
    assert (out["dyaw_deg"] <= 180.0).all()


def test_relative_yaw_refuses_bad_tables(sr):
    with pytest.raises(ValueError, match="twice"):
        sr.relative_yaw(tracks([("s", 1, 0, 0.0, 5.0), ("s", 1, 0, 0.1, 5.0)]))
    with pytest.raises(ValueError, match="yaw"):
        sr.relative_yaw(pd.DataFrame({"track_id": [1], "frame": [0], "range": [1.0]}))
    # no seq column: one drive
    out = sr.relative_yaw(pd.DataFrame({"track_id": [1, 1], "frame": [0, 1], "yaw": [0.0, 0.5], "range": [1.0, 1.0]}))
    assert np.allclose(out["dyaw_deg"], [math.degrees(0.5)])


def test_yaw_summary_zeros_and_quantiles(sr):
    s = sr.yaw_summary([0.0, 0.0, 1.0, 2.0, 3.0])
    assert s["n"] == 5 and s["zeros"] == pytest.approx(0.4)
    assert s["q50"] == 1.0 and s["q25"] == 0.0 and s["q75"] == 2.0 and s["max"] == 3.0
    assert math.isnan(sr.yaw_summary([])["q50"])


def test_ks_identical_and_disjoint_samples(sr):
    x = np.random.default_rng(0).normal(size=200)
    same = sr.ks_compare(x, x.copy())
    assert same["statistic"] == 0.0 and same["pvalue"] == pytest.approx(1.0) and same["n_a"] == same["n_b"] == 200
    apart = sr.ks_compare(np.zeros(50), np.ones(60))
    assert apart["statistic"] == 1.0 and apart["pvalue"] < 1e-10
    with pytest.raises(ValueError, match="non-empty"):
        sr.ks_compare([], [1.0])


# ----------------------------------------------------------------------------------- tables and targets

def test_bin_table_edges_and_medians(sr):
    crops = pd.DataFrame({"range": [0.0, 9.99, 10.0, 19.9, 25.0, 79.0],
                          "points": [100, 300, 40, 60, 0, 2], "rings": [10, 30, 4, 6, 0, 1],
                          "per_ring": [10.0, 10.0, 10.0, 10.0, np.nan, 2.0]})
    b = sr.bin_table(crops)
    assert b.index.tolist() == ["0-10", "10-20", "20-30", "30-40", "40-60", "60-80"]
    assert b["crops"].tolist() == [2, 2, 1, 0, 0, 1]
    assert b.loc["0-10", "median"] == 200 and b.loc["10-20", "median"] == 50 and b.loc["10-20", "rings"] == 5
    assert b.loc["20-30", "rings"] == 0 and math.isnan(b.loc["20-30", "per_ring"])   # an empty crop
    assert math.isnan(b.loc["30-40", "median"])


def test_small_shares(sr):
    crops = pd.DataFrame({"range": [5, 15, 25, 35, 45, 55], "points": [5, 50, 500, 9, 0, 200]})
    s = sr.small_shares(crops)
    assert s.loc["under 10 points, < 40 m", "share"] == pytest.approx(2 / 4)
    assert s.loc["under 100 points, < 40 m", "share"] == pytest.approx(3 / 4)
    assert s.loc["under 10 points, all ranges", "share"] == pytest.approx(3 / 6)
    assert s.loc["under 100 points, all ranges", ["count", "crops"]].tolist() == [4, 6]


def test_ratio_and_band(sr):
    assert sr.ratio(0.0, 0.0) == 1.0 and math.isinf(sr.ratio(1.0, 0.0)) and math.isnan(sr.ratio(np.nan, 1.0))
    assert sr.band_check(1.2, 1.2) == (True, 1.0) and sr.band_check(1 / 1.2, 1.2) == (True, 1.0)
    ok, off = sr.band_check(1.5, 1.2)
    assert not ok and off == pytest.approx(1.25)
    ok, off = sr.band_check(0.5, 1.2)
    assert not ok and off == pytest.approx(1 / 0.6)
    assert sr.band_check(0.0, 1.5) == (False, math.inf)


def hand_bins(crops, median, rings, per_ring):
    idx = ["0-10", "10-20", "20-30"]
    return pd.DataFrame({"crops": crops, "median": median, "rings": rings, "per_ring": per_ring}, index=idx)


def hand_shares(values, crops):
    idx = ["under 10 points, < 40 m", "under 100 points, < 40 m"]
    return pd.DataFrame({"share": values, "count": [0, 0], "crops": crops}, index=idx)


def test_target_rows_decide_bin_by_bin(sr):
    real = hand_bins([30, 25, 5], [100.0, 50.0, 10.0], [20.0, 10.0, 5.0], [5.0, 5.0, 2.0])
    # 1.1x (met), 1.4x (missed by 1.4 / 1.2), 3x in a bin of 5 real crops (untested)
    sim = hand_bins([99, 99, 99], [110.0, 70.0, 30.0], [20.0, 8.0, 5.0], [5.5, 6.5, 2.0])
    shares_r, shares_s = hand_shares([0.1, 0.4], [55, 55]), hand_shares([0.14, 0.8], [9, 9])
    ks = {"statistic": 0.1, "pvalue": 0.3, "n_a": 40, "n_b": 50, "real_median": 0.5, "sim_median": 0.6}
    rows = sr.target_rows(real, sim, shares_r, shares_s, ks)
    med = rows[rows["target"] == "median points per crop"].set_index("scope")
    assert med["met"].tolist() == ["yes", "no", "untested"]
    assert (med.loc["10-20 m", "measured"] == pytest.approx(1.4)
            and med.loc["10-20 m", "off"] == pytest.approx(1.4 / 1.2))
    sh = rows[rows["target"] == "share of crops with few points"].set_index("scope")
    assert sh["met"].tolist() == ["yes", "no"]                      # 1.4x within 1.5x; 2x not
    pr = rows[rows["target"] == "points per ring, 10-20 m"]
    assert pr["met"].tolist() == ["no"] and pr["measured"].iloc[0] == pytest.approx(1.3)
    rh = rows[rows["target"] == "rings hit per crop, 10-20 m"]
    assert rh["met"].tolist() == ["no"] and rh["measured"].iloc[0] == pytest.approx(0.8)   # 0.8 < 1 / 1.2
    yaw = rows[rows["target"].str.startswith("relative yaw")]
    assert yaw["met"].tolist() == ["yes"] and yaw["measured"].iloc[0] == 0.3
    summary = sr.target_summary(rows).set_index("target")
    assert summary.loc["median points per crop", "met"] == "no"
    assert "10-20 m: 1.4x" in summary.loc["median points per crop", "how far"]
    assert "20-30 m: 5 real crops (< 20): not tested" in summary.loc["median points per crop", "how far"]
    assert summary.loc["relative yaw, adjacent frames (KS)", "met"] == "yes"
    assert summary.loc["rings hit per crop, 10-20 m", "met"] == "no"     # 0.8 < 1/1.2


def test_target_rows_untested_and_failing_ks(sr):
    real = hand_bins([1, 2, 3], [1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [1.0, 1.0, 1.0])
    rows = sr.target_rows(real, real, hand_shares([0.0, 0.0], [3, 3]), hand_shares([0.0, 0.0], [3, 3]), None)
    summary = sr.target_summary(rows).set_index("target")
    assert (summary["met"] == "untested").all()
    ks = {"statistic": 0.9, "pvalue": 1e-6, "n_a": 40, "n_b": 50, "real_median": 0.5, "sim_median": 0.0}
    rows = sr.target_rows(real, real, hand_shares([0.0, 0.0], [3, 3]), hand_shares([0.0, 0.0], [3, 3]), ks)
    yaw = rows[rows["target"].str.startswith("relative yaw")].iloc[0]
    assert yaw["met"] == "no" and yaw["off"] == pytest.approx(0.05 / 1e-6)


def test_parse_sim_names(sr):
    assert sr.parse_sim_names("sim_00") == ["sim_00"]
    assert sr.parse_sim_names("sim_03..sim_05,sim_00,sim_04") == ["sim_03", "sim_04", "sim_05", "sim_00"]
    for bad, msg in (("sim_3", "expected sim_NN"), ("sim_05..sim_02", "backwards"), ("tracking_0000", "expected")):
        with pytest.raises(ValueError, match=msg):
            sr.parse_sim_names(bad)


def test_bad_options_give_one_line_errors(sr, capsys, tmp_path):
    assert sr.main(["--sim", "sim_1", "--out", str(tmp_path)]) == 2
    assert sr.main(["--kitti-root", str(tmp_path / "none"), "--sim-root", str(tmp_path), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("error: ") for line in err)
    assert not list(tmp_path.glob("*.md"))


# -------------------------------------------------------------------------------------- the real sample

def test_real_sample_against_itself_meets_every_target(sr, kitti_sample):
    """The real sample measured against itself: ratios 1, KS statistic 0, every tested target met."""
    real = sr.real_samples(kitti_sample)
    kinds = {k for k, _ in real}
    assert "tracking" in kinds
    with_scans = [d for _, d in real if d.frames]
    m = sr.measure(real, with_scans, ("Car",))
    assert m["ks"]["statistic"] == 0.0
    tested = m["targets"][m["targets"]["met"] != "untested"]
    assert len(tested) >= 8 and (tested["met"] == "yes").all()
    # tracking 0000 alone fills the 10-20 m bin well past the 20 crops a test needs
    assert m["real_bins"].loc["10-20", "crops"] >= 20
    assert (m["real_crops"]["rings"] <= m["real_crops"]["points"]).all()
