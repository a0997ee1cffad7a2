"""Rule (7) of docs/results.md: the ``--still-below`` gate's N, chosen from one ungated registration run.

    python scripts/choose_still_below.py --run DIR [--input partial] [--candidates 0,5,10,15,20,30,50] --out DIR

DIR is a ``harness registration`` run (its pairs.csv, which holds the still baseline's errors). A pair the gate
catches (its sparser crop has fewer than N points) takes the still estimate on every input, so its error is the
still baseline's (:func:`harness.protocols.pair_task.still_row`); the gated table of each candidate N is therefore
read from the ungated run (:func:`harness.metrics.registration_stats.gate_to_still`) without registering again. For
every candidate: the gated pairs, and the chosen input's mean and median rotation error with their 95% intervals
over tracks. The chosen N has the lowest mean (the smaller N on a tie, so a gate that buys nothing stays off).
Writes DIR/choice.json and DIR/choice.md with the project's provenance.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from harness.metrics.registration_stats import INPUTS, N_BOOT, STILL_NOTE_PREFIX, gate_to_still
from harness.metrics.stats import bootstrap_ci
from kitti_io.atomic import atomic_write_json, atomic_write_text
from kitti_io.errors import DataError
from kitti_io.provenance import provenance, provenance_markdown

CANDIDATES = (0, 5, 10, 15, 20, 30, 50)


def choose(pairs: pd.DataFrame, candidates=CANDIDATES, inp: str = "partial") -> dict:
    """Each candidate N's gated pairs and ``inp``'s rotation error (mean, median, 95% intervals over tracks) on
    the registered pairs of ``pairs``, and ``chosen``: the N of the lowest mean, the smallest on a tie."""
    reg = pairs[pairs["rot_err_partial"].notna()]
    g = reg["track_id"].to_numpy()
    n = np.minimum(reg["n_points_a"].to_numpy(), reg["n_points_b"].to_numpy())
    rows = []
    for c in sorted(int(c) for c in candidates):
        err = gate_to_still(reg, c)[f"rot_err_{inp}"].to_numpy(dtype=float)
        stats = {s: bootstrap_ci(err, g, s, N_BOOT).to_dict() for s in ("mean", "median")}
        rows.append({"still_below": c, "gated_pairs": int((n < c).sum()), **stats})
    best = min(rows, key=lambda r: (round(r["mean"]["estimate"], 12), r["still_below"]))
    return {"input": inp, "pairs": int(len(reg)), "tracks": int(len(set(g))), "candidates": rows,
            "chosen": best["still_below"]}


def read_ungated(path: Path) -> pd.DataFrame:
    """The pairs table at ``path``; :class:`DataError` unless it is an ungated run's, with the still columns."""
    try:
        pairs = pd.read_csv(path)
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as e:
        raise DataError(path, f"cannot read the pairs table ({e})") from None
    need = ["track_id", "n_points_a", "n_points_b", "rot_err_partial", "rot_err_complete", "rot_err_still", "note"]
    if any(c not in pairs for c in need):
        raise DataError(path, "not a registration run's pairs table with the still baseline's columns")
    if pairs["note"].fillna("").astype(str).str.startswith(STILL_NOTE_PREFIX).any():
        raise DataError(path, "a gated run (--still-below): choose from an ungated one")
    return pairs


def _cell(d: dict) -> str:
    return f"{d['estimate']:.2f} [{d['lo']:.2f}, {d['hi']:.2f}]"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="an ungated harness registration run (DIR with pairs.csv)")
    ap.add_argument("--input", default="partial", choices=INPUTS)
    ap.add_argument("--candidates", default=",".join(map(str, CANDIDATES)))
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    path = Path(args.run) / "pairs.csv"
    try:
        candidates = [int(c) for c in args.candidates.split(",")]
    except ValueError:
        print(f"error: --candidates {args.candidates}: give whole numbers separated by commas", file=sys.stderr)
        return 2
    try:
        pairs = read_ungated(path)
    except DataError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    result = choose(pairs, candidates, args.input)
    prov = provenance({"run": str(args.run), "input": args.input, "candidates": candidates})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "choice.json", {**result, "provenance": prov})
    lines = [f"# The --still-below gate chosen by the {args.input} crops' mean rotation error (rule (7))", "",
             f"Run `{args.run}`: {result['pairs']} registered pairs of {result['tracks']} tracks. A gated pair takes "
             "the still estimate on every input; rotation errors in degrees, 95% intervals resampling whole tracks.",
             "", "| N | gated pairs | mean | median |", "|---|---|---|---|"]
    lines += [f"| {r['still_below']} | {r['gated_pairs']} | {_cell(r['mean'])} | {_cell(r['median'])} |"
              for r in result["candidates"]]
    lines += ["", f"Chosen: **N = {result['chosen']}** (the lowest mean; the smaller N on a tie).", "",
              provenance_markdown(prov)]
    atomic_write_text(out / "choice.md", "\n".join(lines) + "\n")
    print(f"chosen N = {result['chosen']} -> {out}/choice.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
