"""Worst case beyond sampling: a bounded search over the uncertainty box.

Monte-Carlo quantiles say how often a figure is bad; they do not say how
bad it can get inside the box. For each objective this module runs
:func:`scipy.optimize.differential_evolution` over the box of the random
parameters, with the batched model evaluation as a *vectorised* objective
(one numpy pass per generation), and reports the worst point found beside
the Monte-Carlo extreme.

Objectives: for the loop (shared by both feedback methods) the smallest
damping and the smallest modulus margin; for every method the largest
tracking RMS error. An unstable loop is worse than any stable one: the
search ranks unstable points below every stable point (and among
themselves by their largest real pole), so when the box contains an unstable
tube the result is that tube, with status ``unstable`` and a NaN figure.

The box is the support of each distribution (the +-3 sigma quantiles of
unbounded ones); log-type distributions are searched in log coordinates.
The first member of the initial population is the Monte-Carlo worst sample
when one is given, so the search can only improve on sampling.
"""

from __future__ import annotations

import functools
import inspect
import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.optimize import differential_evolution

from pmbc.model import json_safe

from .config import FEEDBACK_METHODS, SweepConfig
from .evaluate import STATUS_OK, STATUS_UNSTABLE, Evaluator, evaluate
from .pool import shared_results
from .uncertainty import PARAMETERS, Perturbations, Uncertainty

__all__ = ["WorstCase", "OBJECTIVES", "worst_case_search"]

#: (figure, sense): which extreme of a figure is worst.
OBJECTIVES = {"damping_db": "min", "modulus_margin": "min", "rms_error": "max"}
_UNSTABLE = -1e9   # below any stable objective value
_FAILED = 1e12     # above any: the search avoids impossible tubes
_POP = 15


@dataclass(frozen=True)
class WorstCase:
    """The worst point found for one (method, figure).

    Attributes
    ----------
    method, figure, sense : what was searched (``sense``: "min" or "max").
    value : the figure at the worst point (NaN when that point is unstable).
    status : the sample status there (``ok``, ``unstable``, ``failed: ...``).
    point : the perturbation (parameter -> value; fixed ones included).
    evaluations : model evaluations spent.
    monte_carlo : the Monte-Carlo extreme of the same figure (None if not given).
    """

    method: str
    figure: str
    sense: str
    value: float
    status: str
    point: dict
    evaluations: int
    monte_carlo: Any = None

    def to_dict(self) -> dict:
        """All fields plus the search used, as JSON-safe values (NaN -> None, inf -> "inf")."""
        return json_safe({"method": self.method, "figure": self.figure, "sense": self.sense,
                          "value": self.value, "status": self.status, "point": self.point,
                          "evaluations": self.evaluations, "monte_carlo": self.monte_carlo,
                          "search": "scipy.optimize.differential_evolution"})


class _Box:
    """Search coordinates (log for log-type distributions) <-> parameter values."""

    def __init__(self, unc: Uncertainty):
        self.unc = unc
        self.names = unc.random_parameters
        self.log = [getattr(unc, n).log_scale for n in self.names]
        b = []
        for n, lg in zip(self.names, self.log):
            lo, hi = getattr(unc, n).support
            b.append((math.log(lo), math.log(hi)) if lg else (lo, hi))
        self.bounds = b

    def to_params(self, z: np.ndarray) -> dict[str, np.ndarray]:
        """``z (d, S)`` -> arrays of every parameter (fixed and absent ones filled in)."""
        S = z.shape[1]
        cols = {}
        for name in PARAMETERS:
            dist = getattr(self.unc, name)
            if name in self.names:
                i = self.names.index(name)
                cols[name] = np.exp(z[i]) if self.log[i] else z[i].copy()
            elif dist is None:
                cols[name] = np.full(S, np.nan)
            else:
                cols[name] = np.full(S, dist.value)
        return cols

    def from_point(self, point: dict) -> np.ndarray:
        z = np.array([math.log(point[n]) if lg else point[n] for n, lg in zip(self.names, self.log)])
        lo, hi = np.array(self.bounds).T
        return np.clip(z, lo, hi)


def _objective(ev: Evaluator, box: _Box, figure: str, sense: str):
    sign = 1.0 if sense == "min" else -1.0
    counter = {"n": 0}

    def f(z):
        z = np.atleast_2d(np.asarray(z, float))
        if z.shape[0] != len(box.names):
            z = z.T
        # the objective's figure alone: an rms_error objective skips the loop's margins and peaks
        tab = evaluate(ev, _perturbations(box, z), figures=(figure,))
        counter["n"] += z.shape[1]
        status = tab["status"]
        v = sign * tab[figure]
        v = np.where(np.isfinite(v), np.clip(v, _UNSTABLE / 10, _FAILED / 10), _FAILED)
        rp = np.clip(tab["max_real_pole"], -1e8, 1e8)
        v = np.where(status == STATUS_UNSTABLE, _UNSTABLE - np.nan_to_num(rp), v)
        v = np.where((status != STATUS_OK) & (status != STATUS_UNSTABLE), _FAILED, v)
        return v

    return f, counter


