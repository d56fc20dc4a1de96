"""The CasADi half of the tuning NLP: building the graph, its slots and bounds, and solving.

:class:`Problem` builds the NLP once per tube structure, nominal model, spec
and base grids (:func:`tuning.nlp.get_problem` caches it) and solves it with
IPOPT; its numpy mirror is :class:`tuning.nlp_numpy.ProblemNumpy`.
:mod:`tuning.nlp` describes the whole problem.
"""

from __future__ import annotations

import time
from collections import OrderedDict

import casadi as ca
import numpy as np

from . import formulas as fm
from . import interrupts
from .nlp_numpy import ProblemNumpy
from .nlp_plants import PlantSet, SolveOutcome
from .nlp_rows import BACKOFF, PHI_MAX, bounded_terms
from .spec import TuningSpec

__all__ = ["Problem", "SUCCESS_STATUSES", "Z_SLOTS", "K_SLOTS", "THETA_SLOTS"]

#: IPOPT statuses that count as a converged local optimum.
SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
#: Parameter slots for exchange points (frequencies, gains, phases).
Z_SLOTS, K_SLOTS, THETA_SLOTS = 16, 2, 2
#: Initial barrier parameter of warm re-solves (IPOPT's default is 0.1).
WARM_MU_INIT = 1e-4
#: Problems with at most this many tube slots are expanded to one SX graph.
EXPAND_MAX_SLOTS = 8


class Problem(ProblemNumpy):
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
        """Frequencies per tube: the base grid plus the exchange slots."""
        return self.z.size + self.n_zs

    @property
    def n_k_all(self) -> int:
        """Gain factors per tube: the base gains plus the exchange slots."""
        return self.k.size + self.n_ks

    @property
    def n_t_all(self) -> int:
        """Phase shifts per tube: the base phases plus the exchange slots."""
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

        Parameters
        ----------
        plants : PlantSet
            Must have the problem's polynomial sizes.
        tubes : array of int
            Indices of the tubes of ``plants`` to place in the tube slots (1 to ``n_slots``).
        z_extra, k_extra, theta_extra : array, optional
            Exchange frequencies (``w / w0``), gain factors and phase shifts (rad).

        Returns
        -------
        tuple
            ``(p, used)``: the parameter vector and ``(n_tubes, n_z, n_k, n_theta)`` slots in use.

        Raises
        ------
        ValueError
            When the tubes or exchange points do not fit the slots, or the sizes differ.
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

        Parameters
        ----------
        x0 : ndarray (n_x,)
            Starting point (clipped into the bounds).
        p : ndarray
            Parameter vector from :meth:`params`.
        used : tuple
            Slots in use, as returned by :meth:`params`.
        log_bounds : tuple
            Knob box ``(lo, hi)`` of ``(ln g, ln r_c/r, ln alpha)``.
        warm : bool
            For a re-solve near an optimum (small initial barrier parameter).

        Returns
        -------
        SolveOutcome
            Final point, IPOPT status and cost; ``success`` only for :data:`SUCCESS_STATUSES`.
        """
        x0 = np.asarray(x0, float)
        lbx, ubx = self.x_bounds(log_bounds, x0, used)
        lbg, ubg = self.g_bounds(used)
        x0 = np.clip(x0, lbx, ubx)
        t0 = time.perf_counter()
        solver = self.warm_solver if warm else self.solver
        res = interrupts.solve(solver, x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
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
