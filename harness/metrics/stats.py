"""Intervals and tests for the headline numbers of the registration harness.

The pairs of one track (the same car in frames i, i+1, i+2, ...) are not independent: a car that is
far away, half hidden or symmetric is hard in every one of its pairs. Every interval here is therefore
a **percentile bootstrap over whole groups** (tracks): a draw picks G groups out of the G groups with
replacement and pools all values of the picked groups (a group picked twice counts twice). With one
value per group this is the ordinary percentile bootstrap.

All functions are pure: 1-D array-likes in (values of shape (n,), group labels of shape (n,), any
hashable labels such as ints or ``"seq/track"`` strings), numbers out. NaN values are dropped first,
with their group labels. The same ``seed`` gives the same interval; the draws depend only on the
number of groups, so statistics of different columns with the same groups use the same draws.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

__all__ = ["Interval", "bootstrap_ci", "paired_difference_ci", "difference_of_statistics_ci", "ratio_of_means_ci",
           "wilcoxon_paired", "success_rates", "describe",
           "STATISTICS", "N_BOOT", "track_groups", "paired_comparison"]

STATISTICS = ("mean", "median", "share")
#: bootstrap draws of every interval by default: at 2,000 the upper end of a partial-crop E_R mean interval moved
#: by about 0.2 deg between seeds on tracking_0000; at 10,000 the Monte-Carlo error is under half that
N_BOOT = 10_000
#: bootstrap draws x values held in memory at once by the median (int64 weights: 8 bytes each)
_MEDIAN_CHUNK_CELLS = 4_000_000


@dataclass(frozen=True)
class Interval:
    """A statistic and its group-bootstrap percentile interval.

    Attributes:
        estimate: the statistic on all the (finite) data; None when there are no values.
        lo, hi: the (1 - level) / 2 and (1 + level) / 2 quantiles of the bootstrap statistics; None
            with fewer than two groups (one track gives no interval).
        n: values used (the finite ones).
        groups: distinct groups among them.
        level: the interval's coverage, e.g. 0.95.
    """

    estimate: float | None
    lo: float | None
    hi: float | None
    n: int
    groups: int
    level: float

    def to_dict(self) -> dict:
        """``{"estimate", "lo", "hi", "n", "groups", "level"}`` (JSON-ready)."""
        return asdict(self)


def _check(statistic: str, n_boot: int, level: float) -> None:
    if statistic not in STATISTICS:
        raise ValueError(f"statistic must be one of {', '.join(STATISTICS)}, got {statistic!r}")
    if int(n_boot) < 1:
        raise ValueError(f"n_boot must be >= 1, got {n_boot}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")


def _finite(values, groups) -> tuple[np.ndarray, np.ndarray]:
    """(finite values as float64 (n,), their group codes 0..G-1 (n,)); the labels of dropped values go too."""
    v = np.asarray(values, dtype=np.float64).ravel()
    g = np.asarray(groups, dtype=object).ravel() if not isinstance(groups, np.ndarray) else groups.ravel()
    if len(g) != len(v):
        raise ValueError(f"values and groups differ in length ({len(v)} and {len(g)})")
    keep = np.isfinite(v)
    codes, _ = pd.factorize(pd.Series(g[keep], dtype=object), use_na_sentinel=False)
    return v[keep], np.asarray(codes, dtype=np.int64)


def _statistic(v: np.ndarray, statistic: str) -> float:
    return float(np.median(v)) if statistic == "median" else float(np.mean(v))


def _draw_counts(n_groups: int, n_boot: int, seed: int) -> np.ndarray:
    """(n_boot, G) int: how often each group is picked in each draw of G groups with replacement."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n_groups, size=(n_boot, n_groups))
    flat = idx + n_groups * np.arange(n_boot)[:, None]
    return np.bincount(flat.ravel(), minlength=n_boot * n_groups).reshape(n_boot, n_groups)


