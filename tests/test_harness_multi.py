"""Several sequences in one harness run (harness.protocols.multi), the stage timings (harness.runs.timing), --workers.

The two-sequence KITTI root is made from the real sample (read through symlinks, nothing copied into
the repository): ``tracking_0000`` is the sample itself; ``tracking_0001`` is its frames 130-132 renamed
109-111 (scans linked, label lines renumbered). With ``--frames 109-111`` the first has 2 pairs and the
second 14, so a pooled mean differs from a mean of the two means.
"""
import json

import numpy as np
import pandas as pd
import pytest

from harness.cli import main
from harness.protocols.multi import combine_registration, run_registration_sequences
from harness.protocols.registration import PAIR_COLUMNS, PROGRESS, RegistrationConfig
from harness.runs.run_context import RunContext
from harness.runs.sequence_list import parse_sequences
from harness.runs.timing import STAGES, StageTimer, read_timings
from kitti_io.errors import DataError

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SEQS = "tracking_0000..0001"
FRAMES = "109-111"
SHIFT = 21  # tracking_0001 frame f is sample frame f + 21


# ---------------------------------------------------------------------------------- --seq parsing


@pytest.mark.parametrize("text, expect", [
    ("sim_00", ["sim_00"]),
    ("city_00,city_01", ["city_00", "city_01"]),
    ("sim_00..sim_03", ["sim_00", "sim_01", "sim_02", "sim_03"]),
    ("tracking_0000..0003", ["tracking_0000", "tracking_0001", "tracking_0002", "tracking_0003"]),
    ("city_00..05", [f"city_0{i}" for i in range(6)]),
    ("city_09..city_11", ["city_09", "city_10", "city_11"]),
    ("sim_07..sim_07", ["sim_07"]),
    (" city_26..27 , sim_05,2011_09_26_drive_0005_sync", ["city_26", "city_27", "sim_05", "2011_09_26_drive_0005"]),
    ("tracking_0019..tracking_0020", ["tracking_0019", "tracking_0020"]),
])
def test_parse_sequences(text, expect):
    assert parse_sequences(text) == expect


@pytest.mark.parametrize("text, message", [
    ("sim_03..sim_00", "runs backwards (3 > 0)"),
    ("sim_00..", "a range is FIRST..LAST"),
    ("..sim_03", "a range is FIRST..LAST"),
    ("sim_00..sim_02..sim_04", "a range is FIRST..LAST"),
    ("sim_00...sim_02", "neither a sim_ name nor a number"),
    ("sim_00..city_03", "both ends of a range must be sim_ names"),
    ("sim_00..3", "sim numbers have 2 digits, got '3'"),
    ("tracking_0000..03", "tracking numbers have 4 digits, got '03'"),
    ("city_0..5", "city numbers have 2 digits, got '0'"),
    ("city_25..30", "unknown sequence 'city_28'"),
    ("tracking_0019..0021", "unknown sequence 'tracking_0021'"),
    ("2011_09_26_drive_0001..0005", "a range starts at a city_NN, tracking_NNNN or sim_NN name"),
    ("car_00..03", "a range starts at a city_NN"),
    ("sim_00,,sim_01", "an empty name between commas"),
    ("sim_00,", "an empty name between commas"),
    ("", "--seq is empty"),
    ("sim_00,sim_00", "sequence 'sim_00' is named twice"),
    ("sim_00..sim_03,sim_02", "sequence 'sim_02' is named twice"),
    ("city_99", "unknown sequence 'city_99'"),
])
def test_parse_sequences_refuses_malformed_lists(text, message):
    with pytest.raises(DataError) as e:
        parse_sequences(text)
    assert message in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("command", ["registration", "completeness"])
