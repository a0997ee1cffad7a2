"""scripts/seed_spread.py: the spread over training seeds and every pairing of two networks' seeds."""
import shutil

import pandas as pd
import pytest

from seed_spread import main, over_seed_rows, pairing_rows, spread_rows
from vpcnet.weights import shipped_path


def _per():
    """Two shapes x 2 partials; model a seeds 0, 1 and model b seed 0, values chosen by hand."""
    rows = []
    for model, seed, scale in (("a", 0, 1.0), ("a", 1, 1.5), ("b", 0, 2.0)):
        for shape, base in ((10, 1.0), (11, 3.0)):
            for partial in (0, 1):
                v = scale * (base + partial)
                rows.append({"split": "val", "model": model, "train_seed": seed, "seed": shape,
                             "partial": shape * 10 + partial, "cd_l1": v, "emd": 2 * v})
    return pd.DataFrame(rows)


def test_spread_is_the_range_of_the_seeds_means_over_their_mean():
    rows = {r["model"]: r for r in spread_rows(_per(), ("cd_l1", "emd"))}
    # a: seed means 2.5 and 3.75 (values 1, 2, 3, 4 scaled by 1 and 1.5); mean 3.125, range 1.25
    assert rows["a"]["seeds"] == 2 and rows["a"]["cd_l1 mean"] == pytest.approx(3.125)
    assert rows["a"]["cd_l1 spread"] == pytest.approx(1.25 / 3.125, abs=1e-4)
    assert rows["a"]["emd spread"] == pytest.approx(1.25 / 3.125, abs=1e-4)
    assert rows["b"]["seeds"] == 1 and rows["b"]["cd_l1 spread"] == 0


def test_every_seed_of_a_is_paired_with_every_seed_of_b():
    rows = pairing_rows(_per(), "a", "b", ("cd_l1",))
    assert [(r["a seed"], r["b seed"]) for r in rows] == [(0, 0), (1, 0)]
    # means 2.5 / 5.0 and 3.75 / 5.0; each partial's ratio is the same, so the interval is the point
    for r, want in zip(rows, (0.5, 0.75)):
        est, lo, hi = (float(x) for x in r["cd_l1 a / b"].replace("[", "").replace("]", "").replace(",", "").split())
        assert est == pytest.approx(want) and lo == pytest.approx(want) and hi == pytest.approx(want)


def test_over_seeds_is_welchs_interval_on_the_seed_means():
    from scipy import stats

    # a: seeds whose means are 1, 2, 3 (2 partials of 2 shapes each, the mean of 0.5x and 1.5x the value);
    # b: seeds with means 2 and 4
    want = {"a": (1.0, 2.0, 3.0), "b": (2.0, 4.0)}
    rows = []
    for model, values in want.items():
        for seed, v in enumerate(values):
            for shape in (10, 11):
                for partial, f in ((0, 0.5), (1, 1.5)):
                    rows.append({"split": "test", "model": model, "train_seed": seed, "seed": shape,
                                 "partial": shape * 10 + partial, "cd_l1": f * v})
    (row,) = over_seed_rows(pd.DataFrame(rows), "a", "b", ("cd_l1",))
    assert (row["a seeds"], row["b seeds"], row["a mean"], row["b mean"]) == (3, 2, 2.0, 3.0)
    assert row["a / b"] == pytest.approx(2 / 3, abs=1e-3)
    ci = stats.ttest_ind(want["a"], want["b"], equal_var=False).confidence_interval(0.95)
    est, lo, hi = (float(x) for x in row["a - b [95% over seeds]"].replace("[", "").replace("]", "")
                   .replace(",", "").split())
    assert est == pytest.approx(-1.0)
    assert lo == pytest.approx(ci.low, abs=1e-3) and hi == pytest.approx(ci.high, abs=1e-3)
    assert lo < -1.0 < hi


def test_over_seeds_has_no_interval_with_one_seed():
    (row,) = over_seed_rows(_per(), "a", "b", ("cd_l1",))
    assert row["b seeds"] == 1 and "nan" in row["a - b [95% over seeds]"]
    assert row["a / b"] == pytest.approx(3.125 / 5.0, abs=1e-3)


def test_bad_input_is_one_line(tmp_path, capsys):
    src = shipped_path("pcn", "cpu")
    dst = tmp_path / "pcn_copy.pt"
    shutil.copy(src, dst)
    shutil.copy(src.with_suffix(".json"), dst.with_suffix(".json"))
    assert main([str(dst), str(src), "--splits", "val"]) == 2  # two files of pcn seed 0
    assert main([str(src), "--splits", "nope"]) == 2
    assert main([str(src), "--pair", "vpcnet"]) == 2
    assert main(["/no/such.pt"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 and all(e.startswith("error:") for e in err)
    assert "seed 0" in err[0]
