"""scripts/convergence.py: the doubling criterion on hand-made scores."""

import pandas as pd
import pytest

from convergence import FLAT, doubling_table, score_runs


def test_doubling_gains_and_verdicts_by_hand():
    rows = [("vpcnet", 1000, 14.0), ("vpcnet", 2000, 13.0), ("vpcnet", 4000, 12.9), ("pcn", 4000, 18.0),
            ("pcn", 8000, 17.0), ("vpcnet", 3000, 13.5)]
    final = pd.DataFrame([{"model": m, "recipe": "budget", "batch": 8, "refiner_input": "thin" if m == "vpcnet" else "",
                           "steps": s, "cd_l1": c} for m, s, c in rows])
    t = doubling_table(final).set_index(["model", "steps"])
    assert FLAT == 0.02
    assert t.loc[("vpcnet", 1000), "flattened"] == "" and pd.isna(t.loc[("vpcnet", 1000), "gain_over_half"])
    assert t.loc[("vpcnet", 2000), "gain_over_half"] == pytest.approx(1 - 13 / 14, abs=1e-4)
    assert t.loc[("vpcnet", 2000), "flattened"] == "no"
    assert t.loc[("vpcnet", 4000), "gain_over_half"] == pytest.approx(1 - 12.9 / 13, abs=1e-4)  # 0.77%
    assert t.loc[("vpcnet", 4000), "flattened"] == "yes"
    assert t.loc[("vpcnet", 3000), "flattened"] == ""  # no run with half its steps
    assert t.loc[("pcn", 8000), "gain_over_half"] == pytest.approx(1 - 17 / 18, abs=1e-4)
    # another batch size is another group: no gain against the batch-8 runs
    other = pd.concat([final, final.iloc[[1]].assign(batch=16, steps=2000)])
    t2 = doubling_table(other)
    assert t2[(t2["batch"] == 16)]["flattened"].tolist() == [""]


def test_all_scored_keeps_the_rows_of_runs_whose_folders_are_gone(tmp_path):
    rows = [{"run": "vpcnet_2k", "model": "vpcnet", "recipe": "budget", "batch": 8, "refiner_input": "thin",
             "steps": 2000, "cd_l1": 13.0, "checkpoint_sha256": "a" * 64},
            {"run": "vpcnet_4k", "model": "vpcnet", "recipe": "budget", "batch": 8, "refiner_input": "thin",
             "steps": 4000, "cd_l1": 12.9, "checkpoint_sha256": "b" * 64}]
    pd.DataFrame(rows).to_csv(tmp_path / "final.csv", index=False)
    assert score_runs([], tmp_path).empty  # only the named runs
    kept = score_runs([], tmp_path, all_scored=True)
    assert kept["run"].tolist() == ["vpcnet_2k", "vpcnet_4k"]
    t = doubling_table(kept).set_index("steps")
    assert t.loc[4000, "gain_over_half"] == pytest.approx(1 - 12.9 / 13.0, abs=1e-4)
