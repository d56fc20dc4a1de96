"""The CasADi NLP of a tuning problem: built once, solved many times.

Decision vector ``x = (ln g, ln r_c/r, ln alpha, t, y...)``:

- ``objective = "damping_db"``: ``t`` is the epigraph variable
  ``ln max |T_d / G_dq,peak|^2`` over the grid and the active tubes,
  minimised (the worst-case damping is ``-10 t / ln 10`` dB);
- ``objective = "damping_ratio"``: ``t = phi`` with every closed-loop pole
  of every active tube in the sector of damping ratio ``sin(phi)``, maximised.

``x`` also holds the factor variables of :mod:`tuning.formulas` (see
:class:`Problem`).

Constraint groups (:attr:`Problem.groups` names the rows), all built from
:mod:`tuning.formulas`, rows ordered tube-major:

``peak``      ``ln|T_d|^2 - ln P^2 - t <= 0`` on the frequency grid (epigraph)
``modulus``   ``ln|S|^2 + ln m^2 <= 0``                on the grid (|S| <= 1/m)
``effort``    ``ln|K S|^2 - ln E^2 <= 0``               on the grid
``hf_gain``   ``ln|K(j w_hf)|^2 - ln K_max^2 <= 0``
``char``      ``char = prod(factors(y_char))``           (real quadratic factors per tube)
``decay``     every factor of ``char`` has its roots left of ``-sigma``
``sector``    ``b_i^2 - 4 sin(phi)^2 c_i >= 0``           (damping-ratio objective)
``gain``      Routh column of ``A - k B > 0``            on the gain grid
``phase``     ``A - e^{j theta} B = prod(z - r_k)``, Re r_k <= 0, on the phase grid

Parameters, so that the solver is built once per (tube structure, nominal
model, spec, base grids) and reused by every start and every exchange round:

- the tubes' coefficients sit in ``Problem.n_slots`` *tube slots*
  (scenario exchange: robust tuning starts from a few tubes and adds the
  violating ones);
- exchange frequencies, gains and phases sit in a few *grid slots*;
- unused slots get infinite bounds.

Every bound is tightened by :data:`BACKOFF` (relative), so that a solution
accepted within IPOPT's tolerances still meets the untightened bound that
verification checks. The grid-bound rows (``peak``, ``modulus``, ``effort``,
``hf_gain``) are written once, :func:`bounded_terms`, and evaluated over
CasADi (the NLP), over numpy (:meth:`Problem.groups_numpy`, held to the NLP
to 1e-12 by the tests) and over numpy without the backoff
(:meth:`Problem.screen`).

Construction: small SX functions (one tube's polynomials, one frequency
point, one Routh column or factorisation) are mapped over slots inside an
MX graph, which keeps building fast for many tubes and lets CasADi
differentiate each piece exactly; problems with few tube slots are then
expanded into one SX graph, faster per iteration. CasADi objects never leave this process: workers that tune in
parallel must rebuild (the cache is per process; DESIGN.md, "CasADi in
parallel code").
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from dataclasses import dataclass, field, fields

import casadi as ca
import numpy as np

from pmbc import model
from pmbc.model.plant import g_dq_peak
from pmbc.model.poly import pshift, roots_rows, routh_column, stack

from . import formulas as fm
from .spec import TuningSpec

__all__ = ["PlantSet", "Problem", "SolveOutcome", "get_problem", "gain_grid", "phase_grid",
           "BACKOFF", "SUCCESS_STATUSES", "bounded_terms"]

#: Relative tightening of every bound inside the NLP.
BACKOFF = 1e-5
#: IPOPT statuses that count as a converged local optimum.
SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
#: Parameter slots for exchange points (frequencies, gains, phases).
Z_SLOTS, K_SLOTS, THETA_SLOTS = 16, 2, 2
#: Initial barrier parameter of warm re-solves (IPOPT's default is 0.1).
WARM_MU_INIT = 1e-4
#: Problems with at most this many tube slots are expanded to one SX graph.
EXPAND_MAX_SLOTS = 8
#: Upper bound of phi (damping-ratio objective): damping ratio 0.999.
PHI_MAX = math.asin(0.999)
_CACHE_SIZE = 16
_cache: OrderedDict = OrderedDict()


@dataclass(frozen=True, eq=False)
class PlantSet:
    """The tube (or scenario tubes) a design is tuned for, as numeric coefficients.

    Attributes
    ----------
    tubes : model.Tube
        One tube or a batch (scenario set), the plants the loop acts on.
    nominal : model.PhysicalParams
        The designer's model from which the controller is built (scalar).
    D, Nv, Nd : ndarray (n, deg + 1)
        Common denominator, sensor-voltage and displacement numerators per tube
        (:func:`model.tube_tf`).
    open_peak : ndarray (n,)
        ``max |G_dq|`` per tube (closed form, :func:`model.plant.g_dq_peak`).
    w0 : float
        Frequency scale (rad/s): the nominal model's bending resonance.
    """

    tubes: model.Tube
    nominal: model.PhysicalParams
    D: np.ndarray
    Nv: np.ndarray
    Nd: np.ndarray
    open_peak: np.ndarray
    w0: float
    features: np.ndarray = field(repr=False)

    @classmethod
    def build(cls, tubes: model.Tube, nominal: model.PhysicalParams) -> PlantSet:
        if not isinstance(tubes, model.Tube):
            raise ValueError(f"tubes must be a model.Tube (single or batched), got {type(tubes).__name__}")
        if not isinstance(nominal, model.PhysicalParams):
            raise ValueError(f"nominal must be model.PhysicalParams, got {type(nominal).__name__}")
        if any(np.ndim(getattr(nominal, f)) for f in ("k", "k0", "m", "r")):
            raise ValueError("nominal must be a single tube model (scalar parameters), not a batch")
        n = tubes.batch_size or 1
        tf = model.tube_tf(tubes)
        D, Nv, Nd = (np.atleast_2d(stack(p, n)) for p in (tf.den, tf.num_v, tf.num_d))
        # the model core's closed form, the same figure LoopMetrics.damping_db divides by
        peak = np.broadcast_to(np.asarray(g_dq_peak(tubes)[0], float), (n,)).copy()
        if not np.all(np.isfinite(peak)):
            raise ValueError("a tube of the set has an undamped resonance (infinite open-loop peak)")
        w0 = float(np.sqrt(nominal.k / nominal.m))
        p = tubes.params
        cols = [p.k, p.k0, p.m, p.r, tubes.displacement_gain]
        if tubes.piston_pole is not None:
            cols.append(tubes.piston_pole)
        features = np.log(np.stack([np.broadcast_to(np.asarray(c, float), (n,)) for c in cols], axis=1))
        return cls(tubes, nominal, D, Nv, Nd, peak, w0, features)

    @property
    def n(self) -> int:
        return self.D.shape[0]

    @property
    def sizes(self) -> tuple[int, int, int]:
        return self.D.shape[1], self.Nv.shape[1], self.Nd.shape[1]

    def spread_order(self) -> np.ndarray:
        """Tube indices in farthest-point order: the most central first, then ever farther ones.

        For a box of scenarios this lists the centre and then the vertices,
        the usual worst cases, before the interior points.
        """
        # whitened (Mahalanobis) coordinates: one gain factor moves five log-parameters
        # together and must not outweigh the resonance or the piston pole
        F = self.features - self.features.mean(axis=0)
        if F.shape[0] > 1:
            _, sv, Vt = np.linalg.svd(F, full_matrices=False)
            keep = sv > 1e-9 * max(sv[0], 1e-300)
            F = F @ Vt[keep].T / sv[keep] * np.sqrt(F.shape[0])
        order = [int(np.argmin(np.sum(F * F, axis=1)))]
        dist = np.sum((F - F[order[0]]) ** 2, axis=1)
        for _ in range(self.n - 1):
            j = int(np.argmax(dist))
            order.append(j)
            dist = np.minimum(dist, np.sum((F - F[j]) ** 2, axis=1))
            dist[order] = -1.0
        return np.array(order)


@dataclass(frozen=True)
class SolveOutcome:
    """One IPOPT run: final point, status and cost (``evaluations``: constraint-function calls)."""

    x: np.ndarray
    status: str
    success: bool
    iterations: int
    seconds: float
    objective: float
    evaluations: int = 0

    @property
    def u(self) -> np.ndarray:
        return self.x[:3]

    @property
    def t(self) -> float:
        return float(self.x[3])


#: Spec fields a cached :class:`Problem` never reads: they are passed to each
#: :meth:`Problem.solve` (the knob box) or used only by the driver in
#: :mod:`tuning.optimise` (starts, exchange rounds, verification grids).
PER_SOLVE_FIELDS = frozenset({
    "g_bounds", "r_c_over_r_bounds", "alpha_bounds", "n_starts", "seed", "max_exchange_rounds",
    "objective_tol_db", "grid_min", "grid_max", "grid_points", "band_points", "dense_factor",
})


def _nlp_key(spec: TuningSpec) -> tuple:
    """Cache key: every spec field except :data:`PER_SOLVE_FIELDS`.

    Listing what is *left out* (rather than what is put in) means a field
    added to :class:`TuningSpec` later is part of the key until someone
    shows the cached problem does not read it.
    """
    return tuple((f.name, getattr(spec, f.name)) for f in fields(spec) if f.name not in PER_SOLVE_FIELDS)


def get_problem(plants: PlantSet, spec: TuningSpec, z: np.ndarray, k: np.ndarray,
                theta: np.ndarray, n_tube_slots: int = 1) -> Problem:
    """The cached :class:`Problem` for this tube structure, nominal model, spec and grids."""
    nom = plants.nominal
    key = (plants.sizes, (nom.k, nom.k0, nom.m, nom.r), _nlp_key(spec), int(n_tube_slots),
           tuple(np.asarray(z, float)), tuple(np.asarray(k, float)), tuple(np.asarray(theta, float)))
    prob = _cache.get(key)
    if prob is None:
        prob = Problem(plants, spec, z, k, theta, n_tube_slots)
        _cache[key] = prob
        while len(_cache) > _CACHE_SIZE:
            _cache.popitem(last=False)
    else:
        _cache.move_to_end(key)
    return prob


def gain_grid(spec: TuningSpec) -> np.ndarray:
    """Initial gain factors of the gain-margin family: ``1/GM`` and ``GM`` (tightened)."""
    if spec.min_gain_margin_db <= 0:
        return np.zeros(0)
    gm = spec.min_gain_margin * (1.0 + BACKOFF)
    return np.array([1.0 / gm, gm])


def phase_grid(spec: TuningSpec) -> np.ndarray:
    """Initial phase shift (rad) of the phase-margin family: ``PM`` (tightened).

    A crossover with a smaller phase margin makes ``A - e^{j PM} B`` unstable
    unless a second crossover in between undoes it; verification catches
    that case and adds its phase (exchange).
    """
    if spec.min_phase_margin_deg <= 0:
        return np.zeros(0)
    return np.array([math.radians(spec.min_phase_margin_deg) * (1.0 + BACKOFF)])


def bounded_terms(spec: TuningSpec, ft, hf, lnP2, t, backoff: float) -> OrderedDict:
    """The grid-bound constraint rows, each ``<= 0``, over any scalar (numpy or CasADi).

    One formula for the NLP (``backoff = BACKOFF``, bounds tightened), the
    numpy mirror :meth:`Problem.groups_numpy` and the start-point screen
    (``backoff = 0``, the bounds verification checks).

    Parameters
    ----------
    spec : TuningSpec
    ft : tuple
        ``(ln|T_d|^2, ln|S|^2, ln|K S|^2)`` from :func:`tuning.formulas.frequency_terms`.
    hf : scalar or callable
        ``ln|K(j w_hf)|^2`` (:func:`tuning.formulas.hf_gain_term`); a callable is
        called only when the roll-off bound is set.
    lnP2, t : scalar or None
        ``ln`` of the squared open-loop peak and the epigraph variable; None
        leaves out the ``peak`` row (the screen has no objective).
    backoff : float
        Relative tightening of every bound.

    Returns
    -------
    OrderedDict
        ``{group: rows}`` for the groups the spec switches on, in NLP order.
    """
    out: OrderedDict = OrderedDict()
    if spec.objective == "damping_db" and lnP2 is not None:
        out["peak"] = ft[0] - lnP2 - t
    if spec.min_modulus_margin > 0:  # |S| <= 1/m
        out["modulus"] = ft[1] + 2.0 * math.log(spec.min_modulus_margin * (1.0 + backoff))
    if spec.max_controller_effort is not None:
        out["effort"] = ft[2] - 2.0 * math.log(spec.max_controller_effort * (1.0 - backoff))
    if spec.max_hf_gain is not None:
        out["hf_gain"] = (hf() if callable(hf) else hf) - 2.0 * math.log(spec.max_hf_gain * (1.0 - backoff))
    return out


def _over(polys, par):
    """Coefficients ``(n_x, n_tube)`` times a parameter axis ``(n_par,)`` -> ``(n_x, n_tube, n_par)``."""
    out = [[np.asarray(c)[..., None] * np.ones_like(par) for c in q] for q in polys]
    return (fm.ZLoop(*out) if isinstance(polys, fm.ZLoop) else out), par


def _stack_last(coeffs, shape) -> np.ndarray:
    return np.stack([np.broadcast_to(c, shape) for c in coeffs], axis=-1)


class Problem:
    """The NLP for one tube structure, nominal model, spec and base grids, with IPOPT attached.

    Parameters
    ----------
    plants : PlantSet
        Supplies the structure (polynomial sizes), the nominal model and
        ``w0``; its coefficients enter only through :meth:`params`.
    spec : TuningSpec
    z : ndarray
        Normalised frequency grid (``w / w0``), DC included by the caller.
    k, theta : ndarray
        Gain factors and phase shifts (rad) of the margin families.
    n_tube_slots : int
        How many tubes the NLP holds at once.

    Notes
    -----
    ``x = (u, t, y_char, y_phase)``: the factor variables of the
    characteristic polynomial of every tube slot ``(n, S)`` and the complex roots of the phase family for every
    (slot, phase) ``(2n, S n_theta)``, each block column-major with the tube
    slot outermost.
    """

    def __init__(self, plants: PlantSet, spec: TuningSpec, z, k, theta, n_tube_slots: int = 1):
        t_start = time.perf_counter()
        self.spec = spec
        self.nominal = plants.nominal
        self.w0 = plants.w0
        self.sizes = plants.sizes
        self.n_slots = int(n_tube_slots)
        self.z = np.asarray(z, float)
        self.k = np.asarray(k, float)
        self.theta = np.asarray(theta, float)
        self.use_gain = spec.min_gain_margin_db > 0
        self.use_phase = spec.min_phase_margin_deg > 0
        self.n_zs = Z_SLOTS
        self.n_ks = K_SLOTS if self.use_gain else 0
        self.n_ts = THETA_SLOTS if self.use_phase else 0
        self.sigma_z = (spec.min_decay_rate * (1.0 + BACKOFF) + 1e-7 * self.w0) / self.w0
        self.w_hf = spec.hf_factor * self.w0
        self._build()
        self.build_seconds = time.perf_counter() - t_start

    # ------------------------------------------------------------ structure
    @property
    def n_plant(self) -> int:
        """Parameters per tube slot: D, Nv, Nd coefficients and ``ln P^2``."""
        return sum(self.sizes) + 1

    @property
    def n_z_all(self) -> int:
        return self.z.size + self.n_zs

    @property
    def n_k_all(self) -> int:
        return self.k.size + self.n_ks

    @property
    def n_t_all(self) -> int:
        return self.theta.size + self.n_ts

    def _split_plant(self, col):
        nD, nV, nN = self.sizes
        c = [col[i] for i in range(self.n_plant)]
        return c[:nD], c[nD:nD + nV], c[nD + nV:nD + nV + nN], c[-1]

    def _layout(self) -> OrderedDict:
        n, S = self.degree, self.n_slots
        blocks = [("y_char", n, S),
                  ("y_phase", 2 * n, S * self.n_t_all if self.use_phase else 0)]
        out = OrderedDict()
        i = 4
        for name, rows, cols in blocks:
            out[name] = (slice(i, i + rows * cols), rows, cols)
            i += rows * cols
        self.n_x = i
        return out

    def _build(self):
        spec = self.spec
        S = self.n_slots
        # one tube: knobs and plant coefficients -> the four z-polynomials (the any-scalar formulas, in SX)
        xs = ca.SX.sym("x", 4)
        pc = ca.SX.sym("plant", self.n_plant)
        D, Nv, Nd, _ = self._split_plant(pc)
        NK, DK = fm.controller_polys([xs[0], xs[1], xs[2]], self.nominal, spec.c_t)
        polys = fm.loop_polys(NK, DK, D, Nv, Nd, spec.feedback_sign, self.w0)
        psizes = [len(q) for q in polys]
        n = self.degree = psizes[0] - 1
        self.layout = self._layout()
        tube_fn = ca.Function("tube", [xs, pc], [ca.vertcat(*[ca.vertcat(*q) for q in polys])])

        a = ca.SX.sym("a", sum(psizes))
        q = ca.SX.sym("q")
        y1 = ca.SX.sym("y", n)
        y2 = ca.SX.sym("y", 2 * n)
        A_, B_, char_, Td_, KS_ = [], [], [], [], []
        i = 0
        for lst, size in zip((A_, B_, char_, Td_, KS_), psizes):
            lst += [a[i + m] for m in range(size)]
            i += size
        Y1 = [y1[m] for m in range(n)]
        Y2 = [y2[m] for m in range(2 * n)]
        vc = ca.vertcat
        freq_fn = ca.Function("freq", [a, q], [vc(*fm.frequency_terms(char_, A_, Td_, KS_, q))])
        hf_fn = ca.Function("hf", [xs], [fm.hf_gain_term(NK, DK, self.w_hf)])
        char_fn = ca.Function("char", [a, y1], [vc(*fm.factor_residual(char_, Y1))])
        decay_fn = ca.Function("decay", [y1, q], [vc(*fm.decay_terms(Y1, q, n))])
        sector_fn = ca.Function("sector", [y1, q], [vc(*fm.sector_terms(Y1, q, n))]) if n // 2 else None
        gain_fn = ca.Function("gain", [a, q], [vc(*fm.gain_routh(A_, B_, q))])
        phase_fn = ca.Function("phase", [a, y2, q], [vc(*fm.complex_factor_residual(*fm.phase_poly(A_, B_, q), Y2))])

        # the NLP: an MX graph of these pieces mapped over slots
        x = ca.MX.sym("x", self.n_x)
        t = x[3]
        plant = ca.MX.sym("plants", self.n_plant, S)
        zs = ca.MX.sym("z_slot", self.n_zs)
        ks = ca.MX.sym("k_slot", self.n_ks)
        ts = ca.MX.sym("theta_slot", self.n_ts)
        p = ca.vertcat(ca.vec(plant), zs, ks, ts)
        P = tube_fn.map(S)(ca.repmat(x[:4], 1, S), plant)  # (n_poly, S)
        lp2 = plant[self.n_plant - 1, :]

        def per_param(M, n_par):
            """Columns of ``M`` (one per tube slot) repeated for each of ``n_par`` parameters."""
            return ca.horzcat(*[ca.repmat(M[:, j], 1, n_par) for j in range(S)])

        def block(name):
            sl, rows, cols = self.layout[name]
            return ca.reshape(x[sl], rows, cols)

        z_row = ca.horzcat(ca.DM(self.z).T, zs.T)
        freq = freq_fn.map(S * self.n_z_all)(per_param(P, self.n_z_all), ca.repmat(z_row, 1, S))
        lp2_rep = per_param(lp2, self.n_z_all)
        groups: list = []  # (name, expr, sense, slot kind, rows per parameter)
        ft = (freq[0, :], freq[1, :], freq[2, :])
        for name, expr in bounded_terms(spec, ft, lambda: hf_fn(x[:4]), lp2_rep, t, BACKOFF).items():
            groups.append((name, ca.vec(expr) if name != "hf_gain" else expr, "<=", "z" if name != "hf_gain" else "", 1))
        sigma_row = ca.DM(np.full((1, S), self.sigma_z))
        Yc = block("y_char")
        groups.append(("char", ca.vec(char_fn.map(S)(P, Yc)), "==", "tube", n))
        n_dec = 2 * (n // 2) + n % 2
        groups.append(("decay", ca.vec(decay_fn.map(S)(Yc, sigma_row)), ">=", "tube", n_dec))
        if spec.objective == "damping_ratio" and sector_fn is not None:
            groups.append(("sector", ca.vec(sector_fn.map(S)(Yc, ca.repmat(t, 1, S))), ">=", "tube", n // 2))
        if self.use_gain:
            k_row = ca.horzcat(ca.DM(self.k).T, ks.T)
            res = gain_fn.map(S * self.n_k_all)(per_param(P, self.n_k_all), ca.repmat(k_row, 1, S))
            groups.append(("gain", ca.vec(res), ">=", "k", n))
        if self.use_phase:
            t_row = ca.horzcat(ca.DM(self.theta).T, ts.T)
            res = phase_fn.map(S * self.n_t_all)(per_param(P, self.n_t_all), block("y_phase"),
                                                ca.repmat(t_row, 1, S))
            groups.append(("phase", ca.vec(res), "==", "theta", 2 * n))

        g = ca.vertcat(*[expr for _, expr, _, _, _ in groups])
        self.groups = OrderedDict()
        i = 0
        for name, expr, sense, slot, inner in groups:
            m = expr.numel()
            self.groups[name] = (slice(i, i + m), sense, slot, inner)
            i += m
        self.n_g = i
        f = t if spec.objective == "damping_db" else -t
        self.x_sym, self.p_sym, self.g_sym = x, p, g
        self.g_fn = ca.Function("g", [x, p], [g])
        opts = {
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.sb": "yes",
            "ipopt.max_iter": spec.max_iter,
            "ipopt.tol": 1e-9,
            "ipopt.acceptable_tol": 1e-7,
            "ipopt.mu_strategy": "adaptive",
            # the starts are feasible or nearly so: let IPOPT begin close to them
            "ipopt.bound_push": 1e-4,
            "ipopt.bound_frac": 1e-4,
            "ipopt.slack_bound_push": 1e-4,
            "ipopt.slack_bound_frac": 1e-4,
            # MUMPS's default column permutation (MC64, chosen from the values) makes some KKT
            # systems of the scenario problems pivot heavily: seconds per solve instead of tenths
            "ipopt.mumps_permuting_scaling": 0,
            # SX evaluation of the whole graph: faster per iteration, but its build grows
            # quickly with the tube slots, where the MX graph of mapped pieces wins overall
            "expand": self.n_slots <= EXPAND_MAX_SLOTS,
        }
        self._nlp, self._opts = {"x": x, "p": p, "f": f, "g": g}, opts
        self.solver = ca.nlpsol("tune", "ipopt", self._nlp, opts)
        self._warm_solver = None

    @property
    def warm_solver(self):
        """IPOPT for re-solves from a converged point (exchange rounds): a small initial barrier
        parameter keeps it in the basin it starts in instead of re-centring far away."""
        if self._warm_solver is None:
            opts = dict(self._opts, **{"ipopt.mu_strategy": "monotone", "ipopt.mu_init": WARM_MU_INIT})
            self._warm_solver = ca.nlpsol("tune_warm", "ipopt", self._nlp, opts)
        return self._warm_solver

    # ---------------------------------------------------------------- slots
    def _in_use(self, slot: str, used: tuple) -> tuple[int, int]:
        """(parameters per tube, parameters in use) of a slotted group."""
        if slot == "z":
            return self.n_z_all, self.z.size + used[1]
        if slot == "k":
            return self.n_k_all, self.k.size + used[2]
        if slot == "theta":
            return self.n_t_all, self.theta.size + used[3]
        return 1, 1

    def _free_mask(self, slot: str, inner: int, used: tuple) -> np.ndarray:
        """Rows (or variables) of a slotted block that belong to unused slots, tube-major."""
        per, in_use = self._in_use(slot, used)
        unused = np.arange(per) >= in_use
        tube_free = np.arange(self.n_slots) >= used[0]
        return (np.repeat(unused, inner)[None, :] | tube_free[:, None]).ravel()

    def g_bounds(self, used: tuple[int, int, int, int]) -> tuple[np.ndarray, np.ndarray]:
        """Constraint bounds with ``used = (n_tubes, n_z, n_k, n_theta)`` slots in use."""
        lbg = np.empty(self.n_g)
        ubg = np.empty(self.n_g)
        for _name, (sl, sense, slot, inner) in self.groups.items():
            lo, hi = {"<=": (-np.inf, 0.0), ">=": (0.0, np.inf), "==": (0.0, 0.0)}[sense]
            lbg[sl], ubg[sl] = lo, hi
            if slot:
                free = self._free_mask(slot, inner, used)
                lbg[sl][free], ubg[sl][free] = -np.inf, np.inf
        return lbg, ubg

    def x_bounds(self, log_bounds: tuple, x0: np.ndarray | None = None,
                 used: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Variable bounds; with ``x0`` and ``used``, the factors of unused slots are fixed at ``x0``.

        ``log_bounds`` is the knob box ``(lo, hi)`` of ``(ln g, ln r_c/r, ln alpha)``
        (:attr:`TuningSpec.log_bounds`), passed per solve: the cached problem is
        shared by specs that differ only in their box.

        Quadratic factor coefficients are >= 0 (Hurwitz), the complex roots of
        the phase family have real parts <= 0; the decay and sector rows
        tighten that for the characteristic polynomial.
        """
        lo, hi = (np.asarray(b, float) for b in log_bounds)
        t_lo, t_hi = (-80.0, 20.0) if self.spec.objective == "damping_db" else (0.0, PHI_MAX)
        lbx = np.r_[lo, t_lo, np.zeros(self.n_x - 4)]
        ubx = np.r_[hi, t_hi, np.full(self.n_x - 4, np.inf)]
        sl, _, _ = self.layout["y_phase"]
        # complex roots of the phase family: Re <= 0, Im free
        lbx[sl] = -np.inf
        ubx[sl][0::2] = 0.0
        if x0 is not None and used is not None:
            for name, slot in (("y_char", "tube"), ("y_phase", "theta")):
                sl, rows, cols = self.layout[name]
                if not cols:
                    continue
                free = np.flatnonzero(self._free_mask(slot, rows, used)) + sl.start
                lbx[free] = ubx[free] = x0[free]
        return lbx, ubx

    def params(self, plants: PlantSet, tubes, z_extra=(), k_extra=(), theta_extra=()) -> tuple[np.ndarray, tuple]:
        """Parameter vector: the listed tubes in the tube slots, exchange points in the grid slots.

        Unused slots hold harmless copies (the first tube, z = 1, ...); their
        constraints are switched off by :meth:`g_bounds`.
        """
        tubes = np.asarray(tubes, int).ravel()
        z_extra, k_extra, theta_extra = (np.asarray(v, float).ravel() for v in (z_extra, k_extra, theta_extra))
        if tubes.size > self.n_slots or tubes.size == 0:
            raise ValueError(f"{tubes.size} tubes do not fit the {self.n_slots} tube slots of the problem")
        if z_extra.size > self.n_zs or k_extra.size > self.n_ks or theta_extra.size > self.n_ts:
            raise ValueError("more exchange points than parameter slots; rebuild the problem with a larger grid")
        if plants.sizes != self.sizes:
            raise ValueError(f"the tubes have polynomial sizes {plants.sizes}, the problem {self.sizes}")
        idx = np.r_[tubes, np.full(self.n_slots - tubes.size, tubes[0])]
        cols = np.concatenate([plants.D[idx], plants.Nv[idx], plants.Nd[idx],
                               2.0 * np.log(plants.open_peak[idx])[:, None]], axis=1)
        kp = np.r_[k_extra, np.full(self.n_ks - k_extra.size, self.k[-1] if self.k.size else 1.0)]
        tp = np.r_[theta_extra, np.full(self.n_ts - theta_extra.size, self.theta[-1] if self.theta.size else 0.1)]
        zp = np.r_[z_extra, np.ones(self.n_zs - z_extra.size)]
        return np.r_[cols.ravel(), zp, kp, tp], (tubes.size, z_extra.size, k_extra.size, theta_extra.size)

    def _unpack(self, p: np.ndarray):
        p = np.asarray(p, float)
        n = self.n_plant * self.n_slots
        cols = p[:n].reshape(self.n_slots, self.n_plant)
        zs, ks, ts = np.split(p[n:], [self.n_zs, self.n_zs + self.n_ks])
        nD, nV, nN = self.sizes
        plant = (cols[:, :nD], cols[:, nD:nD + nV], cols[:, nD + nV:nD + nV + nN], cols[:, -1])
        return plant, np.r_[self.z, zs], np.r_[self.k, ks], np.r_[self.theta, ts]

    # ---------------------------------------------------------------- solve
    def solve(self, x0: np.ndarray, p: np.ndarray, used: tuple, log_bounds: tuple,
              warm: bool = False) -> SolveOutcome:
        """Run IPOPT from ``x0`` (see :meth:`start_x`) in the knob box ``log_bounds``.

        ``warm`` for a re-solve near an optimum.
        """
        x0 = np.asarray(x0, float)
        lbx, ubx = self.x_bounds(log_bounds, x0, used)
        lbg, ubg = self.g_bounds(used)
        x0 = np.clip(x0, lbx, ubx)
        t0 = time.perf_counter()
        solver = self.warm_solver if warm else self.solver
        res = solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        seconds = time.perf_counter() - t0
        st = solver.stats()
        status = str(st.get("return_status", "unknown"))
        return SolveOutcome(
            x=np.array(res["x"], float).ravel(),
            status=status,
            success=status in SUCCESS_STATUSES,
            iterations=int(st.get("iter_count", -1)),
            seconds=seconds,
            objective=float(res["f"]),
            evaluations=int(st.get("n_call_nlp_g", 0)),
        )

    # ------------------------------------------------------------ numpy path
    def _loop_numpy(self, U, D, Nv, Nd):
        U = np.atleast_2d(np.asarray(U, float))
        u = [U[:, i, None] for i in range(3)]
        NK, DK = fm.controller_polys(u, self.nominal, self.spec.c_t)
        cols = [[M[:, j] for j in range(M.shape[1])] for M in (D, Nv, Nd)]
        return (NK, DK), fm.loop_polys(NK, DK, *cols, self.spec.feedback_sign, self.w0)

    def _family_polys(self, L: fm.ZLoop, k, theta):
        """Coefficient arrays ``(n_x, n_tube, [n_par,] deg + 1)`` of char, the gain and the (complex) phase families."""
        A, B = L.A, L.B
        shape = np.broadcast_shapes(*[np.shape(c) for c in A + B])
        char = _stack_last(L.char, shape)
        (A3, B3), k3 = _over((A, B), np.asarray(k, float))
        gain = _stack_last(fm.gain_poly(A3, B3, k3), shape + (k3.size,))
        (A3, B3), t3 = _over((A, B), np.asarray(theta, float))
        pre, pim = fm.phase_poly(A3, B3, t3)
        phase = _stack_last(pre, shape + (t3.size,)) + 1j * _stack_last(pim, shape + (t3.size,))
        return char, gain, phase

    def groups_numpy(self, X: np.ndarray, D, Nv, Nd, lnP2, z, k, theta) -> dict[str, np.ndarray]:
        """Every constraint group for many points in numpy (same formulas, other scalar type).

        ``X (n_x, self.n_x)`` holds full NLP vectors for ``D.shape[0]`` tubes
        (the tube slots). Returns ``{group: array}`` in the NLP's order when
        flattened per point.
        """
        X = np.atleast_2d(np.asarray(X, float))
        spec, n, nx, nt = self.spec, self.degree, X.shape[0], D.shape[0]
        t = X[:, 3, None]
        (NK, DK), L = self._loop_numpy(X[:, :3], D, Nv, Nd)
        A, B = L.A, L.B
        out: dict[str, np.ndarray] = {}
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            L3, z3 = _over(L, np.asarray(z, float))
            ft = fm.frequency_terms(L3.char, L3.A, L3.Td, L3.KS, z3)
            terms = bounded_terms(spec, ft, lambda: fm.hf_gain_term(NK, DK, self.w_hf),
                                  np.asarray(lnP2)[None, :, None], t[..., None], BACKOFF)
            out.update({name: terms[name] for name in terms if name in self.groups})
            if "hf_gain" in out:
                out["hf_gain"] = np.broadcast_to(out["hf_gain"], (nx, 1))
        char, gain, phase = self._family_polys(L, k, theta)
        char = np.broadcast_to(char, (nx, nt, n + 1))

        def ys(name, *shape):
            sl, _, _ = self.layout[name]
            Y = X[:, sl].reshape((nx,) + shape)
            return [Y[..., m] for m in range(Y.shape[-1])]

        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            yc = ys("y_char", nt, n)
            out["char"] = _stack_last(fm.factor_residual([char[..., m] for m in range(n + 1)], yc), (nx, nt))
            out["decay"] = _stack_last(fm.decay_terms(yc, self.sigma_z, n), (nx, nt))
            if "sector" in self.groups:
                out["sector"] = _stack_last(fm.sector_terms(yc, t, n), (nx, nt))
            if "gain" in self.groups:
                (A3, B3), k3 = _over((A, B), np.asarray(k, float))
                out["gain"] = _stack_last(fm.gain_routh(A3, B3, k3), (nx, nt, k3.size))
        if "phase" in self.groups:
            fam = np.broadcast_to(phase, (nx, nt) + phase.shape[-2:])
            yf = ys("y_phase", nt, fam.shape[-2], 2 * n)
            res = fm.complex_factor_residual([fam[..., m].real for m in range(n + 1)],
                                             [fam[..., m].imag for m in range(n + 1)], yf)
            out["phase"] = _stack_last(res, fam.shape[:-1])
        return {name: out[name] for name in self.groups}

    def g_numpy(self, X: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The constraint vector of :attr:`g_fn` for many points ``X (n, n_x)`` at once, in numpy.

        Same order as the CasADi vector; shape ``(n, n_g)``.
        """
        X = np.atleast_2d(np.asarray(X, float))
        (D, Nv, Nd, lnP2), z, k, theta = self._unpack(p)
        groups = self.groups_numpy(X, D, Nv, Nd, lnP2, z, k, theta)
        return np.concatenate([np.asarray(v).reshape(X.shape[0], -1) for v in groups.values()], axis=1)

    def screen(self, U: np.ndarray, plants: PlantSet, tubes) -> np.ndarray:
        """How far each point ``U (n, 3)`` is from meeting the constraints on the listed tubes.

        Routh-Hurwitz tests (:func:`model.poly.routh_column`) of the decay
        and gain families and the roots of the (complex) phase family count 1
        per failing polynomial; grid
        constraints (modulus, effort, roll-off) add their largest violation.
        0 means every constraint but the objective holds on the base grids.
        """
        U = np.atleast_2d(U)
        idx = np.asarray(tubes, int)
        (NK, DK), L = self._loop_numpy(U, plants.D[idx], plants.Nv[idx], plants.Nd[idx])
        worst = np.zeros(len(U))
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            L3, z3 = _over(L, self.z)
            ft = fm.frequency_terms(L3.char, L3.A, L3.Td, L3.KS, z3)
            # the untightened bounds (backoff 0): what verification will check
            terms = bounded_terms(self.spec, ft, lambda: fm.hf_gain_term(NK, DK, self.w_hf), None, None, 0.0)
            for name, v in terms.items():
                if name == "hf_gain":
                    worst += np.broadcast_to(np.maximum(v, 0.0), (len(U), 1))[:, 0]
                else:
                    worst += np.nan_to_num(np.maximum(v, 0.0), nan=np.inf).reshape(len(U), -1).max(axis=1)
        char, gain, phase = self._family_polys(L, self.k, self.theta)
        fams = [np.broadcast_to(_stack_last(pshift([char[..., m] for m in range(char.shape[-1])], self.sigma_z),
                                            char.shape[:-1]), (len(U), idx.size, char.shape[-1]))[:, :, None, :]]
        if self.use_gain:
            fams.append(np.broadcast_to(gain, (len(U), idx.size) + gain.shape[-2:]))
        for F in fams:
            col = routh_column([F[..., m] for m in range(F.shape[-1])])
            with np.errstate(divide="ignore", invalid="ignore"):
                ok = np.all(np.stack([np.asarray(c) > 0 for c in col[1:]]), axis=0)
            worst += np.sum(~ok, axis=(1, 2))
        if self.use_phase:
            # a complex polynomial: no Routh column; its roots decide
            r = _complex_roots(np.broadcast_to(phase, (len(U), idx.size) + phase.shape[-2:]))
            worst += np.sum(~np.all(r.real < 0, axis=-1), axis=(1, 2))
        return worst

    def initial_t(self, U: np.ndarray, plants: PlantSet, tubes, z_extra=()) -> np.ndarray:
        """A feasible epigraph value (or a safe phi) for each ``U (n, 3)`` over the listed tubes."""
        U = np.atleast_2d(U)
        idx = np.asarray(tubes, int)
        if self.spec.objective == "damping_db":
            _, L = self._loop_numpy(U, plants.D[idx], plants.Nv[idx], plants.Nd[idx])
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                L3, z3 = _over(L, np.r_[self.z, np.asarray(z_extra, float)])
                g = fm.frequency_terms(L3.char, L3.A, L3.Td, L3.KS, z3)[0] - 2.0 * np.log(plants.open_peak[idx])[None, :, None]
            g = np.where(np.isfinite(g), g, -np.inf).reshape(len(U), -1)
            return np.clip(np.max(g, axis=1) + 0.05, -79.0, 19.0)
        zeta = self.min_damping_ratio(U, plants, idx)
        return np.clip(np.arcsin(np.clip(np.nan_to_num(zeta, nan=0.0), 0.0, 0.999)) - 1e-3, 0.0, PHI_MAX)

    def _roots(self, C: np.ndarray) -> np.ndarray:
        return roots_rows(C.reshape(-1, C.shape[-1])).reshape(C.shape[:-1] + (C.shape[-1] - 1,))

    def min_damping_ratio(self, U: np.ndarray, plants: PlantSet, tubes) -> np.ndarray:
        """Least closed-loop damping ratio over the listed tubes per point (NaN if any is unstable)."""
        U = np.atleast_2d(U)
        idx = np.asarray(tubes, int)
        _, L = self._loop_numpy(U, plants.D[idx], plants.Nv[idx], plants.Nd[idx])
        char, _, _ = self._family_polys(L, self.k, self.theta)
        r = self._roots(np.broadcast_to(char, (U.shape[0], idx.size, char.shape[-1])))
        with np.errstate(invalid="ignore", divide="ignore"):
            zeta = np.min(-r.real / np.abs(r), axis=(1, 2))
        return np.where(np.all(r.real < 0, axis=(1, 2)), zeta, np.nan)

    def start_x(self, U: np.ndarray, T, plants: PlantSet, tubes, p: np.ndarray) -> np.ndarray:
        """Full starting vectors ``(n_points, n_x)``: knobs, ``t`` and the factor variables.

        The factors come from the roots of each polynomial at the start (each
        complex pair a quadratic, real roots paired in order, for odd degree
        the last real root linear); empty tube slots copy the first tube.
        """
        U = np.atleast_2d(U)
        nu = U.shape[0]
        idx = np.asarray(tubes, int)
        idx = np.r_[idx, np.full(self.n_slots - idx.size, idx[0])]
        _, z, k, theta = self._unpack(p)
        _, L = self._loop_numpy(U, plants.D[idx], plants.Nv[idx], plants.Nd[idx])
        char, gain, phase = self._family_polys(L, k, theta)
        X = np.zeros((nu, self.n_x))
        X[:, :3] = U
        X[:, 3] = np.asarray(T, float).reshape(-1)
        blocks = [("y_char", np.broadcast_to(char, (nu, idx.size, char.shape[-1]))[:, :, None, :])]
        if self.use_phase:
            blocks.append(("y_phase", np.broadcast_to(phase, (nu, idx.size) + phase.shape[-2:])))
        for name, C in blocks:
            sl, rows, _ = self.layout[name]
            if name == "y_phase":
                R = _complex_roots(C).reshape(-1, rows // 2)
                Y = np.stack([R.real, R.imag], axis=-1).reshape(R.shape[0], rows)
                Y = np.where(np.isfinite(Y), Y, -1.0)
            else:
                R = self._roots(C)
                Y = np.array([_factors(r, rows) for r in R.reshape(-1, R.shape[-1])])
            X[:, sl] = Y.reshape(nu, -1)
        return X


def _complex_roots(C: np.ndarray) -> np.ndarray:
    """Roots of monic complex polynomials ``C (..., m + 1)`` (companion eigenvalues), ``(..., m)``."""
    C = np.asarray(C, complex)
    m = C.shape[-1] - 1
    flat = C.reshape(-1, m + 1)
    comp = np.zeros((flat.shape[0], m, m), complex)
    comp[:, 0, :] = -flat[:, 1:] / flat[:, :1]
    if m > 1:
        i = np.arange(m - 1)
        comp[:, i + 1, i] = 1.0
    with np.errstate(all="ignore"):
        r = np.linalg.eigvals(comp)
    return r.reshape(C.shape[:-1] + (m,))


def _factors(roots: np.ndarray, n: int) -> np.ndarray:
    """Factor coefficients ``(b_1, c_1, ..., [r])`` of the monic polynomial with these roots."""
    roots = np.asarray(roots, complex)
    tol = 1e-9 * np.maximum(np.abs(roots), 1e-12)
    upper = roots[roots.imag > tol]
    real = np.sort(roots[np.abs(roots.imag) <= tol].real)[::-1]
    y = []
    for r in upper:
        y += [-2.0 * r.real, abs(r) ** 2]
    for i in range(0, len(real) - 1, 2):
        y += [-(real[i] + real[i + 1]), real[i] * real[i + 1]]
    if len(real) % 2:
        y.append(-real[-1])
    y = np.asarray(y, float)
    if y.size != n or not np.all(np.isfinite(y)):  # degenerate polynomial: a harmless factorisation
        y = np.ones(n)
    return np.maximum(y, 0.0)
