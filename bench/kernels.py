"""Chamfer, EMD and FPS kernels of the project against the obvious alternatives (not a test).

Clouds: uniform surface samplings of procedural vehicles in the canonical frame (car length 1, the frame
all shape metrics live in; ``kitti_io.sim.vehicles.make_vehicle`` + ``kitti_io.sim.sampling``).
"different cars": vehicle 0 against vehicle 1 (a completion against a wrong ground truth, CD-L1 ~0.015);
"same car": two independent samplings of vehicle 0 (a near-perfect completion, the hard case for
approximate EMD).

- Chamfer (CD-L1 and CD-L2 from one nearest-neighbour search each way): the project's evaluation metric
  ``vpcnet.metrics.chamfer`` (scipy cKDTree, workers=1, the reference), the same with ``--threads``
  workers, the training losses' search ``vpcnet.losses.nearest_neighbors`` (torch bmm in row chunks, then
  exact distances; float32), plain ``torch.cdist`` + min in the same row chunks (float32 and float64),
  Open3D ``PointCloud.compute_point_cloud_distance`` and Open3D ``core.nns.NearestNeighborSearch``
  (knn, float64). Values must agree with the reference to a relative 1e-6.
- EMD (equal sizes): the project's exact assignment ``vpcnet.metrics.emd_exact`` (scipy
  linear_sum_assignment on the dense cost matrix, the reference), the project's blockwise
  ``vpcnet.metrics.emd_approx`` (defaults, and 4 passes), and geomloss Sinkhorn as
  ``vpcnet.losses.emd_sinkhorn`` (p=1, debiased, scaling 0.9, blur 0.005 = the project's default, and
  blur 0.002; float32, tensorized backend: pykeops is not a dependency).
- FPS (pick M = N/4 of N, and the model's refiner case: all M dense points' worth from input + dense):
  the project's ``vpcnet.fps.farthest_point_sampling`` (fpsample ``bucket_fps_kdline_sampling``, the
  bucket KD-tree "QuickFPS", tree height from ``_bucket_height``), fpsample's vanilla ``fps_sampling``,
  Open3D ``farthest_point_down_sample`` and the project's O(N M) torch loop ``vpcnet.fps.fps_reference``
  (float64, the reference). Accuracy: the coverage radius (largest distance of a point to the picked
  set, what FPS minimises) relative to the reference's, and whether the pick sequence is exact FPS from
  the implementation's own first pick.

Times are medians of up to ``--repeats`` runs after one warm-up run, fewer when a run takes long (a
per-cell time budget); the number of runs is in the tables. Writes ``results/bench/kernels.md``.

    python bench/kernels.py [--quick] [--threads 2] [--repeats 7] [--out results/bench/kernels.md]
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from importlib import metadata
from pathlib import Path

import numpy as np
import torch

from _common import load_note
from kitti_io.provenance import write_report

REPO = Path(__file__).resolve().parents[1]
EXACT_EMD_MAX = 4096      # dense assignment: 16384 points would need a 2 GiB cost matrix and O(N^3) time
SINKHORN_MAX = 4096       # tensorized geomloss holds several N x N float32 matrices (1 GiB each at 16384)
TOL_REL = 1e-6


# ------------------------------------------------------------------------------------------ helpers


def timed(f, repeats: int, budget_s: float):
    """(median seconds, runs, last result): one warm-up run, then up to ``repeats`` timed runs."""
    t0 = time.perf_counter()
    out = f()
    first = time.perf_counter() - t0
    if first * (repeats + 1) > budget_s:  # too slow to repeat in the budget: keep what we can afford
        n = max(0, int(budget_s / max(first, 1e-9)) - 1)
        if n == 0:
            return first, 1, out
        repeats = min(repeats, n)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = f()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), len(ts), out


class Clouds:
    """Surface samplings of procedural vehicles in the canonical frame, cached per (vehicle, n, seed)."""

    def __init__(self):
        from kitti_io.sim.vehicles import make_vehicle

        self.meshes = {0: make_vehicle(0), 1: make_vehicle(1)}
        self._cache: dict = {}

    def get(self, vehicle: int, n: int, seed: int) -> np.ndarray:
        from kitti_io.sim.sampling import sample_vehicle_canonical

        key = (vehicle, n, seed)
        if key not in self._cache:
            self._cache[key] = sample_vehicle_canonical(self.meshes[vehicle], n, seed=seed)
        return self._cache[key]

    def pair(self, kind: str, n: int) -> tuple[np.ndarray, np.ndarray]:
        if kind == "different cars":
            return self.get(0, n, 1), self.get(1, n, 2)
        return self.get(0, n, 1), self.get(0, n, 2)


def set_threads(n: int) -> None:
    """Threads for torch and Open3D (cKDTree takes its workers per call)."""
    import open3d as o3d

    if torch.get_num_threads() != n:
        torch.set_num_threads(n)
    o3d.utility.set_max_threads(n)


def _rel(v: float, ref: float) -> float:
    return abs(v - ref) / abs(ref) if ref else abs(v)


# ------------------------------------------------------------------------------------------ chamfer


def _cd_from_d(d_xy, d_yx) -> tuple[float, float]:
    d_xy = np.asarray(d_xy, dtype=np.float64)
    d_yx = np.asarray(d_yx, dtype=np.float64)
    return float((d_xy.mean() + d_yx.mean()) / 2), float((d_xy ** 2).mean() + (d_yx ** 2).mean())


def _torch_cdist_min(a: torch.Tensor, b: torch.Tensor, chunk_elems: int) -> torch.Tensor:
    rows = max(1, chunk_elems // b.shape[0])
    return torch.cat([torch.cdist(a[s:s + rows], b).min(1).values for s in range(0, a.shape[0], rows)])


def chamfer_impls(threads: int) -> dict:
    import open3d as o3d
    import open3d.core as o3c

    from vpcnet import losses, metrics

    chunk = losses._CHUNK_ELEMS

    def project(x, y):
        r = metrics.chamfer(x, y, workers=1)
        return r.l1, r.l2

    def ckdtree_n(x, y):
        r = metrics.chamfer(x, y, workers=threads)
        return r.l1, r.l2

    def loss_path(x, y):
        xt = torch.from_numpy(x.astype(np.float32))[None]
        yt = torch.from_numpy(y.astype(np.float32))[None]
        i_xy, i_yx = losses.nearest_neighbors(xt, yt)
        d_xy = torch.linalg.vector_norm(xt[0] - yt[0][i_xy[0]], dim=-1)
        d_yx = torch.linalg.vector_norm(yt[0] - xt[0][i_yx[0]], dim=-1)
        return _cd_from_d(d_xy.numpy(), d_yx.numpy())

    def cdist(dtype):
        def f(x, y):
            xt, yt = torch.from_numpy(x).to(dtype), torch.from_numpy(y).to(dtype)
            with torch.no_grad():
                return _cd_from_d(_torch_cdist_min(xt, yt, chunk).numpy(), _torch_cdist_min(yt, xt, chunk).numpy())
        return f

    def o3d_pcd(x, y):
        px = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(x))
        py = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(y))
        return _cd_from_d(px.compute_point_cloud_distance(py), py.compute_point_cloud_distance(px))

    def o3d_nns(x, y):
        tx, ty = o3c.Tensor(x), o3c.Tensor(y)
        ny = o3c.nns.NearestNeighborSearch(ty)
        ny.knn_index()
        nx = o3c.nns.NearestNeighborSearch(tx)
        nx.knn_index()
        d_xy = np.sqrt(ny.knn_search(tx, 1)[1].numpy()[:, 0])
        d_yx = np.sqrt(nx.knn_search(ty, 1)[1].numpy()[:, 0])
        return _cd_from_d(d_xy, d_yx)

    rows = {
        "vpcnet.metrics.chamfer: scipy cKDTree, workers=1 (project metric, reference)": (project, 1),
        f"scipy cKDTree, workers={threads}": (ckdtree_n, threads),
        "vpcnet.losses NN search: torch bmm chunks + exact distances, float32 (project loss)": (loss_path, 1),
        f"vpcnet.losses NN search, {threads} torch threads": (loss_path, threads),
        "torch.cdist + min, same chunks, float32": (cdist(torch.float32), 1),
        "torch.cdist + min, same chunks, float64": (cdist(torch.float64), 1),
        "Open3D compute_point_cloud_distance (KDTreeFlann)": (o3d_pcd, 1),
        f"Open3D compute_point_cloud_distance, {threads} threads": (o3d_pcd, threads),
        "Open3D core.nns knn (nanoflann), float64": (o3d_nns, 1),
    }
    if threads == 1:
        rows = {k: v for k, v in rows.items() if not (k.endswith("threads") or k == "scipy cKDTree, workers=1")}
    return rows


def bench_chamfer(clouds: Clouds, sizes, threads, repeats, budget) -> tuple[list[str], list[dict]]:
    impls = chamfer_impls(threads)
    ref_name = next(iter(impls))
    rows = ["| N (each cloud) | implementation | threads | median ms | runs | speed-up vs project | CD-L1 x10^3 "
            "| CD-L2 x10^3 | rel. diff CD-L1 | rel. diff CD-L2 | agrees to 1e-6 (rel.) |",
            "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    rec = []
    for n in sizes:
        x, y = clouds.pair("different cars", n)
        ref_ms = None
        ref_val = None
        for name, (f, thr) in impls.items():
            set_threads(thr)
            sec, runs, (l1, l2) = timed(lambda: f(x, y), repeats, budget)
            if ref_val is None:
                ref_val, ref_ms = (l1, l2), sec
            r1, r2 = _rel(l1, ref_val[0]), _rel(l2, ref_val[1])
            ok = r1 <= TOL_REL and r2 <= TOL_REL
            rec.append({"n": n, "name": name, "ms": sec * 1e3, "ok": ok, "ref": name == ref_name})
            rows.append(f"| {n} | {name} | {thr} | {sec * 1e3:.3f} | {runs} | {ref_ms / sec:.2f}x | {l1 * 1e3:.6f} "
                        f"| {l2 * 1e3:.6f} | {r1:.1e} | {r2:.1e} | {'yes' if ok else '**no**'} |")
            print(rows[-1], flush=True)
    return rows, rec


# ---------------------------------------------------------------------------------------------- EMD


def emd_impls(threads: int) -> dict:
    """{long name: (short name, fn, max N or None, threads)}."""
    from vpcnet import losses, metrics

    def sinkhorn(blur):
        def f(x, y):
            xt = torch.from_numpy(x.astype(np.float32))[None]
            yt = torch.from_numpy(y.astype(np.float32))[None]
            with torch.no_grad():
                return float(losses.emd_sinkhorn(xt, yt, blur=blur, scaling=0.9)[0])
        return f

    out = {
        "vpcnet.metrics.emd_exact: scipy linear_sum_assignment (project, reference)": ("exact", metrics.emd_exact,
                                                                                       EXACT_EMD_MAX, 1),
        "vpcnet.metrics.emd_approx, defaults (leaf 512, passes 2)": ("emd_approx", metrics.emd_approx, None, 1),
        "vpcnet.metrics.emd_approx, leaf 512, passes 4": ("emd_approx passes 4",
                                                          lambda x, y: metrics.emd_approx(x, y, passes=4), None, 1),
        "geomloss Sinkhorn p=1, blur 0.005, scaling 0.9 (vpcnet.losses.emd_sinkhorn default), float32, 1 thread":
            ("Sinkhorn blur 0.005", sinkhorn(0.005), SINKHORN_MAX, 1),
        f"geomloss Sinkhorn, blur 0.005, {threads} torch threads": (f"Sinkhorn blur 0.005, {threads} thr",
                                                                    sinkhorn(0.005), SINKHORN_MAX, threads),
        "geomloss Sinkhorn p=1, blur 0.002, scaling 0.9, float32, 1 thread": ("Sinkhorn blur 0.002", sinkhorn(0.002),
                                                                              SINKHORN_MAX, 1),
    }
    if threads == 1:
        out = {k: v for k, v in out.items() if "torch threads" not in k}
    return out


def bench_emd(clouds: Clouds, sizes, threads, repeats, budget) -> tuple[list[str], list[dict], list[str]]:
    impls = emd_impls(threads)
    rows = ["| N (each cloud) | pair | implementation | threads | median ms | runs | speed-up vs exact | EMD x10^2 "
            "| diff. vs exact (%) |", "|---:|---|---|---:|---:|---:|---:|---:|---:|"]
    rec, skipped = [], []
    for n in sizes:
        for kind in ("different cars", "same car"):
            x, y = clouds.pair(kind, n)
            ref_val = ref_sec = None
            for name, (short, f, limit, thr) in impls.items():
                if limit is not None and n > limit:
                    msg = f"{short} at N={n}"
                    if msg not in skipped:
                        skipped.append(msg)
                    continue
                set_threads(thr)
                sec, runs, v = timed(lambda: f(x, y), repeats, budget)
                if short == "exact":
                    ref_val, ref_sec = v, sec
                diff = f"{100 * (v - ref_val) / ref_val:+.2f}" if ref_val else "n/a (no exact value)"
                spd = f"{ref_sec / sec:.2f}x" if ref_sec else "n/a"
                rec.append({"n": n, "kind": kind, "short": short, "ms": sec * 1e3,
                            "rel": None if ref_val is None else (v - ref_val) / ref_val})
                rows.append(f"| {n} | {kind} | {name} | {thr} | {sec * 1e3:.1f} | {runs} | {spd} | {v * 1e2:.4f} | "
                            f"{diff} |")
                print(rows[-1], flush=True)
    return rows, rec, skipped


# ---------------------------------------------------------------------------------------------- FPS


def fps_ref(points: np.ndarray, m: int, start: int = 0) -> np.ndarray:
    """Exact FPS of ``m`` from ``start`` (the reference): the project's ``vpcnet.fps.fps_reference``, float64."""
    from vpcnet.fps import fps_reference

    return fps_reference(torch.from_numpy(np.asarray(points, dtype=np.float64)), m, start).numpy()


