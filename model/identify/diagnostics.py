"""Warnings for usable but weak data: band edges, poor or systematic misfit, outliers, weak parameters."""

from __future__ import annotations

import numpy as np

from .data import FRFData
from .structures import EMPIRICAL_NAMES

# Thresholds of the warnings (documented in fit_empirical).
_POOR_FIT_RMS = 0.10          # relative RMS residual above which the model "misses the data"
_WEAK_REL_ERROR = 0.5         # relative standard error above which a parameter is "not determined"
_MIN_HALF_POWER_POINTS = 3    # points needed inside the half-power band to pin the damping
_EDGE_BANDWIDTHS = 3.0        # resonance closer than this many half-power bandwidths to a band edge
_EDGE_RATIO = 1.1             # ... or closer than 10 % in frequency
_OUTLIER_SIGMAS = 3.0         # robust fits: |residual| > 3 sigma marks a point as an outlier
_ALPHA_BELOW_BAND = 0.1       # alpha below 0.1 * w_min cannot be seen in the data
_SYSTEMATIC_LAG1 = 0.5        # neighbouring residuals this correlated: a misfit, not noise
_NO_PEAK_ZETA = 2 ** -0.5     # damping ratio at and above which |G| has no resonant peak
_ROUND_OFF = 1e-9             # relative RMS residual of an exact fit: no residual diagnostics


def _band_warnings(data: FRFData, theta: np.ndarray) -> list:
    K, a1, a2 = theta[:3]
    f_lo, f_hi = data.band_hz
    fn = float(np.sqrt(a2) / (2 * np.pi))
    zeta = float(a1 / (2 * np.sqrt(a2)))
    bw = 2 * zeta * fn          # half-power bandwidth, Hz
    out = []
    if zeta >= _NO_PEAK_ZETA:
        out.append(
            f"the fitted damping ratio {zeta:.3g} is at or above 1/sqrt(2): the fitted model has no resonant peak, "
            "so the data show no bending mode to identify; check the band and the data columns"
        )
    if fn < f_lo or fn > f_hi:
        side = "below" if fn < f_lo else "above"
        out.append(
            f"the fitted resonance {fn:.4g} Hz lies {side} the measured band {f_lo:g}-{f_hi:g} Hz, so the fit "
            "extrapolates (the resonance and its damping rest on the skirt of the peak and on the model being "
            "exact); measure across the resonance"
        )
        return out
    margin = min(fn - f_lo, f_hi - fn)
    if margin < _EDGE_BANDWIDTHS * bw or fn < _EDGE_RATIO * f_lo or fn > f_hi / _EDGE_RATIO:
        out.append(
            f"the fitted resonance {fn:.4g} Hz is at the edge of the measured band {f_lo:g}-{f_hi:g} Hz; "
            "extend the sweep past it on both sides"
        )
    n_half = int(np.sum(np.abs(data.freq_hz - fn) <= bw / 2))
    if n_half < _MIN_HALF_POWER_POINTS:
        out.append(
            f"only {n_half} point{'s' if n_half != 1 else ''} within the half-power band "
            f"{fn - bw / 2:.5g}-{fn + bw / 2:.5g} Hz of the resonance: the damping a1 rests on the skirt "
            f"of the peak; measure with a resolution finer than {bw / _MIN_HALF_POWER_POINTS:.3g} Hz near {fn:.4g} Hz"
        )
    return out


def _lag1_correlation(r: np.ndarray) -> float:
    """Correlation of neighbouring residuals: ~0 for noise, ~1 for a model misfit."""
    if r.size < 3:
        return float("nan")
    den = float(np.sum(np.abs(r) ** 2))
    return float(np.real(np.sum(r[1:] * np.conj(r[:-1]))) / den) if den > 0 else float("nan")


def _fit_warnings(label: str, data: FRFData, theta: np.ndarray, se: np.ndarray, loss: str, weights: str,
                  resid_rms: float, decades: tuple, lag1: float, suspect: np.ndarray) -> list:
    warn = _band_warnings(data, theta)
    if resid_rms > _POOR_FIT_RMS:
        worst = max(decades, key=lambda dd: dd.residual_rms)
        warn.append(
            f"poor fit: the {label} model misses the data by {100 * resid_rms:.3g} % RMS (worst "
            f"{100 * worst.residual_rms:.3g} % in {worst.f_lo_hz:g}-{worst.f_hi_hz:g} Hz); check the phase unit "
            "and sign, other modes in the band (restrict the band) or outliers (robust loss)"
        )
    if resid_rms < _ROUND_OFF:
        return warn + _weak_parameter_warnings(theta, se)
    hint = ("the piston pole at low frequency: fit eq. (3), CLI --full; " if label == "eq. (4)" else "") \
        + "another mode or a delay: restrict the band"
    systematic = lag1 > _SYSTEMATIC_LAG1 and data.n_points >= 20
    if systematic:
        worst = max(decades, key=lambda dd: dd.residual_rms)
        warn.append(
            f"the residuals are correlated across frequency (lag-1 correlation {lag1:.2f}, worst "
            f"{100 * worst.residual_rms:.3g} % RMS in {worst.f_lo_hz:g}-{worst.f_hi_hz:g} Hz): the {label} model "
            f"misses a systematic feature ({hint}); the standard errors are then optimistic"
        )
    n_out = int(suspect.sum())
    idx = np.flatnonzero(suspect)
    # Outliers are scattered; deviating points next to each other are a misfit of the model there.
    clustered = n_out > 2 and np.mean(np.isin(idx - 1, idx) | np.isin(idx + 1, idx)) > 0.5
    if not systematic and clustered:
        noise_hint = "" if weights == "relative" else (
            "; or the noise grows with |G| there, which relative weights (the default) allow for")
        warn.append(
            f"{n_out} points between {data.freq_hz[idx[0]]:g} and {data.freq_hz[idx[-1]]:g} Hz, most of them "
            f"neighbours, deviate from the fit by more than 3 standard deviations: the {label} model misses a "
            f"feature there ({hint}){noise_hint}"
        )
    elif loss == "linear" and not systematic and n_out > max(2, 0.01 * data.n_points):
        warn.append(
            f"{n_out} points lie more than 3 standard deviations from the fit (outliers); refit with a robust "
            "loss (loss='soft_l1', CLI --loss soft_l1)"
        )
    elif loss != "linear" and n_out:
        warn.append(
            f"{n_out} of {data.n_points} points ({100 * n_out / data.n_points:.3g} %) are outliers (residual > 3 "
            "standard deviations): left out of residual_rms, their pull on the fit bounded by the robust loss"
        )
    return warn + _weak_parameter_warnings(theta, se)


def _weak_parameter_warnings(theta: np.ndarray, se: np.ndarray) -> list:
    return [
        f"{n} is not determined by the data (standard error {s:.3g} vs value {val:.4g}); "
        "measure more points or a wider band"
        for n, val, s in zip(EMPIRICAL_NAMES, theta, se)
        if not np.isfinite(s) or s > _WEAK_REL_ERROR * abs(val)
    ]
