"""Statistics of a sample table: what a sweep says about feedback against pure shaping.

Everything returned is plain, JSON-safe data (``summary.json``); figures and
HTML belong to ``reports``. Per method:

- ``P(unstable)`` with the Wilson 95 % score interval (failed samples are
  counted apart, not as stable or unstable);
- quantiles of damping, margins and tracking figures, each over a stated
  sample set (quantiles by the inverted empirical CDF, so an ``inf`` is
  reported as such instead of poisoning an interpolation): ``quantiles``
  over the method's own ``ok`` samples, ``quantiles_all`` over every
  evaluated sample with an unstable loop as ``+inf`` error, and
  ``quantiles_stable`` over the jointly stable samples (``n_stable``);
- the worst samples (largest tracking error, least damping, smallest
  modulus margin, most unstable);

and across methods the paired comparisons (``paired``: per sample, over
both sample sets, absolute and shape error), the older
``feedback_vs_shaping`` fraction (a loop that is unstable loses; shaping,
open loop, is never unstable for a physical tube), and the tracking error
and ``P(unstable)`` binned against each perturbation parameter.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pmbc.model import json_safe

from .config import FEEDBACK_METHODS, METHOD_BY_NAME, METHOD_TABLE, SweepConfig
from .evaluate import (MULTILOOP_COLUMNS, TRACKING_COLUMNS, Evaluator,
                       evaluate)
from .sample_columns import FIGURES, _Table
from .sensitivity import sensitivity as sensitivity_analysis
from .uncertainty import PARAMETERS, Perturbations, Uncertainty
from .worst_case import worst_case_search

__all__ = ["QUANTILES", "ERROR_FIGURES", "PAIRED_FIGURES", "wilson_interval", "median_interval", "summarise",
           "summarise_run", "nominal_figures"]

#: Quantile levels reported for every figure.
QUANTILES = {"min": 0.0, "p01": 0.01, "p05": 0.05, "p25": 0.25, "median": 0.5, "p75": 0.75,
             "p95": 0.95, "p99": 0.99, "max": 1.0}
_Z95 = 1.959963984540054
#: FIGURES (from .sample_columns): figures reported per method (loop figures only for feedback
#: methods, multi-loop ones for two-loop methods).
#: Loop figures the two-loop structure does not define (always NaN for it).
_NOT_TWO_LOOP = ("damping_v2_db", "peak_gain_change_db")
#: Error figures (>= 0, larger is worse): their ``quantiles_all`` count an unstable loop as +inf.
ERROR_FIGURES = ("rms_error", "peak_error", "rms_error_central", "peak_error_central", "rms_shape_error",
                 "peak_shape_error")
#: Figures of the paired comparisons: the absolute and the shape error.
PAIRED_FIGURES = ("rms_error", "rms_shape_error")
# which extreme is "worst" for a figure
_WORST = {"damping_db": "min", "modulus_margin": "min", "disk_margin": "min", "rms_error": "max"}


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


def _quantiles(v: np.ndarray, select: np.ndarray | None = None) -> dict:
    keep = ~np.isnan(v) if select is None else (select & ~np.isnan(v))
    v = v[keep]  # the one copy: the quantiles below partition it in place
    del keep
    out: dict[str, Any] = {"n": int(v.size)}
    if v.size == 0:
        out.update({k: None for k in QUANTILES})
        out["mean"] = None
        return out
    qs = np.quantile(v, list(QUANTILES.values()), method="inverted_cdf", overwrite_input=True)
    out.update(dict(zip(QUANTILES, (float(q) for q in qs))))
    fin = v[np.isfinite(v)]
    out["mean"] = float(np.mean(fin)) if fin.size else None
    return out


def _bin_edges(values: np.ndarray, dist, n_bins: int) -> tuple[np.ndarray, str]:
    lo, hi = dist.support
    fin = values[np.isfinite(values)]
    if fin.size:
        lo, hi = min(lo, float(fin.min())), max(hi, float(fin.max()))
    if dist.log_scale and lo > 0:
        return np.geomspace(lo, hi, n_bins + 1), "log"
    return np.linspace(lo, hi, n_bins + 1), "linear"


def nominal_figures(config: SweepConfig) -> dict:
    """Every figure of every method on the nominal tube itself (the design point)."""
    ev = Evaluator(config)
    pole = config.tube.piston_pole
    pert = Perturbations(resonance_factor=[1.0], gain_factor=[1.0], damping_factor=[1.0],
                         piston_pole=[np.nan if pole is None else pole])
    tab = evaluate(ev, pert)
    out = {}
    for j, m in enumerate(config.methods):
        out[m] = {c: (tab[c][j].item() if hasattr(tab[c][j], "item") else tab[c][j])
                  for c in ("stable", "max_real_pole") + FIGURES + ("status",)}
    return json_safe(out)


def _quantiles_all(v: np.ndarray, status: np.ndarray) -> dict:
    """Quantiles over every evaluated sample, an unstable one counted as ``+inf`` error."""
    keep = (status == 1) | ((status != 2) & ~np.isnan(v))
    x = v[keep]  # one copy; unstable rows (NaN figures) become +inf in place
    x[status[keep] == 1] = np.inf
    del keep
    out: dict[str, Any] = {"n": int(x.size), "n_unstable": int((status == 1).sum())}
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


def _paired(a: str, b: str, figure: str, va: np.ndarray, vb: np.ndarray, sa: np.ndarray,
            sb: np.ndarray, sample_set: str) -> dict:
    """Paired comparison of methods ``a`` and ``b`` on one figure over one sample set.

    ``all``: every sample where both were evaluated, an unstable loop's error
    ``+inf`` (two unstable loops tie: difference 0); ``stable``: both ``ok``.
    """
    with np.errstate(invalid="ignore"):
        diff = va - vb
    if sample_set == "all":
        ua, ub = sa == 1, sb == 1
        diff[ua & ub] = 0.0
        diff[ua & ~ub] = np.inf
        diff[~ua & ub] = -np.inf
        keep = (sa != 2) & (sb != 2)
    else:
        keep = (sa == 0) & (sb == 0)
    diff = diff[keep & ~np.isnan(diff)]
    n = int(diff.size)
    better = int(np.count_nonzero(diff < 0))
    lo, hi = median_interval(diff, overwrite=True)
    med = float(np.quantile(diff, 0.5, method="inverted_cdf", overwrite_input=True)) if n else math.nan
    return {"a": a, "b": b, "figure": figure, "sample_set": sample_set, "n": n,
            "frac_a_better": (better / n if n else math.nan), "ci": list(wilson_interval(better, n)),
            "median_diff": med, "median_diff_ci": [lo, hi]}


def _has_figure(m: str, f: str) -> bool:
    """Whether method ``m`` has figure ``f`` at all (module :data:`FIGURES`)."""
    spec = METHOD_BY_NAME.get(m)
    two_loop = spec is not None and spec.reference == "two_loop"
    if f in MULTILOOP_COLUMNS:
        return two_loop
    if f in TRACKING_COLUMNS:
        return True
    return m in FEEDBACK_METHODS and not (two_loop and f in _NOT_TWO_LOOP)


def _pairs(methods: tuple) -> list[tuple[str, str]]:
    """Every method against pure shaping, each calibrated variant against its model variant, and each
    robust shaped input against eq. (5) on the same loop."""
    out = [(m, "shaping") for m in methods if m != "shaping" and "shaping" in methods]
    for m in methods:
        spec = METHOD_BY_NAME.get(m)
        if spec is not None and spec.inverse == "robust":
            twin = [t.name for t in METHOD_TABLE if t.loop == spec.loop and t.reference == "shaped"
                    and t.inverse == "model" and t.name in methods]
            out += [(m, t) for t in twin if (m, t) not in out]
        if spec is not None and spec.inverse == "calibrated":
            twin = [t.name for t in METHOD_TABLE if t.loop == spec.loop and t.reference == spec.reference
                    and t.inverse == "model" and t.name in methods]
            out += [(m, t) for t in twin if (m, t) not in out]
    return out


#: Methods whose figure columns are held at once (memory: 8 bytes per sample each).
_GROUP = 3


def _figure_groups(methods: tuple, pairs: list) -> list[tuple[str, tuple]]:
    """(figure, methods read together) in order: at most :data:`_GROUP` methods at a time, each
    paired figure's groups arranged so that every pair shares a group."""
    out = []
    for f in FIGURES:
        ms = [m for m in methods if _has_figure(m, f)]
        if not ms:
            continue
        if f in PAIRED_FIGURES and pairs:
            todo = list(pairs)
            while todo:
                group = list(todo.pop(0))
                for a, b in list(todo):
                    new = [x for x in (a, b) if x not in group]
                    if len(group) + len(new) <= max(_GROUP, 2):
                        group += new
                        todo.remove((a, b))
                out.append((f, tuple(group)))
            rest = [m for m in ms if not any(m in g for ff, g in out if ff == f)]
        else:
            rest = ms
        out += [(f, tuple(rest[i:i + _GROUP])) for i in range(0, len(rest), _GROUP)]
    return out


