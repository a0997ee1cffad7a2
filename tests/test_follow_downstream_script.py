"""scripts/follow_downstream.py on two made-up runs whose pairs, errors and point counts are known: the shared pairs,
the means and the differences, overall and by the sparser crop's points, recomputed by hand."""
import json

import numpy as np
import pandas as pd
import pytest

import follow_downstream


def write_run(folder, rows):
    folder.mkdir(parents=True)
    pd.DataFrame(rows, columns=["track_id", "frame_a", "frame_b", "n_points_a", "n_points_b", "rot_err_partial",
                                "rot_err_complete", "rot_err_still"]).to_csv(folder / "pairs.csv", index=False)


def test_means_and_point_bins_against_a_hand_count(tmp_path):
    rng = np.random.default_rng(3)
    rows = []
    for track in range(9):
        for f in range(4):
            na, nb = int(rng.integers(3, 400)), int(rng.integers(3, 400))
            rows.append([track, f, f + 10, na, nb, *rng.uniform(0, 20, 3).round(3)])
    a = [list(r) for r in rows]
    b = [r[:6] + [r[6] + 1.0, r[7]] for r in rows]  # run b: every completed error 1 deg worse
    b[0][6] = np.nan  # one pair run b did not register: left out of every statistic
    write_run(tmp_path / "a", a)
    write_run(tmp_path / "b", b)
    two = pd.read_csv(tmp_path / "b/pairs.csv")  # run b two-stage: its coarse stage kept the still on pairs 1-3
    two["rot_err_coarse"] = np.where(np.arange(len(two)) < 4, two.rot_err_still, two.rot_err_still + 0.5)
    two.to_csv(tmp_path / "b/pairs.csv", index=False)
    assert follow_downstream.main(["--run", f"a={tmp_path / 'a'}", "--run", f"b={tmp_path / 'b'}",
                                   "--out", str(tmp_path / "out")]) == 0
    got = json.loads((tmp_path / "out/table.json").read_text())
    kept = pd.DataFrame(a[1:], columns=["t", "fa", "fb", "na", "nb", "p", "c", "s"])
    assert got["pairs"] == len(a) - 1 and got["tracks"] == 9
    ra = got["runs"]["a"]["mean"]
    assert ra["complete"]["estimate"] == pytest.approx(kept.c.mean())
    assert ra["minus_partial"]["estimate"] == pytest.approx(kept.c.mean() - kept.p.mean())
    assert ra["minus_b"]["estimate"] == pytest.approx(-1.0)
    assert got["runs"]["b"]["median"]["minus_a"]["estimate"] == pytest.approx(1.0)
    assert got["runs"]["b"]["coarse_is_still"] == pytest.approx(3 / (len(a) - 1)) and "coarse_is_still" not in \
        got["runs"]["a"]
    sparse = np.minimum(kept.na, kept.nb)
    for label, lo, hi in (("3-19", 3, 20), ("20-99", 20, 100), (">=100", 100, 10 ** 9)):
        m = (sparse >= lo) & (sparse < hi)
        binned = got["by_points"][label]
        assert binned["pairs"] == int(m.sum()) > 0 and binned["tracks"] == kept.t[m].nunique()
        assert binned["still"]["estimate"] == pytest.approx(kept.s[m].mean())
        assert binned["partial"]["estimate"] == pytest.approx(kept.p[m].mean())
        assert binned["runs"]["b"]["complete"]["estimate"] == pytest.approx(kept.c[m].mean() + 1.0)
        assert binned["runs"]["a"]["minus_partial"]["estimate"] == pytest.approx(kept.c[m].mean() - kept.p[m].mean())
    text = (tmp_path / "out/table.md").read_text()
    assert "## Mean rotation error by the sparser crop's points" in text
    assert f"| 3-19 ({got['by_points']['3-19']['pairs']} pairs" in text
    assert f"still baseline's estimate (every turn it found was beyond its bound): b {300 / (len(a) - 1):.1f}%." in text


def test_gated_pairs_are_counted_apart_from_the_coarse_fall_back(tmp_path):
    """Pairs the --still-below gate caught hold the still estimate in every column; they are reported as gated and
    left out of the share whose coarse stage fell back, which is over the pairs the coarse stage ran on."""
    from harness.metrics.registration_stats import still_note

    rows = [[t, f, f + 10, 40, 60, 2.0 + f, 1.0 + f, 3.0 + t] for t in range(3) for f in range(4)]
    write_run(tmp_path / "a", rows)
    two = pd.read_csv(tmp_path / "a/pairs.csv")
    gated = np.arange(len(two)) < 3  # three gated pairs: coarse = still, like the pair after them
    two["rot_err_coarse"] = np.where(np.arange(len(two)) < 4, two.rot_err_still, two.rot_err_still + 0.5)
    two["note"] = np.where(gated, still_note(50), "")
    two.to_csv(tmp_path / "a/pairs.csv", index=False)
    assert follow_downstream.main(["--run", f"a={tmp_path / 'a'}", "--out", str(tmp_path / "out")]) == 0
    got = json.loads((tmp_path / "out/table.json").read_text())["runs"]["a"]
    assert got["gated"] == pytest.approx(3 / 12) and got["coarse_is_still"] == pytest.approx(1 / 9)
    text = (tmp_path / "out/table.md").read_text()
    assert "gave the still estimate (no ICP, every input): a 25.0%." in text
    assert "beyond its bound), of the pairs not gated: a 11.1%." in text


def test_drives_pool_with_their_tracks_kept_apart(tmp_path):
    """Two drives whose track ids coincide: pooled, every pair counts once and the tracks of the two drives are
    different tracks (4, not 2); the means are those of all pairs together."""
    rows_a = [[t, f, f + 10, 200, 200, 1.0 + f, 2.0 + t, 5.0] for t in range(2) for f in range(3)]
    rows_b = [[t, f, f + 10, 200, 200, 3.0, 1.0 * f, 4.0 + t] for t in range(2) for f in range(3)]
    folders = []
    for name, rows in (("x", rows_a), ("y", rows_b)):
        write_run(tmp_path / name, rows)
        (tmp_path / name / "summary.json").write_text(json.dumps({"seq": f"sim_{name}"}))
        folders.append(tmp_path / name)
    spec = ",".join(str(f) for f in folders)
    assert follow_downstream.main(["--run", f"m={spec}", "--run", f"n={spec}", "--out", str(tmp_path / "out")]) == 0
    got = json.loads((tmp_path / "out/table.json").read_text())
    assert got["pairs"] == 12 and got["tracks"] == 4 and got["seqs"] == ["sim_x", "sim_y"]
    both = pd.DataFrame(rows_a + rows_b, columns=["t", "fa", "fb", "na", "nb", "p", "c", "s"])
    assert got["runs"]["m"]["mean"]["complete"]["estimate"] == pytest.approx(both.c.mean())
    assert got["runs"]["m"]["mean"]["minus_still"]["estimate"] == pytest.approx(both.c.mean() - both.s.mean())
    assert "12 pairs of 4 tracks (drives pooled: sim_x, sim_y)" in (tmp_path / "out/table.md").read_text()
