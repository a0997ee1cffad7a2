"""Registration reports, tables and figures: pairs without an ICP correspondence as their own category, the
order of summary.md, and the figures' units, flips and legends (issue 16, section 3)."""
import json
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from harness.metrics.stats import describe
from harness.protocols.registration import PAIR_COLUMNS, pick_examples, summarize
from harness.reports.report import (
    correspondence_columns,
    error_columns,
    interval_text,
    write_compare_report,
    write_registration_report,
)

NAN = float("nan")
NOTE0 = "partial: no ICP correspondence within 0.05 m (estimate = centroid alignment)"

# (track, fitness_p, rot_p, trans_p, fitness_c, rot_c, trans_c); rot_p None = not registered.
# Without a correspondence (fitness 0) the estimate is the identity rotation, so rot_err is the true rotation:
# 0 on a straight stretch (tracks 1, 2), 1.5 deg where the car turns (track 3).
ROWS = [(1, 0.0, 0.0, 0.30, 0.50, 0.20, 0.05), (1, 0.0, 0.0, 0.50, 0.60, 0.10, 0.04),
        (2, 0.0, 0.0, 0.40, 0.40, 0.30, 0.06), (2, 0.40, 2.0, 0.20, 0.70, 0.25, 0.03),
        (3, 0.0, 1.5, 0.60, 0.55, 0.40, 0.08), (3, 0.30, 0.0, 0.10, 0.0, 0.0, 0.90),
        (3, 0.80, 4.0, 0.25, 0.65, 0.35, 0.02), (4, 0.60, 1.0, 0.15, 0.45, 0.50, 0.07),
        (4, NAN, 3.0, 0.35, 0.50, 0.45, 0.05), (5, 0.50, 6.0, 0.45, 0.80, 0.15, 0.01),
        (5, None, None, None, None, None, None), (5, None, None, None, None, None, None)]


def _pairs(rows=ROWS, fitness=True):
    out = []
    for i, (tid, fp, rp, tp, fc, rc, tc) in enumerate(rows):
        r = {c: NAN for c in PAIR_COLUMNS}
        r.update(track_id=tid, frame_a=i, frame_b=i + 1, n_points_a=40 + i, n_points_b=50 + i, note="")
        if rp is None:
            r["note"] = f"not registered: fewer than 3 points in a crop (frame {i} has {i % 3})"
        else:
            r.update(rot_err_partial=rp, trans_err_partial=tp, rot_err_complete=rc, trans_err_complete=tc,
                     rot_err_paper_form_partial=2 * rp, rot_err_paper_form_complete=2 * rc)
            if fitness:
                r.update(fitness_partial=fp, fitness_complete=fc)
            notes = [NOTE0] if fitness and fp == 0 else []
            if fitness and fc == 0:
                notes.append("complete: no ICP correspondence within 0.05 m (estimate = centroid alignment)")
            r["note"] = "; ".join(notes)
        out.append(r)
    return pd.DataFrame(out, columns=PAIR_COLUMNS)


def _by_hand(pairs):
    """The counts and the kept pairs, with plain numpy on the same frame."""
    reg = pairs[pairs["rot_err_partial"].notna()]
    fp, fc = reg["fitness_partial"].to_numpy(float), reg["fitness_complete"].to_numpy(float)
    rp, rc = reg["rot_err_partial"].to_numpy(float), reg["rot_err_complete"].to_numpy(float)
    keep = (fp > 0) & (fc > 0)  # NaN > 0 is False: an unknown fitness is dropped
    return reg, keep, {"no_p": int(np.sum(fp == 0)), "no_c": int(np.sum(fc == 0)), "zero_p": int(np.sum(rp == 0)),
                       "zero_c": int(np.sum(rc == 0)), "zero_nc_p": int(np.sum((rp == 0) & (fp == 0)))}


