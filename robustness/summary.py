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

import functools
import math
from typing import Any

import numpy as np

from pmbc.model import json_safe

from .config import FEEDBACK_METHODS, METHOD_BY_NAME, METHOD_TABLE, SweepConfig
from .evaluate import (MULTILOOP_COLUMNS, TRACKING_COLUMNS, Evaluator,
                       evaluate)
from .order_stats import (QUANTILES, _all_stats, _cdf_index, _order_stats, _paired, _proportion, _sorted_median,
                          median_interval, wilson_interval)
from .pool import shared_results
from .sample_columns import FIGURES, _bin_specs, _Diff, _Gather, _MostUnstable, _Table
from .uncertainty import PARAMETERS, Perturbations, Uncertainty

__all__ = ["QUANTILES", "ERROR_FIGURES", "PAIRED_FIGURES", "wilson_interval", "median_interval", "summarise",
           "summarise_run", "nominal_figures"]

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


def _listing_order(pairs: list) -> list[tuple[str, str]]:
    """The pairs in the order ``summary["paired"]`` lists them (per figure).

    Kept from earlier summaries, which read three methods at a time: pairs
    are merged greedily into groups of at most three methods, and each group
    lists the pairs (in :func:`_pairs` order) it holds both methods of.
    """
    todo, groups = list(pairs), []
    while todo:
        group = list(todo.pop(0))
        for a, b in list(todo):
            new = [x for x in (a, b) if x not in group]
            if len(group) + len(new) <= 3:
                group += new
                todo.remove((a, b))
        groups.append(group)
    out: list = []
    for g in groups:
        out += [(a, b) for a, b in pairs if a in g and b in g and (a, b) not in out]
    return out


#: Bytes of gathered values one pass over the table may hold. Exact quantiles need one figure's values of
#: one method (9 bytes per sample with its jointly-stable flag); 48 MiB holds one figure of five methods
#: at 10^6 samples (one read of each column but ``rms_error``), a few figures per pass at 10^5 samples,
#: and one method-figure per pass above about 5 10^6 samples (measured at 10^6: 16 passes, 11 s CPU;
#: 32 MiB: 26 passes, 13 s; 128 MiB: 6 passes, 9 s and 85 MB more).
_BUDGET = 48 * 2**20


