"""How real the simulated drives look: simulated vehicle crops and tracks against every real KITTI sample.

Real: every sample under the KITTI root (default ../shared/data/kitti): each tracking sequence (crops and
tracks), the object-benchmark frames (``object``: crops only, no tracks) and each raw drive with its
``tracklet_labels.xml`` (crops where its scans are present, tracks always). Simulated: one or several
``sim_NN`` drives, pooled (made in the simulation cache on first use, or read from ``--sim-root``).

Measured against the targets of issue 17 (one row per target in ``targets.csv`` and at the top of
``realism.md``):

* median points per crop by range bin (0-10, 10-20, 20-30, 30-40, 40-60, 60-80 m; range of the box
  centre in the sensor's xy plane): simulated / real within 1.2x in every bin with >= 20 real crops;
* the shares of crops under 10 and under 100 points, within 40 m and overall: simulated / real within 1.5x;
* points per ring and rings hit per crop, at 10-20 m and in every bin with >= 20 real crops: within 1.2x.
  The ring of a point is *estimated* from its elevation angle (nearest nominal HDL-64E beam,
  :func:`estimate_rings`), for real and simulated points alike (the simulator's own ring index is not used);
* the distribution of |yaw change| of a track's labelled box between adjacent frames f, f + 1 (sensor frame,
  degrees): two-sample Kolmogorov-Smirnov test, target p >= 0.05 (not told apart at 5 %), against the real
  tracks of the tracking sequences (tracking 0000 in the sample); raw-drive tracklets reported beside.

Writes ``realism.md``, ``realism.csv`` (per-bin table), ``targets.csv``, ``points_vs_range.png`` and
``relative_yaw.png`` into ``--out`` (default results/sim_realism).

    python bench/sim_realism.py [--sim sim_00[,sim_01 | sim_00..sim_27]] [--sim-root ROOT]
                                [--kitti-root ../shared/data/kitti] [--classes Car] [--out DIR]
"""
from __future__ import annotations

import argparse
import math
import os
import re
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from kitti_io.atomic import atomic_open, atomic_savefig, atomic_to_csv
from kitti_io.crops import frame_crops, parse_classes
from kitti_io.drive import Drive
from kitti_io.errors import DataError
from kitti_io.provenance import write_report
from kitti_io.sequences import open_sequence
from kitti_io.sim.scanners import HDL64E_ELEVATIONS_DEG

REPO = Path(__file__).resolve().parents[1]
SAMPLE = Path(os.environ.get("VPC_SHARED_DATA", REPO.parent / "shared" / "data")) / "kitti"
BINS = (0, 10, 20, 30, 40, 60, 80)
MIN_REAL_CROPS = 20          # a bin with fewer real crops is not tested
POINTS_FACTOR = 1.2          # median points per crop, per bin
SHARES_FACTOR = 1.5          # shares of crops under 10 / 100 points
RINGS_FACTOR = 1.2           # points per ring, rings hit
KS_ALPHA = 0.05              # relative yaw: the KS test must not reject at this level
SMALL_POINTS = (10, 100)
NEAR_M = 40.0
YAW_QUANTILES = (0.25, 0.5, 0.75, 0.9, 0.99)
CROP_COLUMNS = ["seq", "frame", "track_id", "type", "range", "points", "rings", "per_ring"]
TRACK_COLUMNS = ["seq", "track_id", "frame", "yaw", "range"]
YAW_COLUMNS = ["seq", "track_id", "frame", "range", "dyaw_deg"]
_SIM_RANGE = re.compile(r"^sim_(\d{2})\.\.sim_(\d{2})$")


# ----------------------------------------------------------------------------------------- pure statistics

