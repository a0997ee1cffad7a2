"""``harness export`` (issue 14, section 1): the crops in PCN's KITTI layout, as PoinTr and GRNet read them.

The readers are re-implemented here from their sources, independently of harness/protocols/export_pcn.py:
NormalizeObjectPose (yuxumin/PoinTr datasets/data_transforms.py, hzxie/GRNet utils/data_transforms.py,
after wentaoyuan/pcn test_kitti.py), the category-file walk of their KITTI loaders (PoinTr
datasets/KITTIDataset.py, GRNet utils/data_loaders.py KittiDataLoader) and PCN's tracklet reading
(wentaoyuan/pcn kitti_registration.py). Drives: a small hand-made tracking sequence (known boxes and
points), a two-frame simulated drive, and the real sample (skipped when absent).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from harness.cli import main
from harness.inputs.box_sources import BoxSource, estimate_box
from harness.inputs.crops import load_crops
from harness.protocols.export_pcn import (
    CATEGORY_FILE,
    EXPORT_COLUMNS,
    MANIFEST,
    SUMMARY,
    ExportConfig,
    bbox_text,
    read_bbox,
    run_export,
)
from harness.runs.run_context import RunContext
from kitti_io.boxes import Box
from kitti_io.canonical import from_canonical, to_canonical
from kitti_io.errors import DataError
from kitti_io.pointio import read_points
from kitti_io.sequences import open_sequence

from .conftest import VELO_TO_CAM_ROT, write_tracking_calib

SEQ, SEQ2 = "tracking_0006", "tracking_0007"
SWAP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])


# ------------------------------------------------------------------------------ the readers, re-implemented


def normalize_object_pose(ptcloud: np.ndarray, bbox: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """NormalizeObjectPose as PoinTr and GRNet apply it to (partial_cloud, bounding_box), step by step:
    centre at the corners' (min + max) / 2, turn by the heading of corner 3 minus corner 0, divide by
    the x extent from corner 0 to corner 3, swap y and z of the points. Works in the dtype given (the
    loaders cast both arrays to float32 first)."""
    bbox = bbox.copy()
    center = (bbox.min(0) + bbox.max(0)) / 2
    bbox -= center
    yaw = np.arctan2(bbox[3, 1] - bbox[0, 1], bbox[3, 0] - bbox[0, 0])
    rotation = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    bbox = np.dot(bbox, rotation)
    scale = bbox[3, 0] - bbox[0, 0]
    bbox /= scale
    ptcloud = np.dot(ptcloud - center, rotation) / scale
    ptcloud = np.dot(ptcloud, [[1, 0, 0], [0, 0, 1], [0, 1, 0]])
    return ptcloud, bbox


def loader_file_list(root: Path) -> list[dict]:
    """What the KITTI loaders build from the category file for the ``test`` subset."""
    cats = json.loads((root / CATEGORY_FILE).read_text())
    return [{"taxonomy_id": dc["taxonomy_id"], "model_id": s, "partial_cloud_path": str(root / "cars" / f"{s}.pcd"),
             "bounding_box_path": str(root / "bboxes" / f"{s}.txt")} for dc in cats for s in dc["test"]]


def read_pcd_open3d(path) -> np.ndarray:
    """PoinTr's IO._read_pcd: Open3D's reader."""
    import open3d

    return np.asarray(open3d.io.read_point_cloud(str(path)).points)


# ------------------------------------------------------------------------------ a hand-made tracking drive


def _label(frame: int, track: int, cls: str, box: Box) -> str:
    # velodyne (x, y, z) -> camera (-y, -z, x); rotation_y = -yaw - pi/2; dimensions h w l
    return (f"{frame} {track} {cls} 0 0 0.0 100 100 200 200 {box.h:.9f} {box.w:.9f} {box.l:.9f} "
            f"{-box.y:.9f} {-box.z:.9f} {box.x:.9f} {-box.yaw - np.pi / 2:.12f}")


def _inside(box: Box, n: int, rng) -> np.ndarray:
    local = rng.uniform(-0.45, 0.45, (n, 3)) * np.array([box.l, box.w, 0.0])
    local[:, 2] = rng.uniform(0.05, 0.95, n) * box.h
    local[:, 0] -= 0.2 * box.l * (local[:, 0] > 0)  # more of the near half: a partial, off-centre scan
    return local @ box.rotation.T + box.bottom


# (track, class, first box, points per frame 0..3): track 2's frame 1 is empty, track 1's frame 3 has
# 2 points (below --min-points 3), the Van is labelled in frames 0 and 1 only.
TRACKS = [(1, "Car", Box(12.0, 4.0, -1.7, 4.2, 1.8, 1.5, 0.7), [400, 300, 250, 2]),
          (2, "Car", Box(-9.0, -6.0, -1.8, 3.9, 1.7, 1.4, -2.4), [120, 0, 90, 60]),
          (3, "Van", Box(20.0, -8.0, -1.6, 5.0, 2.0, 2.1, 0.1), [80, 70, None, None])]


def _write_sequence(tr: Path, number: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    write_tracking_calib(tr / "calib" / f"{number:04d}.txt", np.eye(3), np.hstack([VELO_TO_CAM_ROT, np.zeros((3, 1))]))
    labels = []
    for f in range(4):
        scan = [np.array([[30.0, 0.0, 0.0], [5.0, -20.0, 1.0], [-3.0, 8.0, -1.5]])]
        for track, cls, box0, counts in TRACKS:
            if counts[f] is None:
                continue
            box = Box(box0.x + 0.8 * f, box0.y + 0.1 * f, box0.z, box0.l, box0.w, box0.h, box0.yaw + 0.02 * f)
            labels.append(_label(f, track, cls, box))
            scan.append(_inside(box, counts[f], rng))
        pts = np.vstack(scan)
        arr = np.hstack([pts, rng.uniform(0, 1, (len(pts), 1))]).astype(np.float32)
        p = tr / "velodyne" / f"{number:04d}" / f"{f:06d}.bin"
        p.parent.mkdir(parents=True, exist_ok=True)
        arr.tofile(p)
    (tr / "label_02").mkdir(parents=True, exist_ok=True)
    (tr / "label_02" / f"{number:04d}.txt").write_text("\n".join(labels) + "\n")


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("export") / "kitti"
    _write_sequence(root / "tracking" / "training", 6, seed=0)
    _write_sequence(root / "tracking" / "training", 7, seed=1)
    return root


@pytest.fixture(scope="module")
def drive(root):
    return open_sequence(SEQ, root)


def _export(drive, out, config=None, frames=None):
    return run_export(drive, RunContext(out, progress=False), config or ExportConfig(), frames=frames)


def _files(folder: Path) -> dict[str, tuple[bytes, int]]:
    """Every file under ``folder`` (the lock left out): relative path -> (bytes, mtime_ns)."""
    return {str(p.relative_to(folder)): (p.read_bytes(), p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name != ".lock"}


# ------------------------------------------------------------------------------ the box file


def test_a_hand_made_bbox_file_reads_back_to_its_box(tmp_path):
    """8 corners written by hand in PCN's order and np.savetxt's layout: a box with cos(yaw) = 0.8,
    sin(yaw) = 0.6 (yaw = atan2(3, 4)), bottom centre (10, 2, -1.6), l 5, w 2, h 1.5, whose corners
    are short decimals (corner 0 = bottom + R @ (-l/2, +w/2, 0) = (10 - 2.6, 2 - 0.7, -1.6))."""
    known = Box(10.0, 2.0, -1.6, 5.0, 2.0, 1.5, float(np.arctan2(3.0, 4.0)))
    hand = ("7.4 1.3 -1.6\n8.6 -0.3 -1.6\n12.6 2.7 -1.6\n11.4 4.3 -1.6\n"
            "7.4 1.3 -0.1\n8.6 -0.3 -0.1\n12.6 2.7 -0.1\n11.4 4.3 -0.1\n")
    path = tmp_path / "frame_0_car_0.txt"
    path.write_text(hand)
    back = read_bbox(path)
    np.testing.assert_allclose(back.as_array(), known.as_array(), rtol=0, atol=1e-12)
    # the readers' own computation on the same file: centre, heading, scale, and the unit box it leaves
    bbox = np.loadtxt(path)
    pts, unit = normalize_object_pose(np.array([[10.0, 2.0, -0.85], [10.0 + 0.4, 2.0 + 0.3, -0.85]]), bbox)
    np.testing.assert_allclose(pts, [[0.0, 0.0, 0.0], [0.5 / 5 * 1.0, 0.0, 0.0]], atol=1e-12)  # 0.5 m ahead
    np.testing.assert_allclose(unit[0], [-0.5, 1.0 / 5, -0.75 / 5], atol=1e-12)
    np.testing.assert_allclose(unit[6], [0.5, -1.0 / 5, 0.75 / 5], atol=1e-12)
    # what the exporter writes for that box holds the same corners (to the last bits of the decimals)
    np.testing.assert_allclose(np.loadtxt(bbox_text(known).splitlines()), bbox, rtol=0, atol=1e-12)


def test_the_box_file_is_np_savetxt_of_the_corners_byte_for_byte():
    """An axis-aligned box, whose corners are exact, written out by hand in np.savetxt's default %.18e."""
    box = Box(1.0, 2.0, -1.5, 4.0, 2.0, 1.5, 0.0)
    e = "{:.18e}".format
    corners = [(-1, 3, -1.5), (-1, 1, -1.5), (3, 1, -1.5), (3, 3, -1.5), (-1, 3, 0), (-1, 1, 0), (3, 1, 0), (3, 3, 0)]
    hand = "".join(f"{e(x)} {e(y)} {e(z)}\n" for x, y, z in corners)
    assert hand.startswith("-1.000000000000000000e+00 3.000000000000000000e+00 -1.500000000000000000e+00\n")
    assert bbox_text(box) == hand
    import io

    buf = io.StringIO()
    np.savetxt(buf, np.array(corners, dtype=float))
    assert buf.getvalue() == hand


