"""``harness tables``: every table regenerated from small fake result files with known numbers."""
import json

import numpy as np
import pandas as pd
import pytest

from harness.cli import main
from harness.protocols.registration import PAIR_COLUMNS
from harness.reports.tables import against_reference, make_tables, model_flags

NAN = float("nan")


def _eval_rows():
    # model, kind, cd_l1, cd_l2, emd, fidelity
    data = [("vpcnet_cpu", "lidar", 8.0, 1.0, 4.0, 2.0), ("vpcnet_cpu", "depth", 6.0, 0.5, 3.0, 1.0),
            ("vpcnet_cpu", "lidar", 10.0, 1.5, 5.0, 3.0), ("pcn_cpu", "lidar", 12.0, 2.0, 6.0, 4.0),
            ("pcn_cpu", "depth", 9.0, 1.2, 5.5, 2.5), ("pcn_cpu", "lidar", 15.0, 2.6, 7.0, 5.0),
            ("stn_pfe_cpu", "depth", 7.0, 0.9, 4.5, 1.5)]
    return pd.DataFrame([{"model": m, "partial": i, "seed": 20_000_000 + i // 2, "body_type": "sedan", "kind": k,
                          "n_points": 100, "range": 10.0, "cd_l1": a, "cd_l2": b, "emd": c, "fidelity": f}
                         for i, (m, k, a, b, c, f) in enumerate(data)])


def _robustness_rows():
    rows = []
    for m, base in (("pcn_cpu", 20.0), ("vpcnet_cpu", 10.0)):
        for s in range(3):
            for j, v in enumerate((0.25, 0.4, 0.6, 0.8)):
                rows.append({"model": m, "shape": s, "seed": 20_000_000 + s, "body_type": "", "visible_ratio": v,
                             "visible_points": round(v * 16384), "n_points": 1024, "dir_x": 1.0, "dir_y": 0.0,
                             "dir_z": 0.0, "cd_l1": base - 2 * j + s, "cd_l2": (base - 2 * j + s) / 10})
    return pd.DataFrame(rows)


# pairs: (track, frame_a, rot_p, trans_p, rot_c, trans_c); None = not registered
PAIRS_A = [(1, 0, 4.0, 1.0, 1.0, 0.5), (1, 1, 10.0, 2.0, 2.0, 0.2), (2, 0, 1.0, 0.4, 3.0, 1.2),
           (2, 1, 6.0, 3.0, 0.5, 0.3), (3, 0, 2.0, 0.6, 1.5, 0.8), (3, 1, None, None, None, None)]
PAIRS_B = [(5, 3, 8.0, 2.0, 4.0, 1.0), (5, 4, 2.0, 1.0, 1.0, 1.0)]
OVERLAP = [0.1, 0.3, 0.35, 0.6, 0.9, None, 0.2]


def _pairs(rows):
    out = []
    for tid, fa, rp, tp, rc, tc in rows:
        r = {c: NAN for c in PAIR_COLUMNS}
        r.update(track_id=tid, frame_a=fa, frame_b=fa + 1, n_points_a=50 + fa, n_points_b=60 + fa, note="")
        if rp is not None:
            r.update(rot_err_partial=rp, trans_err_partial=tp, rot_err_complete=rc, trans_err_complete=tc)
        else:
            r["note"] = "not registered: fewer than 3 points in a crop (frame 1 has 2)"
        out.append(r)
    return pd.DataFrame(out, columns=PAIR_COLUMNS)


def _summary(seq, cmd, n_examples, box="gt", model="vpcnet"):
    return {"seq": seq, "model": model, "box_source": {"name": box},
            "provenance": {"command": cmd, "config": {"n_examples": n_examples}}}


@pytest.fixture
def results(tmp_path):
    r = tmp_path / "results"
    (r / "vpcnet_eval").mkdir(parents=True)
    _eval_rows().to_csv(r / "vpcnet_eval" / "per_shape.csv", index=False)
    (r / "vpcnet_eval" / "provenance.json").write_text(json.dumps({"command": "vpcnet eval --shapes 4"}))
    (r / "robustness").mkdir()
    _robustness_rows().to_csv(r / "robustness" / "per_shape.csv", index=False)
    (r / "robustness" / "provenance.json").write_text(json.dumps({"command": "harness robustness --shapes 3",
                                                                  "config": {"n_points": 1024}}))
    reg = r / "seq_a" / "registration"
    reg.mkdir(parents=True)
    _pairs(PAIRS_A).to_csv(reg / "pairs.csv", index=False)
    (reg / "summary.json").write_text(json.dumps(_summary("sim_07", "harness registration --seq sim_07", 3)))
    cmp_ = r / "seq_b" / "registration" / "noisy"  # one variant of a --compare run
    cmp_.mkdir(parents=True)
    _pairs(PAIRS_B).to_csv(cmp_ / "pairs.csv", index=False)
    (cmp_ / "summary.json").write_text(json.dumps(_summary("seq_b", "harness registration --seq seq_b --compare",
                                                           10, box="noisy")))
    comp = r / "seq_a" / "completeness"
    comp.mkdir(parents=True)
    pd.DataFrame({"frame": range(len(OVERLAP)), "track_id": 1, "num_points": 10, "range": 5.0,
                  "overlap_ratio": [NAN if v is None else v for v in OVERLAP], "coverage_radius": 0.1,
                  "note": ""}).to_csv(comp / "completeness.csv", index=False)
    (comp / "completeness.json").write_text(json.dumps({"seq": "sim_07", "provenance": {
        "command": "harness completeness --seq sim_07"}}))
    return r


