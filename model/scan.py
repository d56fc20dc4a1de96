"""Raster scan: the triangle wave, input shaping (eq. 5) and tracking metrics.

A triangle of amplitude ``A`` and fundamental ``w0`` is the sine series

    f_d(t) = sum_{k odd} a_k sin(k w0 t),  a_k = 8 A (-1)^((k-1)/2) / (pi k)^2,

truncated at the harmonic order ``max_harmonic`` (the paper's ``N``). A signal
``sum Im(c_k exp(j k w0 t))`` is represented by its complex harmonic
amplitudes ``c_k``; an LTI system maps ``c_k`` to ``c_k H(j k w0)``, which
gives the periodic steady state exactly, one harmonic at a time. Waveforms on
a uniform time grid come from one inverse real FFT per sample (vectorised
over the batch) on the numpy path, the reference; with the compiled kernels
(``kernels.ENABLED``) :mod:`model.kernels_scan` computes the same figures from
half-period waveforms, two per complex FFT, in one fused pass per sample.

Scan conventions (identical for every method, so that they compare):

- the *desired* tip motion is ``f_d`` truncated at ``max_harmonic``; errors
  are relative to its amplitude ``A``;
- a "raw" scan applies the triangle scaled by the *nominal* static gain
  (``r = f_d / H_nom(0)``: the usual static calibration of a scanner);
- a "shaped" scan applies eq. (5) designed on the nominal model
  (``r_k = a_k / H_nom(j w_k)``) -- exact on the nominal tube, and only as
  good as the model on a drifted one.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from ._checks import check_choice, check_int, check_real, json_safe
from . import kernels, kernels_scan
from .poly import Rational, polyval_rows, stack

__all__ = [
    "Scan",
    "PAPER_SCAN",
    "triangle_harmonics",
    "shaped_reference",
    "raw_reference",
    "Tracking",
    "tracking_metrics",
    "waveforms",
    "simulate",
    "harmonic_response",
]


@dataclass(frozen=True)
class Scan:
    """A triangle raster scan.

    Parameters
    ----------
    frequency_hz : float
        Fundamental of the triangle, > 0 (40 Hz in Figs. 5 and 10).
    amplitude : float
        Desired tip-displacement amplitude in the units of the tube's
        displacement output, > 0. The default 5.5e-6 is the 5.5 uC triangle
        of Fig. 5 in static-equivalent units (displacement gain 1 m/C).
    max_harmonic : int
        Highest (odd) harmonic order kept, >= 1 (the paper's ``N``). The
        default 127 reaches 5.1 kHz, six times the resonance; the neglected
        coefficients are below 6e-5 A.
    samples_per_period : int
        Time grid of the metrics; a power of two > 2 * max_harmonic. Peaks
        are refined between samples from the harmonics themselves (a Newton
        step on the derivative) at the crests the grid picks out, so they are
        those of the continuous waveform except where the grid misses the
        highest crest for a neighbour of nearly the same height. On perturbed
        tubes of the default sweep the default grid's error peaks agree
        with a 32 times finer grid's to a median of about 1e-10 (relative)
        and the charge peak, at the triangle's rounded corners, to about
        1e-5; the largest differences seen are some 1e-4 for the peak error
        and 1e-3 for the peak shape error (``tests/test_scan.py`` holds
        them to 2e-3).
    central_fraction : float
        Fraction of each ramp, centred, used by the "central" metrics (0.8).
    """

    frequency_hz: float = 40.0
    amplitude: float = 5.5e-6
    max_harmonic: int = 127
    samples_per_period: int = 512
    central_fraction: float = 0.8

    def __post_init__(self):
        object.__setattr__(self, "frequency_hz", check_real("frequency_hz", self.frequency_hz, lo=0.0))
        object.__setattr__(self, "amplitude", check_real("amplitude", self.amplitude, lo=0.0))
        check_int("max_harmonic", self.max_harmonic, lo=1, hi=100_000)
        check_int("samples_per_period", self.samples_per_period, lo=8, hi=2**22)
        n = self.samples_per_period
        if n & (n - 1):
            raise ValueError(f"samples_per_period = {n} is not allowed; it must be a power of two (e.g. 1024)")
        if n <= 2 * self.max_harmonic:
            raise ValueError(
                f"samples_per_period = {n} is too small for max_harmonic = {self.max_harmonic}; "
                f"it must exceed 2 * max_harmonic = {2 * self.max_harmonic}"
            )
        object.__setattr__(
            self, "central_fraction", check_real("central_fraction", self.central_fraction, lo=0.0, hi=1.0)
        )

    @property
    def orders(self) -> np.ndarray:
        """Odd harmonic orders 1, 3, ..., max_harmonic."""
        return np.arange(1, self.max_harmonic + 1, 2)

    @property
    def harmonic_rad_s(self) -> np.ndarray:
        """Angular frequencies of the odd harmonics :attr:`orders` (rad/s), ``2 pi f0 k``."""
        return 2 * np.pi * self.frequency_hz * self.orders

    @property
    def period_s(self) -> float:
        """Period of the triangle (s), ``1 / frequency_hz``."""
        return 1.0 / self.frequency_hz

    @property
    def time_s(self) -> np.ndarray:
        """One period of the metric time grid."""
        return np.arange(self.samples_per_period) * (self.period_s / self.samples_per_period)

    @property
    def central_mask(self) -> np.ndarray:
        """Samples within the central ``central_fraction`` of each ramp.

        Ramps are centred at t = 0, T/2 and T; each lasts T/2.
        """
        t = self.time_s / self.period_s  # in [0, 1)
        half = 0.5 * self.central_fraction * 0.5
        u = np.mod(t, 0.5)
        return (u <= half) | (u >= 0.5 - half)

    def to_dict(self) -> dict:
        """JSON-safe dict of the fields (inputs of :class:`Scan` again)."""
        return {f.name: json_safe(getattr(self, f.name)) for f in fields(self)}


#: The scan of Figs. 5 and 10.
PAPER_SCAN = Scan()


def triangle_harmonics(scan: Scan) -> np.ndarray:
    """Sine-series coefficients ``a_k`` of the desired triangle (odd ``k`` only)."""
    k = scan.orders
    return 8 * scan.amplitude * np.where((k - 1) // 2 % 2 == 0, 1.0, -1.0) / (np.pi * k) ** 2


def harmonic_response(H: Rational, scan: Scan) -> np.ndarray:
    """``H(j k w0)`` at the scan harmonics: ``(n, n_h)`` for batched ``H``, else ``(n_h,)``."""
    num, den = stack(H.num), stack(H.den)
    s = 1j * scan.harmonic_rad_s
    batched = num.ndim == 2 or den.ndim == 2
    with np.errstate(divide="ignore", invalid="ignore"):
        out = polyval_rows(np.atleast_2d(num), s[None, :]) / polyval_rows(np.atleast_2d(den), s[None, :])
    return out if batched else out[0]


def _dc(H: Rational) -> Any:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray(H.num[-1], float) / np.asarray(H.den[-1], float)


def raw_reference(H_nominal: Rational, scan: Scan, calibration: str = "dc") -> np.ndarray:
    """Harmonics of the calibrated triangle ``f_d / g_cal``.

    Parameters
    ----------
    H_nominal : Rational
        The nominal model the scan is calibrated on.
    scan : Scan
    calibration : {"dc", "fundamental"}
        ``"dc"``: ``g_cal = H_nom(0)``, the usual static calibration of a
        scanner. ``"fundamental"``: ``g_cal = |H_nom(j w0)|`` (with the sign of
        its real part), the gain of the system at the scan fundamental -- what
        a calibration that measures the size of the scanned line finds. For
        the paper's closed loop the two differ sevenfold (``|T_d(0)| = 7.8``,
        an artefact of eq. (4), against 1.08 at 40 Hz).
    """
    check_choice("calibration", calibration, ("dc", "fundamental"))
    if calibration == "dc":
        g = _dc(H_nominal)
    else:
        h1 = harmonic_response(H_nominal, scan)[..., 0]
        g = np.where(np.real(h1) < 0, -1.0, 1.0) * np.abs(h1)
    if not np.all(np.isfinite(g)) or np.any(g == 0):
        raise ValueError(f"the nominal transfer function has no finite, nonzero gain ({calibration}) "
                         "to calibrate the scan")
    a = triangle_harmonics(scan)
    return a / g if np.ndim(g) == 0 else a[None, :] / g[:, None]


def shaped_reference(H_nominal: Rational, scan: Scan) -> np.ndarray:
    """Eq. (5): ``r_k = a_k / H_nom(j w_k)`` as complex harmonic amplitudes.

    ``a_k/|H| sin(w_k t - phi_k)`` with ``phi_k = angle H(j w_k)`` is
    ``Im(a_k / H(j w_k) exp(j w_k t))``. Works for any transfer function,
    open loop (G_dq) or closed loop (G_dq^cl).
    """
    Hk = harmonic_response(H_nominal, scan)
    if np.any(Hk == 0) or not np.all(np.isfinite(Hk)):
        raise ValueError("the nominal transfer function vanishes or is infinite at a scan harmonic; "
                         "eq. (5) cannot invert it")
    return triangle_harmonics(scan) / Hk


def _waveform(c: np.ndarray, scan: Scan) -> np.ndarray:
    """Time samples of ``sum Im(c_k exp(j k w0 t))`` over one period, batched."""
    c = np.atleast_2d(c)
    N = scan.samples_per_period
    X = np.zeros((c.shape[0], N // 2 + 1), dtype=complex)
    X[:, scan.orders] = -0.5j * N * c
    return np.fft.irfft(X, n=N, axis=1)


@dataclass(frozen=True)
class Tracking:
    """Periodic-steady-state tracking figures (scalars or ``(n,)`` arrays).

    Errors are relative to the scan amplitude; ``peak_charge`` is in C.

    Attributes
    ----------
    rms_error, peak_error : absolute error ``y - f_d`` over the whole period.
    rms_error_central, peak_error_central : the same over the central part
        of each ramp (``Scan.central_fraction``).
    peak_charge : largest tube charge (C).
    gain_error : ``g* - 1`` with ``g* = <y, f_d> / <f_d, f_d>`` over one
        period: the static gain a recalibration of the scanner would find.
    rms_shape_error, peak_shape_error : error ``y / g* - f_d`` left after that
        recalibration (what corrugates an image), relative to the amplitude.
    """

    rms_error: Any
    peak_error: Any
    rms_error_central: Any
    peak_error_central: Any
    peak_charge: Any
    gain_error: Any
    rms_shape_error: Any
    peak_shape_error: Any

    def to_dict(self) -> dict:
        """JSON-safe dict of the figures (arrays as lists, NaN as null)."""
        return {f.name: json_safe(getattr(self, f.name)) for f in fields(self)}


def _ramp_slices(scan: Scan) -> list[slice]:
    """The central part of each ramp as contiguous index ranges of the time grid."""
    mask = scan.central_mask
    edges = np.flatnonzero(np.diff(np.concatenate([[False], mask, [False]]).astype(int)))
    return [slice(int(lo), int(hi)) for lo, hi in zip(edges[::2], edges[1::2])]


def _series(c: np.ndarray, t: np.ndarray, scan: Scan):
    """``x(t) = sum Im(c_k exp(j k w0 t))`` and its first two derivatives, per row.

    ``exp(j k w0 t)`` for the odd orders comes from one complex exponential and
    a running product with its square (no transcendental per harmonic).
    """
    z = np.exp(1j * 2 * np.pi * scan.frequency_hz * t)
    steps = np.empty(c.shape, dtype=complex)
    steps[:, 0] = z
    steps[:, 1:] = (z * z)[:, None]
    E = c * np.cumprod(steps, axis=1)
    w = scan.harmonic_rad_s
    return E.imag.sum(axis=1), E.real @ w, -(E.imag @ (w * w))


def _peak_abs(x: np.ndarray, c: np.ndarray, scan: Scan, mask: np.ndarray, t_lo: np.ndarray,
              t_hi: np.ndarray, seeds: int = 2) -> np.ndarray:
    """``max |x(t)|`` of the waveform ``x``: the compiled kernel, or the numpy reference."""
    if kernels.ENABLED:
        return kernels.peak_abs(x, c, scan.harmonic_rad_s, scan.frequency_hz, scan.period_s / x.shape[1],
                                mask, t_lo, t_hi, seeds)
    return _peak_abs_numpy(x, c, scan, mask, t_lo, t_hi, seeds)


def _peak_abs_numpy(x: np.ndarray, c: np.ndarray, scan: Scan, mask: np.ndarray, t_lo: np.ndarray,
                    t_hi: np.ndarray, seeds: int = 2) -> np.ndarray:
    """``max |x(t)|`` of the band-limited waveform over the time samples ``mask``.

    ``x`` holds the samples of ``sum Im(c_k exp(j k w0 t))`` over the first
    ``mask.size`` columns of the period; ``t_lo``/``t_hi`` give, per column,
    the time interval the peak must stay in (the ramp part it belongs to).
    ``seeds`` seeds (the largest sample, then each time the largest one a
    few samples away from the previous seeds: sharp corner features or the
    ripple of a residual resonance, of nearly equal height, compete) are each located
    between samples by the parabola through three samples, then corrected by
    one Newton step on ``x'(t) = 0`` evaluated exactly from the harmonics.
    The peak is thus that of the continuous waveform, not of its samples.
    """
    N = x.shape[1]
    dt = scan.period_s / N
    rows = np.arange(x.shape[0])
    m = mask.size
    score = np.abs(x[:, :m])
    if not mask.all():
        score[:, ~mask] = -np.inf
    best = score.max(axis=1)
    for seed in range(seeds):
        i = np.argmax(score, axis=1)
        if seed < seeds - 1:
            np.put_along_axis(score, np.clip(i[:, None] + np.arange(-3, 4)[None, :], 0, m - 1),
                              -np.inf, axis=1)
        lo, hi = t_lo[i], t_hi[i]
        sgn = np.where(x[rows, i] < 0, -1.0, 1.0)
        y0, ym, yp = sgn * x[rows, i], sgn * x[rows, (i - 1) % N], sgn * x[rows, (i + 1) % N]
        curv = yp - 2.0 * y0 + ym
        with np.errstate(divide="ignore", invalid="ignore"):
            frac = np.where((curv < 0) & (y0 >= ym) & (y0 >= yp), 0.5 * (ym - yp) / curv, 0.0)
        t = np.clip((i + frac) * dt, lo, hi)
        v, d1, d2 = _series(c, t, scan)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = -d1 / d2
            newton = v + 0.5 * d1 * step  # x(t + step) to second order
        ok = (np.sign(v) * d2 < 0) & (np.abs(step) <= dt) & (t + step >= lo) & (t + step <= hi)
        val = np.where(ok, np.abs(newton), np.abs(v))
        best = np.maximum(best, np.where(np.isfinite(val), val, 0.0))
    return best


@functools.lru_cache(maxsize=16)
def _kernel_geometry(scan: Scan) -> dict:
    """:func:`model.kernels_scan.geometry` of ``scan``, computed once per scan."""
    return kernels_scan.geometry(scan, triangle_harmonics(scan))


# rows per inverse FFT block: keeps the (block, samples_per_period) arrays in cache
_BLOCK = 512


def tracking_metrics(reference: np.ndarray, H_out: np.ndarray, H_charge: np.ndarray | None,
                     scan: Scan, valid: Any = True) -> Tracking:
    """Tracking figures of a scan, exactly in periodic steady state.

    The whole-period RMS error follows from the harmonics by Parseval; peaks
    and the central-ramp figures from one inverse FFT per sample, in blocks
    (on the kernel path: :func:`model.kernels_scan.tracking_rows`, the same
    algorithm, equal to rounding).

    Parameters
    ----------
    reference : ndarray (n_h,) or (n, n_h), complex
        Harmonics of the applied reference (:func:`raw_reference`,
        :func:`shaped_reference`).
    H_out : ndarray, complex
        Reference -> tip displacement of the *actual* (perturbed) system at
        the scan harmonics (:func:`harmonic_response`).
    H_charge : ndarray, complex, or None
        Reference -> tube charge (the closed loop's ``S``); None for open
        loop, where the charge is the reference itself.
    valid : bool or bool array
        Samples to evaluate (e.g. the stable loops); others get NaN, because
        the steady state of an unstable loop does not exist.
    """
    batched = max(np.ndim(reference), np.ndim(H_out), np.ndim(valid) + 1) >= 2
    n = max(np.atleast_2d(reference).shape[0], np.atleast_2d(H_out).shape[0],
            np.size(valid) if np.ndim(valid) else 1)
    n_h = scan.orders.size
    ref = np.broadcast_to(np.atleast_2d(reference), (n, n_h))
    Ho = np.broadcast_to(np.atleast_2d(H_out), (n, n_h))
    Hq = None if H_charge is None else np.broadcast_to(np.atleast_2d(H_charge), (n, n_h))
    ok = np.broadcast_to(np.asarray(valid, bool), (n,))
    # |x| repeats every half period (odd harmonics), so peaks are searched in the first half;
    # the central parts there are [0, h T] and [(1/2 - h) T, T/2], h = central_fraction / 4
    N2 = scan.samples_per_period // 2
    central_mask = scan.central_mask[:N2]
    if not central_mask.any():
        raise ValueError("central_fraction leaves no sample of the ramps' centres; raise samples_per_period")
    whole = (np.ones(N2, bool), np.full(N2, 0.0), np.full(N2, 0.5 * scan.period_s))
    idx = np.flatnonzero(ok)
    # open loop with one reference for every sample: the charge is that reference, once
    shared_q = None
    if Hq is None and np.ndim(reference) == 1 and idx.size:
        c0 = np.atleast_2d(np.asarray(reference, dtype=complex))
        shared_q = float(_peak_abs(_waveform(c0, scan), c0, scan, *whole)[0])
    if kernels.ENABLED:
        fig = np.full((len(kernels_scan._FIGURES), n), np.nan)
        kernels_scan.tracking_rows(kernels_scan.kernel_rows(reference, ref), kernels_scan.kernel_rows(H_out, Ho),
                                   None if Hq is None else kernels_scan.kernel_rows(H_charge, Hq), shared_q is None, idx,
                                   _kernel_geometry(scan), fig)
        out = dict(zip(kernels_scan._FIGURES, fig))
        if shared_q is not None:
            out["peak_charge"][idx] = shared_q
        return _tracking_result(out, batched)
    a = triangle_harmonics(scan)
    names = ("rms_error", "peak_error", "rms_error_central", "peak_error_central", "peak_charge",
             "gain_error", "rms_shape_error", "peak_shape_error")
    a_norm = float(np.dot(a, a))
    f_wave = _waveform(a, scan)[0]
    out = {k: np.full(n, np.nan) for k in names}
    slices = _ramp_slices(scan)
    half = 0.25 * scan.central_fraction
    first_part = scan.time_s[:N2] < 0.25 * scan.period_s
    central = (central_mask, np.where(first_part, 0.0, (0.5 - half) * scan.period_s),
               np.where(first_part, half * scan.period_s, 0.5 * scan.period_s))
    edges_t = scan.period_s * np.array([half, 0.5 - half, 0.5 + half, 1.0 - half])
    edge_basis = np.exp(1j * np.outer(scan.harmonic_rad_s, edges_t))
    n_central = sum(s.stop - s.start for s in slices)
    contiguous = idx.size == n  # every sample valid: blocks are views, not copies
    for start in range(0, idx.size, _BLOCK):
        rows = slice(start, min(start + _BLOCK, n)) if contiguous else idx[start:start + _BLOCK]
        r = ref[rows]
        y = r * Ho[rows]
        b = y - a[None, :]
        # <y, f_d> = sum 0.5 Re(y_k) a_k over a period (a_k real): Parseval, harmonic by harmonic
        g = (y.real @ a) / a_norm
        out["gain_error"][rows] = g - 1.0
        out["rms_error"][rows] = np.sqrt(0.5 * np.sum(b.real**2 + b.imag**2, axis=1)) / scan.amplitude
        with np.errstate(divide="ignore", invalid="ignore"):
            bs = y / g[:, None] - a[None, :]
        out["rms_shape_error"][rows] = np.sqrt(0.5 * np.sum(bs.real**2 + bs.imag**2, axis=1)) / scan.amplitude
        e = _waveform(b, scan)
        # y/g - f_d = e/g + f_d (1/g - 1): the shape-error waveform without another inverse FFT
        with np.errstate(divide="ignore", invalid="ignore"):
            es = e / g[:, None]
            es += np.outer(1.0 / g - 1.0, f_wave)
        # a shape error is mostly resonance ripple: lobes of nearly equal height, so more seeds
        out["peak_shape_error"][rows] = _peak_abs(es, bs, scan, *whole, seeds=4) / scan.amplitude
        out["peak_error"][rows] = _peak_abs(e, b, scan, *whole) / scan.amplitude
        sq = sum(np.einsum("ij,ij->i", e[:, s], e[:, s]) for s in slices)
        out["rms_error_central"][rows] = np.sqrt(sq / n_central) / scan.amplitude
        # the central peak may sit on a ramp's 10 % mark, between samples: evaluate the ends exactly
        ends = np.abs(np.imag(b @ edge_basis))
        out["peak_error_central"][rows] = np.maximum(
            _peak_abs(e, b, scan, *central),
            ends.max(axis=1)) / scan.amplitude
        if shared_q is not None:
            out["peak_charge"][rows] = shared_q
            continue
        cq = r if Hq is None else r * Hq[rows]
        out["peak_charge"][rows] = _peak_abs(_waveform(cq, scan), cq, scan, *whole)
    return _tracking_result(out, batched)


def _tracking_result(out: dict, batched: bool) -> Tracking:
    """The figures as :class:`Tracking`: ``(n,)`` arrays, or floats for unbatched input."""
    if not batched:
        out = {k: float(v[0]) for k, v in out.items()}
    return Tracking(**out)


def waveforms(reference: np.ndarray, H_out: np.ndarray, H_charge: np.ndarray | None,
              scan: Scan) -> dict[str, np.ndarray]:
    """One period of the desired, actual and charge waveforms (for plots).

    Parameters
    ----------
    reference : ndarray (m,) or (n, m)
        Complex harmonic amplitudes of the applied reference (sine-series convention).
    H_out : ndarray (m,) or (n, m)
        Response from the reference to the output at the harmonics.
    H_charge : ndarray or None
        Response from the reference to the tube charge (None: the reference is the charge).
    scan : Scan

    Returns
    -------
    dict
        ``time_s``, ``desired``, ``output``, ``error`` (absolute) and ``charge``,
        each shaped ``(n, N)`` for batched input or ``(N,)``.
    """
    ref = np.atleast_2d(reference)
    Ho = np.atleast_2d(H_out)
    n = max(ref.shape[0], Ho.shape[0])
    ref = np.broadcast_to(ref, (n, ref.shape[1]))
    batched = max(np.ndim(reference), np.ndim(H_out)) >= 2
    desired = _waveform(triangle_harmonics(scan), scan)
    out = _waveform(ref * Ho, scan)
    q = _waveform(ref if H_charge is None else ref * np.atleast_2d(H_charge), scan)
    res = {"time_s": scan.time_s, "desired": desired[0], "output": out, "error": out - desired, "charge": q}
    if not batched:
        res = {k: (v[0] if np.ndim(v) == 2 else v) for k, v in res.items()}
    return res


# the time-domain simulation lives in model/simulate.py; kept importable from here
from .simulate import simulate  # noqa: E402
