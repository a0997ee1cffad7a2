"""scripts/canon_cd.py: a corrector that says every box is right leaves every completion as it was (ratio 1 in
perfect and moved boxes, no corrector error in perfect boxes), and the moved boxes cost the network CD."""
import json

import numpy as np
import pandas as pd
import pytest
import torch

import canon_cd
from vpcnet.box_net import BoxNet, BoxNetConfig
from vpcnet.data import DataConfig
from vpcnet.weights import shipped_path

TINY = DataConfig(n_train=4, n_val=2, n_test=2, gt_points=2048, depth_views=2, lidar_views=2)
SMALL = BoxNetConfig(mlp1=(8, 16), mlp2=(16, 32), fc=(16,))


@pytest.fixture(autouse=True)
def data_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("VPC_DATA_CACHE", str(tmp_path_factory.getbasetemp() / "data_cache"))
    real = canon_cd.val_partials
    monkeypatch.setattr(canon_cd, "val_partials", lambda n, split="val": real(n, split=split, data=TINY))


def test_an_identity_corrector_changes_nothing(tmp_path):
    net = BoxNet(SMALL)
    with torch.no_grad():
        net.out.bias[0] = -30.0  # surely not turned round; every other output 0: the box is right
    state = {"model": net.state_dict(), "model_config": json.dumps(SMALL.to_dict()), "name": "id"}
    torch.save(state, tmp_path / "id.pt")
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
