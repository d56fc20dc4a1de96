"""The fits of eq. (4) and the corrected eq. (3): :func:`fit_empirical` and :func:`fit_full`."""

from __future__ import annotations

import warnings
from dataclasses import replace
from types import MappingProxyType
from typing import Any

import numpy as np

from .._checks import check_choice, check_int, check_real
from ..params import Tube
from .data import FRFData, FRFDataError, _reject
from .diagnostics import (_ALPHA_BELOW_BAND, _NO_PEAK_ZETA, _OUTLIER_SIGMAS, _POOR_FIT_RMS, _ROUND_OFF, _WEAK_REL_ERROR,
                          _fit_warnings, _lag1_correlation)
from .nls import _covariance, _mad_sigma, _Problem, _run_nls, _weights
from .result import IdentificationResult, _derived_errors, _per_decade
from .start import _alpha_start, _coerce_start, _physical_or_none, linear_start, peak_start
from .structures import _EQ3, _EQ4, EMPIRICAL_NAMES, FULL_NAMES, _Structure

#: The robust losses of ``scipy.optimize.least_squares`` (and plain least squares).
LOSSES = ("linear", "soft_l1", "huber", "cauchy", "arctan")
_MAG_RANGE = (1e-100, 1e100)   # |G| the fit handles (squares and normal equations stay finite)
_CONSTANT_RTOL = 1e-12         # a response this flat is a constant, not a measurement


def _as_data(data: Any) -> FRFData:
    """An FRFData, or a python-control FRD converted to one."""
    import control

    return FRFData.from_control(data) if isinstance(data, control.FrequencyResponseData) else data


def _check_fit_args(data: FRFData, loss: str, n_params: int, label: str, names: tuple) -> None:
    if not isinstance(data, FRFData):
        raise ValueError(
            f"data must be an FRFData, got {type(data).__name__}; build one with "
            "FRFData.from_re_im(freq_hz, re, im) or FRFData.from_mag_phase(...)"
        )
    check_choice("loss", loss, LOSSES)
    if not np.any(data.response):
        raise ValueError("the response is zero at every frequency; check the data columns")
    mag = np.abs(data.response)
    # |G|^2 and the normal equations of the linear start must stay inside double
    # range, or LAPACK prints its own noise and the fit returns garbage
    _reject("response", mag, (mag > _MAG_RANGE[1]) | ((mag < _MAG_RANGE[0]) & (mag > 0)),
            f"magnitude {{v:.3g}} is outside {_MAG_RANGE[0]:g}..{_MAG_RANGE[1]:g}, beyond what the fit can handle",
            "check the unit of the column (dB read as linear?) or rescale it")
    spread = float(np.max(np.abs(data.response - data.response[0])))
    if spread <= _CONSTANT_RTOL * mag[0]:
        raise FRFDataError("response", None, f"is the same value {data.response[0]:.6g} at every frequency: it has "
                           f"no resonance, so the {label} structure cannot be identified from it",
                           "check that the response columns are the measurement and not a constant")
    if data.n_points < n_params:
        raise ValueError(
            f"the FRF has {data.n_points} point{'s' if data.n_points != 1 else ''} but the {label} fit has "
            f"{n_params} parameters ({', '.join(names)}); measure at least {n_params} frequencies "
            "(for useful error bars: dozens, dense around the resonance)"
        )


