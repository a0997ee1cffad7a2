"""``--still-below N``: a pair whose sparser crop has fewer than N points takes the still estimate (identity
rotation, the partial crops' centroid shift) on every input, no ICP. Checked against errors worked by hand, the
ungated registration of the same pair, the still baseline computed from the crops, and rule (7)'s reading of an
ungated run (scripts/choose_still_below.py)."""
from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from harness.metrics.registration_stats import gate_to_still, still_note
from harness.protocols.pair_task import register_pair
from harness.protocols.registration import RegistrationConfig
from kitti_io.errors import SettingError

YAW_DEG = 3.0


def _pair(n_a: int, n_b: int, seed: int = 0):
    """Two crops (a car-sized blob and the same blob turned by YAW_DEG and moved), their completions, the motion."""
    rng = np.random.default_rng(seed)
    body = rng.uniform([-2.0, -0.9, -0.7], [2.0, 0.9, 0.7], size=(400, 3)) + [10.0, 4.0, 0.0]
    c, s = math.cos(math.radians(YAW_DEG)), math.sin(math.radians(YAW_DEG))
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    t = np.array([1.5, 0.2, 0.0])
    moved = body @ R.T + t
    return body[:n_a], moved[-n_b:], body, moved, R, t


@pytest.mark.parametrize("protocol", ["completed", "two-stage", "scan-to-model"])
def test_a_gated_pair_takes_the_still_estimate_on_every_input(protocol):
    pa, pb, ca, cb, R, t = _pair(5, 8)
    row = register_pair(pa, pb, ca, cb, R, t, protocol=protocol, icp="global" if protocol == "two-stage" else "open3d",
                        still_below=9)
    shift = pb.mean(axis=0) - pa.mean(axis=0)
    trans = float(np.linalg.norm(shift - t))  # by hand: the centroid shift against the true translation
    names = ["partial", "complete"] + {"two-stage": ["coarse"],
                                       "scan-to-model": ["partial_4dof", "s2m_ab", "s2m_ba"]}.get(protocol, [])
    for name in names:
        assert row[f"rot_err_{name}"] == pytest.approx(YAW_DEG, abs=1e-9)  # identity against a 3-deg yaw
        assert row[f"trans_err_{name}"] == pytest.approx(trans, abs=1e-12)
        if f"est_{name}" in row:
            est = np.asarray(row[f"est_{name}"])
            np.testing.assert_allclose(est[:9], np.eye(3).ravel())
            np.testing.assert_allclose(est[9:], shift, atol=1e-12)
    assert math.isnan(row["fitness_partial"]) and math.isnan(row["fitness_complete"])
    assert row["note"] == still_note(9)
    assert row["rot_err_partial_perturbed"] == row["rot_err_partial"] and row["unstable_complete"] == 0
    if protocol == "scan-to-model":
        assert row["direction_s2m_best"] == "still"


def test_a_pair_at_the_gate_is_registered_as_without_it():
    pa, pb, ca, cb, R, t = _pair(9, 40)
    gated = register_pair(pa, pb, ca, cb, R, t, icp="global", protocol="two-stage", still_below=9)
    plain = register_pair(pa, pb, ca, cb, R, t, icp="global", protocol="two-stage")
    assert gated.keys() == plain.keys()
    for k, v in plain.items():
        assert gated[k] == v or (isinstance(v, float) and math.isnan(v) and math.isnan(gated[k])), k
    assert "still estimate" not in plain["note"]


def test_the_setting_is_checked_and_left_out_of_an_ungated_runs_settings():
    with pytest.raises(SettingError, match="still"):
        RegistrationConfig(still_below=-1)
    assert RegistrationConfig(still_below=12).to_dict()["still_below"] == 12


