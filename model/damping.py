"""Damping of the bending resonance: the reduction of the *resonant* peak (Figs. 4 and 8).

The paper's "about 25 dB" (Figs. 4 and 8) is the drop of the resonant peak of
the tube when the loop is closed, not the ratio of the largest gains over all
frequencies: with the positive-feedback design of section 5 the closed loop's
largest gain sits at DC (``|T_d(0)/G_dq(0)| = 7.8``, +17.9 dB, an artefact of
eq. (4)), which would make an all-frequency ratio a statement about the static
gain. pmbc therefore keeps three figures apart:

- ``damping_db``: resonant-peak reduction over the *resonance band* below;
- ``peak_gain_change_db``: the all-frequency peak ratio;
- ``dc_gain_change_db``: the static gain change.

Resonance band (defined from the poles, never a fixed Hz range). Let
``w_b = sqrt(a2)`` be the natural frequency of the open-loop bending mode
(the modulus of its pole pair). The closed-loop modes it splits into are the
closed-loop complex poles (``Im p > 0``) whose natural frequency ``|p|`` lies
within one octave of ``w_b`` (``w_b/2 <= |p| <= 2 w_b``); the shunt of eq. (6)
carries the bending mode's own components, so the paper loop splits the
859 Hz mode into 786 Hz and 940 Hz modes. With ``w_min``/``w_max`` the lowest
and highest natural frequency among ``w_b`` and those modes, the band is

    [w_min / sqrt(2), sqrt(2) w_max],

half an octave beyond the outermost mode: a second-order mode with damping
ratio ``zeta <= 1/2`` peaks at ``w_n sqrt(1 - 2 zeta^2) >= w_n / sqrt(2)``,
so every member's resonant peak lies inside, while the static gain rise of a
positive-feedback loop (below 2 Hz for the paper design) lies far outside.

The band peak of ``|num/den|`` is found on a log-spaced grid across the band
plus one bracket around each member pole (``Im p +- 3 |Re p|``), and the band
edges themselves: vectorised over a batch of rows, no loop over samples.
Each bracket is refined by a safeguarded Newton iteration on
``d ln|H|^2 / d nu = 0`` with the exact derivatives of the even polynomials
(``|H|^2 = P(nu)/Q(nu)``, ``nu = (w/w_ref)^2``), kept inside a sub-bracket
on which the derivative changes sign from + to - (a bisection step wherever
Newton would leave it), so it can only end at a maximum inside the bracket;
a bracket without that sign change, or one Newton does not finish, is
searched by golden section instead. A bracket spanning the whole band (a
pole outside it) first takes a few golden-section steps, so Newton finishes
the search golden section would make. Every returned value is an evaluation
of ``|H|``, so it errs low only; near a flat maximum Newton and golden
section agree to ~1e-10 relative in the value.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from . import kernels, kernels_loop
from ._checks import json_safe
from .newton import bracketed_newton_max
from .poly import polyval_rows_d2

__all__ = ["ResonancePeak", "resonance_band", "band_peak", "resonance_peaks", "resonance_damping"]

#: Closed-loop modes within this factor of the bending frequency belong to the band.
MODE_FACTOR = 2.0
#: The band extends this factor beyond its outermost mode.
EDGE_FACTOR = np.sqrt(2.0)
_N_GRID = 32
_ITER = 22
_INVPHI = (np.sqrt(5.0) - 1.0) / 2.0
#: Golden-section steps before Newton on a bracket spanning the whole band (a pole outside it):
#: they leave one local maximum in the bracket, the one golden section would go on to find.
_PREFIX = 6
#: Newton steps at most per bracket, and the relative step that ends them.
_NEWTON = 40
_NEWTON_TOL = 1e-7


@dataclass(frozen=True)
class ResonancePeak:
    """Resonant peaks of one open-loop/closed-loop pair over the resonance band.

    Fields are ``(n,)`` arrays (one entry per row of the batch).

    Attributes
    ----------
    damping_db : ``20 log10(open_peak / closed_peak)``.
    band_lo_rad_s, band_hi_rad_s : the resonance band (see the module notes).
    open_peak, open_w_rad_s : largest open-loop gain in the band and where.
    closed_peak, closed_w_rad_s : largest closed-loop gain in the band and where.
    """

    damping_db: Any
    band_lo_rad_s: Any
    band_hi_rad_s: Any
    open_peak: Any
    open_w_rad_s: Any
    closed_peak: Any
    closed_w_rad_s: Any

    def to_dict(self) -> dict:
        """Every field, JSON-safe (arrays as lists, non-finite values as None).

        Returns
        -------
        dict
            Field name -> value, as written to a run's results.
        """
        return {f.name: json_safe(getattr(self, f.name)) for f in fields(self)}


def resonance_band(w_bend: np.ndarray, closed_poles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The resonance band ``[w_lo, w_hi]`` (rad/s) of each row, from the poles.

    Parameters
    ----------
    w_bend : ndarray (n,)
        Natural frequency of the open-loop bending mode, ``sqrt(a2)`` (rad/s).
    closed_poles : ndarray (n, p), complex
        Closed-loop poles (rad/s); NaN entries are ignored.

    Returns
    -------
    (w_lo, w_hi) : ndarray (n,) each
        ``[w_min / sqrt(2), sqrt(2) w_max]`` over the bending mode and the
        closed-loop complex modes within one octave of it (module notes).
    """
    w_b = np.asarray(w_bend, float)
    P = np.atleast_2d(np.asarray(closed_poles, complex))
    wn = np.abs(P)
    with np.errstate(invalid="ignore"):
        member = (P.imag > 0) & (wn >= w_b[:, None] / MODE_FACTOR) & (wn <= w_b[:, None] * MODE_FACTOR)
    w_min = np.minimum(w_b, np.min(np.where(member, wn, np.inf), axis=1))
    w_max = np.maximum(w_b, np.max(np.where(member, wn, -np.inf), axis=1))
    return w_min / EDGE_FACTOR, w_max * EDGE_FACTOR


