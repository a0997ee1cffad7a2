"""The follow score (harness.metrics.follow_metrics, harness follow): estimator cases with known answers, and the
run on a tiny drive where the input scores 1, the template 0 and a half-size plugin its exact ratios."""
from __future__ import annotations

import json
import sys
import textwrap

import numpy as np
import pandas as pd
import pytest

from harness.metrics.follow_metrics import MOTIONS, estimate_motion, follow_ratio, move, turned_with_points


def _car(n=800, seed=0) -> np.ndarray:
    """An asymmetric car-like cloud, canonical frame: a box body and a cabin towards the rear."""
    rng = np.random.default_rng(seed)
    body = rng.uniform([-0.5, 0.0, -0.2], [0.5, 0.15, 0.2], (n, 3))
    cabin = rng.uniform([-0.35, 0.15, -0.18], [0.05, 0.32, 0.18], (n // 2, 3))
    return np.vstack([body, cabin])


@pytest.mark.parametrize("family,amount", [m for m in MOTIONS if m[0] != "turn"])
@pytest.mark.parametrize("share", [0.0, 1 / 3, 0.5, 1.0])
def test_the_estimator_recovers_a_known_share_of_the_motion(family, amount, share):
    c0 = _car()
    got = follow_ratio(c0, move(c0, family, share * amount), family, amount)
    # 0, 1/2 and 1 lie on the search grid; 1/3 is refined by the parabola between grid values.
    assert got == pytest.approx(share, abs=1e-9 if share in (0.0, 0.5, 1.0) else 0.01)


def test_turned_with_points():
    c0 = _car()
    assert turned_with_points(c0, move(c0, "turn", np.pi))
    assert not turned_with_points(c0, c0.copy())
    with pytest.raises(ValueError):
        estimate_motion(c0, c0, "yaw", 0.0)
    with pytest.raises(ValueError):
        move(c0, "shear", 0.1)


PLUGIN = '''
import numpy as np


class Half:
    """The input scaled by 1/2 about the box centre: it follows turns and scales fully and shifts by half."""
    name = "half"
    fingerprint = "half-v1"

    def complete(self, clouds, boxes):
        return [0.5 * np.asarray(c) for c in clouds]


def factory():
    return Half()
'''


@pytest.fixture
def half_plugin(tmp_path, monkeypatch):
    (tmp_path / "half_method.py").write_text(textwrap.dedent(PLUGIN))
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "half_method:factory"
    sys.modules.pop("half_method", None)


def test_follow_run_scores_the_input_1_the_template_0_and_a_known_plugin_exactly(tiny_tracking, tmp_path,
                                                                                   half_plugin):
    from harness.cli import main

    out = tmp_path / "follow"
    argv = ["follow", "--seq", "tracking_0003", "--kitti-root", str(tiny_tracking), "--min-points", "5",
            "--model", f"template,{half_plugin}", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    rows = pd.read_csv(out / "follow.csv")
    assert set(rows["model"]) == {"input", "template", half_plugin}
    assert len(rows) == 3 * len(MOTIONS)  # one crop (frame 0 holds the only one with >= 5 points)
    by = {m: r.set_index(["family", "amount"]) for m, r in rows.groupby("model")}
    for fam, a in MOTIONS:
        if fam == "turn":
            assert by["input"].loc[(fam, a), "turned"] == 1 and by["template"].loc[(fam, a), "turned"] == 0
            assert by[half_plugin].loc[(fam, a), "turned"] == 1
            continue
        assert by["input"].loc[(fam, a), "ratio"] == pytest.approx(1.0, abs=1e-9)
        assert by["template"].loc[(fam, a), "ratio"] == pytest.approx(0.0, abs=1e-12)
        want = 0.5 if fam.startswith("shift") else 1.0
        assert by[half_plugin].loc[(fam, a), "ratio"] == pytest.approx(want, abs=1e-9)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["models"]["input"]["yaw"]["estimate"] == pytest.approx(1.0)
    assert "Follow" in (out / "summary.md").read_text().splitlines()[0]
    assert main(argv) == 0  # a re-run continues from the finished rows
    pd.testing.assert_frame_equal(pd.read_csv(out / "follow.csv"), rows)


def test_follow_refuses_files_completions_and_an_empty_range(tiny_tracking, tmp_path, capsys):
    from harness.cli import main

    base = ["follow", "--seq", "tracking_0003", "--kitti-root", str(tiny_tracking), "--quiet"]
    assert main([*base, "--model", f"files:{tmp_path}", "--out", str(tmp_path / "a")]) == 2
    assert "cannot be made again for moved crops" in capsys.readouterr().err
    assert main([*base, "--model", "template", "--out", str(tmp_path / "b")]) == 2  # no crop >= 100 points
    assert ">= 100 points" in capsys.readouterr().err


def test_tables_recompute_the_follow_table(tiny_tracking, tmp_path, half_plugin):
    from harness.cli import main
    from harness.reports.tables import make_tables

    out = tmp_path / "results" / "tracking_0003" / "follow"
    assert main(["follow", "--seq", "tracking_0003", "--kitti-root", str(tiny_tracking), "--min-points", "5",
                 "--model", f"template,{half_plugin}", "--out", str(out), "--quiet"]) == 0
    res = make_tables(tmp_path / "results", tmp_path / "tables", log=None)
    t = res.tables["follow"].table.set_index("model")
    assert t.loc["input", "yaw ratio"] == pytest.approx(1.0) and t.loc["template", "yaw ratio"] == pytest.approx(0.0)
    assert t.loc[half_plugin, "shift_length ratio"] == pytest.approx(0.5, abs=1e-9)
    assert "Follow" in (tmp_path / "tables" / "follow.md").read_text()
