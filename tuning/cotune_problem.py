"""The CasADi NLP of co-tuning: both loops, every scenario tube, built once per spec and scan.

:class:`CotuneProblem` is solved by :func:`tuning.cotune.cotune`; the helpers
below evaluate polynomials at ``jw`` in real arithmetic, over any scalar.
"""

from __future__ import annotations

import math
from dataclasses import fields

import casadi as ca
import numpy as np

from pmbc import model
from pmbc.model.poly import peval_jw, pscale_s, pshift, routh_column
from pmbc.model.twoloop import outer_polys, two_loop_polys

from . import formulas as fm
from .cotune_spec import BACKOFF, BAND, BOUND_FIELDS, TIE_WEIGHT, CotuneSpec
from .scenarios import ScenarioSet

__all__ = ["CotuneProblem"]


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
