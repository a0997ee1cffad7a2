"""The verdict that opens the summaries of harness shape, pose, completeness and follow
(harness.reports.summary_verdicts):
on the smallest inputs those commands' own tests use (too few tracks: the estimates, no interval, no verdict) and
on synthetic tables over enough tracks whose outcome is known by hand."""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from harness.cli import main
from harness.metrics.verdict import MIN_TRACKS
from harness.reports.summary_verdicts import (
    FOLLOW_TARGET,
    NO_BASELINE,
    completeness_verdict,
    follow_verdicts,
    pose_verdicts,
    shape_verdicts,
)

from .test_harness_multi import two_seq_root  # noqa: F401  (two sequences of the KITTI sample, 3 frames each)
from .test_harness_shape import SEQ as SHAPE_SEQ
from .test_harness_shape import world  # noqa: F401  (the shape tests' module fixture: one track, three frames)
from .test_pose import sim_root  # noqa: F401  (the pose tests' module fixture: sim_00, frames 0-1)


def first_paragraph(md: str) -> str:
    """The block after the title (line 1) and its blank line, up to the next blank line."""
    lines = md.splitlines()
    assert lines[0].startswith("# ") and lines[1] == ""
    block = []
    for ln in lines[2:]:
        if not ln.strip():
            break
        block.append(ln)
    return "\n".join(block)


def assert_too_few(par: str) -> None:
    assert par.startswith("**Verdict")
    assert "too few tracks" in par and "[" not in par, par


def iv(est, lo, hi, groups):
    return {"estimate": est, "lo": lo, "hi": hi, "n": 3 * groups, "groups": groups, "level": 0.95}


# ------------------------------------------------------------------------------------------ shape


def _shape_rows(shifts: dict[str, float], tracks: int = 10) -> pd.DataFrame:
    from harness.protocols.shape import ShapeConfig, shape_columns

    cols = shape_columns(ShapeConfig().taus)
    rng = np.random.default_rng(0)
    rows = []
    for track in range(tracks):
        for frame in range(3):
            base = 0.3 + 0.01 * track + rng.normal(0, 0.01)
            for model, shift in shifts.items():
                r = {c: np.nan for c in cols}
                r.update(seq="s", frame=frame, track_id=track, model=model, num_points=100, range=10.0, n_hidden=50,
                         note="")
                for c in [c for c in cols if c.startswith("hidden_")]:
                    r[c] = base + shift
                rows.append(r)
    return pd.DataFrame(rows, columns=cols)


def test_shape_verdicts_hand_checked_and_written_first(tmp_path):
    """Every crop of `good` is the template + 0.05 and `bad` the template - 0.02, so the paired differences are
    exactly those; the fitted template (a row here) is computed from the rows."""
    from harness.protocols.shape import ShapeConfig
    from harness.reports.shape_report import summarize_shape, write_shape_report
    from kitti_io.provenance import provenance

    cfg = ShapeConfig()
    order = ["input", "good", "bad", "template", "template_fit"]
    rows = _shape_rows({"input": -0.3, "good": 0.05, "bad": -0.02, "template": 0.0, "template_fit": 0.01})
    summary = summarize_shape(rows, cfg, order)
    summary.update({"seq": "s", "crops": 30, "scored_crops": 30, "skipped_small": 0, "box_source": {"name": "gt"},
                    "box_source_description": "the labelled (ground-truth) boxes", "mmd_references": None,
                    "has_truth": False, "provenance": provenance({})})
    v = shape_verdicts(summary, rows)
    assert set(v) == {"good", "bad"}
    assert v["good"]["outcome"] == "helped" and v["good"]["tracks"] == 10
    assert v["good"]["against"] == {"the input crop": "beaten", "the template": "beaten",
                                    "the fitted template": "beaten"}
    assert "difference +0.050 [+0.050, +0.050]" in v["good"]["sentence"]  # against the template, exactly
    assert "difference +0.040 [+0.040, +0.040]" in v["good"]["sentence"]  # against template_fit, from the rows
    assert v["bad"]["outcome"] == "did not help"
    assert v["bad"]["sentence"].startswith("**Verdict, in labelled boxes: worse than the template and the fitted")
    write_shape_report(tmp_path, rows, summary, cfg, figures=False)
    par = first_paragraph((tmp_path / "summary.md").read_text())
    assert par.startswith("**Verdicts on the mean hidden recall @0.02")
    assert "1 better than every baseline, 1 worse than a baseline" in par and "labelled box" in par
    assert par.count("\n- **Verdict, in labelled boxes") == 2
    assert json.loads((tmp_path / "summary.json").read_text())["verdicts"]["good"]["outcome"] == "helped"


