"""Worst-case modulus margin and damping over the unscaled box, by branch and bound over the same cells."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize
from scipy.stats import qmc

from pmbc import model
from pmbc.model import json_safe

from ..uncertainty import Uncertainty
from .box import _WIDEN, CertificationBox, CertificationError
from .margin import StabilityMargin, _box_of, _loop_of, _validated, stability_margin
from .multilinear import _Cells, _exclusion, _hull, _Loop, _Multilinear, _split, _split_direction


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
    figure : ``"modulus_margin"`` (``min_w |1 + L(jw)|``) or ``"damping_db"``.
        For ``damping_db`` the bounded and attained quantity is the
        all-frequency peak reduction of the tip displacement
        (:attr:`model.LoopMetrics.peak_gain_change_db`), since the frequency
        cells cover every frequency: the resonance band is defined from each
        tube's poles and has no cell-wise bound. Because the band peak never
        exceeds the all-frequency peak (and the open-loop peak lies in the
        band), ``lower`` is also a certified lower bound of every tube's
        resonant-peak damping (:attr:`model.LoopMetrics.damping_db`).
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
    # the all-frequency figure: the quantity the cell bounds bound (class notes)
    v = np.atleast_1d(met.peak_gain_change_db if figure == "damping_db" else met.margins.modulus_margin)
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


#: why a tracking design gets no worst-case margins (its stability margin it does get)
TWO_LOOP_WORST_CASE = ("the worst-case modulus margin and damping are figures of the single damping loop; for a "
                       "model.TrackingDesign certify its stability margin (stability_margin, margin_summary or certify)")


def worst_case_margins(design, uncertainty: Uncertainty | CertificationBox = None, *,
                       tube: model.Tube = model.PAPER_TUBE, sign: int | None = None, tol: float = 0.01,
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
    Same cells and hulls as the stability margin (notes of :mod:`pmbc.robustness.certify`). Over a cell,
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
    loop = _loop_of(design, tube, sign, box)
    if loop.outer is not None:
        raise ValueError(TWO_LOOP_WORST_CASE)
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


