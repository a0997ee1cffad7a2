"""scripts/canon_cd.py: a corrector that says every box is right leaves every completion as it was (ratio 1 in
perfect and moved boxes, no corrector error in perfect boxes), and the moved boxes cost the network CD."""
import json

import numpy as np
import pandas as pd
import pytest

import canon_cd
from vpcnet.weights import shipped_path

pytestmark = pytest.mark.usefixtures("tiny_canon_partials")


def test_an_identity_corrector_changes_nothing(tmp_path, constant_corrector):
    constant_corrector(tmp_path / "id.pt", (0.0, 1.0, np.zeros(3)), "id")  # the box is right, surely not turned
    assert canon_cd.main(["--weights", f"pcn={shipped_path('pcn', 'cpu')}", "--canon", "pcn", "--box-net",
                          str(tmp_path / "id.pt"), "--ratio", "pcn+canon=pcn", "--samples", "6",
                          "--out", str(tmp_path / "out")]) == 0
    rows = pd.read_csv(tmp_path / "out/per_partial.csv")
    for cond in ("perfect", "moved"):
        a = rows[(rows.row == "pcn") & (rows.boxes == cond)].sort_values("partial")["cd_l1"].to_numpy()
        b = rows[(rows.row == "pcn+canon") & (rows.boxes == cond)].sort_values("partial")["cd_l1"].to_numpy()
        np.testing.assert_allclose(b, a, rtol=1e-6)
    assert len(a) == 6 and (rows[rows.boxes == "moved"].cd_l1.mean() > rows[rows.boxes == "perfect"].cd_l1.mean())
    table = json.loads((tmp_path / "out/table.json").read_text())
    assert [r["estimate"] for r in table["ratios"]] == pytest.approx([1.0, 1.0], rel=1e-6)
    assert table["corrector"]["perfect"]["turn_deg"] == pytest.approx(0.0, abs=1e-6)
    assert table["corrector"]["perfect"]["flipped"] == 0.0