def test_shape_summary_of_one_track_makes_no_verdict(world, tmp_path, one_torch_thread):  # noqa: F811
    out = tmp_path / "shape"
    assert main(["shape", "--seq", SHAPE_SEQ, "--kitti-root", str(world["root"]), "--model", "pcn,template",
                 "--no-mmd", "--no-figures", "--quiet", "--out", str(out)]) == 0
    par = first_paragraph((out / "summary.md").read_text())
    assert_too_few(par)
    assert "\n- **Verdict, in labelled boxes: none (too few tracks).** The pcn completions" in par
    assert f"too few tracks for an interval (1 < {MIN_TRACKS})" in par
    v = json.loads((out / "summary.json").read_text())["verdicts"]
    assert set(v) == {"pcn"} and v["pcn"]["outcome"] == "too few tracks" and v["pcn"]["tracks"] == 1


# ------------------------------------------------------------------------------------------- pose


def _pose_rows(shifts: dict[str, float], tracks: int, flipped: dict[str, int] | None = None) -> pd.DataFrame:
    from harness.protocols.pose import pose_columns

    rng = np.random.default_rng(1)
    rows = []
    for track in range(tracks):
        for frame in range(3):
            base = 0.6 + 0.01 * track + rng.normal(0, 0.01)
            for model, shift in shifts.items():
                r = {c: np.nan for c in pose_columns()}
                r.update(seq="s", frame=frame, track_id=track, model=model, num_points=100, range=10.0,
                         iterations=2, note="", bev_iou=base + shift, iou_3d=base + shift - 0.1,
                         heading_err_180=2.0 - shift, centre_err_xy=0.2 - shift, centre_err_3d=0.25 - shift,
                         heading_err_360=(170.0 if frame < (flipped or {}).get(model, 0) else 2.0 - shift))
                rows.append(r)
    return pd.DataFrame(rows, columns=pose_columns())


def test_pose_verdicts_hand_checked():
    """`good` boxes have a BEV IoU 0.03 above the start box and 0.01 above the template on every crop."""
    from harness.reports.pose_report import summarize_pose

    order = ["partial", "template", "good", "template_fit"]
    rows = _pose_rows({"partial": 0.0, "template": 0.02, "good": 0.03, "template_fit": 0.05}, 10,
                      flipped={"partial": 1})
    summary = summarize_pose(rows, order)
    summary["box_source"] = {"name": "detected"}
    v = pose_verdicts(summary, rows)
    assert set(v) == {"good"}
    assert v["good"]["outcome"] == "did not help"  # beats partial and template, loses to template_fit
    assert v["good"]["against"] == {"the unrefined start box `partial`": "beaten", "the template": "beaten",
                                    "the fitted template": "not beaten"}
    assert "difference +0.010 [+0.010, +0.010]" in v["good"]["sentence"]
    assert "0% of crops (partial 33%, template 0%, template_fit 0%)" in v["good"]["sentence"]
    assert summary["verdict"]["tracks"] == 10 and summary["verdict"]["sentence"].startswith("Yes for good")


def test_pose_better_box_verdict_obeys_the_minimum_of_tracks(tmp_path):
    from harness.reports.pose_report import summarize_pose, write_pose_report
    from kitti_io.provenance import provenance

    order = ["partial", "template", "good"]
    rows = _pose_rows({"partial": 0.0, "template": 0.02, "good": 0.03}, MIN_TRACKS - 1)
    summary = summarize_pose(rows, order)
    assert summary["verdict"]["sentence"].startswith(f"No verdict: too few tracks for an interval ({MIN_TRACKS - 1}")
    assert set(summary["verdict"]["per_model"]["good"].values()) == {"too few tracks"}
    summary.update({"seq": "s", "crops": 21, "scored_crops": 21, "min_points": 3, "refined_crops": 21,
                    "box_source": {"name": "estimated"}, "box_source_description": "boxes",
                    "provenance": provenance({})})
    write_pose_report(tmp_path, rows, summary)
    md = (tmp_path / "summary.md").read_text()
    assert_too_few(first_paragraph(md))
    assert "**Does a better shape give a better box?** No verdict: too few tracks" in md


