"""Simulated FRF measurements of a tube (noise, outliers) on an analyser-like grid."""

from __future__ import annotations

from typing import Any

import numpy as np

from .._checks import check_choice, check_int, check_real
from ..params import PAPER_TUBE, EmpiricalFit, Tube
from ..plant import tube_tf
from .data import FRFData, _as_1d, _check_frequencies

#: The band of the paper's measurement (section 4.2): 10 Hz <= f <= 2500 Hz.
PAPER_BAND_HZ = (10.0, 2500.0)


def frequency_grid(f_lo_hz: float = PAPER_BAND_HZ[0], f_hi_hz: float = PAPER_BAND_HZ[1],
                   n_points: int = 1600, spacing: str = "linear") -> np.ndarray:
    """Measurement grid in Hz.

    The default, 1600 linearly spaced lines from 10 Hz to 2.5 kHz (about
    1.56 Hz apart), is what a swept-sine analyser exports over the paper's
    band; it puts about 5 points inside the 7.4 Hz half-power band of the
    Table 1 resonance. A log grid of the same size would put fewer there.

    Parameters
    ----------
    f_lo_hz, f_hi_hz : float
        Band edges in Hz, ``0 < f_lo_hz < f_hi_hz``.
    n_points : int
        Number of frequencies, >= 1.
    spacing : {"linear", "log"}

    Returns
    -------
    ndarray
        Frequencies in Hz, increasing.
    """
    lo = check_real("f_lo_hz", f_lo_hz, lo=0.0)
    hi = check_real("f_hi_hz", f_hi_hz, lo=lo)
    n = check_int("n_points", n_points, lo=1)
    check_choice("spacing", spacing, ("linear", "log"))
    if spacing == "log":
        return np.geomspace(lo, hi, n)
    return np.linspace(lo, hi, n)


def synthetic_frf(tube: Tube | EmpiricalFit = PAPER_TUBE, freq_hz: Any = None, *, noise: float = 0.0,
                  outliers: float = 0.0, outlier_level: float = 1.0, seed: int | None = 0) -> FRFData:
    """A simulated FRF measurement of ``tube``'s sensor voltage ``v2/q``.

    The response is the tube's ``G_vq`` from :func:`model.tube_tf` (eq. 4, or
    the corrected eq. 3 when the tube has a piston pole).

    Parameters
    ----------
    tube : Tube or EmpiricalFit
        The "true" tube (a single tube, not a batch).
    freq_hz : array_like, optional
        Frequencies in Hz; default :func:`frequency_grid` (10 Hz-2.5 kHz).
    noise : float
        Relative complex noise level ``sigma``: each point gets
        ``sigma |G| (xi + j eta) / sqrt(2)`` with ``xi, eta ~ N(0, 1)``, so
        the RMS relative error is ``sigma`` (0.01 = 1 %).
    outliers : float
        Fraction of points, in [0, 0.5], that get a gross error on top:
        ``outlier_level |G| exp(j phi)``, ``phi`` uniform.
    outlier_level : float
        Relative size of an outlier (1.0 = as large as the response itself).
    seed : int or None
        Seed of ``numpy.random.SeedSequence``; the noise and the outliers use
        separate spawned streams, so adding outliers keeps the noise.

    Returns
    -------
    FRFData
    """
    if isinstance(tube, EmpiricalFit):
        tube = Tube.from_empirical(tube)
    if not isinstance(tube, Tube):
        raise ValueError(f"tube must be a Tube or an EmpiricalFit, got {type(tube).__name__}")
    if tube.batch_size is not None:
        raise ValueError(f"tube is a batch of {tube.batch_size}; pick one with tube.sample(i)")
    sigma = check_real("noise", noise, lo=0.0, lo_open=False)
    frac = check_real("outliers", outliers, lo=0.0, hi=0.5, lo_open=False)
    level = check_real("outlier_level", outlier_level, lo=0.0)
    f = frequency_grid() if freq_hz is None else np.asarray(freq_hz, dtype=float)
    _check_frequencies(_as_1d("freq_hz", f))
    nr, ni, dr, di = tube_tf(tube).g_vq.eval_jw(2 * np.pi * f)
    g = (np.asarray(nr) + 1j * np.asarray(ni)) / (np.asarray(dr) + 1j * np.asarray(di))
    noise_rng, outlier_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    mag = np.abs(g)
    z = noise_rng.standard_normal((2, f.size))
    g = g + sigma * mag * (z[0] + 1j * z[1]) / np.sqrt(2)
    n_out = int(round(frac * f.size))
    if n_out:
        idx = outlier_rng.choice(f.size, size=n_out, replace=False)
        phi = outlier_rng.uniform(0.0, 2 * np.pi, n_out)
        g[idx] = g[idx] + level * mag[idx] * np.exp(1j * phi)
    return FRFData(f, g)