def _fit(structure: _Structure, data: FRFData, theta_start: np.ndarray, start_label: str, weights: Any,
         loss: str, f_scale: float | None, max_nfev: int) -> IdentificationResult:
    out = _run_nls(structure, data, weights, theta_start, loss, f_scale, max_nfev)
    theta, res, sigma, v = out["theta"], out["res"], out["sigma"], out["v"]
    names = structure.names
    label = "eq. (4)" if structure is _EQ4 else "eq. (3)"
    r = _Problem(structure, data, v, theta, 1.0).complex_residual(theta)
    cov, s2 = _covariance(structure, data, v, theta, loss, sigma, out["f_scale"])
    # |r|^2 / sigma^2 is chi-square with 2 degrees of freedom: P(|r| > 3 sqrt(2) sigma) = e^-9.
    r_sigma = _mad_sigma(np.concatenate([r.real, r.imag])) if loss == "linear" else sigma
    suspect = np.abs(r) > _OUTLIER_SIGMAS * np.sqrt(2) * r_sigma
    inliers = ~suspect if loss != "linear" and suspect.sum() < data.n_points - len(names) else \
        np.ones(data.n_points, bool)
    n_out = int(suspect.sum())
    diag = np.diag(cov)
    se = np.sqrt(np.where(diag >= 0, diag, np.inf))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(se, se)
    corr = np.where(np.isfinite(corr), corr, np.nan)
    np.fill_diagonal(corr, 1.0)
    corr.setflags(write=False)

    g_fit = structure.response(theta, data.w_rad_s)
    # relative to |G_fit| (floored at |G_data|/3, as the weights)
    rel2 = np.abs((data.response - g_fit) * _weights(data, "relative", g_fit)[0]) ** 2
    resid_rms = float(np.sqrt(np.mean(rel2[inliers])))
    decades = _per_decade(data.freq_hz[inliers], rel2[inliers])
    lag1 = _lag1_correlation(r[inliers])

    fit = _physical_or_none(theta)
    warn: list = []
    if fit is None:
        status = "nonphysical"
        reason = (f"fitted K = {theta[0]:.4g}, a1 = {theta[1]:.4g}, a2 = {theta[2]:.4g}, d = {theta[3]:.4g} "
                  "violate d < K/a2 (k0 = K/a2 - d must be > 0)")
        warn.append(f"the fitted model is not physical: {reason}; check the sign and units of the data")
    elif res.status <= 0:
        status = "max_iterations"
        reason = f"least squares stopped after {out['nfev']} evaluations: {res.message}"
        warn.append(f"the fit did not converge ({reason}); raise max_nfev or give a start")
    else:
        status = "converged"
        reason = str(res.message)
    warn += _fit_warnings(label, data, theta, se, loss, out["weights"], resid_rms, decades, lag1, suspect)
    phys_se, se_f, se_z = _derived_errors(theta, cov)
    return IdentificationResult(
        model=structure.label,
        params=MappingProxyType({n: float(x) for n, x in zip(names, theta)}),
        std_errors=MappingProxyType({n: float(x) for n, x in zip(names, se)}),
        correlation=corr,
        fit=fit,
        resonance_hz=float(np.sqrt(theta[2]) / (2 * np.pi)),
        resonance_std_error_hz=se_f,
        damping_ratio=float(theta[1] / (2 * np.sqrt(theta[2]))),
        damping_ratio_std_error=se_z,
        physical_std_errors=MappingProxyType(phys_se),
        residual_rms=resid_rms,
        residual_per_decade=decades,
        residual_lag1_correlation=lag1,
        noise_rms=float(np.sqrt(2 * s2)),
        n_outliers=n_out,
        warnings=tuple(warn),
        status=status,
        reason=reason,
        converged=status == "converged",
        iterations=out["nfev"],
        start=start_label,
        start_params=MappingProxyType({n: float(x) for n, x in zip(names, theta_start)}),
        loss=loss,
        weights=out["weights"],
        n_points=data.n_points,
        band_hz=data.band_hz,
    )


def _default_start(data: FRFData, weights: Any) -> tuple[np.ndarray, str]:
    """The linear start from the data alone, or peak picking if it is not physical."""
    v = 1.0 / np.maximum(np.abs(data.response), 1e-300) if isinstance(weights, str) and weights == "relative" \
        else (None if isinstance(weights, str) else _weights(data, weights, data.response)[0])
    theta, n_it = linear_start(data, v)
    if np.all(np.isfinite(theta)) and _physical_or_none(theta) is not None:
        return theta, f"linear (Levy / Sanathanan-Koerner, {n_it} iterations)"
    pk = peak_start(data)
    return (np.array([pk.K, pk.a1, pk.a2, pk.d]),
            "peak picking (the linear Sanathanan-Koerner start was not physical)")