def _csv(results, name):
    return pd.read_csv(results / "tables" / f"{name}.csv", keep_default_na=False, na_values=[""])


def test_every_table_holds_the_numbers_of_its_runs(results):
    res = make_tables(results, log=None)
    assert set(res.tables) == {"table1", "table2", "table3", "table4", "table5", "against_template", "completeness"}
    # No shape, follow or pose run in this fixture and a single registered model: those tables are skipped here
    # (tested in test_harness_shape.py, test_follow.py, test_pose.py and test_agreement.py).
    assert set(res.skipped) == {"shape", "follow", "pose", "agreement"} and not res.errors
    rows = _eval_rows().to_dict(orient="records")

    t1 = _csv(results, "table1_completion")
    assert list(t1["kind"]) == ["all"] * 3 + ["lidar"] * 2 + ["depth"] * 3
    assert list(t1["model"][:3]) == ["vpcnet_cpu", "pcn_cpu", "stn_pfe_cpu"]
    for _, r in t1.iterrows():
        sel = [x for x in rows if x["model"] == r["model"] and r["kind"] in ("all", x["kind"])]
        assert r["partials"] == len(sel)
        for col, key in (("CD-L1 x10^3", "cd_l1"), ("CD-L2 x10^3", "cd_l2"), ("EMD x10^2", "emd"),
                         ("Fidelity x10^3", "fidelity")):
            assert r[col] == pytest.approx(sum(x[key] for x in sel) / len(sel))
    assert t1.loc[0, "CD-L1 x10^3"] == pytest.approx(8.0)  # (8 + 6 + 10) / 3

    t2 = _csv(results, "table2_ablation")
    assert list(t2["model"]) == ["pcn_cpu", "stn_pfe_cpu", "vpcnet_cpu"]  # fewest modules first
    assert ([list(t2[c].fillna("")) for c in ("STN", "PFE", "Refiner")]
            == [["", "x", "x"], ["", "x", "x"], ["", "", "x"]])
    assert t2.loc[0, "CD-L1 x10^3"] == pytest.approx(12.0) and t2.loc[1, "EMD x10^2"] == pytest.approx(4.5)

    t3 = _csv(results, "table3_robustness")
    assert t3.shape == (4, 7)
    r = t3[(t3["metric"] == "cd_l1") & (t3["model"] == "vpcnet_cpu")].iloc[0]
    # vpcnet at v = 0.40: 10 - 2 + s over s = 0, 1, 2
    assert r["0.40"] == pytest.approx(9.0) and r["0.80"] == pytest.approx(5.0) and r["shapes"] == 3
    r = t3[(t3["metric"] == "cd_l2") & (t3["model"] == "pcn_cpu")].iloc[0]
    assert r["0.25"] == pytest.approx(2.1)

    t4 = _csv(results, "table4_registration")
    assert list(t4["run"]) == ["seq_a", "seq_b/noisy"]
    assert list(t4["seq"]) == ["sim_07", "seq_b"] and list(t4["box source"]) == ["gt", "noisy"]
    reg = [p for p in PAIRS_A if p[2] is not None]
    a = t4.iloc[0]
    assert a["pairs"] == 6 and a["registered"] == 5
    assert a["partial mean rot (deg)"] == pytest.approx(np.mean([p[2] for p in reg]))   # 4.6
    assert a["complete median rot (deg)"] == pytest.approx(np.median([p[4] for p in reg]))  # 1.5
    assert a["partial mean trans (m)"] == pytest.approx(np.mean([p[3] for p in reg]))
    assert a["complete mean trans (m)"] == pytest.approx(np.mean([p[5] for p in reg]))
    pm, cm = np.mean([p[2] for p in reg]), np.mean([p[4] for p in reg])
    assert a["rot improvement (%)"] == pytest.approx(100 * (pm - cm) / pm)
    assert t4.iloc[1]["partial mean rot (deg)"] == pytest.approx(5.0)

    t5 = _csv(results, "table5_registration_examples")
    # seq_a asked for 3 examples: the pairs at ranks 0, 2, 4 of the partial rotation error 1, 2, 4, 6, 10
    ex = t5[t5["run"] == "seq_a"]
    assert list(ex["Example"]) == [1, 2, 3]
    assert list(ex["rot_err_partial"]) == [1.0, 4.0, 10.0]
    assert list(zip(ex["track_id"], ex["frame_a"])) == [(2, 0), (1, 0), (1, 1)]
    assert list(ex["trans_err_complete"]) == [1.2, 0.5, 0.2]
    assert list(t5[t5["run"] == "seq_b/noisy"]["rot_err_partial"]) == [2.0, 8.0]  # both, fewer than 10

    tc = _csv(results, "completeness")
    vals = np.array([v for v in OVERLAP if v is not None])
    c = tc.iloc[0]
    assert c["run"] == "seq_a" and c["seq"] == "sim_07"
    assert c["crops"] == 7 and c["empty"] == 1 and c["crops measured"] == 6
    assert c["median"] == pytest.approx(np.median(vals)) and c["q10"] == pytest.approx(np.quantile(vals, 0.1))
    assert c["mean"] == pytest.approx(vals.mean()) and c["max"] == pytest.approx(0.9)
    assert c["share < 0.5"] == pytest.approx(4 / 6)

    for stem in ("table1_completion", "table2_ablation", "table3_robustness", "table4_registration",
                 "table5_registration_examples", "completeness"):
        assert (results / "tables" / f"{stem}.md").read_text().startswith("# ")
    assert "| 3 | 1 | 1 | 2 |" in (results / "tables" / "table5_registration_examples.md").read_text()

    readme = (results / "tables" / "README.md").read_text()
    for text in ("vpcnet_eval/per_shape.csv", "`vpcnet eval --shapes 4`", "robustness/per_shape.csv",
                 "`harness robustness --shapes 3`", "seq_a/registration/pairs.csv",
                 "`harness registration --seq sim_07`", "seq_b/registration/noisy/pairs.csv",
                 "`harness registration --seq seq_b --compare`", "seq_a/completeness/completeness.csv",
                 "`harness completeness --seq sim_07`", "table4_registration.md", "## Provenance"):
        assert text in readme, text


