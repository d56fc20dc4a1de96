"""Starting values of the nonlinear fit: Levy / Sanathanan-Koerner, peak picking, user starts."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from .._checks import check_real
from ..params import EmpiricalFit
from .data import FRFData
from .diagnostics import _ALPHA_BELOW_BAND
from .structures import eq4_response


def peak_start(data: FRFData) -> EmpiricalFit:
    """Peak-picking start for eq. (4): resonance at the magnitude peak,
    damping from the half-power bandwidth, ``k0`` from the lowest frequency
    and ``d`` from the highest.

    A fallback when the linear start fails; it is crude on noisy data.
    """
    w = data.w_rad_s
    g = data.response
    mag = np.abs(g)
    i = int(np.argmax(mag))
    wn = w[i]
    half = mag[i] / np.sqrt(2)
    lo = np.flatnonzero(mag[:i] < half)
    hi = np.flatnonzero(mag[i:] < half)
    if lo.size and hi.size:
        zeta = max((w[i + hi[0]] - w[lo[-1]]) / (2 * wn), 1e-4)
    else:
        zeta = 0.05
    a2 = wn * wn
    a1 = 2 * zeta * wn
    # Peak height |G(j wn)| ~ K/(a1 wn) fixes K; the high-frequency limit of eq. (4) is -d.
    K = mag[i] * a1 * wn
    d = -float(np.real(g[-1])) if w[-1] > 2 * wn else 0.0
    d = min(d, 0.5 * K / a2)
    return EmpiricalFit(K=float(K), a1=float(a1), a2=float(a2), d=float(d))


def _solve_K_d(g: np.ndarray, w: np.ndarray, v: np.ndarray, a1: float, a2: float) -> tuple[float, float]:
    """For fixed ``a1, a2`` eq. (4) is linear in ``K, d``: weighted linear LS."""
    A = np.stack([1 / (a2 - w * w + 1j * a1 * w), -np.ones_like(w, dtype=complex)], axis=1) * v[:, None]
    b = g * v
    Ar = np.concatenate([A.real, A.imag])
    br = np.concatenate([b.real, b.imag])
    scale = np.linalg.norm(Ar, axis=0)
    x = np.linalg.lstsq(Ar / scale, br, rcond=None)[0] / scale
    return float(x[0]), float(x[1])


def linear_start(data: FRFData, weights: np.ndarray | None = None, *, max_iter: int = 30,
                 tol: float = 1e-8) -> tuple[np.ndarray, int]:
    """Levy / Sanathanan-Koerner linear start for eq. (4).

    Writes ``G = (b2 s^2 + b1 s + b0) / (s^2 + a1 s + a2)`` with
    ``s = j w / w0`` (``w0`` the magnitude peak, so every column is O(1))
    and solves ``G D - N = 0`` by weighted linear least squares; iteration
    ``i`` divides each equation by ``|D_{i-1}(j w)|`` (Sanathanan-Koerner),
    the first one is Levy's. ``K`` and ``d`` are then solved exactly for the
    final ``a1, a2``.

    Parameters
    ----------
    data : FRFData
    weights : array, optional
        One positive weight per point (default uniform).
    max_iter : int
        Sanathanan-Koerner iterations at most.
    tol : float
        Relative change of the coefficients that ends the iterations.

    Returns
    -------
    theta : ndarray
        ``(K, a1, a2, d)`` (may be non-physical on poor data; the caller checks).
    iterations : int
    """
    w = data.w_rad_s
    g = data.response
    v = np.ones_like(w) if weights is None else np.asarray(weights, float)
    w0 = w[int(np.argmax(np.abs(g)))]
    z = 1j * w / w0
    one = np.ones_like(z)
    # unknowns: alpha1, alpha2 (denominator z^2 + alpha1 z + alpha2), beta2, beta1, beta0
    A = np.stack([g * z, g, -z * z, -z, -one], axis=1)
    b = -g * z * z
    den_abs = np.ones_like(w)
    x_old = None
    it = 0
    for it in range(1, max_iter + 1):
        r = v / den_abs
        Ar = np.concatenate([(A * r[:, None]).real, (A * r[:, None]).imag])
        br = np.concatenate([(b * r).real, (b * r).imag])
        scale = np.linalg.norm(Ar, axis=0)
        scale[scale == 0] = 1.0
        x = np.linalg.lstsq(Ar / scale, br, rcond=None)[0] / scale
        den_abs = np.abs(z * z + x[0] * z + x[1])
        den_abs = np.maximum(den_abs, 1e-12 * den_abs.max())
        if x_old is not None and np.max(np.abs(x - x_old)) <= tol * np.max(np.abs(x)):
            break
        x_old = x
    a1, a2 = float(x[0] * w0), float(x[1] * w0 * w0)
    if a1 > 0 and a2 > 0:
        K, d = _solve_K_d(g, w, v, a1, a2)
    else:
        K, d = float(x[4] * w0 * w0 - x[2] * a2), float(-x[2])
    return np.array([K, a1, a2, d]), it


def _physical_or_none(theta: np.ndarray) -> EmpiricalFit | None:
    try:
        return EmpiricalFit(K=float(theta[0]), a1=float(theta[1]), a2=float(theta[2]), d=float(theta[3]))
    except ValueError:
        return None


def _coerce_start(start: Any, names: tuple) -> np.ndarray:
    """A user start as an array in the order of ``names``."""
    if isinstance(start, EmpiricalFit):
        vals = [start.K, start.a1, start.a2, start.d]
    elif isinstance(start, Mapping):
        missing = [n for n in names[:4] if n not in start]
        if missing:
            raise ValueError(f"start is missing {', '.join(missing)}; give all of {', '.join(names[:4])}")
        unknown = [k for k in start if k not in names]
        if unknown:
            raise ValueError(f"start has unknown keys {', '.join(map(str, unknown))}; allowed: {', '.join(names)}")
        vals = [start[n] for n in names[:4]]
        if len(names) > 4 and names[4] in start:
            vals.append(start[names[4]])
    else:
        try:
            vals = [float(v) for v in start]
        except (TypeError, ValueError):
            raise ValueError(
                f"start must be an EmpiricalFit, a mapping or a sequence ({', '.join(names)}), "
                f"got {type(start).__name__}"
            ) from None
        if len(vals) not in (4, len(names)):
            raise ValueError(f"start has {len(vals)} values; give {', '.join(names)}")
    out = []
    for n, v in zip(names, vals):
        lo = 0.0 if n in ("K", "a1", "a2", "piston_pole") else None
        out.append(check_real(f"start.{n}", v, lo=lo))
    return np.array(out, dtype=float)


def _alpha_start(data: FRFData, theta4: np.ndarray) -> float:
    """Piston pole from the lowest frequencies: below the resonance the eq. (3)
    term makes ``rho = (G_eq4 - G) / k0 = alpha/(j w + alpha)``, so
    ``alpha = j w rho / (1 - rho)``."""
    w = data.w_rad_s
    k0 = theta4[0] / theta4[2] - theta4[3]
    sel = w <= max(w[0] * 10 ** 0.5, w[min(4, w.size - 1)])
    rho = (eq4_response(theta4, w[sel]) - data.response[sel]) / k0
    with np.errstate(divide="ignore", invalid="ignore"):
        est = np.real(1j * w[sel] * rho / (1 - rho))
    est = est[np.isfinite(est) & (est > 0)]
    return float(np.median(est)) if est.size else float(_ALPHA_BELOW_BAND * w[0])