def fit_empirical(data: FRFData, *, start: Any = None, loss: str = "linear", weights: Any = "relative",
                  f_scale: float | None = None, max_nfev: int = 200) -> IdentificationResult:
    """Fit eq. (4), ``G_vq = K/(s^2 + a1 s + a2) - d``, to a measured FRF.

    Parameters
    ----------
    data : FRFData or control.FrequencyResponseData
        At least 4 points (one per parameter); a SISO python-control FRD is
        converted with :meth:`FRFData.from_control`.
    start : EmpiricalFit, mapping or sequence (K, a1, a2, d), optional
        Starting point of the nonlinear fit. Default: the Levy /
        Sanathanan-Koerner linear fit (:func:`linear_start`) of the data, or
        :func:`peak_start` when that is not physical (e.g. many outliers).
    loss : str
        ``"linear"`` (least squares, default) or a robust loss of
        ``scipy.optimize.least_squares`` (``"soft_l1"``, ``"huber"``,
        ``"cauchy"``, ``"arctan"``) that limits the pull of outliers. With a
        robust loss the noise scale is estimated from the residuals (MAD);
        points beyond 3 standard deviations count as outliers and are left
        out of ``residual_rms`` and of the standard errors.
    weights : "relative", "uniform" or array
        ``"relative"`` (default) weights each point by ``1/|G|`` of the
        fitted model (reweighted to a fixed point, never of the noisy data,
        which would bias the fit): each point counts by its relative error,
        maximum likelihood for the constant relative noise of a swept-sine
        analyser. ``"uniform"`` fits the absolute error (the resonance peak
        dominates). An array gives one positive weight per point.
    f_scale : float, optional
        Inlier residual scale of a robust loss, in units of the weighted
        residual; default: one (estimated) noise standard deviation.
    max_nfev : int
        Maximum function evaluations per least-squares pass.

    Returns
    -------
    IdentificationResult
        ``warnings`` flag usable but weak data: a resonance at or beyond the
        band edge (within 3 half-power bandwidths or 10 %), fewer than 3
        points in its half-power band, a relative RMS residual above 10 %,
        outliers, a parameter whose standard error exceeds half its value,
        a non-physical or unconverged fit.

    Raises
    ------
    ValueError
        Fewer points than parameters, an unknown loss, bad weights or start.
    """
    data = _as_data(data)
    _check_fit_args(data, loss, 4, "eq. (4)", EMPIRICAL_NAMES)
    max_nfev = check_int("max_nfev", max_nfev, lo=1)
    if start is None:
        theta0, label = _default_start(data, weights)
    else:
        theta0, label = _coerce_start(start, EMPIRICAL_NAMES)[:4], "user"
    res = _fit(_EQ4, data, theta0, label, weights, loss, f_scale, max_nfev)
    if res.residual_rms > _POOR_FIT_RMS:
        hint = _convention_hint(data, res.residual_rms, weights, loss, f_scale, max_nfev)
        if hint:
            res = replace(res, warnings=res.warnings + (hint,))
    return res


def _convention_hint(data: FRFData, rms: float, weights: Any, loss: str, f_scale: float | None,
                     max_nfev: int) -> str | None:
    """After a poor fit: does the data fit with the other sign or phase convention?"""
    if not isinstance(weights, str):
        return None
    trials = (
        (-data.response, "the response has the opposite sign (phase off by 180 degrees): check the sensor "
                         "polarity, or negate re and im"),
        (np.conj(data.response), "the phase has the opposite sign convention: negate the phase (or im)"),
    )
    for g, text in trials:
        alt = FRFData(data.freq_hz, g)
        theta0, label = _default_start(alt, weights)
        # a right convention converges in a few dozen evaluations; no need to wait longer
        r = _fit(_EQ4, alt, theta0, label, weights, loss, f_scale, min(max_nfev, 50))
        if r.fit is not None and r.residual_rms < min(_POOR_FIT_RMS, 0.5 * rms):
            return f"{text}; so changed, the data fit eq. (4) to {100 * r.residual_rms:.2g} % RMS"
    return None


