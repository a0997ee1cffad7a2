"""scripts/seed_spread.py: the spread over training seeds and every pairing of two networks' seeds."""
import shutil
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from seed_spread import main, pairing_rows, spread_rows  # noqa: E402

from vpcnet.weights import shipped_path  # noqa: E402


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