def summarise(data, config: SweepConfig, source: Uncertainty | Perturbations | None = None, *,
              n_bins: int = 10) -> dict:
    """The JSON-safe summary of a sample table, in bounded memory.

    Per method: counts and ``P(unstable)`` (Wilson interval); ``quantiles``
    of every figure over that method's own ``ok`` samples (kept for
    readers of earlier summaries); ``quantiles_all`` of the error figures
    over every evaluated sample with an unstable loop counted as ``+inf``
    error (so a quantile is ``inf`` as soon as more than its share of the
    samples is unstable; failed samples are counted apart, never as either);
    ``quantiles_stable`` of every figure over the samples where *every*
    configured method is ``ok`` (their count is ``n_stable``, the same for
    all methods). ``paired``: per-sample comparisons ``{a, b, figure,
    sample_set, n, frac_a_better, ci, median_diff, median_diff_ci}`` for the
    absolute (``rms_error``) and shape (``rms_shape_error``) error, over
    both sample sets (``all``: unstable = inf; ``stable``: jointly stable);
    ``frac_a_better`` counts ``a < b`` strictly (two unstable loops tie),
    ``ci`` is its Wilson 95 % interval, ``median_diff`` the median of
    ``a - b`` with its order-statistic 95 % interval (:func:`median_interval`).

    Memory: one column at a time (:class:`_Table`), so the summary of 10^6
    samples holds a few bytes per row, not the table. Quantiles are exact
    (order statistics of the whole column, inverted empirical CDF).

    Parameters
    ----------
    data : SweepRun, RunStore or pandas.DataFrame
        The sample table (columns of :data:`robustness.evaluate.COLUMNS`).
    config : SweepConfig
        The sweep's config (methods, design).
    source : Uncertainty, optional
        Gives the bin ranges and scales; without it (explicit perturbations)
        bins span the sampled range, linearly.
    n_bins : int
        Bins per perturbation parameter.
    """
    tab = _Table(data, config.methods)
    st = tab.status
    jointly = np.logical_and.reduce([st[m] == 0 for m in config.methods])
    per_method: dict[str, Any] = {}
    wanted: list[tuple[dict, str, str, int]] = []
    paired: list[dict] = []
    for m in config.methods:
        s_m = st[m]
        n, n_fail, n_uns = int(s_m.size), int((s_m == 2).sum()), int((s_m == 1).sum())
        per_method[m] = {
            "n": n, "n_ok": int((s_m == 0).sum()), "n_unstable": n_uns, "n_failed": n_fail,
            "failures": dict(tab.failures[m]), "inverse": getattr(METHOD_BY_NAME.get(m), "inverse", None),
            "p_unstable": _proportion(n_uns, n - n_fail),
            "quantiles": {}, "quantiles_all": {}, "quantiles_stable": {}, "n_stable": int(jointly.sum()),
            "worst_samples": {},
        }
    pairs = _pairs(config.methods)
    for f, ms in _figure_groups(config.methods, pairs):
        vals = tab.values(f, ms)
        for m in (x for x in ms if f not in per_method[x]["quantiles"]):
            v, s_m, entry = vals[m], st[m], per_method[m]
            ok = s_m == 0
            entry["quantiles"][f] = _quantiles(v, ok)
            entry["quantiles_stable"][f] = _quantiles(v, jointly)
            if f in ERROR_FIGURES:
                entry["quantiles_all"][f] = _quantiles_all(v, s_m)
            if f in _WORST and entry["quantiles"][f]["n"]:
                masked = np.where(ok, v, np.inf if _WORST[f] == "min" else -np.inf)
                masked[np.isnan(masked)] = np.inf if _WORST[f] == "min" else -np.inf
                pos = int(np.argmin(masked) if _WORST[f] == "min" else np.argmax(masked))
                del masked
                wanted.append((entry["worst_samples"], f, m, pos))
        if f in PAIRED_FIGURES:
            for a, b in pairs:
                if a in vals and b in vals and not any(q["a"] == a and q["b"] == b and q["figure"] == f
                                                       for q in paired):
                    for sample_set in ("all", "stable"):
                        paired.append(_paired(a, b, f, vals[a], vals[b], st[a], st[b], sample_set))
        del vals
    unstable_methods = tuple(m for m in config.methods if (st[m] == 1).any())
    for g in range(0, len(unstable_methods), _GROUP):
        rp = tab.values("max_real_pole", unstable_methods[g:g + _GROUP])
        for m, v in rp.items():
            pos = int(np.nanargmax(np.where(st[m] == 1, v, np.nan)))
            wanted.append((per_method[m]["worst_samples"], "most_unstable", m, pos))
        del rp
    for (target, key, _, _), row in zip(wanted, tab.rows([(m, pos) for _, _, m, pos in wanted])):
        target[key] = row
    out: dict[str, Any] = {
        "samples": tab.n_samples, "rows": tab.n_rows, "methods": list(config.methods),
        "feedback_sign": config.feedback_sign, "design": config.design.to_dict(),
        "nominal": nominal_figures(config), "per_method": per_method,
        "n_jointly_stable": int(jointly.sum()),
    }
    out["paired"] = paired
    if "shaping" in config.methods and "feedback_shaping" in config.methods:
        out["feedback_vs_shaping"] = _versus(tab, st)
    out["binned"] = _binned(tab, config.methods, st, source, n_bins)
    return json_safe(out)


