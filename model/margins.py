"""Batched frequency-domain analysis: peak gains, crossovers and stability margins.

:func:`margins` is the public entry for any proper rational loop (a
python-control transfer function or a :class:`~pmbc.model.poly.Rational`,
scalar or batched): every gain and phase crossover with its frequency
(MATLAB's ``allmargin`` list), the gain, phase, delay, modulus and disk
margins (any skew) and the closed-loop verdict, as an :class:`AllMargins`.
:func:`loop_margins` is the batch kernel behind ``ClosedLoop.metrics``.
Convention everywhere: ``L`` in negative-feedback form, instability at
``L = -1``; for the tube loop ``L = -sign K G_v``.

Everything works on stacked coefficient arrays ``(n, deg + 1)`` (one row per
sample) in frequency normalised by a per-sample reference ``w_ref`` (the
tube's bending-mode frequency), which keeps companion matrices well
conditioned even though the physical frequencies are ~5e3 rad/s.

Crossovers are exact: they are the positive real roots of polynomials in
``y = (w/w_ref)^2``, so a crossover far outside the 10 Hz-2.5 kHz band, or
several of them, are found like any other (the same idea as python-control's
``stability_margins`` for transfer functions, but for a whole batch at once).

Peaks are found on a log grid over eight decades around ``w_ref``
(``1e-5 .. 1e3 w_ref``, denser over the resonance band), plus a candidate at
the frequency of the least-damped poles of the function (a narrow peak
needs a lightly damped pole next to it, so it cannot hide between grid
points), each refined by a bracketed golden-section search, plus the exact
values at DC and at infinity. Every returned
value is an actual evaluation of the function, so it can only err low, by
the tolerance of the final bracket (relative 1e-9 in frequency).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from ._checks import json_safe
from .poly import pabs2_jw, pjw_parts, pmul, pneg_s, polyval_rows, pscale_s, roots_rows, stack

__all__ = ["peak_gain", "peak_gains", "gain_crossovers", "phase_crossovers", "infinite_gain_crossover",
           "Margins", "loop_margins", "AllMargins", "margins", "disk_gain_phase"]

_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0
# Grid in normalised frequency: eight decades (the piston pole and the
# designer's alpha sit near 1e-3 w_ref) at 10 points per decade, plus 1.6 %
# spacing over the resonance band (0.5-2 w_ref) where peaks of the loop crowd.
# The best few grid maxima and the least-damped poles seed the refinement.
_GRID = np.unique(np.concatenate([np.logspace(-5, 3, 81), np.geomspace(0.5, 2.0, 90)]))
_N_GRID_CANDIDATES = 2
_N_POLE_CANDIDATES = 2


def _cols(C: np.ndarray) -> list:
    return [C[:, j] for j in range(C.shape[1])]


def _normalise(C: np.ndarray, w_ref: np.ndarray) -> np.ndarray:
    """Rows of ``p(w_ref z)`` as polynomials in ``z``."""
    return stack(pscale_s(_cols(C), w_ref), C.shape[0])


def _abs2(C: np.ndarray, w_ref: np.ndarray) -> np.ndarray:
    """``|p(j w_ref sqrt(y))|^2`` as a polynomial in ``y`` (rows)."""
    return stack(pabs2_jw(_cols(_normalise(C, w_ref))), C.shape[0])


def _limit_at_infinity(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """``lim_{y->inf} P(y)/Q(y)`` per row, ignoring leading zero coefficients."""
    def lead(C):
        nz = C != 0
        first = np.argmax(nz, axis=1)
        deg = np.where(nz.any(axis=1), C.shape[1] - 1 - first, -1)
        return deg, C[np.arange(C.shape[0]), first]

    dp, lp = lead(P)
    dq, lq = lead(Q)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(dp < dq, 0.0, np.where(dp == dq, lp / lq, np.inf))


def _pole_brackets(poles: np.ndarray, w_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Brackets (normalised frequency) around the least-damped poles' frequencies."""
    with np.errstate(invalid="ignore", divide="ignore"):
        nu = np.abs(poles.imag) / w_ref[:, None]
        zeta = np.where(np.abs(poles) > 0, -poles.real / np.abs(poles), 1.0)
    usable = np.isfinite(nu) & np.isfinite(zeta) & (poles.imag > 0)
    key = np.where(usable, np.abs(zeta), np.inf)
    k = min(_N_POLE_CANDIDATES, poles.shape[1])
    order = np.argsort(key, axis=1)[:, :k]
    rows = np.arange(poles.shape[0])[:, None]
    nu = np.where(usable[rows, order], nu[rows, order], 1.0)
    half = np.minimum(2.0 * np.abs(zeta[rows, order]) + 1e-2, 0.9)
    half = np.where(usable[rows, order], half, 0.5)
    return nu * (1.0 - half), nu * (1.0 + half)


