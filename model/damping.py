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
plus one bracket around each member pole (``Im p +- 3 |Re p|``), each refined
by golden-section search, and the band edges themselves: vectorised over a
batch of rows, no loop over samples.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from ._checks import json_safe

__all__ = ["ResonancePeak", "resonance_band", "band_peak", "resonance_peaks"]

#: Closed-loop modes within this factor of the bending frequency belong to the band.
MODE_FACTOR = 2.0
#: The band extends this factor beyond its outermost mode.
EDGE_FACTOR = np.sqrt(2.0)
_N_GRID = 64
_ITER = 40
_INVPHI = (np.sqrt(5.0) - 1.0) / 2.0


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


def _gain2(num: np.ndarray, den: np.ndarray, w: np.ndarray, w_ref: np.ndarray) -> np.ndarray:
    """``|num(jw)/den(jw)|^2`` per row, with polynomials scaled to ``z = w/w_ref``."""
    z = 1j * (w / w_ref[:, None])

    def horner(C):
        d = C.shape[1] - 1
        acc = np.broadcast_to((C[:, 0] * w_ref ** d)[:, None], z.shape).astype(complex)
        for j in range(1, C.shape[1]):
            acc = acc * z + (C[:, j] * w_ref ** (d - j))[:, None]
        return acc

    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        g = np.abs(horner(num) / horner(den)) ** 2
    return np.where(np.isfinite(g), g, -np.inf)


def band_peak(num: np.ndarray, den: np.ndarray, w_lo: np.ndarray, w_hi: np.ndarray,
              poles: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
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
    x_lo, x_hi = np.log(w_lo), np.log(w_hi)
    grid = x_lo[:, None] + (x_hi - x_lo)[:, None] * np.linspace(0.0, 1.0, _N_GRID)[None, :]
    g = _gain2(num, den, np.exp(grid), w_ref)
    i = np.argmax(g, axis=1)
    lo = [grid[np.arange(n), np.maximum(i - 1, 0)]]
    hi = [grid[np.arange(n), np.minimum(i + 1, _N_GRID - 1)]]
    if poles is not None:
        P = np.atleast_2d(np.asarray(poles, complex))
        with np.errstate(invalid="ignore", divide="ignore"):
            keep = (P.imag > 0) & (P.imag >= w_lo[:, None]) & (P.imag <= w_hi[:, None])
            rel = 3.0 * np.abs(P.real) / P.imag
            c = np.log(np.where(keep, P.imag, w_ref[:, None]))
            lo.append(np.where(keep, np.maximum(c - rel, x_lo[:, None]), x_lo[:, None]))
            hi.append(np.where(keep, np.minimum(c + rel, x_hi[:, None]), x_hi[:, None]))
    a = np.column_stack(lo)
    b = np.column_stack(hi)
    c1 = b - _INVPHI * (b - a)
    c2 = a + _INVPHI * (b - a)
    f1 = _gain2(num, den, np.exp(c1), w_ref)
    f2 = _gain2(num, den, np.exp(c2), w_ref)
    for _ in range(_ITER):
        left = f1 >= f2  # the maximum lies in [a, c2]
        b = np.where(left, c2, b)
        a = np.where(left, a, c1)
        c2n = np.where(left, c1, a + _INVPHI * (b - a))
        c1n = np.where(left, b - _INVPHI * (b - a), c2)
        f_new = _gain2(num, den, np.exp(np.where(left, c1n, c2n)), w_ref)
        f1, f2 = np.where(left, f_new, f2), np.where(left, f1, f_new)
        c1, c2 = c1n, c2n
    cand_x = np.concatenate([c1, c2, grid], axis=1)
    cand_g = np.concatenate([f1, f2, g], axis=1)
    j = np.argmax(cand_g, axis=1)
    rows = np.arange(n)
    return np.sqrt(np.maximum(cand_g[rows, j], 0.0)), np.exp(cand_x[rows, j])


def resonance_peaks(open_num: np.ndarray, open_den: np.ndarray, closed_num: np.ndarray,
                    closed_den: np.ndarray, closed_poles: np.ndarray, a1: np.ndarray,
                    a2: np.ndarray) -> ResonancePeak:
    """Resonant-peak reduction of one output (Figs. 4 and 8), vectorised over rows.

    Parameters
    ----------
    open_num, open_den : ndarray (n, .)
        The tube alone (e.g. ``G_dq`` or ``G_vq``, eqs. 3-4).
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
        Both peaks over the same band (module notes) and their ratio in dB.
    """
    n = np.atleast_2d(closed_den).shape[0]
    a1 = np.broadcast_to(np.asarray(a1, float), (n,))
    a2 = np.broadcast_to(np.asarray(a2, float), (n,))
    w_lo, w_hi = resonance_band(np.sqrt(a2), closed_poles)
    bend = -0.5 * a1 + 1j * np.sqrt((a2 - 0.25 * a1 * a1).astype(complex))
    pk_o, w_o = band_peak(open_num, open_den, w_lo, w_hi, poles=bend[:, None])
    pk_c, w_c = band_peak(closed_num, closed_den, w_lo, w_hi, poles=closed_poles)
    with np.errstate(divide="ignore", invalid="ignore"):
        damping = 20.0 * np.log10(pk_o / pk_c)
    return ResonancePeak(damping, w_lo, w_hi, pk_o, w_o, pk_c, w_c)
