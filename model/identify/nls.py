"""The scaled complex nonlinear least squares and the parameter covariance at its optimum."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.optimize import least_squares

from .._checks import check_choice
from .data import FRFData, FRFDataError, _as_1d, _check_finite, _reject
from .structures import _Structure

_MAX_PASSES = 8       # reweighting passes; three or four reach the fixed point
_LOG_BOX = 40.0       # log-parameters stay within e^+-40 of the start
_LIN_BOX = 1e9        # d stays within 1e9 of its scale
_WEIGHT_FLOOR = 3.0   # model-based relative weights never exceed this factor times 1/|G_data|
_NO_CONTRACTION = 0.5  # pass-to-pass move ratio above which reweighting is given up
_PASS_TOL = 1e-9      # largest change of a scaled parameter that ends the passes


def _weights(data: FRFData, weights: Any, g_model: np.ndarray) -> tuple[np.ndarray, str]:
    if isinstance(weights, str):
        check_choice("weights", weights, ("relative", "uniform"))
        if weights == "uniform":
            return np.ones(data.n_points), "uniform"
        # 1/|G| of a smooth model, not of the noisy data: weights that
        # correlate with the noise would bias the estimates. |G_model| is
        # floored at |G_data|/3 (never active for a fitting model) so that a
        # poor model's near-zeros cannot grab all the weight; no cap from
        # above, or an outlier that cancels the response would.
        with np.errstate(over="ignore", invalid="ignore"):
            mag = np.abs(g_model)
            data_mag = np.abs(data.response)
            floor = np.maximum(data_mag / _WEIGHT_FLOOR, 1e-12 * data_mag.max())
            return 1.0 / np.maximum(mag, floor), "relative"
    arr = _as_1d("weights", weights)
    if arr.size != data.n_points:
        raise FRFDataError("weights", None, f"has {arr.size} values but the FRF has {data.n_points} points",
                           "give one weight per frequency")
    _check_finite("weights", arr)
    _reject("weights", arr, arr <= 0, "weight {v:g} is not positive",
            "drop the point from the data instead of giving it zero weight")
    return arr, "user"


class _Problem:
    """Scaled residual and Jacobian of one least-squares pass.

    The unknowns are ``x_j = log theta_j`` for the positive parameters (K,
    a1, a2, alpha) and ``x_d = d / s_d`` (``s_d`` from the start), so every
    column of the Jacobian is a relative sensitivity ``theta_j dG/dtheta_j``
    (in the raw parameters the columns differ by ~10 orders of magnitude) and
    positivity needs no bounds. Residuals are weighted by ``v / sigma``.
    """

    def __init__(self, structure: _Structure, data: FRFData, v: np.ndarray, theta0: np.ndarray, sigma: float):
        self.s = structure
        self.w = data.w_rad_s
        self.g = data.response
        self.v = v / sigma
        theta0 = np.asarray(theta0, float)
        self.is_log = np.zeros(theta0.size, bool)
        self.is_log[list(structure.log_params)] = True
        # d may be ~0; never scale it below 1 % of the static bending gain K/a2.
        self.scale = np.ones(theta0.size)
        self.scale[3] = max(abs(theta0[3]), 1e-2 * theta0[0] / theta0[2])

    def x(self, theta: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(self.is_log, np.log(np.where(self.is_log, theta, 1.0)), theta / self.scale)

    def bounds(self, theta_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A box of e^+-40 around ``theta_ref`` (d: +-1e9 scales) that garbage data cannot leave.

        Without it a diverging fit of meaningless data overflows; on real
        data the box is never reached.
        """
        x = self.x(theta_ref)
        half = np.where(self.is_log, _LOG_BOX, _LIN_BOX)
        return x - half, x + half

    def theta(self, x: np.ndarray) -> np.ndarray:
        return np.where(self.is_log, np.exp(np.where(self.is_log, x, 0.0)), x * self.scale)

    def complex_residual(self, theta: np.ndarray) -> np.ndarray:
        return self.v * (self.s.response(theta, self.w) - self.g)

    def fun(self, x: np.ndarray) -> np.ndarray:
        # A trial step may overflow; least_squares rejects non-finite residuals and shrinks the step.
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            r = self.complex_residual(self.theta(x))
        return np.concatenate([r.real, r.imag])

    def jac_theta(self, theta: np.ndarray) -> np.ndarray:
        J = self.s.jac(theta, self.w) * self.v[:, None]
        return np.concatenate([J.real, J.imag])

    def jac(self, x: np.ndarray) -> np.ndarray:
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            theta = self.theta(x)
            return self.jac_theta(theta) * np.where(self.is_log, theta, self.scale)


def _mad_sigma(r: np.ndarray) -> float:
    """Robust standard deviation (MAD) of the real residual components."""
    return float(1.4826 * np.median(np.abs(r - np.median(r))))