def test_cli_malformed_range_is_one_line_and_exit_2(command, tmp_path, capsys):
    assert main([command, "--seq", "sim_05..sim_02", "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: --seq 'sim_05..sim_02': the range runs backwards (5 > 2)"]
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------------------------- two sequences


@pytest.fixture(scope="module")
def two_seq_root(kitti_sample, tmp_path_factory):
    root = tmp_path_factory.mktemp("multi") / "kitti"
    src = kitti_sample / "tracking" / "training"
    tr = root / "tracking" / "training"
    for sub in ("velodyne", "label_02", "calib"):
        (tr / sub).mkdir(parents=True)
    (tr / "velodyne" / "0000").symlink_to(src / "velodyne" / "0000", target_is_directory=True)
    (tr / "label_02" / "0000.txt").symlink_to(src / "label_02" / "0000.txt")
    (tr / "calib" / "0000.txt").symlink_to(src / "calib" / "0000.txt")
    (tr / "calib" / "0001.txt").symlink_to(src / "calib" / "0000.txt")
    (tr / "velodyne" / "0001").mkdir()
    for f in range(109, 112):
        (tr / "velodyne" / "0001" / f"{f:06d}.bin").symlink_to(src / "velodyne" / "0000" / f"{f + SHIFT:06d}.bin")
    lines = []
    for line in (src / "label_02" / "0000.txt").read_text().splitlines():
        frame, rest = line.split(" ", 1)
        if 109 + SHIFT <= int(frame) <= 111 + SHIFT:
            lines.append(f"{int(frame) - SHIFT} {rest}")
    (tr / "label_02" / "0001.txt").write_text("\n".join(lines) + "\n")
    return root


def _cli(root, out, *extra, command="registration", seq=SEQS):
    return main([command, "--seq", seq, "--kitti-root", str(root), "--frames", FRAMES, "--out", str(out),
                 "--quiet", "--no-figures", *extra])


@pytest.fixture(scope="module")
def pooled_run(two_seq_root, tmp_path_factory):
    """The two sequences registered once with the shipped cpu VPC-Net in labelled boxes, --workers 1."""
    out = tmp_path_factory.mktemp("pooled") / "out"
    assert _cli(two_seq_root, out) == 0
    return out


def _registered(p: pd.DataFrame) -> pd.DataFrame:
    return p[p["rot_err_partial"].notna()]


def test_pooled_summary_against_the_per_sequence_pairs(pooled_run, capsys):
    out = pooled_run
    pairs = {s: pd.read_csv(out / s / "pairs.csv") for s in ("tracking_0000", "tracking_0001")}
    for s in pairs:
        for name in ("registration.json", "summary.json", "summary.md", "timings.json", "examples.csv"):
            assert (out / s / name).is_file(), (s, name)
        assert json.loads((out / s / "summary.json").read_text())["seq"] == s
    assert [len(p) for p in pairs.values()] == [2, 14]
    s = json.loads((out / "summary.json").read_text())
    assert s["sequences"] == ["tracking_0000", "tracking_0001"] and s["skipped"] == []
    pooled = _registered(pd.concat(pairs.values(), ignore_index=True))
    o = s["overall"]
    assert o["pairs"] == 16 and o["registered"] == len(pooled) == sum(len(_registered(p)) for p in pairs.values())
    assert o["not_registered"] == 16 - len(pooled)
    for inp in ("partial", "complete"):
        for m in ("rot_err", "trans_err"):
            col = pooled[f"{m}_{inp}"].to_numpy(dtype=float)
            assert o["errors"][inp][m]["mean"] == pytest.approx(col.sum() / len(col), rel=1e-12)
            assert o["errors"][inp][m]["median"] == pytest.approx(float(np.median(col)), rel=1e-12)
            for seq, p in pairs.items():
                per = s["per_sequence"][seq]["errors"][inp][m]
                assert per["mean"] == pytest.approx(_registered(p)[f"{m}_{inp}"].mean(), rel=1e-12)
            # the pooled mean weighs each pair once: not the mean of the two sequences' means
            means = [s["per_sequence"][q]["errors"][inp][m]["mean"] for q in pairs]
            assert abs(o["errors"][inp][m]["mean"] - np.mean(means)) > 1e-6
    pm, cm = o["errors"]["partial"]["rot_err"]["mean"], o["errors"]["complete"]["rot_err"]["mean"]
    assert o["improvement_pct"]["rot_err_mean"] == pytest.approx(100 * (pm - cm) / pm)
    rows = s["table"]
    assert [r["sequence"] for r in rows] == ["tracking_0000", "tracking_0001", "all (pooled)"]
    assert (rows[-1]["pairs"] == 16
            and rows[-1]["complete mean trans (m)"] == o["errors"]["complete"]["trans_err"]["mean"])
    md = (out / "summary.md").read_text()
    assert "| all (pooled) | 16 |" in md and "| tracking_0001 | 14 |" in md and "## Stage timings" in md
    assert s["provenance"]["command"].startswith("harness registration --seq tracking_0000..0001")


def test_combine_registration_by_hand():
    def table(errs):
        rows = [{"track_id": i, "frame_a": i, "frame_b": i + 1, "n_points_a": 10, "n_points_b": 10,
                 "rot_err_partial": e, "trans_err_partial": 2 * e, "rot_err_complete": e / 2,
                 "trans_err_complete": e, "note": ""} for i, e in enumerate(errs)]
        return pd.DataFrame(rows, columns=PAIR_COLUMNS)

    a = table([1.0, np.nan])  # one registered pair, one not
    b = table([2.0, 4.0, 6.0])
    c = combine_registration({"a": a, "b": b})
    o = c["overall"]
    assert (o["pairs"], o["registered"], o["not_registered"]) == (5, 4, 1)
    assert o["errors"]["partial"]["rot_err"]["mean"] == pytest.approx((1 + 2 + 4 + 6) / 4)  # 3.25, not (1 + 4) / 2
    assert o["errors"]["partial"]["rot_err"]["median"] == pytest.approx(3.0)
    assert o["errors"]["complete"]["trans_err"]["median"] == pytest.approx(3.0)
    assert c["per_sequence"]["a"]["errors"]["partial"]["trans_err"]["mean"] == pytest.approx(2.0)


def test_rerun_continues_and_skips_finished_sequences(pooled_run, two_seq_root, tmp_path):
    cfg = RegistrationConfig()
    n0 = len(_registered(pd.read_csv(pooled_run / "tracking_0000" / "pairs.csv")))
    n1 = len(_registered(pd.read_csv(pooled_run / "tracking_0001" / "pairs.csv")))
    calls = []

    def stop(n):
        calls.append(n)
        if len(calls) == n0 + 3:  # the third pair of the second sequence is logged, then Ctrl-C
            raise KeyboardInterrupt

    out = tmp_path / "cut"
    names = parse_sequences(SEQS)
    with pytest.raises(KeyboardInterrupt):
        run_registration_sequences(
            names, RunContext(out, progress=False, figures=False, kitti_root=two_seq_root, on_pair_done=stop), cfg,
            frames=FRAMES)
    assert (out / "tracking_0000" / "summary.json").is_file() and not (out / "tracking_0001" / "pairs.csv").exists()
    assert len((out / "tracking_0001" / PROGRESS).read_text().splitlines()) == 3
    calls.clear()
    res = run_registration_sequences(
        names, RunContext(out, progress=False, figures=False, kitti_root=two_seq_root, on_pair_done=calls.append), cfg,
            frames=FRAMES)
    assert res.skipped == ["tracking_0000"] and len(calls) == n1 - 3
    for seq in names:
        assert (out / seq / "pairs.csv").read_text() == (pooled_run / seq / "pairs.csv").read_text()
    assert (res.summary["overall"]["errors"]
            == json.loads((pooled_run / "summary.json").read_text())["overall"]["errors"])
    assert res.timings["sequences"]["tracking_0000"] == {"skipped": "finished by an earlier run with the same settings"}
    # Everything finished: nothing is registered again.
    calls.clear()
    again = run_registration_sequences(
        names, RunContext(out, progress=False, figures=False, kitti_root=two_seq_root, on_pair_done=calls.append), cfg,
            frames=FRAMES)
    assert again.skipped == names and calls == []
    assert again.timings["stages"]["icp"]["wall_s"] == 0.0


def test_workers_are_one_pool_and_give_identical_pairs(pooled_run, two_seq_root, tmp_path, monkeypatch):
    import harness.protocols.registration as reg
    import harness.runs.sequence_runs as driver

    made = []
    real = reg.make_executor

    def counting(workers):
        made.append(workers)
        return real(workers)

    monkeypatch.setattr(reg, "make_executor", counting)  # a sequence's own run would make one here
    monkeypatch.setattr(driver, "make_executor", counting)  # the multi-sequence driver's one pool
    out = tmp_path / "w2"
    assert _cli(two_seq_root, out, "--workers", "2") == 0
    assert made == [2]  # one pool for both sequences
    for seq in ("tracking_0000", "tracking_0001"):
        assert (out / seq / "pairs.csv").read_text() == (pooled_run / seq / "pairs.csv").read_text()

        def log(folder):
            rows = [json.loads(line) for line in (folder / seq / PROGRESS).read_text().splitlines()]
            return {(r["track_id"], r["frame_a"]): r for r in rows}

        one, two = log(pooled_run), log(out)
        assert one == two and len(one) > 0  # estimates, fitness and RMSE bit for bit
    t = read_timings(out)
    assert t["workers"] == 2 and t["stages"]["icp"]["workers_peak_rss_mb"] > 0


def _check_timings(t: dict) -> None:
    assert set(STAGES) <= set(t["stages"])
    for name in STAGES:
        s = t["stages"][name]
        assert s["wall_s"] >= 0 and s["peak_rss_mb"] >= 0 and s["peak_rss_growth_mb"] >= 0, name
    assert t["total_s"] > 0 and t["peak_rss_mb"] > 0
    assert sum(t["stages"][n]["wall_s"] for n in STAGES) <= t["total_s"] + 1e-3
    # the high-water mark never goes down from one stage to the next within one process
    peaks = [t["stages"][n]["peak_rss_mb"] for n in STAGES if t["stages"][n]["runs"]]
    assert peaks and max(peaks) <= t["peak_rss_mb"] + 1e-3


def test_timings_of_a_multi_sequence_run(pooled_run):
    t = read_timings(pooled_run)
    assert t == json.loads((pooled_run / "timings.json").read_text())
    _check_timings(t)
    per = [read_timings(pooled_run / s) for s in ("tracking_0000", "tracking_0001")]
    for p in per:
        _check_timings(p)
        assert p["stages"]["load"]["runs"] == 2  # opening the sequence, then cutting its crops
        assert p["stages"]["icp"]["wall_s"] > 0 and p["stages"]["complete"]["wall_s"] > 0
    assert [p["pairs"] for p in per] == [2, 14] and t["pairs"] == 16
    # the run's stages are the sequences' stages added up (plus the one model load and the pooled summary)
    # (ICP ran in this process only: exactly the sum; the others also hold the CLI's checks, the one model
    # load and the pooled summary)
    assert t["stages"]["icp"]["wall_s"] == pytest.approx(sum(p["stages"]["icp"]["wall_s"] for p in per), abs=1e-3)
    for name in ("load", "complete", "write"):
        assert t["stages"][name]["wall_s"] >= sum(p["stages"][name]["wall_s"] for p in per) - 1e-3
        assert t["stages"][name]["runs"] > sum(p["stages"][name]["runs"] for p in per)
    assert t["total_s"] >= sum(p["total_s"] for p in per) - 1e-3


def test_timings_of_a_single_run(two_seq_root, tmp_path):
    out = tmp_path / "one"
    assert _cli(two_seq_root, out, "--model", "template", seq="tracking_0001") == 0
    assert (out / "pairs.csv").is_file() and not (out / "tracking_0001").exists()  # one sequence: into OUT itself
    t = read_timings(out)
    _check_timings(t)
    assert t["seq"] == "tracking_0001" and t["pairs"] == 14 and t["pairs_registered_now"] == 14
    md = (out / "summary.md").read_text()
    assert "## Stage timings" in md and "| icp | ICP of the pairs |" in md


def test_stage_timer_books_and_merges():
    t = StageTimer()
    with t.stage("load"):
        pass
    t.add("load", 2.0)  # spent before the timer: counted in the total too
    with pytest.raises(RuntimeError):
        with t.stage("icp"):
            with t.stage("write"):
                pass
    r = t.result()
    assert r["stages"]["load"]["runs"] == 2 and 2.0 <= r["stages"]["load"]["wall_s"] < 2.5
    assert r["total_s"] >= 2.0 and r["stages"]["complete"] == {"wall_s": 0.0, "peak_rss_mb": 0.0,
                                                               "peak_rss_growth_mb": 0.0, "runs": 0}
    u = StageTimer()
    u.merge(r)
    u.merge(r)
    assert u.result()["stages"]["load"]["wall_s"] == pytest.approx(2 * r["stages"]["load"]["wall_s"], abs=1e-3)
    assert u.result()["total_s"] < 1.0  # merging adds stages, not time spent by this timer


# ---------------------------------------------------------------------------------- completeness, errors


def test_completeness_over_two_sequences_pooled(two_seq_root, tmp_path):
    out = tmp_path / "cmp"
    assert _cli(two_seq_root, out, "--model", "template", command="completeness") == 0
    tables = [pd.read_csv(out / s / "completeness.csv") for s in ("tracking_0000", "tracking_0001")]
    s = json.loads((out / "summary.json").read_text())
    r = pd.concat(tables)["overlap_ratio"].dropna().to_numpy(dtype=float)
    o = s["overall"]
    assert o["crops"] == sum(len(t) for t in tables) == 3 + 21
    assert o["overlap_ratio"]["count"] == len(r)
    assert o["overlap_ratio"]["mean"] == pytest.approx(r.sum() / len(r), rel=1e-12)
    assert o["overlap_ratio"]["q50"] == pytest.approx(float(np.median(r)), rel=1e-12)
    assert o["overlap_ratio"]["share_below_0.5"] == pytest.approx(float(np.mean(r < 0.5)))
    assert s["per_sequence"]["tracking_0000"]["overlap_ratio"]["mean"] == pytest.approx(
        tables[0]["overlap_ratio"].mean(), rel=1e-12)
    assert "| all (pooled) | 24 |" in (out / "summary.md").read_text()
    stamp = (out / "tracking_0001" / "completeness.csv").stat().st_mtime_ns
    from harness.protocols.completeness import CompletenessConfig
    from harness.protocols.multi import run_completeness_sequences

    again = run_completeness_sequences(parse_sequences(SEQS),
                                       RunContext(out, progress=False, figures=False, kitti_root=two_seq_root),
                                       CompletenessConfig(model="template"), frames=FRAMES)
    assert again.skipped == ["tracking_0000", "tracking_0001"]
    assert (out / "tracking_0001" / "completeness.csv").stat().st_mtime_ns == stamp
    assert again.summary["overall"] == s["overall"]


@pytest.mark.parametrize("case", ["missing_frame", "compare", "foreign_out", "single_run_out"])
def test_multi_bad_input_is_one_line_before_any_work(case, two_seq_root, tmp_path, capsys):
    out = tmp_path / "o"
    extra = []
    frames = FRAMES
    if case == "missing_frame":
        frames = "109-112"  # tracking_0001 has only 109-111
    elif case == "compare":
        extra = ["--compare"]
    elif case == "foreign_out":
        out.mkdir()
        (out / "notes.txt").write_text("x")
    else:
        out.mkdir()
        (out / "registration.json").write_text("{}")
    rc = main(["registration", "--seq", SEQS, "--kitti-root", str(two_seq_root), "--frames", frames,
               "--out", str(out), "--quiet", "--model", "template", *extra])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ")
    assert not (out / "tracking_0000").exists()  # nothing ran
    expect = {"missing_frame": "0001/000112.bin: frame 112 requested but its scan is missing",
              "compare": "--compare takes one sequence",
              "foreign_out": "holds no earlier harness registration (several sequences) run",
              "single_run_out": "holds a harness registration run, not harness registration (several sequences)"}[case]
    assert expect in err[0]
