"""The box sources as classes in a registry (issue 32 step 3): each source's settings, crops, boxes and texts come
from its class; no code outside harness/inputs/box_sources.py compares a box source's name."""
from __future__ import annotations

import ast
import dataclasses
import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from harness.inputs import box_sources
from harness.inputs.box_sources import BOX_SOURCES, SOURCES, BoxSource, is_labelled, source_class, source_of
from harness.inputs.detection import DetectionParams
from kitti_io.boxes import Box
from kitti_io.errors import SettingError

REPO = Path(__file__).resolve().parents[1]


def test_the_registry_holds_one_class_per_source_in_the_cli_order():
    assert BOX_SOURCES == ("gt", "noisy", "estimated", "detected", "tracked") == tuple(SOURCES)
    bs = box_sources
    assert [SOURCES[n] for n in BOX_SOURCES] == [bs.GtSource, bs.NoisySource, bs.EstimatedSource, bs.DetectedSource,
                                                 bs.TrackedSource]
    for name, cls in SOURCES.items():
        assert issubclass(cls, box_sources.Source) and cls.name == name and source_class(name) is cls
        assert isinstance(BoxSource(name).source, cls)
    assert [n for n, c in SOURCES.items() if c.labelled] == ["gt"]
    assert [n for n, c in SOURCES.items() if c.cuts_crops] == ["detected", "tracked"]
    with pytest.raises(SettingError, match="unknown name 'lidar'"):
        source_class("lidar")
    with pytest.raises(ValueError, match="registered already"):
        box_sources.register(box_sources.GtSource)


def test_box_source_keeps_its_settings_records_and_value_semantics():
    dp = DetectionParams(offset_m=0.5)
    bs = BoxSource("noisy", 0.3, 8.0, 4, True, dp)
    # the manifests' box_source: only the settings of the source, in this order (old run folders continue)
    assert json.dumps(bs.settings()) == '{"name": "noisy", "sigma_xy": 0.3, "sigma_yaw_deg": 8.0, "seed": 4}'
    assert BoxSource("gt").settings() == {"name": "gt"}
    assert list(BoxSource("estimated", heading_prior=True).settings().items()) == [("name", "estimated"),
                                                                                    ("heading_prior", True)]
    det = dataclasses.replace(bs, name="detected")
    assert list(det.settings()) == ["name", "heading_prior", "detection"]
    assert det.settings()["detection"] == dp.to_dict()
    assert det.labelled is False and det.cuts_crops is True and BoxSource().labelled is True
    assert pickle.loads(pickle.dumps(det)) == det and hash(det) == hash(dataclasses.replace(det))
    assert isinstance(det.source, box_sources.DetectedSource) and det.source.detection is dp


def test_each_source_makes_its_box_and_describes_itself():
    label = Box(10.0, 2.0, -1.0, 4.0, 1.7, 1.5, 0.3)
    pts = np.random.default_rng(0).normal(size=(80, 4)) * [1.5, 0.6, 0.4, 0] + [10, 2, -1, 0]
    assert BoxSource("gt").box_for(pts, label, 3, 7) == label
    noisy = BoxSource("noisy", 0.2, 5.0, 1).box_for(pts, label, 3, 7)
    assert noisy == box_sources.noisy_box(label, 0.2, 5.0, np.random.default_rng([1, 3, 7]))
    assert BoxSource("estimated").box_for(pts, label, 3, 7) == box_sources.estimate_box(pts, label)
    for name in ("detected", "tracked"):
        with pytest.raises(ValueError, match="CropSet.completion_box"):
            BoxSource(name).box_for(pts, label, 3, 7)
    for name in BOX_SOURCES:
        bs = BoxSource(name)
        assert bs.describe() and SOURCES[name].caveat(bs.settings()).startswith("Completions were made in")


def test_recorded_settings_are_read_through_the_registry():
    assert is_labelled({"name": "gt"}) and not is_labelled({"name": "detected"})
    assert not is_labelled(None) and not is_labelled({}) and source_of({"name": "lidar"}) is None
    assert source_of(BoxSource("estimated").settings()) is box_sources.EstimatedSource
    assert box_sources.GtSource.pose_caveat({"name": "gt"})
    assert box_sources.NoisySource.pose_caveat({"name": "noisy"}) is None
    assert "heading prior" in box_sources.EstimatedSource.pose_caveat({"name": "estimated", "heading_prior": True})


def test_the_cli_lists_the_registry():
    text = box_sources.choices_text()
    assert text.startswith("gt, noisy, estimated, detected (crops and boxes from a detector")
    assert text.endswith(", or tracked (the detected crops, each box corrected by the learned box corrector and "
                         "turned where its track's vote says: a detector, a box refiner and a tracker, no label read)")


def _name_comparisons(tree: ast.AST) -> list[int]:
    """Lines comparing something with a box source's name (``== "detected"``, ``in ("gt", ...)``)."""
    def named(node) -> bool:
        if isinstance(node, ast.Constant):
            return node.value in BOX_SOURCES
        if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
            return any(named(e) for e in node.elts)
        return False

    return [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Compare)
            and any(named(x) for x in [n.left, *n.comparators])]


def test_no_box_source_name_is_compared_outside_the_registry():
    found = []
    for folder in ("harness", "bench", "scripts"):
        for f in sorted((REPO / folder).rglob("*.py")):
            if f == REPO / "harness" / "box_sources.py":
                continue
            found += [f"{f.relative_to(REPO)}:{line}" for line in _name_comparisons(ast.parse(f.read_text()))]
    assert found == []
