"""ICP per pair: the harness's Open3D point-to-point ICP beside small_gicp's ICP and GICP (not a test).

Part 1, real pairs. Every adjacent-frame pair of the same track (``harness.inputs.crops.load_crops``, interval
1, class Car) of the KITTI tracking 0000 sample is registered by each method on the SAME inputs: the
partial crops, and their completions (shipped VPC-Net, cpu preset, made in each crop's labelled box as
the harness's default ``--box-source gt`` does). Errors against the motion of the labelled boxes, with
the harness's definitions (``harness.metrics.rotations.gt_motion``, ``rotation_error_deg`` = geodesic angle
from quaternions, ``translation_error``). Every method gets the harness protocol: each cloud moved to
its own centroid, identity start, max correspondence distance 0.05 m, at most 100 iterations, the
estimate expressed back in sensor coordinates. Methods:

- ``open3d p2p``: ``harness.protocols.icp.register_icp`` itself (Open3D, 1 thread, stops at relative fitness /
  RMSE change < 1e-6);
- ``small_gicp ICP`` / ``small_gicp GICP``: ``small_gicp.align(target, source, target_tree, ...)`` on
  ``small_gicp.PointCloud`` inputs with NO voxel downsampling (the numpy overload of ``align``
  downsamples at 0.25 m by default, which would change the inputs), GICP covariances from 20
  neighbours; small_gicp's own stopping rule (rotation step < 0.1 deg and translation step < 1 mm);
  with 1 thread (the fair comparison) and with ``--threads`` threads.

The time of a method for a pair is everything it does for that pair (centring, KD-trees, covariances,
iterations); methods are interleaved pair by pair so load changes hit them alike; per pair the median
of ``--repeats`` runs is kept.

Part 2, scaling. Time against cloud size (10 to 10,000 points): two independent uniform samplings of one
procedural vehicle surface (``kitti_io.sim.vehicles.make_vehicle`` + ``kitti_io.sim.sampling``, metres),
the second moved by 2 deg of yaw and (0.10, 0.03, 0) m. Once under the protocol (time includes a
size-dependent number of iterations) and once with exactly 30 iterations (convergence thresholds 0), the
per-iteration cost. A log-log least-squares slope says how time grows with N (1 = linear).

Writes ``results/bench/icp.md``. Falls back to the simulated drive sim_00 (made on first use) when the
KITTI sample is absent, and to synthetic pairs when that fails too.

    python bench/icp.py [--quick] [--threads 2] [--repeats 3] [--max-pairs N] [--out results/bench/icp.md]
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from importlib import metadata
from pathlib import Path

import numpy as np

from harness.metrics.rotations import gt_motion, rotation_error_deg, translation_error
from harness.protocols.icp import MIN_POINTS, register_icp
from kitti_io.provenance import write_report

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import load_note  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SAMPLE = Path(os.environ.get("VPC_SHARED_DATA", REPO.parent / "shared" / "data")) / "kitti"
MAX_DIST = 0.05  # harness defaults (RegistrationConfig.icp_max_dist / icp_max_iter)
MAX_ITER = 100


# ------------------------------------------------------------------------------------------ methods


def _centred(src: np.ndarray, tgt: np.ndarray):
    src = np.ascontiguousarray(np.asarray(src, dtype=np.float64)[:, :3])
    tgt = np.ascontiguousarray(np.asarray(tgt, dtype=np.float64)[:, :3])
    mu_s, mu_t = src.mean(axis=0), tgt.mean(axis=0)
    return src - mu_s, tgt - mu_t, mu_s, mu_t


def _back(T: np.ndarray, mu_s: np.ndarray, mu_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    R = np.asarray(T[:3, :3], dtype=np.float64).copy()
    return R, T[:3, 3] + mu_t - R @ mu_s


def open3d_p2p(src, tgt, max_iter: int = MAX_ITER):
    """The harness's ICP (harness.protocols.icp.register_icp, 1 Open3D thread)."""
    est = register_icp(src, tgt, MAX_DIST, max_iter)
    return est.R, est.t, {"fitness": est.fitness}