def fit_full(data: FRFData, *, start: Any = None, piston_pole_start: float | None = None, loss: str = "linear",
             weights: Any = "relative", f_scale: float | None = None, max_nfev: int = 200) -> IdentificationResult:
    """Fit the corrected eq. (3): eq. (4) ``- k0 alpha/(s + alpha)``, ``k0 = K/a2 - d``.

    The piston-mode pole ``alpha`` (rad/s) shows only at frequencies up to a
    few times ``alpha``: there ``G -> k0 j w/(j w + alpha)``, a high-pass
    instead of eq. (4)'s constant ``k0``; above, the term is a small phase
    lead ``~ -j k0 alpha / w``. The result marks the pole as not identified
    (``piston_pole_identified = False`` and a warning) when its standard
    error exceeds half its value or it lies below 0.1 x the lowest measured
    angular frequency; treat it then as an uncertain plant parameter, as the
    paper does (section 5 chooses alpha = 10 by hand).

    Parameters
    ----------
    start : optional
        ``(K, a1, a2, d)`` or ``(K, a1, a2, d, piston_pole)``, as in
        :func:`fit_empirical`; default: the eq. (4) fit of the same data.
    piston_pole_start : float, optional
        Starting ``alpha`` (rad/s). Default: the best of an estimate from the
        lowest frequencies and 0.01, 0.1 and 1 x the lowest measured angular
        frequency.
    loss, weights, f_scale, max_nfev
        As in :func:`fit_empirical`.

    Returns
    -------
    IdentificationResult
        ``model = "eq3"``; ``params["piston_pole"]``; ``tube()`` carries it.
    """
    data = _as_data(data)
    _check_fit_args(data, loss, 5, "eq. (3)", FULL_NAMES)
    max_nfev = check_int("max_nfev", max_nfev, lo=1)
    alpha0 = None
    if start is None:
        theta0, label = _default_start(data, weights)
        base = _fit(_EQ4, data, theta0, label, weights, loss, f_scale, max_nfev)
        theta4 = np.array([base.params[n] for n in EMPIRICAL_NAMES])
        label = "eq. (4) fit from the " + label
    else:
        th = _coerce_start(start, FULL_NAMES)
        theta4, label = th[:4], "user"
        alpha0 = th[4] if th.size == 5 else None
    if piston_pole_start is not None:
        alpha0 = check_real("piston_pole_start", piston_pole_start, lo=0.0)
    w_min = float(data.w_rad_s[0])
    if alpha0 is not None:
        candidates = [float(alpha0)]
    else:
        candidates = [_alpha_start(data, theta4)] + [w_min * f for f in (0.01, 0.1, 1.0)]
    fits = [_fit(_EQ3, data, np.append(theta4, a0), label, weights, loss, f_scale, max_nfev)
            for a0 in candidates]
    res = min(fits, key=lambda r: (not r.converged, r.noise_rms))
    alpha = res.params["piston_pole"]
    se_a = res.std_errors["piston_pole"]
    reasons = []
    if not np.isfinite(se_a) or se_a > _WEAK_REL_ERROR * alpha:
        reasons.append(f"its standard error {se_a:.3g} rad/s is comparable to the value {alpha:.4g} rad/s")
    if alpha < _ALPHA_BELOW_BAND * w_min:
        effect = alpha / abs(1j * w_min + alpha)
        reasons.append(
            f"alpha = {alpha:.4g} rad/s lies far below the lowest measured frequency {data.band_hz[0]:g} Hz "
            f"({w_min:.4g} rad/s), where the piston term changes the response by only {100 * effect:.2g} %"
        )
    warnings_ = list(res.warnings)
    if reasons and alpha < _ROUND_OFF * w_min:
        warnings_.append(
            f"the data show no piston term (alpha -> {alpha:.2g} rad/s, i.e. 0): eq. (4) describes them; "
            "treat alpha as an uncertain plant parameter"
        )
    elif reasons:
        warnings_.append(
            "the piston pole alpha is not identified by the data: " + "; ".join(reasons)
            + f"; measure down to {alpha / (2 * np.pi):.3g} Hz or below, or treat alpha as an uncertain "
            "plant parameter and use the eq. (4) fit"
        )
    return replace(res, warnings=tuple(warnings_), piston_pole_identified=not reasons)


def tube_from_frd(frd: Any, *, full: bool = False, **fit_options: Any) -> Tube:
    """The tube identified from a measured (or simulated) FRF of ``v2/q``.

    Parameters
    ----------
    frd : control.FrequencyResponseData or FRFData
        SISO response; ``omega`` in rad/s.
    full : bool
        Fit the corrected eq. (3) with the piston pole (:func:`fit_full`)
        instead of eq. (4) (:func:`fit_empirical`).
    **fit_options
        Passed to the fit (``loss``, ``weights``, ``start``, ...).

    Returns
    -------
    Tube
        The fit's warnings are issued as :class:`UserWarning`.

    Raises
    ------
    ValueError
        When the data do not fit the structure: a non-physical or
        unconverged fit, or a relative RMS residual above 10 %.
    """
    res = (fit_full if full else fit_empirical)(frd, **fit_options)
    label = "eq. (3)" if full else "eq. (4)"
    if res.fit is None or not res.converged:
        raise ValueError(f"the response does not fit {label}: {res.reason}")
    band = res.band_hz
    if not band[0] <= res.resonance_hz <= band[1] or res.damping_ratio >= _NO_PEAK_ZETA:
        raise ValueError(f"the response does not fit {label}: the fitted resonance {res.resonance_hz:.4g} Hz "
                         f"(damping ratio {res.damping_ratio:.3g}) is no resonant peak inside the measured band "
                         f"{band[0]:g}-{band[1]:g} Hz")
    if res.residual_rms > _POOR_FIT_RMS:
        raise ValueError(f"the response does not fit {label}: the best fit misses it by "
                         f"{100 * res.residual_rms:.3g} % RMS (above {100 * _POOR_FIT_RMS:g} %); "
                         + "; ".join(res.warnings))
    for text in res.warnings:
        warnings.warn(text, UserWarning, stacklevel=2)
    return res.tube()