# ------------------------------------------------------------------------------ normalised = canonical


def _check_normalised_equals_canonical(drive, out: Path, config: ExportConfig, frames=None) -> int:
    """For every exported crop: NormalizeObjectPose of its files (read as the loaders read them) equals
    the harness's canonical crop in the box of ``config.box_source``; returns the number of crops checked."""
    cs = load_crops(drive, frames, config.classes, progress=False, box_source=config.box_source)
    table = pd.read_csv(out / "crops.csv")
    worst32 = 0.0
    for sample in loader_file_list(out):
        row = table.set_index("id").loc[sample["model_id"]]
        key = (int(row.frame), int(row.track_id))
        harness_canon = to_canonical(cs.crops[key].points, cs.completion_box(key, config.box_source))
        cloud, bbox = read_pcd_open3d(sample["partial_cloud_path"]), np.loadtxt(sample["bounding_box_path"])
        mine, _ = normalize_object_pose(cloud, bbox)  # float64: the same to rounding (5e-16 on the real sample)
        np.testing.assert_allclose(mine, harness_canon, rtol=0, atol=1e-12)
        ours, _ = normalize_object_pose(cloud.astype(np.float32), bbox.astype(np.float32))  # as the loaders
        worst32 = max(worst32, float(np.abs(ours - harness_canon).max()))
        # crops.csv's transform columns are the same map, and invert it
        c = np.array([row.cx, row.cy, row.cz])
        R = np.array([[np.cos(row.yaw), -np.sin(row.yaw), 0], [np.sin(row.yaw), np.cos(row.yaw), 0], [0, 0, 1]])
        q = (cloud - c) @ R / row.scale @ SWAP
        np.testing.assert_allclose(q, harness_canon, rtol=0, atol=1e-9)
        box = Box(row.x, row.y, row.z, row.l, row.w, row.h, row.yaw)
        np.testing.assert_allclose(from_canonical(q, box), cloud, rtol=0, atol=1e-9)
    assert worst32 < 5e-6, worst32  # the loaders' float32 arithmetic: 4.5e-7 car lengths on the real sample
    return len(table)