def open3d_fixed_iters(src, tgt, n_iter: int):
    """Open3D point-to-point ICP with exactly ``n_iter`` iterations (thresholds 0), 1 thread."""
    import open3d as o3d
    from open3d.pipelines import registration as reg

    s, t, mu_s, mu_t = _centred(src, tgt)
    threads = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)
    try:
        res = reg.registration_icp(
            o3d.geometry.PointCloud(o3d.utility.Vector3dVector(s)),
            o3d.geometry.PointCloud(o3d.utility.Vector3dVector(t)),
            MAX_DIST, np.eye(4), reg.TransformationEstimationPointToPoint(False),
            reg.ICPConvergenceCriteria(relative_fitness=0.0, relative_rmse=0.0, max_iteration=int(n_iter)))
    finally:
        o3d.utility.set_max_threads(threads)
    R, tt = _back(np.asarray(res.transformation), mu_s, mu_t)
    return R, tt, {"fitness": float(res.fitness)}


def small_gicp_reg(src, tgt, kind: str, threads: int, max_iter: int = MAX_ITER, fixed: bool = False):
    """small_gicp 'ICP' or 'GICP' on the centred clouds, no downsampling, identity start."""
    import small_gicp as sg

    s, t, mu_s, mu_t = _centred(src, tgt)
    pc_s, pc_t = sg.PointCloud(s), sg.PointCloud(t)
    tree_t = sg.KdTree(pc_t, num_threads=threads)
    if kind == "GICP":
        sg.estimate_covariances(pc_t, tree_t, num_neighbors=20, num_threads=threads)
        sg.estimate_covariances(pc_s, num_neighbors=20, num_threads=threads)
    eps = {"rotation_epsilon": 0.0, "translation_epsilon": 0.0} if fixed else {}
    res = sg.align(pc_t, pc_s, tree_t, registration_type=kind, max_correspondence_distance=MAX_DIST,
                   num_threads=threads, max_iterations=int(max_iter), **eps)
    R, tt = _back(np.asarray(res.T_target_source), mu_s, mu_t)
    return R, tt, {"fitness": res.num_inliers / max(1, len(s)), "iterations": int(res.iterations)}


def methods(threads: int) -> dict:
    out = {
        "open3d p2p (harness), 1 thr": open3d_p2p,
        "small_gicp ICP, 1 thr": lambda s, t: small_gicp_reg(s, t, "ICP", 1),
        "small_gicp GICP, 1 thr": lambda s, t: small_gicp_reg(s, t, "GICP", 1),
    }
    if threads > 1:
        out[f"small_gicp ICP, {threads} thr"] = lambda s, t: small_gicp_reg(s, t, "ICP", threads)
        out[f"small_gicp GICP, {threads} thr"] = lambda s, t: small_gicp_reg(s, t, "GICP", threads)
    return out


# ------------------------------------------------------------------------------------------- pairs


def _kitti_pairs(seq: str, root, max_pairs: int | None):
    """[(key, partial_a, partial_b, box_a, box_b)] of a drive, and a description."""
    from harness.inputs.crops import load_crops
    from kitti_io.sequences import open_sequence
    from kitti_io.sim import ensure_sim_drive  # a sim_NN name: made in the cache on first use
    drive = open_sequence(seq, root, make_sim=ensure_sim_drive)
    cs = load_crops(drive, progress=False)
    keys, skipped = [], 0
    for r in cs.pairs.itertuples():
        a, b = cs.crops[(int(r.frame_a), int(r.track_id))], cs.crops[(int(r.frame_b), int(r.track_id))]
        if min(len(a.points), len(b.points)) < MIN_POINTS:
            skipped += 1
            continue
        keys.append((int(r.track_id), int(r.frame_a), int(r.frame_b), a, b))
    total = len(keys)
    if max_pairs and total > max_pairs:  # evenly spread over the run, so all tracks and sizes stay represented
        idx = np.unique(np.round(np.linspace(0, total - 1, max_pairs)).astype(int))
        keys = [keys[i] for i in idx]
    pairs = [((tid, fa, fb), a.points[:, :3].astype(np.float64), b.points[:, :3].astype(np.float64), a.box, b.box)
             for tid, fa, fb, a, b in keys]
    desc = (f"{drive.name} ({drive.root}), {len(cs.crops)} Car crops, {len(cs.pairs)} adjacent pairs, "
            f"{skipped} with < {MIN_POINTS} points left out, {len(pairs)} of {total} registrable pairs used")
    return pairs, desc


