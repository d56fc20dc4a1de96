"""Co-tuning of the damping loop and the tracking loop (model.twoloop) with CasADi/IPOPT.

Decision vector ``x = (ln g, ln r_c/r, ln alpha, ln k_i [, ln k_p, ln w_r], t_r, t_d)``:

- ``t_r`` is the epigraph of the worst-case (over the scenario tubes) squared
  rms tracking error of the shaped triangle in periodic steady state,
  ``ln J_j <= t_r`` with, by Parseval (as :func:`model.tracking_metrics`)::

      J_j = (1/2) sum_k a_k^2 |T_j F - 1|^2 |S_o,j|^2 / A^2,
      T_j F - 1 = (T_j - T_nom) / T_nom,   S_o,j = Dc char_i,j / char_j

  at the scan harmonics, in real arithmetic (:func:`model.poly.peval_jw`);
- ``t_d`` is the epigraph of the worst-case inner-loop tip peak,
  ``ln|T_j(jw)|^2 - ln P_j^2 <= t_d`` on the frequency grid (damping
  ``-10 t_d / ln 10`` dB, the figure of :class:`model.LoopMetrics`).

Objectives: ``tracking`` minimises ``t_r``; ``weighted`` minimises
``w t_r + (1 - w) t_d``; ``damping`` minimises ``t_d`` subject to
``rms <= max_rms_error`` on every tube (the epsilon-constraint of
:mod:`tuning.pareto`).

Constraints on every scenario tube and grid frequency: modulus margins of
both loops broken one at a time (``|S_o| = |Dc char_i / char|``,
``|S_i| = |DK (D Dc + Nc Nd) / char|``), optionally the tip-sensor noise gain
``|D DK Nc / char|`` and the inner effort ``|NK D Dc / char|``; stability
with a decay rate by Routh-Hurwitz on ``char(z - sigma)``
(:func:`model.poly.pshift`, :func:`model.poly.routh_column`). Every
polynomial is :func:`model.twoloop.two_loop_polys` evaluated on CasADi
symbols: the same formula the numpy model evaluates.

Verification uses only the model core: exact poles, margins and the
Parseval rms of :func:`model.twoloop.tracking_samples` on every scenario
tube. The best verified start wins; none verified raises
:class:`tuning.TuningError`.
"""

from __future__ import annotations

import math
import time

import numpy as np

from pmbc import model
from pmbc.model.twoloop import OuterLoop, TrackingDesign, tracking_samples

from . import interrupts
from .cotune_problem import CotuneProblem, _band_grid, _key, _outer_from
# the spec, result and NLP live in cotune_spec and cotune_problem; their public names stay importable here
from .cotune_spec import BOUND_FIELDS, COTUNE_OBJECTIVES, TIGHTEN_EXTRA, TIGHTEN_ROUNDS, CotuneResult, CotuneSpec
from .nlp import SUCCESS_STATUSES
from .optimise import TuningError, tune_robust
from .scenarios import ScenarioSet
from .spec import TuningSpec

__all__ = ["CotuneSpec", "CotuneResult", "CotuneProblem", "cotune", "verify", "COTUNE_OBJECTIVES"]


def _design_of(x: np.ndarray, spec: CotuneSpec, c_t: float) -> TrackingDesign:
    g, rcr, alpha = np.exp(x[:3])
    k_i, k_p, w_r = _outer_from(list(x[3:3 + spec.n_outer]) or [0.0], spec.family)
    if spec.family == "none":
        outer = OuterLoop("none")
    elif spec.family == "integral":
        outer = OuterLoop("integral", k_i=float(k_i))
    else:
        outer = OuterLoop("pi", k_i=float(k_i), k_p=float(k_p), rolloff_rad_s=float(w_r))
    return TrackingDesign(model.Design(g=float(g), r_c_over_r=float(rcr), alpha=float(alpha), c_t=c_t), outer,
                          spec.feedback_sign)


