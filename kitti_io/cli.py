"""``kitti-io``: inspect KITTI drives and cut vehicles out of them.

  kitti-io info    --seq S [--kitti-root DIR] [--frames A-B] [--classes Car,Van]
  kitti-io extract --seq S [--kitti-root DIR] [--frames A-B] [--classes Car] [--interval 1] --out DIR
  kitti-io simulate --seq sim_NN [--out DIR] [--scans 100] [--seed S] [--no-skew]

``--frames`` is a frame range wherever it appears (:func:`kitti_io.extract.parse_frames`); the number
of scans a simulation makes is ``--scans``. Bad input prints one line (``error: <file>: <problem>``)
and exits with code 2; ``--debug`` shows the traceback instead.
"""
from __future__ import annotations

import argparse
import json
import sys

from .crops import parse_classes
from .errors import DataError, run_command

SEQ_HELP = ("tracking_NNNN (KITTI tracking training 0000-0020), city_NN (KITTI raw City drives 00-27), a raw "
            "drive name (2011_09_26_drive_0005, _sync allowed), object or object:A-B / object:A (KITTI object "
            "benchmark training ids A to B: single frames, so no pairs), sim_NN (simulated drive 00-99: read from "
            "--kitti-root when given, else made in the simulation cache on first use) or pcn:DIR (a folder in PCN's "
            "KITTI car layout, cars/ bboxes/ tracklets/, as harness export writes it; DIR absolute or relative to "
            "the current folder, no KITTI root needed)")
FRAMES_HELP = ("frame range: A-B (inclusive), A- (A to the last scan), -B (first scan to B) or A "
               "(default: the first to the last frame with a scan; a missing scan inside it is an error)")


