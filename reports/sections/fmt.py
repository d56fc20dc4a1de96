"""Number formatting of the report: one rule per kind of number, used by every table and sentence.

- plain numbers: 3 significant digits, scientific only below 1e-3 or from 1e5;
- errors and probabilities: percent of the scan amplitude / of the tubes,
  3 significant digits, never in scientific notation ("100 %", not "1e+02 %");
- intervals: ``estimate [low, high]``, every part in the same unit, each bound
  to 2 significant digits or to the first significant digit of the interval's
  half-width, whichever is finer: a narrow interval about 97 % reads
  "96.9 % [96.7 %, 97.1 %]", not "[97 %, 97 %]", which seems to miss its estimate;
- a missing figure (not computed, or a loop that is unstable) is "—".
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["bounds", "num", "pct", "interval", "proportion", "verdict_word", "table", "sig"]


def sig(x: float, digits: int) -> str:
    """``x`` to ``digits`` significant digits in positional notation (no exponent)."""
    return np.format_float_positional(float(x), precision=digits, unique=False, fractional=False, trim="-")


def num(v: Any, digits: int = 3, unit: str = "") -> str:
    """A plain number (or flag or text) for a table cell."""
    if v is None:
        return "—"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, str):
        return {"inf": "∞", "-inf": "−∞"}.get(v, v)
    if isinstance(v, (int, np.integer)):
        return f"{v}{unit}"
    v = float(v)
    if not np.isfinite(v):
        return "∞" if v > 0 else ("−∞" if v < 0 else "—")
    if v != 0 and (abs(v) >= 1e5 or abs(v) < 1e-3):
        return f"{v:.{digits}e}{unit}"
    return f"{v:.{digits}g}{unit}"


def pct(v: Any, digits: int = 3) -> str:
    """A fraction as percent (errors relative to the scan amplitude, shares of tubes); inf is ∞."""
    if v is None or isinstance(v, str) and v != "inf":
        return "—"
    v = float("inf") if v == "inf" else float(v)
    if np.isnan(v):
        return "—"
    if np.isinf(v):
        return "∞"
    if abs(v) < 1e-12:
        return "0 %"
    if abs(100 * v) < 1e-4:  # rounding noise (e.g. an exact inverse on its own model), not digits to read
        return "< 0.0001 %"
    return f"{sig(100 * v, digits)} %"


def _bound(v: float, decimals: int) -> str:
    """One bound of :func:`proportion` in percent: :func:`pct`'s two significant digits, or ``decimals`` if finer."""
    x = 100 * float(v)
    if not np.isfinite(x) or abs(x) < 1e-4:
        return pct(v, 2)  # 0, inf, NaN and rounding noise read as pct has them
    two = 1 - int(np.floor(np.log10(abs(x))))  # the decimals of two significant digits
    return f"{np.format_float_positional(x, precision=max(two, decimals, 0), unique=False, trim='-')} %"


def bounds(lo: Any, hi: Any) -> str:
    """An interval of fractions as ``[low, high]`` in percent (the module's rule for its bounds)."""
    width = 50 * (float(hi) - float(lo))  # the half-width, in percent
    decimals = -int(np.floor(np.log10(width))) if np.isfinite(width) and width > 0 else 0
    return f"[{_bound(lo, decimals)}, {_bound(hi, decimals)}]"


def proportion(estimate: Any, lo: Any, hi: Any) -> str:
    """A proportion and its interval (fractions) as ``estimate [low, high]`` in percent (the module's rule)."""
    return f"{pct(estimate)} {bounds(lo, hi)}"


def interval(p: dict | None) -> str:
    """A proportion ``{estimate, wilson95}`` as :func:`proportion` has it; "—" when there is none."""
    if not p:
        return "—"
    return proportion(p["estimate"], *p["wilson95"])


def verdict_word(stable: Any) -> str:
    """The stability verdict of a loop (from its closed-loop poles) for a table cell."""
    return "stable" if stable else "UNSTABLE"


def table(header: list[str], rows: list[list[Any]], text_cols: tuple = (), nowrap: tuple = ()) -> dict:
    """A table for the template: header cells, rows of cells, columns aligned left, columns kept on one line."""
    return {"header": header, "rows": rows, "text_cols": list(text_cols), "nowrap": list(nowrap)}