def _synthetic_pairs(n_pairs: int):
    """Procedural vehicles seen twice, independent surface samplings, a known small motion."""
    from kitti_io.sim.sampling import sample_surface
    from kitti_io.sim.vehicles import make_vehicle

    rng = np.random.default_rng(0)
    pairs = []
    for i in range(n_pairs):
        m = make_vehicle(i)
        x, y, yaw = rng.uniform(5, 30), rng.uniform(-8, 8), rng.uniform(-np.pi, np.pi)
        dyaw, step = np.radians(rng.uniform(-3, 3)), rng.uniform(0.0, 1.5)
        poses = [(x, y, yaw), (x + step * np.cos(yaw), y + step * np.sin(yaw), yaw + dyaw)]
        n = int(rng.integers(50, 2000))
        pts = [sample_surface(m.placed_vertices(px, py, -1.7, pyaw), m.triangles, n, seed=10 * i + k)
               for k, (px, py, pyaw) in enumerate(poses)]
        boxes = [m.box(px, py, -1.7, pyaw) for px, py, pyaw in poses]
        pairs.append(((i, 0, 1), pts[0], pts[1], boxes[0], boxes[1]))
    return pairs, (f"synthetic: {n_pairs} procedural vehicles, 50-2000 surface points each, independent samplings, "
                   "known motion (up to 3 deg yaw, 1.5 m)")


def load_pairs(args):
    """Real pairs when the data is there, else sim_00 (when cached), else synthetic; (pairs, desc, reason)."""
    if not args.seq.startswith("tracking") or args.kitti_root:
        p, d = _kitti_pairs(args.seq, args.kitti_root, args.max_pairs)
        return p, d, ""
    if (SAMPLE / "tracking/training/velodyne").is_dir():
        p, d = _kitti_pairs(args.seq, SAMPLE, args.max_pairs)
        return p, d, ""
    from kitti_io.sequences import sim_cache_root

    reason = f"KITTI sample not found under {SAMPLE} (set VPC_SHARED_DATA or --kitti-root)"
    if (sim_cache_root() / "raw/2099_01_01/2099_01_01_drive_0000_sync/velodyne_points").is_dir():
        reason += "; using the cached simulated drive sim_00 instead"
        print(reason, file=sys.stderr)
        p, d = _kitti_pairs("sim_00", None, args.max_pairs)
        return p, d, reason
    reason += ("; sim_00 is not in the simulation cache either (make it with `kitti-io simulate --seq sim_00`): "
               "synthetic pairs instead")
    print(reason, file=sys.stderr)
    p, d = _synthetic_pairs(args.max_pairs or 40)
    return p, d, reason


def complete_pairs(pairs):
    """Completions (shipped VPC-Net, cpu preset) of every crop in the pairs, in the crop's own box."""
    from vpcnet.complete import complete_crops
    from vpcnet.weights import load_model

    model, info = load_model()
    crops, index = [], {}
    for (tid, fa, fb), pa, pb, ba, bb in pairs:
        for f, p, b in ((fa, pa, ba), (fb, pb, bb)):
            if (f, tid) not in index:
                index[(f, tid)] = len(crops)
                crops.append((p, b))
    done = complete_crops(model, crops, batch=32)
    out = []
    for (tid, fa, fb), pa, pb, ba, bb in pairs:
        out.append(((tid, fa, fb), done[index[(fa, tid)]], done[index[(fb, tid)]], ba, bb))
    return out, (f"{info['name']} (sha256 {info['sha256'][:12]}), {len(done[0])} points per completion, {len(crops)} "
                 "crops")