def peak_gains(nums: list[np.ndarray], den: np.ndarray, w_ref: np.ndarray,
               poles: np.ndarray | None = None, iterations: int = 20) -> list[tuple[np.ndarray, np.ndarray]]:
    """Peaks ``max_w |num(jw)/den(jw)|`` of several numerators over one denominator.

    Parameters
    ----------
    nums : list of ndarray (n, deg + 1)
        Stacked numerator coefficients, highest power first.
    den : ndarray (n, deg + 1)
        Common denominator (e.g. the closed-loop characteristic polynomial).
    w_ref : ndarray (n,)
        Frequency scale (rad/s) of each row.
    poles : ndarray (n, p), complex, optional
        Roots of ``den`` if known (saves an eigenvalue call).

    Returns
    -------
    list of (peak, w_peak)
        Per numerator: the largest gain, ``inf`` if ``den`` has a root on the
        imaginary axis, and its frequency in rad/s (0 for DC, ``inf`` for the
        high-frequency limit).
    """
    n = den.shape[0]
    scale = np.max(np.abs(_normalise(den, w_ref)), axis=1, keepdims=True) ** 2
    scale[scale == 0] = 1.0
    Q = _abs2(den, w_ref) / scale
    if poles is None:
        poles = roots_rows(den)
    on_axis = np.any(np.abs(poles.real) <= 1e-12 * np.maximum(np.abs(poles), w_ref[:, None]), axis=1)
    y_grid = (_GRID**2)[None, :]
    Q_grid = polyval_rows(Q, y_grid)
    lo_p, hi_p = _pole_brackets(poles, w_ref)
    rows = np.arange(n)
    out = []
    for num in nums:
        P = _abs2(num, w_ref) / scale
        with np.errstate(divide="ignore", invalid="ignore"):
            F_grid = polyval_rows(P, y_grid) / Q_grid
        F_grid = np.where(np.isfinite(F_grid), F_grid, -np.inf)
        i_top = _top_local_maxima(F_grid, _N_GRID_CANDIDATES)
        lo = np.concatenate([_GRID[np.maximum(i_top - 1, 0)], lo_p], axis=1)
        hi = np.concatenate([_GRID[np.minimum(i_top + 1, _GRID.size - 1)], hi_p], axis=1)
        nu_best, F_best = _golden_max(P, Q, lo, hi, iterations)
        with np.errstate(divide="ignore", invalid="ignore"):
            f0 = P[:, -1] / Q[:, -1]
        cand_nu = np.concatenate([nu_best, np.zeros((n, 1)), np.full((n, 1), np.inf)], axis=1)
        cand_F = np.concatenate([F_best, f0[:, None], _limit_at_infinity(P, Q)[:, None]], axis=1)
        cand_F = np.where(np.isnan(cand_F), -np.inf, cand_F)
        j = np.argmax(cand_F, axis=1)
        peak = np.where(on_axis, np.inf, np.sqrt(np.maximum(cand_F[rows, j], 0.0)))
        out.append((peak, cand_nu[rows, j] * w_ref))
    return out


