"""Do the simulated scans depend on the CPU? Ray casting and whole frames on other CPU models.

The simulated drives (kitti_io.sim) are made by Open3D's RaycastingScene (Embree) and numpy. Embree picks
its kernels by the CPU's instruction set at run time (the Open3D 0.20 wheel carries SSE2, AVX and AVX2
kernels; AVX2 uses fused multiply-add, the others do not), and numpy dispatches its math functions the
same way (AVX-512, AVX2, baseline). So a drive made on another CPU may differ. This script measures by
how much, by running the same work natively and under ``qemu-x86_64 -cpu MODEL`` (user-mode emulation
of another CPU model; Debian package qemu-user, optional: without it only the native run is made and
the script says so):

- ``cast``: the meshes and rays of the first frames of sim_00, made natively and saved, cast on each CPU:
  only Embree's kernel differs. Counted: rays whose hit/miss differs, rays that hit another triangle, the
  largest range difference of the rays that hit the same triangle.
- ``frame``: the first frames of a simulated drive made end to end on each CPU (street, meshes, rays,
  noise, dropout): Embree and numpy differ. Counted: points per frame, the largest point distance when
  the counts agree (row by row: the points are written in ray order) and the nearest-neighbour
  distances otherwise, and whether the labels (tracklet file) are byte-identical.

Open3D's wheel needs AVX (``-cpu Nehalem``, SSE4.2 only, stops on an illegal instruction), so the
models are SandyBridge (AVX, no FMA/AVX2: Embree's AVX kernels) and Haswell (AVX2 + FMA, like most
CPUs since 2013: Embree's AVX2 kernels, numpy's AVX2 paths). The native CPU is named in the report.

  python bench/raycast_cpus.py [--frames 2] [--models SandyBridge,Haswell] [--out results/bench/raycast_cpus.md]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SEED = 0


# ----------------------------------------------------------------------------------- worker modes


def dump(frames: int, out: Path) -> None:
    """Save the meshes and rays of the first ``frames`` frames of the sim_00 street (native)."""
    from kitti_io.sim.drive import RATE_HZ, _Fleet, frame_scene
    from kitti_io.sim.lidar_model import kitti_hdl64e
    from kitti_io.sim.street import make_street

    street = make_street(SEED, frames, RATE_HZ)
    fleet = _Fleet(street)
    lidar = kitti_hdl64e()
    arrays = {}
    for i in range(frames):
        scene, _ = frame_scene(street, i, fleet)
        T = street.ego_pose(i / RATE_HZ)
        d_world = lidar.directions.reshape(-1, 3) @ T[:3, :3].T
        rays = np.empty((len(d_world), 6), dtype=np.float32)
        rays[:, :3], rays[:, 3:] = T[:3, 3], d_world
        arrays[f"rays_{i}"] = rays
        arrays[f"nmesh_{i}"] = np.array(len(scene._vertices))
        for k, (v, f) in enumerate(zip(scene._vertices, scene._triangles)):
            arrays[f"v_{i}_{k}"], arrays[f"f_{i}_{k}"] = np.asarray(v, np.float32), np.asarray(f, np.uint32)
    np.savez(out, **arrays)


def cast(inp: Path, out: Path) -> None:
    """Cast the saved rays into the saved meshes on this CPU (kitti_io.sim.scene.Scene)."""
    from kitti_io.sim.scene import Scene

    data = np.load(inp)
    frames = sum(1 for k in data.files if k.startswith("rays_"))
    res = {}
    for i in range(frames):
        scene = Scene()
        for k in range(int(data[f"nmesh_{i}"])):
            scene.add_mesh(data[f"v_{i}_{k}"], data[f"f_{i}_{k}"], object_id=k)
        hits = scene.cast_rays(data[f"rays_{i}"])
        res[f"t_{i}"], res[f"mesh_{i}"], res[f"prim_{i}"] = hits.t, hits.mesh_id, hits.primitive_id
    np.savez(out, **res)


def frame(frames: int, out: Path) -> None:
    """Simulate the first ``frames`` frames of a drive of seed 0 on this CPU into ``out`` (a KITTI root)."""
    from kitti_io.sim.drive import simulate_drive

    simulate_drive(out, 0, frames=frames, seed=SEED, progress=False)


# --------------------------------------------------------------------------------------- comparing


def compare_cast(ref: Path, other: Path) -> dict:
    a, b = np.load(ref), np.load(other)
    frames = sum(1 for k in a.files if k.startswith("t_"))
    rays = hit_flip = other_tri = 0
    dt_max = 0.0
    for i in range(frames):
        ha, hb = a[f"mesh_{i}"] >= 0, b[f"mesh_{i}"] >= 0
        rays += len(ha)
        hit_flip += int(np.sum(ha != hb))
        both = ha & hb
        same = both & (a[f"mesh_{i}"] == b[f"mesh_{i}"]) & (a[f"prim_{i}"] == b[f"prim_{i}"])
        other_tri += int(np.sum(both & ~same))
        if same.any():
            dt_max = max(dt_max, float(np.max(np.abs(a[f"t_{i}"][same].astype(np.float64) - b[f"t_{i}"][same]))))
    return {"rays": rays, "hit_differs": hit_flip, "other_triangle": other_tri, "max_range_diff_m": dt_max}


def _bins(root: Path) -> list[Path]:
    return sorted(root.glob("**/*_sync/velodyne_points/data/*.bin"))


def compare_frames(ref: Path, other: Path) -> dict:
    from scipy.spatial import cKDTree

    rows = []
    for pa, pb in zip(_bins(ref), _bins(other)):
        a = np.fromfile(pa, np.float32).reshape(-1, 4)
        b = np.fromfile(pb, np.float32).reshape(-1, 4)
        row = {"frame": pa.stem, "points": len(a), "points_other": len(b),
               "bytes_equal": pa.read_bytes() == pb.read_bytes()}
        if len(a) == len(b):
            row["max_point_diff_m"] = float(np.max(np.linalg.norm(a[:, :3].astype(np.float64) - b[:, :3], axis=1)))
        d, _ = cKDTree(b[:, :3]).query(a[:, :3])
        row["nn_p99_m"], row["nn_max_m"] = float(np.percentile(d, 99)), float(d.max())
        row["points_nn_over_1cm"] = int(np.sum(d > 0.01))
        rows.append(row)
    xa = sorted(ref.glob("**/*_sync/tracklet_labels.xml"))
    xb = sorted(other.glob("**/*_sync/tracklet_labels.xml"))
    if not (_bins(ref) and xa):
        raise SystemExit(f"no simulated frames under {ref}: the layout of kitti_io.sim changed")
    labels_equal = bool(xa and xb and xa[0].read_bytes() == xb[0].read_bytes())
    return {"frames": rows, "labels_equal": labels_equal}


# ------------------------------------------------------------------------------------ what it does


def sensitivity(amp: float, frames: int = 10, seed: int = 0) -> dict:
    """What a difference of that size does to registration: the partial crops of sim_00's first ``frames``
    frames moved by uniform noise in [-amp, amp] m per coordinate (then rounded to float32, as a scan is),
    each adjacent pair registered before and after with the harness's ICP (harness.protocols.pair_task.register_pair);
    the changes of the partial rotation and translation errors."""
    from harness.inputs.crops import load_crops
    from harness.metrics.rotations import gt_motion
    from harness.protocols.pair_task import register_pair
    from kitti_io.sequences import open_sequence
    from kitti_io.sim import ensure_sim_drive

    cs = load_crops(open_sequence("sim_00", None, make_sim=ensure_sim_drive), list(range(frames)), ("Car",), 1, False)
    rng = np.random.default_rng(seed)
    d_rot, d_tr = [], []
    for r in cs.pairs.itertuples():
        a, b = cs.crops[(r.frame_a, r.track_id)], cs.crops[(r.frame_b, r.track_id)]
        if min(len(a.points), len(b.points)) < 3:
            continue
        R, t = gt_motion(a.box, b.box)
        pa, pb = a.points[:, :3].astype(np.float64), b.points[:, :3].astype(np.float64)
        qa, qb = ((p + rng.uniform(-amp, amp, p.shape)).astype(np.float32).astype(np.float64) for p in (pa, pb))
        base, moved = register_pair(pa, pb, pa, pb, R, t), register_pair(qa, qb, qa, qb, R, t)
        d_rot.append(abs(base["rot_err_partial"] - moved["rot_err_partial"]))
        d_tr.append(abs(base["trans_err_partial"] - moved["trans_err_partial"]))
    d_rot, d_tr = np.array(d_rot), np.array(d_tr)
    return {"amp_m": amp, "frames": frames, "pairs": int(len(d_rot)),
            "changed": int(np.sum((d_rot > 1e-3) | (d_tr > 1e-4))), "flipped": int(np.sum(d_rot > 90)),
            "rot_median": float(np.median(d_rot)), "rot_max": float(d_rot.max()),
            "trans_median": float(np.median(d_tr)), "trans_max": float(d_tr.max())}


# ------------------------------------------------------------------------------------------ driver


def _worker_cmd(model: str | None, *args: str) -> list[str]:
    py = [sys.executable, str(Path(__file__).resolve()), "--worker", *args]
    return py if model is None else ["qemu-x86_64", "-cpu", model, *py]


def _run(model: str | None, *args: str) -> float:
    t0 = time.perf_counter()
    subprocess.run(_worker_cmd(model, *args), check=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    return time.perf_counter() - t0


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                flags = Path("/proc/cpuinfo").read_text()
                isa = ("AVX-512" if "avx512f" in flags else "AVX2" if "avx2" in flags
                       else "AVX" if " avx " in flags else "SSE")
                return f"{line.split(':', 1)[1].strip()} ({isa})"
    except OSError:
        pass
    return platform.processor() or "unknown"


def measure(frames: int, models: list[str], work: Path) -> dict:
    """Every model's cast and frame comparison against the native run."""
    dump(frames, work / "scene.npz")
    seconds = {"native": {"cast": _run(None, "cast", str(work / "scene.npz"), str(work / "cast_native.npz")),
                          "frame": _run(None, "frame", str(frames), str(work / "frame_native"))}}
    out = {"native_cpu": _cpu_name(), "frames": frames, "models": {}, "seconds": seconds}

    def emulated(m):  # one model's runs; the models run side by side (each emulation is one thread)
        return m, {"cast": _run(m, "cast", str(work / "scene.npz"), str(work / f"cast_{m}.npz")),
                   "frame": _run(m, "frame", str(frames), str(work / f"frame_{m}"))}

    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max(1, len(models))) as pool:
        for m, sec in pool.map(emulated, models):
            seconds[m] = sec
            out["models"][m] = {"cast": compare_cast(work / "cast_native.npz", work / f"cast_{m}.npz"),
                                "frame": compare_frames(work / "frame_native", work / f"frame_{m}")}
    diffs = [f.get("max_point_diff_m", 0.0) for r in out["models"].values() for f in r["frame"]["frames"]]
    out["sensitivity"] = sensitivity(max(diffs, default=0.0) or 1.6e-5)
    return out


