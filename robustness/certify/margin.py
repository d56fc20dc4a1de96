"""Robust stability margin: branch and bound (lower bound) and verified destabilising tubes (upper bound)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize
from scipy.stats import qmc

from pmbc import model
from pmbc.model import json_safe
from pmbc.model._checks import check_int, check_real

from ..uncertainty import Uncertainty
from .box import _MAX_EXTENT, UNSTABLE_TOL, CertificationBox, CertificationError
from .multilinear import _Cells, _evaluate_cells, _Loop, _Multilinear, _split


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
        (a guarantee; see the notes of :mod:`pmbc.robustness.certify`).
    upper : float or None
        Scaling of ``destabilising``; None when no unstable tube exists up to
        the searched extent.
    status : str
        One of :data:`~pmbc.robustness.certify.box.STATUSES`.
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


def _loop_of(design, tube: model.Tube, sign, box: CertificationBox) -> _Loop:
    """The loops to certify: one damping loop (a design or a bare controller) or a two-loop tracking design.

    ``sign`` None means +1 for a damping loop and the design's own sign for a
    :class:`model.TrackingDesign` (which carries it); a sign that contradicts
    the tracking design's is an error, not a silent choice.
    """
    if sign is not None and (isinstance(sign, (bool, np.bool_)) or sign not in (1, -1)):
        raise ValueError(f"sign must be +1 or -1, got {sign!r}")
    if isinstance(design, model.TrackingDesign):
        if sign is not None and int(sign) != design.sign:
            raise ValueError(f"sign={int(sign):+d} contradicts the tracking design's own sign {design.sign:+d}; "
                             "leave sign out (the design's is used) or give the design's")
        return _Loop(tube, model.controller(design.inner, tube.params), design.sign, box, design.outer)
    sign = 1 if sign is None else int(sign)
    if isinstance(design, model.Design):
        return _Loop(tube, model.controller(design, tube.params), sign, box)
    if isinstance(design, model.Rational):
        return _Loop(tube, design, sign, box)
    raise ValueError(f"design must be a model.Design, a model.TrackingDesign or a controller model.Rational, "
                     f"got {type(design).__name__}")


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
                     tube: model.Tube = model.PAPER_TUBE, sign: int | None = None, tol: float = 0.01,
                     extent: float | None = None, max_boxes: int = 3_000_000, max_seconds: float = 120.0,
                     seed: int = 0) -> StabilityMargin:
    """Certified lower and verified upper bound of the robust stability margin ``k*``.

    Parameters
    ----------
    design : model.Design, model.TrackingDesign or model.Rational
        The controller knobs (designed on ``tube``), the controller itself,
        or a two-loop tracking design (the damping loop and the tracking loop
        on the tip sensor, both closed: :class:`model.TwoLoop`).
    uncertainty : Uncertainty or CertificationBox
        The box (default: :data:`~robustness.uncertainty.DEFAULT_UNCERTAINTY`).
    tube : model.Tube
        The nominal tube (the designer's model).
    sign : {+1, -1}, optional
        Feedback sign, ``q = r + sign K v2`` (default +1; a tracking design's
        own sign).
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
    loop = _loop_of(design, tube, sign, box)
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