@pytest.mark.parametrize("source", ["gt", "noisy", "estimated"])
def test_normalize_object_pose_of_the_files_is_the_harness_canonical_crop(drive, tmp_path, source):
    config = ExportConfig(box_source=BoxSource(source, sigma_xy=0.3, sigma_yaw_deg=8.0, seed=4))
    _export(drive, tmp_path / "x", config)
    assert _check_normalised_equals_canonical(drive, tmp_path / "x", config) == 7  # 8 Car crops, one empty


def test_the_box_of_the_box_source_is_the_one_written(drive, tmp_path):
    """bboxes/ holds the completion box of the chosen source: with ``estimated``, the box fitted to the
    points (labelled sizes, the pose from the points), not the labelled box."""
    est = ExportConfig(box_source=BoxSource("estimated"))
    res = _export(drive, tmp_path / "est", est)
    gt = _export(drive, tmp_path / "gt")
    cs = load_crops(drive, progress=False)
    for row in res.table.itertuples(index=False):
        c = cs.crops[(row.frame, row.track_id)]
        expect = estimate_box(c.points, c.box)  # the fit, called here directly
        np.testing.assert_allclose(read_bbox(tmp_path / "est" / "bboxes" / f"{row.id}.txt").as_array(),
                                   expect.as_array(), rtol=0, atol=1e-9)
        np.testing.assert_allclose(read_bbox(tmp_path / "gt" / "bboxes" / f"{row.id}.txt").as_array(),
                                   c.box.as_array(), rtol=0, atol=1e-9)
        assert np.hypot(expect.x - c.box.x, expect.y - c.box.y) > 0.05  # the points cover part of the car
    assert len(gt.table) == len(res.table) == 7


