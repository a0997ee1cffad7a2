"""``--box-source tracked``: the detected crops, each box moved by the box corrector, then turned by its track's
vote. Checked against boxes worked from the detected ones by hand (a corrector whose answer is known) and an
independent call of the vote."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from harness.inputs.box_sources import BoxSource, TrackedSource
from harness.inputs.crops import load_crops
from harness.inputs.track_heading import track_heading_quarters
from kitti_io.boxes import Box
from kitti_io.errors import DataError, SettingError
from kitti_io.provenance import file_sha256

FRAMES = [0, 1, 2, 3]
CHANGE = (0.1, 1.05, np.array([0.04, 0.0, -0.02]))  # dyaw (rad), length ratio, shift (canonical, box lengths)


@pytest.fixture
def stub(tmp_path, constant_corrector):
    path = tmp_path / "stub.pt"
    constant_corrector(path, CHANGE)
    return path


def moved_by_hand(b: Box) -> Box:
    """``b`` moved by CHANGE: turned by dyaw, sizes times the ratio, the centre moved along the box's own axes
    (canonical x is the length, canonical z the width to the left, in lengths of ``b``), bottom half the new
    height below the centre."""
    dyaw, s, (sx, sy, sz) = CHANGE
    c, sn = np.cos(b.yaw), np.sin(b.yaw)
    along, left, up = sx * b.l, sz * b.l, sy * b.l
    cx, cy = b.x + c * along - sn * left, b.y + sn * along + c * left
    cz = b.z + b.h / 2 + up
    return Box(cx, cy, cz - b.h * s / 2, b.l * s, b.w * s, b.h * s, b.yaw + dyaw)


def wrapped_deg(a) -> np.ndarray:
    return np.abs((np.degrees(np.asarray(a)) + 180.0) % 360.0 - 180.0)


def test_tracked_boxes_are_the_detected_boxes_corrected_then_voted_along_their_tracks(sim00_4_frames, stub,
                                                                                       one_torch_thread):
    from kitti_io.sequences import open_sequence

    drive = open_sequence("sim_00", sim00_4_frames)
    detected = load_crops(drive, FRAMES, box_source=BoxSource("detected"), progress=False)
    bs = BoxSource("tracked", corrector=str(stub), track_window=2)
    cs = load_crops(drive, FRAMES, box_source=bs, progress=False)
    assert sorted(cs.crops) == sorted(detected.crops) and len(cs.crops) >= 8
    for k, c in cs.crops.items():
        np.testing.assert_array_equal(c.points, detected.crops[k].points)  # the same crops as detected
    # Frame 1's detected boxes turned round first, so that its crops face against their tracks.
    for k, d in cs.detections.items():
        if k[0] == 1:
            cs.detections[k] = dataclasses.replace(d, box=dataclasses.replace(d.box, yaw=d.box.yaw + np.pi))
    keys = sorted(cs.crops)
    n = np.array([len(cs.crops[k].points) for k in keys])
    hand = [moved_by_hand(cs.detections[k].box) if m >= 10 else cs.detections[k].box for k, m in zip(keys, n)]
    q = track_heading_quarters([k[0] for k in keys], [k[1] for k in keys], [b.yaw for b in hand], n, 2)
    got = [cs.completion_box(k, bs) for k in keys]
    assert (q == 2).sum() >= 2 and (q == 0).sum() >= 2  # the vote turned some round and kept others
    for b, h, k in zip(got, hand, q):
        np.testing.assert_allclose([b.x, b.y, b.z, b.l, b.w, b.h], [h.x, h.y, h.z, h.l, h.w, h.h], atol=1e-9)
        assert wrapped_deg(b.yaw - h.yaw - k * np.pi / 2) < 1e-7
    assert all(k[0] != 1 or qq == 2 for k, qq in zip(keys, q) if len(cs.crops[k].points) >= 100)
    # the boxes are made once per crop set and settings
    assert len(cs.source_boxes) == 1 and cs.completion_box(keys[0], bs) is got[0]
    with pytest.raises(ValueError, match="tracked box source"):
        bs.completion_box(load_crops(drive, [0], progress=False), keys[0])


def test_the_settings_name_the_corrector_by_its_hash_and_are_checked(stub, tmp_path, constant_corrector):
    s = BoxSource("tracked", corrector=str(stub), track_window=7).settings()
    assert s["corrector"] == {"name": "stub", "sha256": file_sha256(stub)}
    assert s["track_window"] == 7 and s["min_points"] == 10 and s["detection"] == BoxSource("detected").settings()[
        "detection"]
    other = tmp_path / "other.pt"
    constant_corrector(other, (0.0, 1.0, np.zeros(3)))
    tags = {BoxSource("tracked", corrector=str(f)).cache_tag() for f in (stub, other)}
    assert len(tags) == 2
    assert "track_window" not in BoxSource("detected").settings()  # the other sources keep their settings
    text = TrackedSource.caveat(s)
    assert "stub" in text and file_sha256(stub)[:12] in text and "within 7 frames" in text
    assert TrackedSource.pose_caveat(s).startswith("The start boxes are already the corrector's")
    with pytest.raises(SettingError, match="track_window must be >= 1") as e:
        BoxSource("tracked", track_window=0)
    assert e.value.as_options() == "--track-window must be >= 1, got 0"
    with pytest.raises(DataError, match="missing.pt"):
        BoxSource("tracked", corrector=str(tmp_path / "missing.pt")).settings()


def test_the_corrector_skips_the_crops_the_pose_refinement_skips():
    from harness.completion.pose_refine import RefineParams
    from vpcnet.box_net import MIN_CORRECT_POINTS

    assert MIN_CORRECT_POINTS == RefineParams().min_align_points == 10


def test_compare_leaves_the_tracked_source_out():
    from harness.protocols.compare import compare_variants
    from harness.protocols.registration import RegistrationConfig

    labels = [label for label, _ in compare_variants(RegistrationConfig(model="pcn"))]
    assert labels == ["gt", "noisy", "estimated", "detected", "template-gt", "template-noisy", "template-estimated",
                      "template-detected"]


def test_a_registration_run_completes_in_the_tracked_boxes(sim00_4_frames, stub, tmp_path, one_torch_thread, capsys):
    """The command line end to end: the run's summary records the source and its corrector, and a bad window is a
    one-line error with exit code 2."""
    from harness.cli import main

    out = tmp_path / "run"
    common = ["registration", "--seq", "sim_00", "--kitti-root", str(sim00_4_frames), "--model", "template", "--frames",
              "0-3", "--box-source", "tracked", "--box-corrector", str(stub), "--no-figures", "--quiet"]
    assert main([*common, "--track-window", "3", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["box_source"]["name"] == "tracked" and summary["box_source"]["track_window"] == 3
    assert summary["box_source"]["corrector"]["sha256"] == file_sha256(stub)
    assert "corrected by the learned box corrector" in (out / "summary.md").read_text()
    capsys.readouterr()
    assert main([*common, "--track-window", "0", "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--track-window" in err[0]
