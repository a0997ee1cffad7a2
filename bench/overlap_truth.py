"""The overlap ratio R_o against its truth on a simulated drive, where every vehicle's mesh is known.

For every Car crop of the drive with at least one return and its box centre 5-45 m from the sensor (the
range bins below), the **true** R_o is the share of the area of the vehicle's mesh that the sensor sees:
``--samples`` points drawn uniformly on the mesh (``gt/<track_id>.ply``, mapped into the sensor frame
with the crop's labelled box by ``kitti_io.canonical.from_canonical``), a ray cast from the sensor to
each through the frame's whole scene, rebuilt by ``kitti_io.sim.drive.frame_scene`` exactly as the
simulation scanned it (street, buildings, poles, trees and every nearby vehicle at that time), and a
sample counted as seen when the first hit is the vehicle itself within ``HIT_TOL`` of the sample, and
the sample lies within the scanner's vertical field of view (between the lowest and the highest ring,
-24.8 to +2.0 deg) and its maximum range (120 m): the area a perfect HDL-64E of that field of view would
observe, whatever its return probabilities (glass, dark paint and dropout lose returns, not area).

The estimators (``harness.metrics.overlap.visible_overlap``, the default ``visible``, and the old ``coverage``,
``harness.protocols.completeness.overlap_ratio``) are run on two surfaces placed in the labelled box: the
completion of the shipped VPC-Net (``harness.completion.completer``, cached as ``harness completeness`` caches it)
and the true shape (``gt/<track_id>.npy``, 16,384 canonical points, thinned to the completion's 1,024 by
farthest point sampling): the second separates the estimator's own error from the completion's.

Writes ``OUT/overlap_truth.md`` (median absolute and signed error against the truth per range bin and
per points-per-crop bin, per estimator and surface) and ``OUT/overlap_truth.csv`` (one row per crop).
The truth is cached in ``--cache`` (default ``~/.cache/vpc-harness/overlap_truth``), as are the
completions.

    python bench/overlap_truth.py [--seq sim_00] [--frames A-B] [--samples 20000] [--out results/overlap]
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import REPO, load_average  # noqa: E402

RANGE_BINS = [5.0, 15.0, 25.0, 35.0, 45.0]
POINT_BINS = [1, 10, 30, 100, 300, 1000, np.inf]  # the 1-10 bin is reported, outside the target
HIT_TOL = 0.02  # metres: a first hit this close to the sample is the sample itself
TRUTH_VERSION = 1  # bump when the truth's definition changes: cached truths are then recomputed
TARGET = 0.05
ESTIMATORS = ("visible", "coverage")
SURFACES = ("vpcnet", "gt")
DEFAULT_CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "vpc-harness" / "overlap_truth"


def _bin_labels(edges) -> list[str]:
    return [f"{edges[i]:g}-{edges[i + 1]:g}" if np.isfinite(edges[i + 1]) else f">{edges[i]:g}"
            for i in range(len(edges) - 1)]


def sim_setup(drive):
    """(street, {kitti track id: street vehicle id}, sim.json) of a simulated drive."""
    from kitti_io.errors import DataError
    from kitti_io.sim.drive import RATE_HZ, SIM_VERSION
    from kitti_io.sim.street import make_street

    manifest = Path(drive.root) / "sim.json"
    if not manifest.is_file():
        raise DataError(manifest, "not a simulated drive: the truth needs the simulation's scene")
    sim = json.loads(manifest.read_text())
    if sim.get("version") != SIM_VERSION or not sim.get("complete"):
        raise DataError(manifest,
                        f"made by simulator version {sim.get('version')} (this one is {SIM_VERSION}) or unfinished")
    street = make_street(int(sim["seed"]), int(sim["frames"]), RATE_HZ)
    veh = pd.read_csv(Path(drive.root) / "gt" / "vehicles.csv")
    return street, dict(zip(veh["track_id"].astype(int), veh["street_vehicle"].astype(int))), sim


def fov_mask(points: np.ndarray) -> np.ndarray:
    """(N,) bool: sensor-frame points inside the HDL-64E's vertical field of view and maximum range."""
    from kitti_io.sim.scanners import HDL64E, HDL64E_ELEVATIONS_DEG

    el = np.degrees(np.arctan2(points[:, 2], np.hypot(points[:, 0], points[:, 1])))
    r = np.linalg.norm(points, axis=1)
    return (el >= min(HDL64E_ELEVATIONS_DEG)) & (el <= max(HDL64E_ELEVATIONS_DEG)) & (r <= HDL64E().max_range)


