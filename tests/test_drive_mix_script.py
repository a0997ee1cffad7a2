"""scripts/drive_mix.py: how weights files are named and paired with the shipped weights of their network."""
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from drive_mix import label_of, main  # noqa: E402

from vpcnet.weights import load_model, shipped_path  # noqa: E402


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