def _boot_stats(v: np.ndarray, codes: np.ndarray, counts: np.ndarray, statistic: str) -> np.ndarray:
    """The statistic of each draw (n_boot,) when group ``j`` is taken ``counts[b, j]`` times in draw ``b``.

    v: (n,) values; codes: (n,) group codes 0..G-1; counts: (n_boot, G) with at least one pick per row.
    Mean and share: weighted sums per group. Median: the values sorted once, each weighted by its group's
    count in the draw; the order statistics (N - 1) // 2 and N // 2 of the pooled N values are found from
    the cumulative weights and averaged (``np.median``'s convention).
    """
    n_groups = counts.shape[1]
    sizes = np.bincount(codes, minlength=n_groups).astype(np.float64)
    if statistic != "median":
        sums = np.bincount(codes, weights=v, minlength=n_groups)
        return (counts @ sums) / (counts @ sizes)
    order = np.argsort(v, kind="stable")
    vs, gs = v[order], codes[order]
    out = np.empty(len(counts))
    step = max(1, _MEDIAN_CHUNK_CELLS // max(len(v), 1))
    for start in range(0, len(counts), step):
        cum = np.cumsum(counts[start:start + step][:, gs], axis=1)  # (chunk, n), rows nondecreasing
        total = cum[:, -1]
        # Offsetting row r by r * (max total + 1) makes the flattened rows one sorted array, so a single
        # searchsorted finds, per row, the first sorted value whose cumulative weight passes a position.
        shift = (np.arange(len(cum), dtype=np.int64) * (int(total.max()) + 1))
        flat = (cum + shift[:, None]).ravel()
        base = np.arange(len(cum), dtype=np.int64) * len(v)
        i_lo = np.searchsorted(flat, (total - 1) // 2 + shift, side="right") - base
        i_hi = np.searchsorted(flat, total // 2 + shift, side="right") - base
        out[start:start + step] = 0.5 * (vs[i_lo] + vs[i_hi])
    return out


def _interval(v: np.ndarray, codes: np.ndarray, statistic: str, n_boot: int, level: float, seed: int) -> Interval:
    n_groups = int(codes.max()) + 1 if len(codes) else 0
    if len(v) == 0:
        return Interval(None, None, None, 0, 0, float(level))
    est = _statistic(v, statistic)
    if n_groups < 2:
        return Interval(est, None, None, int(len(v)), n_groups, float(level))
    boot = _boot_stats(v, codes, _draw_counts(n_groups, int(n_boot), seed), statistic)
    lo, hi = np.quantile(boot, [(1.0 - level) / 2.0, (1.0 + level) / 2.0])
    return Interval(est, float(lo), float(hi), int(len(v)), n_groups, float(level))


def bootstrap_ci(values, groups, statistic: str = "mean", n_boot: int = N_BOOT, level: float = 0.95,
                 seed: int = 0) -> Interval:
    """The statistic of ``values`` and its percentile-bootstrap interval, resampling whole groups.

    Args:
        values: (n,) numbers; NaN and infinite values are dropped with their labels. For
            ``statistic='share'`` a boolean (or 0/1) array.
        groups: (n,) group labels (tracks), any hashable values.
        statistic: 'mean', 'median' or 'share' (the mean of a boolean array: a proportion).
        n_boot: bootstrap draws. Each draw picks G of the G groups with replacement and computes the
            statistic over all values of the picked groups pooled (a group picked k times counts k times).
        level: coverage; the interval is the (1 - level) / 2 and (1 + level) / 2 quantiles
            (``np.quantile``, linear) of the n_boot statistics.
        seed: seed of ``np.random.default_rng``; the same seed gives the same interval.

    Returns:
        :class:`Interval`; with no finite values everything is None (n = 0), with one group the
        estimate is set and lo = hi = None.
    """
    _check(statistic, n_boot, level)
    v, codes = _finite(values, groups)
    return _interval(v, codes, statistic, n_boot, level, seed)


def paired_difference_ci(a, b, groups, statistic: str = "mean", n_boot: int = N_BOOT, level: float = 0.95,
                         seed: int = 0) -> Interval:
    """:func:`bootstrap_ci` of the per-pair differences ``a - b`` (shape (n,)), over the pairs where both
    ``a`` and ``b`` are finite; the groups (n,) are resampled whole, each keeping its pairs together."""
    a = np.asarray(a, dtype=np.float64).ravel()
    b = np.asarray(b, dtype=np.float64).ravel()
    if len(a) != len(b):
        raise ValueError(f"a and b differ in length ({len(a)} and {len(b)})")
    return bootstrap_ci(a - b, groups, statistic, n_boot, level, seed)  # NaN in either side -> NaN, dropped


def difference_of_statistics_ci(a, b, groups, statistic: str = "median", n_boot: int = N_BOOT, level: float = 0.95,
                                seed: int = 0) -> Interval:
    """``statistic(a) - statistic(b)`` over the pairs (shapes (n,)) where both are finite, with its interval:
    each draw resamples whole groups once and takes the statistic of each side on the same draw. For the
    median this is the difference of medians, not :func:`paired_difference_ci`'s median of differences
    (which is 0 whenever most pairs give both sides the same value)."""
    a = np.asarray(a, dtype=np.float64).ravel()
    b = np.asarray(b, dtype=np.float64).ravel()
    if len(a) != len(b):
        raise ValueError(f"a and b differ in length ({len(a)} and {len(b)})")
    _check(statistic, n_boot, level)
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    codes, _ = pd.factorize(pd.Series(np.asarray(groups, dtype=object).ravel()[ok], dtype=object),
                            use_na_sentinel=False)
    codes = np.asarray(codes, dtype=np.int64)
    n_groups = int(codes.max()) + 1 if len(codes) else 0
    if len(a) == 0:
        return Interval(None, None, None, 0, 0, float(level))
    est = _statistic(a, statistic) - _statistic(b, statistic)
    if n_groups < 2:
        return Interval(est, None, None, int(len(a)), n_groups, float(level))
    counts = _draw_counts(n_groups, int(n_boot), seed)
    boot = _boot_stats(a, codes, counts, statistic) - _boot_stats(b, codes, counts, statistic)
    lo, hi = np.quantile(boot, [(1.0 - level) / 2.0, (1.0 + level) / 2.0])
    return Interval(est, float(lo), float(hi), int(len(a)), n_groups, float(level))


def ratio_of_means_ci(a, b, groups, n_boot: int = N_BOOT, level: float = 0.95, seed: int = 0) -> Interval:
    """mean(a) / mean(b) over the pairs (shapes (n,)) where both are finite, with its interval: each draw
    resamples whole groups (:func:`bootstrap_ci`'s draws, the same for the same seed and number of groups),
    keeps every pair together and takes the ratio of the two pooled means (e.g. one network's CD over
    another's on the same test partials, grouped by test shape). ``b``'s mean must be positive."""
    _check("mean", n_boot, level)
    a = np.asarray(a, dtype=np.float64).ravel()
    b = np.asarray(b, dtype=np.float64).ravel()
    if len(a) != len(b):
        raise ValueError(f"a and b differ in length ({len(a)} and {len(b)})")
    ok = np.isfinite(a) & np.isfinite(b)
    _, codes = _finite(np.where(ok, 0.0, np.nan), groups)
    a, b = a[ok], b[ok]
    if len(a) == 0:
        return Interval(None, None, None, 0, 0, float(level))
    if b.mean() <= 0:
        raise ValueError(f"the mean of b must be positive, got {b.mean()}")
    est = float(a.mean() / b.mean())
    n_groups = int(codes.max()) + 1
    if n_groups < 2:
        return Interval(est, None, None, int(len(a)), n_groups, float(level))
    counts = _draw_counts(n_groups, int(n_boot), seed)
    sa = counts @ np.bincount(codes, weights=a, minlength=n_groups)
    sb = counts @ np.bincount(codes, weights=b, minlength=n_groups)
    lo, hi = np.quantile(sa / sb, [(1.0 - level) / 2.0, (1.0 + level) / 2.0])
    return Interval(est, float(lo), float(hi), int(len(a)), n_groups, float(level))


def wilcoxon_paired(a, b) -> dict:
    """Wilcoxon signed-rank test of the per-pair differences ``a - b`` (shapes (n,)), two-sided.

    Only pairs where both values are finite are used; zero differences are dropped before ranking
    (``scipy.stats.wilcoxon(d, zero_method='wilcox', alternative='two-sided')``, scipy's default method:
    exact for small samples without ties). The test treats every pair as an independent observation, but
    the pairs of one track are not independent, so the p-value is optimistic (too small); the
    track-resampled interval of the difference (:func:`paired_difference_ci`) is the number to trust.

    Returns:
        ``{"n": finite pairs, "n_nonzero": pairs with a nonzero difference, "statistic": scipy's
        statistic (two-sided: the smaller of the signed rank sums), "p_value", "median_diff":
        median(a - b) over the finite pairs, "test": a description}``; with no nonzero difference the
        statistic and p-value are None (and median_diff None with no finite pair).
    """
    from scipy.stats import wilcoxon

    a = np.asarray(a, dtype=np.float64).ravel()
    b = np.asarray(b, dtype=np.float64).ravel()
    if len(a) != len(b):
        raise ValueError(f"a and b differ in length ({len(a)} and {len(b)})")
    d = (a - b)[np.isfinite(a) & np.isfinite(b)]
    nonzero = int(np.count_nonzero(d))
    stat = p = None
    if nonzero >= 1:
        res = wilcoxon(d, zero_method="wilcox", alternative="two-sided")
        stat, p = float(res.statistic), float(res.pvalue)
    return {"n": int(len(d)), "n_nonzero": nonzero, "statistic": stat, "p_value": p,
            "median_diff": float(np.median(d)) if len(d) else None,
            "test": "Wilcoxon signed-rank, two-sided, zero differences dropped"}


def success_rates(values, thresholds, groups, n_boot: int = N_BOOT, level: float = 0.95,
                  seed: int = 0) -> dict[str, Interval]:
    """Share of the finite ``values`` (n,) strictly below each threshold, with group-bootstrap intervals.

    Returns:
        ``{f"<{t:g}": Interval}`` per threshold, in the order given (e.g. ``"<1"``, ``"<0.1"``); NaN values
        are left out of numerator and denominator alike.
    """
    _check("share", n_boot, level)
    v, codes = _finite(values, groups)
    return {f"<{t:g}": _interval((v < float(t)).astype(np.float64), codes, "share", n_boot, level, seed)
            for t in thresholds}


def describe(values, groups, n_boot: int = N_BOOT, level: float = 0.95, seed: int = 0) -> dict:
    """``{"mean": Interval.to_dict(), "median": Interval.to_dict()}`` of ``values`` (n,) by :func:`bootstrap_ci`."""
    return {stat: bootstrap_ci(values, groups, stat, n_boot, level, seed).to_dict() for stat in ("mean", "median")}


def draw_group_counts(n_groups: int, n_boot: int, seed: int = 0) -> np.ndarray:
    """(n_boot, n_groups) int: how often each group is drawn in each of ``n_boot`` draws of ``n_groups``
    groups with replacement (the resampling every interval of this module uses), for callers that
    bootstrap their own statistic over tracks (e.g. a rank correlation of per-model means)."""
    return _draw_counts(int(n_groups), int(n_boot), int(seed))


def track_groups(rows: pd.DataFrame) -> np.ndarray:
    """(n,) object labels ``"seq/track_id"`` of a table with ``seq`` and ``track_id`` columns: the units the
    intervals resample (the crops and pairs of one track are not independent)."""
    return (rows["seq"].astype(str) + "/" + rows["track_id"].astype(str)).to_numpy(dtype=object)


def paired_comparison(rows: pd.DataFrame, model: str, base: str, columns, key=("seq", "frame", "track_id"),
                      statistics=("mean",), finite_only: bool = False) -> dict:
    """``model`` against ``base`` on the rows of a long table (column ``model``) that both have for the same
    ``key``: per column, the track-resampled interval of the paired difference model - base for each of
    ``statistics`` (``difference_mean``, ``difference_median``: :func:`paired_difference_ci`) and the
    Wilcoxon signed-rank test (``wilcoxon``); ``finite_only``: leave out a column without a finite value
    on either side."""
    both = rows[rows["model"] == model].merge(rows[rows["model"] == base], on=list(key), how="inner",
                                              suffixes=("", "_base"))
    g = track_groups(both)
    out = {}
    for col in columns:
        x, y = both[col].to_numpy(dtype=float), both[f"{col}_base"].to_numpy(dtype=float)
        if finite_only and not (np.isfinite(x).any() and np.isfinite(y).any()):
            continue
        out[col] = {**{f"difference_{stat}": paired_difference_ci(x, y, g, stat).to_dict() for stat in statistics},
                    "wilcoxon": wilcoxon_paired(x, y)}
    return out


QUANTILES = (0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 1.0)


def quantile_table(values: pd.Series) -> dict:
    """count, mean, the quantiles of :data:`QUANTILES` (q00 .. q100) and the share below 0.5."""
    v = values.dropna().to_numpy(dtype=float)
    if len(v) == 0:
        return {"count": 0}
    q = np.quantile(v, QUANTILES)
    return {"count": int(len(v)), "mean": float(v.mean()),
            **{f"q{int(round(p * 100)):02d}": float(x) for p, x in zip(QUANTILES, q)},
            "share_below_0.5": float(np.mean(v < 0.5))}