def test_counts_and_the_rows_without_them_match_a_hand_computation():
    pairs = _pairs()
    reg, keep, h = _by_hand(pairs)
    # Hand-worked: rows 0, 1, 2, 4 have no partial correspondence, row 5 none on the complete input; rows 0, 1, 2, 5
    # score exactly 0 deg on the partial input; row 8 has an unknown partial fitness.
    assert (h["no_p"], h["no_c"], h["zero_p"], h["zero_c"], h["zero_nc_p"]) == (4, 1, 4, 1, 3)
    assert list(np.flatnonzero(keep)) == [3, 6, 7, 9]
    st = summarize(pairs)["statistics"]
    wc = st["with_correspondences"]
    assert wc["no_correspondence"] == {"partial": 4, "complete": 1}
    assert wc["zero_rotation"] == {"partial": 4, "complete": 1}
    assert wc["zero_rotation_no_correspondence"] == {"partial": 3, "complete": 1}
    assert wc["unknown_fitness"] == {"partial": 1, "complete": 0}
    assert (wc["pairs"], wc["dropped"], wc["tracks"]) == (4, 6, 4)  # tracks 2, 3, 4, 5
    assert wc["zero_rotation_kept"] == {"partial": 0, "complete": 0}
    kept = reg[keep]
    assert wc["errors"]["partial"]["rot_err"]["mean"]["estimate"] == pytest.approx(np.mean([2.0, 4.0, 1.0, 6.0]))
    assert wc["errors"]["partial"]["rot_err"]["median"]["estimate"] == pytest.approx(3.0)
    for inp in ("partial", "complete"):
        for m in ("rot_err", "trans_err"):
            assert wc["errors"][inp][m] == describe(kept[f"{m}_{inp}"].to_numpy(float), kept["track_id"].to_numpy())
    assert wc["success"]["partial"]["rot_err"]["<5"]["estimate"] == pytest.approx(3 / 4)
    d = kept["rot_err_complete"].to_numpy(float) - kept["rot_err_partial"].to_numpy(float)
    assert wc["paired"]["rot_err"]["mean"]["estimate"] == pytest.approx(d.mean())
    # All registered pairs (the existing numbers) are unchanged: the exact zeros pull the partial median down.
    assert st["errors"]["partial"]["rot_err"]["median"]["estimate"] == pytest.approx(
        np.median(reg["rot_err_partial"]))  # 1.25 over 10 pairs, against 3.0 with correspondences

    cols = error_columns(summarize(pairs))
    assert (cols["partial no correspondence"], cols["complete no correspondence"]) == (4, 1)
    assert (cols["partial E_R exactly 0"], cols["complete E_R exactly 0"]) == (4, 1)
    cc = correspondence_columns(summarize(pairs), intervals=True, counts=False)
    assert cc["with corr.: pairs"] == 4 and "partial no correspondence" not in cc
    assert cc["with corr.: complete median trans (m)"] == pytest.approx(np.median(kept["trans_err_complete"]))
    assert cc["with corr.: partial mean rot (deg) CI lo"] <= 3.25 <= cc["with corr.: partial mean rot (deg) CI hi"]


def test_a_table_without_fitness_cannot_tell_and_says_so():
    s = summarize(_pairs(fitness=False))
    cols = error_columns(s)
    assert cols["partial no correspondence"] is None and cols["complete no correspondence"] is None
    assert cols["partial E_R exactly 0"] == 4  # the zeros are still known
    from harness.reports.report import statistics_section

    md = "\n".join(statistics_section(s))
    assert "this pairs table has no ICP fitness" in md and "with correspondences |" not in md


def _summary(pairs, seq="seq_x", model="vpcnet"):
    from kitti_io.provenance import provenance

    s = summarize(pairs)
    cfg = {"interval": 1, "icp_max_dist": 0.05, "icp_max_iter": 100}
    return {**s, "seq": seq, "model": model, "box_source": {"name": "gt"},
            "box_source_description": "the labelled boxes",
            "weights": {"name": "w", "sha256": "0" * 64}, "provenance": provenance(cfg, ["harness", "registration"])}