def summarise(data, config: SweepConfig, source: Uncertainty | Perturbations | None = None, *,
              n_bins: int = 10, n_jobs: int = 1) -> dict:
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

    Memory: the table is read in passes (:meth:`_Table.passes`), each pass
    over every chunk file with only the columns it needs; what a pass keeps
    is at most :data:`_BUDGET` bytes of gathered values (one collector per
    pass if a single one is larger), plus one byte per row for the status
    codes for the whole summary. Consecutive chunk files are read as parts of
    up to :data:`robustness.sample_columns._RUN_SAMPLES` samples, and a pass
    holds at most two parts at once (the one in use and the one read ahead in
    a thread). Never the whole table, never a Python
    string per row, never a column of every method at once unless it fits.
    Quantiles are exact (order statistics of the whole column, inverted
    empirical CDF): one figure of one method (8 bytes per sample) is the
    least they need, and the only part that still grows with the samples.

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
    n_jobs : int
        Streams for the passes of a stored run (this process and ``n_jobs - 1``
        loky workers, :func:`robustness.pool.shared_results`); each pass is
        computed whole by one of them and the results are applied in the same
        order, so the document does not depend on it.
    """
    names = tuple(source.random_parameters if isinstance(source, Uncertainty) else PARAMETERS)
    tab = _Table(data, config.methods, names)
    st, jointly = tab.status, tab.jointly
    per_method: dict[str, Any] = {}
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
    specs = _bin_specs(tab, names, source, n_bins)
    edges = {p: e for p, (e, _) in specs.items()}
    versus = "shaping" in config.methods and "feedback_shaping" in config.methods
    collectors: list = []  # in the order their results are listed
    for f in FIGURES:
        for m in (x for x in config.methods if _has_figure(x, f)):
            n_uns = per_method[m]["n_unstable"] if f in ERROR_FIGURES else 0
            collectors.append(_Gather(tab, f, m, extra=n_uns, worst=_WORST.get(f),
                                      bins=edges if f == "rms_error" else None))
        if f in PAIRED_FIGURES:
            collectors += [_Diff(tab, f, a, b) for a, b in _listing_order(_pairs(config.methods))]
        if f == "rms_error" and versus:
            collectors.append(_Versus(tab))
    collectors += [_MostUnstable(m) for m in config.methods if (st[m] == 1).any()]
    paired: list[dict] = []
    binned: dict[str, dict] = {p: {"edges": e.tolist(), "scale": s, "methods": {}} for p, (e, s) in specs.items()}
    found: dict = {}

    def apply(c, res) -> None:  # in collector order, whichever process computed the result
        if isinstance(c, _Gather):
            entry = per_method[c.method]
            if res["stable"] is not None:
                entry["quantiles_stable"][c.column] = res["stable"]
            for p, stats in res["binned"].items():
                binned[p]["methods"][c.method] = stats
            entry["quantiles"][c.column] = res["quantiles"]
            if res["stable"] is None:  # jointly stable = own ok samples: the same statistics, once
                entry["quantiles_stable"][c.column] = dict(res["quantiles"])
            if "all" in res:
                entry["quantiles_all"][c.column] = res["all"]
            if res["pos"] is not None:
                found[(c.method, c.column)] = res["pos"]
        elif isinstance(c, _Diff):
            paired.extend(res)
        elif isinstance(c, _Versus):
            found["versus"] = res
        elif res is not None:
            found[(c.method, "most_unstable")] = res

    groups = tab.passes(collectors, _BUDGET)
    if n_jobs > 1 and len(groups) > 1 and tab.stored:
        # the passes are independent: n_jobs streams take them (robustness.pool), results applied in order
        results = dict(shared_results(list(enumerate(groups)), n_jobs, functools.partial(_group_outcomes, tab)))
    else:
        results = dict(_group_outcomes(tab, item) for item in enumerate(groups))
    for i, group in enumerate(groups):
        for c, res in zip(group, results.pop(i)):
            apply(c, res)
    wanted = [(m, key) for m in config.methods for key in tuple(_WORST) + ("most_unstable",) if (m, key) in found]
    for (m, key), row in zip(wanted, tab.rows([(m, found[(m, key)]) for m, key in wanted])):
        per_method[m]["worst_samples"][key] = row
    out: dict[str, Any] = {
        "samples": tab.n_samples, "rows": tab.n_rows, "methods": list(config.methods),
        "feedback_sign": config.feedback_sign, "design": config.design.to_dict(),
        "nominal": nominal_figures(config), "per_method": per_method,
        "n_jointly_stable": int(jointly.sum()),
    }
    out["paired"] = paired
    if versus:
        out["feedback_vs_shaping"] = found["versus"]
    for p in binned:  # methods in table order
        binned[p]["methods"] = {m: binned[p]["methods"][m] for m in config.methods}
    out["binned"] = binned
    return json_safe(out)


def _outcome(c) -> Any:
    """What a finished collector contributes to the summary (picklable: computed where its pass ran).

    Reorders the collector's buffers; called once, after its pass.
    """
    if isinstance(c, _Gather):
        same = bool(c.joint[:c.k].all())
        res: dict[str, Any] = {"stable": None if same else _order_stats(c.jointly)}  # a copy, freed here
        res["binned"] = _binned(c)  # before the values are reordered
        res["quantiles"] = _order_stats(c.values)  # sorts the values in place
        if c.column in ERROR_FIGURES:
            c.buffer[c.k:] = np.inf  # the unstable loops' errors, after the sorted values: still in order
            res["all"] = _all_stats(c.buffer, c.extra, presorted=True)
        res["pos"] = c.pos if c.worst is not None and c.k else None
        return res
    if isinstance(c, _Diff):
        stable = _paired(c, "stable")  # first: "all" appends the ties after the stable differences
        return [_paired(c, "all"), stable]
    if isinstance(c, _Versus):
        return c.result()
    return c.pos


def _group_outcomes(tab: _Table, item: tuple) -> tuple[int, list]:
    """``(i, outcomes)``: one pass over the table for the collectors of group ``i`` (any process)."""
    i, group = item
    out: list = []
    tab._pass(group, lambda c: out.append(_outcome(c)))
    return i, out


class _Versus:
    """Collector: per-sample comparison of feedback_shaping against shaping (tracking RMS), as before.

    Kept for the report; :func:`summarise`'s ``paired`` entries state the
    same comparison over both sample sets with the shape error as well.
    """

    columns = ("rms_error",)

    def __init__(self, tab: _Table):
        s_fb, s_sh = tab.status["feedback_shaping"], tab.status["shaping"]
        self._cap = int(np.count_nonzero((s_fb == 0) & (s_sh == 0)))
        self.nbytes = 8 * self._cap
        self._buf = None
        self.k = self.n = self.fb = self.sh = self.fb_unstable = 0

    def add(self, part) -> None:
        """Count this part's pairs and gather its ratios ``r_fb / r_sh`` (both ``ok``, NaN dropped)."""
        if self._buf is None:
            self._buf = np.empty(self._cap)
        r_fb, r_sh = part.values("rms_error", "feedback_shaping"), part.values("rms_error", "shaping")
        s_fb, s_sh = part.status("feedback_shaping"), part.status("shaping")
        evaluated = (s_fb != 2) & (s_sh != 2)
        fb_ok, sh_ok = evaluated & (s_fb == 0), evaluated & (s_sh == 0)
        with np.errstate(invalid="ignore", divide="ignore"):
            fb_better = fb_ok & (~sh_ok | (r_fb < r_sh))
            sh_better = sh_ok & (~fb_ok | (r_sh < r_fb))
            both = fb_ok & sh_ok
            ratio = r_fb[both] / r_sh[both]
        ratio = ratio[~np.isnan(ratio)]
        self._buf[self.k:self.k + ratio.size] = ratio
        self.k += ratio.size
        self.n += int(evaluated.sum())
        self.fb += int(fb_better.sum())
        self.sh += int(sh_better.sum())
        self.fb_unstable += int((evaluated & (s_fb == 1)).sum())

    def result(self) -> dict:
        """The ``feedback_vs_shaping`` entry (reorders the gathered ratios)."""
        ratios = self._buf[:self.k] if self._buf is not None else np.zeros(0)
        return {
            "criterion": "rms_error over the whole period; an unstable loop loses",
            "n_pairs": self.n,
            "feedback_better": _proportion(self.fb, self.n),
            "shaping_better": _proportion(self.sh, self.n),
            "n_feedback_unstable": self.fb_unstable,
            "rms_ratio_feedback_over_shaping": _order_stats(ratios),
        }

    def release(self) -> None:
        """Drop the buffer."""
        self._buf = None