# ------------------------------------------------------------------------------ the layout


def _check_layout(drive, out: Path, res, config: ExportConfig, frames=None) -> None:
    """One car and one box file per crop with at least min_points points, crops.csv row by row against
    load_crops, the points to float32, the category file, the tracklet files."""
    cs = load_crops(drive, frames, config.classes, progress=False, box_source=config.box_source)
    keep = sorted(k for k, c in cs.crops.items() if len(c.points) >= config.min_points)
    name = {"Car": "car"}
    ids = [f"frame_{f}_{name.get(cs.crops[(f, t)].type, cs.crops[(f, t)].type.lower())}_{t}" for f, t in keep]
    assert sorted(p.stem for p in (out / "cars").iterdir()) == sorted(ids)
    assert sorted(p.stem for p in (out / "bboxes").iterdir()) == sorted(ids)
    table = pd.read_csv(out / "crops.csv")
    assert list(table.columns) == EXPORT_COLUMNS
    assert list(table["id"]) == ids  # frame, then track order
    for row, key in zip(table.to_dict("records"), keep):
        c = cs.crops[key]
        box = cs.completion_box(key, config.box_source)
        assert [row[k] for k in ("seq", "frame", "track_id", "class", "n_points")] == \
            [drive.name, c.frame, c.track_id, c.type, len(c.points)]
        np.testing.assert_array_equal([row[k] for k in ("x", "y", "z", "l", "w", "h", "yaw")], box.as_array())
        np.testing.assert_array_equal([row[k] for k in ("cx", "cy", "cz", "scale")], [*box.center, box.l])
        import hashlib

        xyz = c.points[:, :3].astype("<f4")
        xyz[xyz == 0] = 0.0  # the digest counts -0.0 as 0.0
        assert row["crop_sha256"] == hashlib.sha256(xyz.tobytes()).hexdigest()[:40]
        pcd = out / "cars" / f"{row['id']}.pcd"
        np.testing.assert_array_equal(read_points(pcd), c.points[:, :3].astype(np.float64))  # float32 exact
        np.testing.assert_array_equal(read_pcd_open3d(pcd), c.points[:, :3].astype(np.float64))
        assert pcd.read_bytes().split(b"DATA ")[1].startswith(b"binary\n")
    cats = json.loads((out / CATEGORY_FILE).read_text())
    assert [set(dc) for dc in cats] == [{"taxonomy_id", "taxonomy_name", "test", "train", "val"}] * len(config.classes)
    assert [dc["taxonomy_name"] for dc in cats] == list(config.classes)
    for dc, cls in zip(cats, config.classes):
        assert dc["test"] == [i for i, k in zip(ids, keep) if cs.crops[k].type == cls]
    assert sorted(s["model_id"] for s in loader_file_list(out)) == sorted(ids)
    assert all(dc["train"] == [] and dc["val"] == [] for dc in cats)
    # tracklets: one file per track with an exported crop, its ids in frame order (PCN's reader takes
    # the frame as id.split('_')[1])
    tracks = sorted({t for _, t in keep})
    assert sorted(p.name for p in (out / "tracklets").iterdir()) == sorted(f"tracklet_{t}.txt" for t in tracks)
    for t in tracks:
        lines = (out / "tracklets" / f"tracklet_{t}.txt").read_text().splitlines()
        assert lines == [i for i, (f, tt) in zip(ids, keep) if tt == t]
        frames_read = [int(i.split("_")[1]) for i in lines]
        assert frames_read == sorted(frames_read) and len(set(frames_read)) == len(frames_read)
    summary = json.loads((out / SUMMARY).read_text())
    assert summary["exported"] == len(ids) == len(res.table)
    assert summary["left_out"] == len(cs.crops) - len(keep) and summary["crops"] == len(cs.crops)
    assert summary["tracks"] == len(tracks) and summary["min_points"] == config.min_points
    assert summary["box_source"] == config.box_source.settings()
    assert {"command", "date", "git_commit", "versions"} <= set(summary["provenance"])