def estimate_rings(points: np.ndarray, elevations_deg=HDL64E_ELEVATIONS_DEG) -> np.ndarray:
    """The laser ring of each point, estimated from its elevation angle.

    Args:
        points: (N, >=3) x, y, z in the sensor (velodyne) frame, origin at the optical centre.
        elevations_deg: (R,) the beam elevations in degrees, ring 0 first (default: the nominal HDL-64E
            layout, +2.0 deg for ring 0 to -24.8 deg for ring 63).

    Returns:
        (N,) int64: the index of the beam whose elevation is nearest ``atan2(z, hypot(x, y))``; a point
        above the highest or below the lowest beam gets that beam.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 3:
        raise ValueError(f"points must be (N, >=3), got shape {p.shape}")
    elev = np.radians(np.asarray(elevations_deg, dtype=np.float64))
    if elev.ndim != 1 or len(elev) == 0:
        raise ValueError("elevations_deg must be a non-empty 1-D sequence")
    if len(p) == 0:
        return np.zeros(0, dtype=np.int64)
    e = np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1]))
    return np.abs(e[:, None] - elev[None, :]).argmin(axis=1).astype(np.int64)


def ring_stats(points: np.ndarray, elevations_deg=HDL64E_ELEVATIONS_DEG) -> tuple[int, int, float]:
    """(points, rings hit, points per ring) of one crop: (N, >=3) sensor-frame points; rings by
    :func:`estimate_rings`; points per ring is N / rings hit, NaN for an empty crop."""
    n = int(len(points))
    if n == 0:
        return 0, 0, float("nan")
    rings = int(len(np.unique(estimate_rings(points, elevations_deg))))
    return n, rings, n / rings


def wrap_angle(a):
    """Angles (radians, any shape) wrapped into [-pi, pi)."""
    return (np.asarray(a, dtype=np.float64) + math.pi) % (2.0 * math.pi) - math.pi


def relative_yaw(tracks: pd.DataFrame) -> pd.DataFrame:
    """|yaw change| of each track's box between adjacent frames f and f + 1.

    Args:
        tracks: one row per (seq, track_id, frame) with ``yaw`` (radians, sensor frame of that frame) and
            ``range`` (m); ``seq`` may be absent (one drive). A track missing in frame f + 1 gives no pair there.

    Returns:
        DataFrame ``seq, track_id, frame`` (f), ``range`` (at f), ``dyaw_deg``: |wrap(yaw(f+1) - yaw(f))|
        in degrees, in [0, 180]; sorted by seq, track_id, frame.

    Raises:
        ValueError: missing columns, or a (seq, track_id, frame) given twice.
    """
    t = tracks if "seq" in tracks else tracks.assign(seq="")
    missing = {"track_id", "frame", "yaw", "range"} - set(t.columns)
    if missing:
        raise ValueError(f"tracks lack the column(s) {', '.join(sorted(missing))}")
    keys = ["seq", "track_id", "frame"]
    if t.duplicated(keys).any():
        raise ValueError("a (seq, track_id, frame) appears twice in the tracks")
    t = t[keys + ["yaw", "range"]]
    nxt = t.assign(frame=t["frame"] - 1)[keys + ["yaw"]]
    both = t.merge(nxt, on=keys, suffixes=("", "_next"))
    d = np.abs(wrap_angle(both["yaw_next"].to_numpy() - both["yaw"].to_numpy()))
    out = both[keys + ["range"]].assign(dyaw_deg=np.degrees(d))
    return out.sort_values(keys).reset_index(drop=True)


def yaw_summary(dyaw_deg) -> dict:
    """n, share of exact zeros and the :data:`YAW_QUANTILES` (``q25`` ... ``q99``) of (M,) |yaw changes|
    in degrees (NaN quantiles when M = 0)."""
    x = np.asarray(dyaw_deg, dtype=np.float64)
    out = {"n": int(len(x)), "zeros": float(np.mean(x == 0.0)) if len(x) else float("nan")}
    for q in YAW_QUANTILES:
        out[f"q{round(q * 100)}"] = float(np.quantile(x, q)) if len(x) else float("nan")
    out["max"] = float(x.max()) if len(x) else float("nan")
    return out


def ks_compare(a, b) -> dict:
    """Two-sample Kolmogorov-Smirnov test (scipy.stats.ks_2samp, two-sided) of the 1-D samples a and b:
    ``statistic``, ``pvalue``, ``n_a``, ``n_b``. ValueError when either is empty."""
    from scipy.stats import ks_2samp

    a, b = np.asarray(a, dtype=np.float64).ravel(), np.asarray(b, dtype=np.float64).ravel()
    if len(a) == 0 or len(b) == 0:
        raise ValueError(f"the KS test needs two non-empty samples (got {len(a)} and {len(b)} values)")
    r = ks_2samp(a, b)
    return {"statistic": float(r.statistic), "pvalue": float(r.pvalue), "n_a": len(a), "n_b": len(b)}


def bin_labels(bins=BINS) -> list[str]:
    """'0-10', '10-20', ... for consecutive edges (metres, each bin [lo, hi))."""
    return [f"{lo:g}-{hi:g}" for lo, hi in zip(bins[:-1], bins[1:])]


def bin_table(crops: pd.DataFrame, bins=BINS) -> pd.DataFrame:
    """Per range bin [lo, hi) of ``crops`` (columns range, points, rings, per_ring, one row per crop):
    ``crops`` (count), ``q25``, ``median``, ``q75`` of points, ``rings`` (median rings hit, empty crops
    counted as 0) and ``per_ring`` (median points per ring over the non-empty crops). Index: the
    :func:`bin_labels`; empty bins hold NaN."""
    crops = crops.astype({c: float for c in ("range", "points", "rings", "per_ring")})
    cut = pd.cut(crops["range"], list(bins), right=False, labels=bin_labels(bins))
    g = crops.assign(bin=cut).groupby("bin", observed=False)
    out = pd.DataFrame({"crops": g.size(), "q25": g["points"].quantile(0.25), "median": g["points"].median(),
                        "q75": g["points"].quantile(0.75), "rings": g["rings"].median(),
                        "per_ring": g["per_ring"].median()})
    out.index = out.index.astype(str)
    return out


def small_shares(crops: pd.DataFrame, thresholds=SMALL_POINTS, near_m: float = NEAR_M) -> pd.DataFrame:
    """Share of crops with fewer than k points, for k in ``thresholds``, within ``near_m`` and overall.

    Returns:
        DataFrame indexed by 'under k points, < near_m m' / 'under k points, all ranges' with ``share``
        (NaN for no crops), ``count`` (crops under k) and ``crops`` (crops in the range).
    """
    rows = {}
    for scope, d in ((f"< {near_m:g} m", crops[crops["range"] < near_m]), ("all ranges", crops)):
        for k in thresholds:
            under = int((d["points"] < k).sum())
            rows[f"under {k} points, {scope}"] = {"share": under / len(d) if len(d) else float("nan"),
                                                 "count": under, "crops": int(len(d))}
    return pd.DataFrame.from_dict(rows, orient="index")


def ratio(sim: float, real: float) -> float:
    """sim / real: 1.0 when both are 0, inf when only real is 0, NaN when either is NaN."""
    if math.isnan(sim) or math.isnan(real):
        return float("nan")
    if real == 0:
        return 1.0 if sim == 0 else float("inf")
    return sim / real


def band_check(r: float, factor: float) -> tuple[bool, float]:
    """Whether the ratio ``r`` lies in [1 / factor, factor], and by what factor it misses the band
    (1.0 inside it, ``r / factor`` above, ``1 / (r * factor)`` below; inf for r = 0 or inf). NaN r:
    (False, NaN)."""
    if math.isnan(r):
        return False, float("nan")
    if r <= 0 or math.isinf(r):
        return False, float("inf")
    if 1.0 / factor <= r <= factor:
        return True, 1.0
    return False, (r / factor) if r > factor else 1.0 / (r * factor)


TARGET_COLUMNS = ["target", "scope", "real", "sim", "measured", "criterion", "met", "off", "note"]


def _ratio_row(target: str, scope: str, real: float, sim: float, n_real: int, factor: float,
               min_real: int) -> dict:
    """One ratio row of :func:`target_rows`: untested when fewer than ``min_real`` real crops back it."""
    r = ratio(sim, real)
    row = {"target": target, "scope": scope, "real": real, "sim": sim, "measured": r,
           "criterion": f"sim/real in [{1 / factor:.3g}, {factor:g}]", "note": f"{n_real} real crops"}
    if n_real < min_real:
        return {**row, "met": "untested", "off": float("nan"),
                "note": f"{n_real} real crop{'' if n_real == 1 else 's'} (< {min_real}): not tested"}
    ok, off = band_check(r, factor)
    return {**row, "met": "yes" if ok else "no", "off": off}


def target_rows(real_bins: pd.DataFrame, sim_bins: pd.DataFrame, real_shares: pd.DataFrame,
                sim_shares: pd.DataFrame, yaw_ks: dict | None, min_real: int = MIN_REAL_CROPS) -> pd.DataFrame:
    """Every target measurement, one row each (the machine-readable ``targets.csv``).

    Args:
        real_bins, sim_bins: :func:`bin_table` of the real and simulated crops (same bins).
        real_shares, sim_shares: :func:`small_shares` of both.
        yaw_ks: :func:`ks_compare` of the real (a) and simulated (b) |yaw changes| plus ``real_median`` and
            ``sim_median``; None when either side has no pair (the row is then untested).
        min_real: the fewest real crops a bin (or share scope) needs to be tested.

    Returns:
        DataFrame with :data:`TARGET_COLUMNS`: ``measured`` the tested value (sim/real ratio, or the KS
        p-value), ``met`` 'yes' / 'no' / 'untested', ``off`` the factor by which a ratio misses its band
        (:func:`band_check`; alpha / p for the KS row), NaN where untested.
    """
    rows = []
    for b in real_bins.index:
        n = int(real_bins.at[b, "crops"])
        rows.append(_ratio_row("median points per crop", f"{b} m", real_bins.at[b, "median"],
                               sim_bins.at[b, "median"], n, POINTS_FACTOR, min_real))
    for s in real_shares.index:
        rows.append(_ratio_row("share of crops with few points", s.replace("under", "<"), real_shares.at[s, "share"],
                               sim_shares.at[s, "share"], int(real_shares.at[s, "crops"]), SHARES_FACTOR, min_real))
    for col, name in (("per_ring", "points per ring"), ("rings", "rings hit per crop")):
        b = "10-20"
        if b in real_bins.index:
            rows.append(_ratio_row(f"{name}, 10-20 m", f"{b} m", real_bins.at[b, col], sim_bins.at[b, col],
                                   int(real_bins.at[b, "crops"]), RINGS_FACTOR, min_real))
        for b in real_bins.index:
            rows.append(_ratio_row(f"{name} by range bin", f"{b} m", real_bins.at[b, col], sim_bins.at[b, col],
                                   int(real_bins.at[b, "crops"]), RINGS_FACTOR, min_real))
    rows.append(_yaw_row(yaw_ks))
    return pd.DataFrame(rows, columns=TARGET_COLUMNS)


def _yaw_row(ks: dict | None) -> dict:
    """The relative-yaw row of :func:`target_rows` (real, sim: the median |yaw change| in degrees)."""
    row = {"target": "relative yaw, adjacent frames (KS)", "scope": "|yaw(f+1) - yaw(f)|",
           "criterion": f"KS p >= {KS_ALPHA:g}"}
    if ks is None:
        return {**row, "real": float("nan"), "sim": float("nan"), "measured": float("nan"), "met": "untested",
                "off": float("nan"), "note": "no adjacent-frame pair on one side: not tested"}
    p = ks["pvalue"]
    return {**row, "real": ks["real_median"], "sim": ks["sim_median"], "measured": p,
            "met": "yes" if p >= KS_ALPHA else "no",
            "off": 1.0 if p >= KS_ALPHA else (KS_ALPHA / p if p > 0 else float("inf")),
            "note": f"KS statistic {ks['statistic']:.3f}, {ks['n_a']} real / {ks['n_b']} sim pairs"}


def _fmt(v: float) -> str:
    """3 significant digits, whole numbers from 100 up to 1e6 ('2388', '0.533', '7.7e-230')."""
    if v is None or math.isnan(v):
        return "nan"
    return f"{v:.0f}" if 100 <= abs(v) < 1e6 else f"{v:.3g}"


def _is_ks(row) -> bool:
    return str(row["criterion"]).startswith("KS")


def _measured_text(row) -> str:
    """'10-20 m: 252 / 473 = 0.533x' (sim / real = ratio), or for the KS row 'p = .., KS statistic ..'."""
    if _is_ks(row):
        return (f"p = {_fmt(row['measured'])}, {row['note']}; median {_fmt(row['real'])} deg real, "
                f"{_fmt(row['sim'])} deg sim")
    text = f"{row['scope']}: {_fmt(row['sim'])} / {_fmt(row['real'])} = {_fmt(row['measured'])}x"
    return text + (" (untested)" if row["met"] == "untested" else "")


def _how_far_text(row) -> str:
    """What a failing or untested row of :func:`target_rows` says in the summary's 'how far'."""
    if row["met"] == "untested":
        return f"{row['scope']}: {row['note']}"
    if _is_ks(row):
        return f"p = {_fmt(row['measured'])} < {KS_ALPHA:g}"
    return f"{row['scope']}: {_fmt(row['measured'])}x, off the band by {_fmt(row['off'])}x"