def crop_truth(scene, pose: np.ndarray, target_id: int, vertices: np.ndarray, triangles: np.ndarray,
               samples: int, seed: int) -> dict:
    """The true visible-area fraction of one vehicle in one frame.

    Args:
        scene: the frame's :class:`kitti_io.sim.scanners.Scene` (world frame).
        pose: (4, 4) world-from-velodyne pose of the sensor in that frame.
        target_id: the vehicle's object id in ``scene``.
        vertices: (V, 3) its mesh in the velodyne frame; triangles: (F, 3).

    Returns:
        ``{"truth": seen share, "truth_self": share not self-occluded (other objects ignored), "truth_fov":
        share inside the field of view}``, all over the whole mesh area.
    """
    from kitti_io.sim.sampling import sample_surface
    from kitti_io.sim.scanners import Scene

    p = sample_surface(vertices, triangles, samples, seed=seed)
    fov = fov_mask(p)
    o = pose[:3, 3]
    d = p @ pose[:3, :3].T  # world-frame direction from the sensor to each sample
    dist = np.linalg.norm(d, axis=1)
    rays = np.hstack([np.broadcast_to(o, d.shape), d / dist[:, None]])
    h = scene.cast_rays(rays)
    seen = h.hit & (h.object_id == target_id) & (np.abs(h.t - dist) < HIT_TOL)
    alone = Scene()
    alone.add_mesh(vertices, triangles, 1)
    rays0 = np.hstack([np.zeros_like(p), p / np.linalg.norm(p, axis=1)[:, None]])
    h0 = alone.cast_rays(rays0)
    self_seen = h0.hit & (np.abs(h0.t - np.linalg.norm(p, axis=1)) < HIT_TOL)
    return {"truth": float((seen & fov).mean()), "truth_self": float((self_seen & fov).mean()),
            "truth_fov": float(fov.mean())}


def _truth_cache_path(cache: Path, drive, sim: dict, frames: list[int], samples: int) -> Path:
    h = hashlib.sha256(json.dumps({"sim": sim, "frames": frames, "samples": samples, "tol": HIT_TOL,
                                   "version": TRUTH_VERSION, "bins": RANGE_BINS}, sort_keys=True).encode())
    return cache / f"truth_{drive.name}_{h.hexdigest()[:16]}.csv"


def load_crops_with_truth(drive, frames: list[int] | None, samples: int, cache: Path, progress: bool = True):
    """The crops in the range bins with their truth: (table, {(frame, track_id): Crop}).

    The truth is read from, or written to, a CSV in ``cache`` keyed by the drive's sim.json, the frames,
    ``samples`` and this script's truth version.
    """
    import open3d as o3d
    from tqdm import tqdm

    from harness.inputs.crops import load_crops
    from kitti_io.canonical import from_canonical
    from kitti_io.sim.drive import RATE_HZ, frame_scene
    from kitti_io.sim.street import VEHICLE_ID_BASE

    street, street_id, sim = sim_setup(drive)
    cs = load_crops(drive, frames, ("Car",), 1, progress)
    keys = [k for k in sorted(cs.crops) if len(cs.crops[k].points) >= 1
            and RANGE_BINS[0] <= np.hypot(*cs.crops[k].box.center[:2]) < RANGE_BINS[-1]]
    path = _truth_cache_path(cache, drive, sim, cs.frames, samples)
    if path.is_file():
        table = pd.read_csv(path)
        if [tuple(x) for x in table[["frame", "track_id"]].to_numpy()] == keys:
            return table, cs.crops
    rows = []
    gt = Path(drive.root) / "gt"
    meshes = {}
    by_frame: dict[int, list] = {}
    for k in keys:
        by_frame.setdefault(k[0], []).append(k)
    for f in tqdm(sorted(by_frame), desc="truth (ray casting)", unit="frame", disable=not progress):
        scene, _ = frame_scene(street, f)
        pose = street.ego_pose(f / RATE_HZ)
        for k in by_frame[f]:
            c = cs.crops[k]
            if c.track_id not in meshes:
                m = o3d.io.read_triangle_mesh(str(gt / f"{c.track_id}.ply"))
                meshes[c.track_id] = (np.asarray(m.vertices, dtype=np.float64), np.asarray(m.triangles, dtype=np.int64))
            v, t = meshes[c.track_id]
            tr = crop_truth(scene, pose, VEHICLE_ID_BASE + street_id[c.track_id], from_canonical(v, c.box), t,
                            samples, seed=f * 100003 + c.track_id)
            rows.append({"frame": f, "track_id": c.track_id, "num_points": len(c.points),
                         "range": float(np.hypot(*c.box.center[:2])), "occlusion": c.occlusion, **tr})
    table = pd.DataFrame(rows)
    cache.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    table.to_csv(tmp, index=False)
    os.replace(tmp, path)
    return table, cs.crops


