"""Scan-to-model registration: choosing its parameters on simulated data (not a test).

Registers each vehicle between adjacent frames with a raw partial crop as the source and the completion
of the same vehicle in the other frame as the target (:mod:`harness.protocols.scan_to_model`), and compares the
variants of the protocol, built up one step at a time, with the completed-to-completed protocol
(:func:`harness.protocols.pair_task.register_pair`) and the partial-to-partial one. Writes
``results/bench/scan_to_model.md``.

- Choosing: on ``sim_00`` only (the simulated drive, made in the sim cache on first use). Its vehicles
  never turn and its ego drives straight, so every ground-truth rotation is the identity, which would
  reward any method that does not rotate. The choice is therefore made on ``sim_00`` with a simulated
  ego turn: each pair's frame b (crop, completion and ground truth) is rotated about the sensor's
  vertical axis by a yaw drawn uniformly from +-``--ego-yaw`` degrees (``default_rng([7, track_id,
  frame_a])``; real adjacent KITTI pairs turn by up to ~1.4 deg). Rotating the completion instead of
  completing the rotated crop is exact up to the estimated box's yaw wrap at +-90 deg. The chosen
  variant is the one with the lowest mean rotation error of the ``best`` direction for VPC-Net (the
  rule is fixed before the run; see the table).
- Evaluation only: the chosen and the naive variant once on the real ``tracking_0000`` (all pairs),
  reported in a separate section that played no part in the choice.

Completions: shipped ``vpcnet`` cpu weights and the ``template``, made in the ``estimated`` boxes
(:class:`harness.inputs.box_sources.BoxSource`), cached under ``--cache``.

    python bench/scan_to_model.py [--pairs 300] [--workers 2] [--ego-yaw 1.5] [--kitti-root ../shared/data/kitti]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from multiprocessing import get_context
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

# The ladder of variants, each adding one step to the one before (names as in the table).
def variants():
    from harness.protocols.scan_to_model import NAIVE_PARAMS, ScanToModelParams

    v = {"naive: centred, p2p, 0.05 m (6-DOF)": NAIVE_PARAMS}
    p = ScanToModelParams(dof="6", start="visible", icp_target="visible", method="point_to_point", kernel="none",
                          gates=(0.05,), min_points_rotation=0)
    v["visible-part start, p2p, 0.05 m"] = p
    p = replace(p, method="point_to_plane")
    v["+ point-to-plane"] = p
    p = replace(p, gates=(0.5, 0.2, 0.1, 0.05))
    v["+ coarse-to-fine 0.5/0.2/0.1/0.05 m"] = p
    p = replace(p, dof="4")
    v["+ yaw-only (4-DOF)"] = p
    p = replace(p, min_points_rotation=100)
    v["+ translation only below 100 points"] = p
    v["  (+ Tukey, k = 0.5 gate)"] = replace(p, kernel="tukey", kernel_scale=0.5)
    v["  (+ view refined from the estimated sensor)"] = replace(p, refine_view=True)
    v["  (ICP onto the whole model)"] = replace(p, icp_target="full")
    v["+ yaw hypotheses -10..10 step 5, fitness"] = replace(p, yaw_hypotheses_deg=(-10, -5, 0, 5, 10))
    v["  (yaw hypotheses, truncated cost)"] = replace(p, yaw_hypotheses_deg=(-10, -5, 0, 5, 10), criterion="cost")
    return v


# ------------------------------------------------------------------------------------------- data


def load_pairs(seq: str, root, cache: Path) -> tuple[dict, str]:
    """Crops, estimated-box completions (vpcnet, template) and gt motion of every registrable pair."""
    from harness.completion.completer import complete_cached, make_completer
    from harness.inputs.box_sources import BoxSource
    from harness.inputs.crops import load_crops
    from harness.metrics.rotations import gt_motion
    from harness.protocols.icp import MIN_POINTS
    from kitti_io.sequences import open_sequence
    from kitti_io.sim import ensure_sim_drive  # a sim_NN name: made in the cache on first use
    drive = open_sequence(seq, root, make_sim=ensure_sim_drive)
    cs = load_crops(drive, progress=False)
    bs = BoxSource("estimated")
    keys = []
    for r in cs.pairs.itertuples():
        a, b = cs.crops[(int(r.frame_a), int(r.track_id))], cs.crops[(int(r.frame_b), int(r.track_id))]
        if min(len(a.points), len(b.points)) >= MIN_POINTS:
            keys.append((int(r.track_id), int(r.frame_a), int(r.frame_b)))
    need = sorted({(fa, t) for t, fa, _ in keys} | {(fb, t) for t, _, fb in keys})
    items = [(cs.crops[k].points[:, :3], cs.completion_box(k, bs)) for k in need]
    tag = json.dumps(bs.settings(), sort_keys=True)
    data = {"keys": keys, "partial": {k: cs.crops[k].points[:, :3].astype(np.float64) for k in need},
            "gt": {k: gt_motion(cs.crops[(k[1], k[0])].box, cs.crops[(k[2], k[0])].box) for k in keys}}
    for m in ("vpcnet", "template"):
        comp = make_completer(m, None, "cpu", 32, 1024, cache_dir=cache / m)
        data[m] = dict(zip(need, complete_cached(comp, items, cache / m, tag, chunk=64, progress=False)))
    desc = (f"{drive.name} ({drive.root}): {len(cs.crops)} Car crops, {len(cs.pairs)} adjacent pairs, "
            f"{len(keys)} with >= {MIN_POINTS} points in both crops")
    return data, desc


# ------------------------------------------------------------------------------------- the worker

_D: dict = {}


def _init(data: dict) -> None:
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    _D.clear()
    _D.update(data)


def _yawm(deg: float) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _job(args):
    """One pair, one model, one protocol ('c2c': completed-to-completed and partial-partial)."""
    from harness.protocols.pair_task import register_pair
    from harness.protocols.scan_to_model import register_pair_scan_to_model

    key, model, params, ego_yaw = args
    tid, fa, fb = key
    pa, pb = _D["partial"][(fa, tid)], _D["partial"][(fb, tid)]
    ca, cb = _D[model][(fa, tid)], _D[model][(fb, tid)]
    R, t = _D["gt"][key]
    if ego_yaw:
        Rz = _yawm(np.random.default_rng([7, tid, fa]).uniform(-ego_yaw, ego_yaw))
        pb, cb, R, t = pb @ Rz.T, cb @ Rz.T, Rz @ R, Rz @ t
    if params == "c2c":
        r = register_pair(pa, pb, ca, cb, R, t)
        return {"partial-partial": (r["rot_err_partial"], r["trans_err_partial"]),
                "completed-completed": (r["rot_err_complete"], r["trans_err_complete"])}
    r = register_pair_scan_to_model(pa, pb, ca, cb, R, t, params)
    return {d: (r[f"rot_err_s2m_{d}"], r[f"trans_err_s2m_{d}"]) for d in ("ab", "ba", "best")}


def _stats(rows: list[dict], k: str) -> tuple[float, float, float]:
    a = np.array([r[k] for r in rows])
    return float(np.median(a[:, 0])), float(a[:, 0].mean()), float(a[:, 1].mean())


def evaluate(pool, data, keys, models, named, ego_yaw) -> dict:
    """{(model, variant, direction): (median E_R, mean E_R, mean E_T)}, plus the wall seconds per variant."""
    out = {}
    for model in models:
        for name, params in named.items():
            t0 = time.perf_counter()
            rows = pool.map(_job, [(k, model, params, ego_yaw) for k in keys], chunksize=4)
            for d in rows[0]:
                out[(model, name, d)] = _stats(rows, d)
            out[(model, name, "seconds")] = time.perf_counter() - t0
            print(f"{model} {name}: "
                  + "; ".join(f"{d} {np.round(out[(model, name, d)], 3).tolist()}" for d in rows[0]),
                  flush=True)
    return out


def table(res, models, names, refs=True) -> list[str]:
    lines = ["| variant | model | direction | E_R median (deg) | E_R mean (deg) | E_T mean (m) |",
             "|---|---|---|---:|---:|---:|"]
    for model in models:
        if refs:
            for d in ("completed-completed", "partial-partial"):
                m, a, t = res[(model, "reference", d)]
                lines.append(f"| reference: {d} (harness.protocols.pair_task) | {model} | a -> b | {m:.2f} | {a:.2f} "
                             f"| {t:.3f} |")
        for name in names:
            for d in ("ab", "ba", "best"):
                m, a, t = res[(model, name, d)]
                lines.append(f"| {name} | {model} | {d} | {m:.2f} | {a:.2f} | {t:.3f} |")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pairs", type=int, default=300, help="sim_00 pairs drawn with seed 0 (0: all)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--ego-yaw", type=float, default=1.5, help="simulated ego turn, +- degrees (uniform)")
    ap.add_argument("--kitti-root",
                    default=os.environ.get("KITTI_ROOT", str(REPO.parent / "shared" / "data" / "kitti")))
    ap.add_argument("--cache", default=str(Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
                                            / "vpc-harness" / "bench_scan_to_model"))
    ap.add_argument("--out", default=str(REPO / "results" / "bench" / "scan_to_model.md"))
    args = ap.parse_args(argv)
    from harness.protocols.scan_to_model import NAIVE_PARAMS
    from kitti_io.provenance import write_report

    t_start = time.perf_counter()
    cache = Path(args.cache)
    sim, sim_desc = load_pairs("sim_00", None, cache / "sim_00")
    keys = sim["keys"]
    if args.pairs and len(keys) > args.pairs:
        idx = np.sort(np.random.default_rng(0).choice(len(keys), args.pairs, replace=False))
        keys = [keys[i] for i in idx]
    named = variants()
    models = ("vpcnet", "template")
    ctx = get_context("spawn")
    with ctx.Pool(min(args.workers, 2), initializer=_init, initargs=(sim,)) as pool:
        res_turn = evaluate(pool, sim, keys, models, {"reference": "c2c", **named}, args.ego_yaw)
        chosen_name = min(named, key=lambda n: (res_turn[("vpcnet", n, "best")][1], n))
        few = {"reference": "c2c", named_first(named): NAIVE_PARAMS, chosen_name: named[chosen_name]}
        res_flat = evaluate(pool, sim, keys, models, few, 0.0)
    chosen = named[chosen_name]

    kitti_lines = []
    if (Path(args.kitti_root) / "tracking").is_dir():
        real, real_desc = load_pairs("tracking_0000", args.kitti_root, cache / "tracking_0000")
        with ctx.Pool(min(args.workers, 2), initializer=_init, initargs=(real,)) as pool:
            res_real = evaluate(pool, real, real["keys"], models, few, 0.0)
        kitti_lines = ["", "## tracking_0000: evaluation only, not used for choosing", "",
                       f"Pairs: {real_desc}, all of them. The chosen variant and the naive one, as chosen above; "
                       "nothing here fed back into the choice.", "",
                       *table(res_real, models, [named_first(named), chosen_name])]
    else:
        kitti_lines = ["", "## tracking_0000: evaluation only", "",
                       f"skipped: no KITTI tracking data under {args.kitti_root}"]

    sim_n = f"{len(keys)} of the {len(sim['keys'])} registrable pairs (drawn with numpy default_rng(0))"
    lines = [
        "# Scan-to-model registration: the raw partial of one frame onto the completion of the other",
        "",
        "The source is the raw partial crop of frame a (its velodyne coordinates), the target the completion of the "
        "same vehicle at frame b (estimated boxes, shipped cpu weights); one side carries no box. Protocol and every "
        "parameter: `harness/protocols/scan_to_model.py` (`ScanToModelParams`). Directions: `ab` = partial a onto "
        "completion "
        "b; `ba` = partial b onto completion a, inverted to a -> b; `best` = of the two, the one with the higher "
        "fitness against its model at the last gate, ties by the lower RMSE (no label used). E_R: geodesic "
        "rotation error; E_T: translation error of the a -> b motion in sensor coordinates.",
        "",
        f"## Choosing: sim_00 with a simulated ego turn (+-{args.ego_yaw:g} deg)",
        "",
        f"Pairs: {sim_desc}; {sim_n}. Frame b rotated about the sensor's vertical axis by a yaw drawn uniformly "
        f"from +-{args.ego_yaw:g} deg per pair (sim_00 itself never turns: its ground-truth rotations are all "
        "the identity, which rewards doing nothing). Variants build on the one above; rows in parentheses are "
        "side branches of the row above them. Rule, fixed before the run: the variant with the lowest mean "
        "E_R of `best` for VPC-Net.",
        "",
        *table(res_turn, models, list(named)),
        "",
        f"**Chosen: {chosen_name.strip()}**: "
        f"`ScanToModelParams({', '.join(f'{k}={v!r}' for k, v in chosen.to_dict().items())})`.",
        "",
        "## sim_00 as simulated (no turn; every ground-truth rotation is the identity)",
        "",
        f"Pairs: the same {len(keys)}.",
        "",
        *table(res_flat, models, [named_first(named), chosen_name]),
        *kitti_lines,
        "",
        f"Wall time of the whole run: {time.perf_counter() - t_start:.0f} s ({min(args.workers, 2)} processes).",
    ]
    write_report(args.out, lines, {k: v for k, v in vars(args).items() if k != "out"},
                 ["python", "bench/scan_to_model.py", *(argv if argv is not None else sys.argv[1:])])
    return 0


def named_first(named: dict) -> str:
    return next(iter(named))


if __name__ == "__main__":
    sys.exit(main())
