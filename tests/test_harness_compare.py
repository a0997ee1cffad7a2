"""``--compare`` on the tiny synthetic sequence of test_harness_registration: six variants side by side."""
import json

import pytest

from harness.cli import main
from harness.protocols.compare import compare_variants, run_compare
from harness.protocols.registration import RegistrationConfig
from harness.runs.run_context import RunContext

from .test_harness_registration import SEQ, drive, drive_root, model  # noqa: F401 (fixtures)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_compare_variants():
    labels = [l for l, _ in compare_variants(RegistrationConfig())]
    assert labels == ["gt", "noisy", "estimated", "detected",
                      "template-gt", "template-noisy", "template-estimated", "template-detected"]
    assert [l for l, _ in compare_variants(RegistrationConfig(model="template"))] == labels[4:]


def test_compare_runs_every_variant_side_by_side(drive, model, tmp_path):
    res = run_compare(drive, RunContext(tmp_path / "cmp", progress=False, figures=False), RegistrationConfig(),
                      model=model)
    assert list(res) == ["gt", "noisy", "estimated", "detected",
                         "template-gt", "template-noisy", "template-estimated", "template-detected"]
    partial = {k: r.pairs["rot_err_partial"].fillna(-1.0).tolist() for k, r in res.items()}
    labelled = [p for k, p in partial.items() if not k.endswith("detected")]
    assert all(p == labelled[0] for p in labelled[1:])  # the same partial ICP in every labelled-crop row
    assert partial["detected"] == partial["template-detected"]  # and in both rows of the detected crops
    # the template in the labelled boxes recovers the ground truth: what the box alone gives
    assert res["template-gt"].summary["errors"]["complete"]["rot_err"]["mean"] < 0.01
    md = (tmp_path / "cmp" / "summary.md").read_text()
    for label in res:
        assert f"| {label} |" in md and (tmp_path / "cmp" / label / "pairs.csv").is_file()
    s = json.loads((tmp_path / "cmp" / "summary.json").read_text())
    assert [r["variant"] for r in s["table"]] == list(res)
    # one shared completion cache: the network's completions for 3 crops x 4 box sources, the template's too
    assert len(list((tmp_path / "cmp" / "completions").glob("*.npy"))) == 3 * 4 * 2 + 1  # + the template itself


def test_compare_cli_refuses_a_foreign_folder(drive_root, tmp_path, capsys):
    out = tmp_path / "busy"
    out.mkdir()
    (out / "something.txt").write_text("x")
    assert main(["registration", "--seq", SEQ, "--kitti-root", str(drive_root), "--model", "template", "--compare",
                 "--out", str(out), "--quiet"]) == 2
    assert "holds no earlier harness registration --compare run" in capsys.readouterr().err
