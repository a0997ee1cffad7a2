"""The skew bench's pure functions (bench/sim_skew.py, issue 17) on hand-made tables with known answers.

Truths are computed here by hand: per-pair differences of two small pairs tables whose tracklet ids are
swapped between the drives (so matching must go by street vehicle), means and medians of a few values,
and bootstrap intervals over two tracks whose only possible statistics are listed (each extreme has
probability 1/4 per draw, so the 2.5% and 97.5% quantiles of 2000 draws are the extremes themselves).
"""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pandas as pd
import pytest

REPO = Path(__file__).resolve().parents[1]
NAN = float("nan")


@pytest.fixture(scope="module")
def sk():
    spec = importlib.util.spec_from_file_location("sim_skew_bench", REPO / "bench" / "sim_skew.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def vehicles_csv(rows) -> pd.DataFrame:
    """A gt/vehicles.csv table from (track_id, street_vehicle, parked, speed) tuples."""
    return pd.DataFrame(rows, columns=["track_id", "street_vehicle", "parked", "speed"]).assign(kind="x")


def pairs_csv(rows) -> pd.DataFrame:
    """A pairs.csv-like table from (track_id, frame_a, frame_b, rot_p, trans_p, rot_c, trans_c) tuples."""
    return pd.DataFrame(rows, columns=["track_id", "frame_a", "frame_b", "rot_err_partial", "trans_err_partial",
                                       "rot_err_complete", "trans_err_complete"])


def pick(rows, **want):
    found = [r for r in rows if all(r[k] == v for k, v in want.items())]
    assert len(found) == 1, (want, len(found))
    return found[0]


# ------------------------------------------------------------------------------------------- vehicles

def test_vehicle_table_marks_moving_by_parked(sk):
    v = sk.vehicle_table(vehicles_csv([(0, 5, 1, 0.0), (1, 7, 0, 6.4), (2, 5, 1, 0.0)]))
    assert list(v.index) == [0, 1, 2]
    assert list(v["street_vehicle"]) == [5, 7, 5]
    assert list(v["moving"]) == [False, True, False]
    assert list(v["parked"]) == [True, False, True]
    assert v.loc[1, "speed"] == 6.4


@pytest.mark.parametrize("table, words", [
    (vehicles_csv([(0, 5, 1, 0.0)]).drop(columns="parked"), "parked"),
    (vehicles_csv([(0, 5, 1, 0.0), (0, 6, 0, 3.0)]), "twice"),
    (vehicles_csv([(0, 5, 2, 0.0)]), "0 or 1"),
])
def test_vehicle_table_refuses_bad_tables(sk, table, words):
    with pytest.raises(ValueError, match=words):
        sk.vehicle_table(table)


def test_label_pairs_and_subsets(sk):
    v = sk.vehicle_table(vehicles_csv([(0, 5, 1, 0.0), (1, 7, 0, 6.4)]))
    p = sk.label_pairs(pairs_csv([(1, 0, 1, 1, 1, 1, 1), (0, 0, 1, 2, 2, 2, 2), (0, 1, 2, 3, 3, 3, 3)]), v)
    assert list(p["street_vehicle"]) == [7, 5, 5]
    assert list(p["moving"]) == [True, False, False]
    assert list(sk.subset(p, "moving")["rot_err_partial"]) == [1]
    assert list(sk.subset(p, "parked")["rot_err_partial"]) == [2, 3]
    assert len(sk.subset(p, "all")) == 3
    with pytest.raises(ValueError, match="subset"):
        sk.subset(p, "fast")


def test_label_pairs_refuses_unknown_tracks_and_duplicates(sk):
    v = sk.vehicle_table(vehicles_csv([(0, 5, 1, 0.0), (1, 5, 1, 0.0)]))
    with pytest.raises(ValueError, match="track_id"):
        sk.label_pairs(pairs_csv([(3, 0, 1, 1, 1, 1, 1)]), v)
    with pytest.raises(ValueError, match="street vehicle"):  # two tracklets of one vehicle in the same frames
        sk.label_pairs(pairs_csv([(0, 0, 1, 1, 1, 1, 1), (1, 0, 1, 1, 1, 1, 1)]), v)


# ------------------------------------------------------------------------------------------- marginal

def test_marginal_rows_by_hand(sk):
    v = sk.vehicle_table(vehicles_csv([(0, 5, 1, 0.0), (1, 7, 0, 6.4)]))
    # track 0 (parked): rotation 1, 3; track 1 (moving): 5 and one pair not registered
    p = sk.label_pairs(pairs_csv([(0, 0, 1, 1.0, 0.1, 0.5, 0.01), (0, 1, 2, 3.0, 0.3, 0.7, 0.03),
                                  (1, 0, 1, 5.0, 0.5, 0.9, 0.05), (1, 1, 2, NAN, NAN, NAN, NAN)]), v)
    rows = sk.marginal_rows(p, "skewed", "gt")
    assert len(rows) == 3 * 2 * 2 * 2  # subsets x inputs x metrics x statistics
    for stat in ("mean", "median"):
        r = pick(rows, vehicles="all", input="partial", metric="rot_err", statistic=stat)
        assert (r["pairs"], r["registered"], r["n"], r["groups"]) == (4, 3, 3, 2)
        assert r["estimate"] == pytest.approx(3.0)
        # draws: track 0 twice -> 2 (mean of 1,1,3,3; median 2), track 1 twice -> 5, one of each -> 3
        assert r["lo"] == pytest.approx(2.0) and r["hi"] == pytest.approx(5.0)
    r = pick(rows, vehicles="parked", input="complete", metric="trans_err", statistic="mean")
    assert (r["pairs"], r["registered"], r["groups"]) == (2, 2, 1)
    assert r["estimate"] == pytest.approx(0.02)
    assert r["lo"] is None and r["hi"] is None  # one track: no interval
    r = pick(rows, vehicles="moving", input="partial", metric="rot_err", statistic="median")
    assert (r["pairs"], r["registered"], r["estimate"]) == (2, 1, 5.0)
    assert {r["kind"] for r in rows} == {"marginal"} and {r["drive"] for r in rows} == {"skewed"}


# --------------------------------------------------------------------------------------------- paired

def _two_drives(sk):
    """Skewed and unskewed labelled pairs of the same street vehicles 5 (parked) and 7 (moving), whose
    tracklet ids are swapped between the drives; vehicle 9's pairs are in different frames."""
    vs = sk.vehicle_table(vehicles_csv([(0, 5, 1, 0.0), (1, 7, 0, 6.4), (2, 9, 0, 8.0)]))
    vu = sk.vehicle_table(vehicles_csv([(0, 7, 0, 6.4), (1, 5, 1, 0.0), (2, 9, 0, 8.0)]))
    skewed = sk.label_pairs(pairs_csv([
        (0, 0, 1, 3.0, 0.30, 1.0, 0.10),   # vehicle 5
        (0, 1, 2, 5.0, 0.50, 1.0, 0.10),   # vehicle 5
        (1, 0, 1, 1.0, 0.10, 2.0, 0.20),   # vehicle 7
        (1, 1, 2, 4.0, 0.40, 2.0, 0.20),   # vehicle 7 (not registered in the unskewed drive)
        (2, 3, 4, 9.0, 0.90, 9.0, 0.90)]), vs)  # vehicle 9: only in this drive
    unskewed = sk.label_pairs(pairs_csv([
        (1, 0, 1, 2.0, 0.25, 1.5, 0.10),   # vehicle 5: differences +1, -0.5 (completed rot)
        (1, 1, 2, 2.0, 0.45, 1.5, 0.10),   # vehicle 5: +3, -0.5
        (0, 0, 1, 3.0, 0.10, 2.0, 0.30),   # vehicle 7: -2, 0
        (0, 1, 2, NAN, NAN, NAN, NAN),     # vehicle 7: not registered
        (2, 5, 6, 1.0, 0.10, 1.0, 0.10)]), vu)  # vehicle 9: only in this drive
    return skewed, unskewed


def test_paired_rows_match_by_street_vehicle(sk):
    skewed, unskewed = _two_drives(sk)
    rows = sk.paired_rows(skewed, unskewed, "detected", "sim_00")
    assert len(rows) == 3 * 2 * 2 * 2
    r = pick(rows, vehicles="all", input="partial", metric="rot_err", statistic="mean")
    # differences of rotation, partial: vehicle 5: 3-2 = +1, 5-2 = +3; vehicle 7: 1-3 = -2 (its second pair NaN)
    assert (r["pairs"], r["registered"], r["n"], r["groups"]) == (4, 3, 3, 2)
    assert r["estimate"] == pytest.approx(2.0 / 3.0)
    # draws: vehicle 5 twice -> mean 2, vehicle 7 twice -> -2, one of each -> 2/3
    assert r["lo"] == pytest.approx(-2.0) and r["hi"] == pytest.approx(2.0)
    assert r["drive"] == "skewed-unskewed" and r["box_source"] == "detected" and r["kind"] == "paired"
    r = pick(rows, vehicles="all", input="partial", metric="rot_err", statistic="median")
    assert r["estimate"] == pytest.approx(1.0)
    # draws: vehicle 5 twice -> median of 1,1,3,3 = 2; vehicle 7 twice -> -2; one of each -> 1
    assert r["lo"] == pytest.approx(-2.0) and r["hi"] == pytest.approx(2.0)
    r = pick(rows, vehicles="parked", input="partial", metric="trans_err", statistic="mean")
    assert (r["pairs"], r["registered"], r["n"], r["groups"]) == (2, 2, 2, 1)
    assert r["estimate"] == pytest.approx((0.05 + 0.05) / 2)  # 0.30-0.25, 0.50-0.45
    assert r["lo"] is None
    r = pick(rows, vehicles="moving", input="complete", metric="rot_err", statistic="mean")
    assert (r["pairs"], r["registered"], r["n"], r["estimate"]) == (2, 1, 1, 0.0)
    r = pick(rows, vehicles="parked", input="complete", metric="rot_err", statistic="median")
    assert r["estimate"] == pytest.approx(-0.5)
    assert r["wilcoxon_p"] is not None  # two nonzero differences


# ---------------------------------------------------------------------------------- drives and text

MANIFEST = {"version": 3, "seed": 0, "frames": 12, "date": "2099_01_01", "drive": 0, "complete": True,
            "street": {"lane_width": 3.3}, "track_ids": [1, 2, 3]}


def test_check_same_drive(sk):
    sk.check_same_drive({**MANIFEST, "skew": True}, {**MANIFEST, "skew": False, "track_ids": [1, 4]})
    sk.check_same_drive(dict(MANIFEST), {**MANIFEST, "skew": False})  # no field: skewed
    with pytest.raises(ValueError, match="seed"):
        sk.check_same_drive({**MANIFEST, "skew": True}, {**MANIFEST, "skew": False, "seed": 1})
    with pytest.raises(ValueError, match="street"):
        sk.check_same_drive({**MANIFEST, "skew": True}, {**MANIFEST, "skew": False, "street": {"lane_width": 3.0}})
    with pytest.raises(ValueError, match="made with skew"):
        sk.check_same_drive({**MANIFEST, "skew": True}, {**MANIFEST, "skew": True})
    with pytest.raises(ValueError, match="without skew"):
        sk.check_same_drive({**MANIFEST, "skew": False}, {**MANIFEST, "skew": False})
    with pytest.raises(ValueError, match="not finished"):
        sk.check_same_drive({**MANIFEST, "complete": False}, {**MANIFEST, "skew": False})


def test_beyond_and_interval_text(sk):
    assert sk.beyond(0.1, 0.3) == "above 0" and sk.beyond(-0.3, -0.1) == "below 0"
    assert sk.beyond(-0.1, 0.3) == "" and sk.beyond(0.0, 0.3) == "" and sk.beyond(None, None) == ""
    assert sk.beyond(NAN, 1.0) == ""
    row = {"estimate": 0.5, "lo": 0.1, "hi": 0.9, "metric": "rot_err"}
    assert sk.interval_text(row) == "0.500 [0.100, 0.900]"
    assert sk.interval_text(row, signed=True) == "**+0.500 [+0.100, +0.900]**"
    assert sk.interval_text({**row, "metric": "trans_err", "lo": -0.1}, signed=True) == "+0.5000 [-0.1000, +0.9000]"
    assert sk.interval_text({**row, "lo": None, "hi": None}) == "0.500"
    assert sk.interval_text({**row, "estimate": None}) == ""


def test_reading_lines_names_the_differences_beyond_their_intervals(sk):
    base = {"kind": "paired", "drive": "skewed-unskewed", "box_source": "gt", "input": "complete",
            "statistic": "mean", "groups": 4, "wilcoxon_p": 0.01}
    rows = [{**base, "vehicles": "moving", "metric": "trans_err", "estimate": 0.02, "lo": 0.01, "hi": 0.03, "n": 10},
            {**base, "vehicles": "parked", "metric": "rot_err", "estimate": 0.1, "lo": -0.1, "hi": 0.3, "n": 10},
            {**base, "vehicles": "parked", "metric": "trans_err", "estimate": 0.1, "lo": None, "hi": None, "n": 3},
            {**base, "vehicles": "all", "metric": "rot_err", "estimate": None, "lo": None, "hi": None, "n": 0},
            {"kind": "marginal", "lo": 1.0, "hi": 2.0}]
    lines = sk.reading_lines(rows)
    assert lines[0].startswith("- No pair of all vehicles") and "gt boxes" in lines[0]
    assert lines[1].startswith("- 1 differences have no interval")
    assert "moving vehicles" in lines[2] and "+0.0200 [+0.0100, +0.0300] m" in lines[2] and "higher" in lines[2]
    assert lines[-1] == "- The other 1 paired intervals hold 0."
    none = sk.reading_lines([rows[1]])
    assert len(none) == 1 and "all 1 intervals hold 0" in none[0]
