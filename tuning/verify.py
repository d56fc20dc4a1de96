"""Verification of tuned designs with the model core (never with the solver's formulas alone).

The solver sees the constraints on finite grids and through Routh-Hurwitz
conditions; this module re-derives every figure the way the rest of pmbc does,
from :meth:`model.ClosedLoop.metrics` (exact closed-loop poles, exact gain
and phase crossovers, refined peaks), plus a frequency grid ``dense_factor``
times denser than the solver's:

- stability and decay rate from the closed-loop poles;
- modulus, gain and phase margins, controller effort and roll-off;
- the objective: the damping in dB is the *smaller* of the model's refined
  value and the dense-grid value, so a peak hidden between grid points can
  only make the verified figure worse, never better.

A violated grid constraint yields the offending frequencies (gain factors,
phase shifts) for the exchange method of :mod:`tuning.optimise`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields

import numpy as np

from pmbc import model
from pmbc.model import json_safe
from pmbc.model.poly import polyval_rows, stack

from .nlp import PlantSet
from .spec import TuningSpec, dense_grid

__all__ = ["Evaluation", "ConstraintCheck", "Verification", "evaluate", "verify", "constraint_checks",
           "objective_value", "worst_case", "VERIFY_RTOL"]

#: Relative tolerance of a verified bound (float noise of the refined peaks).
VERIFY_RTOL = 1e-7
#: Local maxima of the dense-grid responses kept for the exchange method.
N_LOCAL = 4
#: With a violated grid constraint, local maxima this close to its bound (relative, or dB for
#: the damping) are exchanged too: at a minimax optimum several peaks are active, and adding
#: only the worst one makes the next solve move the others.
NEAR, NEAR_DB = 1e-3, 0.01


def _local_maxima(F: np.ndarray, z: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` largest local maxima of each row of ``F`` (ends included): ``(z, F)``, NaN-padded."""
    F = np.where(np.isfinite(F), F, -np.inf)
    is_max = np.ones(F.shape, bool)
    is_max[:, 1:] &= F[:, 1:] >= F[:, :-1]
    is_max[:, :-1] &= F[:, :-1] >= F[:, 1:]
    score = np.where(is_max, F, -np.inf)
    idx = np.argsort(-score, axis=1)[:, :k]
    val = np.take_along_axis(score, idx, axis=1)
    ok = np.isfinite(val)
    return np.where(ok, z[idx], np.nan), np.where(ok, val, np.nan)


def _rep_tube(tubes: model.Tube, n_designs: int) -> model.Tube:
    """The tube batch repeated for every design (design-major, tube-minor)."""
    n_t = tubes.batch_size or 1
    p = tubes.params

    def rep(v):
        return np.tile(np.broadcast_to(np.asarray(v, float), (n_t,)), n_designs)

    return model.Tube(model.PhysicalParams(k=rep(p.k), k0=rep(p.k0), m=rep(p.m), r=rep(p.r)),
                      piston_pole=None if tubes.piston_pole is None else rep(tubes.piston_pole),
                      displacement_gain=rep(tubes.displacement_gain))