def test_summary_md_puts_the_headline_first_and_counts_the_zeros(tmp_path):
    pairs = _pairs()
    s = _summary(pairs)
    write_registration_report(tmp_path, s, pick_examples(pairs, 3))
    md = (tmp_path / "summary.md").read_text()
    order = [md.index(h) for h in ("## Headline numbers", "**Pairs without an ICP correspondence.**",
                                   "## Pairs not registered", "## Warnings on registered pairs",
                                   "## Average errors (the paper's Table 4)")]
    assert order == sorted(order)
    assert md.index("Pairs: **12**, registered 10, not registered 2") < order[0]
    wc = s["statistics"]["with_correspondences"]
    row = (f"| Partial, with correspondences | 4 | 4 | {interval_text(wc['errors']['partial']['rot_err']['mean'])} | "
           f"{interval_text(wc['errors']['partial']['rot_err']['median'])} |")
    assert row in md
    assert ("Of the 10 registered pairs, 4 (partial) and 1 (complete) found no point within 0.05 m" in md
            and "4 partial and 1 complete pairs have a rotation error of exactly 0 deg (3 and 1 of them" in md
            and "leave out the 6 pairs without a correspondence on either input or with an unknown fitness" in md)
    # two notes that differ only in their frames are one reason; the warnings are grouped the same way
    assert "- 2 x not registered: fewer than 3 points in a crop\n" in md
    assert "- 4 x partial: no ICP correspondence within 0.05 m\n" in md
    assert "- 1 x complete: no ICP correspondence within 0.05 m\n" in md
    # Table 4: pairs, the count columns, then the rows with correspondences
    assert "| Partial inputs | 1.7500 | 1.2500 | 0.3300 | 0.3250 | 10 | 4 | 4 |" in md
    assert "| Partial inputs, with correspondences | 3.2500 | 3.0000 | 0.2625 | 0.2250 | 4 | 0 | 0 |" in md
    assert json.loads((tmp_path / "summary.json").read_text())["statistics"]["with_correspondences"]["pairs"] == 4
    assert not list(tmp_path.glob(".*.tmp"))


def test_compare_report_counts_per_variant_and_groups_the_reasons(tmp_path):
    from kitti_io.provenance import provenance

    a = _summary(_pairs())
    other = [r if r[2] is None else (*r[:1], 0.5, *r[2:]) for r in ROWS]  # every pair with a correspondence
    b = _summary(_pairs(other), model="template")
    table = write_compare_report(tmp_path, [("gt", a), ("template-gt", b)], provenance({}, ["harness"]))
    assert list(table["partial no correspondence"]) == [4, 0] and list(table["complete E_R exactly 0"]) == [1, 1]
    md = (tmp_path / "summary.md").read_text()
    head, corr = md.index("| variant | model |"), md.index("## Pairs without an ICP correspondence, per variant")
    unreg = md.index("## Pairs not registered, per variant")
    assert head < corr < unreg
    assert "| gt | 10 | 4 | 1 | 4 | 1 | 4 | 4 |" in md and "| template-gt | 10 | 0 | 1 | 4 | 1 | 9 | 5 |" in md
    assert md.count("- 2 x not registered: fewer than 3 points in a crop\n") == 2
    assert "**gt** (2 of 12 pairs, all in `gt/pairs.csv`)" in md
    s = json.loads((tmp_path / "summary.json").read_text())
    assert [r["partial no correspondence"] for r in s["table"]] == [4, 0]


