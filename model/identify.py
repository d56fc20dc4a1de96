"""Identification of the tube from a measured frequency response (paper section 4).

The paper fits the empirical model of eq. (4),

    G_vq(s) = K / (s^2 + a1 s + a2) - d,

to a swept-sine FRF measured from 10 Hz to 2.5 kHz (Table 1), and derives the
physical parameters of Table 2 from it. This module does the same for any
measured FRF and says how well the data determine each number:

1. :class:`FRFData` holds a validated measurement (frequencies in Hz, the
   complex response ``v2/q``).
2. A linear start: eq. (4) multiplied through by its denominator is linear in
   the coefficients (Levy 1959); Sanathanan-Koerner (1963) iterations divide
   each equation by the previous denominator so that the linearised error
   tends to the true output error. The gain ``K`` and feedthrough ``d`` are
   then re-solved exactly (they enter eq. (4) linearly for fixed ``a1, a2``).
3. Nonlinear weighted least squares on the complex output error
   (``scipy.optimize.least_squares``, analytic Jacobian) in scaled
   parameters: ``log K, log a1, log a2`` (positive, and a unit step means the
   same relative change for each) and ``d / d_scale``. The default relative
   weights ``1/|G|`` are taken from the fitted model and iterated to a fixed
   point, so they neither follow the noise nor depend on the start. Robust
   losses (``soft_l1``, ``huber``, ...) bound the pull of outliers.
4. Standard errors and correlation from the Jacobian at the optimum,
   ``cov = s^2 (J^T J)^-1`` with ``s^2`` the residual variance (Huber's
   M-estimator form for robust losses); the fit residual, relative RMS and
   per decade; warnings where the data are usable but weak (resonance at or
   outside the band edge, few points near it, poor or systematic misfit,
   outliers, undetermined parameters, a sign or phase-convention slip).

:func:`fit_full` fits the corrected eq. (3), which adds the piston-mode term
``-k0 alpha / (s + alpha)`` (``k0 = K/a2 - d``). Its pole ``alpha`` only shows
below a few times ``alpha`` rad/s; the result says when the data do not reach
that low (the paper's data did not: section 5 picks ``alpha = 10`` by hand).

No I/O here: reading CSV files is ``reports.frf_io``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from types import MappingProxyType
from typing import Any, Mapping, Sequence

import numpy as np
from scipy.optimize import least_squares

from ._checks import check_choice, check_int, check_real, json_safe
from .params import PAPER_TUBE, EmpiricalFit, PhysicalParams, Tube
from .plant import g_vq_empirical, g_vq_full, tube_tf

__all__ = [
    "FRFData",
    "FRFDataError",
    "DecadeResidual",
    "IdentificationResult",
    "PAPER_BAND_HZ",
    "LOSSES",
    "frequency_grid",
    "synthetic_frf",
    "peak_start",
    "linear_start",
    "fit_empirical",
    "fit_full",
    "eq4_response",
    "eq3_response",
]

#: The band of the paper's measurement (section 4.2): 10 Hz <= f <= 2500 Hz.
PAPER_BAND_HZ = (10.0, 2500.0)

#: Loss functions of ``scipy.optimize.least_squares``; all but "linear" are robust.
LOSSES = ("linear", "soft_l1", "huber", "cauchy", "arctan")

EMPIRICAL_NAMES = ("K", "a1", "a2", "d")
FULL_NAMES = EMPIRICAL_NAMES + ("piston_pole",)

# Thresholds of the warnings (documented in fit_empirical).
_POOR_FIT_RMS = 0.10          # relative RMS residual above which the model "misses the data"
_WEAK_REL_ERROR = 0.5         # relative standard error above which a parameter is "not determined"
_MIN_HALF_POWER_POINTS = 3    # points needed inside the half-power band to pin the damping
_EDGE_BANDWIDTHS = 3.0        # resonance closer than this many half-power bandwidths to a band edge
_EDGE_RATIO = 1.1             # ... or closer than 10 % in frequency
_OUTLIER_SIGMAS = 3.0         # robust fits: |residual| > 3 sigma marks a point as an outlier
_ALPHA_BELOW_BAND = 0.1       # alpha below 0.1 * w_min cannot be seen in the data
_SYSTEMATIC_LAG1 = 0.5        # neighbouring residuals this correlated: a misfit, not noise
_ROUND_OFF = 1e-9             # relative RMS residual of an exact fit: no residual diagnostics


# --------------------------------------------------------------------------
# the measurement
# --------------------------------------------------------------------------


class FRFDataError(ValueError):
    """Invalid FRF data, pointing at the offending entry.

    Attributes
    ----------
    field : str
        ``"freq_hz"``, ``"re"``, ``"im"``, ``"magnitude"``, ``"phase"``,
        ``"response"`` or ``"weights"``: the array that holds the bad value.
    index : int or None
        0-based row of the first bad value (None for whole-array problems).
    problem, fix : str
        What is wrong, and what to do about it. Front ends that know the file
        layout (``reports.frf_io``) rebuild the message from these with the
        file's row number and column name.
    """

    def __init__(self, field: str, index: int | None, problem: str, fix: str):
        self.field = field
        self.index = index
        self.problem = problem
        self.fix = fix
        where = f"{field} " if index is None else f"{field}[{index}] (row {index}): "
        super().__init__(f"{where}{problem}; {fix}")


def _as_1d(name: str, values: Any, dtype=float) -> np.ndarray:
    try:
        arr = np.asarray(values, dtype=dtype)
    except (TypeError, ValueError):
        raise FRFDataError(name, None, f"cannot be read as an array of {np.dtype(dtype).name} numbers",
                           "pass a 1-D sequence of numbers") from None
    if arr.ndim != 1:
        raise FRFDataError(name, None, f"must be a 1-D array, got shape {arr.shape}",
                           "pass one value per frequency (flatten with .ravel())")
    return arr


def _reject(name: str, arr: np.ndarray, bad: np.ndarray, problem: str, fix: str) -> None:
    """Raise for the first ``bad`` row; ``problem`` is formatted with ``v``, that row's value."""
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise FRFDataError(name, i, problem.format(v=arr[i].item()), fix)