def verify(design: TrackingDesign, scen: ScenarioSet, spec: CotuneSpec, scan: model.Scan) -> dict:
    """Exact figures of ``design`` on every scenario tube (model core only) and the spec's verdict.

    Parameters
    ----------
    design : TrackingDesign
        The two-loop design to check.
    scen : ScenarioSet
        The tubes (and nominal model) to check it on.
    spec : CotuneSpec
        The constraints the design must meet.
    scan : model.Scan
        The raster scan the tracking figures are computed for.

    Returns
    -------
    dict
        ``verified`` (bool), ``reason`` (str, '' when verified), the worst-case
        figures and the per-loop summary.
    """
    out = tracking_samples(design, scen.nominal, scen.tubes, scan, margins=True)
    stable = bool(np.all(out["stable"]))
    rms = out["rms_error"]
    worst = {
        "stable": stable,
        "max_real_pole": float(np.max(out["max_real_pole"])),
        "rms_error": float(np.max(rms)) if stable else math.inf,
        "median_rms_error": float(np.median(rms)) if stable else math.inf,
        "peak_error": float(np.max(out["peak_error"])) if stable else math.inf,
        "damping_db": float(np.min(out["damping_db"])),
        "disk_margin_multiloop": float(np.min(out["disk_margin_multiloop"])),
    }
    per_loop = {}
    for loop in ("inner", "outer"):
        per_loop[loop] = {
            "stable": stable,
            "modulus_margin": float(np.min(out[f"{loop}_modulus_margin"])),
            "gain_margin_db": float(np.min(np.abs(out[f"{loop}_gain_margin_db"]))),
            "phase_margin_deg": float(np.min(np.abs(out[f"{loop}_phase_margin_deg"]))),
        }
    reasons = []
    misses = {}  # grid-bounded constraints missed between grid points: required / achieved (> 1)
    if stable:
        if spec.family != "none" and spec.min_outer_modulus_margin > 0:
            misses["outer_modulus"] = spec.min_outer_modulus_margin / per_loop["outer"]["modulus_margin"]
        if spec.min_inner_modulus_margin > 0:
            misses["inner_modulus"] = spec.min_inner_modulus_margin / per_loop["inner"]["modulus_margin"]
    if not stable:
        reasons.append(f"{int(np.sum(~out['stable']))} scenario tubes unstable")
    elif worst["max_real_pole"] > -spec.min_decay_rate:
        reasons.append(f"decay rate {-worst['max_real_pole']:.4g} 1/s below {spec.min_decay_rate:g}")
    if stable and spec.family != "none" and per_loop["outer"]["modulus_margin"] < spec.min_outer_modulus_margin:
        reasons.append(f"outer modulus margin {per_loop['outer']['modulus_margin']:.4g} "
                       f"below {spec.min_outer_modulus_margin:g}")
    if stable and per_loop["inner"]["modulus_margin"] < spec.min_inner_modulus_margin:
        reasons.append(f"inner modulus margin {per_loop['inner']['modulus_margin']:.4g} "
                       f"below {spec.min_inner_modulus_margin:g}")
    if stable and spec.max_rms_error is not None and worst["rms_error"] > spec.max_rms_error:
        reasons.append(f"worst rms error {worst['rms_error']:.4g} above {spec.max_rms_error:g}")
    loop = design.loop(scen.nominal, scen.tubes)
    if spec.max_sensitivity is not None:
        # on a grid 10x denser than the solver's band grid (plus its points): grid-based, not a refined peak
        wb = _band_grid(spec, scan)
        wb = np.unique(np.r_[wb, np.linspace(0.0, wb[-1], 10 * wb.size)])
        S = np.abs(loop.inner.freqresp("S", wb))
        worst["max_sensitivity_band"] = float(np.max(S))
        misses["sensitivity"] = worst["max_sensitivity_band"] / spec.max_sensitivity
        if worst["max_sensitivity_band"] > spec.max_sensitivity:
            reasons.append(f"max |S| over the band {worst['max_sensitivity_band']:.4g} above {spec.max_sensitivity:g}")
    if stable and (spec.max_noise_gain is not None or spec.max_controller_effort is not None):
        m = loop.metrics()
        worst["peak_noise_gain"] = float(np.max(m.peak_noise_gain))
        if spec.max_noise_gain is not None:
            misses["noise_gain"] = worst["peak_noise_gain"] / spec.max_noise_gain
        if spec.max_noise_gain is not None and worst["peak_noise_gain"] > spec.max_noise_gain:
            reasons.append(f"noise gain {worst['peak_noise_gain']:.4g} above {spec.max_noise_gain:g}")
        if spec.max_controller_effort is not None:
            pk, _ = model.margins.peak_gain(loop.polynomials("noise_v_q"), loop.polynomials("char"),
                                            loop._p["w_ref"])
            worst["controller_effort"] = float(np.max(pk))
            misses["controller_effort"] = worst["controller_effort"] / spec.max_controller_effort
            if worst["controller_effort"] > spec.max_controller_effort:
                reasons.append(f"controller effort {worst['controller_effort']:.4g} above "
                               f"{spec.max_controller_effort:g}")
    return {"verified": not reasons, "reason": "; ".join(reasons), "worst_case": worst, "per_loop": per_loop,
            "misses": {k: v for k, v in misses.items() if v > 1.0}}


