"""scripts/drive_mix.py: how weights files are named and paired with the shipped weights of their network."""
import shutil

import pytest

from drive_mix import label_of, main
from vpcnet.weights import load_model, shipped_path


def test_a_copy_is_named_by_its_file_and_the_shipped_file_as_shipped(tmp_path):
    for model in ("stn_pfe", "3depn", "vpcnet"):
        src = shipped_path(model, "cpu")
        assert label_of(load_model(src)[1], src) == f"{model} (shipped)"
        dst = tmp_path / f"{model}_mine.pt"
        shutil.copy(src, dst)
        shutil.copy(src.with_suffix(".json"), dst.with_suffix(".json"))
        assert label_of(load_model(dst)[1], dst) == f"{model} ({model}_mine)"


def test_bad_options_are_one_line(capsys):
    assert main([str(shipped_path("pcn", "cpu")), "--splits", "val,nope"]) == 2
    assert main([str(shipped_path("pcn", "cpu")), "--per-track", "0"]) == 2
    assert main(["/no/such.pt", "--splits", "val"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(e.startswith("error:") for e in err)


def test_registration_report_pairs_each_drive_run_with_its_shipped_run(tmp_path):
    import json

    import numpy as np
    import pandas as pd

    rng = np.random.default_rng(0)
    n = 12
    base = pd.DataFrame({"track_id": np.repeat([1, 2, 3], 4), "frame_a": np.tile(np.arange(4), 3),
                         "frame_b": np.tile(np.arange(4), 3) + 1, "rot_err_still": rng.uniform(0, 1, n),
                         "rot_err_complete": rng.uniform(0, 2, n), "trans_err_complete": rng.uniform(0, 1, n)})
    new = base.assign(rot_err_complete=base["rot_err_complete"] - 0.25, trans_err_complete=base["trans_err_complete"])
    seed = base.assign(rot_err_complete=base["rot_err_complete"] + 0.5)
    for name, df in (("vpcnet-detected", base), ("vpcnet_drives_4k-detected", new), ("pcn-detected", base),
                     ("pcn_seed1_4k-detected", seed), ("stn-detected", base),
                     ("stn_pfe_drives_4k-detected", new),  # stn_pfe's, not stn's: no stn_pfe-detected, not compared
                     ("topnet_drives_4k-detected", new)):  # no topnet-detected: not compared
        (tmp_path / "reg" / name).mkdir(parents=True)
        df.to_csv(tmp_path / "reg" / name / "pairs.csv", index=False)
    assert main(["--registration", str(tmp_path / "reg"), "--out", str(tmp_path / "out")]) == 0
    got = json.loads((tmp_path / "out" / "registration.json").read_text())["comparisons"]
    assert list(got) == ["pcn_seed1_4k-detected", "vpcnet_drives_4k-detected"]
    assert got["pcn_seed1_4k-detected"]["rot_err"]["mean"]["estimate"] == pytest.approx(0.5)
    d = got["vpcnet_drives_4k-detected"]
    assert d["pairs"] == n and d["tracks"] == 3
    assert d["rot_err"]["mean"]["estimate"] == pytest.approx(-0.25)
    assert d["rot_err"]["mean"]["lo"] == pytest.approx(-0.25) and d["trans_err"]["mean"]["estimate"] == 0
    assert "| vpcnet_drives_4k-detected | vpcnet-detected |" in (tmp_path / "out" / "registration.md").read_text()


def test_a_run_belongs_to_the_longest_network_name_it_starts_with():
    from drive_mix import base_model

    assert base_model("pcn_seed1_4k") == "pcn"
    assert base_model("stn_pfe_drives_4k") == "stn_pfe" and base_model("stn_drives_4k") == "stn"
    assert base_model("3depn_x") == "3depn"
    assert base_model("pcn") is None and base_model("stn_pfe") is None and base_model("pcnet_x") is None