def test_pose_summary_on_the_sim_frames_opens_with_the_verdicts(sim_root, tmp_path, one_torch_thread):  # noqa: F811
    """The pose test's input (sim_00, frames 0-1), one model: the verdict of pcn's boxes against the start box."""
    from harness.protocols.pose import PoseConfig, RefineParams, run_pose
    from harness.runs.run_context import RunContext
    from kitti_io.sequences import open_sequence

    cfg = PoseConfig(models=("pcn",), refine=RefineParams(icp_iterations=10), truth=False)
    res = run_pose(open_sequence("sim_00", sim_root), RunContext(tmp_path / "pose", progress=False), cfg,
                   frames=[0, 1])
    par = first_paragraph((tmp_path / "pose" / "summary.md").read_text())
    assert par.startswith("**Verdicts on the BEV IoU mean") and "\n- **Verdict" in par
    v = res.summary["verdicts"]["pcn"]
    tracks = res.summary["models"]["pcn"]["tracks"]
    assert v["tracks"] == tracks
    assert "Not in this run: the template" in v["sentence"] and "Flipped" in v["sentence"]
    if tracks < MIN_TRACKS:
        assert_too_few(par)
    else:
        assert f"over {tracks} tracks" in par


# ---------------------------------------------------------------------------------- completeness


def test_completeness_verdict_states_the_measurement_and_no_baseline():
    v = completeness_verdict({"mean": iv(0.3, 0.25, 0.35, 9), "median": iv(0.31, 0.26, 0.36, 9)}, "vpcnet",
                             {"name": "gt"})
    assert v["outcome"] == NO_BASELINE and v["tracks"] == 9
    assert "mean R_o of 0.300 [0.250, 0.350]" in v["sentence"] and "the other 70%" in v["sentence"]
    assert "labelled boxes" in v["sentence"]
    few = completeness_verdict({"mean": iv(0.3, 0.25, 0.35, 2), "median": iv(0.31, 0.26, 0.36, 2)}, "vpcnet")
    assert few["outcome"] == "too few tracks"
    assert_too_few(few["sentence"])
    assert completeness_verdict(None, "vpcnet")["outcome"] == "no data"


def test_completeness_summary_of_one_track_makes_no_verdict(tiny_tracking, tmp_path):
    out = tmp_path / "c"
    # the coverage estimator: the visible one takes a minute on these few-point crops (its footprint closing)
    assert main(["completeness", "--seq", "tracking_0003", "--kitti-root", str(tiny_tracking), "--model", "template",
                 "--estimator", "coverage", "--no-figures", "--quiet", "--out", str(out)]) == 0
    md = (out / "summary.md").read_text()
    par = first_paragraph(md)
    assert_too_few(par)
    assert "has no baseline to beat" in par and "1 track: too few tracks for an interval (1 < 8)" in par
    assert "[" not in md.split("## Quantiles")[0]  # nor in the interval line under it
    assert json.loads((out / "completeness.json").read_text())["verdict"]["outcome"] == "too few tracks"


def test_completeness_intervals_keep_the_tracks_of_different_sequences_apart():
    from harness.reports.summary_verdicts import completeness_intervals

    a = pd.DataFrame({"track_id": [1, 1, 2], "overlap_ratio": [0.2, 0.4, np.nan]})
    b = pd.DataFrame({"track_id": [1, 3], "overlap_ratio": [0.3, 0.5]})
    got = completeness_intervals({"a": a, "b": b})["mean"]
    assert got["groups"] == 3 and got["n"] == 4 and got["estimate"] == pytest.approx(0.35)