def target_summary(rows: pd.DataFrame) -> pd.DataFrame:
    """One row per target of :func:`target_rows`, in their order: ``target``, ``measured`` (each scope's
    sim / real = ratio, or the KS p-value and statistic), ``target value`` (the criterion), ``met`` ('yes'
    when every tested scope is met and one at least is tested, 'no' when one fails, 'untested' when none
    is tested) and ``how far`` (each failing scope and its miss, then the untested scopes; '-' for none)."""
    out = []
    for target, g in rows.groupby("target", sort=False):
        recs = g.to_dict("records")
        tested = [r for r in recs if r["met"] != "untested"]
        met = "untested" if not tested else "yes" if all(r["met"] == "yes" for r in tested) else "no"
        far = [_how_far_text(r) for r in recs if r["met"] == "no"] + [_how_far_text(r) for r in recs
                                                                      if r["met"] == "untested"]
        out.append({"target": target, "measured": "; ".join(_measured_text(r) for r in recs),
                    "target value": recs[0]["criterion"], "met": met, "how far": "; ".join(far) or "-"})
    return pd.DataFrame(out, columns=["target", "measured", "target value", "met", "how far"])


# ------------------------------------------------------------------------------------------ reading drives

def crop_table(drive: Drive, classes=("Car",), elevations_deg=HDL64E_ELEVATIONS_DEG) -> pd.DataFrame:
    """One row per crop of ``classes`` in every frame of ``drive`` that has a scan (:data:`CROP_COLUMNS`):
    ``range`` the box centre's distance in the sensor's xy plane (m), ``points``, ``rings`` and
    ``per_ring`` from :func:`ring_stats` (rings estimated from elevation)."""
    rows = []
    for f in drive.frames:
        for c in frame_crops(drive, f, tuple(classes)):
            n, rings, per_ring = ring_stats(c.points[:, :3], elevations_deg)
            rows.append((drive.name, f, c.track_id, c.type, float(np.hypot(*c.box.center[:2])), n, rings, per_ring))
    return pd.DataFrame(rows, columns=CROP_COLUMNS)


