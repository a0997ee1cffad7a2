"""Protocol agreement with shape quality (harness.reports.agreement): rank correlations and their intervals."""
import json

import numpy as np
import pandas as pd
import pytest

from harness.reports.agreement import agreement_table, downstream_runs, shape_scores, spearman_with_interval


def _run(model, base, tracks=6, per=4, larger=False, metric="rotation error mean (deg)"):
    g = np.repeat(np.arange(tracks), per)
    # A track effect shared by every model: resampling tracks moves all means together, never their order.
    v = base + 0.5 * g.astype(float)
    return {"protocol": "p", "model": model, "metric": metric, "larger_is_better": larger, "values": v, "groups": g}


def test_same_order_gives_rho_one_and_reverse_minus_one():
    quality = {"a": 1.0, "b": 2.0, "c": 3.0, "d": 4.0}  # larger is better
    same = [_run("a", 4.0), _run("b", 3.0), _run("c", 2.0), _run("d", 1.0)]  # errors: best quality, lowest error
    r = spearman_with_interval(quality, same, n_boot=200)
    assert r["rho"] == pytest.approx(1.0) and r["lo"] == pytest.approx(1.0) and r["hi"] == pytest.approx(1.0)
    assert r["models"] == 4
    rev = [_run("a", 1.0), _run("b", 2.0), _run("c", 3.0), _run("d", 4.0)]
    assert spearman_with_interval(quality, rev, n_boot=200)["rho"] == pytest.approx(-1.0)
    iou = [_run("a", 0.1, larger=True), _run("b", 0.2, larger=True), _run("c", 0.3, larger=True)]
    assert spearman_with_interval(quality, iou, n_boot=200)["rho"] == pytest.approx(1.0)
    assert spearman_with_interval(quality, same[:2], n_boot=200)["rho"] is None  # fewer than 3 models


def test_interval_widens_when_tracks_disagree():
    from scipy.stats import spearmanr

    quality = {"a": 1.0, "b": 2.0, "c": 3.0}
    g = np.repeat(np.arange(4), 3)
    # On tracks 0-1 the order is a > b > c in error, on tracks 2-3 reversed: resampling tracks flips it.
    va = np.where(g < 2, 3.0, 1.0)
    vb = np.full(len(g), 2.0)
    vc = np.where(g < 2, 1.0, 3.0) + 0.01
    runs = [{"model": m, "values": v, "groups": g, "larger_is_better": False}
            for m, v in (("a", va), ("b", vb), ("c", vc))]
    r = spearman_with_interval(quality, runs, n_boot=500)
    want = spearmanr([1, 2, 3], -np.array([va.mean(), vb.mean(), vc.mean()])).statistic
    assert r["rho"] == pytest.approx(want)
    assert r["lo"] <= -0.5 and r["hi"] >= 0.5


def test_scores_and_runs_read_from_a_results_folder(tmp_path):
    res = tmp_path / "results"
    (res / "vpcnet_eval").mkdir(parents=True)
    pd.DataFrame({"model": ["vpcnet_cpu", "vpcnet_cpu", "pcn_cpu"], "cd_l1": [10.0, 12.0, 15.0]}).to_csv(
        res / "vpcnet_eval" / "per_shape.csv", index=False)
    (res / "s" / "shape").mkdir(parents=True)
    est = lambda v: {"mean": {"estimate": v}}
    (res / "s" / "shape" / "summary.json").write_text(json.dumps({"models": {
        "vpcnet": {"hidden_recall_0.02": est(0.3)}, "pcn": {"hidden_recall_0.02": est(0.2)},
        "template": {"hidden_recall_0.02": est(0.1)}}}))
    sc = shape_scores(res, "s")
    assert sc["vpcnet"] == {"cd_l1_test": 11.0, "hidden_recall_0.02": 0.3}
    assert sc["template"] == {"hidden_recall_0.02": 0.1}
    for model, err in (("vpcnet", 1.0), ("pcn", 2.0), ("template", 3.0)):
        d = res / "s" / "registration" / model
        d.mkdir(parents=True)
        pd.DataFrame({"track_id": [1, 1, 2], "rot_err_partial": [5.0, 5.0, np.nan],
                      "rot_err_complete": [err, err + 1, 9.0]}).to_csv(d / "pairs.csv", index=False)
        (d / "summary.json").write_text(json.dumps({"model": model, "box_source": {"name": "detected"}}))
    runs = downstream_runs(res, "s")
    assert {r["model"] for r in runs} == {"vpcnet", "pcn", "template", "partial"}
    v = next(r for r in runs if r["model"] == "pcn")
    np.testing.assert_allclose(v["values"], [2.0, 3.0])  # the unregistered pair is left out
    t = agreement_table(res)
    assert len(t) == 1 and list(t.columns[:7]) == ["seq", "protocol", "metric", "partial", "template", "vpcnet", "pcn"]
    row = t.iloc[0]
    assert row["template"] == pytest.approx(3.5) and row["partial"] == pytest.approx(5.0)
    assert row["rho hidden_recall_0.02"] == pytest.approx(1.0)  # recall order = error order
    assert row["models cd_l1_test"] == 2 and row["rho cd_l1_test"] is None