def _versus(tab: _Table, st: dict) -> dict:
    """Per-sample comparison of feedback_shaping against shaping (tracking RMS), as before.

    Kept for the report; :func:`summarise`'s ``paired`` entries state the
    same comparison over both sample sets with the shape error as well.
    """
    vals = tab.values("rms_error", ("feedback_shaping", "shaping"))
    r_fb, r_sh = vals["feedback_shaping"], vals["shaping"]
    s_fb, s_sh = st["feedback_shaping"], st["shaping"]
    evaluated = (s_fb != 2) & (s_sh != 2)
    fb_ok, sh_ok = evaluated & (s_fb == 0), evaluated & (s_sh == 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        fb_better = fb_ok & (~sh_ok | (r_fb < r_sh))
        sh_better = sh_ok & (~fb_ok | (r_sh < r_fb))
        ratio = np.where(fb_ok & sh_ok, r_fb / r_sh, np.nan)
    n = int(evaluated.sum())
    return {
        "criterion": "rms_error over the whole period; an unstable loop loses",
        "n_pairs": n,
        "feedback_better": _proportion(int(fb_better.sum()), n),
        "shaping_better": _proportion(int(sh_better.sum()), n),
        "n_feedback_unstable": int((evaluated & (s_fb == 1)).sum()),
        "rms_ratio_feedback_over_shaping": _quantiles(ratio),
    }


def _binned(tab: _Table, methods: tuple, st: dict, source, n_bins) -> dict:
    """Median/p95 rms error and P(unstable) per bin of each parameter (rms read a few methods at a time)."""
    names = (source.random_parameters if isinstance(source, Uncertainty) else PARAMETERS)
    first = methods[0]
    bins, out = {}, {}
    for p in names:
        values = tab.values(p, (first,))[first]  # the same tube in every method
        fin = values[np.isfinite(values)]
        if fin.size == 0 or fin.min() == fin.max():
            continue
        if isinstance(source, Uncertainty):
            edges, scale = _bin_edges(values, getattr(source, p), n_bins)
        else:
            edges, scale = np.linspace(fin.min(), fin.max(), n_bins + 1), "linear"
        # bin index per sample in int16 (n_bins is small): two bytes per sample, no sort
        b = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, n_bins - 1).astype(np.int16)
        b[~np.isfinite(values)] = n_bins  # an extra bin, dropped below
        bins[p] = b
        out[p] = {"edges": edges.tolist(), "scale": scale, "methods": {}}
    if not bins:
        return out
    for g in range(0, len(methods), _GROUP):
        group = methods[g:g + _GROUP]
        rms = tab.values("rms_error", group)
        for p, b_m in bins.items():
            for m in group:
                s_m, r_m = st[m], rms[m]
                n_all = np.bincount(b_m, minlength=n_bins + 1)[:n_bins]
                n_eval = np.bincount(b_m, weights=(s_m != 2), minlength=n_bins + 1)[:n_bins].astype(int)
                n_uns = np.bincount(b_m, weights=(s_m == 1), minlength=n_bins + 1)[:n_bins].astype(int)
                ok_m = s_m == 0
                groups = [r_m[ok_m & (b_m == i)] for i in range(n_bins)]
                out[p]["methods"][m] = {
                    "n": n_all.tolist(),
                    "p_unstable": [(int(k) / int(e) if e else None) for k, e in zip(n_uns, n_eval)],
                    "rms_error_median": [float(np.median(x)) if x.size else None for x in groups],
                    "rms_error_p95": [float(np.quantile(x, 0.95, method="inverted_cdf")) if x.size else None
                                      for x in groups],
                }
        del rms
    for p in out:  # methods in table order
        out[p]["methods"] = {m: out[p]["methods"][m] for m in methods}
    return out