def fps_impls() -> dict:
    import fpsample
    import open3d as o3d

    from vpcnet import fps

    def o3d_fps(p, m):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
        return np.asarray(pc.farthest_point_down_sample(m, start_index=0).points)  # points, not indices

    return {
        "vpcnet.fps.farthest_point_sampling: fpsample bucket_fps_kdline_sampling (project)":
            lambda p, m: fps.farthest_point_sampling(p, m),
        "fpsample.fps_sampling (vanilla, C++)":
            lambda p, m: np.asarray(fpsample.fps_sampling(np.ascontiguousarray(p, dtype=np.float32), m, start_idx=0),
                                    dtype=np.int64),
        "Open3D farthest_point_down_sample": o3d_fps,
        "torch loop vpcnet.fps.fps_reference, float64 (reference)": lambda p, m: fps_ref(p, m, 0),
    }


def _as_indices(points: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Indices of an implementation's picks (Open3D returns coordinates: look them up exactly)."""
    if out.ndim == 1:
        return out
    from scipy.spatial import cKDTree

    d, i = cKDTree(points).query(out)
    if d.max() > 1e-12:
        raise RuntimeError("Open3D returned points that are not input points")
    return i.astype(np.int64)


def _exactness(points: np.ndarray, idx: np.ndarray, ordered: bool = True) -> str:
    """Is ``idx`` exact FPS from its own first pick? 'yes', or where it first differs and whether that was a tie.

    ``ordered=False`` (Open3D, which returns the picked points in input order, not pick order): is the
    set of picks the set of exact FPS from index 0?
    """
    m = len(idx)
    if not ordered:
        ref = fps_ref(points, m, 0)
        extra = len(np.setdiff1d(idx, ref))
        return "yes (same set as exact FPS from index 0; returned in input order)" if extra == 0 else \
            f"**no**: {extra} of {m} picks not in exact FPS from index 0"
    ref = fps_ref(points, m, int(idx[0]))
    bad = np.flatnonzero(ref != idx)
    if len(bad) == 0:
        return "yes"
    k = int(bad[0])
    from scipy.spatial import cKDTree

    d = cKDTree(points[ref[:k]]).query(points[[ref[k], idx[k]]])[0]
    gap = abs(d[0] - d[1]) / d[0] if d[0] else float("inf")
    tie = f"near-tie, rel. gap {gap:.0e}" if gap < 1e-5 else f"not a tie, rel. gap {gap:.1e}"
    return f"differs from pick {k} of {m} ({tie})"


def bench_fps(clouds: Clouds, cases, repeats, budget) -> tuple[list[str], list[dict]]:
    from vpcnet.fps import coverage_radius

    impls = fps_impls()
    set_threads(1)  # fpsample's and Open3D's FPS are single-threaded; the torch loop gets 1 thread too
    rows = ["| N points | M picks | case | implementation | median ms | runs | speed-up vs project | coverage radius "
            "x10^3 | radius / reference radius | exact FPS from its first pick |",
            "|---:|---:|---|---|---:|---:|---:|---:|---:|---|"]
    rec = []
    for n, m, label in cases:
        if label.startswith("refiner"):
            rng = np.random.default_rng(n)
            # "input" points near the surface
            extra = clouds.get(0, n - m, 7) + rng.normal(scale=0.003, size=(n - m, 3))
            pts = np.vstack([extra, clouds.get(1, m, 3)])
        else:
            pts = clouds.get(0, n, 5)
        ref_r = None
        proj_sec = None
        results = []
        for name, f in impls.items():
            sec, runs, out = timed(lambda: f(pts, m), repeats, budget)
            idx = _as_indices(pts, np.asarray(out))
            r = coverage_radius(pts, idx)
            if name.endswith("(reference)"):
                ref_r = r
            if proj_sec is None:
                proj_sec = sec
            results.append((name, sec, runs, r, _exactness(pts, idx, not name.startswith("Open3D")),
                            len(np.unique(idx)) == m))
        for name, sec, runs, r, exact, distinct in results:
            rec.append({"n": n, "m": m, "name": name, "ms": sec * 1e3})
            rows.append(f"| {n} | {m} | {label} | {name} | {sec * 1e3:.2f} | {runs} | {proj_sec / sec:.2f}x | "
                        f"{r * 1e3:.3f} "
                        f"| {r / ref_r:.4f} | {exact}{'' if distinct else '; **repeated indices**'} |")
            print(rows[-1], flush=True)
    return rows, rec


# --------------------------------------------------------------------------------------------- main


def _versions() -> str:
    out = []
    for n in ("fpsample", "geomloss", "pykeops", "open3d-cpu", "open3d", "scipy", "torch"):
        try:
            out.append(f"{n} {metadata.version(n)}")
        except metadata.PackageNotFoundError:
            if n == "pykeops":
                out.append("pykeops not installed")
    return ", ".join(out)


def _findings(ch, emd, fps, threads) -> list[str]:
    out = []
    nmax = max(r["n"] for r in ch)
    big = [r for r in ch if r["n"] == nmax]
    ref = next(r for r in big if r["ref"])
    best = min((r for r in big if r["ok"]), key=lambda r: r["ms"])
    out.append(f"- Chamfer at N={nmax}: the project's metric takes {ref['ms']:.2f} ms; the fastest implementation that "
               f"agrees to 1e-6 is '{best['name']}' at {best['ms']:.2f} ms ({ref['ms'] / best['ms']:.2f}x). "
               "Not agreeing to 1e-6: " + (", ".join(sorted({r['name'] for r in ch if not r['ok']})) or "none") + ".")
    ex = [r for r in emd if r["short"] == "exact"]
    if ex:
        n_ex = max(r["n"] for r in ex)
        for kind in ("different cars", "same car"):
            cell = [r for r in emd if r["n"] == n_ex and r["kind"] == kind]
            e = next(r for r in cell if r["short"] == "exact")
            alts = "; ".join(f"{r['short']}: {r['ms']:.0f} ms, {100 * r['rel']:+.1f}%" for r in cell if r is not e)
            out.append(f"- EMD at N={n_ex} ({kind}): exact {e['ms']:.0f} ms; {alts}.")
    nbig = max(r["n"] for r in emd)
    if nbig > (max(r["n"] for r in ex) if ex else 0):
        cell = [r for r in emd if r["n"] == nbig]
        out.append(f"- EMD at N={nbig} (no exact value): "
                   + "; ".join(f"{r['kind']}, {r['short']}: {r['ms']:.0f} ms" for r in cell) + ".")
    nf = max(r["n"] for r in fps if r["m"] == r["n"] // 4)
    cell = [r for r in fps if r["n"] == nf and r["m"] == nf // 4]
    proj = cell[0]
    fastest = min(cell, key=lambda r: r["ms"])
    out.append(f"- FPS {nf} -> {nf // 4}: the project's fpsample bucket_fps_kdline_sampling takes {proj['ms']:.2f} ms; "
               + ("it is the fastest here." if fastest is proj else
                  f"'{fastest['name']}' is faster at {fastest['ms']:.2f} ms ({proj['ms'] / fastest['ms']:.2f}x)."))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="sizes 256 and 1024, 3 repeats, 2 s per cell")
    ap.add_argument("--threads", type=int, default=2,
                    help="threads of the multi-threaded rows (torch, cKDTree workers, Open3D); others use 1 "
                         "(default 2)")
    ap.add_argument("--repeats", type=int, default=None, help="timed runs per cell, median kept (default 7, quick 3)")
    ap.add_argument("--budget", type=float, default=None,
                    help="seconds per cell before repeats are cut (default 15, quick 2)")
    ap.add_argument("--kernels", default="chamfer,emd,fps", help="comma list of chamfer, emd, fps")
    ap.add_argument("--sizes", default=None, help="comma list of N (default 256,1024,4096,16384; quick 256,1024)")
    ap.add_argument("--out", default=str(REPO / "results/bench/kernels.md"))
    args = ap.parse_args(argv)
    args.repeats = args.repeats or (3 if args.quick else 7)
    args.budget = args.budget or (2.0 if args.quick else 15.0)
    sizes = ([int(v) for v in args.sizes.split(",")] if args.sizes else
             [256, 1024] if args.quick else [256, 1024, 4096, 16384])
    set_threads(1)
    kernels = set(args.kernels.split(","))
    busy = load_note()
    clouds = Clouds()
    md = ["# Chamfer, EMD and FPS kernels against alternatives", "",
          f"{os.cpu_count()} cores; every row runs on 1 thread unless its threads column says otherwise (--threads "
          f"{args.threads} for the multi-threaded rows: torch, cKDTree workers, Open3D); "
          f"load average at the start {os.getloadavg()[0]:.1f} (other work inflates the numbers). {_versions()}.",
          f"Times: median of up to {args.repeats} runs after a warm-up, fewer where one run is long "
          f"({args.budget:g} s per cell). Clouds: procedural vehicles in the canonical frame (car length 1).", "",
          *([busy, ""] if busy else [])]
    ch = emd = fps = None
    if "chamfer" in kernels:
        rows, ch = bench_chamfer(clouds, sizes, args.threads, args.repeats, args.budget)
        md += ["## Chamfer (different cars, N points each)", "",
               "Reference: the project's evaluation metric. 'rel. diff': |value - reference| / reference.", "",
               *rows, ""]
    if "emd" in kernels:
        rows, emd, skipped = bench_emd(clouds, sizes, args.threads, args.repeats, args.budget)
        md += ["## EMD (mean distance under the optimal bijection)", "",
               "Reference: the exact assignment. emd_approx is an upper bound (a true bijection), Sinkhorn a lower "
               "estimate. Not run: " + ("; ".join(skipped) if skipped else "nothing") + f" (exact assignment above "
               f"{EXACT_EMD_MAX} points: 2 GiB float64 cost matrix at 16384 and O(N^3) time; tensorized Sinkhorn above "
               f"{SINKHORN_MAX}: several 1 GiB N x N matrices, and geomloss's online backend needs pykeops).", "",
               "Note: `emd_approx`'s docstring says its defaults are 'leaf 512, 4 passes' and its error table is for "
               "passes=4, but the signature's default is passes=2; both are timed here.", "", *rows, ""]
    if "fps" in kernels:
        cases = [(n, n // 4, "M = N/4") for n in sizes] + [(1324, 1024, "refiner, cpu preset (300 input + 1024 dense)")]
        if not args.quick:
            cases.append((17384, 16384, "refiner, paper preset (1000 input + 16384 dense)"))
        rows, fps = bench_fps(clouds, cases, args.repeats, args.budget)
        md += ["## Farthest point sampling", "",
               "The project uses fpsample's `bucket_fps_kdline_sampling` (bucket KD-tree QuickFPS, height "
               "`_bucket_height(N)`); its first pick is not `start_idx` (fpsample 1.0.2 quirk, see vpcnet/fps.py), so "
               "exactness is checked from each implementation's own first pick. Reference radius: the torch loop "
               "`vpcnet.fps.fps_reference`'s (start 0).", "", *rows, ""]
    if ch and emd and fps:
        md += ["## Findings (from the numbers above)", "", *_findings(ch, emd, fps, args.threads), ""]
    write_report(args.out, md, dict(vars(args)), [sys.argv[0], *(argv if argv is not None else sys.argv[1:])])
    return 0


if __name__ == "__main__":
    sys.exit(main())