def worst_case_search(config: SweepConfig, uncertainty: Uncertainty, *, budget: int | None = None,
                      seed: int | None = None, monte_carlo: dict | None = None,
                      n_jobs: int = 1) -> list[WorstCase]:
    """Search the uncertainty box for the worst damping, margin and tracking error.

    Parameters
    ----------
    config : SweepConfig
        Design, scan and methods; ``worst_case_budget`` is the default budget.
    uncertainty : Uncertainty
        The box (supports of the random parameters).
    budget : int, optional
        Model evaluations per objective.
    seed : int, optional
        Seed of the search (default ``config.seed``).
    monte_carlo : dict, optional
        ``summary["per_method"]`` of the sweep: its worst samples seed the
        search and its extremes are reported beside the result.
    n_jobs : int
        Processes for the objectives (this one and ``n_jobs - 1`` loky
        workers, :func:`robustness.pool.shared_results`); every objective is
        seeded by ``(seed, its index)`` alone, so the result does not depend
        on ``n_jobs``.

    Returns
    -------
    list of WorstCase
        One per (method, figure); empty when no parameter is random.
    """
    if not isinstance(uncertainty, Uncertainty):
        raise ValueError("the worst-case search needs an Uncertainty (a box), not explicit perturbations")
    box = _Box(uncertainty)
    if not box.names:
        return []
    budget = config.worst_case_budget if budget is None else budget
    seed = config.seed if seed is None else seed
    jobs: list[tuple[str, str, tuple]] = []
    fb = [m for m in config.methods if m in FEEDBACK_METHODS]
    if fb:
        for figure in ("damping_db", "modulus_margin"):
            jobs.append((fb[0], figure, tuple(fb)))
    for m in config.methods:
        jobs.append((m, "rms_error", (m,)))
    search = functools.partial(_search_one, config, uncertainty, jobs, budget, seed, monte_carlo or {})
    found = {}
    if n_jobs > 1 and len(jobs) > 1:  # objectives are independent: this process and loky workers share them
        for k, cases in shared_results(list(range(len(jobs))), min(n_jobs, len(jobs)), search):
            found[k] = cases
    else:
        found = dict(search(k) for k in range(len(jobs)))
    return [c for k in range(len(jobs)) for c in found[k]]


def _search_one(config: SweepConfig, uncertainty: Uncertainty, jobs: list, budget: int, seed: int,
                monte_carlo: dict, k: int) -> tuple[int, list[WorstCase]]:
    """Differential evolution for objective ``k`` of ``jobs`` (seeded by ``(seed, k)`` alone)."""
    box = _Box(uncertainty)
    d = len(box.names)
    popsize = _POP
    maxiter = max(1, budget // (popsize * d) - 1)
    method, figure, report_as = jobs[k]
    sense = OBJECTIVES[figure]
    ev = Evaluator(replace(config, methods=(method,)))
    f, counter = _objective(ev, box, figure, sense)
    mc = monte_carlo.get(method, {})
    x0 = None
    start = (mc.get("worst_samples") or {}).get(figure)
    unstable_start = (mc.get("worst_samples") or {}).get("most_unstable")
    if figure != "rms_error" and unstable_start:
        start = unstable_start
    if start:
        x0 = box.from_point(start)
    res = differential_evolution(
        f, box.bounds, popsize=popsize, maxiter=maxiter, tol=1e-8, polish=False, updating="deferred",
        vectorized=True, x0=x0, **_rng_kw(np.random.SeedSequence([seed, k])))
    z = np.asarray(res.x, float)[:, None]
    tab = evaluate(ev, _perturbations(box, z))
    point = {p: float(tab[p][0]) for p in PARAMETERS}
    status = str(tab["status"][0])
    value = float(tab[figure][0]) if status == STATUS_OK else math.nan
    q = (mc.get("quantiles") or {}).get(figure) or {}
    mc_ext = q.get("min" if sense == "min" else "max")
    if mc.get("n_unstable"):
        mc_ext = "unstable"
    return k, [WorstCase(m, figure, sense, value, status, point, counter["n"], mc_ext) for m in report_as]


def _perturbations(box: _Box, z: np.ndarray) -> Perturbations:
    return Perturbations(**box.to_params(z))


def _rng_kw(ss: np.random.SeedSequence) -> dict:
    rng = np.random.default_rng(ss)
    params = inspect.signature(differential_evolution).parameters
    return {"rng": rng} if "rng" in params else {"seed": rng}
