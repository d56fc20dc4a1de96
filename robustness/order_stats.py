"""Order statistics and proportions of the summary: exact quantiles, the median's interval, Wilson intervals.

Every statistic is an order statistic of gathered values (inverted empirical
CDF, as ``numpy.quantile(method="inverted_cdf")``) or a count; the arrays
they take are scratch and are reordered in place.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

# public through robustness.summary (one place in the API reference)
__all__: list[str] = []

#: Quantile levels reported for every figure.
QUANTILES = {"min": 0.0, "p01": 0.01, "p05": 0.05, "p25": 0.25, "median": 0.5, "p75": 0.75,
             "p95": 0.95, "p99": 0.99, "max": 1.0}
_Z95 = 1.959963984540054


def wilson_interval(k: int, n: int, z: float = _Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``k/n`` (NaN for ``n = 0``).

    Parameters
    ----------
    k : int
        Successes.
    n : int
        Trials.
    z : float
        Standard-normal quantile of the interval (default 1.96: 95 %).

    Returns
    -------
    tuple of float
        ``(low, high)``, clipped to ``[0, 1]``.
    """
    if n <= 0:
        return (math.nan, math.nan)
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    # no success (or no failure) bounds the interval at exactly 0 (or 1), as scipy's does: the
    # difference of the two terms is a rounding error there (it gave 5.6e-17 for 0 of 3)
    return (0.0 if k <= 0 else max(0.0, centre - half), 1.0 if k >= n else min(1.0, centre + half))


def _proportion(k: int, n: int) -> dict:
    lo, hi = wilson_interval(k, n)
    return {"k": int(k), "n": int(n), "estimate": (k / n if n else math.nan), "wilson95": [lo, hi]}


def _cdf_index(n: int, q) -> np.ndarray:
    """Positions (0-based) of the ``q`` quantiles by the inverted empirical CDF in ``n`` sorted values.

    The index ``numpy.quantile(method="inverted_cdf")`` takes, by its own
    float arithmetic: the virtual index ``n q - 1``, rounded up unless it is
    an integer, clipped to ``[0, n - 1]``.
    """
    v = n * np.asarray(q, dtype=float) - 1
    lo = np.floor(v)
    return np.clip(np.where(v - lo == 0, lo, lo + 1), 0, max(n - 1, 0)).astype(np.intp)


_LEVELS = np.array(list(QUANTILES.values()))


def _sorted_quantiles(v: np.ndarray) -> dict:
    """:data:`QUANTILES` of the sorted values ``v`` (at least one)."""
    return dict(zip(QUANTILES, (float(q) for q in v[_cdf_index(v.size, _LEVELS)])))


def _order_stats(v: np.ndarray, presorted: bool = False) -> dict:
    """Quantiles and mean of gathered values (no NaN); ``v`` is scratch, sorted in place.

    One sort serves every level (cheaper than numpy's partition at nine
    levels), and leaves ``v`` sorted for :func:`_all_stats`.
    """
    out: dict[str, Any] = {"n": int(v.size)}
    if v.size == 0:
        out.update({k: None for k in QUANTILES})
        out["mean"] = None
        return out
    if not presorted:
        v.sort()
    out.update(_sorted_quantiles(v))
    # sorted: the infinite values, if any, are at the two ends
    lo, hi = int(np.searchsorted(v, -np.inf, side="right")), int(np.searchsorted(v, np.inf, side="left"))
    out["mean"] = float(np.mean(v[lo:hi])) if hi > lo else None
    return out


def _all_stats(x: np.ndarray, n_unstable: int, presorted: bool = False) -> dict:
    """Quantiles over every evaluated sample: ``x`` holds the ``ok`` values and one ``+inf`` per unstable one.

    With ``presorted``, ``x`` is already in order (the sorted ``ok`` values
    followed by the ``+inf``: :func:`_order_stats` left them so); else it is
    sorted in place.
    """
    out: dict[str, Any] = {"n": int(x.size), "n_unstable": int(n_unstable)}
    if x.size == 0:
        out.update({k: None for k in QUANTILES})
        return out
    if not presorted:
        x.sort()
    out.update(_sorted_quantiles(x))
    return out


def _sorted_median(x: np.ndarray) -> float:
    """``numpy.median`` of the sorted values ``x`` (the mean of the two middle ones for an even count)."""
    n = x.size
    return float(x[n // 2]) if n % 2 else float(np.mean(x[n // 2 - 1:n // 2 + 1]))


def median_interval(x: np.ndarray, z: float = _Z95, overwrite: bool = False) -> tuple[float, float]:
    """Distribution-free 95 % interval of the median: order statistics ``x_(l), x_(u)``.

    ``x`` holds no NaN; with ``overwrite`` it is reordered in place. ``l, u = n/2 -+ z sqrt(n)/2`` (the normal approximation of the
    Binomial(n, 1/2) count of samples below the median, the same score
    argument as the Wilson interval). Exact coverage needs no resampling, and
    it holds with infinite values (an unstable loop's error).
    """
    n = x.size
    if n == 0:
        return (math.nan, math.nan)
    lo, hi = _median_ranks(n, z)
    part = x if overwrite else x.copy()  # reorder the caller's scratch array instead of copying it
    part.partition((lo, hi))
    return (float(part[lo]), float(part[hi]))


def _median_ranks(n: int, z: float = _Z95) -> tuple[int, int]:
    """The order statistics (0-based) of :func:`median_interval` among ``n`` values."""
    half = 0.5 * z * math.sqrt(n)
    return max(0, int(math.floor(n / 2 - half)) - 1), min(n - 1, int(math.ceil(n / 2 + half)))


def _paired(c, sample_set: str) -> dict:
    """Paired comparison ``c.a`` against ``c.b`` on ``c.column`` over one sample set.

    ``all``: every sample where both were evaluated, an unstable loop's error
    ``+inf`` (two unstable loops tie: difference 0); ``stable``: both ``ok``.
    Every statistic is an order statistic or a count, so the differences may
    be in any order: ``all`` is the ``stable`` differences followed by the
    constant ones (``c.ties``), in the buffer of the collector ``c``
    (:class:`robustness.sample_columns._Diff`).
    """
    if sample_set == "all":
        pos = c.k
        for value, count in c.ties.items():
            c.buffer[pos:pos + count] = value
            pos += count
        diff = c.buffer[:pos]
    else:
        diff = c.buffer[:c.k]
    n = int(diff.size)
    better = int(np.count_nonzero(diff < 0))
    if n:  # the median and its interval's two order statistics: one partition
        lo, hi = _median_ranks(n)
        mid = int(_cdf_index(n, 0.5))
        diff.partition(sorted({lo, mid, hi}))
        med, lo, hi = float(diff[mid]), float(diff[lo]), float(diff[hi])
    else:
        med = lo = hi = math.nan
    return {"a": c.a, "b": c.b, "figure": c.column, "sample_set": sample_set, "n": n,
            "frac_a_better": (better / n if n else math.nan), "ci": list(wilson_interval(better, n)),
            "median_diff": med, "median_diff_ci": [lo, hi]}