def track_table(drive: Drive, classes=("Car",)) -> pd.DataFrame:
    """One row per labelled box of ``classes`` in every labelled frame of ``drive`` (scan or not;
    :data:`TRACK_COLUMNS`): ``yaw`` the box yaw in that frame's sensor frame (rad), ``range`` (m)."""
    rows = [(drive.name, o.track_id, f, float(o.box.yaw), float(np.hypot(*o.box.center[:2])))
            for f in drive.label_frames for o in drive.labels(f, tuple(classes))]
    return pd.DataFrame(rows, columns=TRACK_COLUMNS)


def parse_sim_names(text: str) -> list[str]:
    """'sim_00,sim_03..sim_05' -> ['sim_00', 'sim_03', 'sim_04', 'sim_05'] (order kept, repeats dropped);
    ValueError naming the bad item."""
    names: list[str] = []
    for item in (s.strip() for s in text.split(",")):
        m = _SIM_RANGE.match(item)
        if m:
            lo, hi = int(m.group(1)), int(m.group(2))
            if hi < lo:
                raise ValueError(f"--sim '{item}': the range runs backwards")
            names += [f"sim_{k:02d}" for k in range(lo, hi + 1)]
        elif re.fullmatch(r"sim_\d{2}", item):
            names.append(item)
        else:
            raise ValueError(f"--sim '{item}': expected sim_NN or a range sim_NN..sim_MM, comma-separated")
    return list(dict.fromkeys(names))