def test_missing_inputs_skip_their_tables_with_a_note(results, capsys):
    import shutil

    for d in ("vpcnet_eval", "seq_a", "seq_b"):
        shutil.rmtree(results / d)
    assert main(["tables", "--results", str(results), "--out", str(results / "tables")]) == 0
    out = capsys.readouterr().out
    assert "skip Tables 1 and 2" in out and "vpcnet_eval/per_shape.csv" in out and "vpcnet eval" in out
    assert "skip Tables 4 and 5" in out and "skip Completeness" in out
    made = sorted(p.name for p in (results / "tables").iterdir())
    assert made == ["README.md", "table3_robustness.csv", "table3_robustness.md"]
    readme = (results / "tables" / "README.md").read_text()
    assert "table1: skipped" in readme and "table4: skipped" in readme and "Table 3" in readme


def test_an_unreadable_input_is_reported_and_the_others_still_made(results, capsys):
    (results / "seq_a" / "registration" / "pairs.csv").write_text("track_id,frame_a\n1,0\n")
    assert main(["tables", "--results", str(results), "--out", str(results / "t2")]) == 2
    err = capsys.readouterr().err
    assert "error:" in err and "seq_a/registration/pairs.csv" in err and "lacks the column" in err
    assert (results / "t2" / "table3_robustness.csv").is_file() and (results / "t2" / "completeness.csv").is_file()
    assert not (results / "t2" / "table4_registration.csv").exists()
    assert "unreadable input" in (results / "t2" / "README.md").read_text()
    assert main(["tables", "--results", str(results / "nowhere"), "--out", str(results / "t3")]) == 2


def test_model_flags_from_weight_names():
    assert model_flags("vpcnet_cpu") == {"stn": True, "pfe": True, "refiner": True}
    assert model_flags("stn_pfe_paper") == {"stn": True, "pfe": True, "refiner": False}
    assert model_flags("stn_cpu") == {"stn": True, "pfe": False, "refiner": False}
    assert model_flags("pcn") == {"stn": False, "pfe": False, "refiner": False}
    assert model_flags("topnet_cpu") is None


def test_table2_holds_only_the_vpcnet_family():
    from harness.reports.tables import completion_tables

    rows = pd.concat([_eval_rows(), _eval_rows().assign(model="topnet_cpu"), _eval_rows().assign(model="3depn_cpu")])
    t1, t2 = completion_tables(rows.reset_index(drop=True))
    assert {"topnet_cpu", "3depn_cpu"} <= set(t1["model"])
    assert list(t2["model"]) == ["pcn_cpu", "stn_pfe_cpu", "vpcnet_cpu"]


