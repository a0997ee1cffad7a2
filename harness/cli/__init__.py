"""``harness``: register vehicles between frames, partial against completed; measure completeness.

  harness registration --seq S [--kitti-root DIR] [--frames A-B] [--classes Car] [--interval 1]
                       [--model vpcnet|pcn|topnet|3depn|stn|stn_pfe|template] [--weights W] [--preset cpu]
                       [--box-source gt|noisy|estimated|detected] [--noise-xy 0.2] [--noise-yaw 5] [--noise-seed 0]
                       [--heading-prior] [--detect-offset 0.3 --detect-yaw 10 --detect-margin 0.5 --detect-seed 0]
                       [--icp-max-dist 0.05] [--icp-max-iter 100] [--icp open3d|small_gicp|yaw|global]
                       [--icp-method point-to-point|point-to-plane] [--pairs adjacent|first]
                       [--protocol completed|scan-to-model|two-stage] [--workers N | --scheduler tcp://HOST:8786|local:N]
                       [--compare] [--cache DIR] --out DIR
  harness completeness --seq S [same data, model and box options] [--estimator visible|coverage]
                       [--depth-factor F --normal-k K --closing-factor F --dilation-factor F --weight-k K]
                       [--radius M | --radius-factor 2] --out DIR
  harness shape        --seq S [data and box options] [--model vpcnet,pcn,...,template] [--hidden-radius 0.05]
                       [--voxel 0.02] [--taus 0.02,0.05] [--min-hidden 20] [--no-mmd | --mmd-refs 200 |
                       --mmd-folder DIR] [--mmd-forms l1,l2] --out DIR
  harness pose         --seq S [data and box options, default --box-source estimated] [--model vpcnet,pcn,...,template]
                       [--track-heading N] --out DIR   (refine each box fitted to the partial points with the
                       completion; N: then turn boxes where their track says so)
  harness follow       --seq S [--model vpcnet,...,template,template_fit] [--min-points 100] --out DIR
                       (move each crop's points inside its box, complete again: does the completion follow?)
  harness robustness   [--weights vpcnet,pcn@A.pt,B.pt] [--shapes 50] [--points 1024] [--ratios 0.25,0.4,0.6,0.8]
                       [--elevation 0,30] [--threads N] --out DIR
  harness tables       [--results results] --out DIR
  harness export       --seq S [data and box options] [--min-points 1] --out DIR   (the crops in PCN's KITTI
                       layout for other completion methods; their completions come back as --model files:DIR)

``--seq`` takes one name or several: a comma list (``city_00,sim_00``) and ranges ``FIRST..LAST`` over
city_NN, tracking_NNNN and sim_NN (``sim_00..sim_03``, ``city_00..05``, ``tracking_0000..0003``); with more
than one, each runs into ``DIR/<seq>/`` and ``DIR/summary.md`` / ``summary.json`` pool them
(:mod:`harness.protocols.multi`). ``--frames`` applies to every sequence. Registration writes ``DIR/timings.json``
(wall time and peak memory per stage, :mod:`harness.runs.timing`). ``--scheduler`` runs the ICP of the pairs on a
Dask cluster instead of the local pool of ``--workers`` (:mod:`harness.runs.executor`); the results are the same.

Bad input prints one line (``error: <file>: <problem>``) and exits with code 2; ``--debug`` shows the
traceback instead. An interrupted run keeps its finished pairs; the same command continues it. Every
command checks its ``--out`` before any work (:mod:`harness.runs.run_folder`): a file, a path under a file, a
folder that cannot be written, one that holds another command's run, or one another process is
writing (its ``.lock``) is refused with one line; a failed write (a full disk) names its file.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from harness.cli.options import PRESET_HELP, box_source_of, check_model, data_options, field_default, floats, model_list
from harness.runs.run_context import context_from_args
from kitti_io.errors import DataError, FiniteFloat, run_command, sigterm_as_interrupt


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="harness", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (_registration_parser, _completeness_parser, _shape_parser, _pose_parser, _follow_parser,
                _robustness_parser, _tables_parser, _export_parser):
        add(sub)
    return parser


def _registration_parser(sub) -> None:
    """The options of ``harness registration``."""
    from harness.protocols.icp import NORMAL_NEIGHBORS
    from harness.protocols.registration import RegistrationConfig as C

    p = sub.add_parser("registration", help="ICP between frames of a track on partial and completed crops")
    data_options(p)
    p.add_argument("--interval", type=int, default=field_default(C, "interval"),
                   help="frame gap of a pair, frames (default %(default)s)")
    p.add_argument("--icp-max-dist", action=FiniteFloat, default=field_default(C, "icp_max_dist"),
                   help="max correspondence distance, m (default %(default)s)")
    p.add_argument("--icp-max-iter", type=int, default=field_default(C, "icp_max_iter"),
                   help="max ICP iterations (default %(default)s)")
    p.add_argument("--icp", default=field_default(C, "icp"),
                   help="ICP back-end: open3d (default, the published protocol), small_gicp, yaw (the yaw-only solver "
                        "of the scan-to-model protocol, for partial and completed inputs alike) or global (the same "
                        "solver from start yaws of up to +-15 deg, coarse to fine, the lowest truncated cost kept)")
    p.add_argument("--icp-max-turn", action=FiniteFloat, default=field_default(C, "icp_max_turn"),
                   help="global back-end and two-stage coarse stage: drop estimates that turn the vehicle by more than "
                        "this many degrees (default %(default)g)")
    p.add_argument("--still-below", type=int, default=field_default(C, "still_below"), metavar="N",
                   help="give every pair whose sparser crop has fewer than N points the still estimate (identity "
                        "rotation, the partial crops' centroid shift) for partial and completed inputs alike, no ICP "
                        "(default %(default)s: off)")
    p.add_argument("--icp-method", default=field_default(C, "icp_method").replace("_", "-"),
                   help="point-to-point (default, the published protocol) or point-to-plane (target normals from "
                        f"{NORMAL_NEIGHBORS} nearest neighbours)")
    p.add_argument("--pairs", default=field_default(C, "pairs"),
                   help="adjacent (default, the paper's protocol: frame f onto f + interval) or first (the published "
                        "script's pairing: each track's first crop with every later one; no --interval)")
    p.add_argument("--protocol", default=field_default(C, "protocol"),
                   help="completed (default, the paper's: completion onto completion), scan-to-model (each partial "
                        "crop onto the other frame's completion; the partial side carries no box) or two-stage (the "
                        "completions for the coarse alignment with the global solver, the partial crops for the fine "
                        "one)")
    p.add_argument("--no-stability", dest="stability", action="store_false",
                   help="skip the stability rerun (each registered pair registered again with its frame_a points "
                        "moved by a seeded 1e-6 m, to mark the pairs whose error flips: pairs.csv rot_err_*_perturbed, "
                        "unstable_*); it adds about 15%% of CPU time to a default run and 65%% to a scan-to-model run "
                        "(default: on)")
    p.add_argument("--workers", type=int, default=1,
                   help="processes for ICP, one pool for every sequence; results do not depend on it (default 1)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the ICP of the pairs on a dask cluster instead of the local pool: a scheduler address "
                        "(tcp://HOST:8786, workers started with `dask worker tcp://HOST:8786`) or local:N (a "
                        "LocalCluster of N worker processes here); results are identical (default: none, --workers)")
    p.add_argument("--examples", type=int, default=field_default(C, "n_examples"),
                   help="rows of the Table-5 style example table (default %(default)s)")
    p.add_argument("--compare", action="store_true",
                   help="run the model and the template in every box source (gt, noisy, estimated, detected), each "
                        "into DIR/<variant>/, side by side in DIR/summary.md (default: off)")


def _completeness_parser(sub) -> None:
    """The options of ``harness completeness``."""
    from harness.protocols.completeness import CompletenessConfig as C

    p = sub.add_parser("completeness", help="overlap ratio R_o = S_p / S_c of every crop")
    data_options(p)
    p.add_argument("--estimator", default=field_default(C, "estimator"),
                   help="visible (default: area share of the completion visible from the sensor and inside the "
                        "returns' angular footprint) or coverage (share of completion points near an input point; "
                        "grows with the number of input points)")
    p.add_argument("--radius", action=FiniteFloat, default=None,
                   help="coverage: radius in metres (default: relative, see --radius-factor)")
    p.add_argument("--radius-factor", action=FiniteFloat, default=field_default(C, "radius_factor"),
                   help="coverage: radius as a multiple of the completion's median point spacing (default %(default)g)")
    from harness.metrics.overlap import VisibleParams

    vp = VisibleParams()
    p.add_argument("--depth-factor", action=FiniteFloat, default=vp.depth_factor,
                   help="visible: a ray deeper than this many completion spacings inside the completed solid hides "
                        f"its point (default {vp.depth_factor:g})")
    p.add_argument("--normal-k", type=int, default=vp.normal_k,
                   help=f"visible: neighbours of the normal fit (default {vp.normal_k})")
    p.add_argument("--closing-factor", action=FiniteFloat, default=vp.closing_factor,
                   help=f"visible: footprint closing radius in return spacings (default {vp.closing_factor:g})")
    p.add_argument("--dilation-factor", action=FiniteFloat, default=vp.dilation_factor,
                   help=f"visible: footprint dilation radius in return spacings (default {vp.dilation_factor:g})")
    p.add_argument("--weight-k", type=int, default=vp.weight_k,
                   help=f"visible: neighbours of the area weights, 0 for equal weights (default {vp.weight_k})")


def _shape_parser(sub) -> None:
    """The options of ``harness shape``."""
    p = sub.add_parser("shape", help="shape scores of every model on real crops: hidden-surface recall, Fidelity, MMD, "
                                     "Consistency (and against the truth on simulated drives)")
    from harness.protocols.shape import DEFAULT_MODELS
    from harness.protocols.shape import ShapeConfig as C

    data_options(p, models=DEFAULT_MODELS)
    p.add_argument("--hidden-radius", action=FiniteFloat, default=field_default(C, "hidden_radius"),
                   help="aggregated points within this many car lengths of the frame's input count as seen (default "
                        "%(default)s)")
    p.add_argument("--voxel", action=FiniteFloat, default=field_default(C, "voxel"),
                   help="grid that thins the hidden set, car lengths (default %(default)s)")
    p.add_argument("--taus", default=",".join(f"{t:g}" for t in field_default(C, "taus")),
                   help="recall thresholds, car lengths (default %(default)s)")
    p.add_argument("--min-hidden", type=int, default=field_default(C, "min_hidden"),
                   help="fewest hidden points for a hidden score (default %(default)s)")
    p.add_argument("--no-mmd", action="store_true", help="skip MMD (default: MMD is computed)")
    p.add_argument("--mmd-refs", type=int, default=field_default(C, "mmd_refs"),
                   help="procedural test-split shapes in the MMD reference set (default %(default)s)")
    p.add_argument("--mmd-folder", default=None,
                   help="a folder of reference cars for MMD, e.g. ShapeNet cars (default: none, the --mmd-refs "
                        "procedural shapes)")
    p.add_argument("--mmd-forms", default=",".join(field_default(C, "mmd_forms")),
                   help="Chamfer forms of MMD: l1 (PCN), l2 (PoinTr), or both (default l1,l2)")


def _follow_parser(sub) -> None:
    """The options of ``harness follow`` (labelled boxes only: the points move inside them)."""
    from harness.protocols.follow import DEFAULT_MODELS, FollowConfig

    p = sub.add_parser("follow", help="follow score: move each crop's points inside its box (yaw, shift, scale, "
                                      "180-deg turn), complete again, and measure how far the completion moves")
    p.add_argument("--seq", required=True, help="one sequence: tracking_NNNN, city_NN, sim_NN, a raw drive name, "
                                                "object / object:A-B or pcn:DIR")
    p.add_argument("--kitti-root", default=None, help="KITTI root (default: $KITTI_ROOT)")
    p.add_argument("--frames", default=None, help="inclusive frame range A-B (default: every frame with a scan)")
    p.add_argument("--classes", default=None, help="comma-separated classes (default: Car)")
    p.add_argument("--model", default=None,
                   help="comma list of completion models: networks, NAME@WEIGHTS, template, template_fit, "
                        "package.module:factory (not files:DIR, whose completions cannot be made for moved crops) "
                        f"(default {','.join(DEFAULT_MODELS)}); the input itself is always scored")
    p.add_argument("--preset", default=field_default(FollowConfig, "preset"), help=PRESET_HELP + "NAME@WEIGHTS")
    p.add_argument("--min-points", type=int, default=field_default(FollowConfig, "min_points"),
                   help="fewest points of a crop to be moved and scored (default %(default)s)")
    p.add_argument("--batch", type=int, default=field_default(FollowConfig, "batch"),
                   help="crops per network forward pass (default %(default)s)")
    p.add_argument("--out", required=True, help="output folder (one run per folder; locked while the run works)")
    p.add_argument("--cache", default=None,
                   help="completion cache folder, shareable between runs (default: DIR/completions)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--debug", action="store_true", help="show tracebacks")


def cmd_follow(args, argv) -> int:
    from harness.protocols.follow import DEFAULT_MODELS, FollowConfig, run_follow
    from harness.runs.sequence_list import open_one, parse_sequences
    from kitti_io.crops import parse_classes

    models = model_list(args, DEFAULT_MODELS, "harness follow")
    cfg = FollowConfig(models=models, preset=args.preset, classes=parse_classes(args.classes),
                       min_points=args.min_points, batch=args.batch)
    names = parse_sequences(args.seq)
    if len(names) > 1:
        raise DataError(None, f"harness follow takes one sequence, got {len(names)}; run it once per sequence")
    drive, frames = open_one(names[0], args.kitti_root, args.frames)
    res = run_follow(drive, context_from_args(args, argv), cfg, frames=frames)
    for m, e in res.summary["models"].items():
        vals = ", ".join(f"{f} {e[f]['estimate']:.2f}" for f in res.summary["families"] if e[f]["estimate"] is not None)
        t = e["turned"]["estimate"]
        print(f"{m}: follow ratio {vals}; turned {100 * t:.0f}%" if t is not None else f"{m}: {vals}")
    print(f"-> {res.out}/follow.csv, {res.out}/summary.md")
    return 0


def _pose_parser(sub) -> None:
    """The options of ``harness pose`` (:mod:`harness.cli.pose`)."""
    from harness.cli.pose import add_pose_parser

    add_pose_parser(sub)


def _robustness_parser(sub) -> None:
    """The options of ``harness robustness``."""
    p = sub.add_parser("robustness", help="CD by visible ratio on the test shapes (the paper's Table 3)")
    p.add_argument("--weights", default=None,
                   help="comma list of the networks to score, each a network name (its shipped cpu weights, as "
                        "--model of the other commands), NAME@WEIGHTS (network NAME with a weights file of one's own) "
                        "or a weights file (default: every shipped network, cpu preset)")
    from harness.protocols.robustness import RobustnessConfig as C

    p.add_argument("--shapes", type=int, default=field_default(C, "shapes"),
                   help="test shapes, the first of the test split (default %(default)s)")
    p.add_argument("--points", type=int, default=field_default(C, "n_points"),
                   help="input points after the cut, subsampled (default %(default)s; 0: keep every visible point)")
    p.add_argument("--ratios", default=",".join(f"{r:g}" for r in field_default(C, "ratios")),
                   help="visible ratios (default %(default)s)")
    p.add_argument("--elevation", default=",".join(f"{e:g}" for e in field_default(C, "elevation_deg")),
                   help="range of the viewing direction's elevation above the horizon, degrees (default %(default)s)")
    p.add_argument("--batch", type=int, default=field_default(C, "batch"),
                   help="partials per network forward pass (default %(default)s)")
    p.add_argument("--threads", type=int, default=0, help="torch threads (default 0: torch's default)")
    p.add_argument("--out", required=True,
                   help="output folder, locked while the run works: a folder of one's own, e.g. runs/robustness "
                        "(the committed results/robustness is remade only on purpose, with --out results/robustness)")
    p.add_argument("--no-figures", action="store_true", help="skip the figure")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--debug", action="store_true", help="show tracebacks")


def _tables_parser(sub) -> None:
    """The options of ``harness tables``."""
    p = sub.add_parser("tables", help="regenerate every results table from the saved runs")
    p.add_argument("--results", default="results", help="results folder (default results)")
    p.add_argument("--out", required=True,
                   help="output folder, e.g. runs/tables; its tables are regenerated, a folder of another run is "
                        "refused (results/tables is remade only by scripts/regenerate_results.sh)")
    p.add_argument("--debug", action="store_true", help="show tracebacks")

def _export_parser(sub) -> None:
    """The options of ``harness export`` (:mod:`harness.protocols.export_pcn`)."""
    from harness.protocols.export_pcn import DEFAULT_MIN_POINTS

    p = sub.add_parser("export", help="write the crops in PCN's KITTI layout (cars/, bboxes/, tracklets/, KITTI.json) "
                                      "for other completion methods (PoinTr, GRNet)")
    data_options(p, completion=False)
    p.add_argument("--min-points", type=int, default=DEFAULT_MIN_POINTS,
                   help="crops with fewer points are left out and counted in export.json (default %(default)s: only "
                        "empty crops, as PCN)")


def cmd_registration(args, argv) -> int:
    """``harness registration``: check the options, build the configuration and the run context, run."""
    from harness.runs.sequence_list import parse_sequences
    from harness.runs.timing import StageTimer

    timer = StageTimer()
    with timer.stage("complete"):  # imports the completion code (and torch)
        check_model(args)
    with timer.stage("load"):  # reading the --seq list (the sequences open later, each timed under load)
        names = parse_sequences(args.seq)
    cfg = _registration_config(args)
    if len(names) > 1 and args.compare:
        raise DataError(None, f"--compare takes one sequence, --seq '{args.seq}' names {len(names)}; "
                              "run --compare per sequence")
    executor = None
    if args.scheduler is not None:
        from harness.runs.executor import make_executor, parse_scheduler

        parse_scheduler(args.scheduler)  # a malformed address fails before anything connects or starts
        if args.workers != 1:
            raise DataError(None, "--workers and --scheduler exclude each other: the cluster's workers run the ICP")
        with timer.stage("icp"):  # connecting to the scheduler (or starting local:N) belongs to ICP
            executor = make_executor(args.workers, args.scheduler)
    try:
        ctx = context_from_args(args, argv, timer=timer, workers=args.workers, executor=executor)
        return _registration(args, names, cfg, ctx)
    finally:
        if executor is not None:
            executor.close()


def _registration_config(args):
    """The :class:`harness.protocols.registration.RegistrationConfig` of the options (a bad one raises
    :class:`kitti_io.errors.SettingError`, reported naming its option)."""
    from harness.protocols.registration import RegistrationConfig
    from kitti_io.crops import parse_classes

    if args.icp == "small_gicp":
        from importlib.util import find_spec

        if find_spec("small_gicp") is None:
            raise DataError(None, "--icp small_gicp needs the small_gicp package (pip install small_gicp==1.0.1)")
    return RegistrationConfig(model=args.model, preset=args.preset, box_source=box_source_of(args),
                              classes=parse_classes(args.classes), interval=args.interval,
                              icp_max_dist=args.icp_max_dist, icp_max_iter=args.icp_max_iter,
                              n_examples=args.examples, batch=args.batch, icp=args.icp,
                              icp_method=args.icp_method.replace("-", "_"), pairs=args.pairs, protocol=args.protocol,
                              icp_max_turn=args.icp_max_turn, stability=args.stability,
                              still_below=args.still_below)


def _registration(args, names, cfg, ctx) -> int:
    """The runs of ``harness registration`` once its options are checked: several sequences, the
    ``--compare`` variants or one run."""
    from harness.protocols.multi import run_registration_sequences
    from harness.protocols.registration import run_registration
    from harness.runs.sequence_list import open_one

    label = args.box_source if args.model != "template" else "template"
    if len(names) > 1:
        res = run_registration_sequences(names, ctx, cfg, model=args.weights, frames=args.frames)
        for name in names:
            _print_summary(f"{label} {name}" + (" (finished earlier)" if name in res.skipped else ""),
                           res.summary["per_sequence"][name])
        _print_summary(f"{label} all {len(names)} sequences, pooled",
                       {**res.summary["overall"], "verdict": res.summary.get("verdict")})
        print(f"-> {res.out}/<seq>/pairs.csv, {res.out}/summary.md, timings.json")
        return 0
    with ctx.timer.stage("load"):
        drive, frames = open_one(names[0], args.kitti_root, args.frames)
    if args.compare:
        from harness.protocols.compare import run_compare

        results = run_compare(drive, ctx, cfg, model=args.weights, frames=frames)
        for variant, r in results.items():
            _print_summary(variant, r.summary)
        print(f"-> {args.out}/summary.md")
        return 0
    res = run_registration(drive, ctx, cfg, model=args.weights, frames=frames)
    _print_summary(label, res.summary)
    print(f"-> {res.out}/pairs.csv, summary.md, timings.json")
    return 0


def _print_summary(label: str, s: dict) -> None:
    e = s["errors"]

    def f(v, unit):
        return "n/a" if v is None else f"{v:.3f} {unit}"

    print(f"[{label}] {s['pairs']} pairs ({s['registered']} registered, {s['not_registered']} not): "
          f"rotation partial {f(e['partial']['rot_err']['mean'], 'deg')} / complete "
          f"{f(e['complete']['rot_err']['mean'], 'deg')}, "
          f"translation partial {f(e['partial']['trans_err']['mean'], 'm')} / complete "
          f"{f(e['complete']['trans_err']['mean'], 'm')} (means)")
    if s.get("verdict"):
        print(f"[{label}] " + s["verdict"]["sentence"].replace("**", ""))


def cmd_completeness(args, argv) -> int:
    from harness.protocols.completeness import CompletenessConfig, run_completeness
    from harness.protocols.multi import run_completeness_sequences
    from harness.runs.sequence_list import open_one, parse_sequences
    from kitti_io.crops import parse_classes

    check_model(args)
    names = parse_sequences(args.seq)
    # the configuration checks its settings (a bad one: kitti_io.errors.SettingError, naming the option)
    cfg = CompletenessConfig(model=args.model, preset=args.preset, box_source=box_source_of(args),
                             classes=parse_classes(args.classes), radius=args.radius,
                             radius_factor=args.radius_factor, batch=args.batch, estimator=args.estimator,
                             depth_factor=args.depth_factor,
                             normal_k=args.normal_k, closing_factor=args.closing_factor,
                             dilation_factor=args.dilation_factor, weight_k=args.weight_k)
    ctx = context_from_args(args, argv)
    if len(names) > 1:
        multi = run_completeness_sequences(names, ctx, cfg, model=args.weights, frames=args.frames)
        for row in multi.summary["table"]:
            stats = ("n/a" if row["median R_o"] is None
                     else f"median {row['median R_o']:.3f}, mean {row['mean R_o']:.3f}")
            print(f"{row['sequence']}: {row['measured']} crops measured ({row['empty']} empty): overlap ratio {stats}")
        print(f"-> {multi.out}/<seq>/completeness.csv, {multi.out}/summary.md")
        return 0
    drive, frames = open_one(names[0], args.kitti_root, args.frames)
    res = run_completeness(drive, ctx, cfg, model=args.weights, frames=frames)
    q = res.summary["overlap_ratio"]
    stats = "n/a" if q.get("q50") is None else f"median {q['q50']:.3f}, mean {q['mean']:.3f}"
    print(f"{res.summary['measured']} crops measured ({res.summary['empty']} empty): overlap ratio {stats} "
          f"({cfg.estimator}) -> {res.out}/completeness.csv")
    return 0


def cmd_shape(args, argv) -> int:
    from harness.protocols.shape import DEFAULT_MODELS, ShapeConfig, run_shape, run_shape_sequences
    from harness.runs.sequence_list import open_one, parse_sequences
    from kitti_io.crops import parse_classes

    models = model_list(args, DEFAULT_MODELS, "harness shape (it scores the shipped weights of each --model)")
    taus = floats(args.taus, "--taus")
    forms = tuple(f.strip() for f in args.mmd_forms.split(",") if f.strip())
    # the configuration checks its settings (a bad one: kitti_io.errors.SettingError, naming the option)
    cfg = ShapeConfig(models=models, preset=args.preset, box_source=box_source_of(args),
                      classes=parse_classes(args.classes), hidden_radius=args.hidden_radius, voxel=args.voxel,
                      taus=tuple(sorted(taus)), min_hidden=args.min_hidden, mmd=not args.no_mmd,
                      mmd_refs=args.mmd_refs, mmd_folder=args.mmd_folder, mmd_forms=forms, batch=args.batch)
    names = parse_sequences(args.seq)
    ctx = context_from_args(args, argv)
    if len(names) > 1:
        res = run_shape_sequences(names, ctx, cfg, frames=args.frames)
    else:
        drive, frames = open_one(names[0], args.kitti_root, args.frames)
        res = run_shape(drive, ctx, cfg, frames=frames)
    from harness.reports.report_baselines import interval_text

    tau = cfg.taus[0]  # the smallest threshold (0.02 by default): the hidden recall to read (README)
    t = f"hidden_recall_{tau:g}"
    for m, e in res.summary["models"].items():
        ci = e.get(t, {}).get("mean", {})
        if ci.get("estimate") is None:
            continue
        print(f"{m}: hidden recall @{tau:g} {interval_text(ci)} over {e['hidden_scored']} crops")
    print(f"-> {res.out}/shape.csv, {res.out}/summary.md")
    return 0


def cmd_robustness(args, argv) -> int:
    from harness.protocols.robustness import RobustnessConfig, run_robustness
    from harness.reports.robustness_table import table_markdown

    # the configuration checks its settings (a bad one: kitti_io.errors.SettingError, naming the option)
    cfg = RobustnessConfig(ratios=floats(args.ratios, "--ratios"), shapes=args.shapes,
                           n_points=args.points or None, elevation_deg=floats(args.elevation, "--elevation", 2),
                           batch=args.batch)
    if args.threads < 0:  # not a setting of the run: torch's, for this process
        raise DataError(None, f"--threads must be >= 0, got {args.threads}")
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    if args.weights:
        models = [_robustness_model(w.strip()) for w in args.weights.split(",") if w.strip()]
    else:
        from vpcnet.weights import shipped_weights

        models = [str(p) for p in shipped_weights()]
    res = run_robustness(models, context_from_args(args, argv), cfg)
    print(table_markdown(res.table))
    print(f"-> {res.out}/table.md, table.csv, per_shape.csv")
    return 0


def _robustness_model(text: str):
    """One entry of ``harness robustness --weights``: a network name (its shipped cpu weights' path),
    ``NAME@WEIGHTS`` (the file loaded and checked to hold network NAME: a ``(model, info)`` pair) or a
    weights path (as given).

    Raises:
        DataError: a template (no network to score), weights of another network than NAME.
    """
    from harness.completion.completer import COMPLETION_MODELS, TEMPLATES, weights_spec

    if text in TEMPLATES:
        raise DataError(None, f"--weights '{text}': the template has no network to score; give networks "
                              f"({', '.join(m for m in COMPLETION_MODELS if m not in TEMPLATES)}), NAME@WEIGHTS "
                              "or weights files")
    if text in COMPLETION_MODELS:
        from vpcnet.weights import shipped_path

        return str(shipped_path(text, "cpu"))
    own = weights_spec(text)
    if own is None:
        return text
    from vpcnet.weights import load_model
    from vpcnet.zoo import name_of

    name, path = own
    model, info = load_model(path)
    have = name_of(model.config)
    if have != name:
        raise DataError(path, f"weights of another model ({have}), not {name} (--weights {text})")
    return model, info


def cmd_tables(args, argv) -> int:
    from harness.reports.tables import make_tables

    res = make_tables(args.results, _out_folder(args)[0], argv=argv)
    print(f"{len(res.tables)} tables made, {len(res.skipped)} skipped -> {res.readme}")
    for reason in res.errors.values():
        print(f"error: {reason}", file=sys.stderr)
    return 2 if res.errors else 0


def cmd_export(args, argv) -> int:
    """``harness export``: the crops in PCN's KITTI layout; several sequences each into ``DIR/<seq>/``."""
    from harness.protocols.export_pcn import ExportConfig, run_export, run_export_sequences
    from harness.runs.sequence_list import open_one, parse_sequences
    from kitti_io.crops import parse_classes

    names = parse_sequences(args.seq)
    # the configuration checks its settings (a bad one: kitti_io.errors.SettingError, naming the option)
    cfg = ExportConfig(classes=parse_classes(args.classes), box_source=box_source_of(args), min_points=args.min_points)
    ctx = context_from_args(args, argv)
    if len(names) > 1:
        results = run_export_sequences(names, ctx, cfg, frames=args.frames)
    else:
        drive, frames = open_one(names[0], args.kitti_root, args.frames)
        results = {names[0]: run_export(drive, ctx, cfg, frames=frames)}
    for name, res in results.items():
        s = res.summary
        print(f"{name}: {s['exported']} crops exported, {s['left_out']} left out (fewer than {cfg.min_points} "
              f"points), {s['tracks']} tracks, boxes: {args.box_source}; {len(res.written)} files written -> {res.out}")
    return 0


def _cmd_pose(args, argv) -> int:
    from harness.cli.pose import cmd_pose

    return cmd_pose(args, argv)


def _out_folder(args) -> tuple[Path, str]:
    """The ``--out`` of a command and the kind of run it holds (:func:`harness.runs.run_folder.run_folder`)."""
    if args.command == "tables":
        if not Path(args.results).is_dir():  # before the guard makes --out
            raise DataError(args.results, "results folder not found")
        return Path(args.out), "tables"
    if args.command == "robustness":
        return Path(args.out), "robustness"
    from harness.runs.run_folder import SEVERAL
    from harness.runs.sequence_list import parse_sequences

    if len(parse_sequences(args.seq)) > 1:
        return Path(args.out), args.command + SEVERAL
    return Path(args.out), "registration --compare" if getattr(args, "compare", False) else args.command


def _guarded(command, args, argv) -> int:
    from harness.runs.run_folder import check_cache_folder, run_folder

    with run_folder(*_out_folder(args)):  # before any work; the lock is held until the command ends
        check_cache_folder(getattr(args, "cache", None))  # a --cache that cannot be written: before any work too
        return command(args, argv)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    full_argv = None if argv is None else ["harness", *argv]
    command = {"registration": cmd_registration, "completeness": cmd_completeness, "shape": cmd_shape,
               "follow": cmd_follow,
               "robustness": cmd_robustness, "pose": _cmd_pose,
               "tables": cmd_tables, "export": cmd_export}[args.command]
    with sigterm_as_interrupt():  # SIGTERM ends the run as Ctrl-C does: workers ended, lock released
        return run_command(lambda: _guarded(command, args, full_argv), args,
                           "interrupted; finished pairs are kept, re-run the same command to continue")


if __name__ == "__main__":
    sys.exit(main())
