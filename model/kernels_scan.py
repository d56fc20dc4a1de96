"""Compiled tracking figures of a scan: half-period waveforms in pairs and one fused kernel per block.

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
one ``L``-point complex inverse FFT (``scipy.fft.ifft``, ``norm="forward"``:
no ``1/L``) gives two real half-period waveforms, the real and the imaginary
part of ``z_n S_n``. The reference path spends one ``N``-point inverse real
FFT per waveform. :func:`half_period_waveforms` is this identity;
``tests/test_kernels.py`` holds it against ``model.scan._waveform``.

The fused kernel
----------------
Per sample it builds the error waveform ``e`` from its FFT row, the
shape-error waveform ``e / g + (1 / g - 1) f_d`` on the fly (no ``(n, N)``
temporary, the formula of the reference path), the central sum of squares,
and runs the peak searches of the reference (whole period, 2 seeds; central
part, 2 seeds, plus the exact values at the ramps' ends; shape error, 4
seeds; charge, 2 seeds) on the ``L``-sample buffers, with the exact
savings of :mod:`model.kernels_crest` (pruning, sharing), where the
compiled kernels live.
"""

from __future__ import annotations

import numpy as np
import scipy.fft

from .kernels_crest import _pack_kernel, _prep_kernel, _tracking_kernel

__all__ = ["half_period_waveforms", "pack_pairs", "tracking_block"]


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
    S = scipy.fft.ifft(D, axis=1, norm="forward") * _twiddle(L)[None, :]
    return S.real * scale[0][:, None], S.imag * scale[1][:, None]


#: rows per block of the kernel path: its (block, N / 2) complex spectra stay in cache
BLOCK = 128

_FIGURES = ("peak_error", "peak_error_central", "rms_error_central", "peak_shape_error", "rms_shape_error",
            "peak_charge", "gain_error", "rms_error")


def tracking_block(ref: np.ndarray, H_out: np.ndarray, H_charge: np.ndarray | None, charge: bool,
                   geometry: dict, prune: bool = True) -> np.ndarray:
    """Tracking figures of one block of samples: the kernel path of ``model.scan.tracking_metrics``.

    Parameters
    ----------
    ref, H_out : ndarray (n, M), complex
        Harmonics of the applied reference and the response to the tip.
    H_charge : ndarray (n, M), complex, or None
        Response to the tube charge; None: the charge is the reference.
    charge : bool
        Compute the charge peak (False leaves it NaN: the caller knows it).
    geometry : dict
        The scan's constants (built by ``model.scan.tracking_metrics``).
    prune : bool
        Skip refinements that provably cannot raise a peak (exact; False only to test that).

    Returns
    -------
    ndarray (8, n)
        The figures :data:`_FIGURES` in that order: errors relative to the
        amplitude, the charge peak in C. Samples with non-finite harmonics get
        NaN peaks, as on the numpy path.
    """
    n, M = ref.shape
    G = geometry
    L = G["L"]
    b, bs, cq = (np.empty((n, M), dtype=complex) for _ in range(3))
    g, sums, ok, out = np.empty(n), np.empty((2, n)), np.empty((2, n), dtype=np.bool_), np.empty((8, n))
    q_mode = 0 if not charge else (1 if H_charge is None else 2)
    _prep_kernel(ref, H_out, H_out if H_charge is None else H_charge, q_mode, G["a"], G["a_norm"],
                 G["amplitude"], b, bs, cq, g, sums, ok, out)
    scale_of = sums
    rows = np.arange(n)
    if not charge:
        # the errors of two samples share one FFT: rows r and h + r
        h = (n + 1) // 2
        src1, src2 = rows[:h], np.where(rows[:h] + h < n, rows[:h] + h, -1)
        src1, src2 = np.where(ok[0, src1], src1, -1), np.where((src2 >= 0) & ok[0, src2 % n], src2, -1)
        scale = np.stack([scale_of[0, :h], np.where(src2 >= 0, scale_of[0, src2 % n], 1.0)])
        _pack = (b, src1, b, src2)
        e_src, e_part = rows % h, rows // h
        q_src = q_part = np.full(n, -1)
    else:
        src1, src2 = np.where(ok[0], rows, -1), np.where(ok[1], rows, -1)
        scale = scale_of
        _pack = (b, src1, cq, src2)
        e_src, e_part = rows.copy(), np.zeros(n, np.int64)
        q_src, q_part = src2, np.ones(n, np.int64)
    e_src = np.where(ok[0], e_src, -1)
    D = np.empty((scale.shape[1], L), dtype=complex)
    _pack_kernel(*_pack, scale, L, D)
    S = scipy.fft.ifft(D, axis=1, norm="forward", overwrite_x=True)
    _tracking_kernel(S, scale, G["z"], e_src, e_part, q_src, q_part, b, bs, g, cq, G["a_abs"], G["f"], G["w"],
                     G["w2"], G["wq2"], G["wq3"], G["f0"], G["dt"], G["cadd"], G["cmul"], G["c_lo"], G["c_hi"],
                     G["w_lo"], G["w_hi"], G["edges"], G["n_central"], G["amplitude"], min(8, L), bool(prune), out)
    return out