def _design_arrays(designs: Sequence[model.Design]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    for d in designs:
        if not isinstance(d, model.Design):
            raise ValueError(f"designs must be model.Design objects, got {type(d).__name__}")
        if d.integrator:
            raise ValueError("tuning handles the paper's eq. (10) controller; Design.integrator must be False")
    return (np.array([d.g for d in designs]), np.array([d.r_c_over_r for d in designs]),
            np.array([d.alpha for d in designs]))


@dataclass(frozen=True)
class Evaluation:
    """Model-core figures of ``n_d`` designs on ``n_t`` tubes; arrays ``(n_d, n_t)``.

    ``hf_gain`` is per design ``(n_d,)`` (the controller does not depend on
    the tube). Frequencies are normalised by the nominal resonance (``z``).
    Figures of an unstable loop are NaN, as in :class:`model.LoopMetrics`.
    ``local_*`` hold the :data:`N_LOCAL` largest local maxima of ``|T_d|``
    (as damping dB), of ``|S|`` (as ``1/|S|``) and of ``|K S|`` on the dense
    grid, ``(n_d, n_t, N_LOCAL)``: the exchange method adds every one that
    violates or nearly meets its bound at once.
    """

    stable: np.ndarray
    decay_rate: np.ndarray
    damping_db: np.ndarray
    damping_db_model: np.ndarray
    damping_db_dense: np.ndarray
    damping_ratio: np.ndarray
    gain_margin: np.ndarray
    gain_margin_db: np.ndarray
    phase_margin_deg: np.ndarray
    modulus_margin: np.ndarray
    disk_margin: np.ndarray
    delay_margin_s: np.ndarray
    dc_gain_change_db: np.ndarray
    controller_effort: np.ndarray
    hf_gain: np.ndarray
    peak_z: np.ndarray
    s_peak_z: np.ndarray
    ks_peak_z: np.ndarray
    local_peak_z: np.ndarray
    local_peak_db: np.ndarray
    local_s_z: np.ndarray
    local_s_mm: np.ndarray
    local_ks_z: np.ndarray
    local_ks: np.ndarray
    dense_points: int

    def design(self, i: int) -> dict:
        """Figures of design ``i`` as ``{name: (n_t,) array}``."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "dense_points"}
        return {k: (v[i] if np.ndim(v) else v) for k, v in out.items()}


def evaluate(designs: Sequence[model.Design], plants: PlantSet, spec: TuningSpec,
             extra_z: Sequence[float] = ()) -> Evaluation:
    """Evaluate designs on every tube of ``plants`` with the model core, in one batch.

    Parameters
    ----------
    designs : sequence of model.Design
    plants : PlantSet
        Tubes and the nominal model the controllers are built from.
    spec : TuningSpec
        Feedback sign, roll-off frequency and the dense grid.
    extra_z : sequence of float
        Normalised frequencies added to the dense grid (the exchange points).
    """
    g, rcr, alpha = _design_arrays(designs)
    n_d, n_t = g.size, plants.n
    nom = plants.nominal
    K = model.controller_chain(nom.k, nom.k0, nom.m, nom.r, g, rcr, alpha, spec.c_t)["K"]
    NK, DK = stack(K.num, n_d), stack(K.den, n_d)
    rep = np.repeat(np.arange(n_d), n_t)
    Krep = model.Rational.of([NK[rep, j] for j in range(NK.shape[1])], [DK[rep, j] for j in range(DK.shape[1])])
    loop = model.ClosedLoop(_rep_tube(plants.tubes, n_d), Krep, sign=spec.feedback_sign)
    m = loop.metrics()
    w0 = plants.w0

    def shape(v):
        return np.asarray(v, float).reshape(n_d, n_t)

    stable = np.asarray(m.stable, bool).reshape(n_d, n_t)
    # S and K S peaks with their frequencies (metrics() gives the values, not where they are)
    S, KS = loop.transfer("S"), loop.transfer("KS")
    N = n_d * n_t
    w_ref = np.broadcast_to(np.asarray(loop.tube.resonance_rad_s, float), (N,)).copy()
    (s_pk, s_w), (ks_pk, ks_w) = model.peak_gains([stack(S.num, N), stack(KS.num, N)], stack(S.den, N),
                                                  w_ref, poles=loop.poles)
    # dense grid (and the exchange points) for every grid constraint
    z = np.unique(np.r_[dense_grid(spec), np.asarray(extra_z, float)])
    w = z * w0
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        h = loop.freqresps(("d", "S", "KS"), w)
        Td, Sd, KSd = (np.abs(h[k]) for k in ("d", "S", "KS"))
        open_peak = np.tile(plants.open_peak, n_d)
        dense_db = 20 * np.log10(open_peak / np.max(Td, axis=1))
        i_td = np.argmax(Td, axis=1)
        mm_dense = 1.0 / np.max(Sd, axis=1)
        eff_dense = np.max(KSd, axis=1)
    # the all-frequency ratio: what the NLP's epigraph bounds and the dense grid below measures
    # (LoopMetrics.damping_db is now the resonance-band figure, model.damping)
    model_db = np.asarray(m.peak_gain_change_db, float)
    # the peak's location: where the worse of the two estimates sits
    peak_z = np.where(dense_db < model_db, z[i_td], np.asarray(m.peak_closed_hz, float) * 2 * np.pi / w0)
    nan = ~stable.ravel()
    with np.errstate(invalid="ignore"):
        damping = np.fmin(model_db, dense_db)
        mm = np.fmin(np.asarray(m.margins.modulus_margin, float), mm_dense)
        eff = np.fmax(np.asarray(m.controller_effort, float), eff_dense)
    damping[nan], mm[nan], eff[nan] = np.nan, np.nan, np.nan
    # where the larger of the refined and the dense-grid estimate of each peak sits
    s_z = np.where(s_pk >= np.max(Sd, axis=1), s_w, w[np.argmax(Sd, axis=1)]) / w0
    ks_z = np.where(ks_pk >= eff_dense, ks_w, w[np.argmax(KSd, axis=1)]) / w0
    with np.errstate(divide="ignore", invalid="ignore"):
        lp_z, lp_v = _local_maxima(Td / open_peak[:, None], z, N_LOCAL)
        ls_z, ls_v = _local_maxima(Sd, z, N_LOCAL)
        lk_z, lk_v = _local_maxima(KSd, z, N_LOCAL)
        lp_db, ls_mm = -20 * np.log10(lp_v), 1.0 / ls_v
    # roll-off: |K(j w_hf)| per design
    s_hf = 1j * spec.hf_factor * w0
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        hf = np.abs(polyval_rows(NK, np.full((n_d, 1), s_hf)) / polyval_rows(DK, np.full((n_d, 1), s_hf)))[:, 0]
    return Evaluation(
        stable=stable,
        decay_rate=-shape(m.max_real_pole),
        damping_db=shape(damping),
        damping_db_model=shape(model_db),
        damping_db_dense=shape(np.where(nan, np.nan, dense_db)),
        damping_ratio=np.where(stable, shape(m.damping_ratio), np.nan),
        gain_margin=shape(m.margins.gain_margin),
        gain_margin_db=shape(m.margins.gain_margin_db),
        phase_margin_deg=shape(m.margins.phase_margin_deg),
        modulus_margin=shape(mm),
        disk_margin=shape(m.margins.disk_margin),
        delay_margin_s=shape(m.margins.delay_margin_s),
        dc_gain_change_db=shape(m.dc_gain_change_db),
        controller_effort=shape(eff),
        hf_gain=hf,
        peak_z=shape(peak_z),
        s_peak_z=shape(s_z),
        ks_peak_z=shape(ks_z),
        local_peak_z=lp_z.reshape(n_d, n_t, -1),
        local_peak_db=lp_db.reshape(n_d, n_t, -1),
        local_s_z=ls_z.reshape(n_d, n_t, -1),
        local_s_mm=ls_mm.reshape(n_d, n_t, -1),
        local_ks_z=lk_z.reshape(n_d, n_t, -1),
        local_ks=lk_v.reshape(n_d, n_t, -1),
        dense_points=int(z.size),
    )


@dataclass(frozen=True)
class ConstraintCheck:
    """One constraint of the spec, evaluated by the model core (worst case over the tubes).

    ``slack`` is ``value - bound`` for ``>=`` and ``bound - value`` for
    ``<=``; ``relative_slack`` divides it by ``|bound|`` (or 1 for a zero
    bound). ``tube`` is the index of the worst tube.
    """

    name: str
    sense: str
    bound: float
    value: float
    slack: float
    relative_slack: float
    satisfied: bool
    tube: int
    unit: str = ""

    def to_dict(self) -> dict:
        """The check (name, value, bound, slack, verdict) as a JSON-safe dict.

        Returns
        -------
        dict
            One entry per field (numpy values as plain numbers and lists, NaN/inf as strings).
        """
        return json_safe({f.name: getattr(self, f.name) for f in fields(self)})


def _check(name: str, sense: str, bound: float, values: np.ndarray, unit: str = "") -> ConstraintCheck:
    v = np.asarray(values, float)
    bad = np.isnan(v)
    if sense == ">=":
        filled = np.where(bad, -np.inf, v)
        j = int(np.argmin(filled))
        slack = float(filled[j] - bound)
    else:
        filled = np.where(bad, np.inf, v)
        j = int(np.argmax(filled))
        slack = float(bound - filled[j])
    scale = abs(bound) if bound != 0 else 1.0
    rel = slack / scale
    value = float(filled[j])
    # an infinite margin (no crossover at all) meets any bound; NaN (unstable) meets none
    ok = rel >= -VERIFY_RTOL if math.isfinite(value) else slack > 0
    return ConstraintCheck(name, sense, float(bound), value, slack, rel, bool(ok), j, unit)


def constraint_checks(ev: Evaluation, i: int, spec: TuningSpec) -> tuple[ConstraintCheck, ...]:
    """Every constraint of ``spec`` for design ``i`` of ``ev`` (worst tube each)."""
    checks = [_check("decay_rate", ">=", spec.min_decay_rate,
                     np.where(ev.stable[i], ev.decay_rate[i], np.nan), "1/s")]
    if spec.min_modulus_margin > 0:
        checks.append(_check("modulus_margin", ">=", spec.min_modulus_margin, ev.modulus_margin[i]))
    if spec.min_gain_margin_db > 0:
        checks.append(_check("gain_margin_db", ">=", spec.min_gain_margin_db, np.abs(ev.gain_margin_db[i]), "dB"))
    if spec.min_phase_margin_deg > 0:
        checks.append(_check("phase_margin_deg", ">=", spec.min_phase_margin_deg,
                             np.abs(ev.phase_margin_deg[i]), "deg"))
    if spec.max_controller_effort is not None:
        checks.append(_check("controller_effort", "<=", spec.max_controller_effort, ev.controller_effort[i], "C/V"))
    if spec.max_hf_gain is not None:
        checks.append(_check("hf_gain", "<=", spec.max_hf_gain, np.atleast_1d(ev.hf_gain[i]), "C/V"))
    return tuple(checks)


@dataclass(frozen=True)
class Verification:
    """Outcome of verifying one design against a spec on a set of tubes.

    Attributes
    ----------
    verified : every tube stable, every constraint met, objective confirmed.
    stable : every tube's closed loop is stable (from its poles).
    checks : the spec's constraints, worst tube each.
    objective : verified objective (worst-case damping dB or damping ratio).
    objective_solver : the solver's own value (grid / Routh based), or None.
    objective_gap : ``objective_solver - objective`` (positive: the solver
        was optimistic), or None.
    reason : why verification failed ("" when verified).
    dense_points : size of the dense verification grid.
    exchange : points to add to the solver's grids, ``{"z", "k", "theta"}``.
    """

    verified: bool
    stable: bool
    checks: tuple
    objective: float
    objective_solver: float | None
    objective_gap: float | None
    reason: str
    dense_points: int
    exchange: dict = field(default_factory=dict, repr=False)

    @property
    def most_violated(self) -> ConstraintCheck | None:
        """The check with the most negative relative slack (None if all hold)."""
        bad = [c for c in self.checks if not c.satisfied]
        return min(bad, key=lambda c: c.relative_slack) if bad else None

    @property
    def worst_violation(self) -> float:
        """Largest relative violation over the checks (0 when all hold, inf if unstable)."""
        if not self.stable:
            return math.inf
        return max([0.0] + [-c.relative_slack for c in self.checks if not c.satisfied])

    def to_dict(self) -> dict:
        """The verification as a JSON-safe dict (verdict, every check, the most violated one).

        Returns
        -------
        dict
        """
        mv = self.most_violated
        return json_safe({
            "verified": self.verified,
            "stable": self.stable,
            "objective": self.objective,
            "objective_solver": self.objective_solver,
            "objective_gap": self.objective_gap,
            "reason": self.reason,
            "dense_points": self.dense_points,
            "most_violated": None if mv is None else mv.name,
            "checks": [c.to_dict() for c in self.checks],
        })


def objective_value(ev: Evaluation, i: int, spec: TuningSpec) -> float:
    """Verified objective of design ``i``: worst case over the tubes (NaN if any tube is unstable).

    Parameters
    ----------
    ev : Evaluation
        Exact figures of the designs on the tubes (:func:`evaluate`).
    i : int
        Index of the design in ``ev``.
    spec : TuningSpec
        Chooses the objective (``damping_db`` or ``damping_ratio``).

    Returns
    -------
    float
        The least value over the tubes, NaN when a tube's closed loop is unstable.
    """
    v = ev.damping_db[i] if spec.objective == "damping_db" else ev.damping_ratio[i]
    return float(np.min(v)) if np.all(ev.stable[i]) else math.nan


def verify(ev: Evaluation, i: int, spec: TuningSpec, solver_objective: float | None = None,
           active=None) -> Verification:
    """Verify design ``i`` of ``ev`` against ``spec`` on every tube of ``ev``.

    Parameters
    ----------
    ev : Evaluation
    i : int
        The design.
    spec : TuningSpec
    solver_objective : float, optional
        The solver's own objective value, to detect peaks between grid points.
    active : sequence of int, optional
        Tubes the solver saw (default all). A violation on an active tube
        proposes grid points (frequencies, gain factors, phase shifts); one on
        another tube proposes that tube (scenario exchange).
    """
    n_t = ev.stable.shape[1]
    act = np.zeros(n_t, bool)
    act[np.arange(n_t) if active is None else np.asarray(active, int)] = True
    checks = constraint_checks(ev, i, spec)
    stable = bool(np.all(ev.stable[i]))
    obj = objective_value(ev, i, spec)
    gap = None if solver_objective is None or not math.isfinite(obj) else float(solver_objective - obj)
    exchange: dict[str, list] = {"z": [], "k": [], "theta": [], "tubes": []}
    severity = np.where(ev.stable[i], 0.0, np.inf)  # per tube, relative violation
    reasons = []
    if not stable:
        reasons.append(f"closed loop unstable on {int(np.sum(~ev.stable[i]))} of {n_t} tubes")
    per_tube = {
        "decay_rate": (ev.decay_rate[i], ">="),
        "modulus_margin": (ev.modulus_margin[i], ">="),
        "gain_margin_db": (np.abs(ev.gain_margin_db[i]), ">="),
        "phase_margin_deg": (np.abs(ev.phase_margin_deg[i]), ">="),
        "controller_effort": (ev.controller_effort[i], "<="),
    }
    for c in checks:
        if c.satisfied:
            continue
        reasons.append(f"{c.name} = {c.value:.6g} violates {c.sense} {c.bound:.6g} (tube {c.tube})")
        if c.name not in per_tube:
            continue
        v, sense = per_tube[c.name]
        with np.errstate(invalid="ignore"):
            rel = (c.bound - v if sense == ">=" else v - c.bound) / (abs(c.bound) or 1.0)
        viol = np.nan_to_num(rel, nan=np.inf) > VERIFY_RTOL
        severity = np.maximum(severity, np.where(viol, np.nan_to_num(rel, nan=np.inf), 0.0))
        here = viol & act
        if c.name == "modulus_margin":
            exchange["z"] += _violating(ev.s_peak_z[i], here)
            near = ev.local_s_mm[i] < c.bound * (1.0 + NEAR)
            exchange["z"] += _violating(ev.local_s_z[i], here[:, None] & near)
        elif c.name == "controller_effort":
            exchange["z"] += _violating(ev.ks_peak_z[i], here)
            near = ev.local_ks[i] > c.bound * (1.0 - NEAR)
            exchange["z"] += _violating(ev.local_ks_z[i], here[:, None] & near)
        elif c.name == "gain_margin_db":
            exchange["k"] += _violating(ev.gain_margin[i], here)
        elif c.name == "phase_margin_deg":
            exchange["theta"] += [math.radians(abs(x)) for x in _violating(ev.phase_margin_deg[i], here)]
    if gap is not None:
        tol = spec.objective_tol_db if spec.objective == "damping_db" else 1e-6
        values = ev.damping_db[i] if spec.objective == "damping_db" else ev.damping_ratio[i]
        low = values < solver_objective - tol
        severity = np.maximum(severity, np.where(low, (solver_objective - values) / max(abs(obj), 1e-12), 0.0))
        if np.any(low & act):
            if spec.objective == "damping_db":
                reasons.append(f"solver damping {solver_objective:.6g} dB exceeds the verified {obj:.6g} dB "
                               f"by {gap:.3g} dB (a peak between grid points)")
                exchange["z"] += _violating(ev.peak_z[i], low & act)
                near = ev.local_peak_db[i] < solver_objective + NEAR_DB
                exchange["z"] += _violating(ev.local_peak_z[i], (low & act)[:, None] & near)
            else:
                reasons.append(f"solver damping ratio {solver_objective:.6g} differs from the poles' {obj:.6g}")
        if np.any(low & ~act):
            reasons.append(f"{int(np.sum(low & ~act))} tubes not yet seen by the solver have a worse objective")
    new = np.flatnonzero((severity > 0) & ~act)
    exchange["tubes"] = [int(j) for j in new[np.argsort(-severity[new], kind="stable")]]
    verified = stable and not reasons
    return Verification(verified, stable, checks, obj, solver_objective, gap, "; ".join(reasons),
                        ev.dense_points, {k: v for k, v in exchange.items() if v})


def _violating(values: np.ndarray, mask: np.ndarray) -> list[float]:
    v = np.asarray(values, float)[np.asarray(mask, bool)]
    return [float(x) for x in v if np.isfinite(x) and x > 0]


def worst_case(ev: Evaluation, i: int) -> dict:
    """Worst figure of design ``i`` over the tubes (single tube: its figures).

    Margins, damping and decay rate: the smallest (margins by magnitude);
    effort and DC gain change: the largest. NaN wherever a tube is unstable.
    """
    d = ev.design(i)
    stable = np.asarray(d["stable"], bool)
    all_stable = bool(np.all(stable))

    def lo(v):
        return float(np.min(v)) if all_stable else math.nan

    def hi(v):
        return float(np.max(v)) if all_stable else math.nan

    return {
        "stable": all_stable,
        "n_unstable": int(np.sum(~stable)),
        "decay_rate": float(np.min(d["decay_rate"])),
        "damping_db": lo(d["damping_db"]),
        "damping_ratio": lo(d["damping_ratio"]),
        "gain_margin_db": lo(np.abs(d["gain_margin_db"])),
        "phase_margin_deg": lo(np.abs(d["phase_margin_deg"])),
        "modulus_margin": lo(d["modulus_margin"]),
        "disk_margin": lo(d["disk_margin"]),
        "delay_margin_s": lo(d["delay_margin_s"]),
        "dc_gain_change_db": hi(d["dc_gain_change_db"]),
        "controller_effort": hi(d["controller_effort"]),
        "hf_gain": float(d["hf_gain"]),
    }
