"""Gain and phase crossovers of batched loops and the margins at each of them.

Crossovers are exact: they are the positive real roots of polynomials in
``y = (w/w_ref)^2``, so a crossover far outside the 10 Hz-2.5 kHz band, or
several of them, are found like any other (the same idea as python-control's
``stability_margins`` for transfer functions, but for a whole batch at once).
Convention: ``L = num_L/den_L`` in negative-feedback form, instability at
``L = -1``.
"""

from __future__ import annotations

import numpy as np

from ..poly import pabs2_jw, pjw_parts, pmul, pneg_s, polyval_rows, roots_rows, stack
from .peaks import _cols, _limit_at_infinity, _normalise, _powers

__all__ = ["gain_crossovers", "phase_crossovers", "infinite_gain_crossover"]

def _positive_real_roots(C: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """Positive real roots of every row (NaN-padded), shape ``(n, deg)``."""
    if C.shape[1] < 2:
        return np.full((C.shape[0], 0), np.nan)
    r = roots_rows(C)
    ok = (np.abs(r.imag) <= tol * np.maximum(np.abs(r), 1e-12)) & (r.real > 0)
    return np.where(ok, r.real, np.nan)


#: A leading coefficient is taken as cancelled (exactly zero) when it is below
#: this multiple of the sum of the magnitudes of the products it was formed
#: from: rounding in ``|N|^2 - |D|^2`` or in ``Im N(jw) D(-jw)`` leaves about
#: ``deg * eps`` of that sum, and a root of a polynomial whose leading
#: coefficient is rounding noise is a spurious huge "crossover".
_CANCEL_TOL = 1e3 * np.finfo(float).eps


def _drop_cancelled_leading(C: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """Zero the leading coefficients of each row that are rounding noise of ``bound``.

    A cancellation at the top of the polynomial is a root gone to infinity
    (e.g. ``|L(inf)| = 1`` for the gain-crossover polynomial); trimming it
    lets :func:`roots_rows` drop that root and keep the finite ones.
    """
    noise = np.abs(C) <= _CANCEL_TOL * np.abs(bound)
    leading = np.cumprod(noise, axis=1).astype(bool)
    return np.where(leading, 0.0, C)


def _loop_polys(num_L: np.ndarray, den_L: np.ndarray, w_ref: np.ndarray):
    n = num_L.shape[0]
    powers = _powers(w_ref, max(num_L.shape[1], den_L.shape[1]) - 1)
    nz = _cols(_normalise(num_L, w_ref, powers))
    dz = _cols(_normalise(den_L, w_ref, powers))
    s = np.max(np.abs(stack(dz, n)), axis=1)
    s[s == 0] = 1.0
    nz = [c / s for c in nz]
    dz = [c / s for c in dz]
    return nz, dz


def _eval_loop(nz: list, dz: list, nu: np.ndarray) -> np.ndarray:
    """``L(j w_ref nu)`` as complex numbers, shape of ``nu`` (n, m)."""
    jn = 1j * nu
    Nn = polyval_rows(np.stack(nz, axis=1), jn)
    Dn = polyval_rows(np.stack(dz, axis=1), jn)
    with np.errstate(divide="ignore", invalid="ignore"):
        return Nn / Dn


def _right_align(n: int, *polys: np.ndarray) -> list[np.ndarray]:
    width = max(p.shape[1] for p in polys)
    out = []
    for p in polys:
        a = np.zeros((n, width))
        a[:, width - p.shape[1]:] = p
        out.append(a)
    return out


def _abs_bound_abs2(p: list) -> list:
    """Coefficient-wise sums of magnitudes behind :func:`pabs2_jw` of ``p``."""
    a = [np.abs(c) for c in p]
    E, _ = pjw_parts(pmul(a, a))
    return [np.abs(c) for c in E]


def gain_crossovers(num_L: np.ndarray, den_L: np.ndarray, w_ref: np.ndarray):
    """Frequencies (rad/s, NaN-padded) where ``|L(jw)| = 1`` and ``L`` there.

    The crossovers are the positive roots ``y = (w/w_ref)^2`` of
    ``|N|^2 - |D|^2``. When ``|L(inf)| = 1`` (a bi-proper loop whose
    numerator and denominator have leading coefficients of equal size) the
    top coefficient cancels: that root is at infinity and is dropped, the
    finite crossovers are kept (see :func:`infinite_gain_crossover`).

    Parameters
    ----------
    num_L, den_L : ndarray (n, deg + 1)
        Stacked numerator and denominator coefficients of ``L``, highest
        power first.
    w_ref : ndarray (n,)
        Frequency scale (rad/s) of each row; the crossover polynomials are
        formed in ``y = (w/w_ref)^2``.

    Returns
    -------
    w : ndarray (n, k)
        Gain-crossover frequencies in rad/s, NaN-padded, in no set order.
    L : ndarray (n, k), complex
        ``L(j w)`` at each of them (NaN where ``w`` is NaN).
    """
    return _gain_crossovers_z(*_loop_polys(num_L, den_L, w_ref), w_ref)


def _gain_crossovers_z(nz: list, dz: list, w_ref: np.ndarray):
    """:func:`gain_crossovers` of the normalised loop of :func:`_loop_polys`."""
    n = w_ref.shape[0]
    Pn, Qd = _right_align(n, stack(pabs2_jw(nz), n), stack(pabs2_jw(dz), n))
    Pb, Qb = _right_align(n, stack(_abs_bound_abs2(nz), n), stack(_abs_bound_abs2(dz), n))
    C = _drop_cancelled_leading(Pn - Qd, Pb + Qb)
    y = _positive_real_roots(C)
    nu = np.sqrt(y)
    L = _eval_loop(nz, dz, np.nan_to_num(nu, nan=1.0))
    good = np.isfinite(nu) & (np.abs(np.abs(L) - 1.0) < 1e-5)
    return np.where(good, nu * w_ref[:, None], np.nan), np.where(good, L, np.nan)


def infinite_gain_crossover(num_L: np.ndarray, den_L: np.ndarray, w_ref: np.ndarray) -> np.ndarray:
    """Rows whose loop gain tends to 1 in magnitude as ``w -> inf`` (``|L(inf)| = 1``).

    Such a loop "crosses" unit gain at infinity. pmbc reports it as this
    flag, not as a crossover: a phase or delay margin at an infinite
    frequency is not defined (python-control ignores it as well).

    Parameters
    ----------
    num_L, den_L : ndarray (n, deg + 1)
        Stacked numerator and denominator coefficients of ``L``, highest
        power first.
    w_ref : ndarray (n,)
        Frequency scale (rad/s) of each row; the crossover polynomials are
        formed in ``y = (w/w_ref)^2``.

    Returns
    -------
    ndarray (n,), bool
        True where ``|L(jw)| -> 1`` (to 1e-9) as ``w -> inf``.
    """
    nz, dz = _loop_polys(num_L, den_L, w_ref)
    n = num_L.shape[0]
    Linf = _limit_at_infinity(stack(nz, n), stack(dz, n))
    return np.isfinite(Linf) & (np.abs(np.abs(Linf) - 1.0) <= 1e-9)


def phase_crossovers(num_L: np.ndarray, den_L: np.ndarray, w_ref: np.ndarray):
    """Frequencies (rad/s, NaN-padded) where ``L(jw)`` is real and negative.

    Includes ``w = 0`` when ``L(0)`` is finite and negative, and the
    high-frequency limit when it is a nonzero negative real number. A
    numerator or denominator with leading zero coefficients, or a cancelled
    top coefficient of ``Im N(jw) D(-jw)``, lowers the degree of the
    crossover polynomial without losing its other roots.

    Parameters
    ----------
    num_L, den_L : ndarray (n, deg + 1)
        Stacked numerator and denominator coefficients of ``L``, highest
        power first.
    w_ref : ndarray (n,)
        Frequency scale (rad/s) of each row; the crossover polynomials are
        formed in ``y = (w/w_ref)^2``.

    Returns
    -------
    w : ndarray (n, k + 2)
        Phase-crossover frequencies in rad/s, NaN-padded: first column DC
        (0), last column the high-frequency limit (``inf``), finite
        crossovers between, in no set order.
    L : ndarray (n, k + 2)
        The real, negative value of ``L`` at each of them.
    """
    return _phase_crossovers_z(*_loop_polys(num_L, den_L, w_ref), w_ref)


def _phase_crossovers_z(nz: list, dz: list, w_ref: np.ndarray):
    """:func:`phase_crossovers` of the normalised loop of :func:`_loop_polys`."""
    n = w_ref.shape[0]
    _, O = pjw_parts(pmul(nz, pneg_s(dz)))
    _, Ob = pjw_parts(pmul([np.abs(c) for c in nz], [np.abs(c) for c in dz]))
    O = _drop_cancelled_leading(stack(O, n), stack(Ob, n))
    y = _positive_real_roots(O)
    nu = np.sqrt(y)
    L = _eval_loop(nz, dz, np.nan_to_num(nu, nan=1.0))
    ok = np.isfinite(nu) & (L.real < 0) & (np.abs(L.imag) <= 1e-7 * np.abs(L))
    with np.errstate(divide="ignore", invalid="ignore"):
        L0 = nz[-1] / dz[-1]
    ok0 = np.isfinite(L0) & (L0 < 0)
    Linf = _limit_at_infinity(stack(nz, n), stack(dz, n))
    okinf = np.isfinite(Linf) & (Linf < 0)
    w = np.concatenate([np.where(ok0, 0.0, np.nan)[:, None], np.where(ok, nu * w_ref[:, None], np.nan),
                        np.where(okinf, np.inf, np.nan)[:, None]], axis=1)
    Lv = np.concatenate([np.where(ok0, L0, np.nan)[:, None], np.where(ok, L.real, np.nan),
                         np.where(okinf, Linf, np.nan)[:, None]], axis=1)
    return w, Lv


def _nanargmin_rows(v: np.ndarray) -> np.ndarray:
    filled = np.where(np.isnan(v), np.inf, v)
    return np.argmin(filled, axis=1)


def _sorted_by_frequency(w: np.ndarray, *vals: np.ndarray) -> tuple:
    order = np.argsort(w, axis=1)  # NaN last, inf just before
    return tuple(np.take_along_axis(a, order, axis=1) for a in (w,) + vals)


def _crossover_figures(num_L: np.ndarray, den_L: np.ndarray, w_ref: np.ndarray) -> dict:
    """Gain, phase and delay margins of every crossover and the headline ones (rad/s, rad)."""
    rows = np.arange(num_L.shape[0])
    z = _loop_polys(num_L, den_L, w_ref)  # normalised once for both kinds of crossover
    # gain margin: nearest destabilising gain factor in log scale
    w_pc, L_pc = _phase_crossovers_z(*z, w_ref)
    with np.errstate(divide="ignore"):
        k = 1.0 / np.abs(L_pc)
        dist = np.abs(np.log(k))
    has_pc = np.any(np.isfinite(dist), axis=1)
    i = _nanargmin_rows(dist)
    # phase and delay margins over every gain crossover
    w_gc, L_gc = _gain_crossovers_z(*z, w_ref)
    pm = np.remainder(np.angle(L_gc), 2 * np.pi) - np.pi  # in [-pi, pi)
    has_gc = np.any(np.isfinite(w_gc), axis=1)
    j = _nanargmin_rows(np.abs(pm))
    with np.errstate(divide="ignore", invalid="ignore"):
        # a delay tau rotates L by -w tau: the lag that reaches -1 is pm mod 2 pi
        tau = np.remainder(pm, 2 * np.pi) / w_gc
    w_pc_s, k_s = _sorted_by_frequency(w_pc, k)
    w_gc_s, pm_s, tau_s = _sorted_by_frequency(w_gc, pm, tau)
    return dict(
        gm=np.where(has_pc, k[rows, i], np.inf),
        gm_w=np.where(has_pc, w_pc[rows, i], np.nan),
        pm=np.where(has_gc, pm[rows, j], np.inf),
        pm_w=np.where(has_gc, w_gc[rows, j], np.nan),
        dm=np.where(has_gc, np.nanmin(np.where(np.isfinite(tau), tau, np.inf), axis=1), np.inf),
        n_gc=np.sum(np.isfinite(w_gc), axis=1),
        n_pc=np.sum(~np.isnan(w_pc), axis=1),
        w_gc=w_gc_s, pm_list=pm_s, tau_list=tau_s, w_pc=w_pc_s, gm_list=k_s,
    )
