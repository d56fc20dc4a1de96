"""Which drift matters: one-at-a-time sweeps and variance-based (Sobol) attribution.

Under the default drift the gain swamps everything in the absolute error of
pure shaping (a perfectly shaped triangle of the wrong size), which hides
what the resonance drift does. This module separates the uncertain
parameters:

One at a time (:func:`one_at_a_time`)
    each random parameter alone over its distribution, the others at their
    medians (1 for the default factors, 10 rad/s for the default piston
    pole), evaluated at ``n_points`` stratified quantile levels
    ``(i + 1/2)/n``: a curve of every figure against the parameter, and the
    median and p95 of the error (an unstable loop counted as ``+inf``) and
    ``P(unstable)`` under that parameter's drift alone.

Sobol indices (:func:`sobol_analysis`)
    first-order and total indices of each method's ``rms_error`` and
    ``rms_shape_error`` and of the instability indicator, by
    :func:`scipy.stats.sobol_indices` (Saltelli 2010 first-order, Jansen
    total-order estimators on a scrambled Sobol design of ``n`` base
    samples, ``n (d + 2)`` evaluations), with 95 % bootstrap intervals
    (percentile bootstrap over the base points, :func:`sobol`).
    Variance needs a finite output: the error of an unstable loop is set to
    :data:`UNSTABLE_ERROR` (1.0, the scan amplitude: the line is lost), so
    a method's error indices attribute its instability too; ``P(unstable)``
    has its own indices. A failed sample (impossible tube) makes that
    method's indices NaN and is counted.

Both are computed from fresh, deterministic evaluations
(:func:`robustness.evaluate`), not from the sweep's table.
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass, replace
from typing import Any, Callable

import numpy as np
from scipy import stats

from pmbc.model import json_safe

from .config import FEEDBACK_METHODS, SweepConfig
from .evaluate import STATUS_OK, STATUS_UNSTABLE, Evaluator, evaluate
from .pool import shared_results
from .uncertainty import PARAMETERS, Perturbations, Uncertainty

__all__ = ["UNSTABLE_ERROR", "SOBOL_FIGURES", "SobolIndices", "sobol", "one_at_a_time", "sobol_analysis",
           "sensitivity"]

#: Error given to an unstable loop in the variance decomposition (relative to the amplitude).
UNSTABLE_ERROR = 1.0
#: Figures attributed by the Sobol analysis (``unstable``: the instability indicator).
SOBOL_FIGURES = ("rms_error", "rms_shape_error", "unstable")
_OAT_FIGURES = ("rms_error", "rms_shape_error", "gain_error", "peak_error")
#: Rows per evaluation block (fixed: the figures must not depend on how many processes share them).
_BLOCK = 2048
_KEEP = ("rms_error", "rms_shape_error", "gain_error", "peak_error", "status")
_FIGURES = _KEEP[:-1]


@dataclass(frozen=True)
class SobolIndices:
    """First-order and total Sobol indices of ``s`` outputs on ``d`` inputs, with 95 % intervals.

    Attributes
    ----------
    first, total : ndarray (s, d)
    first_ci, total_ci : ndarray (2, s, d)
        Bootstrap 95 % intervals (low, high); NaN where an output is constant.
    n : int
        Base samples (``n (d + 2)`` evaluations).
    """

    first: np.ndarray
    total: np.ndarray
    first_ci: np.ndarray
    total_ci: np.ndarray
    n: int

    def to_dict(self) -> dict:
        """JSON-safe dict of the indices and intervals (NaN as null), lists of shape ``(s, d)``."""
        return json_safe({"first": self.first, "total": self.total, "first_ci": self.first_ci,
                          "total_ci": self.total_ci, "n": self.n})


def sobol(func: Callable[[np.ndarray], np.ndarray], dists: list, n: int, *, seed: int = 0,
          n_resamples: int = 200) -> SobolIndices:
    """Sobol indices of ``func`` by :func:`scipy.stats.sobol_indices`, with bootstrap intervals.

    Parameters
    ----------
    func : callable
        ``func(x)`` with ``x`` of shape ``(d, m)`` returns ``(s, m)`` outputs
        (vectorised over the ``m`` points).
    dists : list
        One distribution per input, each with a ``ppf`` (scipy's frozen
        distributions or :class:`robustness.uncertainty.Distribution`).
    n : int
        Base samples, a power of two >= 64.
    seed : int
        Seed of the scrambled Sobol design and of the bootstrap.
    n_resamples : int
        Bootstrap resamples (percentile 95 % intervals).
    """
    if not isinstance(n, int) or isinstance(n, bool) or n < 64 or n & (n - 1) or n > 2**22:
        raise ValueError(f"n = {n!r} is not allowed; it must be a power of two in [64, 2^22]")
    rng = np.random.default_rng(seed)
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        # a constant output (e.g. a method that is never unstable) has no variance to attribute
        warnings.simplefilter("ignore", stats.DegenerateDataWarning)
        warnings.simplefilter("ignore", RuntimeWarning)
        res = stats.sobol_indices(func=func, n=n, dists=dists, rng=rng)
        # (outputs, parameters); scipy drops the parameter axis when there is only one
        d = len(dists)
        first = np.reshape(res.first_order, (-1, d))
        stored = [getattr(res, k, None) for k in ("_f_A", "_f_B", "_f_AB")]
        if all(v is not None for v in stored):
            f_ci, t_ci = _percentile_bootstrap(*stored, n_resamples, rng)
        else:  # pragma: no cover - scipy without the stored evaluations: its BCa bootstrap (slower)
            boot = res.bootstrap(confidence_level=0.95, n_resamples=n_resamples)
            f_ci = np.stack([np.reshape(boot.first_order.confidence_interval.low, first.shape),
                             np.reshape(boot.first_order.confidence_interval.high, first.shape)])
            t_ci = np.stack([np.reshape(boot.total_order.confidence_interval.low, first.shape),
                             np.reshape(boot.total_order.confidence_interval.high, first.shape)])
    return SobolIndices(first, np.reshape(res.total_order, (-1, d)), np.reshape(f_ci, (2,) + first.shape),
                        np.reshape(t_ci, (2,) + first.shape), n)


def _percentile_bootstrap(f_A, f_B, f_AB, n_resamples: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """95 % percentile intervals of the Saltelli 2010 / Jansen estimators (those of
    :func:`scipy.stats.sobol_indices`), resampling the ``n`` base points with replacement.

    Percentile rather than scipy's BCa: BCa's jackknife re-estimates every index ``n`` times,
    which dominates the run time at ``n = 4096``; the percentile interval needs none.
    """
    f_A, f_B, f_AB = (np.asarray(v, float) for v in (f_A, f_B, f_AB))  # (s, n), (s, n), (d, s, n)
    n = f_A.shape[-1]
    first, total = [], []
    for lo in range(0, n_resamples, 16):
        idx = rng.integers(0, n, size=(min(16, n_resamples - lo), n))
        a, b, ab = f_A[:, idx], f_B[:, idx], f_AB[:, :, idx]  # (s, r, n), (d, s, r, n)
        var = np.var(np.concatenate([a, b], axis=-1), axis=-1)  # (s, r)
        first.append(np.mean(b * (ab - a), axis=-1) / var)  # (d, s, r)
        total.append(0.5 * np.mean((a - ab) ** 2, axis=-1) / var)
    out = []
    for v in (np.concatenate(first, axis=-1), np.concatenate(total, axis=-1)):
        lo_hi = np.nanpercentile(v, [2.5, 97.5], axis=-1)  # (2, d, s)
        constant = ~np.all(np.isfinite(v), axis=-1)  # a constant output: no variance, no interval
        lo_hi[:, constant] = np.nan
        out.append(np.transpose(lo_hi, (0, 2, 1)))  # (2, s, d)
    return out[0], out[1]


def _medians(unc: Uncertainty) -> dict[str, float]:
    out = {}
    for name in PARAMETERS:
        d = getattr(unc, name)
        out[name] = math.nan if d is None else float(d.ppf(np.array([0.5]))[0])
    return out


def _evaluate_block(config: SweepConfig, cols: dict[str, np.ndarray], lo: int) -> tuple[int, dict]:
    """The figures of rows ``[lo, lo + _BLOCK)`` of ``cols`` (one task of :func:`_evaluate_columns`)."""
    n_m = len(config.methods)
    # the attributed figures alone (evaluate's figures=): the loop's margins and peaks are not computed
    t = evaluate(Evaluator(config), Perturbations(**{k: v[lo:lo + _BLOCK] for k, v in cols.items()}),
                 figures=_FIGURES)
    return lo, {k: np.asarray(t[k]).reshape(-1, n_m) for k in _KEEP}


def _evaluate_columns(config: SweepConfig, cols: dict[str, np.ndarray], n_jobs: int = 1) -> dict[str, np.ndarray]:
    """Evaluate explicit parameter columns in fixed blocks; figures reshaped to ``(n, n_methods)``.

    The blocks do not depend on ``n_jobs``, so neither do the figures; with
    ``n_jobs > 1`` this process and loky workers share them
    (:func:`robustness.pool.shared_results`).
    """
    n = next(iter(cols.values())).size
    starts = list(range(0, n, _BLOCK))
    task = functools.partial(_evaluate_block, config, cols)
    if n_jobs > 1 and len(starts) > 1:
        done = dict(shared_results(starts, min(n_jobs, len(starts)), task))
    else:
        done = dict(task(lo) for lo in starts)
    return {k: np.concatenate([done[lo][k] for lo in starts]) for k in _KEEP}


def one_at_a_time(config: SweepConfig, uncertainty: Uncertainty, n_points: int = 17) -> dict:
    """Each random parameter alone over its distribution, the others at their medians.

    Parameters
    ----------
    config : SweepConfig
        Design, scan and methods.
    uncertainty : Uncertainty
        The distributions; only ``random_parameters`` are swept.
    n_points : int
        Stratified quantile levels ``(i + 1/2) / n_points`` per parameter, >= 3.

    Returns
    -------
    dict
        ``{parameter: {"values": [...], "methods": {method: {figure: [...],
        "stable": [...], "median": {...}, "p95": {...}, "p_unstable": p}}}}``;
        median and p95 count an unstable loop as ``+inf`` error.
    """
    if not isinstance(n_points, int) or isinstance(n_points, bool) or not 3 <= n_points <= 10_000:
        raise ValueError(f"n_points = {n_points!r} is not allowed; it must be an integer in [3, 10000]")
    med = _medians(uncertainty)
    names = uncertainty.random_parameters
    levels = (np.arange(n_points) + 0.5) / n_points
    cols = {k: [] for k in PARAMETERS}
    for p in names:
        values = getattr(uncertainty, p).ppf(levels)
        for k in PARAMETERS:
            cols[k].append(values if k == p else np.full(n_points, med[k]))
    res = _evaluate_columns(config, {k: np.concatenate(v) for k, v in cols.items()})
    out = {}
    for i, p in enumerate(names):
        rows = slice(i * n_points, (i + 1) * n_points)
        entry = {"values": cols[p][i].tolist(), "others": {k: med[k] for k in PARAMETERS if k != p},
                 "methods": {}}
        for j, m in enumerate(config.methods):
            status = res["status"][rows, j]
            ok, uns = status == STATUS_OK, status == STATUS_UNSTABLE
            e: dict[str, Any] = {f: res[f][rows, j].tolist() for f in _OAT_FIGURES}
            e["stable"] = ok.tolist()
            e["median"], e["p95"] = {}, {}
            for f in ("rms_error", "rms_shape_error"):
                x = np.where(uns, np.inf, res[f][rows, j])[ok | uns]
                e["median"][f] = float(np.quantile(x, 0.5, method="inverted_cdf")) if x.size else None
                e["p95"][f] = float(np.quantile(x, 0.95, method="inverted_cdf")) if x.size else None
            n_eval = int((ok | uns).sum())
            e["p_unstable"] = (int(uns.sum()) / n_eval) if n_eval else None
            entry["methods"][m] = e
        out[p] = entry
    return json_safe(out)


def sobol_analysis(config: SweepConfig, uncertainty: Uncertainty, n: int = 1024, *, seed: int = 0,
                   n_resamples: int = 200, n_jobs: int = 1) -> dict:
    """First-order and total Sobol indices of each method's errors and of ``P(unstable)``.

    Parameters
    ----------
    config : SweepConfig
    uncertainty : Uncertainty
        The random parameters and their distributions (the Sobol inputs).
    n : int
        Base samples, a power of two >= 64 (``n (d + 2)`` evaluations).
    seed : int
        Seed of the scrambled Sobol design and of the bootstrap.
    n_resamples : int
        Bootstrap resamples of the 95 % intervals.
    n_jobs : int
        Processes for the evaluations (the indices do not depend on it).

    Returns
    -------
    dict
        ``{method: {figure: {parameter: {first, total, first_ci, total_ci}}}}``
        plus ``"n"``, ``"evaluations"``, ``"parameters"`` and per method
        ``"n_failed"`` (failed evaluations make that method's indices NaN).
        For open-loop methods ``unstable`` is left out (never unstable).
    """
    names = uncertainty.random_parameters
    if not names:
        raise ValueError("the uncertainty has no random parameter: nothing to attribute")
    med = _medians(uncertainty)
    methods = config.methods
    n_m = len(methods)
    failed = np.zeros(n_m, dtype=np.int64)

    def func(x):
        cols = {k: (x[names.index(k)] if k in names else np.full(x.shape[1], med[k])) for k in PARAMETERS}
        r = _evaluate_columns(config, cols, n_jobs)
        status = r["status"]
        uns = status == STATUS_UNSTABLE
        bad = ~((status == STATUS_OK) | uns)
        failed[:] += bad.sum(axis=0)
        outs = []
        for f in SOBOL_FIGURES:
            if f == "unstable":
                v = uns.astype(float)
            else:
                v = np.where(uns, UNSTABLE_ERROR, r[f])
            outs.append(np.where(bad, np.nan, v))
        return np.concatenate([o.T for o in outs], axis=0)  # (n_fig * n_m, n)

    res = sobol(func, [getattr(uncertainty, p) for p in names], n, seed=seed, n_resamples=n_resamples)
    first, total, f_ci, t_ci = res.first, res.total, res.first_ci, res.total_ci
    out: dict[str, Any] = {"n": n, "evaluations": n * (len(names) + 2), "parameters": list(names),
                           "estimator": "scipy.stats.sobol_indices (Saltelli 2010 / Jansen), bootstrap 95 %",
                           "unstable_error": UNSTABLE_ERROR, "methods": {}}
    for j, m in enumerate(methods):
        e: dict[str, Any] = {"n_failed": int(failed[j])}
        for fi, f in enumerate(SOBOL_FIGURES):
            if f == "unstable" and m not in FEEDBACK_METHODS:
                continue
            row = fi * n_m + j
            e[f] = {p: {"first": first[row, k], "total": total[row, k],
                        "first_ci": [f_ci[0, row, k], f_ci[1, row, k]],
                        "total_ci": [t_ci[0, row, k], t_ci[1, row, k]]} for k, p in enumerate(names)}
        out["methods"][m] = e
    return json_safe(out)


def sensitivity(config: SweepConfig, uncertainty: Uncertainty, *, n_points: int = 17, n_sobol: int = 1024,
                seed: int | None = None, n_jobs: int = 1) -> dict:
    """Both attributions of a sweep's figures to its uncertain parameters, for ``summary.json``.

    Parameters
    ----------
    config : SweepConfig
        The sweep (design, tube, scan, methods); its worst-case search is not run here.
    uncertainty : Uncertainty
        The distributions whose random parameters are attributed.
    n_points : int
        Points of each one-at-a-time curve (:func:`one_at_a_time`).
    n_sobol : int
        Sobol base samples, a power of two (:func:`sobol_analysis`; ``n (d + 2)`` evaluations).
    seed : int, optional
        Seed of the Sobol design and bootstrap (default: the sweep's seed).
    n_jobs : int
        Processes for the Sobol evaluations (:func:`robustness.pool.shared_results`;
        the result does not depend on it).

    Returns
    -------
    dict
        ``{"one_at_a_time": ..., "sobol": ...}``.
    """
    cfg = replace(config, worst_case=False)
    return {"one_at_a_time": one_at_a_time(cfg, uncertainty, n_points),
            "sobol": sobol_analysis(cfg, uncertainty, n_sobol, seed=config.seed if seed is None else seed,
                                    n_jobs=n_jobs)}