def test_a_gated_run_is_the_ungated_run_with_the_sparse_pairs_at_the_still_baseline(sim00_4_frames, tmp_path, capsys):
    """End to end: the gated pairs hold the still baseline's errors (computed by the run from the crops, not by
    the gate), the others the ungated run's; rule (7)'s script reads the same means from the ungated run."""
    from harness.cli import main

    common = ["registration", "--seq", "sim_00", "--kitti-root", str(sim00_4_frames), "--model", "template", "--frames",
              "0-3", "--protocol", "two-stage", "--icp", "global", "--no-figures", "--quiet"]
    assert main([*common, "--out", str(tmp_path / "plain")]) == 0
    plain = pd.read_csv(tmp_path / "plain" / "pairs.csv")
    reg = plain[plain["rot_err_partial"].notna()]
    sparse = np.minimum(reg["n_points_a"], reg["n_points_b"])
    cut = int(np.median(sparse)) + 1  # catches about half of the registered pairs
    assert 0 < (sparse < cut).sum() < len(reg)
    assert main([*common, "--still-below", str(cut), "--out", str(tmp_path / "gated")]) == 0
    gated = pd.read_csv(tmp_path / "gated" / "pairs.csv")
    assert "still_below" not in json.loads((tmp_path / "plain" / "registration.json").read_text())
    caught = np.minimum(gated["n_points_a"], gated["n_points_b"]) < cut
    caught &= gated["rot_err_partial"].notna()
    for inp in ("partial", "complete", "coarse"):
        np.testing.assert_array_equal(gated.loc[caught, f"rot_err_{inp}"], gated.loc[caught, "rot_err_still"])
        np.testing.assert_allclose(gated.loc[caught, f"trans_err_{inp}"], gated.loc[caught, "trans_err_still"],
                                   atol=1e-12)
    kept = gated["rot_err_partial"].notna() & ~caught
    for col in ("rot_err_partial", "rot_err_complete", "trans_err_complete", "rot_err_coarse", "fitness_complete"):
        np.testing.assert_array_equal(gated.loc[kept, col], plain.loc[kept, col])
    assert (gated.loc[caught, "note"] == still_note(cut)).all()
    summary = json.loads((tmp_path / "gated" / "summary.json").read_text())
    assert summary["still_below"]["pairs"] == int(caught.sum())
    assert f"fewer than {cut} points took the still estimate" in (tmp_path / "gated" / "summary.md").read_text()
    read = gate_to_still(plain, cut)
    for col in ("rot_err_partial", "rot_err_complete", "trans_err_partial", "trans_err_complete"):
        np.testing.assert_allclose(read[col], gated[col], atol=1e-12)

    from choose_still_below import main as choose_main

    assert choose_main(["--run", str(tmp_path / "plain"), "--candidates", f"0,{cut}", "--out",
                        str(tmp_path / "choice")]) == 0
    choice = json.loads((tmp_path / "choice" / "choice.json").read_text())
    means = {r["still_below"]: r["mean"]["estimate"] for r in choice["candidates"]}
    assert means[0] == pytest.approx(reg["rot_err_partial"].mean())
    assert means[cut] == pytest.approx(gated.loc[gated["rot_err_partial"].notna(), "rot_err_partial"].mean())
    assert choice["chosen"] == min(means, key=lambda c: (means[c], c))
    capsys.readouterr()
    assert choose_main(["--run", str(tmp_path / "gated"), "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "gated run" in err[0]
    assert main([*common, "--still-below", "-2", "--out", str(tmp_path / "neg")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--still-below" in err[0]


def test_rule_7_picks_the_lowest_mean_and_the_smaller_gate_on_a_tie():
    """A hand-made table: two tracks; pairs of 4, 12 and 200 points in the sparser crop."""
    from choose_still_below import choose

    rows = [  # track, n_a, n_b, partial, still
        (1, 4, 50, 10.0, 2.0), (1, 12, 12, 6.0, 1.0), (2, 200, 300, 1.0, 5.0), (2, 4, 4, 8.0, 8.0)]
    pairs = pd.DataFrame([{"track_id": t, "frame_a": i, "frame_b": i + 1, "n_points_a": a, "n_points_b": b,
                           "rot_err_partial": p, "trans_err_partial": 0.0, "rot_err_complete": p,
                           "trans_err_complete": 0.0, "rot_err_still": s, "trans_err_still": 0.0, "note": ""}
                          for i, (t, a, b, p, s) in enumerate(rows)])
    out = choose(pairs, (0, 5, 10, 20, 300))
    means = {r["still_below"]: r["mean"]["estimate"] for r in out["candidates"]}
    # by hand: N=0 (10+6+1+8)/4; N=5 and N=10 gate the 4-point pairs: (2+6+1+8)/4; N=20 also the 12: (2+1+1+8)/4;
    # N=300 every pair: (2+1+5+8)/4
    assert means == pytest.approx({0: 6.25, 5: 4.25, 10: 4.25, 20: 3.0, 300: 4.0})
    assert out["chosen"] == 20
    assert [r["gated_pairs"] for r in out["candidates"]] == [0, 2, 2, 3, 4]
    tie = choose(pairs, (5, 10))
    assert tie["chosen"] == 5
