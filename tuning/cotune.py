"""Co-tuning of the damping loop and the tracking loop (model.twoloop) with CasADi/IPOPT.

Decision vector ``x = (ln g, ln r_c/r, ln alpha, ln k_i [, ln k_p, ln w_r], t_r, t_d)``:

- ``t_r`` is the epigraph of the worst-case (over the scenario tubes) squared
  rms tracking error of the shaped triangle in periodic steady state,
  ``ln J_j <= t_r`` with, by Parseval (as :func:`model.tracking_metrics`),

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
from dataclasses import dataclass, fields

import casadi as ca
import numpy as np

from pmbc import model
from pmbc.model import json_safe
from pmbc.model._checks import check_choice, check_int, check_real
from pmbc.model.poly import peval_jw, pscale_s, pshift, routh_column
from pmbc.model.twoloop import FAMILIES, OuterLoop, TrackingDesign, outer_polys, tracking_samples, two_loop_polys

from . import formulas as fm
from .nlp import SUCCESS_STATUSES
from .optimise import TuningError, tune_robust
from .scenarios import ScenarioSet
from .spec import TuningSpec, check_range

__all__ = ["CotuneSpec", "CotuneResult", "CotuneProblem", "cotune", "verify", "COTUNE_OBJECTIVES"]

#: Spec fields that only set bounds of the decision variables or drive the starts: a
#: :class:`CotuneProblem` built for one spec serves every spec that differs only in these.
BOUND_FIELDS = frozenset({"max_rms_error", "min_damping_db", "tune_inner", "require_converged", "k_i_bounds", "k_p_bounds",
                          "rolloff_bounds", "g_bounds", "r_c_over_r_bounds", "alpha_bounds", "n_starts",
                          "seed"})

#: Objectives of :class:`CotuneSpec`.
COTUNE_OBJECTIVES = ("tracking", "weighted", "damping")
#: Relative tightening of the bounds inside the NLP (verification checks the untightened ones).
BACKOFF = 1e-3
#: Weight of the epigraph variable the objective does not name (ln|.|^2 units).
TIE_WEIGHT = 1e-4
#: Band (normalised frequency) where the margin peaks crowd; extra grid points there.
BAND = (0.5, 2.0)
#: Tightening rounds after a verification that misses a grid-bounded constraint between grid
#: points, and the extra relative tightening (on top of the observed miss) of each.
TIGHTEN_ROUNDS, TIGHTEN_EXTRA = 3, 2e-3


@dataclass(frozen=True)
class CotuneSpec:
    """What the co-tuning optimises and which constraints every design must meet.

    Parameters
    ----------
    objective : {"tracking", "weighted", "damping"}
        See the module notes.
    family : {"integral", "pi", "none"}
        Outer controller family (:data:`model.twoloop.FAMILIES`); ``none`` tunes
        the damping loop alone for tracking (feedforward only).
    weight : float
        ``w`` of the weighted objective, in (0, 1).
    max_rms_error : float or None
        Worst-case rms error bound (relative to the amplitude), required by
        ``damping``, optional otherwise.
    min_damping_db : float or None
        Worst-case inner-loop damping bound (dB), optional (the other
        epsilon-constraint of :mod:`tuning.pareto`).
    tune_inner : bool
        Optimise ``(g, r_c/r, alpha)`` too (True) or keep the start's inner design.
    min_outer_modulus_margin, min_inner_modulus_margin : float
        ``1/max|S|`` of each loop broken with the other closed, in [0, 1).
    min_decay_rate : float
        Every pole of both loops closed left of ``-min_decay_rate`` (1/s), >= 0.
    max_noise_gain : float or None
        ``max |n_d -> q|`` (charge per unit tip-sensor noise) on the grid.
    max_controller_effort : float or None
        ``max |n_v -> q|`` (C/V, the inner loop's ``|K S|``) on the grid.
    max_sensitivity : float or None
        Tracking-aware damping loop: ``max |S(jw)| <= max_sensitivity`` of the
        damping loop (``S = 1/(1 + L)``, ``L = -sign K G_v``) from DC to
        ``sensitivity_band_hz`` (default 400 Hz: the tenth harmonic of the 40 Hz
        scan), on the band grid plus every scan harmonic below it.
    sensitivity_band_hz : float
        Upper edge of that band, Hz, > 0.
    feedback_sign : {+1, -1}
        Inner sign (``q = u + sign K v2``).
    k_i_bounds, k_p_bounds, rolloff_bounds : (float, float)
        Search box of the outer parameters (``k_i`` 1/s per unit gain, ``w_r`` rad/s).
    g_bounds, r_c_over_r_bounds, alpha_bounds : (float, float)
        Search box of the inner knobs (as :class:`TuningSpec`).
    grid_min, grid_max, grid_points : float, float, int
        Log grid of the margin and damping constraints, normalised by the resonance.
    band_points : int
        Extra log-spaced points over :data:`BAND` (0.5-2 x resonance).
    n_starts, seed, max_iter : int
    require_converged : bool
        Accept only IPOPT-converged points (default). False also accepts a
        verified point at the iteration limit (its status says so): for flat
        problems such as the tracking end of the damping loop alone, whose
        optimum runs to the bound of small ``g``.
    """

    objective: str = "tracking"
    family: str = "integral"
    weight: float = 0.5
    max_rms_error: float | None = None
    min_damping_db: float | None = None
    tune_inner: bool = True
    min_outer_modulus_margin: float = 0.5
    min_inner_modulus_margin: float = 0.35
    min_decay_rate: float = 0.1
    max_noise_gain: float | None = None
    max_controller_effort: float | None = None
    max_sensitivity: float | None = None
    sensitivity_band_hz: float = 400.0
    feedback_sign: int = 1
    k_i_bounds: tuple = (1.0, 1e5)
    k_p_bounds: tuple = (1e-4, 10.0)
    rolloff_bounds: tuple = (10.0, 1e5)
    g_bounds: tuple = (0.1, 20.0)
    r_c_over_r_bounds: tuple = (1.0, 1e4)
    alpha_bounds: tuple = (1.0, 1e4)
    grid_min: float = 1e-3
    grid_max: float = 1e2
    grid_points: int = 30
    band_points: int = 30
    n_starts: int = 3
    seed: int = 0
    max_iter: int = 300
    require_converged: bool = True

    def __post_init__(self):
        s = object.__setattr__
        check_choice("objective", self.objective, COTUNE_OBJECTIVES)
        check_choice("family", self.family, tuple(f for f in FAMILIES))
        s(self, "weight", check_real("weight", self.weight, lo=0.0, hi=1.0, hi_open=True))
        if self.max_rms_error is not None:
            s(self, "max_rms_error", check_real("max_rms_error", self.max_rms_error, lo=0.0))
        if self.min_damping_db is not None:
            s(self, "min_damping_db", check_real("min_damping_db", self.min_damping_db, lo=0.0))
        if self.objective == "damping" and self.max_rms_error is None:
            raise ValueError("objective 'damping' needs max_rms_error (the tracking bound), got None")
        if not isinstance(self.require_converged, bool):
            raise ValueError(f"require_converged must be True or False, got {self.require_converged!r}")
        if not isinstance(self.tune_inner, bool):
            raise ValueError(f"tune_inner must be True or False, got {self.tune_inner!r}")
        if self.family == "none" and not self.tune_inner:
            raise ValueError("family 'none' with tune_inner=False leaves nothing to tune")
        for name in ("min_outer_modulus_margin", "min_inner_modulus_margin"):
            s(self, name, check_real(name, getattr(self, name), lo=0.0, lo_open=False, hi=1.0, hi_open=True))
        s(self, "min_decay_rate", check_real("min_decay_rate", self.min_decay_rate, lo=0.0, lo_open=False))
        s(self, "sensitivity_band_hz", check_real("sensitivity_band_hz", self.sensitivity_band_hz, lo=0.0))
        for name in ("max_noise_gain", "max_controller_effort", "max_sensitivity"):
            if getattr(self, name) is not None:
                s(self, name, check_real(name, getattr(self, name), lo=0.0))
        if isinstance(self.feedback_sign, (bool, np.bool_)):
            raise ValueError(f"feedback_sign must be +1 or -1, got the boolean {self.feedback_sign!r}")
        s(self, "feedback_sign", int(check_choice("feedback_sign", self.feedback_sign, (1, -1))))
        for name in ("k_i_bounds", "k_p_bounds", "rolloff_bounds", "g_bounds", "r_c_over_r_bounds",
                     "alpha_bounds"):
            s(self, name, check_range(name, getattr(self, name)))
        s(self, "grid_min", check_real("grid_min", self.grid_min, lo=0.0))
        s(self, "grid_max", check_real("grid_max", self.grid_max, lo=self.grid_min))
        s(self, "grid_points", check_int("grid_points", self.grid_points, lo=2, hi=10_000))
        s(self, "band_points", check_int("band_points", self.band_points, lo=0, hi=10_000))
        s(self, "n_starts", check_int("n_starts", self.n_starts, lo=1, hi=100))
        s(self, "seed", check_int("seed", self.seed, lo=0))
        s(self, "max_iter", check_int("max_iter", self.max_iter, lo=1))

    @property
    def n_outer(self) -> int:
        """Number of outer-loop variables of the family."""
        return {"none": 0, "integral": 1, "pi": 3}[self.family]

    def replace(self, **changes) -> CotuneSpec:
        """A copy with some fields changed (validated again)."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d.update(changes)
        return CotuneSpec(**d)

    def to_dict(self) -> dict:
        """JSON-safe dict of every field."""
        return json_safe({f.name: getattr(self, f.name) for f in fields(self)})


@dataclass(frozen=True)
class CotuneResult:
    """A co-tuned, verified two-loop design.

    Attributes
    ----------
    design : model.twoloop.TrackingDesign
    worst_rms_error : float
        Verified worst-case rms error over the scenario tubes (relative).
    median_rms_error : float
        Median over the scenario tubes.
    damping_db : float
        Verified worst-case inner-loop damping over the scenario tubes (dB).
    worst_case : dict
        Worst over the tubes of every verified figure (margins of both loops,
        decay rate, noise gain, disk margin), with ``stable`` for all tubes.
    per_loop : dict
        ``{"inner": {...}, "outer": {...}}`` with ``stable``, ``modulus_margin``,
        ``gain_margin_db``, ``phase_margin_deg`` (worst over the tubes).
    solver : dict
        status, iterations, seconds, starts tried/verified.
    spec : CotuneSpec
    """

    design: TrackingDesign
    worst_rms_error: float
    median_rms_error: float
    damping_db: float
    worst_case: dict
    per_loop: dict
    solver: dict
    spec: CotuneSpec

    def design_entry(self) -> dict:
        """The ``tuning.json`` entry of a two-loop design (issue 13's contract).

        ``structure: "tracking"``, the inner design fields, ``sign``, ``outer: {family,
        params, num, den}``, ``feedforward: "nominal_inverse"``, ``loops: {inner, outer}``
        each ``{stable, modulus_margin, gain_margin_db, phase_margin_deg}`` (worst over
        the scenario tubes) and ``worst_case``.
        """
        return json_safe({**self.design.to_dict(), "loops": self.per_loop, "worst_case": self.worst_case})

    def to_dict(self) -> dict:
        """JSON-safe summary: design, figures, per-loop margins, solver statistics, spec."""
        return json_safe({"design": self.design.to_dict(), "worst_rms_error": self.worst_rms_error,
                          "median_rms_error": self.median_rms_error, "damping_db": self.damping_db,
                          "worst_case": self.worst_case, "per_loop": self.per_loop, "solver": self.solver,
                          "spec": self.spec.to_dict()})


def _outer_from(v, family: str):
    """``(k_i, k_p, w_r)`` any-scalar from the log variables."""
    exp = ca.exp if isinstance(v[0], (ca.SX, ca.MX)) else np.exp
    if family == "none":
        return 0.0, 0.0, 1.0
    if family == "integral":
        return exp(v[0]), 0.0, 1.0
    return exp(v[0]), exp(v[1]), exp(v[2])


def _z(p, w0):
    return pscale_s(list(p), w0)


def _abs2(p, w):
    re, im = peval_jw(p, w)
    return re * re + im * im


class CotuneProblem:
    """The problem for one scenario set, nominal tube, scan and spec (built once per call).

    Small SX functions (one tube's polynomials, its tracking error over the
    harmonics, one tube at one frequency, its Routh column) are mapped over
    tubes and frequencies in an MX graph. The MX graph is not expanded: with
    a limited-memory Hessian (a handful of variables) IPOPT needs only
    first derivatives, which the mapped SX pieces give fast, while expanding
    to one SX graph costs more to build than it saves per iteration
    (measured: 7.4 s build and 15 s in all against 1.2 s and 8.2 s).
    """

    def __init__(self, scen: ScenarioSet, spec: CotuneSpec, scan: model.Scan, c_t: float):
        self.scenarios, self.c_t = scen, float(c_t)
        self.key = _key(spec)
        nominal = scen.nominal
        tubes = scen.tubes
        self.spec, self.scan = spec, scan
        nom = nominal.params
        w0 = float(np.sqrt(nom.k / nom.m))
        self.w0 = w0
        n_o = spec.n_outer
        n_t = tubes.batch_size or 1
        tf = model.tube_tf(tubes)
        rows = [np.atleast_2d(model.poly.stack(p, n_t)) for p in (tf.den, tf.num_v, tf.num_d)]
        sizes = [r.shape[1] for r in rows]
        peak = np.broadcast_to(np.asarray(model.plant.g_dq_peak(tubes)[0], float), (n_t,))
        # plant parameter columns: D, Nv, Nd in z = s / w0, then ln P^2
        zrows = [np.stack([r[:, i] * w0 ** (r.shape[1] - 1 - i) for i in range(r.shape[1])], axis=1)
                 for r in rows]
        plant = np.concatenate(zrows + [2 * np.log(peak)[:, None]], axis=1).T
        tf_nom = model.tube_tf(nominal)
        zk = scan.harmonic_rad_s / w0
        a = model.triangle_harmonics(scan) / scan.amplitude
        z = np.unique(np.r_[np.geomspace(spec.grid_min, spec.grid_max, spec.grid_points),
                            np.geomspace(*BAND, spec.band_points)])
        sg = float(spec.feedback_sign)

        x = ca.SX.sym("x", 3 + n_o + 2)
        pc = ca.SX.sym("plant", sum(sizes) + 1)
        u, v = x[:3], x[3:3 + n_o]
        NK, DK = fm.controller_polys([u[0], u[1], u[2]], nom, c_t)
        k_i, k_p, w_r = _outer_from([v[j] for j in range(n_o)] or [None], spec.family)
        Nc, Dc = outer_polys(spec.family, k_i, k_p, w_r)
        NK, DK, Nc, Dc = (_z(p, w0) for p in (NK, DK, Nc, Dc))
        Dn, Nvn, Ndn = (_z(p, w0) for p in (tf_nom.den, tf_nom.num_v, tf_nom.num_d))
        char_i_nom = two_loop_polys(Dn, Nvn, Ndn, NK, DK, [0.0], [1.0], sg)["char_i"]
        Tn_num = _mul(Ndn, DK)
        # the nominal inner loop at the harmonics: the feedforward's model (depends on x only)
        tn = [_ratio_jw(Tn_num, char_i_nom, w) for w in zk]
        tn_fn = ca.Function("tn", [x], [ca.vertcat(*[r for r, _ in tn], *[i for _, i in tn])])
        c = [pc[i] for i in range(sum(sizes))]
        D, Nv, Nd = c[:sizes[0]], c[sizes[0]:sizes[0] + sizes[1]], c[sizes[0] + sizes[1]:]
        P = two_loop_polys(D, Nv, Nd, NK, DK, Nc, Dc, sg)
        lead = P["char"][0]
        # one tube: the polynomials every constraint needs, normalised by char's leading coefficient
        names = ["Td", "DDK", "char_i", "char", "L_outer_den", "L_inner_den", "noise_d_q", "noise_v_q"]
        polys = [_mul(Nd, DK), _mul(D, DK)] + [P[k] for k in names[2:]]
        polys = [[q / lead for q in p] for p in polys]
        plen = [len(p) for p in polys]
        tube_fn = ca.Function("tube", [x, pc], [ca.vertcat(*[ca.vertcat(*p) for p in polys])])
        cs = ca.SX.sym("coef", sum(plen))
        Q, i = {}, 0
        for name, m in zip(names, plen):
            Q[name] = [cs[i + j] for j in range(m)]
            i += m
        # squared rms error of one tube: sum over the harmonics (module notes)
        tnr = ca.SX.sym("tnr", zk.size)
        tni = ca.SX.sym("tni", zk.size)
        J = 0.0
        for k, w in enumerate(zk):
            tr, ti = _ratio_jw(Q["Td"], Q["char_i"], w)
            e2 = ((tr - tnr[k]) ** 2 + (ti - tni[k]) ** 2) / (tnr[k] ** 2 + tni[k] ** 2)
            so2 = _abs2(Q["L_outer_den"], w) / _abs2(Q["char"], w)
            J = J + 0.5 * a[k] ** 2 * e2 * so2
        J_fn = ca.Function("J", [cs, ca.vertcat(tnr, tni)], [ca.log(J)])
        # one tube at one grid frequency: damping epigraph and the bounded gains
        zz = ca.SX.sym("z")
        lp2 = ca.SX.sym("lp2")
        q2 = _abs2(Q["char"], zz)
        terms = [ca.log(_abs2(Q["Td"], zz) / _abs2(Q["char_i"], zz)) - lp2]
        bounds = []
        self.bound_names = []
        for name, on, b, sense in (
                ("outer_modulus", spec.min_outer_modulus_margin > 0 and spec.family != "none",
                 spec.min_outer_modulus_margin, "margin"),
                ("inner_modulus", spec.min_inner_modulus_margin > 0, spec.min_inner_modulus_margin, "margin"),
                ("noise_gain", spec.max_noise_gain is not None and spec.family != "none", spec.max_noise_gain,
                 "gain"),
                ("controller_effort", spec.max_controller_effort is not None, spec.max_controller_effort,
                 "gain")):
            if not on:
                continue
            poly = {"outer_modulus": "L_outer_den", "inner_modulus": "L_inner_den", "noise_gain": "noise_d_q",
                    "controller_effort": "noise_v_q"}[name]
            self.bound_names.append(name)
            terms.append(ca.log(_abs2(Q[poly], zz) / q2))
            bounds.append(-2 * math.log(b * (1 + BACKOFF)) if sense == "margin" else 2 * math.log(b * (1 - BACKOFF)))
        f_fn = ca.Function("f", [cs, lp2, zz], [ca.vertcat(*terms)])
        sigma = (spec.min_decay_rate * (1 + BACKOFF) + 1e-7 * w0) / w0
        st_fn = ca.Function("st", [cs], [ca.vertcat(*routh_column(pshift(Q["char"], sigma))[1:])])
        # DC: the damping term only (an integrator makes |S_o(0)| = 0, whose log is not finite)
        d0_fn = ca.Function("d0", [cs, lp2], [ca.substitute(terms[0], zz, ca.SX(0.0))])
        # tracking-aware damping loop: |S| = |D DK / char_i| of the damping loop over the scan band
        zb = _band_grid(spec, scan) / w0
        sb_fn = ca.Function("sb", [cs, zz], [ca.log(_abs2(Q["DDK"], zz) / _abs2(Q["char_i"], zz))])

        X = ca.MX.sym("x", x.shape[0])
        t_r, t_d = X[3 + n_o], X[4 + n_o]
        Pm = ca.DM(plant)
        nz = z.size
        C = tube_fn.map(n_t)(ca.repmat(X, 1, n_t), Pm)  # (n_coef, n_t)
        TN = tn_fn(X)
        LP = ca.DM(plant[-1:, :])
        g_r = J_fn.map(n_t)(C, ca.repmat(TN, 1, n_t)) - t_r
        Crep = ca.horzcat(*[ca.repmat(C[:, j], 1, nz) for j in range(n_t)])
        F = f_fn.map(n_t * nz)(Crep, ca.DM(np.repeat(plant[-1:, :], nz, axis=1)), ca.DM(np.tile(z, n_t)).T)
        g_d = ca.horzcat(d0_fn.map(n_t)(C, LP), F[0, :]) - t_d
        groups = [(ca.vec(g_r), -np.inf, 0.0), (ca.vec(g_d), -np.inf, 0.0)]
        self.margin_rows = []
        for i, b in enumerate(bounds):
            # bounds sit in ubg, so that a tightening round needs no rebuild
            groups.append((ca.vec(F[1 + i, :]), -np.inf, b))
        if spec.max_sensitivity is not None:
            Cb = ca.horzcat(*[ca.repmat(C[:, j], 1, zb.size) for j in range(n_t)])
            sb = sb_fn.map(n_t * zb.size)(Cb, ca.DM(np.tile(zb, n_t)).T)
            groups.append((ca.vec(sb), -np.inf, 2 * math.log(spec.max_sensitivity * (1 - BACKOFF))))
        groups.append((ca.vec(st_fn.map(n_t)(C)), 0.0, np.inf))
        g = ca.vertcat(*[e for e, _, _ in groups])
        self.lbg = np.concatenate([np.full(e.shape[0], lo) for e, lo, _ in groups])
        self.ubg = np.concatenate([np.full(e.shape[0], hi) for e, _, hi in groups])
        first = n_t + n_t * (nz + 1)  # rows of g_r and g_d come first
        self.margin_rows = [slice(first + i * n_t * nz, first + (i + 1) * n_t * nz) for i in range(len(bounds))]
        if spec.max_sensitivity is not None:
            self.bound_names.append("sensitivity")
            end = first + len(bounds) * n_t * nz
            self.margin_rows.append(slice(end, end + n_t * zb.size))
        # the other epigraph variable gets a tiny weight: otherwise it is free above its constraints
        # (a non-unique optimum on which IPOPT's quasi-Newton steps wander)
        if spec.objective == "tracking":
            f = t_r + TIE_WEIGHT * t_d
        elif spec.objective == "weighted":
            f = spec.weight * t_r + (1 - spec.weight) * t_d
        else:
            f = t_d + TIE_WEIGHT * t_r
        self.n_x = x.shape[0]
        self.i_tr, self.i_td = 3 + n_o, 4 + n_o
        self.n_tubes = n_t
        self.j_fn = ca.Function("Jall", [X], [g_r + t_r])
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.max_iter": spec.max_iter,
                "ipopt.tol": 1e-8, "ipopt.acceptable_tol": 1e-6, "expand": False,
                "ipopt.acceptable_iter": 10, "ipopt.acceptable_obj_change_tol": 1e-7,
                "ipopt.hessian_approximation": "limited-memory"}
        self.solver = ca.nlpsol("cotune", "ipopt", {"x": X, "f": f, "g": g}, opts)

    def bounds(self, x0: np.ndarray, spec: CotuneSpec) -> tuple[np.ndarray, np.ndarray]:
        """Box of ``x`` for ``spec`` (whose bound-only fields may differ from the build's)."""
        lo, hi = np.full(self.n_x, -np.inf), np.full(self.n_x, np.inf)
        inner = (spec.g_bounds, spec.r_c_over_r_bounds, spec.alpha_bounds)
        for i, b in enumerate(inner):
            lo[i], hi[i] = (math.log(b[0]), math.log(b[1])) if spec.tune_inner else (x0[i], x0[i])
        outer = {"none": (), "integral": (spec.k_i_bounds,),
                 "pi": (spec.k_i_bounds, spec.k_p_bounds, spec.rolloff_bounds)}[spec.family]
        for i, b in enumerate(outer):
            lo[3 + i], hi[3 + i] = math.log(b[0]), math.log(b[1])
        if spec.max_rms_error is not None:
            hi[self.i_tr] = 2 * math.log(spec.max_rms_error * (1 - BACKOFF))
        if spec.min_damping_db is not None:
            hi[self.i_td] = -spec.min_damping_db * (1 + BACKOFF) * math.log(10.0) / 10.0
        return lo, hi


