"""Certified robust stability margin over the uncertainty box (zero exclusion, branch and bound).

Monte-Carlo and the differential-evolution search find unstable tubes; they
never prove that there are none. This module answers ``robstab``'s question
for pmbc's own uncertainty model, with bounds that are guarantees:

    "every tube in the box scaled by k < lower about its nominal point gives a
    stable loop; the tube ``destabilising`` (at scaling ``upper``) does not,
    by its closed-loop poles".

Scaled box
----------
Each uncertain parameter has an interval ``[lo, hi]`` (the support of its
distribution; the +-3 sigma quantiles of unbounded ones, as in
:mod:`~robustness.worst_case`) and a nominal value ``x0`` inside it (the
unperturbed tube: factor 1, the nominal tube's piston pole; the interval's
centre when that lies outside, the geometric centre for log-scale
parameters). The box scaled by ``k`` is ``[x0 - k (x0 - lo), x0 + k (hi - x0)]``,
and for a parameter with a log-type distribution (log-uniform, log-normal)
the same map acts on ``log x``: ``[x0 (lo/x0)^k, x0 (hi/x0)^k]``. In the
coordinates ``u_i`` with ``x_i = x0 + u_i (hi - x0)`` (``u_i >= 0``) or
``x0 + u_i (x0 - lo)`` (``u_i < 0``) (log-scale alike), the scaled box is
the cube ``max_i |u_i| <= k``, and the scaling of a tube is ``rho = max_i |u_i|``.
The robust stability margin is ``k* = inf { rho(p) : loop(p) unstable }``.

Method (lower bound)
--------------------
The closed-loop characteristic polynomial ``char(s; p) = D DK - sign Nv NK``
(:class:`model.ClosedLoop`) has coefficients that are polynomials in the
uncertain parameters. Written in ``z = (delta lambda, lambda^2, alpha_true,
gamma, f)`` (damping x resonance factor, squared resonance factor, true
piston pole, gain factor, feedthrough factor) they are *multilinear*:
``Tube.perturbed`` makes ``a1 = delta lambda a1_0``, ``a2 = lambda^2 a2_0``,
``K = gamma lambda^2 K_0``, ``d = gamma f d_0``, and eqs. (3)/(4) and the
loop are affine in each of them separately. This module does not rely on a
second copy of those formulas: it evaluates the model itself
(``Tube.perturbed`` and ``ClosedLoop``) at the ``2^m`` vertices of a
reference box in ``z`` (the image of the largest scaled box searched),
represents the coefficients by multilinear interpolation of those vertex
values, and *checks* the structure at random interior points (relative
agreement 1e-9, else :class:`CertificationError`).

A loop leaves stability only when a root crosses the imaginary axis
(continuity of the roots in ``p`` while the degree is constant): at ``s = 0``
or at ``s = j w``. Over a cell (a sub-box of the ``u`` cube times a frequency
interval ``[w_lo, w_hi]``) a crossing is excluded as follows:

1. at a fixed frequency ``char(j w; p)`` is multilinear in ``z``, so its value
   set over the cell's ``z`` box lies in the convex hull of its ``2^m``
   vertex values (the mapping theorem); the ``z`` box of a ``u`` cell is the
   exact product of the (monotone) images of its parameter intervals, a
   superset of the cell's image;
2. across the frequency interval, a second-order Taylor form about its centre
   ``w_c`` (half width ``h``) moves each vertex value by at most
   ``h |d/dw char(j w_c)| + h^2/2 max |d^2/dw^2 char|``; the second-derivative
   bound uses ``|coefficient|`` maxima over the vertices (attained there, by
   multilinearity);
3. 0 lies outside the value set if a direction ``theta`` exists with
   ``Re(e^{-j theta} v) > 0`` for every vertex value ``v`` minus those
   allowances. ``theta`` is a heuristic (the bisector of the vertex values'
   angular span), and any ``theta`` that passes is a proof.

The degree never drops: the leading coefficient (1 for pmbc's loops) keeps
one strict sign on every vertex, so over the whole box. Large frequencies are
excluded by the Fujiwara root bound ``|s| <= 2 max_k |a_{n-k}/a_n|^{1/k}``
(the last term with ``a_0/2``) with coefficient maxima over the vertices: no
root, hence no crossing, lies above it, so ``[0, w_max]`` is the whole axis.

Branch and bound, vectorised over cells: cells are split (along the
parameter or frequency direction that contributes most to the vertex spread
or the frequency allowance) in batches of the 4096 unresolved cells with the
smallest ``rho_min`` (the least scaling of any point of the cell), one numpy
pass per batch; excluded cells are dropped. Cells (or the parts of them)
beyond ``(1 - tol) upper`` need no proof and are set aside with their
``rho_min``. **lower** is the smallest ``rho_min`` of any cell not excluded
(or the searched extent). Every step only splits or removes cells, so
``lower`` never decreases from one pass to the next, and a tighter ``tol``
runs the same passes further: it never lowers the lower bound. Why it is a guarantee: suppose a tube ``p`` with
``rho(p) < lower`` were unstable. On the segment ``t u(p)``, ``t in [0, 1]``,
which stays inside the cube of half width ``rho(p)``, the roots move
continuously from the nominal loop (checked stable by its poles) to ``p``,
so some root crosses the axis at some ``t``, at a frequency ``|w| <= w_max``
(and at ``+|w|`` too: the coefficients are real). That point of the
``(u, w)`` domain has ``rho < lower``, so it lies in an excluded cell: a
contradiction.

Floating point: every vertex value is computed by the model in binary64;
interval ends are widened outward by a relative 1e-12 and every exclusion
test subtracts ``eps * sum_k |a_k| w^k`` with ``eps = max(1e-9, 100 x`` the
structure check's largest discrepancy``)`` (the rounding of the model's own
evaluation, of the interpolation with weights in [0, 1] and of the Horner
sums is far below that). The bounds are therefore sound up to that stated
relative accuracy of the model's arithmetic; they are not interval
arithmetic with directed rounding.

Method (upper bound)
--------------------
A concrete tube, verified unstable by the closed-loop poles of
:class:`model.ClosedLoop`: its verdict ``stable`` False *and* a pole at
``Re s > UNSTABLE_TOL w_ref`` (1e-6; the model's verdict alone also rejects
poles within 1e-10 w_ref left of the axis, which would put ``upper`` a hair
below the true ``k*``). Candidates: the vertices of a
ladder of scaled boxes and a scrambled Sobol set; then, during the branch and
bound, the far corner of each unresolved cell with the least ``rho_min``
(those cells close in on the crossing); each unstable candidate is pulled to
the stability boundary by bisection along its ray from the nominal point and
by a local search (:func:`scipy.optimize.minimize`, SLSQP: least ``rho``
subject to a non-negative largest real pole). ``upper`` is ``rho`` of the
best verified tube. The run stops when ``upper - lower <= tol * upper``
(status ``converged``), when no unstable tube exists up to the searched
extent (``certified_to_extent``: ``upper`` is None), or when the budget ends
(``budget``: both bounds still hold).

Assumptions: the nominal loop is stable (else status ``nominal_unstable``,
``lower = upper = 0``); the box keeps every tube physical (linear-scale
parameters stay positive and ``k0 > 0``; the searched extent is capped
accordingly); the loop's structure is the model's (a new parameter that
enters non-multilinearly fails the structure check loudly).

Stability here is strict (``Re s < 0``); the model's verdict asks
``Re s < -1e-10 w_ref``, a difference of no practical weight.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import minimize
from scipy.stats import qmc

from pmbc import model
from pmbc.model import json_safe
from pmbc.model._checks import check_int, check_real
from pmbc.model.poly import stack

from .uncertainty import PARAMETERS, Uncertainty

__all__ = [
    "BoxParameter",
    "CertificationBox",
    "CertificationError",
    "StabilityMargin",
    "WorstCaseBound",
    "Certificate",
    "stability_margin",
    "worst_case_margins",
    "certify",
    "margin_summary",
]

#: statuses of a stability-margin result
STATUSES = ("converged", "certified_to_extent", "budget", "nominal_unstable")
#: a destabilising tube has a closed-loop pole at Re s > UNSTABLE_TOL * w_ref
UNSTABLE_TOL = 1e-6
_WIDEN = 1e-12
_EPS_FLOOR = 1e-9
_MAX_EXTENT = 10.0


class CertificationError(ValueError):
    """The certificate cannot be computed (e.g. the loop is not multilinear in the box's parameters)."""


# --------------------------------------------------------------------------
# the box
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class BoxParameter:
    """One uncertain parameter of the box: interval, nominal value, scale.

    Parameters
    ----------
    name : str
        One of :data:`robustness.uncertainty.PARAMETERS`.
    low, high : float
        The unscaled interval, ``0 < low < high``.
    nominal : float
        The centre of scaling, ``low <= nominal <= high``.
    log : bool
        Scale ``log x`` instead of ``x`` (log-type distributions).
    """

    name: str
    low: float
    high: float
    nominal: float
    log: bool = False

    def __post_init__(self):
        if self.name not in PARAMETERS:
            raise ValueError(f"name = {self.name!r} is not an uncertain parameter; use one of {', '.join(PARAMETERS)}")
        for f in ("low", "high", "nominal"):
            object.__setattr__(self, f, check_real(f"{self.name}.{f}", getattr(self, f), lo=0.0))
        if not self.low < self.high:
            raise ValueError(f"{self.name}: low = {self.low!r} must be < high = {self.high!r}")
        if not self.low <= self.nominal <= self.high:
            raise ValueError(f"{self.name}: nominal = {self.nominal!r} must lie in [{self.low!r}, {self.high!r}]")
        if self.nominal in (self.low, self.high):
            raise ValueError(f"{self.name}: nominal = {self.nominal!r} must lie strictly inside "
                             f"({self.low!r}, {self.high!r}) so that every scaled box grows both ways")
        object.__setattr__(self, "log", bool(self.log))

    def _steps(self):
        if self.log:
            return math.log(self.high / self.nominal), math.log(self.nominal / self.low)
        return self.high - self.nominal, self.nominal - self.low

    def value(self, u):
        """Parameter value at box coordinate ``u`` (array): ``u = +-1`` are the interval ends."""
        u = np.asarray(u, float)
        up, down = self._steps()
        step = np.where(u >= 0, u * up, u * down)
        return self.nominal * np.exp(step) if self.log else self.nominal + step

    def coordinate(self, x):
        """Inverse of :meth:`value`."""
        x = np.asarray(x, float)
        up, down = self._steps()
        step = np.log(x / self.nominal) if self.log else x - self.nominal
        return np.where(step >= 0, step / up, step / down)

    def scaled(self, k: float) -> tuple[float, float]:
        """The interval scaled by ``k`` about the nominal value."""
        return float(self.value(-k)), float(self.value(k))

    @property
    def max_scaling(self) -> float:
        """Largest scaling that keeps the parameter positive (inf on a log scale)."""
        if self.log:
            return math.inf
        return self.nominal / (self.nominal - self.low)


@dataclass(frozen=True)
class CertificationBox:
    """The uncertainty box: the uncertain parameters and the fixed ones.

    Parameters
    ----------
    parameters : tuple of BoxParameter
        The uncertain parameters (at least one).
    fixed : tuple of (name, value)
        The other parameters at their fixed values; a piston pole of None is
        absent (the plant of eq. 4).
    """

    parameters: tuple
    fixed: tuple = ()

    def __post_init__(self):
        params = tuple(self.parameters)
        if not params or not all(isinstance(p, BoxParameter) for p in params):
            raise ValueError("parameters must be a non-empty tuple of BoxParameter")
        fixed = tuple((str(n), v) for n, v in dict(self.fixed).items())
        names = [p.name for p in params] + [n for n, _ in fixed]
        if len(set(names)) != len(names):
            raise ValueError(f"a parameter is named twice in the box: {names}")
        for n, v in fixed:
            if n not in PARAMETERS:
                raise ValueError(f"fixed parameter {n!r} is not one of {', '.join(PARAMETERS)}")
            if v is None and n != "piston_pole":
                raise ValueError(f"only piston_pole may be absent (None), not {n}")
            if v is not None:
                check_real(n, v, lo=0.0)
        object.__setattr__(self, "parameters", params)
        object.__setattr__(self, "fixed", fixed)

    @classmethod
    def from_uncertainty(cls, uncertainty: Uncertainty, tube: model.Tube = model.PAPER_TUBE) -> CertificationBox:
        """The box of an :class:`~robustness.uncertainty.Uncertainty` (supports of its random parameters).

        The nominal point is the unperturbed tube (factors 1, the tube's own
        piston pole) where it lies strictly inside the interval, else the
        interval's (geometric, for log-scale parameters) centre.
        """
        if not isinstance(uncertainty, Uncertainty):
            raise ValueError(f"uncertainty must be an Uncertainty, got {type(uncertainty).__name__}")
        params, fixed = [], []
        for name in PARAMETERS:
            dist = getattr(uncertainty, name)
            if dist is None:
                fixed.append((name, None))
            elif dist.is_fixed:
                fixed.append((name, dist.value))
            else:
                lo, hi = dist.support
                log = bool(dist.log_scale)
                x0 = tube.piston_pole if name == "piston_pole" else 1.0
                if x0 is None or np.ndim(x0) or not lo < x0 < hi:
                    x0 = math.sqrt(lo * hi) if log else 0.5 * (lo + hi)
                params.append(BoxParameter(name, lo, hi, float(x0), log))
        if not params:
            raise ValueError("the uncertainty has no random parameter: there is no box to certify")
        return cls(tuple(params), tuple(fixed))

    @property
    def names(self) -> tuple[str, ...]:
        """Names of the uncertain parameters, in box-coordinate order."""
        return tuple(p.name for p in self.parameters)

    @property
    def piston_present(self) -> bool:
        """Whether the plant has the piston term (eq. 3) rather than eq. (4)."""
        return "piston_pole" in self.names or dict(self.fixed).get("piston_pole", 1.0) is not None

    def nominal(self) -> dict[str, Any]:
        """Nominal value of every parameter (fixed ones included)."""
        out = {p.name: p.nominal for p in self.parameters}
        out.update(dict(self.fixed))
        return {n: out.get(n, 1.0) for n in PARAMETERS}

    def scaled(self, k: float = 1.0) -> dict[str, list[float]]:
        """``{param: [low, high]}`` of the box scaled by ``k`` (uncertain parameters only)."""
        return {p.name: list(p.scaled(k)) for p in self.parameters}

    def point(self, u: np.ndarray) -> dict[str, np.ndarray]:
        """Parameter columns (every parameter) at coordinates ``u (n, d)``."""
        u = np.atleast_2d(u)
        n = u.shape[0]
        cols = {p.name: p.value(u[:, i]) for i, p in enumerate(self.parameters)}
        for name, v in self.fixed:
            cols[name] = None if v is None else np.full(n, float(v))
        for name in PARAMETERS:
            cols.setdefault(name, np.ones(n))
        return cols

    def scaling(self, values: dict[str, Any]) -> float:
        """``rho``: the least scaling of the box that contains the point ``values``."""
        return float(max(abs(float(p.coordinate(values[p.name]))) for p in self.parameters))

    @property
    def max_scaling(self) -> float:
        """Largest scaling that keeps every tube physical (positive factors)."""
        return min(p.max_scaling for p in self.parameters)

    def to_dict(self) -> dict:
        """JSON-safe box, nominal point and log-scale flags."""
        return json_safe({"box": self.scaled(1.0), "nominal": self.nominal(),
                          "log_scale": {p.name: p.log for p in self.parameters}})


# --------------------------------------------------------------------------
# the loop as a function of the box coordinates
# --------------------------------------------------------------------------

def _z_of_params(lam_lo, lam_hi, dam_lo, dam_hi, pis_lo, pis_hi, gam_lo, gam_hi, fdt_lo, fdt_hi):
    """Exact per-variable ranges of ``z`` for parameter intervals (all positive, maps monotone)."""
    return (np.stack([dam_lo * lam_lo, lam_lo * lam_lo, pis_lo, gam_lo, fdt_lo], axis=-1),
            np.stack([dam_hi * lam_hi, lam_hi * lam_hi, pis_hi, gam_hi, fdt_hi], axis=-1))


class _Loop:
    """Closed loops of one design over the box, and the multilinear representation of ``char``."""

    def __init__(self, tube: model.Tube, controller: model.Rational, sign: int, box: CertificationBox):
        self.tube, self.K, self.sign, self.box = tube, controller, int(sign), box
        self.w_ref = float(tube.resonance_rad_s)
        self.evaluations = 0

    def loops(self, cols: dict[str, Any]) -> model.ClosedLoop:
        self.evaluations += int(np.size(cols["gain_factor"]))
        batch = self.tube.perturbed(resonance_factor=cols["resonance_factor"], gain_factor=cols["gain_factor"],
                                    damping_factor=cols["damping_factor"],
                                    feedthrough_factor=cols["feedthrough_factor"],
                                    piston_pole=cols["piston_pole"])
        return model.ClosedLoop(batch, self.K, self.sign)

    def at_u(self, u: np.ndarray) -> model.ClosedLoop:
        return self.loops(self.box.point(u))

    def max_real_pole(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Largest real part of the closed-loop poles (normalised by w_ref) and "not verified unstable".

        A tube counts as destabilising only with a pole at ``Re s > UNSTABLE_TOL w_ref``
        *and* the model's verdict unstable: the model calls poles within
        ``1e-10 w_ref`` of the axis unstable, which would put an upper bound
        a hair below the true ``k*``.
        """
        loop = self.at_u(u)
        P = np.atleast_2d(loop.poles)
        sa = np.max(P.real, axis=1) / self.w_ref
        unstable = (sa > UNSTABLE_TOL) & ~np.atleast_1d(loop.stable)
        return sa, ~unstable

    def char_at_z(self, Z: np.ndarray, which: str = "char") -> np.ndarray:
        """Coefficients (highest power first) in ``nu = w / w_ref`` at points ``Z (n, 5)``.

        ``which``: ``"char"`` the characteristic polynomial ``D DK - sign Nv NK``,
        ``"DDK"`` the numerator ``D DK`` of ``S = 1/(1 + L)``, ``"NdDK"`` the
        numerator of ``T_d`` (r -> tip displacement); all from :class:`model.ClosedLoop`.
        """
        lam = np.sqrt(Z[:, 1])
        cols = {"resonance_factor": lam, "damping_factor": Z[:, 0] / lam, "gain_factor": Z[:, 3],
                "feedthrough_factor": Z[:, 4],
                "piston_pole": Z[:, 2] if self.box.piston_present else None}
        loop = self.loops(cols)
        H = loop.transfer("d" if which == "NdDK" else "S")
        C = stack(H.den if which == "char" else H.num, Z.shape[0])
        n = C.shape[1] - 1
        return C * self.w_ref ** (n - np.arange(n + 1))

    def z_box(self, U_lo: np.ndarray, U_hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ranges of ``z`` over ``u`` cells ``(N, d)``, widened outward."""
        N = U_lo.shape[0]
        lo, hi = {}, {}
        for i, p in enumerate(self.box.parameters):
            a, b = p.value(U_lo[:, i]), p.value(U_hi[:, i])
            lo[p.name], hi[p.name] = a, b
        for name, v in self.box.fixed:
            lo[name] = hi[name] = np.full(N, 1.0 if v is None else float(v))
        for name in PARAMETERS:
            lo.setdefault(name, np.ones(N))
            hi.setdefault(name, np.ones(N))
        zl, zh = _z_of_params(lo["resonance_factor"], hi["resonance_factor"], lo["damping_factor"],
                              hi["damping_factor"], lo["piston_pole"], hi["piston_pole"], lo["gain_factor"],
                              hi["gain_factor"], lo["feedthrough_factor"], hi["feedthrough_factor"])
        return zl * (1 - _WIDEN), zh * (1 + _WIDEN)


class _Multilinear:
    """``char`` coefficients as the multilinear interpolant of their values at a reference box's vertices."""

    def __init__(self, loop: _Loop, z_lo: np.ndarray, z_hi: np.ndarray, seed: int = 0, which: str = "char"):
        self.active = np.flatnonzero(z_hi > z_lo * (1 + 1e-9))
        z_lo, z_hi = z_lo.copy(), z_hi.copy()
        z_lo[self.active] *= 1 - 1e-6
        z_hi[self.active] *= 1 + 1e-6
        self.z_lo, self.z_hi = z_lo, z_hi
        m = self.active.size
        corners = np.array(np.meshgrid(*([[0, 1]] * m), indexing="ij")).reshape(m, -1).T if m else np.zeros((1, 0))
        Z = np.tile(0.5 * (z_lo + z_hi), (corners.shape[0], 1))
        Z[:, self.active] = np.where(corners == 1, z_hi[self.active], z_lo[self.active])
        C = loop.char_at_z(Z, which)
        self.n = C.shape[1] - 1
        self.m = m
        self.C = C.reshape((2,) * m + (self.n + 1,))
        scale = np.max(np.abs(C), axis=0)
        self.scale = np.maximum(scale, 1e-300 + 1e-12 * np.max(scale))
        # the structure check: interior points must agree with the model
        rng = np.random.default_rng(seed)
        t = rng.random((64, m))
        Zc = np.tile(0.5 * (z_lo + z_hi), (64, 1))
        Zc[:, self.active] = z_lo[self.active] + t * (z_hi[self.active] - z_lo[self.active])
        err = np.max(np.abs(self.vertices(t[:, None, :].repeat(2, 1))[:, 0] - loop.char_at_z(Zc, which)) / self.scale)
        if not err <= 1e-9:
            raise CertificationError(
                f"the closed loop is not multilinear in (damping x resonance, resonance^2, piston pole, gain, "
                f"feedthrough) (interpolation error {err:.2e}); the certificate's bounds would not hold")
        self.eps = max(_EPS_FLOOR, 100 * err)
        lead = C[:, 0]
        if which == "char" and not (np.all(lead > 0) or np.all(lead < 0)):
            raise CertificationError("the leading coefficient of the characteristic polynomial changes sign "
                                     "over the box (the degree may drop); no certificate")
        amax = np.max(np.abs(C), axis=0)
        n = self.n
        if which != "char":
            self.nu_max = math.nan
            return
        ratios = [(amax[k] / (np.min(np.abs(lead)) * (2.0 if k == n else 1.0))) ** (1.0 / k) for k in range(1, n + 1)]
        self.nu_max = 2.0 * max(ratios) if ratios else 1.0

    def t_of(self, z: np.ndarray) -> np.ndarray:
        a = self.active
        return np.clip((z[..., a] - self.z_lo[a]) / (self.z_hi[a] - self.z_lo[a]), 0.0, 1.0)

    def vertices(self, T: np.ndarray) -> np.ndarray:
        """Coefficients at the cells' vertices: ``T (N, 2, m)`` holds each cell's lo/hi in [0, 1].

        Returns ``(N, 2^m, n + 1)``.
        """
        N = T.shape[0]
        A = self.C[None]
        for j in range(self.m):
            ax = 1 + j
            A0, A1 = np.take(A, 0, axis=ax), np.take(A, 1, axis=ax)
            shape = (N,) + (1,) * (self.m - 1) + (1,)
            tl = T[:, 0, j].reshape(shape)
            th = T[:, 1, j].reshape(shape)
            A = np.stack([A0 + tl * (A1 - A0), A0 + th * (A1 - A0)], axis=ax)
        return A.reshape(N, -1, self.n + 1)


def _exclusion(V: np.ndarray, dV: np.ndarray, slack: np.ndarray) -> np.ndarray:
    """Lower bound of ``min_i Re(e^{-j theta} (v_i + change))`` over the best of a few directions.

    ``V, dV (N, M)`` vertex values and frequency derivatives at the centre,
    ``slack (N, M)`` what the Taylor remainder and rounding may add; ``dV``
    already carries the half width.
    """
    ang = np.sort(np.angle(V), axis=1)
    gaps = np.diff(np.concatenate([ang, ang[:, :1] + 2 * np.pi], axis=1), axis=1)
    g = np.argmax(gaps, axis=1)
    rows = np.arange(V.shape[0])
    mid_gap = ang[rows, g] + 0.5 * gaps[rows, g]
    thetas = [mid_gap + np.pi, np.angle(np.mean(V, axis=1))]
    best = np.full(V.shape[0], -np.inf)
    for th in thetas:
        rot = np.exp(-1j * th)[:, None]
        val = np.min((V * rot).real - np.abs((dV * rot).real) - slack, axis=1)
        best = np.maximum(best, val)
    return best


class _Cells:
    """The branch-and-bound state: ``u`` cells times frequency intervals (all arrays)."""

    def __init__(self, U_lo, U_hi, nu_lo, nu_hi):
        self.U_lo, self.U_hi, self.nu_lo, self.nu_hi = U_lo, U_hi, nu_lo, nu_hi

    def __len__(self):
        return self.nu_lo.size

    @property
    def rho_min(self):
        dist = np.where(self.U_lo > 0, self.U_lo, np.where(self.U_hi < 0, -self.U_hi, 0.0))
        return np.max(dist, axis=1, initial=0.0)

    def take(self, idx):
        return _Cells(self.U_lo[idx], self.U_hi[idx], self.nu_lo[idx], self.nu_hi[idx])

    @staticmethod
    def concat(parts):
        return _Cells(np.concatenate([p.U_lo for p in parts]), np.concatenate([p.U_hi for p in parts]),
                      np.concatenate([p.nu_lo for p in parts]), np.concatenate([p.nu_hi for p in parts]))


def _hull(ml: _Multilinear, loop: _Loop, cells: _Cells):
    """Vertex values of one polynomial over cells: centre values, Taylor steps and allowances.

    Returns ``V, dV, slack`` (each ``(N, 2^m)``): the vertex values at the
    cell's centre frequency, the first-order change across the half width,
    and what the remainder and rounding may add (module notes, steps 1-2).
    """
    zl, zh = loop.z_box(cells.U_lo, cells.U_hi)
    T = np.stack([ml.t_of(zl), ml.t_of(zh)], axis=1)
    A = ml.vertices(T)                                     # (N, M, n+1)
    n = ml.n
    pw = n - np.arange(n + 1)                              # powers, highest first
    nu_c = 0.5 * (cells.nu_lo + cells.nu_hi)
    h = 0.5 * (cells.nu_hi - cells.nu_lo)
    jn = 1j * nu_c[:, None]
    P = jn ** pw                                           # (N, n+1)
    dP = np.where(pw > 0, 1j * pw * jn ** np.maximum(pw - 1, 0), 0.0)
    V = np.einsum("nmk,nk->nm", A, P)
    dV = np.einsum("nmk,nk->nm", A, dP) * h[:, None]
    absA = np.abs(A)
    amax = np.max(absA, axis=1)                            # (N, n+1)
    top = cells.nu_hi[:, None]
    M2 = np.sum(amax * (pw * (pw - 1) * top ** np.maximum(pw - 2, 0)), axis=1)
    size = np.einsum("nmk,nk->nm", absA, top ** pw)
    dsize = np.einsum("nmk,nk->nm", absA, pw * top ** np.maximum(pw - 1, 0)) * h[:, None]
    slack = 0.5 * h[:, None] ** 2 * M2[:, None] + ml.eps * (size + dsize)
    return V, dV, slack


def _split_direction(ml: _Multilinear, loop: _Loop, cells: _Cells, V: np.ndarray, dV: np.ndarray,
                     slack: np.ndarray, scores: bool = False):
    """Box coordinate whose vertex spread is largest, or -1 where the frequency allowance dominates.

    With ``scores``, the spreads per box coordinate ``(N, d)`` and the
    frequency allowance ``(N,)`` instead.
    """
    N = V.shape[0]
    freq = np.max(np.abs(dV) + slack, axis=1)
    Vr = V.reshape((N,) + (2,) * ml.m)
    spread_z = np.zeros((N, 5))
    for j, zj in enumerate(ml.active):
        diff = np.abs(np.take(Vr, 1, axis=1 + j) - np.take(Vr, 0, axis=1 + j)).reshape(N, -1)
        spread_z[:, zj] = np.max(diff, axis=1)
    # z0 = damping x resonance is shared: give each factor its share of z0's log width
    logw = {}
    for i, p in enumerate(loop.box.parameters):
        logw[p.name] = np.log(p.value(cells.U_hi[:, i]) / p.value(cells.U_lo[:, i]))
    wl, wd = logw.get("resonance_factor", np.zeros(N)), logw.get("damping_factor", np.zeros(N))
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.nan_to_num(wl / (wl + wd), nan=0.5) * np.ones(N)
    spread_u = np.zeros((N, len(loop.box.parameters)))
    for i, p in enumerate(loop.box.parameters):
        if p.name == "resonance_factor":
            spread_u[:, i] = share * spread_z[:, 0] + spread_z[:, 1]
        elif p.name == "damping_factor":
            spread_u[:, i] = (1 - share) * spread_z[:, 0]
        else:
            spread_u[:, i] = spread_z[:, _Z_OF[p.name][0]]
    if scores:
        return spread_u, freq
    split = np.argmax(spread_u, axis=1)
    return np.where(freq > np.max(spread_u, axis=1), -1, split)


#: which z variables each box parameter moves
_Z_OF = {"resonance_factor": (0, 1), "damping_factor": (0,), "piston_pole": (2,), "gain_factor": (3,),
         "feedthrough_factor": (4,)}


def _evaluate_cells(ml: _Multilinear, loop: _Loop, cells: _Cells):
    """Exclusion value (> 0: no crossing in the cell) and the direction to split (-1: frequency)."""
    V, dV, slack = _hull(ml, loop, cells)
    return _exclusion(V, dV, slack), _split_direction(ml, loop, cells, V, dV, slack)


def _split(cells: _Cells, split: np.ndarray) -> _Cells:
    """Bisect each cell along its direction (``-1``: frequency, geometric midpoint on wide log ranges)."""
    N, d = cells.U_lo.shape
    rows = np.arange(N)
    Ul, Uh = cells.U_lo.copy(), cells.U_hi.copy()
    nl, nh = cells.nu_lo.copy(), cells.nu_hi.copy()
    f = split < 0
    wide = (nl > 0) & (nh > 4 * nl)
    nmid = np.where(wide, np.sqrt(nl * nh), 0.5 * (nl + nh))
    j = np.where(f, 0, split)
    umid = 0.5 * (Ul[rows, j] + Uh[rows, j])
    A_lo, A_hi, B_lo, B_hi = Ul.copy(), Uh.copy(), Ul.copy(), Uh.copy()
    A_hi[rows[~f], j[~f]] = umid[~f]
    B_lo[rows[~f], j[~f]] = umid[~f]
    a_nl, a_nh = nl.copy(), np.where(f, nmid, nh)
    b_nl, b_nh = np.where(f, nmid, nl), nh.copy()
    return _Cells(np.concatenate([A_lo, B_lo]), np.concatenate([A_hi, B_hi]),
                  np.concatenate([a_nl, b_nl]), np.concatenate([a_nh, b_nh]))


# --------------------------------------------------------------------------
# results
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class StabilityMargin:
    """Certified bounds on the robust stability margin ``k*``.

    Attributes
    ----------
    lower : float
        Every tube in the box scaled by any ``k < lower`` gives a stable loop
        (a guarantee; see the module notes).
    upper : float or None
        Scaling of ``destabilising``; None when no unstable tube exists up to
        the searched extent.
    status : str
        One of :data:`STATUSES`.
    destabilising : dict or None
        The unstable tube (every parameter; an absent piston pole is None).
    poles_at_destabilising : ndarray or None
        Its closed-loop poles (rad/s), at least one with ``Re >= 0``.
    tol : float
        The requested relative gap.
    extent : float
        The largest scaling searched.
    boxes : int
        Cells (parameter box x frequency interval) evaluated.
    passes : int
        Vectorised branch-and-bound passes.
    evaluations : int
        Closed loops built by the model (vertices, candidates, local search).
    seconds : float
        Wall time.
    """

    lower: float
    upper: float | None
    status: str
    destabilising: dict | None
    poles_at_destabilising: np.ndarray | None
    tol: float
    extent: float
    boxes: int
    passes: int
    evaluations: int
    seconds: float

    @property
    def gap(self) -> float:
        """``(upper - lower) / upper`` (inf without an upper bound)."""
        if self.upper is None:
            return math.inf
        return (self.upper - self.lower) / self.upper if self.upper > 0 else 0.0

    def to_dict(self) -> dict:
        """The ``stability_margin`` entry of ``certificate.json``."""
        poles = None
        if self.poles_at_destabilising is not None:
            poles = [[float(z.real), float(z.imag)] for z in np.asarray(self.poles_at_destabilising).ravel()]
        return json_safe({"lower": self.lower, "upper": self.upper, "status": self.status,
                          "destabilising": self.destabilising, "poles_at_destabilising": poles})


def _validated(tol, max_boxes, max_seconds):
    tol = check_real("tol", tol, lo=0.0, hi=0.5)
    check_int("max_boxes", max_boxes, lo=1000)
    max_seconds = check_real("max_seconds", max_seconds, lo=0.0)
    return tol, max_boxes, max_seconds


def _controller(design, tube):
    if isinstance(design, model.Design):
        return model.controller(design, tube.params)
    if isinstance(design, model.Rational):
        return design
    raise ValueError(f"design must be a model.Design or a controller model.Rational, got {type(design).__name__}")


def _box_of(uncertainty, tube):
    if isinstance(uncertainty, CertificationBox):
        return uncertainty
    return CertificationBox.from_uncertainty(uncertainty, tube)


class _Upper:
    """The best verified destabilising point found so far."""

    def __init__(self, loop: _Loop):
        self.loop = loop
        self.u: np.ndarray | None = None
        self.rho = math.inf

    def offer(self, U: np.ndarray) -> None:
        """Check candidate points ``U (n, d)`` by their poles; pull the best unstable ones to the boundary."""
        if U.shape[0] == 0:
            return
        rho = np.max(np.abs(U), axis=1)
        keep = rho < self.rho
        if not np.any(keep):
            return
        U = U[keep]
        _, stable = self.loop.max_real_pole(U)
        U = U[~stable]
        if U.shape[0] == 0:
            return
        order = np.argsort(np.max(np.abs(U), axis=1))[:8]
        U = U[order]
        # bisection along each ray from the (stable) nominal point to the boundary
        lo, hi = np.zeros(U.shape[0]), np.ones(U.shape[0])
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            _, st = self.loop.max_real_pole(U * mid[:, None])
            lo, hi = np.where(st, mid, lo), np.where(st, hi, mid)
        cand = U * hi[:, None]
        _, st = self.loop.max_real_pole(cand)
        cand = cand[~st]
        if cand.shape[0]:
            r = np.max(np.abs(cand), axis=1)
            i = int(np.argmin(r))
            if r[i] < self.rho:
                self.u, self.rho = cand[i].copy(), float(r[i])

    def polish(self) -> None:
        """Local search for a nearer boundary tube: min rho s.t. largest real pole >= 0 (SLSQP)."""
        if self.u is None:
            return
        d = self.u.size
        x0 = np.concatenate([self.u, [self.rho]])

        def sa(x):
            return float(self.loop.max_real_pole(x[None, :d])[0][0]) - 2 * UNSTABLE_TOL

        cons = [{"type": "ineq", "fun": sa}]
        cons += [{"type": "ineq", "fun": (lambda x, i=i: x[d] - x[i])} for i in range(d)]
        cons += [{"type": "ineq", "fun": (lambda x, i=i: x[d] + x[i])} for i in range(d)]
        try:
            res = minimize(lambda x: x[d], x0, method="SLSQP", constraints=cons,
                           options={"maxiter": 30, "ftol": 1e-10})
            x = np.asarray(res.x, float)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError):
            return
        if np.all(np.isfinite(x)):
            # nudge outward until the poles confirm instability
            ladder = x[None, :d] * (1 + np.array([0.0, 1e-9, 1e-7, 1e-5, 1e-4, 1e-3]))[:, None]
            self.offer(ladder)


def stability_margin(design, uncertainty: Uncertainty | CertificationBox = None, *,
                     tube: model.Tube = model.PAPER_TUBE, sign: int = 1, tol: float = 0.01,
                     extent: float | None = None, max_boxes: int = 3_000_000, max_seconds: float = 120.0,
                     seed: int = 0) -> StabilityMargin:
    """Certified lower and verified upper bound of the robust stability margin ``k*``.

    Parameters
    ----------
    design : model.Design or model.Rational
        The controller knobs (designed on ``tube``) or the controller itself.
    uncertainty : Uncertainty or CertificationBox
        The box (default: :data:`~robustness.uncertainty.DEFAULT_UNCERTAINTY`).
    tube : model.Tube
        The nominal tube (the designer's model).
    sign : {+1, -1}
        Feedback sign, ``q = r + sign K v2``.
    tol : float
        Requested relative gap ``(upper - lower) / upper``.
    extent : float, optional
        Largest scaling searched (default: 10, less if a linear-scale
        parameter would reach zero or the feedthrough factor would make
        ``k0 = k - f d`` vanish).
    max_boxes, max_seconds : budget of the branch and bound.
    seed : int
        Seed of the candidate sampling.

    Returns
    -------
    StabilityMargin
    """
    t0 = time.perf_counter()
    tol, max_boxes, max_seconds = _validated(tol, max_boxes, max_seconds)
    box = _box_of(Uncertainty() if uncertainty is None else uncertainty, tube)
    loop = _Loop(tube, _controller(design, tube), sign, box)
    d = len(box.parameters)
    cap = min(_MAX_EXTENT, 0.999 * box.max_scaling)
    e = tube.empirical
    if "feedthrough_factor" in box.names and e.d > 0:
        # k0 = k - f d must stay positive: f < K / (a2 d)
        p = box.parameters[box.names.index("feedthrough_factor")]
        cap = min(cap, 0.999 * float(p.coordinate(e.K / (e.a2 * e.d))))
    if extent is not None:
        cap = min(cap, check_real("extent", extent, lo=0.0))

    def result(lower, up: _Upper, status, boxes=0, passes=0):
        dest = poles = None
        upper = None
        if up.u is not None:
            upper = up.rho
            cols = box.point(up.u[None])
            dest = {k: (None if v is None else float(np.asarray(v)[0])) for k, v in cols.items()}
            poles = np.atleast_2d(loop.at_u(up.u[None]).poles)[0]
        return StabilityMargin(float(lower), upper, status, dest, poles, tol, cap, boxes, passes,
                               loop.evaluations, time.perf_counter() - t0)

    up = _Upper(loop)
    if not bool(np.atleast_1d(loop.at_u(np.zeros((1, d))).stable)[0]):
        up.u, up.rho = np.zeros(d), 0.0
        return result(0.0, up, "nominal_unstable")
    # candidates for the upper bound: vertices of a ladder of scaled boxes, then a Sobol set
    signs = np.array(np.meshgrid(*([[-1.0, 1.0]] * d), indexing="ij")).reshape(d, -1).T
    ladder = np.geomspace(0.02, 1.0, 40) * cap
    cands = (ladder[:, None, None] * signs[None]).reshape(-1, d)
    sob = qmc.Sobol(d, scramble=True, seed=np.random.default_rng(seed)).random(1024) * 2 - 1
    up.offer(np.concatenate([cands, sob * cap]))
    up.polish()
    k_dom = min(cap, up.rho * (1 + 1e-9)) if up.u is not None else cap
    # reference box of the multilinear representation: the whole searched cube
    zl, zh = loop.z_box(-np.full((1, d), cap), np.full((1, d), cap))
    ml = _Multilinear(loop, zl[0], zh[0], seed)
    # initial cells: the 2^d orthants times a geometric frequency partition
    edges = np.concatenate([[0.0], np.geomspace(1e-5 * ml.nu_max, ml.nu_max, 48)])
    orth_lo = np.where(signs > 0, 0.0, -k_dom)
    orth_hi = np.where(signs > 0, k_dom, 0.0)
    no, ne = orth_lo.shape[0], edges.size - 1
    cells = _Cells(np.repeat(orth_lo, ne, axis=0), np.repeat(orth_hi, ne, axis=0),
                   np.tile(edges[:-1], no), np.tile(edges[1:], no))
    parked = math.inf
    boxes = passes = 0
    batch = 4096
    value, split = _evaluate_cells(ml, loop, cells)
    boxes += len(cells)
    keep = value <= 0
    cells, split = cells.take(keep), split[keep]
    status = "budget"
    while True:
        rmin = cells.rho_min
        threshold = (1 - 0.999 * tol) * up.rho if up.u is not None else k_dom  # strictly within tol
        park = rmin >= threshold
        if np.any(park):
            parked = min(parked, float(np.min(rmin[park])))
            cells, split, rmin = cells.take(~park), split[~park], rmin[~park]
        # clip the rest to the cube of half width `threshold`: the parts cut off need no proof,
        # and the far corners of what remains can improve the upper bound
        out = (cells.U_lo < -threshold) | (cells.U_hi > threshold)
        if np.any(out):
            parked = min(parked, threshold)
            np.clip(cells.U_lo, -threshold, threshold, out=cells.U_lo)
            np.clip(cells.U_hi, -threshold, threshold, out=cells.U_hi)
        lower = min(parked, float(np.min(rmin)) if len(cells) else math.inf, k_dom)
        if len(cells) == 0:
            status = "converged" if up.u is not None else "certified_to_extent"
            break
        if boxes >= max_boxes or time.perf_counter() - t0 > max_seconds:
            break
        order = np.argsort(rmin, kind="stable")
        take, rest = order[:batch], order[batch:]
        sel = cells.take(take)
        # the far corners of the least-scaled unresolved cells close in on the crossing
        far = np.where(np.abs(sel.U_hi) >= np.abs(sel.U_lo), sel.U_hi, sel.U_lo)[:64]
        before = up.rho
        up.offer(far)
        if up.rho < before and passes % 4 == 0:
            up.polish()
        children = _split(sel, split[take])
        v, s = _evaluate_cells(ml, loop, children)
        boxes += len(children)
        passes += 1
        k = v <= 0
        cells = _Cells.concat([cells.take(rest), children.take(k)])
        split = np.concatenate([split[rest], s[k]])
    if up.u is not None and up.rho <= lower:
        raise CertificationError(f"internal inconsistency: a verified unstable tube at scaling {up.rho:.6g} "
                                 f"lies inside the certified box {lower:.6g}")
    return result(lower, up, status, boxes, passes)


# --------------------------------------------------------------------------
# worst-case margins over the unscaled box
# --------------------------------------------------------------------------

#: figures of :func:`worst_case_margins`: (numerator of the bounded ratio, model metric)
WORST_CASE_FIGURES = ("modulus_margin", "damping_db")


@dataclass(frozen=True)
class WorstCaseBound:
    """Bounds on the worst value of one closed-loop figure over the unscaled box (like ``wcgain``).

    Attributes
    ----------
    figure : ``"modulus_margin"`` (``min_w |1 + L(jw)|``) or ``"damping_db"``
        (the model's :attr:`model.LoopMetrics.damping_db`, resonant-peak
        reduction of the tip displacement).
    lower : float
        Certified: every tube in the box has ``figure >= lower``.
    attained : float
        The figure of the tube ``at`` (by :meth:`model.ClosedLoop.metrics`),
        so the worst value lies in ``[lower, attained]``.
    at : dict
        That tube (every parameter).
    status : ``"converged"`` (gap within ``tol``), ``"budget"``,
        ``"unstable_in_box"`` (the box holds a destabilising tube: the
        infimum over its stable tubes is 0, resp. ``-inf`` dB, and ``at`` is
        the destabilising tube), or ``"undecided"`` (from :func:`certify`
        when the stability margin's budget ended with ``lower < 1 < upper``:
        only the trivial lower bound, ``attained`` NaN, ``at`` None).
    boxes : int
        Cells evaluated.
    """

    figure: str
    lower: float
    attained: float
    at: dict | None
    status: str
    boxes: int

    def to_dict(self) -> dict:
        """The ``worst_case`` entry of ``certificate.json``: lower, attained, at."""
        return json_safe({"lower": self.lower, "attained": self.attained, "at": self.at})


def _tail_ratio(num: _Multilinear, den: _Multilinear, nu: float) -> float:
    """Upper bound of ``|num(j nu')/den(j nu')|`` over the box for every ``nu' >= nu >= 1``."""
    a = np.max(np.abs(den.C.reshape(-1, den.n + 1)), axis=0)
    lead = np.min(np.abs(den.C.reshape(-1, den.n + 1)[:, 0]))
    b = np.max(np.abs(num.C.reshape(-1, num.n + 1)), axis=0)
    if num.n > den.n:
        return math.inf
    low = lead - np.sum(a[1:] * nu ** -np.arange(1.0, den.n + 1))
    if low <= 0:
        return math.inf
    high = np.sum(b * nu ** (num.n - np.arange(num.n + 1) - den.n))
    return float(high * (1 + 1e-9) / low)


def _open_peak_min(loop: _Loop, cells: _Cells) -> np.ndarray:
    """Least open-loop displacement peak over each cell: at its lowest gain and highest damping.

    ``g_dq_peak = c_d / (2 zeta sqrt(1 - zeta^2))`` (c_d beyond zeta = 1/sqrt 2)
    grows with the gain factor and never grows with ``zeta = damping factor
    x zeta_0``; the resonance factor and the piston pole do not enter.
    """
    N = len(cells)
    lo = {}
    hi = {}
    for i, p in enumerate(loop.box.parameters):
        lo[p.name], hi[p.name] = p.value(cells.U_lo[:, i]), p.value(cells.U_hi[:, i])
    fixed = dict(loop.box.fixed)
    gam = lo.get("gain_factor", np.full(N, float(fixed.get("gain_factor", 1.0))))
    dam = hi.get("damping_factor", np.full(N, float(fixed.get("damping_factor", 1.0))))
    tubes = loop.tube.perturbed(gain_factor=gam * (1 - _WIDEN), damping_factor=dam * (1 + _WIDEN))
    return np.asarray(model.plant.g_dq_peak(tubes)[0], float) * (1 - 1e-9)


def _figure_at(loop: _Loop, U: np.ndarray, figure: str) -> np.ndarray:
    met = loop.at_u(U).metrics(extended=False)
    v = np.atleast_1d(met.damping_db if figure == "damping_db" else met.margins.modulus_margin)
    return np.where(np.atleast_1d(met.stable) & np.isfinite(v), v, np.inf)


def _cell_bound(ml_c: _Multilinear, ml_n: _Multilinear, loop: _Loop, c: _Cells, figure: str):
    """Lower bound of the figure over each cell (every tube and frequency in it), and the split direction.

    ``modulus_margin``: ``lower(|char|) / upper(|D DK|)`` bounds ``|1 + L|``;
    ``damping_db``: ``20 log10(least open peak) - 20 log10(upper(|Nd DK|) / lower(|char|))``
    bounds the peak reduction wherever the closed-loop peak lies.
    """
    Vc, dVc, sc = _hull(ml_c, loop, c)
    Lc = np.maximum(_exclusion(Vc, dVc, sc), 0.0)
    Vn, dVn, sn = _hull(ml_n, loop, c)
    Un = np.max(np.abs(Vn) + np.abs(dVn) + sn, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        if figure == "modulus_margin":
            b = np.where(Un > 0, Lc / Un, np.inf)
        else:
            b = 20 * np.log10(_open_peak_min(loop, c)) - 20 * np.log10(Un / Lc)
    b = np.where(np.isnan(b), -np.inf, b)
    # a ratio: split where either polynomial spreads most, relative to its size
    su_c, fq_c = _split_direction(ml_c, loop, c, Vc, dVc, sc, scores=True)
    su_n, fq_n = _split_direction(ml_n, loop, c, Vn, dVn, sn, scores=True)
    size_c = np.max(np.abs(Vc), axis=1)[:, None]
    size_n = np.max(np.abs(Vn), axis=1)[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        su = np.nan_to_num(su_c / size_c + su_n / size_n)
        fq = np.nan_to_num(fq_c / size_c[:, 0] + fq_n / size_n[:, 0])
    split = np.where(fq > np.max(su, axis=1), -1, np.argmax(su, axis=1))
    return b, split


def _worst_case_one(loop: _Loop, figure: str, tol: float, max_boxes: int, max_seconds: float, seed: int):
    box = loop.box
    d = len(box.parameters)
    t0 = time.perf_counter()
    one = np.ones((1, d))
    zl, zh = loop.z_box(-one, one)
    ml_c = _Multilinear(loop, zl[0], zh[0], seed, "char")
    ml_n = _Multilinear(loop, zl[0], zh[0], seed, "DDK" if figure == "modulus_margin" else "NdDK")
    # attained: box vertices, a Sobol set, then a local search from the best
    signs = np.array(np.meshgrid(*([[-1.0, 1.0]] * d), indexing="ij")).reshape(d, -1).T
    sob = qmc.Sobol(d, scramble=True, seed=np.random.default_rng(seed)).random(512) * 2 - 1
    U = np.concatenate([signs, sob, np.zeros((1, d))])
    f = _figure_at(loop, U, figure)
    best = int(np.argmin(f))
    att_u, att = U[best].copy(), float(f[best])
    try:
        res = minimize(lambda x: float(_figure_at(loop, x[None], figure)[0]), att_u, method="L-BFGS-B",
                       bounds=[(-1.0, 1.0)] * d, options={"maxiter": 40})
        if res.fun < att:
            att_u, att = np.clip(res.x, -1, 1), float(_figure_at(loop, np.clip(res.x, -1, 1)[None], figure)[0])
    except (ValueError, ArithmeticError, np.linalg.LinAlgError):
        pass
    # cells: the 2^d orthants of the unit cube times a frequency partition of [0, top]
    top = max(1e3, 100 * ml_c.nu_max)
    tail = _tail_ratio(ml_n, ml_c, top)
    edges = np.concatenate([[0.0], np.geomspace(1e-5 * ml_c.nu_max, top, 64)])
    ne = edges.size - 1
    cells = _Cells(np.repeat(np.where(signs > 0, 0.0, -1.0), ne, axis=0),
                   np.repeat(np.where(signs > 0, 1.0, 0.0), ne, axis=0),
                   np.tile(edges[:-1], signs.shape[0]), np.tile(edges[1:], signs.shape[0]))

    def bound(c: _Cells):
        return _cell_bound(ml_c, ml_n, loop, c, figure)

    if figure == "modulus_margin":
        tail_bound = 1.0 / tail if tail > 0 else math.inf
    else:
        tail_bound = float(20 * np.log10(np.min(_open_peak_min(loop, cells))) - 20 * np.log10(tail))
    done = tail_bound
    b, split = bound(cells)
    boxes, passes = len(cells), 0
    status = "budget"
    while True:
        thr = att - 0.999 * tol * abs(att)
        ok = b >= thr
        if np.any(ok):
            done = min(done, float(np.min(b[ok])))
            cells, b, split = cells.take(~ok), b[~ok], split[~ok]
        lower = min(done, float(np.min(b)) if len(cells) else math.inf)
        if len(cells) == 0:
            status = "converged"
            break
        if boxes >= max_boxes or time.perf_counter() - t0 > max_seconds:
            break
        order = np.argsort(b, kind="stable")
        take, rest = order[:4096], order[4096:]
        sel = cells.take(take)
        centres = 0.5 * (sel.U_lo + sel.U_hi)[:32]
        fc = _figure_at(loop, centres, figure)
        i = int(np.argmin(fc))
        if fc[i] < att:
            att_u, att = centres[i].copy(), float(fc[i])
        children = _split(sel, split[take])
        bc, sc = bound(children)
        boxes += len(children)
        passes += 1
        cells = _Cells.concat([cells.take(rest), children])
        b, split = np.concatenate([b[rest], bc]), np.concatenate([split[rest], sc])
    at = {k: (None if v is None else float(np.asarray(v)[0])) for k, v in box.point(att_u[None]).items()}
    if lower > att:
        raise CertificationError(f"internal inconsistency: {figure} = {att:.6g} at a tube of the box is below "
                                 f"the certified lower bound {lower:.6g}")
    return WorstCaseBound(figure, float(lower), att, at, status, boxes)


def worst_case_margins(design, uncertainty: Uncertainty | CertificationBox = None, *,
                       tube: model.Tube = model.PAPER_TUBE, sign: int = 1, tol: float = 0.01,
                       stability: StabilityMargin | None = None, max_boxes: int = 2_000_000,
                       max_seconds: float = 120.0, seed: int = 0) -> dict[str, WorstCaseBound]:
    """Certified lower bounds and attained values of the worst modulus margin and damping over the box.

    Parameters
    ----------
    design, uncertainty, tube, sign : as for :func:`stability_margin`.
    tol : float
        Requested gap: ``attained - lower <= tol |attained|``.
    stability : StabilityMargin, optional
        The box's stability margin (computed when not given). A box that
        holds a destabilising tube (``upper <= 1``) has no worst stable
        margin: the bounds are then ``0`` and ``-inf`` dB, both attained in
        the limit at the stability boundary.

    Returns
    -------
    dict
        ``{"modulus_margin": WorstCaseBound, "damping_db": WorstCaseBound}``.

    Notes
    -----
    Same cells and hulls as the stability margin (module notes). Over a cell,
    ``|char|`` is at least the separation of its value set from 0 and the
    numerator (``D DK`` of ``S``, resp. ``Nd DK`` of ``T_d``) at most the
    largest vertex modulus plus the Taylor allowance, so ``min |1 + L| >=
    lower(|char|) / upper(|D DK|)``; above the top frequency a root-bound
    style tail bound of the ratio closes the axis. For damping the open-loop
    peak is taken at the cell's least-favourable corner (lowest gain, highest
    damping). Attained values come from the model's metrics at a concrete
    tube: the box vertices, a Sobol set, a local search (L-BFGS-B) and the
    centres of the worst cells.
    """
    tol, max_boxes, max_seconds = _validated(tol, max_boxes, max_seconds)
    box = _box_of(Uncertainty() if uncertainty is None else uncertainty, tube)
    loop = _Loop(tube, _controller(design, tube), sign, box)
    if stability is None:
        stability = stability_margin(design, box, tube=tube, sign=sign, tol=tol, seed=seed)
    if stability.upper is not None and stability.upper <= 1.0:
        at = stability.destabilising
        return {"modulus_margin": WorstCaseBound("modulus_margin", 0.0, 0.0, at, "unstable_in_box", 0),
                "damping_db": WorstCaseBound("damping_db", -math.inf, -math.inf, at, "unstable_in_box", 0)}
    if stability.lower < 1.0:
        raise CertificationError(
            f"the box is neither certified stable nor shown unstable (stability margin in "
            f"[{stability.lower:.4g}, {stability.upper}]); tighten tol of the stability margin")
    return {f: _worst_case_one(loop, f, tol, max_boxes, max_seconds, seed) for f in WORST_CASE_FIGURES}


# --------------------------------------------------------------------------
# the certificate
# --------------------------------------------------------------------------

METHOD = ("zero exclusion (s = 0 and s = jw) over multilinear vertex hulls of the closed-loop characteristic "
          "polynomial, branch and bound over parameter boxes x frequency intervals with second-order Taylor "
          "allowances and a Fujiwara root bound; upper bounds verified by closed-loop poles "
          "(pmbc.robustness.certify)")


@dataclass(frozen=True)
class Certificate:
    """Guaranteed robustness of one design over one uncertainty box (``certificate.json``).

    Attributes
    ----------
    design : str
        The design's name (data, e.g. ``"paper"``).
    design_params : dict
        Its knobs (:meth:`model.Design.to_dict`), or None for a bare controller.
    box : CertificationBox
    stability_margin : StabilityMargin
    worst_case : dict of WorstCaseBound
        ``modulus_margin`` and ``damping_db`` over the unscaled box.
    seconds : float
    """

    design: str
    design_params: dict | None
    box: CertificationBox
    stability_margin: StabilityMargin
    worst_case: dict = field(default_factory=dict)
    seconds: float = 0.0

    def to_dict(self) -> dict:
        """The contract of issue 14 (``design`` carries the name and the knobs)."""
        nominal = self.box.nominal()
        return json_safe({
            "design": {"name": self.design, **(self.design_params or {})},
            "box": self.box.scaled(1.0),
            "nominal": nominal,
            "stability_margin": self.stability_margin.to_dict(),
            "worst_case": {k: v.to_dict() for k, v in self.worst_case.items()},
            "method": METHOD,
            "seconds": self.seconds,
        })


def certify(design, uncertainty: Uncertainty | CertificationBox = None, *, name: str = "design",
            tube: model.Tube = model.PAPER_TUBE, sign: int = 1, tol: float = 0.01,
            max_seconds: float = 120.0, seed: int = 0) -> Certificate:
    """Stability margin and worst-case margins of one design: the whole certificate.

    Parameters
    ----------
    design : model.Design or model.Rational
    uncertainty : Uncertainty or CertificationBox
        Default: :data:`~robustness.uncertainty.DEFAULT_UNCERTAINTY`.
    name : str
        The design's name in the certificate.
    tube, sign, tol, max_seconds, seed : see :func:`stability_margin`.

    Returns
    -------
    Certificate
    """
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"name must be a non-empty string, got {name!r}")
    t0 = time.perf_counter()
    box = _box_of(Uncertainty() if uncertainty is None else uncertainty, tube)
    stab = stability_margin(design, box, tube=tube, sign=sign, tol=tol, max_seconds=max_seconds, seed=seed)
    if stab.status == "nominal_unstable":
        at = stab.destabilising
        wc = {"modulus_margin": WorstCaseBound("modulus_margin", 0.0, 0.0, at, "unstable_in_box", 0),
              "damping_db": WorstCaseBound("damping_db", -math.inf, -math.inf, at, "unstable_in_box", 0)}
    elif stab.lower < 1.0 and (stab.upper is None or stab.upper > 1.0):
        # the budget ran out before the box was decided: only the trivial bounds hold
        wc = {"modulus_margin": WorstCaseBound("modulus_margin", 0.0, math.nan, None, "undecided", 0),
              "damping_db": WorstCaseBound("damping_db", -math.inf, math.nan, None, "undecided", 0)}
    else:
        wc = worst_case_margins(design, box, tube=tube, sign=sign, tol=tol, stability=stab,
                                max_seconds=max_seconds, seed=seed)
    params = design.to_dict() if isinstance(design, model.Design) else None
    return Certificate(name, params, box, stab, wc, time.perf_counter() - t0)


def margin_summary(design, uncertainty: Uncertainty, *, tube: model.Tube = model.PAPER_TUBE, sign: int = 1,
                   tol: float = 0.01, extent: float = 2.0) -> dict:
    """The certified stability margin as a small JSON-safe dict, for tables beside P(unstable).

    Returns ``{"lower", "upper", "status", "gap", "destabilising"}``: every
    tube in the box scaled by less than ``lower`` is stable; ``upper`` is the
    scaling of a verified destabilising tube (None if none up to the extent);
    the unscaled box is certified when ``lower > 1``. The search stops at
    ``extent`` (default 2: "stable over twice the box" is all a table needs,
    and proving it is fast), where the status is ``certified_to_extent``.
    """
    m = stability_margin(design, uncertainty, tube=tube, sign=sign, tol=tol, extent=extent)
    return json_safe({"lower": m.lower, "upper": m.upper, "status": m.status, "gap": m.gap,
                      "destabilising": m.destabilising})