def _even_odd(C: np.ndarray, w_ref: np.ndarray, powers: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients (in ``nu = z^2``, highest first) of ``E``, ``O`` with ``p(jz w_ref) = E(nu) + j z O(nu)``.

    ``s^k = (jz)^k``: even powers give ``(-nu)^(k/2)``, odd ones ``j z (-nu)^((k-1)/2)``, so the
    magnitude follows in real arithmetic, half the degree (no complex numbers). ``powers``
    holds ``w_ref ** k`` (:func:`_powers`) of at least the degree of ``C``, if already taken.
    """
    d = C.shape[1] - 1
    k = np.arange(d, -1, -1)  # power of each column
    Cz = C * (_powers(w_ref, d) if powers is None else powers[:, powers.shape[1] - d - 1:])
    sign = np.where((k // 2) % 2 == 0, 1.0, -1.0)
    even, odd = Cz[:, k % 2 == 0] * sign[k % 2 == 0], Cz[:, k % 2 == 1] * sign[k % 2 == 1]
    return even, (odd if odd.shape[1] else np.zeros((C.shape[0], 1)))


def _powers(w_ref: np.ndarray, d: int, copies: int = 1) -> np.ndarray:
    """``w_ref ** k`` per row for ``k = d .. 0`` (the table of :func:`_even_odd`).

    With ``copies > 1`` the rows of ``w_ref`` repeat with period ``n / copies`` (a stacked
    call over one band): the powers are taken for one period and repeated, the same values.
    """
    k = np.arange(d, -1, -1)
    m = w_ref.shape[0] // copies
    table = w_ref[:m, None] ** k[None, :]
    return np.tile(table, (copies, 1)) if copies > 1 else table


def _mag2(eo: tuple[np.ndarray, np.ndarray], nu: np.ndarray) -> np.ndarray:
    """``|p(jz)|^2 = E(nu)^2 + nu O(nu)^2`` by two real Horner schemes, rows broadcast over ``nu``."""
    out = []
    for C in eo:
        acc = np.broadcast_to(C[:, :1], nu.shape).copy()
        for j in range(1, C.shape[1]):
            acc *= nu
            acc += C[:, j:j + 1]
        out.append(acc)
    return out[0] ** 2 + nu * out[1] ** 2


def _gain2(num_eo, den_eo, x: np.ndarray, w_ref: np.ndarray) -> np.ndarray:
    """``|num/den|^2`` at ``w = exp(x)`` (rad/s), per row; non-finite values become ``-inf``."""
    nu = np.exp(2.0 * x) / (w_ref * w_ref)[:, None]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        g = _mag2(num_eo, nu) / _mag2(den_eo, nu)
    return np.where(np.isfinite(g), g, -np.inf)


def band_peak(num: np.ndarray, den: np.ndarray, w_lo: np.ndarray, w_hi: np.ndarray,
              poles: np.ndarray | None = None, _copies: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Largest ``|num(jw)/den(jw)|`` for ``w`` in ``[w_lo, w_hi]``, per row.

    Parameters
    ----------
    num, den : ndarray (n, deg + 1)
        Stacked coefficients, highest power first.
    w_lo, w_hi : ndarray (n,)
        Band edges in rad/s, ``0 < w_lo < w_hi``.
    poles : ndarray (n, p), complex, optional
        Poles near which a narrow peak may hide (lightly damped modes): each
        pole with ``Im p`` in the band gets its own bracket.
    _copies : int
        Internal: the rows of ``w_lo`` and ``w_hi`` repeat with period ``n / _copies``
        (:func:`_stacked_band_peaks`), so the scale's powers are taken once per period.

    Returns
    -------
    (peak, w_peak) : ndarray (n,) each
        The gain (not squared) and its frequency in rad/s.
    """
    num, den = np.atleast_2d(num).astype(float), np.atleast_2d(den).astype(float)
    n = den.shape[0]
    w_lo = np.broadcast_to(np.asarray(w_lo, float), (n,))
    w_hi = np.broadcast_to(np.asarray(w_hi, float), (n,))
    w_ref = np.sqrt(w_lo * w_hi)
    powers = _powers(w_ref, max(num.shape[1], den.shape[1]) - 1, _copies)
    num_eo, den_eo = _even_odd(num, w_ref, powers), _even_odd(den, w_ref, powers)
    x_lo, x_hi = np.log(w_lo), np.log(w_hi)
    lo_p, hi_p, wide_p = np.empty((n, 0)), np.empty((n, 0)), np.empty((n, 0), bool)
    if poles is not None:
        P = np.atleast_2d(np.asarray(poles, complex))
        P = P[:, np.any(P.imag > 0, axis=0)]  # one bracket per upper-half-plane pole column
        with np.errstate(invalid="ignore", divide="ignore"):
            keep = (P.imag > 0) & (P.imag >= w_lo[:, None]) & (P.imag <= w_hi[:, None])
            rel = 3.0 * np.abs(P.real) / P.imag
            c = np.log(np.where(keep, P.imag, w_ref[:, None]))
            lo_p = np.where(keep, np.maximum(c - rel, x_lo[:, None]), x_lo[:, None])
            hi_p = np.where(keep, np.minimum(c + rel, x_hi[:, None]), x_hi[:, None])
            wide_p = ~keep  # the bracket is the whole band
    t = np.linspace(0.0, 1.0, _N_GRID)
    if kernels.ENABLED:
        return kernels_loop.band_peak_rows(num_eo, den_eo, w_ref, x_lo, x_hi, t, lo_p, hi_p, wide_p,
                                           _ITER, _INVPHI, _PREFIX, _NEWTON, _NEWTON_TOL)
    grid = x_lo[:, None] + (x_hi - x_lo)[:, None] * t[None, :]
    g = _gain2(num_eo, den_eo, grid, w_ref)
    i = np.argmax(g, axis=1)
    a = np.column_stack([grid[np.arange(n), np.maximum(i - 1, 0)], lo_p])
    b = np.column_stack([grid[np.arange(n), np.minimum(i + 1, _N_GRID - 1)], hi_p])
    wide = np.column_stack([np.zeros(n, bool), wide_p])
    # Newton from the bracket's middle, or where a few golden steps over the whole band left off
    a_k, b_k, c1, c2, f1, f2 = _golden_log(num_eo, den_eo, w_ref, a, b, _PREFIX)
    x0 = np.where(wide, np.where(f1 >= f2, c1, c2), 0.5 * (a + b))
    x_n, f_n, ok = _newton_log(num_eo, den_eo, w_ref, x0, np.where(wide, a_k, a), np.where(wide, b_k, b),
                               np.where(wide, np.maximum(f1, f2), -np.inf))
    c1, c2, f1, f2 = x_n.copy(), x_n.copy(), f_n.copy(), f_n.copy()
    r, k = np.nonzero(~ok)  # golden section where Newton failed
    if r.size:
        pick = tuple(C[r] for C in num_eo), tuple(C[r] for C in den_eo)
        gold = _golden_log(*pick, w_ref[r], a[r, k][:, None], b[r, k][:, None], _ITER)[2:]
        c1[r, k], c2[r, k], f1[r, k], f2[r, k] = (v[:, 0] for v in gold)
    cand_x = np.concatenate([c1, c2, grid], axis=1)
    cand_g = np.concatenate([f1, f2, g], axis=1)
    j = np.argmax(cand_g, axis=1)
    rows = np.arange(n)
    return np.sqrt(np.maximum(cand_g[rows, j], 0.0)), np.exp(cand_x[rows, j])


def _golden_log(num_eo, den_eo, w_ref: np.ndarray, a: np.ndarray, b: np.ndarray, iterations: int):
    """Golden-section search of ``|num/den|^2`` in ``ln w`` per bracket (numpy reference of the kernel).

    Returns the final bracket ``(a, b)``, its two interior points and their squared gains.
    """
    c1 = b - _INVPHI * (b - a)
    c2 = a + _INVPHI * (b - a)
    f1 = _gain2(num_eo, den_eo, c1, w_ref)
    f2 = _gain2(num_eo, den_eo, c2, w_ref)
    for _ in range(iterations):
        left = f1 >= f2  # the maximum lies in [a, c2]
        b = np.where(left, c2, b)
        a = np.where(left, a, c1)
        c2n = np.where(left, c1, a + _INVPHI * (b - a))
        c1n = np.where(left, b - _INVPHI * (b - a), c2)
        f_new = _gain2(num_eo, den_eo, np.where(left, c1n, c2n), w_ref)
        f1, f2 = np.where(left, f_new, f2), np.where(left, f1, f_new)
        c1, c2 = c1n, c2n
    return a, b, c1, c2, f1, f2


def _mag2_d2(eo: tuple, nu: np.ndarray) -> tuple:
    """``P = E^2 + nu O^2`` (:func:`_mag2`) and its first two derivatives in ``nu``."""
    e, e1, e2 = polyval_rows_d2(eo[0], nu)
    o, o1, o2 = polyval_rows_d2(eo[1], nu)
    P = e * e + nu * (o * o)
    P1 = 2.0 * e * e1 + o * o + 2.0 * nu * o * o1
    P2 = 2.0 * (e1 * e1 + e * e2) + 4.0 * o * o1 + 2.0 * nu * (o1 * o1 + o * o2)
    return P, P1, P2


def _slope(num_eo, den_eo, nu: np.ndarray) -> np.ndarray:
    """``d ln F / d nu`` of ``F = |num/den|^2`` alone, from first derivatives only."""
    def parts(eo):
        (e, e1, _), (o, o1, _) = (polyval_rows_d2(C, nu) for C in eo)
        return e * e + nu * (o * o), 2.0 * e * e1 + o * o + 2.0 * nu * o * o1

    P, P1 = parts(num_eo)
    Q, Q1 = parts(den_eo)
    return P1 / P - Q1 / Q


def _newton_log(num_eo, den_eo, w_ref: np.ndarray, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                f_ref: np.ndarray):
    """Safeguarded Newton steps to a maximum of ``|num/den|^2`` per bracket (numpy reference of the kernel).

    Newton on ``h = d ln F / d nu = 0`` (``F = P/Q`` in ``nu = (w/w_ref)^2``, exact derivatives of
    the even polynomials ``P``, ``Q``) from ``x0 = ln w``, kept inside a bracket on which ``h``
    falls from positive to negative (so it holds a maximum): each point shrinks the bracket by
    the sign of ``h``, and where a Newton step would leave it, or ``ln F`` is not concave, the
    step is a bisection. The search succeeds when a step falls below ``_NEWTON_TOL`` relative
    within ``_NEWTON`` steps and the value is at least ``f_ref`` and the start's. Returns ``ln w``,
    ``F`` and the success mask; brackets without the sign change, or failed, fall back to golden
    section.
    """
    w2 = (w_ref * w_ref)[:, None]
    with np.errstate(all="ignore"):
        nu, a, b = np.exp(2.0 * x0) / w2, np.exp(2.0 * lo) / w2, np.exp(2.0 * hi) / w2

        def logderiv(v):
            P, P1, P2 = _mag2_d2(num_eo, v)
            Q, Q1, Q2 = _mag2_d2(den_eo, v)
            p1, q1 = P1 / P, Q1 / Q
            return P / Q, p1 - q1, (P2 / P - p1 * p1) - (Q2 / Q - q1 * q1)

        active = (_slope(num_eo, den_eo, a) > 0) & (_slope(num_eo, den_eo, b) < 0)
        nu, F, ok = bracketed_newton_max(logderiv, nu, a, b, active, f_ref, _NEWTON, _NEWTON_TOL)
        return 0.5 * np.log(nu * w2), F, ok


def _pad(C: np.ndarray, width: int) -> np.ndarray:
    C = np.atleast_2d(np.asarray(C, float))
    return np.concatenate([np.zeros((C.shape[0], width - C.shape[1])), C], axis=1) if C.shape[1] < width else C


def _stacked_band_peaks(problems: list, w_lo: np.ndarray, w_hi: np.ndarray) -> list:
    """:func:`band_peak` of several (num, den, poles) over the same band in one stacked call."""
    n = w_lo.size
    width = max(max(np.atleast_2d(num).shape[1], np.atleast_2d(den).shape[1]) for num, den, _ in problems)
    n_p = max(np.atleast_2d(P).shape[1] for _, _, P in problems)
    nums = [np.broadcast_to(_pad(num, width), (n, width)) for num, _, _ in problems]
    dens = [np.broadcast_to(_pad(den, width), (n, width)) for _, den, _ in problems]
    poles = []
    for _, _, P in problems:
        P = np.broadcast_to(np.atleast_2d(np.asarray(P, complex)), (n, np.atleast_2d(P).shape[1]))
        poles.append(np.concatenate([P, np.full((n, n_p - P.shape[1]), np.nan + 0j)], axis=1))
    k = len(problems)
    pk, w = band_peak(np.concatenate(nums), np.concatenate(dens), np.tile(w_lo, k), np.tile(w_hi, k),
                      poles=np.concatenate(poles), _copies=k)
    return [(pk[i * n:(i + 1) * n], w[i * n:(i + 1) * n]) for i in range(k)]


def resonance_damping(open_nums: list, open_den: np.ndarray, closed_nums: list, closed_den: np.ndarray,
                      closed_poles: np.ndarray, a1: np.ndarray, a2: np.ndarray,
                      open_peaks: list | None = None) -> list[ResonancePeak]:
    """Resonant-peak reduction of several outputs of one loop (Figs. 4 and 8), vectorised over rows.

    Parameters
    ----------
    open_nums : list of ndarray (n, .)
        Numerators of the tube alone over ``open_den`` (e.g. ``G_dq`` and
        ``G_vq``, eqs. 3-4), one per output.
    open_den : ndarray (n, .)
    closed_nums : list of ndarray (n, .)
        The same outputs in closed loop (eq. 11) over ``closed_den``, the
        characteristic polynomial whose roots are ``closed_poles``.
    closed_den : ndarray (n, .)
    closed_poles : ndarray (n, p), complex
        Closed-loop poles (rad/s).
    a1, a2 : ndarray (n,)
        Bending-mode coefficients of eq. (4), ``s^2 + a1 s + a2``.
    open_peaks : list of (peak, w_rad_s) or None, optional
        Per output, the open-loop peak in closed form (e.g.
        :func:`model.plant.g_dq_peak` for the tip, a second-order mode):
        used for the rows where its frequency lies in the band, searched for
        the others.

    Returns
    -------
    list of ResonancePeak
        Per output, both peaks over the same band (module notes) and their
        ratio in dB.
    """
    n = np.atleast_2d(closed_den).shape[0]
    a1 = np.broadcast_to(np.asarray(a1, float), (n,))
    a2 = np.broadcast_to(np.asarray(a2, float), (n,))
    w_lo, w_hi = resonance_band(np.sqrt(a2), closed_poles)
    bend = (-0.5 * a1 + 1j * np.sqrt((a2 - 0.25 * a1 * a1).astype(complex)))[:, None]
    open_peaks = open_peaks or [None] * len(open_nums)
    problems, slots = [], []
    for i, (num_o, num_c, known) in enumerate(zip(open_nums, closed_nums, open_peaks)):
        problems.append((num_c, closed_den, closed_poles))
        slots.append(("closed", i))
        if known is None:
            problems.append((num_o, open_den, bend))
            slots.append(("open", i))
    found = dict(zip(slots, _stacked_band_peaks(problems, w_lo, w_hi)))
    out = []
    for i, (num_o, known) in enumerate(zip(open_nums, open_peaks)):
        if known is None:
            pk_o, w_o = found[("open", i)]
        else:
            pk_o, w_o = (np.broadcast_to(np.asarray(v, float), (n,)).copy() for v in known)
            miss = ~((w_o >= w_lo) & (w_o <= w_hi))
            if miss.any():
                pk_o[miss], w_o[miss] = band_peak(np.broadcast_to(_pad(num_o, 1), (n, np.atleast_2d(num_o).shape[1]))[miss],
                                                  np.broadcast_to(np.atleast_2d(open_den), (n, np.atleast_2d(open_den).shape[1]))[miss],
                                                  w_lo[miss], w_hi[miss], poles=bend[miss])
        pk_c, w_c = found[("closed", i)]
        with np.errstate(divide="ignore", invalid="ignore"):
            damping = 20.0 * np.log10(pk_o / pk_c)
        out.append(ResonancePeak(damping, w_lo, w_hi, pk_o, w_o, pk_c, w_c))
    return out


def resonance_peaks(open_num: np.ndarray, open_den: np.ndarray, closed_num: np.ndarray,
                    closed_den: np.ndarray, closed_poles: np.ndarray, a1: np.ndarray,
                    a2: np.ndarray) -> ResonancePeak:
    """Resonant-peak reduction of one output (Figs. 4 and 8); see :func:`resonance_damping`.

    Parameters
    ----------
    open_num, open_den : ndarray (n, .)
        The tube alone (e.g. ``G_dq``, eqs. 3-4) as numerator over denominator.
    closed_num, closed_den : ndarray (n, .)
        The same output in closed loop (eq. 11); ``closed_den`` is the
        characteristic polynomial whose roots are ``closed_poles``.
    closed_poles : ndarray (n, p), complex
        Closed-loop poles (rad/s).
    a1, a2 : ndarray (n,)
        Bending-mode coefficients of eq. (4), ``s^2 + a1 s + a2``.

    Returns
    -------
    ResonancePeak
        Both peaks over the resonance band and their ratio in dB.
    """
    return resonance_damping([open_num], open_den, [closed_num], closed_den, closed_poles, a1, a2)[0]