def _band_grid(spec: CotuneSpec, scan: model.Scan) -> np.ndarray:
    """Frequencies (rad/s) of the band constraint on ``|S|``: a log fill from 1 % of the band edge
    and every scan harmonic below the edge (DC has ``|S(0)|`` of the same kind, included)."""
    edge = 2 * np.pi * spec.sensitivity_band_hz
    h = scan.harmonic_rad_s
    return np.unique(np.r_[0.0, np.geomspace(0.01 * edge, edge, 20), h[h <= edge]])


def _key(spec: CotuneSpec) -> tuple:
    return tuple((f.name, getattr(spec, f.name)) for f in fields(spec) if f.name not in BOUND_FIELDS)


def _mul(p, q):
    return model.poly.pmul(list(p), list(q))


def _ratio_jw(num, den, w):
    """Real and imaginary parts of ``num(jw)/den(jw)`` in real arithmetic."""
    nr, ni = peval_jw(num, w)
    dr, di = peval_jw(den, w)
    q = dr * dr + di * di
    return (nr * dr + ni * di) / q, (ni * dr - nr * di) / q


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

    Returns a dict with ``verified`` (bool), ``reason`` (str, '' when verified),
    the worst-case figures and the per-loop summary.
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
            sol = nlp.solver(x0=x0, lbx=lbx, ubx=ubx, lbg=nlp.lbg, ubg=ubg)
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