def test_pooled_completeness_summary_opens_with_the_verdict(two_seq_root, tmp_path):  # noqa: F811
    """The multi-sequence test's input (two sequences of the KITTI sample, three frames each), pooled."""
    out = tmp_path / "pooled"
    assert main(["completeness", "--seq", "tracking_0000..0001", "--kitti-root", str(two_seq_root), "--frames",
                 "109-111", "--model", "template", "--estimator", "coverage", "--no-figures", "--quiet", "--out",
                 str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    tables = [pd.read_csv(out / q / "completeness.csv").assign(seq=q) for q in ("tracking_0000", "tracking_0001")]
    ok = pd.concat(tables).dropna(subset=["overlap_ratio"])
    tracks = len(set(zip(ok["seq"], ok["track_id"])))
    assert s["verdict"]["tracks"] == s["overall_intervals"]["mean"]["groups"] == tracks
    par = first_paragraph((out / "summary.md").read_text())
    assert par == s["verdict"]["sentence"] and par.startswith("**Verdict")
    if tracks < MIN_TRACKS:
        assert_too_few(par)
    else:
        assert f"95% intervals over {tracks} tracks" in par and s["verdict"]["outcome"] == NO_BASELINE


# ----------------------------------------------------------------------------------------- follow


def _follow_rows(ratios: dict[str, dict[str, float]], tracks: int = 10) -> pd.DataFrame:
    from harness.metrics.follow_metrics import MOTIONS
    from harness.protocols.follow import COLUMNS

    rows = []
    for track in range(tracks):
        for model, r in ratios.items():
            for fam, a in MOTIONS:
                rows.append({"seq": "s", "frame": 0, "track_id": track, "type": "Car", "num_points": 400,
                             "range": 10.0, "model": model, "family": fam, "amount": a,
                             "ratio": np.nan if fam == "turn" else r.get(fam.split("_")[0], r.get(fam, 0.0)),
                             "turned": r["turn"] if fam == "turn" else np.nan})
    return pd.DataFrame(rows, columns=COLUMNS)


def test_follow_verdicts_hand_checked():
    """`follower` moves with the points in every family and turns; `half` follows shifts by half only (the follow
    tests' plugin); `close` is at 0.9 on the dot in one family, with no spread: the target is met."""
    from harness.reports.follow_report import summarize_follow

    full = {"yaw": 1.0, "shift": 1.0, "scale": 1.0, "turn": 1.0}
    ratios = {"input": full, "template": {"yaw": 0, "shift": 0, "scale": 0, "turn": 0}, "follower": full,
              "half": {**full, "shift": 0.5}, "close": {**full, "scale": FOLLOW_TARGET}}
    summary = summarize_follow(_follow_rows(ratios), list(ratios))
    v = follow_verdicts(summary)
    assert set(v) == {"follower", "half", "close"}  # input and template hold by construction
    assert v["follower"]["outcome"] == "follows" and v["follower"]["tracks"] == 10
    assert v["half"]["outcome"] == "does not follow"
    assert v["half"]["sentence"].startswith("**Verdict: does not follow the points (misses the target in "
                                            "shift_length and shift_width).**")
    assert "shift_length 0.50 [0.50, 0.50] misses it" in v["half"]["sentence"]
    assert v["close"]["outcome"] == "follows"


def test_follow_summary_of_one_track_makes_no_verdict(tiny_tracking, tmp_path):
    import sys
    import textwrap

    from .test_follow import PLUGIN

    (tmp_path / "half_method_v.py").write_text(textwrap.dedent(PLUGIN))
    sys.path.insert(0, str(tmp_path))
    try:
        out = tmp_path / "follow"
        assert main(["follow", "--seq", "tracking_0003", "--kitti-root", str(tiny_tracking), "--min-points", "5",
                     "--model", "template,half_method_v:factory", "--out", str(out), "--quiet"]) == 0
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop("half_method_v", None)
    par = first_paragraph((out / "summary.md").read_text())
    assert_too_few(par)
    assert par.startswith("**Verdicts on following the points, one per model: 1 no verdict (too few tracks).**")
    assert "\n- **Verdict: none (too few tracks).** half_method_v:factory against the target" in par
    assert "shift_length 0.50" in par
    v = json.loads((out / "summary.json").read_text())["verdicts"]
    assert set(v) == {"half_method_v:factory"} and v["half_method_v:factory"]["outcome"] == "too few tracks"
