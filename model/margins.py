"""Batched frequency-domain analysis: peak gains, crossovers and stability margins.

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

from dataclasses import dataclass

import numpy as np

from .poly import pabs2_jw, pjw_parts, pmul, pneg_s, polyval_rows, pscale_s, roots_rows, stack

__all__ = ["peak_gain", "peak_gains", "gain_crossovers", "phase_crossovers", "Margins", "loop_margins"]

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
    ``cos phi = (1 + g_min g_max) / (g_min + g_max)`` (the limit ``g_min``
    when ``g_max = inf``; 180 deg when the whole unit circle is inside).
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
        g_min = np.maximum((2 - a * (1 - sg)) / (2 + a * (1 + sg)), 0.0)
        top = 2 - a * (1 + sg)
        g_max_raw = np.where(top != 0, (2 + a * (1 - sg)) / np.where(top != 0, top, 1.0), np.inf)
        g_max = np.where(top > 0, g_max_raw, np.inf)
        # the boundary circle passes through g_min and g_max_raw (negative when the set is
        # the outside of a circle); the formula holds for both, its limit at inf is g_min
        c = np.where(np.isfinite(g_max_raw), (1 + g_min * g_max_raw) / (g_min + g_max_raw), g_min)
    phi = np.arccos(np.clip(np.where(np.isnan(c), -1.0, c), -1.0, 1.0))
    return g_min, g_max, phi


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