def _rho_derivatives(loss: str, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``rho'(z)`` and ``rho''(z)`` of the losses of ``least_squares`` (``z = (f/c)^2``)."""
    if loss == "linear":
        return np.ones_like(z), np.zeros_like(z)
    if loss == "soft_l1":
        t = 1 + z
        return t**-0.5, -0.5 * t**-1.5
    if loss == "huber":
        big = z > 1
        zs = np.where(big, z, 1.0)
        return np.where(big, zs**-0.5, 1.0), np.where(big, -0.5 * zs**-1.5, 0.0)
    if loss == "cauchy":
        t = 1 + z
        return 1 / t, -1 / t**2
    t = 1 + z * z  # arctan
    return 1 / t, -2 * z / t**2


def _run_nls(structure: _Structure, data: FRFData, weights: Any, theta0: np.ndarray, loss: str,
             f_scale: float | None, max_nfev: int) -> dict:
    """Least squares from ``theta0``, repeated to a fixed point of the weights.

    With ``weights="relative"`` the first pass weights the points by
    ``1/|G|`` of the data (whatever the start), later passes by ``1/|G|`` of
    the previous pass's model; at the fixed point the weights do not follow
    the noise (no bias) and do not depend on the start. A robust loss also
    re-estimates the noise scale ``sigma`` (MAD of the residuals) each pass
    and measures residuals in units of it, so that the default
    ``f_scale = 1`` puts the knee of the loss at one standard deviation.
    """
    w = data.w_rad_s
    theta0 = np.asarray(theta0, float)
    theta = theta0
    relative = isinstance(weights, str) and weights == "relative"
    model_g = data.response
    nfev = 0
    sigma = 1.0
    last_move = np.inf
    for _ in range(_MAX_PASSES if relative or loss != "linear" else 1):
        v, wlabel = _weights(data, weights, model_g)
        prob = _Problem(structure, data, v, theta0, 1.0)
        lb, ub = prob.bounds(theta0)
        x0 = np.clip(prob.x(theta), lb + 1e-6, ub - 1e-6)
        if loss != "linear":
            sigma = _mad_sigma(prob.fun(x0))
            if not np.isfinite(sigma) or sigma <= 0:
                sigma = 1.0
            prob = _Problem(structure, data, v, theta0, sigma)
        fs = 1.0 if f_scale is None else f_scale / sigma
        res = least_squares(prob.fun, x0, jac=prob.jac, bounds=(lb, ub), method="trf", loss=loss, f_scale=fs,
                            ftol=1e-12, xtol=1e-12, gtol=1e-12, max_nfev=max_nfev)
        nfev += int(res.nfev)
        theta = prob.theta(res.x)
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            model_g = structure.response(theta, w)
        if not np.all(np.isfinite(model_g)):
            break
        # The passes contract geometrically (ratio ~ the noise level): stop when
        # the next move is predicted below tolerance, or when they do not
        # contract at all, which only happens when the model misses the data.
        move = float(np.max(np.abs(res.x - x0)))
        ratio = min(1.0, move / last_move) if np.isfinite(last_move) and last_move > 0 else 1.0
        if move * ratio <= _PASS_TOL or (np.isfinite(last_move) and ratio > _NO_CONTRACTION):
            break
        last_move = move
    v, wlabel = _weights(data, weights, model_g)
    if loss != "linear":
        prob = _Problem(structure, data, v, theta, 1.0)
        f = prob.fun(prob.x(theta))
        sigma = _mad_sigma(f)
        if not np.isfinite(sigma) or sigma <= 0:  # an exact fit: no noise to measure residuals by
            sigma = float(np.sqrt(np.mean(f * f))) or 1.0
    return {"theta": theta, "res": res, "nfev": nfev, "sigma": sigma, "v": v, "weights": wlabel,
            "f_scale": 1.0 if f_scale is None else f_scale / sigma}


def _covariance(structure: _Structure, data: FRFData, v: np.ndarray, theta: np.ndarray, loss: str,
                sigma: float, c: float) -> tuple[np.ndarray, float]:
    """Parameter covariance at the optimum.

    Least squares: ``cov = s^2 (J^T J)^-1``, ``s^2 = RSS / (m - p)``. A robust
    loss uses the M-estimator form of Huber (Robust Statistics, 1981)
    ``cov = [sum psi^2 / (m - p)] / [mean psi']^2 (J^T J)^-1``, which counts
    the bounded pull of the outliers and the efficiency lost on the inliers.

    Returns the covariance (``inf`` where ``J`` is rank deficient) and the
    residual variance per real component, in weighted-residual units.
    """
    prob = _Problem(structure, data, v, theta, sigma)
    f = prob.fun(prob.x(theta))
    J = prob.jac_theta(theta)
    m, p = J.shape
    if not (np.all(np.isfinite(J)) and np.all(np.isfinite(f))):
        return np.full((p, p), np.inf), np.inf
    z = (f / c) ** 2
    d1, d2 = _rho_derivatives(loss, z)
    psi = d1 * f
    dpsi = d1 + 2 * z * d2
    num = float(np.sum(psi**2) / (m - p)) if m > p else np.inf
    den = float(np.mean(dpsi)) ** 2
    scale = num / den if den > 0 else np.inf
    s2 = sigma**2 * (float(np.sum(f**2) / (m - p)) if (loss == "linear" and m > p) else 1.0)
    # Column-scaled pseudo-inverse: the raw columns differ by ~10 orders of magnitude.
    col = np.linalg.norm(J, axis=0)
    col[col == 0] = 1.0
    _, sv, Vt = np.linalg.svd(J / col, full_matrices=False)
    if sv[-1] <= 1e-12 * sv[0] or not np.isfinite(scale):
        return np.full((p, p), np.inf), s2
    return scale * ((Vt.T / sv**2) @ Vt) / np.outer(col, col), s2
