"""Tuning: seeded multi-start IPOPT, verification by the model core, exchange method.

:func:`tune` picks ``g``, ``r_c/r`` and ``alpha`` (section 5 of the paper;
the paper's hand choice is g = 1.6, r_c = 40 r, alpha = 10) for one tube;
:func:`tune_robust` does it for a set of tubes, maximising the worst case
with every constraint holding on every tube.

Algorithm
---------
1. Build the NLP of :mod:`tuning.nlp` once per tube structure, nominal
   model, spec and grids (cached per process). Robust tuning starts with a
   few tubes of the set (centre and corners first,
   :meth:`PlantSet.spread_order`).
2. Start ``n_starts`` IPOPT runs, one per random chunk of the box of
   ``(ln g, ln r_c/r, ln alpha)`` (``SeedSequence(spec.seed).spawn``): the
   chunk's point that best meets the Routh-Hurwitz and grid conditions in
   the numpy model.
3. Verify every converged point with the model core
   (:func:`tuning.verify.evaluate`: exact poles and crossovers, refined
   peaks, a 10x denser grid).
4. From the best candidate down: while verification finds a grid constraint
   violated between grid points (or a peak the grid missed), or a tube the
   solver has not seen yet that violates the spec, add the offending
   frequencies / gain factors / phase shifts / tubes and re-solve from the
   candidate (exchange method; warm re-solves use a small barrier parameter
   so that they stay in the candidate's basin). Candidates at the same point
   as a refined one share its outcome; candidates distinctly worse than the
   best verified one (:data:`SKIP_MARGIN`) are reported unrefined.
5. Return the best verified design, with the spread of the local optima of
   all starts. If none verifies, raise :class:`TuningError` with the
   solver status and the most violated constraint of the best attempt.

Error policy: :class:`TuningError` subclasses ``RuntimeError`` (the spec was
valid, the problem had no verifiable solution); ``pmbc tune`` catches it and
prints it as one line with exit code 2.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from pmbc import model

from .nlp import PlantSet
from .optimise_results import OptimaSpread, SolverStats, StartOutcome, TuningError, TuningResult
# the exchange state and the driver's helpers live in optimise_state; the tests reach them here
from .optimise_state import _active_bounds, _design, _knob_dict, _score, _solver_objective, _starts, _State
from .scenarios import ScenarioSet
from .spec import TuningSpec
from .verify import ConstraintCheck, Verification, evaluate, verify, worst_case

__all__ = ["tune", "tune_robust", "TuningResult", "TuningError", "SolverStats", "StartOutcome", "OptimaSpread"]

#: Two local optima closer than this in every scaled knob are the same point.
SAME_POINT = 1e-3
#: Two local optima whose objectives differ by less than this are the same optimum (dB or ratio).
SAME_VALUE = 1e-2
#: Candidates whose verified objective trails the best verified one by more than this are
#: reported as they are, without exchange rounds (dB, damping ratio).
SKIP_MARGIN = {"damping_db": 0.5, "damping_ratio": 0.02}


# ---------------------------------------------------------------------------
# public API
# ---------------------------------------------------------------------------


def tune(tube: model.Tube, spec: TuningSpec | None = None, *,
         nominal: model.Tube | model.PhysicalParams | None = None) -> TuningResult:
    """Tune the PMBC knobs for one tube.

    Parameters
    ----------
    tube : model.Tube
        The plant (a single tube; use :func:`tune_robust` for a set).
    spec : TuningSpec, optional
        Objective and constraints (default :class:`TuningSpec()`).
    nominal : model.Tube or model.PhysicalParams, optional
        The designer's model the controller is built from (eq. 10); default
        the tube itself.

    Returns
    -------
    TuningResult

    Raises
    ------
    TuningError
        When no start yields a design that passes verification.
    """
    spec = TuningSpec() if spec is None else spec
    if not isinstance(spec, TuningSpec):
        raise ValueError(f"spec must be a TuningSpec, got {type(spec).__name__}")
    tube, nominal = model.as_tube(tube), model.as_tube(nominal)  # python-control systems at the edge
    if not isinstance(tube, model.Tube):
        raise ValueError(f"tube must be a model.Tube, got {type(tube).__name__}")
    if tube.batch_size is not None:
        raise ValueError(f"tune() takes one tube, got a batch of {tube.batch_size}; use tune_robust() for a set")
    plants = PlantSet.build(tube, _nominal_params(nominal, tube))
    return _run(plants, spec, robust=False, scenarios=None)


def tune_robust(tubes: model.Tube | ScenarioSet, spec: TuningSpec | None = None, *,
                nominal: model.Tube | model.PhysicalParams | None = None) -> TuningResult:
    """Maximise the worst-case objective over a set of tubes, every constraint on every tube.

    Parameters
    ----------
    tubes : model.Tube (batched) or ScenarioSet
        The scenario tubes (e.g. :func:`tuning.scenario_box`).
    spec : TuningSpec, optional
    nominal : model.Tube or model.PhysicalParams, optional
        The designer's model the controller is built from; default the
        scenario set's nominal tube (required for a bare batched tube).
    """
    spec = TuningSpec() if spec is None else spec
    if not isinstance(spec, TuningSpec):
        raise ValueError(f"spec must be a TuningSpec, got {type(spec).__name__}")
    scen = None
    nominal = model.as_tube(nominal)  # python-control systems at the edge
    if isinstance(tubes, ScenarioSet):
        scen = tubes.to_dict()
        if nominal is None:
            nominal = tubes.nominal
        tubes = tubes.tubes
    if not isinstance(tubes, model.Tube):
        raise ValueError(f"tubes must be a batched model.Tube or a ScenarioSet, got {type(tubes).__name__}")
    if nominal is None:
        raise ValueError("tune_robust needs nominal= (the designer's model the controller is built from)")
    plants = PlantSet.build(tubes, _nominal_params(nominal, None))
    return _run(plants, spec, robust=True, scenarios=scen)


def _nominal_params(nominal, tube) -> model.PhysicalParams:
    if nominal is None:
        return tube.params
    if isinstance(nominal, model.Tube):
        return nominal.params
    if isinstance(nominal, model.PhysicalParams):
        return nominal
    raise ValueError(f"nominal must be a model.Tube or model.PhysicalParams, got {type(nominal).__name__}")

def _run(plants: PlantSet, spec: TuningSpec, robust: bool, scenarios: dict | None) -> TuningResult:
    t_all = time.perf_counter()
    state = _State(spec, plants)
    prob, p, used = state.problem(plants, spec)
    U0 = _starts(prob, plants, state, spec)
    T0 = prob.initial_t(U0, plants, state.active)
    sols = [prob.solve(x0, p, used, spec.log_bounds) for x0 in prob.start_x(U0, T0, plants, state.active, p)]
    ev = evaluate([_design(s.u, spec) for s in sols], plants, spec, extra_z=state.exchanged_z)
    vers = [verify(ev, i, spec, _solver_objective(s, spec), state.active) for i, s in enumerate(sols)]
    final: list[dict[str, Any]] = [
        {"sol": s, "ver": v, "iterations": s.iterations, "seconds": s.seconds, "refined": False,
         "evaluations": s.evaluations}
        for s, v in zip(sols, vers)
    ]
    order = sorted((i for i, s in enumerate(sols) if s.success), key=lambda i: -_score(vers[i]))
    best: int | None = None
    refined: list[int] = []
    for i in order:
        twin = next((j for j in refined if np.max(np.abs(sols[j].u - sols[i].u)) < SAME_POINT), None)
        if twin is not None:
            final[i] = dict(final[twin], iterations=final[i]["iterations"], seconds=final[i]["seconds"],
                            evaluations=final[i]["evaluations"])
            continue
        if best is not None and _score(final[i]["ver"]) < _score(final[best]["ver"]) - SKIP_MARGIN[spec.objective]:
            continue  # a distinctly worse local optimum: exchange rounds would only lower it further
        _refine(final[i], state, plants, spec)
        refined.append(i)
        v = final[i]["ver"]
        if v.verified and (best is None or _score(v) > _score(final[best]["ver"])):
            best = i
    starts = tuple(
        StartOutcome(
            index=i, start=_knob_dict(U0[i]), final=_knob_dict(f["sol"].u), status=f["sol"].status,
            converged=f["sol"].success, iterations=f["iterations"], seconds=f["seconds"],
            objective_solver=_solver_objective(f["sol"], spec), objective=f["ver"].objective,
            verified=f["ver"].verified, refined=f["refined"], reason=f["ver"].reason,
        )
        for i, f in enumerate(final)
    )
    if best is None:
        raise _failure(final, starts, spec)
    fb = final[best]
    sol, ver = fb["sol"], fb["ver"]
    ev_best = evaluate([_design(sol.u, spec)], plants, spec, extra_z=state.exchanged_z)
    nz, nk, nth = state.sizes()
    stats = SolverStats(
        status=sol.status, iterations=fb["iterations"], seconds=time.perf_counter() - t_all,
        build_seconds=state.build_seconds,
        starts_tried=len(sols), starts_converged=sum(s.converged for s in starts),
        starts_verified=sum(s.verified for s in starts), exchange_rounds=state.rounds,
        grid_points=nz, gain_points=nk, phase_points=nth, tubes_seen=len(state.active),
        evaluations=sum(f["evaluations"] for f in final),
    )
    return TuningResult(
        design=_design(sol.u, spec),
        objective=spec.objective,
        objective_value=ver.objective,
        objective_solver=_solver_objective(sol, spec),
        constraints=ver.checks,
        verified=True,
        verification=ver,
        worst_case=worst_case(ev_best, 0),
        solver=stats,
        starts=starts,
        spread=_spread(starts),
        active_bounds=_active_bounds(sol.u, spec),
        n_tubes=plants.n,
        robust=robust,
        scenarios=scenarios,
        spec=spec,
    )


def _refine(entry: dict, state: _State, plants: PlantSet, spec: TuningSpec) -> None:
    """Exchange rounds for one candidate, updating ``entry`` in place."""
    sol, ver = entry["sol"], entry["ver"]
    entry["refined"] = True
    rounds = 0
    while not ver.verified and ver.exchange and rounds < spec.max_exchange_rounds:
        if not state.add(ver.exchange):
            break
        rounds += 1
        state.rounds += 1
        prob, p, used = state.problem(plants, spec)
        t0 = sol.t
        if spec.objective == "damping_db":
            t0 = max(t0, float(prob.initial_t(sol.u[None, :], plants, state.active, state.extra["z"])[0]))
        sol = prob.solve(prob.start_x(sol.u, [t0], plants, state.active, p)[0], p, used, spec.log_bounds,
                         warm=True)
        entry["iterations"] += sol.iterations
        entry["seconds"] += sol.seconds
        entry["evaluations"] += sol.evaluations
        ev = evaluate([_design(sol.u, spec)], plants, spec, extra_z=state.exchanged_z)
        ver = verify(ev, 0, spec, _solver_objective(sol, spec), state.active)
        if not sol.success:
            ver = Verification(False, ver.stable, ver.checks, ver.objective, ver.objective_solver,
                               ver.objective_gap, f"IPOPT ended with {sol.status} after an exchange round",
                               ver.dense_points, {})
            break
    entry["sol"], entry["ver"] = sol, ver


def _spread(starts: tuple) -> OptimaSpread:
    vals = sorted((s.objective for s in starts if s.converged and math.isfinite(s.objective)), reverse=True)
    if not vals:
        return OptimaSpread((), math.nan, math.nan, math.nan, 0, 0)
    distinct = [vals[0]]
    for v in vals[1:]:
        if abs(v - distinct[-1]) > SAME_VALUE:
            distinct.append(v)
    best = max(s.objective for s in starts if s.verified) if any(s.verified for s in starts) else vals[0]
    at_best = sum(1 for s in starts if s.verified and abs(s.objective - best) <= SAME_VALUE)
    return OptimaSpread(tuple(vals), best, vals[-1], vals[0] - vals[-1], len(distinct), at_best)


def _failure(final: list, starts: tuple, spec: TuningSpec) -> TuningError:
    """The error for a run without a verified design: report its least-violating attempt."""
    i = min(range(len(final)), key=lambda j: (final[j]["ver"].worst_violation, not final[j]["sol"].success))
    sol, ver = final[i]["sol"], final[i]["ver"]
    mv = ver.most_violated
    if not ver.stable:
        name, viol = "stability", math.inf
        detail = f"closed loop unstable ({ver.reason})"
    elif mv is not None:
        name, viol = mv.name, -mv.relative_slack
        detail = (f"{mv.name} = {mv.value:.4g} {_unit(mv)}against {mv.sense} {mv.bound:.4g} "
                  f"(short by {abs(mv.slack):.3g} {_unit(mv)}on tube {mv.tube})")
    else:
        name, viol = "objective", 0.0
        detail = f"none, but the result could not be verified ({ver.reason or 'IPOPT did not converge'})"
    msg = (f"no verified design from {len(final)} starts: the best attempt (start {i}) ended with IPOPT "
           f"status {sol.status}; most violated constraint: {detail}. Relax the spec or widen the bounds.")
    return TuningError(msg, status=sol.status, most_violated=name, violation=viol, attempts=starts)


def _unit(c: ConstraintCheck) -> str:
    return f"{c.unit} " if c.unit else ""