def real_samples(root: Path) -> list[tuple[str, Drive]]:
    """Every real sample under the KITTI root, as (kind, drive): 'tracking' for each
    ``tracking/training/velodyne/SSSS``, 'object' for ``object/training/velodyne``, 'raw' for each
    ``raw/<date>/<date>_drive_NNNN_sync`` holding ``tracklet_labels.xml`` (its scans may be absent: tracks
    only). DataError when there is none."""
    out = []
    for d in sorted((root / "tracking" / "training" / "velodyne").glob("[0-9][0-9][0-9][0-9]")):
        out.append(("tracking", open_sequence(f"tracking_{d.name}", root)))
    if (root / "object" / "training" / "velodyne").is_dir():
        out.append(("object", open_sequence("object", root)))
    for d in sorted((root / "raw").glob("*/*_drive_[0-9][0-9][0-9][0-9]_sync")):
        if (d / "tracklet_labels.xml").is_file():
            out.append(("raw", open_sequence(d.name[: -len("_sync")], root)))
    if not out:
        raise DataError(root, "no real KITTI sample here (tracking/training/velodyne/SSSS, object/training/velodyne "
                              "or raw/<date>/<date>_drive_NNNN_sync with tracklet_labels.xml)")
    return out


def open_sims(names: list[str], sim_root: str | None) -> list[Drive]:
    """The simulated drives ``names``: read from the KITTI root ``sim_root``, or (None) from the
    simulation cache, made there on first use (:func:`kitti_io.sim.ensure_sim_drive`)."""
    if sim_root is not None:
        return [open_sequence(n, sim_root) for n in names]
    from kitti_io.sim import ensure_sim_drive

    return [open_sequence(n, None, make_sim=ensure_sim_drive) for n in names]


