"""``harness pose``: vehicle pose by box refinement from the completion (:mod:`harness.protocols.pose`).

  harness pose --seq S [data options] [--box-source estimated|detected|...] [--model template,vpcnet,...]
               [--iterations 2] [--yaw-offsets -10,-5,0,5,10] [--no-flip] [--icp-iterations 20]
               [--max-corr 0.5] [--cap 0.5] [--z-dof] [--free-space-weight 1] [--free-space-cell 0.5]
               [--free-space-margin 0.2] [--max-points 512] [--min-align-points 10] [--no-truth]
               [--track-heading N] --out DIR

``harness/cli/__init__.py`` wires it in: ``add_pose_parser(sub)`` in ``build_parser`` and
``"pose": cmd_pose`` in ``main``. Bad input raises :class:`kitti_io.errors.DataError`, a bad setting the
configuration's :class:`kitti_io.errors.SettingError` (each one line naming the option, exit 2).
"""
from __future__ import annotations

import argparse

__all__ = ["add_pose_parser", "cmd_pose"]


def add_pose_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``pose`` subcommand to ``subparsers``, with the shared data, model and box options
    (:func:`harness.cli.options.data_options`). Returns the subparser."""
    from harness.cli.options import data_options
    from harness.protocols.pose import DEFAULT_MODELS, RefineParams
    from kitti_io.errors import FiniteFloat

    d = RefineParams()
    p = subparsers.add_parser("pose",
                              help="vehicle pose: refine a box fitted to the partial points with the completion; "
                                   "heading, centre and IoU errors against the labelled boxes")
    data_options(p, models=DEFAULT_MODELS, box_source="estimated")
    p.add_argument("--iterations", type=int, default=d.iterations,
                   help=f"complete-align-update rounds (default {d.iterations})")
    p.add_argument("--yaw-offsets", default=",".join(f"{v:g}" for v in d.yaw_offsets_deg),
                   help="starting yaw offsets of the search, degrees (default "
                        + ",".join(f"{v:g}" for v in d.yaw_offsets_deg) + ")")
    p.add_argument("--no-flip", action="store_true", help="do not also start from each offset + 180 deg")
    p.add_argument("--icp-iterations", type=int, default=d.icp_iterations,
                   help=f"most ICP steps per start (default {d.icp_iterations})")
    p.add_argument("--max-corr", action=FiniteFloat, default=d.max_corr,
                   help=f"ICP matches longer than this are ignored, metres (default {d.max_corr:g})")
    p.add_argument("--cap", action=FiniteFloat, default=d.cap,
                   help=f"criterion: each partial point's distance capped at this, metres (default {d.cap:g})")
    p.add_argument("--z-dof", action="store_true", help="let the alignment move the box vertically too")
    p.add_argument("--free-space-weight", action=FiniteFloat, default=d.free_space_weight,
                   help=f"criterion: metres per unit share of completion points in observed free space "
                        f"(default {d.free_space_weight:g})")
    p.add_argument("--free-space-cell", action=FiniteFloat, default=d.free_space_cell_deg,
                   help=f"free-space test: angular cell, degrees (default {d.free_space_cell_deg:g})")
    p.add_argument("--free-space-margin", action=FiniteFloat, default=d.free_space_margin,
                   help=f"free-space test: margin, metres (default {d.free_space_margin:g})")
    p.add_argument("--max-points", type=int, default=d.max_points,
                   help=f"partial points used in the ICP fit (default {d.max_points})")
    p.add_argument("--min-align-points", type=int, default=d.min_align_points,
                   help=f"crops with fewer points keep the start box (default {d.min_align_points})")
    p.add_argument("--no-truth", action="store_true", help="simulated drives: leave out the true-shape row")
    p.add_argument("--track-heading", type=int, default=0,
                   help="then turn each row's box (by 90, 180 or 270 deg) where the other crops of its track at most "
                        "this many frames away say so, weighted by point count (a tracker's orientation correction, "
                        "harness.inputs.track_heading; no label read); default %(default)s: off")
    return p


def _pose_config(args):
    """The :class:`harness.protocols.pose.PoseConfig` of parsed ``args``.

    Raises:
        DataError: an unknown ``--model``, ``--weights``, ``--yaw-offsets`` that are no numbers.
        SettingError: a bad value of a setting (:class:`harness.protocols.pose.PoseConfig`,
        :class:`harness.protocols.pose.RefineParams`,
            :class:`harness.inputs.box_sources.BoxSource`: an unknown ``--box-source`` too,
            :class:`harness.inputs.detection.DetectionParams`), naming its option in :meth:`~SettingError.as_options`.
    """
    from harness.cli.options import box_source_of, floats, model_list
    from harness.protocols.pose import DEFAULT_MODELS, PoseConfig, RefineParams
    from kitti_io.crops import parse_classes

    models = model_list(args, DEFAULT_MODELS, "harness pose (it refines with the shipped weights of each --model)")
    offsets = floats(str(args.yaw_offsets), "--yaw-offsets")
    params = RefineParams(iterations=args.iterations, yaw_offsets_deg=offsets, flip=not args.no_flip,
                          icp_iterations=args.icp_iterations, max_corr=args.max_corr, cap=args.cap,
                          z_dof=args.z_dof, free_space_weight=args.free_space_weight,
                          free_space_cell_deg=args.free_space_cell, free_space_margin=args.free_space_margin,
                          max_points=args.max_points, min_align_points=args.min_align_points)
    return PoseConfig(models=models, preset=args.preset, box_source=box_source_of(args),
                      classes=parse_classes(args.classes), refine=params, truth=not args.no_truth, batch=args.batch,
                      track_heading=args.track_heading)


def _run(names: list[str], ctx, cfg, frames):
    """:func:`harness.protocols.pose.run_pose_sequences` for several sequences, else
    :func:`harness.protocols.pose.run_pose` of
    the one sequence (opened here; a ``sim_NN`` name is made in the cache on first use)."""
    from harness.protocols.pose import run_pose, run_pose_sequences
    from harness.runs.sequence_list import open_one

    if len(names) > 1:
        return run_pose_sequences(names, ctx, cfg, frames=frames)
    drive, frames = open_one(names[0], ctx.kitti_root, frames)
    return run_pose(drive, ctx, cfg, frames=frames)


def _print_headline(res) -> None:
    """Each row model's headline errors, the verdicts (harness.reports.summary_verdicts, then whether a better shape
    gives a better box) and where the results are."""
    for m in res.summary["order"]:
        e = res.summary["models"][m]

        def est(col, stat):
            v = e[col][stat]["estimate"]
            return "n/a" if v is None else f"{v:.3f}"

        print(f"{m}: {e['crops']} crops: heading mod 180 median {est('heading_err_180', 'median')} deg, "
              f"mod 360 mean {est('heading_err_360', 'mean')} deg, centre xy median {est('centre_err_xy', 'median')} "
              f"m, BEV IoU mean {est('bev_iou', 'mean')}")
    for v in res.summary.get("verdicts", {}).values():
        print(v["sentence"].replace("**", ""))
    print(res.summary["verdict"]["sentence"])
    print(f"-> {res.out}/pose.csv, {res.out}/summary.md")


def cmd_pose(args, argv) -> int:
    """Run ``harness pose`` from parsed ``args``; print the headline; return the exit code (0)."""
    from harness.runs.run_context import context_from_args
    from harness.runs.sequence_list import parse_sequences

    cfg = _pose_config(args)
    names = parse_sequences(args.seq)
    _print_headline(_run(names, context_from_args(args, argv), cfg, args.frames))
    return 0
