"""Compiled tracking figures of a scan: half-period waveforms in pairs, two compiled passes per block.

The numpy path of :func:`model.scan.tracking_metrics` (``kernels.ENABLED =
False``) stays the reference; this module computes the same figures with the
same peak algorithm (``model.scan._peak_abs_numpy``: seeds, parabola, one
Newton step) from cheaper waveforms, in one compiled pass per sample.

Half-period waveforms, two per complex FFT
------------------------------------------
The scan harmonics are the odd orders ``k = 2m + 1``, ``m = 0 .. M - 1``, on
``N = samples_per_period`` samples, ``t_n = n T / N``, ``w0 t_n = pi n / L``
with ``L = N / 2``. A waveform ``x(t) = sum_m Im(c_m e^{j k w0 t})`` is
anti-periodic (``x(t + T/2) = -x(t)``), so ``|x|`` is known from the first
``L`` samples. With ``z_n = e^{j pi n / L}`` and ``W = e^{j 2 pi / L}``::

    e^{j (2m + 1) w0 t_n} = z_n W^{m n},
    Im(u) = (u - conj u) / (2 j),   conj(z_n) = z_n W^{-n},

so for two coefficient rows ``c`` and ``c'`` (``x`` and ``x'``)::

    x_n + j x'_n = z_n sum_b D_b W^{b n},   n = 0 .. L - 1,
    D_m         = (c'_m - j c_m) / 2,               m = 0 .. M - 1,
    D_{L-1-m}   = (j conj(c_m) - conj(c'_m)) / 2,   (bins L - M .. L - 1)

and every other bin zero (``L - M > M - 1`` because ``N > 2 max_harmonic``):
one ``L``-point complex inverse FFT (``numpy.fft.ifft``, ``norm="forward"``:
no ``1/L``) gives two real half-period waveforms, the real and the imaginary
part of ``z_n S_n``. The reference path spends one ``N``-point inverse real
FFT per waveform. :func:`half_period_waveforms` is this identity;
``tests/test_kernels.py`` holds it against ``model.scan._waveform``.

The compiled passes
-------------------
Per block of :data:`BLOCK` samples, a front pass (``kernels_crest._front_kernel``)
forms each sample's harmonics in place (no gathered copies of the inputs), the
Parseval figures and the FFT spectra; after one inverse FFT the fused kernel
(``kernels_crest._tracking_kernel``), per sample, builds the error waveform
``e`` from its FFT row, the shape-error waveform ``e / g + (1 / g - 1) f_d`` on the fly (no ``(n, N)``
temporary, the formula of the reference path), the central sum of squares,
and runs the peak searches of the reference (whole period, 2 seeds; central
part, 2 seeds, plus the exact values at the ramps' ends; shape error, 4
seeds; charge, 2 seeds) on the ``L``-sample buffers, with the exact
savings of :mod:`model.kernels_crest` (pruning, sharing), where the
compiled kernels live.
"""

from __future__ import annotations

import numpy as np

from .kernels import _writable_c
from .kernels_crest import _front_kernel, _pack_kernel, _tracking_kernel

__all__ = ["geometry", "half_period_waveforms", "kernel_rows", "pack_pairs", "tracking_rows"]


def pack_pairs(c1: np.ndarray, c2: np.ndarray | None, L: int) -> tuple[np.ndarray, np.ndarray]:
    """Spectra ``D`` (``(n, L)``, complex) whose inverse FFT carries the waveforms of ``c1`` and ``c2``.

    Parameters
    ----------
    c1, c2 : ndarray (n, M), complex
        Odd-harmonic amplitudes of the real and the imaginary part's waveform
        (``c2 = None``: zeros). Non-finite rows are packed as zeros, so they
        cannot spoil the other waveform of their pair.
    L : int
        Half the samples per period (``> 2 M - 1``).

    Returns
    -------
    D : ndarray (n, L), complex
        The spectra of ``x1 / s1 + j x2 / s2``.
    scale : ndarray (2, n)
        The powers of two ``s1``, ``s2`` to multiply the two parts by.
    """
    c1 = np.ascontiguousarray(c1, dtype=complex)
    n, M = c1.shape
    if L <= 2 * M - 1:
        raise ValueError(f"L = {L} half-period samples cannot hold {M} odd harmonics; it must exceed {2 * M - 1}")
    c2 = np.zeros_like(c1) if c2 is None else np.ascontiguousarray(c2, dtype=complex)
    rows = np.arange(n)
    src, scale = [], np.empty((2, n))
    for k, c in enumerate((c1, c2)):
        sumsq = np.sum(c.real**2 + c.imag**2, axis=1)
        finite = np.isfinite(c.real).all(axis=1) & np.isfinite(c.imag).all(axis=1)
        src.append(np.where(finite, rows, -1))
        with np.errstate(invalid="ignore"):
            top = np.sqrt(sumsq)
        use = np.isfinite(top) & (top > 0)
        scale[k] = np.where(use, np.ldexp(1.0, np.frexp(np.where(use, top, 1.0))[1]), 1.0)
    D = np.empty((n, L), dtype=complex)
    _pack_kernel(c1, src[0], c2, src[1], scale, L, D)
    return D, scale