def surfaces(drive, crops: dict, keys: list, cache: Path, progress: bool = True) -> dict[str, list[np.ndarray]]:
    """{"vpcnet": completions, "gt": true shapes (1,024 FPS points)} per crop of ``keys``, velodyne frame."""
    from harness.completion.completer import complete_cached, make_completer
    from harness.inputs.box_sources import BoxSource
    from kitti_io.canonical import from_canonical
    from vpcnet.fps import farthest_point_sampling

    completer = make_completer("vpcnet", None, "cpu", 32, 1024, cache / "completions")
    items = [(crops[k].points[:, :3], crops[k].box) for k in keys]
    done = complete_cached(completer, items, cache / "completions", json.dumps(BoxSource().settings(), sort_keys=True),
                           progress=progress)
    gt_dir = Path(drive.root) / "gt"
    shapes, out = {}, []
    for k, comp in zip(keys, done):
        tid = crops[k].track_id
        if tid not in shapes:
            q = np.load(gt_dir / f"{tid}.npy").astype(np.float64)
            shapes[tid] = q[farthest_point_sampling(q, len(comp))]
        out.append(from_canonical(shapes[tid], crops[k].box))
    return {"vpcnet": done, "gt": out, "completer": completer}


def estimate(partial: np.ndarray, surface: np.ndarray, params=None) -> dict:
    """Both estimators on one crop: {visible, visible_vis, visible_fp, coverage}."""
    from harness.metrics.overlap import visible_overlap
    from harness.protocols.completeness import overlap_ratio

    v = visible_overlap(partial, surface, params=params)
    return {"visible": v.ratio, "visible_vis": v.visible, "visible_fp": v.footprint,
            "coverage": overlap_ratio(partial, surface).ratio}


