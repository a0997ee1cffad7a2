"""What scan skew does to registration: one simulated drive scanned with and without skew (issue 17).

The simulator scans with skew by default: each column of the HDL-64E's 0.1 s sweep fires at its own time,
from the ego's pose then, at the vehicles where they are then (``kitti_io/sim/drive.py`` ``_Sweeper``), as
KITTI raw scans are (not motion-compensated). ``skew=False`` scans every ray at the frame's time. This bench
makes both versions of one drive (the same street, vehicles, ego motion and noise seeds, so they differ by the
skew alone), runs ``harness registration`` (:func:`harness.protocols.registration.run_registration`, the shipped
cpu-preset network, Open3D point-to-point ICP, adjacent-frame pairs) on both with the same settings for each
box source (``gt`` and the README's headline source ``detected`` by default), and reports:

* per drive version, box source and vehicles (all, parked, moving): pairs, registered pairs, and the median
  and mean rotation error (deg) and translation error (m) of the partial and the completed input, each with
  its 95% interval resampling whole tracks (:func:`harness.metrics.stats.describe` with the harness's draws and seed,
  grouped by ``track_id`` as the run's ``summary.json``, whose 'all' numbers these are);
* the paired difference skewed - unskewed over the pairs present in both drives, with track-resampled
  intervals of the mean and the median difference (:func:`harness.metrics.stats.paired_comparison`). Skew changes
  which frames a vehicle is labelled in (a label needs >= 8 points of the frame's scan), so the two drives'
  tracklets, and their ids, differ: a pair is matched by its street vehicle (``gt/vehicles.csv``
  ``street_vehicle``) and frames, and the paired intervals resample street vehicles.

Parked / moving: ``parked`` of the tracklet's vehicle in ``gt/vehicles.csv`` (moving: parked = 0, speed > 0:
lane traffic, the ego lane's, and vehicles that pull out, which stand in their bay before they do). Skew of a
parked vehicle comes from the ego's motion alone; a moving one's adds its own.

Drives: the skewed one is the simulation cache's ``sim_NN`` (:func:`kitti_io.sim.ensure_sim_drive`, 100
scans, seed NN), the unskewed one is made into ``<simulation cache>/noskew``; with ``--sim-root ROOT`` both
are made there (``ROOT/skew``, ``ROOT/noskew``: any ``--scans`` / ``--seed``); ``--skewed-root`` and
``--unskewed-root`` read drives made elsewhere (``kitti-io simulate --seq sim_NN --out ROOT [--no-skew]``).
Either way both drives' ``sim.json`` must agree on everything but the skew. The registration runs go into
``--work`` (default ``~/.cache/vpc-harness/bench_sim_skew/<key of the drives and settings>``; a re-run
continues them); only ``skew.md`` and ``skew.csv`` go into ``--out``.

    python bench/sim_skew.py [--seq sim_00] [--frames 0-49] [--box-sources gt,detected] [--model vpcnet]
                             [--sim-root ROOT [--scans 100] [--seed S] | --skewed-root R1 --unskewed-root R2]
                             [--workers 1] [--work DIR] [--out results/sim_realism]
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
import time
from pathlib import Path

import pandas as pd

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(REPO))

from harness.metrics.registration_stats import LEVEL, N_BOOT  # noqa: E402
from harness.metrics.stats import describe, paired_comparison  # noqa: E402
from kitti_io.errors import DataError  # noqa: E402
from kitti_io.provenance import write_report  # noqa: E402
from kitti_io.sequences import SIM_DEFAULT_FRAMES, SIM_MANIFEST, parse_sequence, sim_cache_root, sim_drive_dir  # noqa: E402

VERSIONS = ("skewed", "unskewed")
SUBSETS = ("all", "parked", "moving")
INPUTS = ("partial", "complete")          # the pairs.csv suffixes
INPUT_LABELS = {"partial": "partial", "complete": "completed"}
METRICS = ("rot_err", "trans_err")
METRIC_LABELS = {"rot_err": "rotation error (deg)", "trans_err": "translation error (m)"}
DIGITS = {"rot_err": 3, "trans_err": 4}
STATISTICS = ("median", "mean")
DEFAULT_BOXES = "gt,detected"
DEFAULT_FRAMES = "0-49"
PAIR_KEY = ("street_vehicle", "frame_a", "frame_b")
CSV_COLUMNS = ["kind", "drive", "box_source", "vehicles", "input", "metric", "statistic", "estimate", "lo", "hi",
               "n", "groups", "pairs", "registered", "wilcoxon_p"]
# sim.json fields that may differ between the two versions: the skew itself and the tracklets it yields.
_MAY_DIFFER = {"skew", "track_ids"}


# ----------------------------------------------------------------------------------------- pure functions

def vehicle_table(vehicles: pd.DataFrame) -> pd.DataFrame:
    """The motion of each tracklet of a drive, from its ``gt/vehicles.csv``.

    Args:
        vehicles: one row per tracklet with ``track_id`` (int), ``street_vehicle`` (int), ``parked`` (0 / 1)
            and ``speed`` (m/s, the vehicle's driving speed; 0 for a parked one).

    Returns:
        DataFrame indexed by ``track_id`` with ``street_vehicle`` (int), ``parked`` (bool), ``speed`` (float)
        and ``moving`` (bool, ``not parked``).

    Raises:
        ValueError: a missing column, a track_id given twice, or a ``parked`` value other than 0 / 1.
    """
    missing = {"track_id", "street_vehicle", "parked", "speed"} - set(vehicles.columns)
    if missing:
        raise ValueError(f"vehicles.csv lacks the column(s) {', '.join(sorted(missing))}")
    if vehicles["track_id"].duplicated().any():
        raise ValueError("vehicles.csv lists a track_id twice")
    parked = pd.to_numeric(vehicles["parked"], errors="coerce")
    if not parked.isin([0, 1]).all():
        raise ValueError("vehicles.csv: parked must be 0 or 1 in every row")
    out = pd.DataFrame({"street_vehicle": vehicles["street_vehicle"].astype(int).to_numpy(),
                        "parked": parked.astype(bool).to_numpy(),
                        "speed": pd.to_numeric(vehicles["speed"], errors="coerce").astype(float).to_numpy()},
                       index=pd.Index(vehicles["track_id"].astype(int).to_numpy(), name="track_id"))
    out["moving"] = ~out["parked"]
    return out


def label_pairs(pairs: pd.DataFrame, vehicles: pd.DataFrame) -> pd.DataFrame:
    """``pairs`` (a ``pairs.csv`` table: track_id, frame_a, frame_b, errors) with each pair's
    ``street_vehicle``, ``parked``, ``speed`` and ``moving`` from :func:`vehicle_table` ``vehicles``.

    Raises:
        ValueError: a pair whose track_id has no row in ``vehicles``, or two pairs with the same street
            vehicle and frames (a vehicle is in one tracklet per frame).
    """
    ids = pairs["track_id"].astype(int)
    unknown = sorted(set(ids) - set(vehicles.index))
    if unknown:
        raise ValueError(f"track_id(s) {', '.join(map(str, unknown[:5]))} of the pairs missing from vehicles.csv")
    info = vehicles.loc[ids.to_numpy(), ["street_vehicle", "parked", "speed", "moving"]].reset_index(drop=True)
    out = pd.concat([pairs.reset_index(drop=True), info], axis=1)
    if out.duplicated(list(PAIR_KEY)).any():
        raise ValueError("two pairs share a street vehicle and frames")
    return out


def subset(pairs: pd.DataFrame, which: str) -> pd.DataFrame:
    """The rows of labelled ``pairs`` (:func:`label_pairs`) of ``which``: 'all', 'parked' or 'moving'."""
    if which == "all":
        return pairs
    if which not in SUBSETS:
        raise ValueError(f"unknown vehicle subset {which!r}; one of {', '.join(SUBSETS)}")
    return pairs[pairs["moving"] == (which == "moving")]


def registered(pairs: pd.DataFrame) -> pd.DataFrame:
    """The registered rows of a pairs table: those with a partial rotation error (the harness's rule)."""
    return pairs[pairs["rot_err_partial"].notna()]


def marginal_rows(pairs: pd.DataFrame, drive: str, box: str) -> list[dict]:
    """:data:`CSV_COLUMNS` rows (kind 'marginal') of one run's labelled pairs (:func:`label_pairs`).

    For each of :data:`SUBSETS`, input and metric, the median and mean over the registered pairs with the
    harness's track-resampled 95% interval (:func:`harness.metrics.stats.describe`, :data:`N_BOOT` draws, seed 0,
    groups ``track_id`` as in the run's summary.json). ``pairs`` / ``registered``: the subset's counts;
    ``n`` / ``groups``: values and tracks used.
    """
    rows = []
    for which in SUBSETS:
        sub = subset(pairs, which)
        reg = registered(sub)
        g = reg["track_id"].to_numpy(dtype=object)
        for inp in INPUTS:
            for m in METRICS:
                d = describe(reg[f"{m}_{inp}"].to_numpy(dtype=float), g, N_BOOT, LEVEL)
                for stat in STATISTICS:
                    iv = d[stat]
                    rows.append({"kind": "marginal", "drive": drive, "box_source": box, "vehicles": which,
                                 "input": inp, "metric": m, "statistic": stat, "estimate": iv["estimate"],
                                 "lo": iv["lo"], "hi": iv["hi"], "n": iv["n"], "groups": iv["groups"],
                                 "pairs": len(sub), "registered": len(reg), "wilcoxon_p": None})
    return rows


def paired_rows(skewed: pd.DataFrame, unskewed: pd.DataFrame, box: str, seq: str = "sim") -> list[dict]:
    """:data:`CSV_COLUMNS` rows (kind 'paired', drive 'skewed-unskewed') of the differences skewed -
    unskewed over the pairs present in both labelled tables (:func:`label_pairs`), matched on
    :data:`PAIR_KEY` (street vehicle, frame_a, frame_b).

    For each of :data:`SUBSETS` (by the street vehicle's ``moving``, the same in both drives), input and
    metric: the mean and median of the per-pair differences over the pairs finite in both, with their
    intervals resampling whole street vehicles (:func:`harness.metrics.stats.paired_comparison`), and the Wilcoxon
    p-value. ``pairs``: pairs present in both; ``registered``: registered in both; ``n``: differences used.
    """
    cols = [f"{m}_{inp}" for inp in INPUTS for m in METRICS]

    def long(t, name):
        return t.assign(model=name, seq=seq, track_id=t["street_vehicle"])[["model", "seq", "track_id", "frame_a",
                                                                           "frame_b", *cols]]

    rows = []
    for which in SUBSETS:
        a, b = subset(skewed, which), subset(unskewed, which)
        both = a.merge(b, on=list(PAIR_KEY), suffixes=("", "_b"))
        n_reg = int((both["rot_err_partial"].notna() & both["rot_err_partial_b"].notna()).sum())
        cmp = paired_comparison(pd.concat([long(a, "skewed"), long(b, "unskewed")], ignore_index=True),
                                "skewed", "unskewed", cols, key=("seq", "track_id", "frame_a", "frame_b"),
                                statistics=STATISTICS)
        for inp in INPUTS:
            for m in METRICS:
                c = cmp[f"{m}_{inp}"]
                for stat in STATISTICS:
                    iv = c[f"difference_{stat}"]
                    rows.append({"kind": "paired", "drive": "skewed-unskewed", "box_source": box, "vehicles": which,
                                 "input": inp, "metric": m, "statistic": stat, "estimate": iv["estimate"],
                                 "lo": iv["lo"], "hi": iv["hi"], "n": iv["n"], "groups": iv["groups"],
                                 "pairs": len(both), "registered": n_reg, "wilcoxon_p": c["wilcoxon"]["p_value"]})
    return rows


def check_same_drive(skewed: dict, unskewed: dict) -> None:
    """Whether two simulated drives' manifests (``sim.json``) differ by the skew alone.

    Raises:
        ValueError: either is unfinished, ``skewed`` is not skewed (``skew`` true; a manifest without the
            field is skewed, the simulator's default) or ``unskewed`` is, or they differ in any other field but
            ``track_ids`` (version, seed, frames, date, drive, street parameters).
    """
    for name, m in (("skewed", skewed), ("unskewed", unskewed)):
        if m.get("complete") is not True:
            raise ValueError(f"the {name} drive is not finished (its sim.json does not say complete)")
    if skewed.get("skew", True) is not True:
        raise ValueError("the skewed drive was made without skew (sim.json skew: false)")
    if unskewed.get("skew", True) is not False:
        raise ValueError("the unskewed drive was made with skew (make it with kitti-io simulate --no-skew)")
    differ = sorted(k for k in (set(skewed) | set(unskewed)) - _MAY_DIFFER if skewed.get(k) != unskewed.get(k))
    if differ:
        raise ValueError(f"the two drives differ in more than the skew: {', '.join(differ)} (sim.json)")


def beyond(lo, hi) -> str:
    """'above 0' / 'below 0' when the interval [lo, hi] excludes 0, '' when it holds 0 or is missing."""
    if (lo is None or hi is None or (isinstance(lo, float) and math.isnan(lo))
            or (isinstance(hi, float) and math.isnan(hi))):
        return ""
    return "above 0" if lo > 0 else "below 0" if hi < 0 else ""


def interval_text(row: dict, signed: bool = False) -> str:
    """'1.234 [1.000, 1.500]' for a row's estimate and interval (digits by metric, '+' when ``signed``; bold
    when a signed interval excludes 0); '' without an estimate, no brackets without an interval."""
    est = row["estimate"]
    if est is None or (isinstance(est, float) and math.isnan(est)):
        return ""
    k = DIGITS[row["metric"]]
    f = f"{{:{'+' if signed else ''}.{k}f}}"
    text = f.format(est)
    if row["lo"] is not None and not (isinstance(row["lo"], float) and math.isnan(row["lo"])):
        text += f" [{f.format(row['lo'])}, {f.format(row['hi'])}]"
    return f"**{text}**" if signed and beyond(row["lo"], row["hi"]) else text


# ------------------------------------------------------------------------------------------------ report

def _lookup(rows: list[dict]) -> dict:
    return {(r["kind"], r["drive"], r["box_source"], r["vehicles"], r["input"], r["metric"], r["statistic"]): r
            for r in rows}


def marginal_table(rows: list[dict], metric: str, boxes, versions=VERSIONS) -> list[str]:
    """Markdown table of one metric: a row per box source, vehicles and drive version; columns pairs,
    registered, tracks, and median / mean with intervals of the partial and the completed input."""
    look = _lookup(rows)
    head = ["box source", "vehicles", "drive", "pairs", "registered", "tracks"] + [
        f"{INPUT_LABELS[i]} {s}" for i in INPUTS for s in STATISTICS]
    lines = ["| " + " | ".join(head) + " |", "|---|---|---|" + "---:|" * (len(head) - 3)]
    for box in boxes:
        for which in SUBSETS:
            for v in versions:
                r0 = look.get(("marginal", v, box, which, "partial", metric, "median"))
                if r0 is None:
                    continue
                cells = [interval_text(look[("marginal", v, box, which, i, metric, s)]) for i in INPUTS
                         for s in STATISTICS]
                lines.append(f"| {box} | {which} | {v} | {r0['pairs']} | {r0['registered']} | {r0['groups']} | "
                             + " | ".join(cells) + " |")
    return lines


def paired_table(rows: list[dict], boxes) -> list[str]:
    """Markdown table of the differences skewed - unskewed: a row per box source, vehicles and input;
    columns pairs in both, registered in both, vehicles, and mean / median difference of each metric."""
    look = _lookup(rows)
    units = {"rot_err": "deg", "trans_err": "m"}
    head = ["box source", "vehicles", "input", "pairs in both", "registered in both", "street vehicles"] + [
        f"{m.split('_')[0]}. {s} diff ({units[m]})" for m in METRICS for s in ("mean", "median")]
    lines = ["| " + " | ".join(head) + " |", "|---|---|---|" + "---:|" * (len(head) - 3)]
    for box in boxes:
        for which in SUBSETS:
            for inp in INPUTS:
                r0 = look.get(("paired", "skewed-unskewed", box, which, inp, "rot_err", "mean"))
                if r0 is None:
                    continue
                cells = [interval_text(look[("paired", "skewed-unskewed", box, which, inp, m, s)], signed=True)
                         for m in METRICS for s in ("mean", "median")]
                lines.append(f"| {box} | {which} | {INPUT_LABELS[inp]} | {r0['pairs']} | {r0['registered']} | "
                             f"{r0['groups']} | " + " | ".join(cells) + " |")
    return lines


def reading_lines(rows: list[dict]) -> list[str]:
    """Bullets for the paired rows of ``rows`` (:func:`paired_rows`): one per box source and vehicles without a
    difference, one per difference whose interval excludes 0 (skew changes the error there), then how many
    of the others hold 0 (one line saying none is beyond its interval when that is so)."""
    paired = [r for r in rows if r["kind"] == "paired"]
    empty = list(dict.fromkeys((r["box_source"], r["vehicles"]) for r in paired if r["n"] == 0))
    paired = [r for r in paired if r["n"] > 0]
    no_iv = [r for r in paired if r["lo"] is None or (isinstance(r["lo"], float) and math.isnan(r["lo"]))]
    out = [r for r in paired if beyond(r["lo"], r["hi"])]
    held = len(paired) - len(out) - len(no_iv)
    lines = [f"- No pair of {v} vehicles registered in both drives with {b} boxes: those rows are empty."
             for b, v in empty]
    if no_iv:
        lines.append(f"- {len(no_iv)} differences have no interval (their pairs are of one street vehicle).")
    if not out:
        return lines + [f"- No difference skewed - unskewed is beyond its interval: all {held} intervals hold 0, so on "
                        "these pairs the skew's effect on registration is not told apart from zero."]
    for r in out:
        unit = "deg" if r["metric"] == "rot_err" else "m"
        lines.append(f"- {r['box_source']} boxes, {r['vehicles']} vehicles, {INPUT_LABELS[r['input']]} input, "
                     f"{METRIC_LABELS[r['metric']].split(' (')[0]}: the {r['statistic']} per-pair difference skewed - "
                     f"unskewed is {interval_text(r, signed=True).strip('*')} {unit}, "
                     f"interval {beyond(r['lo'], r['hi'])}"
                     f" ({'higher' if r['lo'] > 0 else 'lower'} with skew; {r['n']} pairs, "
                     f"{r['groups']} street vehicles"
                     + (f", Wilcoxon p {r['wilcoxon_p']:.2g}" if r["wilcoxon_p"] is not None else "") + ").")
    lines.append(f"- The other {held} paired intervals hold 0.")
    return lines


def report_lines(rows: list[dict], meta: dict) -> list[str]:
    """The whole skew.md (without the provenance block): tables first, then how to read them."""
    boxes = meta["boxes"]
    lines = [f"# Scan skew and registration ({meta['seq']}, frames {meta['frames']}, {meta['model']})", "",
             "## Differences skewed - unskewed, same pairs", "",
             "Mean and median of the per-pair differences over the pairs present in both drives (matched by street "
             "vehicle and frames), with 95% intervals resampling whole street vehicles; **bold**: the interval "
             "excludes 0.", "", *paired_table(rows, boxes), ""]
    for m in METRICS:
        lines += [f"## {METRIC_LABELS[m][0].upper() + METRIC_LABELS[m][1:]} per drive version", "",
                  *marginal_table(rows, m, boxes), ""]
    lines += ["## How to read them", "", *reading_lines(rows), "",
              f"- Drives: {meta['drives']}. Both were made from seed {meta['seed']} with {meta['scans']} scans: "
              "the same street, vehicles, ego motion and noise seeds; the skewed one scans each column of the "
              "0.1 s sweep at its own time (ego and vehicles where they are then), the unskewed one every ray at "
              "the frame's time. Labels and poses are those of the frame's time in both.",
              "- Per version: registered pairs are those with a partial rotation error (>= 3 points in both "
              "crops); the intervals resample tracks (track_id) as the run's summary.json does, whose 'all' rows "
              "these are. Errors are against the motion of the labelled boxes (rotation: geodesic angle).",
              "- Skew moves each point by the distance its object (relative to the sensor) travels between the "
              "column's firing time and the frame's time: up to 0.05 s x the relative speed. A parked vehicle's "
              "skew comes from the ego's motion only; a moving vehicle's adds its own speed. The labels "
              "themselves are at the frame's time, so skew is an error the boxes do not share.",
              f"- Skew changes which frames a vehicle is labelled in (a label needs >= 8 points), so the tracklets "
              f"differ: pairs in both / all pairs: {meta['overlap']}. Moving: parked = 0 in gt/vehicles.csv "
              "(lane traffic and vehicles that pull out; the latter stand in their bay before they do).",
              f"- Registration: `harness registration` settings {meta['settings']}; runs under {meta['work']}. "
              "Every number: skew.csv (kind marginal / paired, one row per statistic)."]
    return lines


# ----------------------------------------------------------------------------------------------- drives

def _manifest(root: Path, seq: str) -> dict:
    path = sim_drive_dir(root, parse_sequence(seq)) / SIM_MANIFEST
    try:
        m = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise DataError(path, f"not a finished simulated drive ({e.__class__.__name__})") from None
    if not isinstance(m, dict):
        raise DataError(path, "not a simulated drive's manifest")
    return m


def _simulate(root: Path, ref, scans: int, seed: int, skew: bool, cache: bool) -> None:
    """Make one version of the drive ``ref`` in the KITTI root ``root`` unless it is there already."""
    from kitti_io.sim.drive import drive_is_made, simulate_drive

    if not drive_is_made(root, ref.drive, scans, seed, replace_stale=cache, skew=skew):
        print(f"note: simulating {ref.name} ({scans} scans, seed {seed}, {'with' if skew else 'without'} skew) into "
              f"{root}", file=sys.stderr, flush=True)
    simulate_drive(root, ref.drive, scans, seed, replace_stale=cache, skew=skew)


def prepare_drives(args, ref) -> tuple[Path, Path]:
    """The KITTI roots (skewed, unskewed) of ``ref``'s two versions, made where needed (module docstring),
    after checking that they differ by the skew alone. DataError / ValueError on bad options or drives."""
    scans = SIM_DEFAULT_FRAMES if args.scans is None else args.scans
    seed = ref.drive if args.seed is None else args.seed
    if (args.skewed_root is None) != (args.unskewed_root is None):
        raise DataError(None, "give --skewed-root and --unskewed-root together")
    if args.skewed_root is not None:
        if args.sim_root is not None or args.scans is not None or args.seed is not None:
            raise DataError(None, "--sim-root, --scans and --seed make drives; they do not apply to given roots")
        skewed, unskewed = Path(args.skewed_root).expanduser(), Path(args.unskewed_root).expanduser()
    elif args.sim_root is not None:
        base = Path(args.sim_root).expanduser()
        skewed, unskewed = base / "skew", base / "noskew"
        _simulate(skewed, ref, scans, seed, True, cache=False)
        _simulate(unskewed, ref, scans, seed, False, cache=False)
    else:
        if (scans, seed) != (SIM_DEFAULT_FRAMES, ref.drive):
            raise DataError(None, f"the simulation cache's {ref.name} has {SIM_DEFAULT_FRAMES} scans and seed "
                                  f"{ref.drive}: give --sim-root ROOT for other --scans / --seed")
        from kitti_io.sim import ensure_sim_drive

        skewed, unskewed = ensure_sim_drive(ref.name), sim_cache_root() / "noskew"
        _simulate(unskewed, ref, scans, seed, False, cache=True)
    check_same_drive(_manifest(skewed, ref.name), _manifest(unskewed, ref.name))
    return skewed, unskewed


# ------------------------------------------------------------------------------------------ registration

def work_folder(args, roots: tuple[Path, Path], seq: str) -> Path:
    """``--work``, else ``~/.cache/vpc-harness/bench_sim_skew/<seq>-<key>``: key a hash of both drives'
    roots and manifests, the frames and the model (box sources run in their own subfolders)."""
    if args.work:
        return Path(args.work).expanduser()
    blob = json.dumps({"roots": [str(r.resolve()) for r in roots], "manifests": [_manifest(r, seq) for r in roots],
                       "frames": args.frames, "model": args.model}, sort_keys=True)
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "vpc-harness" / "bench_sim_skew"
    return base / f"{seq}-{hashlib.sha256(blob.encode()).hexdigest()[:12]}"


def run_version(root: Path, seq: str, frames: str, box: str, model: str, out: Path, workers: int) -> pd.DataFrame:
    """One ``harness registration`` run (library call, figures off) of ``seq`` under ``root`` into ``out``
    (continued when it is there); its pairs labelled with the drive's vehicles (:func:`label_pairs`)."""
    from harness.inputs.box_sources import BoxSource
    from harness.protocols.registration import RegistrationConfig, run_registration
    from harness.runs.run_context import RunContext
    from kitti_io.extract import parse_frames
    from kitti_io.sequences import open_sequence

    drive = open_sequence(seq, root)
    ctx = RunContext(out, cache_dir=out.parent / "completions", progress=False, figures=False, kitti_root=root,
                     workers=workers, argv=("bench/sim_skew.py",))
    res = run_registration(drive, ctx, RegistrationConfig(model=model, box_source=BoxSource(box)),
                           frames=parse_frames(frames, drive))
    vpath = sim_drive_dir(root, parse_sequence(seq)) / "gt" / "vehicles.csv"
    try:
        vehicles = vehicle_table(pd.read_csv(vpath))
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as e:
        raise DataError(vpath, f"cannot read the vehicles table ({e})") from None
    return label_pairs(res.pairs, vehicles)


def measure(args, ref, roots: tuple[Path, Path], boxes: list[str], work: Path) -> tuple[list[dict], dict]:
    """Every run, then the rows of skew.csv and the overlap counts per box source."""
    rows, overlap = [], {}
    for box in boxes:
        labelled = {}
        for version, root in zip(VERSIONS, roots):
            t = time.perf_counter()
            p = run_version(root, ref.name, args.frames, box, args.model, work / f"{version}-{box}", args.workers)
            print(f"{version} {box}: {len(p)} pairs, {len(registered(p))} registered ({time.perf_counter() - t:.0f} s)",
                  flush=True)
            labelled[version] = p
            rows += marginal_rows(p, version, box)
        rows += paired_rows(labelled["skewed"], labelled["unskewed"], box, ref.name)
        n_both = len(labelled["skewed"].merge(labelled["unskewed"], on=list(PAIR_KEY)))
        overlap[box] = f"{n_both} / {len(labelled['skewed'])} skewed, {len(labelled['unskewed'])} unskewed"
    return rows, overlap


def _boxes(text: str) -> list[str]:
    from harness.inputs.box_sources import BOX_SOURCES

    boxes = [b.strip() for b in text.split(",") if b.strip()]
    bad = [b for b in boxes if b not in BOX_SOURCES]
    if not boxes or bad or len(set(boxes)) != len(boxes):
        raise DataError(None, f"--box-sources '{text}': a comma list of distinct {', '.join(BOX_SOURCES)}")
    return boxes


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seq", default="sim_00", help="the simulated drive, sim_NN (default sim_00)")
    ap.add_argument("--frames", default=DEFAULT_FRAMES, help="frames to register, A-B (default %(default)s)")
    ap.add_argument("--box-sources", default=DEFAULT_BOXES, help="box sources, comma list (default %(default)s)")
    ap.add_argument("--model", default="vpcnet", help="completion model of harness registration (default vpcnet)")
    ap.add_argument("--sim-root", default=None,
                    help="make both drives here (ROOT/skew, ROOT/noskew) instead of the cache")
    ap.add_argument("--scans", type=int, default=None,
                    help=f"scans of the drives --sim-root makes (default {SIM_DEFAULT_FRAMES})")
    ap.add_argument("--seed", type=int, default=None, help="seed of the drives --sim-root makes (default NN of sim_NN)")
    ap.add_argument("--skewed-root", default=None, help="KITTI root holding the skewed drive (with --unskewed-root)")
    ap.add_argument("--unskewed-root", default=None, help="KITTI root holding the drive made with --no-skew")
    ap.add_argument("--workers", type=int, default=1, help="ICP processes of each run (default 1)")
    ap.add_argument("--work", default=None, help="folder of the registration runs (default under ~/.cache/vpc-harness)")
    ap.add_argument("--out", default=str(REPO / "results/sim_realism"),
                    help="output folder (default results/sim_realism)")
    args = ap.parse_args(argv)
    try:
        ref = parse_sequence(args.seq)
        if ref.kind != "sim":
            raise DataError(None, f"--seq '{args.seq}' is not a simulated drive (sim_00 .. sim_99)")
        boxes = _boxes(args.box_sources)
        roots = prepare_drives(args, ref)
        work = work_folder(args, roots, ref.name)
        rows, overlap = measure(args, ref, roots, boxes, work)
    except (DataError, ValueError) as e:  # SettingError is a ValueError
        print(f"error: {e}", file=sys.stderr)
        return 2
    m = _manifest(roots[0], ref.name)
    settings = f"--seq {ref.name} --frames {args.frames} --model {args.model} --box-source {{{','.join(boxes)}}}"
    meta = {"seq": ref.name, "frames": args.frames, "model": args.model, "boxes": boxes, "seed": m.get("seed"),
            "scans": m.get("frames"), "drives": f"skewed {roots[0]}, unskewed {roots[1]}", "work": work,
            "overlap": "; ".join(f"{b}: {v}" for b, v in overlap.items()), "settings": f"`{settings}`"}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(rows, columns=CSV_COLUMNS).to_csv(out / "skew.csv", index=False)
    config = {"seq": ref.name, "frames": args.frames, "box_sources": ",".join(boxes), "model": args.model,
              "skewed_root": str(roots[0]), "unskewed_root": str(roots[1]), "scans": m.get("frames"),
              "seed": m.get("seed"), "sim_version": m.get("version"), "work": str(work)}
    write_report(out / "skew.md", report_lines(rows, meta), config,
                 [sys.argv[0], *(sys.argv[1:] if argv is None else argv)])
    return 0


if __name__ == "__main__":
    sys.exit(main())
