"""kitti-io commands: output files, resumption and one-line errors with exit code 2."""
import json

import numpy as np
import open3d as o3d
import pandas as pd
import pytest

from kitti_io.cli import main


def test_extract_tiny(tiny_tracking, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["extract", "--seq", "tracking_0003", "--kitti-root", str(tiny_tracking), "--out", str(out)]) == 0
    crops = pd.read_csv(out / "crops.csv")
    assert crops[["frame", "track_id", "num_points"]].values.tolist() == [[0, 7, 5], [1, 7, 3], [2, 7, 0]]
    # cx, cy, cz is the geometric centre: bottom (10, 2, -1.6) + h/2 = 0.75 up.
    np.testing.assert_allclose(crops.loc[0, ["cx", "cy", "cz", "l", "w", "h", "yaw"]].astype(float),
                               [10, 2, -0.85, 4, 2, 1.5, 0], atol=1e-9)
    # The empty crop keeps its row and gets no point file.
    assert sorted(p.name for p in (out / "crops").iterdir()) == ["000000_7.pcd", "000001_7.pcd"]
    pcd = o3d.io.read_point_cloud(str(out / "crops" / "000001_7.pcd"))
    np.testing.assert_allclose(np.asarray(pcd.points), [[10, 2, -1], [11.9, 2.9, -0.2], [8.1, 1.1, -1.55]], atol=1e-6)
    assert pd.read_csv(out / "pairs.csv").values.tolist() == [[7, 0, 1], [7, 1, 2]]
    # Van too, when asked.
    out2 = tmp_path / "out2"
    main(["extract", "--seq", "tracking_0003", "--kitti-root", str(tiny_tracking), "--classes", "Car,Van", "--out",
          str(out2)])
    assert sorted(pd.read_csv(out2 / "crops.csv")["type"]) == ["Car", "Car", "Car", "Van"]


def test_extract_resumes(tiny_tracking, tmp_path):
    out = tmp_path / "out"
    args = ["extract", "--seq", "tracking_0003", "--kitti-root", str(tiny_tracking), "--out", str(out)]
    assert main(args) == 0
    full = pd.read_csv(out / "crops.csv")
    # Simulate a run killed during frame 1: the log keeps frame 0 and a half-written line.
    log = (out / ".progress.jsonl").read_text().splitlines()
    (out / ".progress.jsonl").write_text(log[0] + "\n" + log[1][: len(log[1]) // 2])
    (out / "crops.csv").unlink()
    (out / "crops" / "000001_7.pcd").unlink()
    assert main(args) == 0
    pd.testing.assert_frame_equal(pd.read_csv(out / "crops.csv"), full)
    assert (out / "crops" / "000001_7.pcd").is_file()
    assert len((out / ".progress.jsonl").read_text().splitlines()) == 3
    # Other settings into the same folder are refused, not mixed.
    assert main(args[:-2] + ["--interval", "2", "--out", str(out)]) == 2


def _one_line_error(capsys, needle):
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err and needle in err, err
    return err


def test_errors_exit_2(tiny_tracking, tmp_path, capsys, monkeypatch):
    root = str(tiny_tracking)
    base = ["extract", "--kitti-root", root, "--out", str(tmp_path / "o")]
    assert main(base + ["--seq", "city_99"]) == 2
    _one_line_error(capsys, "valid: city_00..city_27")
    assert main(base + ["--seq", "tracking_0004"]) == 2
    _one_line_error(capsys, "tracking/training/velodyne/0004")
    assert main(base + ["--seq", "tracking_0003", "--frames", "1-5"]) == 2
    _one_line_error(capsys, "000003.bin: frames 3, 4, 5 requested but their scans are missing; scans present: 0-2")
    bad = tiny_tracking / "tracking/training/velodyne/0003/000001.bin"
    bad.write_bytes(bad.read_bytes()[:-4])
    assert main(base + ["--seq", "tracking_0003"]) == 2
    _one_line_error(capsys, "000001.bin: size")
    (tiny_tracking / "tracking/training/label_02/0003.txt").write_text("0 7 Car 0\n")
    assert main(["info", "--seq", "tracking_0003", "--kitti-root", root]) == 2
    _one_line_error(capsys, "label_02/0003.txt: line 1: 4 columns")
    monkeypatch.delenv("KITTI_ROOT", raising=False)
    assert main(["info", "--seq", "tracking_0003"]) == 2
    _one_line_error(capsys, "KITTI root not set")
    (tmp_path / "file").write_text("x")
    assert main(["extract", "--seq", "tracking_0003", "--kitti-root", root, "--out", str(tmp_path / "file")]) == 2


def test_debug_shows_traceback(tiny_tracking):
    from kitti_io.errors import DataError
    with pytest.raises(DataError):
        main(["info", "--seq", "city_99", "--kitti-root", str(tiny_tracking), "--debug"])


def test_real_extract_all_45_frames(kitti_sample, tmp_path, capsys):
    out = tmp_path / "x"
    assert main(["extract", "--seq", "tracking_0000", "--kitti-root", str(kitti_sample), "--out", str(out)]) == 0
    crops = pd.read_csv(out / "crops.csv")
    assert sorted(crops["frame"].unique()) == list(range(109, 154))
    # Count Car lines of frames 109-153 straight from the label text.
    lines = [ln.split() for ln in (kitti_sample / "tracking/training/label_02/0000.txt").read_text().splitlines()]
    cars = {(int(f[0]), int(f[1])) for f in lines if f[2] == "Car" and 109 <= int(f[0]) <= 153}
    assert set(zip(crops["frame"], crops["track_id"])) == cars
    pairs = pd.read_csv(out / "pairs.csv")
    assert len(pairs) == sum((f + 1, t) in cars for f, t in cars) == 234
    assert len(list((out / "crops").iterdir())) == int((crops["num_points"] > 0).sum())
    assert json.loads((out / "extract.json").read_text())["frames"] == [109, 153]


def test_real_info(kitti_sample, capsys):
    assert main(["info", "--seq", "tracking_0000", "--kitti-root", str(kitti_sample), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["frames_with_scans"] == 45 and res["tracks_by_class"]["Car"] == 9
    assert res["points_per_crop"]["Car"]["crops"] == 243