def test_the_layout_of_a_hand_made_drive(drive, tmp_path):
    config = ExportConfig(classes=("Car", "Van"), min_points=3)
    res = _export(drive, tmp_path / "x", config)
    _check_layout(drive, tmp_path / "x", res, config)
    # the known counts: 8 Car crops and 2 Van crops; track 2's frame 1 empty, track 1's frame 3 two points
    assert (res.summary["crops"], res.summary["exported"], res.summary["left_out"]) == (10, 8, 2)
    assert res.summary["left_out_by_class"] == {"Car": 2, "Van": 0}
    assert res.summary["exported_by_class"] == {"Car": 6, "Van": 2}
    assert (tmp_path / "x" / "tracklets" / "tracklet_2.txt").read_text() == \
        "frame_0_car_2\nframe_2_car_2\nframe_3_car_2\n"
    assert (tmp_path / "x" / "tracklets" / "tracklet_3.txt").read_text() == "frame_0_van_3\nframe_1_van_3\n"
    assert json.loads((tmp_path / "x" / CATEGORY_FILE).read_text())[1]["test"] == ["frame_0_van_3", "frame_1_van_3"]
    assert pd.read_csv(tmp_path / "x" / "crops.csv").set_index("id").loc["frame_0_car_1", "n_points"] == 400


@pytest.fixture(scope="module")
def sim_drive(tmp_path_factory):
    """A two-frame simulated drive (ray-cast HDL-64E scans of procedural cars)."""
    from kitti_io.sim.drive import simulate_drive

    root = tmp_path_factory.mktemp("simexport")
    simulate_drive(root, 9, frames=2, seed=3, progress=False)
    return open_sequence("sim_09", root)


def test_the_layout_and_the_canonical_frame_on_a_simulated_drive(sim_drive, tmp_path):
    config = ExportConfig(box_source=BoxSource("estimated"))
    res = _export(sim_drive, tmp_path / "x", config)
    _check_layout(sim_drive, tmp_path / "x", res, config)
    assert res.summary["exported"] >= 5 and res.summary["tracks"] >= 3
    assert _check_normalised_equals_canonical(sim_drive, tmp_path / "x", config) == res.summary["exported"]