def summarise_run(data, config: SweepConfig, source: Uncertainty | Perturbations | None = None, *,
                  worst_case: bool | None = None, sensitivity: bool | None = None, n_bins: int = 10,
                  n_jobs: int = 1) -> dict:
    """:func:`summarise` plus the worst-case search and the sensitivity analysis.

    Parameters
    ----------
    data : SweepRun, RunStore or pandas.DataFrame
        The sample table.
    config : SweepConfig
        The sweep's config.
    source : Uncertainty or Perturbations, optional
        What the samples were drawn from (bins, worst-case box, sensitivity).
    worst_case, sensitivity : bool, optional
        Override the config's switches.
    n_bins : int
        Bins per perturbation parameter.
    n_jobs : int
        Processes for the worst-case search and the Sobol evaluations
        (:mod:`robustness.pool`); the document does not depend on it.

    Returns
    -------
    dict
        The JSON-safe ``summary.json`` document.

    Notes
    -----
    ``worst_case`` defaults to ``config.worst_case``; the search needs an
    :class:`Uncertainty` box (it is skipped for explicit perturbations).
    Each result lands in ``summary["worst_case"]`` and in
    ``summary["per_method"][method]["worst_case"][figure]``.
    ``sensitivity`` defaults to ``config.sensitivity``: with an
    :class:`Uncertainty`, ``summary["sensitivity"]`` holds
    ``one_at_a_time`` and ``sobol`` (:func:`robustness.sensitivity.sensitivity`,
    ``config.sensitivity_samples`` Sobol base samples).
    """
    out = summarise(data, config, source, n_bins=n_bins)
    worst_case = config.worst_case if worst_case is None else worst_case
    if worst_case and isinstance(source, Uncertainty):
        results = [w.to_dict() for w in worst_case_search(config, source, monte_carlo=out["per_method"],
                                                                    n_jobs=n_jobs)]
        out["worst_case"] = results
        for r in results:
            out["per_method"][r["method"]].setdefault("worst_case", {})[r["figure"]] = r
    sensitivity = config.sensitivity if sensitivity is None else sensitivity
    if sensitivity and isinstance(source, Uncertainty) and source.random_parameters:
        out["sensitivity"] = sensitivity_analysis(config, source, n_sobol=config.sensitivity_samples,
                                                  n_jobs=n_jobs)
    return out