def test_table4_has_the_count_columns_and_the_rows_without_them(tmp_path):
    from harness.reports.tables import registration_tables

    pairs = _pairs()
    reg, keep, h = _by_hand(pairs)
    t4, _ = registration_tables([("seq_x", pairs, None), ("old", _pairs(fitness=False), None)])
    r = t4.iloc[0]
    assert (r["partial no correspondence"], r["complete no correspondence"]) == (h["no_p"], h["no_c"])
    assert (r["partial E_R exactly 0"], r["complete E_R exactly 0"]) == (h["zero_p"], h["zero_c"])
    assert r["with corr.: pairs"] == keep.sum()
    assert r["with corr.: partial median rot (deg)"] == pytest.approx(np.median(reg["rot_err_partial"][keep]))
    assert r["partial median rot (deg)"] == pytest.approx(np.median(reg["rot_err_partial"]))  # kept as it was
    assert pd.isna(t4.iloc[1]["partial no correspondence"]) and t4.iloc[1]["partial E_R exactly 0"] == 4


def test_scan_to_model_rotation_not_estimated_by_hand():
    from harness.metrics.registration_stats import scan_to_model_statistics
    from harness.protocols.pair_task import S2M_COLUMNS
    from harness.reports.report import scan_to_model_lines

    rng = np.random.default_rng(0)
    n = 12
    na, nb = np.array([10, 150, 300, 20, 500, 90, 120, 400, 250, 30, 600, 101]), np.array(
        [200, 40, 310, 25, 450, 80, 130, 60, 260, 35, 620, 99])
    direction = np.array(["ab", "ba", "ab", "ba", "ab", "ab", "ba", "ab", "ba", "ab", "ba", "ba"])
    src = np.where(direction == "ba", nb, na)
    fixed = src < 100  # translation only: the start's zero yaw is kept, the error is the true rotation (0 here)
    rot_c = np.where(fixed, 0.0, rng.uniform(0.1, 2.0, n))
    rot_4 = np.where(na < 100, 0.0, rng.uniform(0.1, 2.0, n))
    rows = pd.DataFrame({c: NAN for c in PAIR_COLUMNS + S2M_COLUMNS}, index=range(n))
    rows = rows.assign(track_id=np.arange(n) % 4, frame_a=np.arange(n), frame_b=np.arange(n) + 1, n_points_a=na,
                       n_points_b=nb, rot_err_partial=1.0, trans_err_partial=0.2, rot_err_complete=rot_c,
                       trans_err_complete=0.1, rot_err_partial_4dof=rot_4, trans_err_partial_4dof=0.3,
                       rot_err_s2m_ab=rot_c, trans_err_s2m_ab=0.1, rot_err_s2m_ba=rot_c, trans_err_s2m_ba=0.1,
                       direction_s2m_best=direction, note="")
    ne = scan_to_model_statistics(rows, 100)["rotation_not_estimated"]
    both = ~fixed & (na >= 100)
    assert (ne["kept"], ne["partial_4dof"]) == (int(fixed.sum()), int((na < 100).sum())) == (6, 4)
    assert ne["zero_rotation"] == {"kept": 6, "partial_4dof": 4}
    assert ne["estimated_in_both"]["pairs"] == both.sum() == 6
    assert ne["estimated_in_both"]["kept"]["rot_err"]["mean"]["estimate"] == pytest.approx(rot_c[both].mean())
    md = "\n".join(scan_to_model_lines(scan_to_model_statistics(rows, 100)))
    assert "| kept direction, rotation estimated |" in md and "6 pairs in the kept direction and 4 for" in md


# ------------------------------------------------------------------------------------------------ figures


def _box():
    return SimpleNamespace(center=np.array([10.0, 2.0, -1.0]), rotation=np.eye(3))


def _example(title, er_p, fit_p=0.5):
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(50, 3)) + [10.0, 2.0, -1.0]
    flip = np.diag([-1.0, -1.0, 1.0])
    R_p = flip if er_p > 90 else np.eye(3)
    return {"title": title, "box_b": _box(), "fitness": {"partial": fit_p, "complete": 0.7},
            "partial": (pts, pts, (R_p, np.zeros(3)), er_p, 51.665 if er_p > 90 else 0.1),
            "complete": (pts, pts, (np.eye(3), np.zeros(3)), 0.2, 0.07)}