@pytest.mark.parametrize("source", ["gt", "estimated"])
def test_the_layout_and_the_canonical_frame_on_the_real_sample(kitti_sample, tmp_path, source):
    drive = open_sequence("tracking_0000", kitti_sample)
    frames = list(range(109, 119))
    config = ExportConfig(box_source=BoxSource(source))
    res = _export(drive, tmp_path / "x", config, frames=frames)
    _check_layout(drive, tmp_path / "x", res, config, frames)
    assert _check_normalised_equals_canonical(drive, tmp_path / "x", config, frames) == res.summary["exported"] > 10


def test_an_outside_method_s_normalised_output_comes_back_through_files_dir(drive, tmp_path):
    """The whole loop: export, an outside method's output in its normalised frame (here the normalised
    input itself, as NormalizeObjectPose makes it from the files) saved as <id>.npy beside the export,
    read back by ``--model files:DIR`` (harness.completion.methods.FilesMethod) for the harness's crops."""
    from harness.completion.methods import FilesMethod

    config = ExportConfig(box_source=BoxSource("estimated"))
    _export(drive, tmp_path / "x", config)
    (tmp_path / "x" / "outside").mkdir()
    for s in loader_file_list(tmp_path / "x"):
        q, _ = normalize_object_pose(read_pcd_open3d(s["partial_cloud_path"]), np.loadtxt(s["bounding_box_path"]))
        np.save(tmp_path / "x" / "outside" / f"{s['model_id']}.npy", q)
    cs = load_crops(drive, progress=False, box_source=config.box_source)
    keys = [k for k in sorted(cs.crops) if len(cs.crops[k].points)]
    boxes = [cs.completion_box(k, config.box_source) for k in keys]
    clouds = [to_canonical(cs.crops[k].points, b) for k, b in zip(keys, boxes)]
    back = FilesMethod(tmp_path / "x" / "outside").complete_crops([(cs.crops[k].points, b)
                                                                   for k, b in zip(keys, boxes)])
    assert len(back) == len(clouds) == 7
    for q, c in zip(back, clouds):
        np.testing.assert_allclose(q, c, rtol=0, atol=1e-12)


# ------------------------------------------------------------------------------ re-runs and refusals


def test_a_rerun_rewrites_nothing_and_an_interrupted_one_is_finished(drive, tmp_path):
    out = tmp_path / "x"
    first = _export(drive, out)
    before = _files(out)
    assert len(first.written) == 2 * 7 + 2 + 3  # cars, bboxes, two tracklets, KITTI.json, crops.csv, export.json
    again = _export(drive, out)
    assert again.written == [] and _files(out) == before  # same bytes, not even touched
    assert again.summary == json.loads((out / SUMMARY).read_text()) == first.summary
    # a killed run: a car file and export.json missing, a box file cut off, a temporary left behind
    (out / "cars" / "frame_2_car_1.pcd").unlink()
    (out / SUMMARY).unlink()
    (out / "bboxes" / "frame_0_car_2.txt").write_bytes(before["bboxes/frame_0_car_2.txt"][0][:40])
    (out / "cars" / f".frame_3_car_2.pcd.{os.getpid() + 1}.tmp").write_bytes(b"partial")
    done = _export(drive, out)
    assert sorted(done.written) == ["bboxes/frame_0_car_2.txt", "cars/frame_2_car_1.pcd", SUMMARY]
    after = _files(out)
    assert set(after) == set(before)
    assert all(after[k][0] == before[k][0] for k in before if k != SUMMARY)
    untouched = set(before) - {"bboxes/frame_0_car_2.txt", "cars/frame_2_car_1.pcd", SUMMARY}
    assert all(after[k][1] == before[k][1] for k in untouched)