def _twiddle(L: int) -> np.ndarray:
    return np.exp(1j * np.pi * np.arange(L) / L)


def half_period_waveforms(c1: np.ndarray, c2: np.ndarray | None, samples_per_period: int) -> tuple:
    """First half period of ``sum_m Im(c_m e^{j (2m+1) w0 t})`` for two rows at once (one complex FFT).

    Parameters
    ----------
    c1, c2 : ndarray (n, M), complex
        Amplitudes of the odd orders ``1, 3, ..., 2M - 1`` (``c2 = None``: zeros).
    samples_per_period : int
        ``N``; the waveforms are sampled at ``t_n = n T / N``, ``n < N / 2``.

    Returns
    -------
    (x1, x2) : ndarray (n, N / 2) each
        The identity of the module docstring: ``x1 + j x2 = z_n sum_b D_b W^{bn}``.
    """
    L = samples_per_period // 2
    D, scale = pack_pairs(np.atleast_2d(c1), None if c2 is None else np.atleast_2d(c2), L)
    S = np.fft.ifft(D, axis=1, norm="forward") * _twiddle(L)[None, :]
    return S.real * scale[0][:, None], S.imag * scale[1][:, None]


def kernel_rows(x, full: np.ndarray) -> np.ndarray:
    """``x`` as the kernels take it: writable complex C-contiguous ``(1, M)`` (one row for all) or ``(n, M)``.

    ``full`` is ``x`` broadcast to ``(n, M)`` (which checked the shapes). One
    argument type, whatever the caller holds (a real triangle, a read-only
    cached reference), means one compilation of the kernels: each other type
    cost a first run one more (``_front_kernel`` was compiled six times in one
    study). A real row times a complex one gives the same floats as numba's
    mixed product. Only a read-only or non-complex array is copied.
    """
    x = np.atleast_2d(x)
    if x.shape != full.shape and x.shape[0] != 1:
        x = full
    return _writable_c(x, complex)


def geometry(scan, a: np.ndarray) -> dict:
    """The constants of the kernel path for one scan (``model.scan.Scan``), arrays read-only.

    Per half-period sample (``cols``): the triangle, the central part's
    ``-inf`` mask and 0/1 weight, the time bounds of the whole and the central
    searches; per harmonic (``harm``): ``w``, ``w^2``, ``(w dt)^2 / 8``,
    ``(w dt)^3 / 6``; the ramp ends within the half period; scalars.
    """
    N2 = scan.samples_per_period // 2
    half = 0.25 * scan.central_fraction
    central_mask = scan.central_mask[:N2]
    first_part = scan.time_s[:N2] < 0.25 * scan.period_s
    c_lo = np.where(first_part, 0.0, (0.5 - half) * scan.period_s)
    c_hi = np.where(first_part, half * scan.period_s, 0.5 * scan.period_s)
    w, dt = scan.harmonic_rad_s, scan.period_s / scan.samples_per_period
    f = half_period_waveforms(a, None, scan.samples_per_period)[0][0]
    edges_t = scan.period_s * np.array([half, 0.5 - half])
    geometry = {
        "L": N2, "a": a, "a_norm": float(np.dot(a, a)), "amplitude": float(scan.amplitude),
        "z": np.exp(1j * np.pi * np.arange(N2) / N2),
        "cols": np.ascontiguousarray([f, np.where(central_mask, 0.0, -np.inf), central_mask.astype(float),
                                      np.zeros(N2), np.full(N2, 0.5 * scan.period_s), c_lo, c_hi]),
        "harm": np.ascontiguousarray([w, w * w, (w * dt) ** 2 / 8.0, (w * dt) ** 3 / 6.0]),
        "edges": np.exp(1j * np.outer(w, edges_t)),
        "consts": np.array([float(np.abs(a).sum()), float(scan.frequency_hz), dt, float(central_mask.sum()),
                            float(scan.amplitude)]),
    }
    for v in geometry.values():
        if isinstance(v, np.ndarray):
            v.setflags(write=False)
    return geometry


