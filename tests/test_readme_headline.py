"""The README's headline table quotes the committed results: every cell of its three rows equals the run's mean and
95% interval in results/tables/table4_registration.csv (the still baseline: the run's summary.json), to the two
decimals printed. A regenerated result that moves a number fails here until the README says it."""
import json
import re
from pathlib import Path

import pandas as pd
import pytest

REPO = Path(__file__).resolve().parents[1]
MODELS = ("template", "vpcnet", "pcn", "topnet", "3depn")  # the README's column order after still and partial
ROWS = {  # README row label -> table4 run of each model
    "tracking_0000, labelled": {m: "tracking_0000/" + ("gt" if m == "vpcnet" else f"{m}-gt") for m in MODELS},
    "tracking_0000, detected": {m: "tracking_0000/" + ("detected" if m == "vpcnet" else f"{m}-detected")
                                for m in MODELS},
    "sim_00 frames 0-49, detected": {m: f"sim_00/completed-{m}-detected" for m in MODELS},
}


def cell(mean, lo, hi) -> str:
    return f"{mean:.2f} [{lo:.2f}, {hi:.2f}]"


@pytest.mark.parametrize("label", list(ROWS))
def test_the_headline_row_is_the_committed_results(label):
    table = pd.read_csv(REPO / "results/tables/table4_registration.csv").set_index("run")
    line = next(x for x in (REPO / "README.md").read_text().splitlines() if x.startswith(f"| {label}"))
    cells = [c.strip() for c in line.strip("|").split("|")][1:]
    runs = ROWS[label]
    first = table.loc[runs["template"]]
    m = re.search(r"\((\d+) pairs, (\d+) tracks\)", line)
    if m:
        assert (int(m.group(1)), int(m.group(2))) == (first["registered"], first["tracks"])
    seq, folder = runs["template"].split("/")
    still = json.loads((REPO / "results" / seq / "registration" / folder / "summary.json").read_text())
    s = still["still"]["rot_err"]["still"]["mean"]
    k = "partial mean rot (deg)"
    want = [cell(s["estimate"], s["lo"], s["hi"]), cell(first[k], first[k + " CI lo"], first[k + " CI hi"])]
    k = "complete mean rot (deg)"
    want += [cell(table.loc[runs[mdl], k], table.loc[runs[mdl], k + " CI lo"], table.loc[runs[mdl], k + " CI hi"])
             for mdl in MODELS]
    assert cells == want


# docs/results.md's first table (section "What completion buys when no labelled box does the work"): row label ->
# (table4 run of each model, or None for an empty cell; the statistic; where the partial column comes from)
DETECTED = {m: "tracking_0000/" + ("detected" if m == "vpcnet" else f"{m}-detected") for m in MODELS}
RESULTS_ROWS = {
    "completed, Open3D (the paper's)": (DETECTED, "mean", "table"),
    "completed, median": (DETECTED, "median", "table"),
    "completed, small_gicp": ({m: f"tracking_0000/small_gicp-{m}-detected" if m in ("template", "vpcnet") else None
                               for m in MODELS}, "mean", "table"),
    "scan-to-model (partial: same solver)": ({m: f"tracking_0000/s2m-{m}-detected" for m in MODELS}, "mean",
                                             "partial_4dof"),
}


@pytest.mark.parametrize("label", list(RESULTS_ROWS))
def test_the_results_table_quotes_the_committed_results(label):
    """Each cell of the row equals table4's mean (or median) and interval; the still column (where filled) the run's
    summary.json; the scan-to-model partial column the partial crops under the same solver (its summary.json)."""
    table = pd.read_csv(REPO / "results/tables/table4_registration.csv").set_index("run")
    line = next(x for x in (REPO / "docs/results.md").read_text().splitlines() if x.startswith(f"| {label} |"))
    cells = [c.strip() for c in line.strip().strip("|").split("|")][1:]
    runs, stat, partial_from = RESULTS_ROWS[label]
    first = next(r for r in runs.values() if r)
    seq, folder = first.split("/")
    summary = json.loads((REPO / "results" / seq / "registration" / folder / "summary.json").read_text())
    if cells[0]:
        s = summary["still"]["rot_err"]["still"][stat]
        assert cells[0] == cell(s["estimate"], s["lo"], s["hi"])
    if partial_from == "table":
        k = f"partial {stat} rot (deg)"
        assert cells[1] == cell(table.loc[first, k], table.loc[first, k + " CI lo"], table.loc[first, k + " CI hi"])
    else:
        p = summary["scan_to_model"]["partial_4dof"]["rot_err"][stat]
        assert cells[1] == cell(p["estimate"], p["lo"], p["hi"])
    k = f"complete {stat} rot (deg)"
    want = [cell(table.loc[r, k], table.loc[r, k + " CI lo"], table.loc[r, k + " CI hi"]) if r else ""
            for r in (runs[m] for m in MODELS)]
    assert cells[2:] == want