def error_tables(df: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """Per bin (range, points) and per estimator x surface: crops, median |error|, median error."""
    out = {}
    for col, edges, name in (("range", RANGE_BINS, "range (m)"), ("num_points", POINT_BINS, "points per crop"),
                             ("occlusion", [0, 1, 2, 3], "occlusion label")):
        labels = ["0 (visible)", "1 (partly)", "2 (largely)"] if col == "occlusion" else _bin_labels(edges)
        cut = pd.cut(df[col], edges, right=False, labels=labels)
        rows = []
        for label, g in df.groupby(cut, observed=False):
            row = {name: label, "crops": len(g), "true R_o (median)": g["truth"].median()}
            for s in SURFACES:
                for e in ESTIMATORS:
                    err = g[f"{e}_{s}"] - g["truth"]
                    row[f"{e} {s} |err|"] = err.abs().median()
                    row[f"{e} {s} err"] = err.median()
            rows.append(row)
        out[name] = pd.DataFrame(rows)
    return out


def _fmt(t: pd.DataFrame) -> str:
    return t.to_markdown(index=False, floatfmt=".3f")


def main(argv=None) -> int:
    from harness.metrics.overlap import ScanGrid, VisibleParams
    from kitti_io.provenance import write_report
    from kitti_io.sequences import open_sequence

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seq", default="sim_00", help="a simulated drive (default sim_00)")
    ap.add_argument("--sim-root", default=None, help="KITTI root holding it (default: the simulation cache)")
    ap.add_argument("--frames", default=None, help="inclusive frame range A-B (default: every frame)")
    ap.add_argument("--samples", type=int, default=20000, help="mesh samples per crop for the truth (default 20000)")
    ap.add_argument("--cache", default=str(DEFAULT_CACHE), help=f"truth and completion cache (default {DEFAULT_CACHE})")
    ap.add_argument("--out", default=str(REPO / "results" / "overlap"))
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    from harness.inputs.crops import parse_frames

    t0 = time.time()
    from kitti_io.sim import ensure_sim_drive  # a sim_NN name: made in the cache on first use
    drive = open_sequence(args.seq, args.sim_root, make_sim=ensure_sim_drive)
    frames = parse_frames(args.frames, drive)
    cache = Path(args.cache).expanduser()
    table, crops = load_crops_with_truth(drive, frames, args.samples, cache, not args.quiet)
    keys = [tuple(int(v) for v in x) for x in table[["frame", "track_id"]].to_numpy()]
    surf = surfaces(drive, crops, keys, cache, not args.quiet)
    params = VisibleParams()
    rows = []
    for i, k in enumerate(keys):
        p = crops[k].points[:, :3]
        row = {}
        for s in SURFACES:
            for name, v in estimate(p, surf[s][i], params).items():
                row[f"{name}_{s}"] = v
        rows.append(row)
    df = pd.concat([table.reset_index(drop=True), pd.DataFrame(rows)], axis=1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "overlap_truth.csv", index=False, float_format="%.5f")
    tabs = error_tables(df)

    targeted = [t[(t["crops"] > 0) & (t.iloc[:, 0] != "1-10")] for k, t in tabs.items() if k != "occlusion label"]
    worst = {s: max(float(t[f"visible {s} |err|"].max()) for t in targeted) for s in SURFACES}
    grid = ScanGrid.hdl64e()
    completer = surf["completer"]
    md = [f"# Overlap ratio R_o against the truth on {drive.name}", "",
          f"{len(df)} Car crops with at least one return and a box centre 5-45 m away, frames "
          f"{frames[0]}-{frames[-1]} of {drive.name} (every such crop, no subset). Truth: the share of the "
          f"vehicle mesh's area that the sensor sees through the frame's whole scene, by ray casting "
          f"{args.samples} uniform mesh samples per crop (seen: the first hit is the vehicle within {HIT_TOL} m "
          "of the sample, inside the HDL-64E's vertical field of view -24.8..+2.0 deg and 120 m).", "",
          "Estimators: `visible` (the new default, `harness.metrics.overlap.visible_overlap`) and `coverage` (the old "
          "one, `harness.protocols.completeness.overlap_ratio`: the share of completion points within 2 x the "
          "completion's "
          "median spacing of an input point). Surfaces: `vpcnet` = the shipped VPC-Net's completion "
          f"({completer.info.get('name')}, sha256 `{completer.fingerprint[:16]}`) in the labelled box; `gt` = "
          "the true shape in the labelled box, 1,024 FPS points of gt/<track_id>.npy (estimator error alone).", "",
          "`visible` parameters (harness.metrics.overlap.VisibleParams, chosen on sim_00): "
          + ", ".join(f"{k} {v:g}" for k, v in asdict(params).items())
          + f"; beam grid HDL-64E (azimuth step {np.degrees(grid.azimuth_step):.4f} deg, {grid.n_rings} rings).", "",
          "Errors are estimate - truth per crop; `|err|` is the median absolute error, `err` the median signed "
          f"error. Target: median |err| <= {TARGET} in every range bin and every points bin from 10 points up, "
          "for `visible` on the VPC-Net completions.", "",
          f"Worst bin of `visible`: {worst['vpcnet']:.3f} on VPC-Net completions, {worst['gt']:.3f} on the true "
          f"shapes ({'met' if worst['vpcnet'] <= TARGET else 'NOT met'} on VPC-Net).", "",
          "How the parameters were chosen (on this drive only, never on real KITTI data; harness/metrics/overlap.py): "
          "each "
          "part on the true shapes against per-point ray casting on the meshes, the visibility part where its "
          "visible share matches the meshes' self-visibility, the footprint part where, applied to the exactly "
          "visible points, it matches the scene's visibility. The `gt` rows keep about +0.02 of their own: "
          "farthest point sampling puts fewer points than area would into narrow hidden crevices (wheel arches), "
          "so 1,024 FPS points over-represent the seen area a little.", "",
          "## By range", "", _fmt(tabs["range (m)"]), "",
          "## By points per crop (the 1-10 bin is outside the target)", "",
          _fmt(tabs["points per crop"]), "",
          "## By the simulation's occlusion label (outside the target)", "",
          "The label comes from probe rays at each vehicle (kitti_io.sim.drive): 0 when under 10 % of them first hit "
          "another object, 1 under 50 %, 2 otherwise.", "", _fmt(tabs["occlusion label"]), "",
          "## Truth", "",
          f"Median true R_o {df['truth'].median():.3f}; ignoring other objects (self-occlusion and field of view "
          f"only) {df['truth_self'].median():.3f}; share inside the field of view {df['truth_fov'].median():.3f}.", "",
          f"Load average at the end: {load_average()}; wall time {time.time() - t0:.0f} s."]
    write_report(out / "overlap_truth.md", md,
                 {"seq": drive.name, "samples": args.samples, "frames": f"{frames[0]}-{frames[-1]}"},
                 [sys.argv[0], *(sys.argv[1:] if argv is None else argv)])
    return 0


if __name__ == "__main__":
    sys.exit(main())