def _binned(c: _Gather) -> dict:
    """Per bin of each parameter: counts, P(unstable), median and p95 rms error of ``c.method``'s ok samples.

    Called before the gathered values are reordered; a bin whose ``ok``
    samples include a NaN error has NaN statistics (as ``numpy.median``).
    """
    out = {}
    v = c.values
    for p, edges in c.bins.items():
        n_all, n_eval, n_uns, n_nan = c.counts[p]
        med, p95 = [], []
        for i in range(len(edges) - 1):
            x = v[c.codes[p] == i]
            if n_nan[i]:
                med.append(math.nan)
                p95.append(math.nan)
            elif x.size:
                x.sort()  # a copy: one sort for both statistics
                med.append(_sorted_median(x))
                p95.append(float(x[_cdf_index(x.size, 0.95)]))
            else:
                med.append(None)
                p95.append(None)
            del x
        out[p] = {"n": n_all.tolist(),
                  "p_unstable": [(int(k) / int(e) if e else None) for k, e in zip(n_uns, n_eval)],
                  "rms_error_median": med, "rms_error_p95": p95}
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
        Processes for the summary's passes, the worst-case search and the Sobol evaluations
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
    # each analysis imports its module when it runs: a worker running one of summarise's passes
    # unpickles this module and needs neither, and a summary without the Sobol analysis does not
    # need scipy.stats (0.5 s of imports in a fresh process; with scipy.optimize, 0.8 s in a worker)
    out = summarise(data, config, source, n_bins=n_bins, n_jobs=n_jobs)
    worst_case = config.worst_case if worst_case is None else worst_case
    if worst_case and isinstance(source, Uncertainty):
        from .worst_case import worst_case_search

        results = [w.to_dict() for w in worst_case_search(config, source, monte_carlo=out["per_method"],
                                                                    n_jobs=n_jobs)]
        out["worst_case"] = results
        for r in results:
            out["per_method"][r["method"]].setdefault("worst_case", {})[r["figure"]] = r
    sensitivity = config.sensitivity if sensitivity is None else sensitivity
    if sensitivity and isinstance(source, Uncertainty) and source.random_parameters:
        from .sensitivity import sensitivity as sensitivity_analysis

        out["sensitivity"] = sensitivity_analysis(config, source, n_sobol=config.sensitivity_samples,
                                                  n_jobs=n_jobs)
    return out