def test_other_settings_are_refused_and_the_folder_kept(drive, tmp_path):
    out = tmp_path / "x"
    _export(drive, out)
    before = _files(out)
    for config, frames, changed in ((ExportConfig(min_points=3), None, "min_points"),
                                    (ExportConfig(box_source=BoxSource("noisy")), None, "box_source"),
                                    (ExportConfig(), [0, 1], "frames")):
        with pytest.raises(DataError, match=f"holds a run with other settings \\({changed}\\)"):
            _export(drive, out, config, frames=frames)
    assert _files(out) == before
    (tmp_path / "reg").mkdir()
    (tmp_path / "reg" / "registration.json").write_text("{}")
    with pytest.raises(DataError, match="holds a harness registration run, not harness export"):
        _export(drive, tmp_path / "reg")


def _cli(root, out, *extra, seq=SEQ):
    return main(["export", "--seq", seq, "--kitti-root", str(root), "--out", str(out), "--quiet", *extra])


def test_the_cli_writes_what_the_library_writes_and_reruns(root, drive, tmp_path, capsys):
    assert _cli(root, tmp_path / "cli", "--box-source", "noisy", "--noise-xy", "0.3", "--frames", "0-2") == 0
    printed = capsys.readouterr().out
    assert f"{SEQ}: 5 crops exported, 1 left out (fewer than 1 points), 2 tracks, boxes: noisy" in printed
    _export(drive, tmp_path / "lib", ExportConfig(box_source=BoxSource("noisy", sigma_xy=0.3)), frames=[0, 1, 2])
    cli, lib = _files(tmp_path / "cli"), _files(tmp_path / "lib")
    assert set(cli) == set(lib)
    assert all(cli[k][0] == lib[k][0] for k in cli if k != SUMMARY)
    assert _cli(root, tmp_path / "cli", "--box-source", "noisy", "--noise-xy", "0.3", "--frames", "0-2") == 0
    assert "0 files written" in capsys.readouterr().out
    assert _files(tmp_path / "cli") == cli
    assert _cli(root, tmp_path / "cli", "--frames", "0-2") == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "other settings (box_source)" in err and "\n" not in err


@pytest.mark.parametrize("extra, message", [
    (["--box-source", "lidar"],
     "error: unknown --box-source 'lidar'; choose one of gt, noisy, estimated, detected, tracked"),
    (["--frames", "2-9"], "frames 4, 5, 6, 7, 8, ... (6 in all) requested but their scans are missing; "
                          "scans present: 0-3"),
    (["--frames", "20-30"], "requested but their scans are missing"),
    (["--min-points", "0"], "error: --min-points must be an integer >= 1, got 0"),
    (["--classes", "Tram"], "no object of class Tram in tracking_0006"),
])
def test_bad_input_is_one_line_and_exit_2(root, tmp_path, capsys, extra, message):
    assert _cli(root, tmp_path / "o", *extra) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ") and message in err, err
    assert not (tmp_path / "o").exists()  # nothing left behind


def test_several_sequences_each_into_their_folder(root, tmp_path, capsys):
    out = tmp_path / "m"
    assert _cli(root, out, seq=f"{SEQ},{SEQ2}") == 0
    assert json.loads((out / "sequences.json").read_text()) == {"kind": "export", "sequences": [SEQ, SEQ2]}
    for seq in (SEQ, SEQ2):
        drive = open_sequence(seq, root)
        single = _export(drive, tmp_path / f"one_{seq}")
        assert (out / seq / "crops.csv").read_bytes() == (tmp_path / f"one_{seq}" / "crops.csv").read_bytes()
        assert json.loads((out / seq / MANIFEST).read_text())["seq"] == seq
        assert len(single.table) == 7
    summary = json.loads((out / SUMMARY).read_text())
    assert summary["exported"] == 14 and summary["per_sequence"][SEQ2]["exported"] == 7
    before = _files(out)
    assert _cli(root, out, seq=f"{SEQ},{SEQ2}") == 0 and _files(out) == before
    assert _cli(root, out) == 2  # one sequence into a folder of several
    assert "holds a harness export (several sequences) run" in capsys.readouterr().err