def peak_gain(num: np.ndarray, den: np.ndarray, w_ref: np.ndarray,
              poles: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Peak of one ``num/den`` per row; see :func:`peak_gains`."""
    return peak_gains([num], den, w_ref, poles)[0]


def _top_local_maxima(F: np.ndarray, k: int) -> np.ndarray:
    """Indices ``(n, k)`` of the ``k`` largest local maxima of each row (grid ends included).

    Rows with fewer than ``k`` maxima repeat their best one.
    """
    score = F.copy()
    inner = score[:, 1:-1]
    inner[(F[:, 1:-1] < F[:, :-2]) | (F[:, 1:-1] < F[:, 2:])] = -np.inf
    score[F[:, 0] < F[:, 1], 0] = -np.inf
    score[F[:, -1] < F[:, -2], -1] = -np.inf
    rows = np.arange(F.shape[0])
    out = np.empty((F.shape[0], k), dtype=np.intp)
    for j in range(k):
        i = np.argmax(score, axis=1)
        out[:, j] = np.where(np.isfinite(score[rows, i]), i, out[:, 0] if j else i)
        score[rows, i] = -np.inf
    return out


def _golden_max(P: np.ndarray, Q: np.ndarray, lo: np.ndarray, hi: np.ndarray, iterations: int):
    """Golden-section search for the maximum of ``P(y)/Q(y)`` in each bracket.

    Brackets are given in normalised frequency and searched in ``y = nu^2``
    (no transcendental functions in the loop). Returns the best abscissa
    (normalised frequency) and value per bracket.
    """
    def f(y):
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            v = polyval_rows(P, y) / polyval_rows(Q, y)
        v[np.isnan(v)] = -np.inf
        return v

    a, b = lo * lo, hi * hi
    c = b - _GOLDEN * (b - a)
    d = a + _GOLDEN * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(iterations):
        left = fc >= fd
        b = np.where(left, d, b)
        a = np.where(left, a, c)
        probe = np.where(left, b - _GOLDEN * (b - a), a + _GOLDEN * (b - a))
        fp = f(probe)
        c_new, fc_new = np.where(left, probe, d), np.where(left, fp, fd)
        d, fd = np.where(left, c, probe), np.where(left, fc, fp)
        c, fc = c_new, fc_new
    # one parabolic step through c, (c + d)/2, d: golden section converges linearly,
    # a parabola through three points at a smooth maximum gains several digits
    m = 0.5 * (c + d)
    fm = f(m)
    h = 0.5 * (d - c)
    curv = fc - 2.0 * fm + fd
    with np.errstate(divide="ignore", invalid="ignore"):
        v = m + np.where(curv < 0, h * (fc - fd) / (2.0 * curv), 0.0)
    v = np.clip(np.where(np.isfinite(v), v, m), c - h, d + h)
    fv = f(v)
    ys = np.stack([c, d, m, v])
    fs = np.stack([fc, fd, fm, fv])
    k = np.argmax(fs, axis=0)
    return np.sqrt(np.take_along_axis(ys, k[None], 0)[0]), np.take_along_axis(fs, k[None], 0)[0]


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
    nz = _cols(_normalise(num_L, w_ref))
    dz = _cols(_normalise(den_L, w_ref))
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
    """
    nz, dz = _loop_polys(num_L, den_L, w_ref)
    n = num_L.shape[0]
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
    """
    nz, dz = _loop_polys(num_L, den_L, w_ref)
    n = num_L.shape[0]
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


@dataclass(frozen=True)
class Margins:
    """Stability margins of a batch of loops (arrays of shape ``(n,)``).

    Convention: ``L`` in negative-feedback form (instability where
    ``1 + L = 0``); for a :class:`~pmbc.model.ClosedLoop`, ``L = -sign K G_v``.

    Attributes
    ----------
    gain_margin : ratio by which the loop gain may change before instability;
        the crossing nearest to 1 in log scale. ``> 1``: an increase
        destabilises; ``< 1``: a decrease does. ``inf`` when no phase
        crossover exists.
    gain_margin_db : ``20 log10(gain_margin)`` (signed).
    gain_margin_hz : frequency of that phase crossover.
    phase_margin_deg : the phase margin of smallest magnitude over all gain
        crossovers, in degrees, with its sign (python-control's convention:
        ``angle(L) + 180`` wrapped into ``[-180, 180)``; negative means a
        phase *lead* of that size reaches -1).
    phase_margin_hz : frequency of that gain crossover.
    modulus_margin : ``1 / max |S|``, the distance of the Nyquist curve to -1;
        ``modulus_margin_hz`` where it is closest (0: at DC).
    disk_margin : symmetric disk margin alpha (Seiler, Packard & Gahinet 2020,
        sigma = 0): ``1 / max |S - 1/2|``; ``disk_margin_hz`` where it is set.
    disk_gain_margin_db, disk_phase_margin_deg : the gain and phase
        variations the disk guarantees together: gains in
        ``[(2 - a)/(2 + a), (2 + a)/(2 - a)]`` (symmetric in dB) and phases
        within ``+-2 atan(a/2)`` (see :func:`disk_gain_phase`).
    delay_margin_s : smallest pure delay that destabilises the loop.
    n_gain_crossovers, n_phase_crossovers : how many crossings were found.
    gain_crossovers_hz, phase_margins_deg : every gain crossover (``|L| = 1``)
        and its signed phase margin, ``(n, k)`` NaN-padded, ascending in
        frequency (MATLAB's ``allmargin`` list).
    phase_crossovers_hz, gain_margins : every phase crossover (``L`` real
        negative; 0 for DC, ``inf`` for the high-frequency limit) and its gain
        margin ``1/|L|``, ``(n, k)`` NaN-padded, ascending.

    All but the crossover counts are NaN for an unstable loop (a margin of an
    unstable loop is not a margin; :func:`margins` with ``raw=True`` gives
    the raw crossovers).
    """

    gain_margin: np.ndarray
    gain_margin_db: np.ndarray
    gain_margin_hz: np.ndarray
    phase_margin_deg: np.ndarray
    phase_margin_hz: np.ndarray
    modulus_margin: np.ndarray
    modulus_margin_hz: np.ndarray
    disk_margin: np.ndarray
    disk_margin_hz: np.ndarray
    disk_gain_margin_db: np.ndarray
    disk_phase_margin_deg: np.ndarray
    delay_margin_s: np.ndarray
    n_gain_crossovers: np.ndarray
    n_phase_crossovers: np.ndarray
    gain_crossovers_hz: np.ndarray
    phase_margins_deg: np.ndarray
    phase_crossovers_hz: np.ndarray
    gain_margins: np.ndarray


def _nanargmin_rows(v: np.ndarray) -> np.ndarray:
    filled = np.where(np.isnan(v), np.inf, v)
    return np.argmin(filled, axis=1)


def _sorted_by_frequency(w: np.ndarray, *vals: np.ndarray) -> tuple:
    order = np.argsort(w, axis=1)  # NaN last, inf just before
    return tuple(np.take_along_axis(a, order, axis=1) for a in (w,) + vals)


def _crossover_figures(num_L: np.ndarray, den_L: np.ndarray, w_ref: np.ndarray) -> dict:
    """Gain, phase and delay margins of every crossover and the headline ones (rad/s, rad)."""
    rows = np.arange(num_L.shape[0])
    # gain margin: nearest destabilising gain factor in log scale
    w_pc, L_pc = phase_crossovers(num_L, den_L, w_ref)
    with np.errstate(divide="ignore"):
        k = 1.0 / np.abs(L_pc)
        dist = np.abs(np.log(k))
    has_pc = np.any(np.isfinite(dist), axis=1)
    i = _nanargmin_rows(dist)
    # phase and delay margins over every gain crossover
    w_gc, L_gc = gain_crossovers(num_L, den_L, w_ref)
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


def disk_gain_phase(alpha, skew=0.0):
    """Gain interval and phase the disk margin ``alpha`` of skew ``sigma`` guarantees.

    Seiler, Packard & Gahinet (2020), "An introduction to disk margins",
    IEEE Control Systems Magazine: the loop tolerates every multiplicative
    perturbation ``f`` in the disk ``D(alpha, sigma) = {(1 + (1 - sigma)
    delta/2) / (1 - (1 + sigma) delta/2) : |delta| <= alpha}``. Its real-axis
    extremes (``delta = -+alpha``) give the gain interval

        ``g_min = (2 - alpha (1 - sigma)) / (2 + alpha (1 + sigma))``,
        ``g_max = (2 + alpha (1 - sigma)) / (2 - alpha (1 + sigma))``

    (``g_max = inf`` once ``alpha (1 + sigma) >= 2``: the "disk" is then a
    half plane or the outside of a circle; ``g_min`` is clipped at 0), and
    the unit circle meets the disk boundary at the phase ``phi`` with
    ``cos phi = (1 + g_min g_max) / (g_min + g_max)``, taken with the
    unclipped real-axis crossings (its limit ``g_min`` when ``g_max = inf``;
    180 deg when the whole unit circle is covered).
    For ``sigma = 0``: ``g_max = 1/g_min = (2 + alpha)/(2 - alpha)`` and
    ``phi = 2 atan(alpha/2)``.

    Parameters
    ----------
    alpha : float or ndarray
        Disk margin(s), ``>= 0``.
    skew : float
        ``sigma``: 0 balanced (``S - T``), 1 the sensitivity ``S``, -1 ``T``.

    Returns
    -------
    g_min, g_max, phi : arrays like ``alpha``
        Gain interval (ratios) and phase margin in radians.
    """
    a = np.asarray(alpha, dtype=float)
    sg = float(skew)
    with np.errstate(divide="ignore", invalid="ignore"):
        g_min_raw = (2 - a * (1 - sg)) / (2 + a * (1 + sg))
        top = 2 - a * (1 + sg)
        g_max_raw = np.where(top != 0, (2 + a * (1 - sg)) / np.where(top != 0, top, 1.0), np.inf)
        g_max = np.where(top > 0, g_max_raw, np.inf)
        # the boundary circle crosses the real axis at g_min_raw and g_max_raw (negative when the
        # covered set is the outside of a circle); the formula holds for both, its limit at inf is
        # g_min_raw. |c| > 1: the unit circle never meets the boundary, and since 1 is covered,
        # all of it is.
        c = np.where(np.isfinite(g_max_raw), (1 + g_min_raw * g_max_raw) / (g_min_raw + g_max_raw), g_min_raw)
    phi = np.where(np.abs(c) <= 1, np.arccos(np.clip(c, -1.0, 1.0)), np.pi)
    return np.maximum(g_min_raw, 0.0), g_max, phi


def loop_margins(num_L: np.ndarray, den_L: np.ndarray, w_ref: np.ndarray, stable: np.ndarray,
                 peak_S: np.ndarray, peak_S_half: np.ndarray, w_S: np.ndarray, w_S_half: np.ndarray) -> Margins:
    """All five margins of ``L = num_L/den_L`` for a batch (negative-feedback form).

    ``peak_S`` is ``max |S|`` of the sensitivity ``S = 1/(1 + L)`` and
    ``peak_S_half`` is ``max |(1 - L)/(1 + L)| = 2 max |S - 1/2|`` (from
    :func:`peak_gains` over the closed-loop characteristic polynomial), at
    the frequencies ``w_S`` and ``w_S_half`` (rad/s).
    """
    x = _crossover_figures(num_L, den_L, w_ref)
    disk = 2.0 / peak_S_half
    _, g_max, phi = disk_gain_phase(disk, 0.0)

    def unstable_nan(v):
        return np.where(stable if np.ndim(v) == 1 else stable[:, None], v, np.nan)

    with np.errstate(divide="ignore"):
        gm_db = 20 * np.log10(x["gm"])
        disk_gm = 20 * np.log10(g_max)
    return Margins(
        gain_margin=unstable_nan(x["gm"]),
        gain_margin_db=unstable_nan(gm_db),
        gain_margin_hz=unstable_nan(x["gm_w"] / (2 * np.pi)),
        phase_margin_deg=unstable_nan(np.degrees(x["pm"])),
        phase_margin_hz=unstable_nan(x["pm_w"] / (2 * np.pi)),
        modulus_margin=unstable_nan(1.0 / peak_S),
        modulus_margin_hz=unstable_nan(w_S / (2 * np.pi)),
        disk_margin=unstable_nan(disk),
        disk_margin_hz=unstable_nan(w_S_half / (2 * np.pi)),
        disk_gain_margin_db=unstable_nan(disk_gm),
        disk_phase_margin_deg=unstable_nan(np.degrees(phi)),
        delay_margin_s=unstable_nan(x["dm"]),
        n_gain_crossovers=x["n_gc"],
        n_phase_crossovers=x["n_pc"],
        gain_crossovers_hz=unstable_nan(x["w_gc"] / (2 * np.pi)),
        phase_margins_deg=unstable_nan(np.degrees(x["pm_list"])),
        phase_crossovers_hz=unstable_nan(x["w_pc"] / (2 * np.pi)),
        gain_margins=unstable_nan(x["gm_list"]),
    )


#: Closed-loop poles count as stable only if Re(p) < -_STABILITY_TOL * w_ref;
#: the same rule as ``pmbc.model.loop.STABILITY_TOL`` (a test holds them equal).
_STABILITY_TOL = 1e-10


@dataclass(frozen=True)
class AllMargins:
    """Every margin of a rational loop ``L`` (negative-feedback form, ``1 + L = 0``).

    Returned by :func:`margins`. For one loop the scalar fields are floats
    and the crossover lists 1-D arrays (ascending in frequency); for a batch
    of ``n`` loops the scalar fields are ``(n,)`` arrays and the lists
    ``(n, k)`` arrays, NaN-padded.

    Attributes
    ----------
    stable : closed-loop verdict from the roots of ``num + den`` (all in the
        open left half plane; a closed loop that loses a pole, ``L(inf) = -1``,
        is not stable).
    max_real_pole : largest real part of the closed-loop poles (rad/s).
    raw : False: every figure of an unstable loop is NaN. True (asked for):
        the figures of unstable loops are kept as raw crossover values, which
        are not margins; ``stable`` says which rows they are.
    gain_margin, gain_margin_db, gain_margin_hz : the phase crossover whose
        gain factor ``1/|L|`` is nearest 1 in log scale (``< 1``: a decrease
        destabilises); ``inf`` when there is none.
    phase_margin_deg, phase_margin_hz : the gain crossover of smallest
        ``|PM|``, signed (``angle(L) + 180`` in ``[-180, 180)``, as in
        python-control); ``inf`` when there is none.
    delay_margin_s : smallest destabilising pure delay over the gain crossovers.
    modulus_margin, modulus_margin_hz : ``1 / max |S|``, ``S = 1/(1 + L)``,
        over all frequencies including DC (0 Hz) and infinity (``inf``).
    disk_skew : the skew ``sigma`` asked for.
    disk_margin, disk_margin_hz : ``alpha = 1 / max |S + (sigma - 1)/2|``
        (Seiler, Packard & Gahinet 2020) and where it is set.
    disk_gain_min, disk_gain_max, disk_gain_min_db, disk_gain_max_db : the
        gain interval the disk guarantees (ratio and dB).
    disk_phase_margin_deg : the phase the disk guarantees, ``+-`` this.
    gain_crossovers_hz, phase_margins_deg, delay_margins_s : every finite
        gain crossover (``|L| = 1``) with its signed phase margin and delay
        margin.
    gain_crossover_at_infinity : ``|L(jw)| -> 1`` as ``w -> inf``; reported
        here, not as a crossover (no phase or delay margin exists there).
    phase_crossovers_hz, gain_margins, gain_margins_db : every phase crossover
        (``L`` real and negative; 0 for DC, ``inf`` for the high-frequency
        limit) with its gain margin ``1/|L|``.
    """

    stable: Any
    max_real_pole: Any
    raw: bool
    gain_margin: Any
    gain_margin_db: Any
    gain_margin_hz: Any
    phase_margin_deg: Any
    phase_margin_hz: Any
    delay_margin_s: Any
    modulus_margin: Any
    modulus_margin_hz: Any
    disk_skew: float
    disk_margin: Any
    disk_margin_hz: Any
    disk_gain_min: Any
    disk_gain_max: Any
    disk_gain_min_db: Any
    disk_gain_max_db: Any
    disk_phase_margin_deg: Any
    gain_crossovers_hz: Any
    phase_margins_deg: Any
    delay_margins_s: Any
    gain_crossover_at_infinity: Any
    phase_crossovers_hz: Any
    gain_margins: Any
    gain_margins_db: Any

    def __post_init__(self):
        if not np.isfinite(self.disk_skew):
            raise ValueError(f"disk_skew must be a finite real number, got {self.disk_skew!r}")

    @property
    def batch_size(self) -> int | None:
        """Number of loops, or None for a single loop."""
        return None if np.ndim(self.stable) == 0 else int(np.size(self.stable))

    def to_dict(self) -> dict:
        """All fields as JSON-safe values (NaN -> None, inf -> "inf")."""
        return json_safe({f.name: getattr(self, f.name) for f in fields(self)})

    def __repr__(self) -> str:
        if self.batch_size is not None:
            return (f"AllMargins(batch of {self.batch_size} loops, {int(np.sum(self.stable))} stable, "
                    f"disk skew {self.disk_skew:g}; fields are arrays)")

        def lst(v):
            return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"

        flag = "" if self.stable else (" (raw: unstable loop, not margins)" if self.raw else "")
        return (
            f"AllMargins(stable={bool(self.stable)}{flag}, "
            f"gain {self.gain_margin:.4g} ({self.gain_margin_db:.3g} dB) at {self.gain_margin_hz:.4g} Hz, "
            f"phase {self.phase_margin_deg:.4g} deg at {self.phase_margin_hz:.4g} Hz, "
            f"delay {self.delay_margin_s:.4g} s, modulus {self.modulus_margin:.4g} at {self.modulus_margin_hz:.4g} Hz, "
            f"disk {self.disk_margin:.4g} (skew {self.disk_skew:g}): gain [{self.disk_gain_min:.4g}, "
            f"{self.disk_gain_max:.4g}], phase +-{self.disk_phase_margin_deg:.4g} deg; "
            f"gain crossovers {lst(self.gain_crossovers_hz)} Hz with PM {lst(self.phase_margins_deg)} deg, "
            f"phase crossovers {lst(self.phase_crossovers_hz)} Hz with GM {lst(self.gain_margins)})"
        )


def _loop_coefficients(L) -> tuple[np.ndarray, np.ndarray, bool]:
    """``(num, den)`` rows ``(n, deg + 1)`` of a transfer function or Rational, and whether batched."""
    from .poly import Rational

    if isinstance(L, Rational):
        try:
            num, den = stack(L.num), stack(L.den)
        except ValueError as exc:
            raise ValueError(f"L's coefficients are not numeric: {exc}") from None
        batched = num.ndim == 2 or den.ndim == 2
        n = num.shape[0] if num.ndim == 2 else (den.shape[0] if den.ndim == 2 else 1)
        num, den = stack(list(L.num), n), stack(list(L.den), n)
    else:
        try:
            import control
        except ImportError:  # pragma: no cover - python-control is a dependency
            control = None
        if control is not None and isinstance(L, control.StateSpace):
            L = control.tf(L)
        if control is None or not isinstance(L, control.TransferFunction):
            raise ValueError(
                f"L must be a control.TransferFunction (or StateSpace) or a pmbc.model.Rational, "
                f"got {type(L).__name__}")
        if L.ninputs != 1 or L.noutputs != 1:
            raise ValueError(f"L must be SISO, got {L.noutputs} outputs x {L.ninputs} inputs")
        if not L.isctime():
            raise ValueError(f"L must be continuous-time, got a discrete system with dt = {L.dt}")
        num = np.atleast_2d(np.asarray(L.num[0][0], dtype=float))
        den = np.atleast_2d(np.asarray(L.den[0][0], dtype=float))
        batched = False
    if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))):
        raise ValueError("L has NaN or infinite coefficients; give finite numbers")
    return num, den, batched


def _degree(C: np.ndarray) -> np.ndarray:
    nz = C != 0
    return np.where(nz.any(axis=1), C.shape[1] - 1 - np.argmax(nz, axis=1), -1)


def _default_w_ref(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """Geometric mean of the magnitudes of the nonzero poles and zeros (Vieta), else 1.

    It centres the peak-search grid and keeps the companion matrices
    balanced without an eigenvalue call.
    """
    logs = np.zeros(num.shape[0])
    count = np.zeros(num.shape[0])
    for C in (num, den):
        nz = C != 0
        has = nz.any(axis=1)
        first = np.argmax(nz, axis=1)
        last = C.shape[1] - 1 - np.argmax(nz[:, ::-1], axis=1)
        rows = np.arange(C.shape[0])
        k = np.where(has, last - first, 0)  # number of nonzero roots
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.abs(C[rows, last] / C[rows, first])
        ok = k > 0
        logs += np.where(ok, np.log(np.where(ok, ratio, 1.0)), 0.0)
        count += k
    return np.where(count > 0, np.exp(logs / np.maximum(count, 1)), 1.0)


def margins(L, *, skew: float = 0.0, raw: bool = False, w_ref=None) -> AllMargins:
    """Every gain and phase crossover and every margin of a proper rational loop.

    MATLAB's ``allmargin`` for one loop or a batch: all gain crossovers with
    their phase and delay margins, all phase crossovers with their gain
    margins, the headline gain, phase, delay and modulus margins, the disk
    margin of any skew with the gain interval and phase it implies, and the
    closed-loop stability verdict from the roots of ``1 + L``. Crossovers are
    roots of polynomials in ``w^2`` (exact up to rounding, any number of
    them, far outside any grid); peaks of ``|S|`` and of the disk function
    are found by :func:`peak_gains`.

    Parameters
    ----------
    L : control.TransferFunction, control.StateSpace or Rational
        The loop gain in negative-feedback form (instability at ``L = -1``);
        for a :class:`~pmbc.model.ClosedLoop` that is ``loop.transfer("L")``
        (``-sign K G_v``). A Rational may have ``(n,)`` coefficient arrays (a
        batch). Proper: ``deg num <= deg den``; continuous time, SISO.
    skew : float
        Disk-margin skew ``sigma`` (0 balanced, 1 the sensitivity, -1 the
        complementary sensitivity).
    raw : bool
        Keep the crossover figures of loops that are unstable in closed loop
        (flagged by ``stable`` and ``raw``); by default they are NaN.
    w_ref : float or ndarray (n,), optional
        Frequency scale (rad/s) that normalises the polynomials and centres
        the peak search; default the geometric mean of the loop's nonzero
        poles' and zeros' magnitudes.

    Returns
    -------
    AllMargins
        Frequencies in Hz, angles in degrees, delays in seconds.

    Raises
    ------
    ValueError
        For an improper, MIMO, discrete-time or non-numeric loop, or a
        non-finite skew or ``w_ref``.
    """
    from ._checks import check_real

    skew = check_real("skew", skew)
    if not isinstance(raw, (bool, np.bool_)):
        raise ValueError(f"raw must be True or False, got {raw!r}")
    num, den, batched = _loop_coefficients(L)
    n = den.shape[0]
    dn, dd = _degree(num), _degree(den)
    if np.any(dd < 0):
        i = int(np.flatnonzero(dd < 0)[0])
        raise ValueError(f"L's denominator is zero (row {i}); give a nonzero denominator")
    if np.any(dn > dd):
        i = int(np.flatnonzero(dn > dd)[0])
        raise ValueError(f"L is improper (row {i}: numerator degree {dn[i]} > denominator degree {dd[i]}); "
                         "margins need a proper loop")
    num, den = _right_align(n, num, den)
    if w_ref is None:
        w_ref = _default_w_ref(num, den)
    else:
        w_ref = np.broadcast_to(check_real("w_ref", w_ref, lo=0.0, allow_array=True), (n,)).copy()
    char = num + den
    poles = roots_rows(_normalise(char, w_ref)) * w_ref[:, None]
    n_poles = np.sum(~np.isnan(poles), axis=1)
    with np.errstate(invalid="ignore"):
        stable = (n_poles == dd) & np.all(np.isnan(poles) | (poles.real < -_STABILITY_TOL * w_ref[:, None]), axis=1)
        max_re = np.nanmax(np.where(np.isnan(poles), -np.inf, poles.real), axis=1) if poles.shape[1] else \
            np.full(n, -np.inf)
    disk_num = (1.0 + skew) * den + (skew - 1.0) * num
    (pk_S, w_S), (pk_D, w_D) = peak_gains([den, disk_num], char, w_ref, poles=poles)
    x = _crossover_figures(num, den, w_ref)
    with np.errstate(divide="ignore"):
        alpha = 2.0 / pk_D
        g_min, g_max, phi = disk_gain_phase(alpha, skew)
        db = {k: 20 * np.log10(v) for k, v in (("gm", x["gm"]), ("g_min", g_min), ("g_max", g_max),
                                                ("gm_list", x["gm_list"]))}
    at_inf = infinite_gain_crossover(num, den, w_ref)
    keep = np.ones(n, bool) if raw else stable

    def out(v, as_list=False):
        v = np.where(keep[:, None] if np.ndim(v) == 2 else keep, v, np.nan)
        if batched:
            return v
        v = v[0]
        return v[~np.isnan(v)] if as_list else float(v)

    hz = 1 / (2 * np.pi)
    return AllMargins(
        stable=stable if batched else bool(stable[0]),
        max_real_pole=max_re if batched else float(max_re[0]),
        raw=bool(raw),
        gain_margin=out(x["gm"]), gain_margin_db=out(db["gm"]), gain_margin_hz=out(x["gm_w"] * hz),
        phase_margin_deg=out(np.degrees(x["pm"])), phase_margin_hz=out(x["pm_w"] * hz),
        delay_margin_s=out(x["dm"]),
        modulus_margin=out(1.0 / pk_S), modulus_margin_hz=out(w_S * hz),
        disk_skew=skew, disk_margin=out(alpha), disk_margin_hz=out(w_D * hz),
        disk_gain_min=out(g_min), disk_gain_max=out(g_max),
        disk_gain_min_db=out(db["g_min"]), disk_gain_max_db=out(db["g_max"]),
        disk_phase_margin_deg=out(np.degrees(phi)),
        gain_crossovers_hz=out(x["w_gc"] * hz, True), phase_margins_deg=out(np.degrees(x["pm_list"]), True),
        delay_margins_s=out(x["tau_list"], True),
        gain_crossover_at_infinity=at_inf if batched else bool(at_inf[0]),
        phase_crossovers_hz=out(x["w_pc"] * hz, True), gain_margins=out(x["gm_list"], True),
        gain_margins_db=out(db["gm_list"], True),
    )