# ------------------------------------------------------------------------------------------------ measuring

def _concat(frames: list[pd.DataFrame], columns: list[str]) -> pd.DataFrame:
    frames = [f for f in frames if len(f)]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=columns)


def _yaw_ks(real: pd.DataFrame, sim: pd.DataFrame) -> dict | None:
    """:func:`ks_compare` of two :func:`relative_yaw` tables (a real, b sim) with both medians; None if one is empty."""
    if real.empty or sim.empty:
        return None
    return {**ks_compare(real["dyaw_deg"], sim["dyaw_deg"]), "real_median": float(real["dyaw_deg"].median()),
            "sim_median": float(sim["dyaw_deg"].median())}


def measure(real: list[tuple[str, Drive]], sims: list[Drive], classes) -> dict:
    """Every table of the report from the real samples (kind, drive) and the simulated drives.

    Returns a dict: ``real_crops``, ``sim_crops`` (:func:`crop_table`, pooled), ``real_bins``,
    ``sim_bins``, ``bins`` (both side by side with the sim/real ratios), ``real_shares``, ``sim_shares``,
    ``yaw`` (label -> :func:`relative_yaw` table: each real source with tracks, 'real: tracking sequences',
    'real: all' and 'simulated'), ``ks`` (target: tracking sequences against simulated), ``ks_beside``
    (label -> KS dict or None, the other real sources and ranges < 40 m) and ``targets``
    (:func:`target_rows`).

    Raises:
        DataError: no crop of ``classes`` among the real samples, or none in the simulated drives.
    """
    rc = _concat([crop_table(d, classes) for _, d in real if d.frames], CROP_COLUMNS)
    sc = _concat([crop_table(d, classes) for d in sims], CROP_COLUMNS)
    for side, c in (("real samples", rc), ("simulated drives", sc)):
        if c.empty:
            raise DataError(None, f"no {'/'.join(classes)} crop in the {side}: nothing to compare")
    rb, sb = bin_table(rc), bin_table(sc)
    both = pd.concat({"real": rb, "sim": sb}, axis=1)
    for col in ("median", "per_ring", "rings"):
        both[("ratio", col)] = [ratio(s, r) for s, r in zip(sb[col], rb[col])]
    rs, ss = small_shares(rc), small_shares(sc)
    with_tracks = [(k, d.name) for k, d in real if k in ("tracking", "raw")]
    yaw = {d.name: relative_yaw(track_table(d, classes)) for k, d in real if k in ("tracking", "raw")}
    yaw["real: tracking sequences"] = _concat([yaw[n] for k, n in with_tracks if k == "tracking"], YAW_COLUMNS)
    yaw["real: all"] = _concat([yaw[n] for _, n in with_tracks], YAW_COLUMNS)
    yaw["simulated"] = _concat([relative_yaw(track_table(d, classes)) for d in sims], YAW_COLUMNS)
    target_real, sim_yaw = yaw["real: tracking sequences"], yaw["simulated"]
    ks = _yaw_ks(target_real, sim_yaw)
    beside = {f"{k} vs simulated": _yaw_ks(v, sim_yaw) for k, v in yaw.items()
              if k not in ("simulated", "real: tracking sequences")}
    beside[f"real: tracking sequences vs simulated, range < {NEAR_M:g} m"] = _yaw_ks(
        target_real[target_real["range"] < NEAR_M], sim_yaw[sim_yaw["range"] < NEAR_M])
    return {"real_crops": rc, "sim_crops": sc, "real_bins": rb, "sim_bins": sb, "bins": both, "real_shares": rs,
            "sim_shares": ss, "yaw": yaw, "ks": ks, "ks_beside": beside,
            "targets": target_rows(rb, sb, rs, ss, ks)}