def _check_finite(name: str, arr: np.ndarray) -> None:
    _reject(name, arr, ~np.isfinite(arr), "{v} is not a finite number",
            "remove the row or re-export the measurement without NaN/inf")


def _check_same_length(freq: np.ndarray, name: str, arr: np.ndarray) -> None:
    if arr.size != freq.size:
        raise FRFDataError(name, None, f"has {arr.size} values but freq_hz has {freq.size}",
                           "give one value per frequency")


def _check_frequencies(freq: np.ndarray) -> None:
    _check_finite("freq_hz", freq)
    _reject("freq_hz", freq, freq <= 0, "frequency {v:g} Hz is not positive",
            "drop DC and negative-frequency rows (the model is evaluated at s = j 2 pi f, f > 0)")
    step = np.diff(freq)
    bad = step <= 0
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0]) + 1
        if step[i - 1] == 0:
            raise FRFDataError("freq_hz", i, f"frequency {freq[i]:g} Hz repeats the previous row's",
                               "remove or average the duplicate rows")
        raise FRFDataError("freq_hz", i, f"frequency {freq[i]:g} Hz is below the previous row's {freq[i - 1]:g} Hz",
                           "sort the rows by increasing frequency")


def _columns(freq_hz: Any, **columns: Any) -> tuple[np.ndarray, list]:
    """Frequencies and finite value columns of the same length (errors name the column)."""
    freq = _as_1d("freq_hz", freq_hz)
    out = []
    for name, values in columns.items():
        arr = _as_1d(name, values)
        _check_same_length(freq, name, arr)
        _check_finite(name, arr)
        out.append(arr)
    return freq, out