# ------------------------------------------------------------------------------------------ timing


def run_pairs(pairs, meths: dict, repeats: int) -> dict:
    """{method: {'ms': [...], 'rot': [...], 'trans': [...], 'R': [...], 't': [...], 'fit': [...]}}."""
    names = list(meths)
    res = {n: {"ms": [], "rot": [], "trans": [], "R": [], "t": [], "fit": [], "iters": []} for n in names}
    # warm-up: imports, lazy library set-up
    _, pa, pb, _, _ = pairs[0]
    for f in meths.values():
        f(pa, pb)
    for k, (key, pa, pb, ba, bb) in enumerate(pairs):
        R_gt, t_gt = gt_motion(ba, bb)
        times = {n: [] for n in names}
        est = {}
        for r in range(repeats):
            order = names[(k + r) % len(names):] + names[:(k + r) % len(names)]  # rotate who goes first
            for n in order:
                t0 = time.perf_counter()
                est[n] = meths[n](pa, pb)
                times[n].append(time.perf_counter() - t0)
        for n in names:
            R, t, extra = est[n]
            d = res[n]
            d["ms"].append(1e3 * float(np.median(times[n])))
            d["rot"].append(rotation_error_deg(R, R_gt))
            d["trans"].append(translation_error(t, t_gt))
            d["R"].append(R)
            d["t"].append(t)
            d["fit"].append(extra.get("fitness", np.nan))
            d["iters"].append(extra.get("iterations", np.nan))
    return res