def _common(p: argparse.ArgumentParser, classes_help: str) -> None:
    p.add_argument("--seq", required=True, help=SEQ_HELP)
    p.add_argument("--kitti-root", default=None, help="KITTI root (default: $KITTI_ROOT)")
    p.add_argument("--frames", default=None, help=FRAMES_HELP)
    p.add_argument("--classes", default=None, help=classes_help)
    p.add_argument("--debug", action="store_true", help="show tracebacks")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="kitti-io", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("info", help="frames, tracks by class, points per crop")
    _common(p, "comma-separated classes whose points per crop are counted (default: every class in the drive)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p = sub.add_parser("extract", help="write crops.csv, crops/*.pcd and pairs.csv")
    _common(p, "comma-separated classes to extract (default: Car)")
    p.add_argument("--interval", type=int, default=1, help="frame gap of a pair (default 1)")
    p.add_argument("--out", required=True, help="output folder")
    p = sub.add_parser("simulate", help="simulate a drive into a KITTI root (raw layout, with gt/ shapes)")
    p.add_argument("--seq", required=True, help="sim_00 .. sim_99")
    p.add_argument("--out", default=None, help="KITTI root to write into (default: the simulation cache, "
                   "where --seq sim_NN finds it without --kitti-root)")
    p.add_argument("--scans", default="100", help="number of 10 Hz scans (default 100)")
    p.add_argument("--frames", default=None, help=argparse.SUPPRESS)  # refused: a range elsewhere
    p.add_argument("--seed", default=None, help="integer seed (default: NN of sim_NN)")
    p.add_argument("--no-skew", action="store_true",
                   help="scan every ray at the frame's time (default: each column at its own time of the 0.1 s "
                        "sweep, as the HDL-64E; a drive of either setting is its own drive; needs --out)")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    return parser


def _int_arg(name: str, text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise DataError(None, f"{name} must be an integer, got '{text}'") from None


def _print_info(res: dict) -> None:
    print(f"sequence {res['seq']}  ({res['source']})")
    print(f"frames with scans: {res['frames_with_scans']} ({res['first_frame']}..{res['last_frame']}); "
          f"frames with labels: {res['frames_with_labels']}")
    if res["frames"]:
        print(f"crops counted in frames {res['frames'][0]}-{res['frames'][1]}")
    print("tracks by class: " + ", ".join(f"{k} {v}" for k, v in res["tracks_by_class"].items()))
    if res["points_per_crop"]:
        print(f"{'class':<12}{'crops':>7}"
              + "".join(f"{q:>8}" for q in ("min", "q10", "q25", "median", "q75", "q90", "max")))
        for c, q in res["points_per_crop"].items():
            vals = [q[k] for k in ("q00", "q10", "q25", "q50", "q75", "q90", "q100")]
            print(f"{c:<12}{q['crops']:>7}" + "".join(f"{v:>8.0f}" for v in vals))


def _simulate(args: argparse.Namespace) -> int:
    """``kitti-io simulate``: one sim_NN drive into --out, or into the simulation cache as every command
    makes it."""
    from .sequences import SIM_DEFAULT_FRAMES, parse_sequence, sim_cache_root
    from .sim.drive import simulate_drive

    if args.frames is not None:
        raise DataError(None, f"simulate --frames '{args.frames}': --frames is a frame range in kitti-io; "
                              f"give the number of scans with --scans {args.frames}")
    ref = parse_sequence(args.seq)
    if ref.kind != "sim":
        raise DataError(None, f"simulate takes a sim_NN name, got '{args.seq}'")
    scans = _int_arg("--scans", args.scans)
    if scans < 1:
        raise DataError(None, f"--scans must be at least 1, got {scans}")
    seed = ref.drive if args.seed is None else _int_arg("--seed", args.seed)
    if args.out is None and (scans, seed, args.no_skew) != (SIM_DEFAULT_FRAMES, ref.drive, False):
        # The cache holds sim_NN as every other command makes it on first use; another version there
        # would make `harness ... --seq sim_NN` refuse the cached drive.
        raise DataError(None, f"the simulation cache holds {args.seq} with {SIM_DEFAULT_FRAMES} scans and seed "
                              f"{ref.drive}, as every command makes it; give --out ROOT for other --scans, --seed or "
                              "--no-skew")
    out = simulate_drive(args.out or sim_cache_root(), ref.drive, frames=scans, seed=seed,
                         replace_stale=args.out is None, skew=not args.no_skew)
    print(f"{args.seq}: {scans} scans, seed {seed}{', no skew' if args.no_skew else ''} -> {out}")
    return 0


def run(args: argparse.Namespace) -> int:
    from .extract import extract, info, nonfinite_note, parse_frames
    from .sequences import open_sequence, parse_sequence

    if args.command == "simulate":
        return _simulate(args)
    if args.kitti_root is None and parse_sequence(args.seq).kind == "sim":
        from .sim import ensure_sim_drive

        ensure_sim_drive(args.seq)  # first use: simulates into the cache, saying so in one note line
    drive = open_sequence(args.seq, args.kitti_root)
    if args.command == "extract" and args.interval < 1:
        raise DataError(None, f"--interval must be >= 1, got {args.interval}")
    # info on a drive without scans (labels only) still shows its tracks; extract refuses it.
    frames = [] if args.command == "info" and args.frames is None and not drive.frames else \
        parse_frames(args.frames, drive)
    if args.command == "info":
        classes = parse_classes(args.classes) if args.classes is not None else None
        res = info(drive, classes, frames=frames)
        print(json.dumps(res, indent=1)) if args.json else _print_info(res)
        nonfinite = res["nonfinite_points"]
    else:
        res = extract(drive, args.out, frames, parse_classes(args.classes), args.interval)
        n_empty = int((res.crops["num_points"] == 0).sum())
        print(f"{len(res.crops)} crops ({n_empty} empty) in {len(frames)} frames, {len(res.pairs)} pairs -> {res.out}")
        nonfinite = res.nonfinite
    note = nonfinite_note(drive, nonfinite)
    if note:
        print(note, file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_command(lambda: run(args), args,
                       "interrupted; finished frames are kept, re-run the same command to continue")


if __name__ == "__main__":
    sys.exit(main())