def _lower(value: Any) -> Any:
    return value.strip().lower() if isinstance(value, str) else value


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, copy=True)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class FRFData:
    """A measured frequency response ``G_vq(j 2 pi f)`` (validated, read-only).

    Parameters
    ----------
    freq_hz : array_like
        Frequencies in Hz, 1-D, finite, > 0 and strictly increasing.
    response : array_like
        Complex response ``v2/q`` at each frequency (V/C), finite.

    Raises
    ------
    FRFDataError
        A ``ValueError`` naming the array, the first offending row index, the
        problem and the fix.

    See Also
    --------
    FRFData.from_re_im, FRFData.from_mag_phase : the usual constructors.
    """

    freq_hz: np.ndarray
    response: np.ndarray

    def __post_init__(self):
        freq = _as_1d("freq_hz", self.freq_hz)
        resp = _as_1d("response", self.response, dtype=complex)
        if freq.size == 0:
            raise FRFDataError("freq_hz", None, "is empty", "give at least one frequency")
        _check_same_length(freq, "response", resp)
        _check_frequencies(freq)
        _check_finite("response", resp)
        object.__setattr__(self, "freq_hz", _readonly(freq))
        object.__setattr__(self, "response", _readonly(resp))

    @classmethod
    def from_re_im(cls, freq_hz: Any, re: Any, im: Any) -> FRFData:
        """FRF from its real and imaginary parts."""
        freq, (re_, im_) = _columns(freq_hz, re=re, im=im)
        return cls(freq, re_ + 1j * im_)

    @classmethod
    def from_mag_phase(cls, freq_hz: Any, magnitude: Any, phase: Any, *,
                       magnitude_unit: str = "linear", phase_unit: str = "deg") -> FRFData:
        """FRF from magnitude and phase.

        Parameters
        ----------
        magnitude : array_like
            ``|G|`` (``magnitude_unit="linear"``, must be >= 0) or
            ``20 log10 |G|`` (``magnitude_unit="db"``).
        phase : array_like
            ``arg G`` in degrees (``phase_unit="deg"``, the usual analyser
            export) or radians (``"rad"``).
        """
        # "dB" and "Deg" are the usual spellings
        magnitude_unit = check_choice("magnitude_unit", _lower(magnitude_unit), ("linear", "db"))
        phase_unit = check_choice("phase_unit", _lower(phase_unit), ("deg", "rad"))
        freq, (mag, ph) = _columns(freq_hz, magnitude=magnitude, phase=phase)
        if magnitude_unit == "linear":
            _reject("magnitude", mag, mag < 0, "linear magnitude {v:g} is negative",
                    "if the column is in dB, say so (magnitude_unit='db', CLI --mag-unit db)")
            lin = mag
        else:
            with np.errstate(over="ignore"):
                lin = 10.0 ** (mag / 20.0)
            _reject("magnitude", mag, ~np.isfinite(lin), "{v:g} dB overflows",
                    "check that the column is in dB and not linear")
        rad = ph if phase_unit == "rad" else np.deg2rad(ph)
        return cls(freq, lin * np.exp(1j * rad))

    @property
    def n_points(self) -> int:
        return int(self.freq_hz.size)

    @property
    def w_rad_s(self) -> np.ndarray:
        """Angular frequencies ``2 pi f`` (rad/s)."""
        return 2 * np.pi * self.freq_hz

    @property
    def band_hz(self) -> tuple[float, float]:
        return float(self.freq_hz[0]), float(self.freq_hz[-1])

    @property
    def magnitude(self) -> np.ndarray:
        return np.abs(self.response)

    @property
    def phase_deg(self) -> np.ndarray:
        return np.rad2deg(np.angle(self.response))

    def band(self, fmin_hz: float | None = None, fmax_hz: float | None = None) -> FRFData:
        """The points with ``fmin_hz <= f <= fmax_hz`` (e.g. to exclude higher modes)."""
        lo = -np.inf if fmin_hz is None else check_real("fmin_hz", fmin_hz, lo=0.0)
        hi = np.inf if fmax_hz is None else check_real("fmax_hz", fmax_hz, lo=0.0)
        keep = (self.freq_hz >= lo) & (self.freq_hz <= hi)
        if not np.any(keep):
            raise ValueError(
                f"no measured frequency lies in [{lo:g}, {hi:g}] Hz; the data cover "
                f"{self.band_hz[0]:g}-{self.band_hz[1]:g} Hz"
            )
        return FRFData(self.freq_hz[keep], self.response[keep])


# --------------------------------------------------------------------------
# synthetic measurements
# --------------------------------------------------------------------------