def test_registration_examples_have_units_and_say_flipped(tmp_path):
    from harness.reports.figures import plot_registration_examples, registration_examples_figure

    exs = [_example("Example 1", 0.0, fit_p=0.0), _example("Example 2", 179.997)]
    fig = registration_examples_figure(exs)
    axes = np.array(fig.axes).reshape(2, 4)
    for ax in axes.ravel():
        assert ax.get_xlabel() == "x, along the car (m)" and ax.get_ylabel().endswith(" (m)")
    assert axes[0, 1].get_ylabel() == "z, up (m)" and axes[0, 0].get_ylabel() == "Example 1\ny, across (m)"
    titles = [[ax.get_title() for ax in row] for row in axes]
    assert titles[1][0] == "partial bird's-eye: flipped (E_R 180.0 deg)\nE_T 51.665 m (of the flip)"
    assert "no ICP correspondence" in titles[0][0] and "flipped" not in titles[0][0]
    assert not any("flipped" in t or "correspondence" in t for t in titles[0][2:] + titles[1][2:])
    assert "target box's frame" in fig.get_suptitle()
    import matplotlib.pyplot as plt

    plt.close(fig)
    path = plot_registration_examples(exs, tmp_path / "ex.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_error_distributions_have_units_and_count_the_zeros(tmp_path):
    import matplotlib.pyplot as plt

    from harness.reports.figures import error_distributions_figure, plot_error_distributions

    pairs = _pairs()
    fig = error_distributions_figure(pairs)
    ax = fig.axes
    assert [a.get_xlabel() for a in ax[:2]] == ["rotation error (deg)", "translation error (m)"]
    assert [a.get_ylabel() for a in ax[2:4]] == ["error (deg)", "error (m)"]
    labels = [t.get_text() for t in ax[0].get_legend().get_texts()]
    assert (labels[0].endswith("; 4 exact zeros in the first bin)")
            and labels[1].endswith("; 1 exact zeros in the first bin)"))
    assert "exact zeros" not in "".join(t.get_text() for t in ax[1].get_legend().get_texts())
    plt.close(fig)
    assert plot_error_distributions(pairs, tmp_path / "e.png").read_bytes()[:4] == b"\x89PNG"


def test_robustness_legend_hides_no_point(tmp_path):
    import matplotlib.pyplot as plt

    from harness.protocols.robustness import METRICS, plot_robustness
    from harness.reports.figures import robustness_figure

    ratios = ["0.25", "0.40", "0.60", "0.80"]
    rows = []
    for metric in METRICS:
        for k, model in enumerate(("pcn_cpu", "vpcnet_cpu", "topnet_cpu")):
            # values spread over the whole axis, corners included, where an in-axes legend would sit
            rows.append({"metric": metric, "model": model, "shapes": 3,
                         **dict(zip(ratios, [30.0 - 10 * k, 20.0, 12.0 + 5 * k, 5.0 + 12 * k]))})
    table = pd.DataFrame(rows)
    fig = robustness_figure(table, METRICS)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    legends = fig.legends + [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    assert (len(legends) == 1
            and [t.get_text() for t in legends[0].get_texts()] == ["pcn_cpu", "vpcnet_cpu", "topnet_cpu"])
    box = legends[0].get_window_extent(renderer)
    n_points = 0
    for ax in fig.axes:
        assert not box.overlaps(ax.get_window_extent(renderer))
        for line in ax.get_lines():
            xy = ax.transData.transform(line.get_xydata())
            n_points += len(xy)
            assert not any(box.contains(x, y) for x, y in xy)
    assert n_points == 2 * 3 * 4
    plt.close(fig)
    assert plot_robustness(table, tmp_path / "r.png").read_bytes()[:4] == b"\x89PNG"
