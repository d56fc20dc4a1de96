"""Sweep summaries as pandas tables (numbers stay numbers).

:func:`robustness.summarise` returns the JSON-safe document of
``summary.json``, where ``inf`` is the string ``"inf"`` and NaN is ``None``.
These functions turn its per-method parts back into float columns, so that
``df.median()`` and plotting work as they do on any DataFrame.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

__all__ = ["summary_frame", "stability_frame"]

_SPECIAL = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


def _number(v: Any) -> float:
    if v is None:
        return math.nan
    if isinstance(v, str):
        try:
            return _SPECIAL[v.strip().lower()]
        except KeyError:
            raise ValueError(f"{v!r} is not a number of a summary document") from None
    return float(v)


def _per_method(summary: Mapping) -> Mapping:
    if not isinstance(summary, Mapping) or "per_method" not in summary:
        raise ValueError("expected the dict of robustness.summarise / SweepRun.summary() (with 'per_method'), "
                         f"got {type(summary).__name__}")
    return summary["per_method"]


def summary_frame(summary: Mapping):
    """Quantiles of every figure for every method, one row per (method, figure).

    Parameters
    ----------
    summary : dict
        What :func:`robustness.summarise` or :meth:`SweepRun.summary` returns
        (or ``summary.json`` read back).

    Returns
    -------
    pandas.DataFrame
        Index ``(method, figure)`` (categorical levels); column ``n`` (int,
        the stable samples the quantiles are over) and float columns
        ``mean`` and the quantiles of :data:`robustness.QUANTILES` (inf and
        NaN as numbers; NaN where no sample qualifies).
    """
    import pandas as pd

    rows = []
    for method, entry in _per_method(summary).items():
        for figure, q in entry["quantiles"].items():
            row = {"method": method, "figure": figure, "n": int(q["n"])}
            row.update({k: _number(v) for k, v in q.items() if k != "n"})
            rows.append(row)
    df = pd.DataFrame(rows)
    for c in ("method", "figure"):
        df[c] = df[c].astype("category")
    return df.set_index(["method", "figure"])


def stability_frame(summary: Mapping):
    """Counts and the probability of instability per method, one row per method.

    Parameters
    ----------
    summary : dict
        As for :func:`summary_frame`.

    Returns
    -------
    pandas.DataFrame
        Index ``method``; int columns ``n, n_ok, n_unstable, n_failed``;
        float columns ``p_unstable`` (over the evaluated samples) and its
        Wilson 95 % interval ``p_unstable_lo, p_unstable_hi``.
    """
    import pandas as pd

    rows = []
    for method, e in _per_method(summary).items():
        p = e["p_unstable"]
        lo, hi = p["wilson95"]
        rows.append({"method": method, "n": int(e["n"]), "n_ok": int(e["n_ok"]),
                     "n_unstable": int(e["n_unstable"]), "n_failed": int(e["n_failed"]),
                     "p_unstable": _number(p["estimate"]), "p_unstable_lo": _number(lo),
                     "p_unstable_hi": _number(hi)})
    return pd.DataFrame(rows).set_index("method")
