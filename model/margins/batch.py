"""Stability margins of a batch of loops: the kernel behind ``ClosedLoop.metrics``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .crossovers import _crossover_figures
from .disk import disk_gain_phase

__all__ = ["Margins", "loop_margins"]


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


def loop_margins(num_L: np.ndarray, den_L: np.ndarray, w_ref: np.ndarray, stable: np.ndarray,
                 peak_S: np.ndarray, peak_S_half: np.ndarray, w_S: np.ndarray, w_S_half: np.ndarray) -> Margins:
    """All five margins of ``L = num_L/den_L`` for a batch (negative-feedback form).

    ``peak_S`` is ``max |S|`` of the sensitivity ``S = 1/(1 + L)`` and
    ``peak_S_half`` is ``max |(1 - L)/(1 + L)| = 2 max |S - 1/2|`` (from
    :func:`peak_gains` over the closed-loop characteristic polynomial), at
    the frequencies ``w_S`` and ``w_S_half`` (rad/s).

    Parameters
    ----------
    num_L, den_L : ndarray (n, deg + 1)
        Stacked numerator and denominator coefficients of ``L``, highest
        power first.
    w_ref : ndarray (n,)
        Frequency scale (rad/s) of each row (the tube's bending mode).
    stable : ndarray (n,), bool
        Closed-loop verdict from the closed-loop poles; every margin of an
        unstable row is NaN.
    peak_S, w_S : ndarray (n,)
        ``max |S|`` and its frequency (rad/s).
    peak_S_half, w_S_half : ndarray (n,)
        ``max |(1 - L)/(1 + L)|`` and its frequency (rad/s); the balanced
        disk margin is ``2 / peak_S_half``.

    Returns
    -------
    Margins
        Frequencies in Hz, phases in degrees, gain margins as ratio and dB.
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
