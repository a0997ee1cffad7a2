"""scripts/refiner_merge.py: the table of several weights under each refiner input, on hand-made scores."""

import pandas as pd
import pytest

from refiner_merge import METRICS, SETTINGS, file_label, merge_table


def _rows(model, values):
    """Per-partial rows of one model: shape seeds 0, 0, 1, 1 (two partials each), every metric = values."""
    return pd.DataFrame([{"model": model, "seed": i // 2, "partial": i, **{m: v for m in METRICS}}
                         for i, v in enumerate(values)])


def test_two_weights_get_ratios_to_the_reference_and_to_the_first_at_equal_setting():
    ref = [10.0, 10.0, 20.0, 20.0]
    labels, per = {}, [_rows("pcn", ref)]
    for k, name in enumerate(("thin_trained", "fps_trained")):
        for j, setting in enumerate(SETTINGS):
            label = labels[name, setting] = f"{name}: {setting}"
            per.append(_rows(label, [v * (1 + 0.1 * j) * (1 - 0.2 * k) for v in ref]))
    t = merge_table(pd.concat(per, ignore_index=True), "pcn", labels, "thin_trained").set_index("setting")
    assert list(t.index) == ["pcn", *labels.values()]
    assert t.loc["pcn", "cd_l1"] == 15.0 and t.loc["pcn", "partials"] == 4
    assert pd.isna(t.loc["pcn", "cd_l1 / reference"]) and pd.isna(t.loc["pcn", "cd_l1 / thin_trained"])
    # fps_trained under "thin" (j = 1): 0.8 x 1.1 of the reference, and 0.8 of thin_trained under "thin"
    row = t.loc["fps_trained: thin"]
    assert row["cd_l1"] == pytest.approx(15.0 * 1.1 * 0.8, abs=1e-3)
    assert float(row["cd_l1 / reference"].split(" ")[0]) == pytest.approx(0.88, abs=1e-3)
    assert float(row["emd / thin_trained"].split(" ")[0]) == pytest.approx(0.8, abs=1e-3)
    # the first weights get no ratio to themselves
    assert pd.isna(t.loc["thin_trained: fps", "cd_l1 / thin_trained"])
    assert float(t.loc["thin_trained: fps", "cd_l1 / reference"].split(" ")[0]) == pytest.approx(1.0, abs=1e-3)


def test_file_label_names_a_run_folder_for_weights_pt():
    assert file_label("results/training/candidates/vpcnet_fps_4k/weights.pt") == "vpcnet_fps_4k"
    assert file_label("vpcnet/weights/vpcnet_cpu.pt") == "vpcnet_cpu"