def cotune(scenarios: ScenarioSet, spec: CotuneSpec | None = None, *, scan: model.Scan | None = None,
           start: model.Design | TrackingDesign | None = None,
           problem: CotuneProblem | None = None) -> CotuneResult:
    """Co-tune the damping loop and the tracking loop over a scenario set.

    Parameters
    ----------
    scenarios : ScenarioSet
        Scenario tubes (:func:`tuning.scenario_box`); the controller and the
        feedforward are built on ``scenarios.nominal``.
    spec : CotuneSpec, optional
    scan : model.Scan, optional
        The triangle to track (default :data:`model.PAPER_SCAN`).
    start : model.Design or model.twoloop.TrackingDesign, optional
        Inner design (or whole two-loop design) to start from (default: the
        damping-optimal robust design, :func:`tuning.tune_robust` with the
        spec's sign). A TrackingDesign of the spec's family adds its outer
        parameters as the first start.
    problem : CotuneProblem, optional
        A problem built for the same scenarios, scan and ``c_t`` and a spec
        that differs only in :data:`BOUND_FIELDS` (reused by the Pareto sweep).

    Raises
    ------
    TuningError
        No start gives a design that passes verification.
    """
    t0 = time.perf_counter()
    spec = CotuneSpec() if spec is None else spec
    scan = model.PAPER_SCAN if scan is None else scan
    if not isinstance(spec, CotuneSpec):
        raise ValueError(f"spec must be a CotuneSpec, got {type(spec).__name__}")
    if not isinstance(scenarios, ScenarioSet):
        raise ValueError(f"scenarios must be a tuning.ScenarioSet, got {type(scenarios).__name__}")
    outer0 = None
    if isinstance(start, TrackingDesign):
        if start.outer.family == spec.family and spec.family != "none":
            outer0 = np.log([start.outer.params[k] for k in ("k_i", "k_p", "rolloff_rad_s")[:spec.n_outer]])
        start = start.inner
    if start is None:
        start = tune_robust(scenarios, TuningSpec(feedback_sign=spec.feedback_sign)).design
    if not isinstance(start, model.Design):
        raise ValueError(f"start must be a model.Design or a TrackingDesign, got {type(start).__name__}")
    if problem is None:
        nlp = CotuneProblem(scenarios, spec, scan, start.c_t)
    else:
        if (not isinstance(problem, CotuneProblem) or problem.key != _key(spec) or problem.scenarios
                is not scenarios or problem.scan != scan or problem.c_t != start.c_t):
            raise ValueError("problem was built for other scenarios, scan, c_t or spec fields than "
                             f"{sorted(BOUND_FIELDS)}; build it with CotuneProblem(scenarios, spec, scan, c_t)")
        nlp = problem
    build = time.perf_counter() - t0
    if spec.tune_inner and spec.family != "none" and outer0 is None:
        # stage one: the outer loop alone on the start's inner loop (a few cheap iterations), so that
        # the joint solve starts with its outer gain already near its margins
        try:
            first = cotune(scenarios, spec.replace(tune_inner=False), scan=scan, start=start, problem=nlp)
            outer0 = np.log([first.design.outer.params[k] for k in ("k_i", "k_p", "rolloff_rad_s")[:spec.n_outer]])
        except TuningError:
            outer0 = None
    u0 = np.log([start.g, start.r_c_over_r, start.alpha])
    # starts: outer gains spread over the lower part of the box (small loop gain is feasible)
    rng = np.random.default_rng(np.random.SeedSequence(spec.seed))
    lo_ki, hi_ki = np.log(spec.k_i_bounds)
    starts = []
    for i in range(spec.n_starts):
        frac = (i + rng.random()) / spec.n_starts
        v = {"none": [], "integral": [lo_ki + frac * 0.5 * (hi_ki - lo_ki)],
             "pi": [lo_ki + frac * 0.5 * (hi_ki - lo_ki), math.log(spec.k_p_bounds[0]),
                    math.log(spec.rolloff_bounds[1])]}[spec.family]
        starts.append(np.r_[u0, v, 0.0, 0.0])
    if outer0 is not None:
        starts = [np.r_[u0, outer0, 0.0, 0.0]] + starts[:-1]
    best = None
    tried = verified_n = rounds = 0
    last = None
    for x0 in starts:
        J = np.asarray(nlp.j_fn(x0)).ravel()
        x0[nlp.i_tr] = float(np.max(J)) + 1e-3
        x0[nlp.i_td] = 1.0
        lbx, ubx = nlp.bounds(x0, spec)
        x0 = np.clip(x0, lbx, ubx)
        ts = time.perf_counter()
        ubg = nlp.ubg.copy()
        iters = 0
        for rnd in range(TIGHTEN_ROUNDS + 1):
            sol = interrupts.solve(nlp.solver, x0=x0, lbx=lbx, ubx=ubx, lbg=nlp.lbg, ubg=ubg)
            stats = nlp.solver.stats()
            iters += stats["iter_count"]
            x = np.asarray(sol["x"]).ravel()
            design = _design_of(x, spec, start.c_t)
            if not spec.tune_inner:  # exactly the start's knobs, not exp(log(.)) of them
                design = TrackingDesign(start, design.outer, design.sign)
            ver = verify(design, scenarios, spec, scan)
            miss = ver["misses"]
            if ver["verified"] or not miss or not ver["worst_case"]["stable"] or rnd == TIGHTEN_ROUNDS:
                break
            # a peak between grid points: tighten the bound by the miss and warm-start from here
            for name, ratio in miss.items():
                i = nlp.bound_names.index(name)
                ubg[nlp.margin_rows[i]] -= 2 * math.log(ratio * (1 + TIGHTEN_EXTRA))
            x0 = x
            rounds += 1
        tried += 1
        if stats["return_status"] not in SUCCESS_STATUSES and (
                spec.require_converged or stats["return_status"] != "Maximum_Iterations_Exceeded"):
            ver = dict(ver, verified=False, reason=f"IPOPT ended with {stats['return_status']}")
        entry = {"x": x, "design": design, "ver": ver, "status": stats["return_status"],
                 "iterations": iters, "seconds": time.perf_counter() - ts}
        last = entry
        if not ver["verified"]:
            continue
        verified_n += 1
        key = {"tracking": ver["worst_case"]["rms_error"], "damping": -ver["worst_case"]["damping_db"],
               "weighted": spec.weight * math.log(ver["worst_case"]["rms_error"] ** 2)
               - (1 - spec.weight) * ver["worst_case"]["damping_db"] * math.log(10) / 10}[spec.objective]
        if best is None or key < best[0]:
            best = (key, entry)
    if best is None:
        raise TuningError(f"co-tuning: no verified design from {tried} starts; the last ended with IPOPT "
                          f"status {last['status']} and failed verification: {last['ver']['reason']}",
                          status=last["status"], most_violated=last["ver"]["reason"] or None,
                          violation=math.inf)
    e = best[1]
    wc = e["ver"]["worst_case"]
    return CotuneResult(
        design=e["design"], worst_rms_error=wc["rms_error"], median_rms_error=wc["median_rms_error"],
        damping_db=wc["damping_db"], worst_case=wc, per_loop=e["ver"]["per_loop"],
        solver={"status": e["status"], "iterations": e["iterations"], "seconds": time.perf_counter() - t0,
                "build_seconds": build, "starts_tried": tried, "starts_verified": verified_n, "tightening_rounds": rounds,
                "n_tubes": nlp.n_tubes},
        spec=spec)
