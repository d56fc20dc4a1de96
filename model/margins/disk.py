"""The gain interval and phase a disk margin guarantees (Seiler, Packard & Gahinet 2020)."""

from __future__ import annotations

import numpy as np

__all__ = ["disk_gain_phase"]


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