def pair_table(res: dict, ref: str, n_points: np.ndarray) -> list[str]:
    rows = ["| method | median ms/pair | mean ms/pair | p90 ms/pair | total s | speed-up vs Open3D (median) "
            "| E_R median (deg) | E_R mean (deg) | E_T median (m) | E_T mean (m) | same estimate as Open3D (share) |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    ref_ms = np.median(res[ref]["ms"])
    for n, d in res.items():
        ms = np.asarray(d["ms"])
        same = np.mean([rotation_error_deg(R, R0) < 0.1 and np.linalg.norm(t - t0) < 0.01
                        for R, t, R0, t0 in zip(d["R"], d["t"], res[ref]["R"], res[ref]["t"])])
        rows.append(f"| {n} | {np.median(ms):.2f} | {ms.mean():.2f} | {np.percentile(ms, 90):.2f} | "
                    f"{ms.sum() / 1e3:.2f} "
                    f"| {ref_ms / np.median(ms):.2f}x | {np.median(d['rot']):.3f} | {np.mean(d['rot']):.3f} "
                    f"| {np.median(d['trans']):.4f} | {np.mean(d['trans']):.4f} | {same:.2f} |")
    return rows


def size_bins_table(res: dict, n_points: np.ndarray) -> list[str]:
    """Median ms per pair by size of the larger cloud, so the per-pair cost can be read against N."""
    bins = [(3, 100), (100, 300), (300, 1000), (1000, 3000), (3000, 100_000)]
    names = list(res)
    rows = ["| points (larger cloud) | pairs | " + " | ".join(f"{n} median ms" for n in names) + " |",
            "|---|---:|" + "---:|" * len(names)]
    for lo, hi in bins:
        m = (n_points >= lo) & (n_points < hi)
        if not m.any():
            continue
        cells = " | ".join(f"{np.median(np.asarray(res[n]['ms'])[m]):.2f}" for n in names)
        rows.append(f"| {lo}-{hi - 1} | {int(m.sum())} | {cells} |")
    return rows


def harness_check(res_partial: dict, res_complete: dict | None, pairs, ref: str, seq: str) -> list[str]:
    """Compare the Open3D errors here with a saved harness run's pairs.csv (same pairs, same protocol)."""
    import json

    import pandas as pd

    from harness.inputs.box_sources import is_labelled

    base = REPO / "results" / seq / "registration"
    path = None
    for cand in (base / "gt", base):  # a --compare run keeps the gt-box run in gt/, a plain run at the top
        try:
            man = json.loads((cand / "registration.json").read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if ((cand / "pairs.csv").is_file() and is_labelled(man.get("box_source"))
                and man.get("model") == "vpcnet" and man.get("icp_max_dist") == MAX_DIST
                and man.get("icp_max_iter") == MAX_ITER and man.get("interval") == 1):
            path = cand / "pairs.csv"
            break
    if path is None:
        return [f"No saved harness run (vpcnet, gt boxes, default ICP) under `{base.relative_to(REPO)}` to cross-check "
                "against."]

    saved = pd.read_csv(path).set_index(["track_id", "frame_a", "frame_b"])
    out = []
    for name, res in (("partial", res_partial), ("complete", res_complete)):
        if res is None:
            continue
        diffs = []
        for (key, *_), rot, tr in zip(pairs, res[ref]["rot"], res[ref]["trans"]):
            if key in saved.index and np.isfinite(saved.loc[key, f"rot_err_{name}"]):
                diffs.append(max(abs(rot - saved.loc[key, f"rot_err_{name}"]),
                                 abs(tr - saved.loc[key, f"trans_err_{name}"])))
        if diffs:
            out.append(f"- {name}: {len(diffs)} pairs found in `{path.relative_to(REPO)}`; largest |difference| of "
                       f"E_R (deg) or E_T (m) from the saved harness run: {max(diffs):.2e}")
    return out or ["No pair of this run is in the saved harness run."]


# ----------------------------------------------------------------------------------------- scaling


def scaling(sizes: list[int], repeats: int, threads: int) -> tuple[list[str], dict]:
    from kitti_io.sim.sampling import sample_surface
    from kitti_io.sim.vehicles import make_vehicle

    mesh = make_vehicle(3)
    yaw = np.radians(2.0)
    Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    shift = np.array([0.10, 0.03, 0.0])
    fixed_iter = 30
    meths = {
        "open3d p2p (harness)": lambda s, t: open3d_p2p(s, t),
        "small_gicp ICP": lambda s, t: small_gicp_reg(s, t, "ICP", 1),
        "small_gicp GICP": lambda s, t: small_gicp_reg(s, t, "GICP", 1),
        f"open3d p2p, {fixed_iter} it": lambda s, t: open3d_fixed_iters(s, t, fixed_iter),
        f"small_gicp ICP, {fixed_iter} it": lambda s, t: small_gicp_reg(s, t, "ICP", 1, fixed_iter, fixed=True),
    }
    times = {n: [] for n in meths}
    iters = []
    for n in sizes:
        src = sample_surface(mesh.vertices, mesh.triangles, n, seed=1)
        tgt = sample_surface(mesh.vertices, mesh.triangles, n, seed=2) @ Rz.T + shift
        for name, f in meths.items():
            f(src, tgt)  # warm-up
            ts = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                out = f(src, tgt)
                ts.append(time.perf_counter() - t0)
            times[name].append(1e3 * float(np.median(ts)))
            if name.startswith("small_gicp ICP, "):
                iters.append(out[2]["iterations"])
        print(f"  N={n}: " + ", ".join(f"{k} {v[-1]:.2f} ms" for k, v in times.items()), flush=True)
    names = list(meths)
    rows = ["| N points (each cloud) | " + " | ".join(f"{n} (ms)" for n in names) + " |",
            "|---:|" + "---:|" * len(names)]
    for i, n in enumerate(sizes):
        rows.append(f"| {n} | " + " | ".join(f"{times[k][i]:.3f}" for k in names) + " |")
    x = np.log(np.asarray(sizes, dtype=float))
    big = np.asarray(sizes) >= 1000
    slopes = {}
    srows = ["| method | log-log slope, all N | log-log slope, N >= 1000 | ms per 1,000 points at the largest N |",
             "|---|---:|---:|---:|"]
    for k in names:
        y = np.log(np.asarray(times[k]))
        s_all = float(np.polyfit(x, y, 1)[0])
        s_big = float(np.polyfit(x[big], y[big], 1)[0]) if big.sum() >= 2 else float("nan")
        slopes[k] = (s_all, s_big)
        srows.append(f"| {k} | {s_all:.2f} | {s_big:.2f} | {times[k][-1] / sizes[-1] * 1e3:.3f} |")
    md = [*rows, "", *srows, "",
          f"small_gicp ICP in the fixed-iteration column ran {', '.join(map(str, iters))} iterations (per N above); "
          f"Open3D with thresholds 0 always runs all {fixed_iter}."]
    return md, {"times": times, "slopes": slopes}


def findings(res_p: dict, res_c: dict | None, ref: str) -> list[str]:
    out = []
    for label, res in (("partial crops", res_p), ("completed clouds", res_c)):
        if res is None:
            continue
        o = res[ref]
        for n, d in res.items():
            if n == ref or not n.endswith("1 thr"):
                continue
            same = np.mean([rotation_error_deg(R, R0) < 0.1 and np.linalg.norm(t - t0) < 0.01
                            for R, t, R0, t0 in zip(d["R"], d["t"], o["R"], o["t"])])
            out.append(f"- {label}, {n}: {np.median(o['ms']) / np.median(d['ms']):.2f}x the harness's Open3D ICP speed "
                       f"(median per pair), {np.sum(o['ms']) / np.sum(d['ms']):.2f}x in total time; mean E_R "
                       f"{np.mean(d['rot']):.3f} vs {np.mean(o['rot']):.3f} deg, mean E_T {np.mean(d['trans']):.4f} vs "
                       f"{np.mean(o['trans']):.4f} m; the same estimate as Open3D on {100 * same:.0f}% of pairs.")
    return out


def _slope_words(slopes: dict) -> str:
    def word(v):
        if not np.isfinite(v):
            return "not fitted"
        if v > 1.3:
            return f"{v:.2f}, clearly faster than linear"
        if v > 1.05:
            return (f"{v:.2f}, somewhat faster than linear (an N log N KD-tree build and N queries of log N each give "
                    "~1.1)")
        if v >= 0.9:
            return f"{v:.2f}, about linear"
        return f"{v:.2f}, sub-linear (fixed per-call costs still dominate)"

    parts = [f"{k}: {word(v[1])}" for k, v in slopes.items()]
    return "Log-log slope for N >= 1000 (1 = linear): " + "; ".join(parts) + "."


# -------------------------------------------------------------------------------------------- main


def _versions() -> str:
    out = []
    for n in ("small_gicp", "open3d-cpu", "open3d"):
        try:
            out.append(f"{n} {metadata.version(n)}")
        except metadata.PackageNotFoundError:
            pass
    return ", ".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="a spread of 30 pairs, 1 repeat, 4 scaling sizes")
    ap.add_argument("--threads", type=int, default=2, help="threads of the multi-threaded small_gicp rows (default 2)")
    ap.add_argument("--repeats", type=int, default=None,
                    help="runs per pair and method, median kept (default 3, quick 1)")
    ap.add_argument("--max-pairs", type=int, default=None,
                    help="at most this many pairs, spread over the run (quick 30)")
    ap.add_argument("--seq", default="tracking_0000")
    ap.add_argument("--kitti-root", default=None, help=f"default {SAMPLE}")
    ap.add_argument("--no-complete", action="store_true", help="partial crops only")
    ap.add_argument("--no-scaling", action="store_true")
    ap.add_argument("--out", default=str(REPO / "results/bench/icp.md"))
    args = ap.parse_args(argv)
    if args.repeats is None:
        args.repeats = 1 if args.quick else 3
    if args.max_pairs is None and args.quick:
        args.max_pairs = 30
    sizes = [10, 100, 1000, 10_000] if args.quick else [10, 30, 100, 300, 1000, 3000, 10_000]
    scal_repeats = 2 if args.quick else 5
    try:
        import small_gicp  # noqa: F401
    except ImportError:
        print("small_gicp is not installed: pip install small_gicp==1.0.1 (or pip install -e '.[bench]')",
              file=sys.stderr)
        return 2

    pairs, desc, reason = load_pairs(args)
    meths = methods(args.threads)
    ref = next(iter(meths))
    n_pts = np.array([max(len(p[1]), len(p[2])) for p in pairs])
    print(f"{desc}; timing {len(meths)} methods x {args.repeats} repeats", flush=True)
    res_p = run_pairs(pairs, meths, args.repeats)
    md = ["# ICP per pair: Open3D (harness) vs small_gicp ICP / GICP", ""]
    busy = load_note()
    if reason:
        md += [f"**{reason}.**", ""]
    md += [f"Pairs: {desc}. Protocol for every method: each cloud centred, identity start, max correspondence "
           f"distance {MAX_DIST} m, at most {MAX_ITER} iterations; small_gicp without downsampling (PointCloud "
           "overload of `align`), GICP covariances from 20 neighbours. Time: everything a method does for a pair "
           f"(KD-trees, covariances, iterations), median of {args.repeats} run(s) per pair, methods interleaved. "
           "Errors against the labelled boxes' motion, as the harness: E_R = geodesic angle from quaternions (deg), "
           "E_T = ||t_est - t_gt|| (m). 'Same estimate as Open3D': within 0.1 deg and 1 cm of the harness's ICP.", "",
           f"{os.cpu_count()} cores; load average at the start of the pair runs {os.getloadavg()[0]:.1f} (other work "
           f"inflates the numbers). {_versions()}.", "", *([busy, ""] if busy else []),
           f"## Partial crops ({len(pairs)} pairs; points per crop median "
           f"{int(np.median([len(p[1]) for p in pairs]))}, "
           f"max {int(n_pts.max())})", "", *pair_table(res_p, ref, n_pts), "",
           "Median ms per pair by size:", "", *size_bins_table(res_p, n_pts), ""]
    res_c = None
    if not args.no_complete:
        try:
            cpairs, cdesc = complete_pairs(pairs)
        except Exception as e:  # weights missing or unreadable: say so, keep the partial results
            md += [f"Completed clouds skipped: {e.__class__.__name__}: {e}", ""]
        else:
            res_c = run_pairs(cpairs, meths, args.repeats)
            nc = np.array([max(len(p[1]), len(p[2])) for p in cpairs])
            md += [f"## Completed clouds ({len(cpairs)} pairs; {cdesc}; made in the labelled boxes, so they carry the "
                   "box pose: these errors partly inherit the ground truth, see README)", "",
                   *pair_table(res_c, ref, nc), ""]
    md += ["## Cross-check of the Open3D rows against the harness", "",
           *harness_check(res_p, res_c, pairs, ref,
                          "sim_00" if "cached simulated drive sim_00" in reason else args.seq), ""]
    if not args.no_scaling:
        print("scaling:", flush=True)
        smd, sres = scaling(sizes, scal_repeats, args.threads)
        md += ["## ICP time against cloud size (1 thread)", "",
               "Source and target: two independent uniform samplings of procedural vehicle 3's surface (metres), "
               "the target moved by 2 deg yaw and (0.10, 0.03, 0) m; same protocol as above. The 'protocol' columns "
               "include a size-dependent number of iterations; the '30 it' columns set the convergence thresholds "
               "to 0 and at most 30 iterations, the per-iteration cost (exact for Open3D; small_gicp's optimiser "
               f"still stops early when a step no longer lowers its error). Median of {scal_repeats} runs.", "",
               *smd, "", _slope_words(sres["slopes"])]
    md += ["", "## Findings (1-thread rows against the harness's ICP)", "", *findings(res_p, res_c, ref)]
    cfg = {k: v for k, v in vars(args).items()}
    write_report(args.out, md, cfg, [sys.argv[0], *(argv if argv is not None else sys.argv[1:])])
    return 0


if __name__ == "__main__":
    sys.exit(main())