def report(res: dict, argv: list[str]) -> str:
    from kitti_io.provenance import provenance, provenance_markdown

    lines = ["# Simulated scans on other CPUs (bench/raycast_cpus.py)", "",
             f"Native CPU: {res['native_cpu']}. Other CPUs: `qemu-x86_64 -cpu MODEL` user-mode emulation. "
             f"Work: the first {res['frames']} frames of a seed-0 simulated drive (HDL-64E, "
             f"{next(iter(res['models'].values()))['cast']['rays'] // res['frames'] if res['models'] else '?'} rays "
             "per frame).", ""]
    if not res["models"]:
        lines += ["qemu-x86_64 was not found: only the native run was made, nothing compared.", ""]
    lines += ["## Ray casting: the same meshes and rays", "",
              "| CPU model | rays | hit/miss differs | another triangle | largest range difference (same triangle) |",
              "|---|---|---|---|---|"]
    for m, r in res["models"].items():
        c = r["cast"]
        lines.append(f"| {m} | {c['rays']} | {c['hit_differs']} | {c['other_triangle']} | "
                     f"{c['max_range_diff_m']:.3g} m |")
    lines += ["", "## Whole frames: street, meshes, rays, noise and dropout made on that CPU", "",
              "| CPU model | frame | points (native / model) | files identical | largest point difference | "
              "NN distance p99 / max | points with NN > 1 cm |", "|---|---|---|---|---|---|---|"]
    for m, r in res["models"].items():
        for f in r["frame"]["frames"]:
            diff = f"{f['max_point_diff_m']:.3g} m" if "max_point_diff_m" in f else "counts differ"
            lines.append(f"| {m} | {f['frame']} | {f['points']} / {f['points_other']} | {f['bytes_equal']} | {diff} | "
                         f"{f['nn_p99_m']:.3g} / {f['nn_max_m']:.3g} m | {f['points_nn_over_1cm']} |")
        lines.append(f"| {m} | labels | | tracklet_labels.xml identical: {r['frame']['labels_equal']} | | | |")
    sv = res.get("sensitivity")
    if sv:
        lines += ["", "## What a difference of that size does to registration", "",
                  f"The partial crops of sim_00's first {sv['frames']} frames moved by up to {sv['amp_m']:.3g} m per "
                  "coordinate (the largest point difference above), each adjacent pair registered before and after "
                  f"with the harness's ICP: {sv['changed']} of {sv['pairs']} pairs change by more than 1e-3 deg or "
                  f"1e-4 m, {sv['flipped']} by more than 90 deg (largest {sv['rot_max']:.3g} deg, "
                  f"{sv['trans_max']:.3g} m; "
                  f"median {sv['rot_median']:.2g} deg, {sv['trans_median']:.2g} m). ICP on partial crops is chaotic "
                  "for some pairs, so per-pair numbers of a simulated drive reproduce on the same kind of CPU only; "
                  "tests/test_demo_reproduces.py compares them only when the drive's frames are the committed ones."]
    lines += ["", "Seconds per run (emulation is slow; these are not timings of the simulator): "
              + "; ".join(f"{k}: cast {v['cast']:.1f}, frame {v['frame']:.1f}" for k, v in res["seconds"].items()), ""]
    lines += [provenance_markdown(provenance({"frames": res["frames"], "models": list(res["models"])}, argv))]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--worker":
        mode, a, b = argv[1:4]
        {"cast": lambda: cast(Path(a), Path(b)), "frame": lambda: frame(int(a), Path(b))}[mode]()
        return 0
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--frames", type=int, default=2, help="frames of the drive (default %(default)s)")
    p.add_argument("--models", default="SandyBridge,Haswell", help="qemu CPU models (default %(default)s)")
    p.add_argument("--out", default=str(ROOT / "results" / "bench" / "raycast_cpus.md"))
    p.add_argument("--keep", default=None, help="work in this folder and keep it (default: a temporary folder)")
    p.add_argument("--json", default=None, help="also write the numbers as JSON here (default: OUT with .json)")
    args = p.parse_args(argv)
    models = [m for m in args.models.split(",") if m] if shutil.which("qemu-x86_64") else []
    if args.keep:
        Path(args.keep).mkdir(parents=True, exist_ok=True)
        res = measure(args.frames, models, Path(args.keep))
    else:
        with tempfile.TemporaryDirectory() as tmp:
            res = measure(args.frames, models, Path(tmp))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(report(res, ["bench/raycast_cpus.py", *argv]))
    Path(args.json or out.with_suffix(".json")).write_text(json.dumps(res, indent=1) + "\n")
    print(out.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
