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
    return (max(0.0, centre - half), min(1.0, centre + half))


def _proportion(k: int, n: int) -> dict:
    lo, hi = wilson_interval(k, n)
    return {"k": int(k), "n": int(n), "estimate": (k / n if n else math.nan), "wilson95": [lo, hi]}


def _order_stats(v: np.ndarray) -> dict:
    """Quantiles and mean of gathered values (no NaN); ``v`` is scratch, reordered in place."""
    out: dict[str, Any] = {"n": int(v.size)}
    if v.size == 0:
        out.update({k: None for k in QUANTILES})
        out["mean"] = None
        return out
    qs = np.quantile(v, list(QUANTILES.values()), method="inverted_cdf", overwrite_input=True)
    out.update(dict(zip(QUANTILES, (float(q) for q in qs))))
    finite = np.isfinite(v)
    fin = v if finite.all() else v[finite]  # the mean in the order the partition left (no copy if all finite)
    out["mean"] = float(np.mean(fin)) if fin.size else None
    return out


def _all_stats(x: np.ndarray, n_unstable: int) -> dict:
    """Quantiles over every evaluated sample: ``x`` holds the ``ok`` values and one ``+inf`` per unstable one."""
    out: dict[str, Any] = {"n": int(x.size), "n_unstable": int(n_unstable)}
    if x.size == 0:
        out.update({k: None for k in QUANTILES})
        return out
    qs = np.quantile(x, list(QUANTILES.values()), method="inverted_cdf", overwrite_input=True)
    out.update(dict(zip(QUANTILES, (float(q) for q in qs))))
    return out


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
    half = 0.5 * z * math.sqrt(n)
    lo, hi = max(0, int(math.floor(n / 2 - half)) - 1), min(n - 1, int(math.ceil(n / 2 + half)))
    if overwrite:  # reorder the caller's scratch array instead of copying it
        x.partition((lo, hi))
        return (float(x[lo]), float(x[hi]))
    part = np.partition(x, (lo, hi))
    return (float(part[lo]), float(part[hi]))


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
    lo, hi = median_interval(diff, overwrite=True)
    med = float(np.quantile(diff, 0.5, method="inverted_cdf", overwrite_input=True)) if n else math.nan
    return {"a": c.a, "b": c.b, "figure": c.column, "sample_set": sample_set, "n": n,
            "frac_a_better": (better / n if n else math.nan), "ci": list(wilson_interval(better, n)),
            "median_diff": med, "median_diff_ci": [lo, hi]}