def test_ratios_to_pcn_pair_the_same_partials_and_resample_shapes(tmp_path):
    """Table 1's ratio lines: mean CD over the partials both models have, hand-computed, with an interval
    that holds it; the model's budget column comes from the evaluation's provenance."""
    rows = []
    for shape in range(4):
        for partial in range(2):
            i = 2 * shape + partial
            rows.append({"model": "pcn_cpu", "partial": i, "seed": 20_000_000 + shape, "kind": "lidar",
                         "cd_l1": 10.0 + shape, "cd_l2": 1.0, "emd": 4.0, "fidelity": 2.0})
            rows.append({"model": "vpcnet_cpu", "partial": i, "seed": 20_000_000 + shape, "kind": "lidar",
                         "cd_l1": 7.0 + shape + partial, "cd_l2": 0.5, "emd": 5.0, "fidelity": 1.0})
    per = pd.DataFrame(rows)
    lines = against_reference(per, n_boot=200)
    row = next(line for line in lines if line.startswith("| vpcnet_cpu"))
    cells = [c.strip() for c in row.strip("|").split("|")][1:]
    want = np.mean([7.0 + s + p for s in range(4) for p in range(2)]) / np.mean([10.0 + s for s in range(4)])
    est, lo, hi = (float(x) for x in cells[0].replace("[", "").replace("]", "").replace(",", "").split())
    assert est == pytest.approx(want, abs=5e-4) and lo <= est <= hi
    assert cells[1].startswith("0.500 [0.500, 0.500]") and cells[2].startswith("1.250")
    assert against_reference(per[per["model"] != "pcn_cpu"]) == []  # no reference, no lines

    r = tmp_path / "results"
    (r / "vpcnet_eval").mkdir(parents=True)
    per.assign(body_type="sedan", n_points=100, range=10.0).to_csv(r / "vpcnet_eval" / "per_shape.csv", index=False)
    budget = {"steps": 4000, "batch": 8, "recipe": "budget", "seconds": 1277.4}
    (r / "vpcnet_eval" / "provenance.json").write_text(json.dumps(
        {"command": "vpcnet eval", "config": {"training": {"pcn_cpu": budget, "vpcnet_cpu": None}}}))
    make_tables(r)
    t1 = pd.read_csv(r / "tables" / "table1_completion.csv")
    got = dict(zip(t1["model"], t1["training"]))
    assert got == {"pcn_cpu": "4,000 steps x batch 8, recipe budget, 1,277 s", "vpcnet_cpu": "unknown"}
    t2 = pd.read_csv(r / "tables" / "table2_ablation.csv")
    assert dict(zip(t2["model"], t2["training"])) == got
    assert "divided by pcn_cpu's" in (r / "tables" / "table1_completion.md").read_text()


def test_each_completion_against_the_template_of_the_same_boxes():
    from harness.reports.tables_registration import against_template_table

    def pairs(rot, trans):
        return pd.DataFrame({"track_id": [1, 1, 2, 2], "frame_a": [0, 1, 0, 1], "frame_b": [1, 2, 1, 2],
                             "rot_err_complete": rot, "trans_err_complete": trans})

    def cfg(model, box):
        return {"model": model, "seq": "s", "box_source": {"name": box}, "protocol": "completed", "icp": "open3d",
                "pairs": "adjacent"}

    template = pairs([2.0, 3.0, 1.0, 4.0], [0.5, 0.5, 0.5, 0.5])
    net = pairs([1.5, 2.5, 0.5, 3.5], [0.4, 0.4, 0.4, 0.4])  # 0.5 deg and 0.1 m better on every pair
    t = against_template_table([("s/template-detected", template, cfg("template", "detected")),
                                ("s/pcn-detected", net, cfg("pcn", "detected")),
                                ("s/pcn-noisy", net, cfg("pcn", "noisy")),  # no template run in noisy boxes
                                ("s/old", net, None)])
    assert t["run"].tolist() == ["s/pcn-detected"]
    row = t.iloc[0]
    assert (row["template run"], row["box source"], row["pairs mode"], row["pairs"], row["tracks"]) == \
        ("s/template-detected", "detected", "adjacent", 4, 2)
    # 2 tracks, below harness.metrics.verdict.MIN_TRACKS: the exact difference, and no interval
    assert row["E_R mean difference (deg) [95% CI]"] == "-0.500 (too few tracks for an interval (2 < 8))"
    assert row["E_T mean difference (m) [95% CI]"] == "-0.100 (too few tracks for an interval (2 < 8))"
