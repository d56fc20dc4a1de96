"""The identification result and the error propagation to Table 2, resonance and damping."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from .._checks import json_safe
from ..params import EmpiricalFit, PhysicalParams, Tube
from .structures import EMPIRICAL_NAMES


@dataclass(frozen=True)
class DecadeResidual:
    """Relative RMS residual over one decade of the measured band."""

    f_lo_hz: float
    f_hi_hz: float
    n_points: int
    residual_rms: float

    def to_dict(self) -> dict:
        """JSON-safe dict (a NaN residual as None)."""
        return {"f_lo_hz": self.f_lo_hz, "f_hi_hz": self.f_hi_hz, "n_points": self.n_points,
                "residual_rms": json_safe(self.residual_rms)}


@dataclass(frozen=True, eq=False)
class IdentificationResult:
    """Outcome of :func:`fit_empirical` or :func:`fit_full`.

    Attributes
    ----------
    model : str
        ``"eq4"`` (empirical, Table 1) or ``"eq3"`` (with the piston pole).
    params, std_errors : Mapping[str, float]
        Fitted ``K, a1, a2, d`` (and ``piston_pole``, rad/s, for eq. 3) and
        their standard errors (``inf`` where the data do not determine them).
    correlation : ndarray
        Correlation matrix of the parameters, in the order of ``params``.
    fit : EmpiricalFit or None
        The eq. (4) part as a model object; None when it is not physical
        (``K, a1, a2 > 0`` and ``d < K/a2`` violated, see ``status``).
    resonance_hz, damping_ratio : float
        ``sqrt(a2)/(2 pi)`` and ``a1/(2 sqrt(a2))``, with standard errors
        (first-order propagation of the covariance).
    residual_rms : float
        ``sqrt(mean |G_data - G_fit|^2 / |G_fit|^2)``: 0.01 means the model
        misses the data by 1 % RMS (robust losses: over the inliers).
    residual_per_decade : tuple of DecadeResidual
    residual_lag1_correlation : float
        Correlation of neighbouring residuals: ~0 for noise, near 1 when the
        model misses a systematic feature (warned above 0.5).
    physical_std_errors : Mapping[str, float]
        Standard errors of ``k, k0, m, r`` (first-order propagation).
    noise_rms : float
        Estimated RMS relative noise (from the residual variance with the
        relative weights; with other weights the RMS weighted residual).
    n_outliers : int
        Points whose residual exceeds 3 noise standard deviations.
    warnings : tuple of str
        Usable but weak data: resonance at or beyond the band edge, too few
        points near the resonance, poor fit, undetermined parameters,
        piston pole not identified.
    status : str
        ``"converged"``, ``"max_iterations"`` or ``"nonphysical"``; ``reason``
        says why.
    iterations : int
        Function evaluations of the least-squares solver over all passes.
    start, start_params
        Where the nonlinear fit started ("linear ...", "peak picking ...",
        "user") and the values.
    """

    model: str
    params: Mapping[str, float]
    std_errors: Mapping[str, float]
    correlation: np.ndarray
    fit: EmpiricalFit | None
    resonance_hz: float
    resonance_std_error_hz: float
    damping_ratio: float
    damping_ratio_std_error: float
    physical_std_errors: Mapping[str, float]
    residual_rms: float
    residual_per_decade: tuple
    residual_lag1_correlation: float
    noise_rms: float
    n_outliers: int
    warnings: tuple
    status: str
    reason: str
    converged: bool
    iterations: int
    start: str
    start_params: Mapping[str, float]
    loss: str
    weights: str
    n_points: int
    band_hz: tuple
    piston_pole_identified: bool | None = None

    @property
    def param_names(self) -> tuple:
        """Names of the fitted parameters, in the order of ``correlation``."""
        return tuple(self.params)

    @property
    def physical(self) -> PhysicalParams | None:
        """Table 2 parameters ``k, k0, m, r`` from the fit (None if non-physical)."""
        return None if self.fit is None else self.fit.to_physical()

    @property
    def piston_pole(self) -> float | None:
        """The fitted piston pole ``alpha`` in rad/s (eq. 3 fits), None for eq. (4)."""
        return self.params.get("piston_pole")

    def tube(self) -> Tube:
        """The identified plant as a :class:`~model.Tube` (with its piston pole for eq. 3)."""
        if self.fit is None:
            raise ValueError(f"the identified model is not physical ({self.reason}); it cannot be used as a plant")
        return Tube.from_empirical(self.fit, piston_pole=self.piston_pole)

    def to_dict(self) -> dict:
        """JSON-safe dict; the keys of ``identified.json``."""
        emp = {n: self.params[n] for n in EMPIRICAL_NAMES}
        err = {n: self.std_errors[n] for n in EMPIRICAL_NAMES}
        phys = self.physical
        pp = None
        if self.model == "eq3":
            a = self.params["piston_pole"]
            pp = {"value_rad_s": a, "std_error_rad_s": self.std_errors["piston_pole"],
                  "corner_hz": a / (2 * np.pi), "identified": self.piston_pole_identified}
        out = {
            "model": self.model,
            "empirical": emp,
            "std_errors": err,
            "physical": None if phys is None else phys.to_dict(),
            "resonance_hz": self.resonance_hz,
            "damping_ratio": self.damping_ratio,
            "residual_rms": self.residual_rms,
            "warnings": list(self.warnings),
            "piston_pole": pp,
            "physical_std_errors": dict(self.physical_std_errors),
            "resonance_std_error_hz": self.resonance_std_error_hz,
            "damping_ratio_std_error": self.damping_ratio_std_error,
            "correlation": {"names": list(self.params), "matrix": self.correlation.tolist()},
            "residual_per_decade": [d.to_dict() for d in self.residual_per_decade],
            "residual_lag1_correlation": self.residual_lag1_correlation,
            "noise_rms": self.noise_rms,
            "n_outliers": self.n_outliers,
            "status": self.status,
            "reason": self.reason,
            "converged": self.converged,
            "iterations": self.iterations,
            "start": self.start,
            "start_params": dict(self.start_params),
            "loss": self.loss,
            "weights": self.weights,
            "n_points": self.n_points,
            "band_hz": list(self.band_hz),
        }
        return json_safe(out)


def _per_decade(freq: np.ndarray, rel2: np.ndarray) -> tuple:
    out = []
    k_lo = int(np.floor(np.log10(freq[0])))
    k_hi = int(np.floor(np.log10(freq[-1])))
    for k in range(k_lo, k_hi + 1):
        lo, hi = 10.0**k, 10.0 ** (k + 1)
        sel = (freq >= lo) & (freq < hi)
        if np.any(sel):
            out.append(DecadeResidual(float(max(lo, freq[0])), float(min(hi, freq[-1])), int(sel.sum()),
                                      float(np.sqrt(np.mean(rel2[sel])))))
    return tuple(out)


def _derived_errors(theta: np.ndarray, cov: np.ndarray) -> tuple[dict, float, float]:
    """First-order propagation to Table 2 and to resonance / damping ratio."""
    K, a1, a2 = theta[0], theta[1], theta[2]
    grads = {
        "k": [1 / a2, 0, -K / a2**2, 0],
        "k0": [1 / a2, 0, -K / a2**2, -1],
        "m": [1 / a2**2, 0, -2 * K / a2**3, 0],
        "r": [a1 / a2**2, K / a2**2, -2 * K * a1 / a2**3, 0],
    }
    c4 = cov[:4, :4]

    def se(g):
        g = np.asarray(g, float)
        with np.errstate(invalid="ignore"):
            v = float(g @ c4 @ g)
        return float(np.sqrt(v)) if np.isfinite(v) and v >= 0 else np.inf

    phys = {n: se(g) for n, g in grads.items()}
    se_f = se([0, 0, 1 / (4 * np.pi * np.sqrt(a2)), 0])
    se_z = se([0, 1 / (2 * np.sqrt(a2)), -a1 / (4 * a2**1.5), 0])
    return phys, se_f, se_z