# ------------------------------------------------------------------------------------------------- writing

def write_figures(out: Path, m: dict, sim_label: str) -> None:
    """``points_vs_range.png`` (every crop, log points against range, with the per-bin medians) and
    ``relative_yaw.png`` (histogram and empirical CDF of the |yaw change| of adjacent frames)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mids = np.array([(lo + hi) / 2 for lo, hi in zip(BINS[:-1], BINS[1:])])
    fig, ax = plt.subplots(figsize=(7, 4.5))
    sides = ((m["real_crops"], m["real_bins"], "real KITTI", "o", "C0"),
             (m["sim_crops"], m["sim_bins"], sim_label, "x", "C1"))
    for d, b, name, mk, col in sides:
        ax.scatter(d["range"], d["points"].clip(lower=0.8), s=10, marker=mk, color=col, alpha=0.45,
                   label=f"{name} ({len(d)} crops)")
        ok = (m["real_bins"]["crops"] >= MIN_REAL_CROPS).to_numpy()
        med = b["median"].to_numpy(dtype=float)
        ax.plot(mids, med, "-", color=col, lw=1.5,
                label=f"{name}: median per bin (hollow: < {MIN_REAL_CROPS} real crops)")
        ax.plot(mids[ok], med[ok], "s", color=col, ms=7)
        ax.plot(mids[~ok], med[~ok], "s", color=col, ms=7, mfc="white")
    for e in BINS:
        ax.axvline(e, color="0.85", lw=0.8, zorder=0)
    ax.set_yscale("log"); ax.set_xlabel("range of the box centre (m)")
    ax.set_ylabel("points in the crop (0 drawn at 0.8)")
    ax.set_title("Vehicle crops: points against range"); ax.legend(fontsize=7); fig.tight_layout()
    atomic_savefig(fig, out / "points_vs_range.png", dpi=110)
    plt.close(fig)
    curves = {k: v["dyaw_deg"].to_numpy() for k, v in m["yaw"].items()
              if k not in ("real: tracking sequences", "real: all")}
    curves[sim_label] = curves.pop("simulated")
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    every = np.concatenate(list(curves.values()))
    top = max(1.0, float(np.quantile(every, 0.99))) if len(every) else 1.0
    edges = np.linspace(0.0, top, 41)
    for name, x in curves.items():
        if len(x):
            a1.hist(np.clip(x, 0, top), bins=edges, histtype="step", lw=1.5, density=True,
                    label=f"{name} ({len(x)} pairs, {np.mean(x == 0):.0%} zeros)")
            a2.plot(np.sort(x), np.arange(1, len(x) + 1) / len(x), drawstyle="steps-post", label=name)
    a1.set_yscale("log"); a1.set_xlabel("|yaw(f+1) - yaw(f)| (deg; last bin holds the rest)"); a1.set_ylabel("density")
    a1.legend(fontsize=8); a1.set_title("relative yaw of adjacent frames (sensor frame)")
    a2.set_xscale("symlog", linthresh=0.01); a2.set_xlabel("|yaw change| (deg)"); a2.set_ylabel("share of pairs <= x")
    a2.set_title("empirical CDF (what the KS test compares)"); a2.legend(fontsize=8); fig.tight_layout()
    atomic_savefig(fig, out / "relative_yaw.png", dpi=110)
    plt.close(fig)


def _yaw_table(m: dict) -> pd.DataFrame:
    return pd.DataFrame({k: yaw_summary(v["dyaw_deg"]) for k, v in m["yaw"].items()}).T


def _ks_table(m: dict) -> pd.DataFrame:
    items = {"real: tracking sequences vs simulated (the target)": m["ks"], **m["ks_beside"]}
    return pd.DataFrame({k: {"statistic": v["statistic"], "p-value": v["pvalue"], "n real": v["n_a"], "n sim": v["n_b"]}
                         if v else {"statistic": np.nan, "p-value": np.nan, "n real": 0, "n sim": 0}
                         for k, v in items.items()}).T


def report_lines(m: dict, real: list[tuple[str, Drive]], sims: list[Drive], classes) -> list[str]:
    """The Markdown body of ``realism.md`` (the target table first)."""
    cls = ", ".join(classes)
    counts = m["real_crops"].groupby("seq").size()
    sources = "; ".join(f"{d.name} ({kind}: {len(d.frames)} scans, {int(counts.get(d.name, 0))} crops)"
                        for kind, d in real)
    sim_frames = sum(len(d.frames) for d in sims)
    bins = m["bins"].copy()
    bins.columns = [f"{a} {b}" for a, b in bins.columns]
    shares = pd.concat({"real": m["real_shares"], "sim": m["sim_shares"]}, axis=1)
    shares[("ratio", "sim/real")] = [ratio(s, r) for s, r in zip(m["sim_shares"]["share"], m["real_shares"]["share"])]
    shares.columns = [f"{a} {b}" for a, b in shares.columns]
    return [f"# Simulated vs real LiDAR crops ({cls})", "",
            f"Real: {sources}; {len(m['real_crops'])} crops. Simulated: {', '.join(d.name for d in sims)} "
            f"({sim_frames} scans, {len(m['sim_crops'])} crops).", "",
            "## Targets (issue 17)", "", target_summary(m["targets"]).to_markdown(index=False), "",
            f"A bin (or share) is tested when it holds at least {MIN_REAL_CROPS} real crops. 'off the band by f': the "
            "ratio misses its band [1/x, x] by the factor f. Every measurement: targets.csv.", "",
            "## Points per crop by range (m)", "",
            "rings: median rings hit per crop (empty crops count 0); per_ring: median points per ring over the "
            "non-empty crops. Rings are estimated from each point's elevation angle (nearest nominal HDL-64E beam) for "
            "real and simulated points alike.", "", bins.round(2).to_markdown(), "",
            "## Share of crops with few points", "", shares.round(3).to_markdown(), "",
            "## Relative yaw of adjacent frames (|yaw(f+1) - yaw(f)|, sensor frame, degrees)", "",
            "Box yaw of each track's label in frame f and f + 1 (real: the tracking labels and raw tracklets, every "
            "labelled frame; simulated: the drives' tracklets); 'zeros': the share of exact zeros. In the sensor frame "
            "the change includes the ego vehicle's own rotation between the two scans.", "",
            _yaw_table(m).round(4).to_markdown(), "", "Two-sample Kolmogorov-Smirnov tests (scipy.stats.ks_2samp):", "",
            _ks_table(m).to_markdown(floatfmt=".3g"), "",
            "![points against range](points_vs_range.png)", "", "![relative yaw](relative_yaw.png)"]


def write_outputs(out: Path, m: dict, real, sims, classes, config: dict, argv) -> None:
    """realism.csv, targets.csv, the two figures and realism.md (with the provenance block) into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    flat = m["bins"].copy()
    flat.columns = [f"{a}_{b}" for a, b in flat.columns]
    flat.index.name = "range_bin_m"
    with atomic_open(out / "realism.csv", "w", newline="") as f:  # the range bin as its first column
        flat.to_csv(f)
    atomic_to_csv(m["targets"], out / "targets.csv")
    write_figures(out, m, ", ".join(d.name for d in sims) if len(sims) <= 3 else f"{len(sims)} simulated drives")
    write_report(out / "realism.md", report_lines(m, real, sims, classes), config, argv)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sim", default="sim_00",
                    help="simulated drives, pooled: sim_NN, comma-separated, ranges sim_NN..sim_MM")
    ap.add_argument("--sim-root", default=None, help="KITTI root holding the simulated drives (default: the simulation "
                                                     "cache, where a missing drive is made)")
    ap.add_argument("--kitti-root", default=str(SAMPLE), help="KITTI root of the real samples (default: %(default)s)")
    ap.add_argument("--classes", default="Car", help="object classes, comma-separated (default Car)")
    ap.add_argument("--out", default=str(REPO / "results/sim_realism"),
                    help="output folder (default: results/sim_realism)")
    args = ap.parse_args(argv)
    try:
        names = parse_sim_names(args.sim)
        classes = parse_classes(args.classes)
        root = Path(args.kitti_root)
        if not root.is_dir():
            raise DataError(root, "KITTI root of the real samples not found (pass --kitti-root)")
        real = real_samples(root)
        sims = open_sims(names, args.sim_root)
        m = measure(real, sims, classes)
    except (DataError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    config = {"sim": ",".join(names), "sim_root": args.sim_root or "cache", "kitti_root": args.kitti_root,
              "classes": ",".join(classes)}
    write_outputs(Path(args.out), m, real, sims, classes, config,
                  [sys.argv[0], *(sys.argv[1:] if argv is None else argv)])
    return 0


if __name__ == "__main__":
    sys.exit(main())