#: numpy >= 2.0 transforms into a given array: each block's spectra are overwritten in place (a new
#: array per block cost 1 % of an evaluate). numpy.fft, not scipy.fft: both are pocketfft (with numpy
#: 2.4 and scipy 1.17 the evaluated figures are the same bytes), and a sweep worker no longer imports
#: scipy.fft, about 0.1 s of its start-up
_FFT_OUT = np.lib.NumpyVersion(np.__version__) >= "2.0.0"

#: samples per block of the kernel path: its (block, N / 2) complex spectra stay in cache.
#: Blocks of 128 to 512 samples time the same (benchmarks/bench_sweep.py --tracking); the
#: block fixes which two errors share an FFT without the charge (block rows k and h + k),
#: hence the FFT's rounding, so 128 keeps the figures those of earlier releases, bit for bit
BLOCK = 128

_FIGURES = ("peak_error", "peak_error_central", "rms_error_central", "peak_shape_error", "rms_shape_error",
            "peak_charge", "gain_error", "rms_error")


def tracking_rows(ref: np.ndarray, H_out: np.ndarray, H_charge: np.ndarray | None, charge: bool,
                  rows: np.ndarray, geometry: dict, out: np.ndarray, prune: bool = True) -> None:
    """Tracking figures of the samples ``rows``: the kernel path of ``model.scan.tracking_metrics``.

    Blocks of :data:`BLOCK` samples each take one compiled pass for the
    harmonics, the Parseval figures and the FFT spectra, one complex inverse
    FFT, and one compiled pass for the peaks.

    Parameters
    ----------
    ref, H_out : ndarray (n or 1, M), complex, writable, C-contiguous (:func:`kernel_rows`)
        Harmonics of the applied reference and the response to the tip; one row
        serves every sample.
    H_charge : ndarray (n or 1, M), complex, or None
        Response to the tube charge; None: the charge is the reference.
    charge : bool
        Compute the charge peak (False leaves it NaN: the caller knows it).
    rows : ndarray (k,), int64
        The samples to evaluate (indices into ``out``'s columns).
    geometry : dict
        The scan's constants (``model.scan._kernel_geometry``).
    out : ndarray (8, n), float
        Filled in place at columns ``rows``: the figures :data:`_FIGURES` in
        that order, errors relative to the amplitude, the charge peak in C.
        Samples with non-finite harmonics get NaN peaks, as on the numpy path.
    prune : bool
        Skip refinements that provably cannot raise a peak (exact; False only to test that).
    """
    G = geometry
    M = ref.shape[1]
    L = G["L"]
    q_mode = 0 if not charge else (1 if H_charge is None else 2)
    Hq = H_out if H_charge is None else H_charge
    n = min(BLOCK, rows.size)
    b, bs, cq = (np.empty((n, M), dtype=complex) for _ in range(3))
    g, D = np.empty(n), np.empty((n, L), dtype=complex)
    for start in range(0, rows.size, BLOCK):
        blk = rows[start:start + BLOCK]
        k = blk.size
        # per block, so that every array the kernels take is C-contiguous: one compiled signature
        scale, src = np.empty((2, k)), np.empty((4, k), dtype=np.int64)
        used = _front_kernel(ref, H_out, Hq, blk, q_mode, G["a"], G["a_norm"], G["amplitude"], b[:k], bs[:k], cq[:k],
                             g[:k], scale, src, D[:k], out)
        S = D[:used]
        S = np.fft.ifft(S, axis=1, norm="forward", out=S) if _FFT_OUT else np.fft.ifft(S, axis=1, norm="forward")
        _tracking_kernel(S, scale, src, blk, b[:k], bs[:k], g[:k], cq[:k], G["cols"], G["harm"], G["z"], G["edges"],
                         G["consts"], bool(prune), out)