def frequency_grid(f_lo_hz: float = PAPER_BAND_HZ[0], f_hi_hz: float = PAPER_BAND_HZ[1],
                   n_points: int = 1600, spacing: str = "linear") -> np.ndarray:
    """Measurement grid in Hz.

    The default, 1600 linearly spaced lines from 10 Hz to 2.5 kHz (about
    1.56 Hz apart), is what a swept-sine analyser exports over the paper's
    band; it puts about 5 points inside the 7.4 Hz half-power band of the
    Table 1 resonance. A log grid of the same size would put fewer there.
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


# --------------------------------------------------------------------------
# the two model structures: response and analytic Jacobian
# --------------------------------------------------------------------------


def _physical(K, a2, a1, d):
    """Table 2 from Table 1 without validation (the solver may try any value)."""
    k = K / a2
    m = k / a2
    return k, k - d, m, m * a1


def eq4_response(theta: Sequence[float], w: np.ndarray) -> np.ndarray:
    """Eq. (4) at ``s = j w``: ``K / (a2 - w^2 + j a1 w) - d``; ``theta = (K, a1, a2, d)``.

    Evaluated through the model core's formula (:func:`model.plant.g_vq_empirical`).
    """
    K, a1, a2, d = theta[:4]
    return g_vq_empirical(*_physical(K, a2, a1, d)).at_jw(np.asarray(w, float))


def eq3_response(theta: Sequence[float], w: np.ndarray) -> np.ndarray:
    """Corrected eq. (3): eq. (4) ``- k0 alpha/(j w + alpha)``, ``k0 = K/a2 - d``.

    ``theta = (K, a1, a2, d, alpha)``; the model core's :func:`model.plant.g_vq_full`.
    """
    K, a1, a2, d, alpha = theta
    return g_vq_full(*_physical(K, a2, a1, d), alpha).at_jw(np.asarray(w, float))


def _eq4_jac(theta: np.ndarray, w: np.ndarray) -> np.ndarray:
    K, a1, a2, d = theta[:4]
    D = a2 - w * w + 1j * a1 * w
    return np.stack([1 / D, -K * 1j * w / D**2, -K / D**2, -np.ones_like(D)], axis=1)


def _eq3_jac(theta: np.ndarray, w: np.ndarray) -> np.ndarray:
    K, a1, a2, d, alpha = theta
    p = alpha / (1j * w + alpha)
    J4 = _eq4_jac(theta, w)
    return np.stack([
        J4[:, 0] - p / a2,
        J4[:, 1],
        J4[:, 2] + K / a2**2 * p,
        J4[:, 3] + p,
        -(K / a2 - d) * 1j * w / (1j * w + alpha) ** 2,
    ], axis=1)


@dataclass(frozen=True)
class _Structure:
    label: str            # "eq4" / "eq3"
    names: tuple
    response: Any
    jac: Any
    log_params: tuple     # indices fitted as log(theta) (positive parameters)


_EQ4 = _Structure("eq4", EMPIRICAL_NAMES, eq4_response, _eq4_jac, (0, 1, 2))
_EQ3 = _Structure("eq3", FULL_NAMES, eq3_response, _eq3_jac, (0, 1, 2, 4))


# --------------------------------------------------------------------------
# starting values
# --------------------------------------------------------------------------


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


# --------------------------------------------------------------------------
# the nonlinear fit
# --------------------------------------------------------------------------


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


_MAX_PASSES = 8       # reweighting passes; three or four reach the fixed point
_LOG_BOX = 40.0       # log-parameters stay within e^+-40 of the start
_LIN_BOX = 1e9        # d stays within 1e9 of its scale
_WEIGHT_FLOOR = 3.0   # model-based relative weights never exceed this factor times 1/|G_data|
_NO_CONTRACTION = 0.5  # pass-to-pass move ratio above which reweighting is given up
_PASS_TOL = 1e-9      # largest change of a scaled parameter that ends the passes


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


# --------------------------------------------------------------------------
# the result
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class DecadeResidual:
    """Relative RMS residual over one decade of the measured band."""

    f_lo_hz: float
    f_hi_hz: float
    n_points: int
    residual_rms: float

    def to_dict(self) -> dict:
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
        return tuple(self.params)

    @property
    def physical(self) -> PhysicalParams | None:
        """Table 2 parameters ``k, k0, m, r`` from the fit (None if non-physical)."""
        return None if self.fit is None else self.fit.to_physical()

    @property
    def piston_pole(self) -> float | None:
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


def _check_fit_args(data: FRFData, loss: str, n_params: int, label: str, names: tuple) -> None:
    if not isinstance(data, FRFData):
        raise ValueError(
            f"data must be an FRFData, got {type(data).__name__}; build one with "
            "FRFData.from_re_im(freq_hz, re, im) or FRFData.from_mag_phase(...)"
        )
    check_choice("loss", loss, LOSSES)
    if not np.any(data.response):
        raise ValueError("the response is zero at every frequency; check the data columns")
    if data.n_points < n_params:
        raise ValueError(
            f"the FRF has {data.n_points} point{'s' if data.n_points != 1 else ''} but the {label} fit has "
            f"{n_params} parameters ({', '.join(names)}); measure at least {n_params} frequencies "
            "(for useful error bars: dozens, dense around the resonance)"
        )


def _band_warnings(data: FRFData, theta: np.ndarray) -> list:
    K, a1, a2 = theta[:3]
    f_lo, f_hi = data.band_hz
    fn = float(np.sqrt(a2) / (2 * np.pi))
    zeta = float(a1 / (2 * np.sqrt(a2)))
    bw = 2 * zeta * fn          # half-power bandwidth, Hz
    out = []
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
    data : FRFData
        At least 4 points (one per parameter).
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
