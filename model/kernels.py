"""Compiled per-sample kernels (numba) behind the batched numpy model functions.

The numpy functions of :mod:`model.scan` and :mod:`model.damping` stay the
reference implementation; the kernels here compute the same figures per
sample in one compiled loop instead of many small whole-batch numpy passes
(each of which touches the full ``(n, samples_per_period)`` array). Tests
(``tests/test_kernels.py``) hold each kernel against its numpy reference.

The switch :data:`ENABLED` selects the path at call time: it is on when numba
imports, and off when the environment variable ``PMBC_KERNELS`` is ``0``
(or by assigning ``kernels.ENABLED = False``, as the tests and benchmarks do).
Compiled code is cached on disk (``cache=True``), so only the first run on a
machine pays the compile.
"""

from __future__ import annotations

import math
import os

import numpy as np

try:  # numba is a dependency; the guard keeps the numpy reference usable without it
    import numba
except ImportError:  # pragma: no cover - exercised only where numba is missing
    numba = None

__all__ = ["ENABLED", "golden_max", "peak_abs"]

#: Use the compiled kernels (True) or the numpy reference path (False).
ENABLED: bool = numba is not None and os.environ.get("PMBC_KERNELS", "1") != "0"


def _jit(fn):
    return fn if numba is None else numba.njit(cache=True, nogil=True, error_model="numpy")(fn)


@_jit
def _series_at(c, w, f0, t):
    """``sum Im(c_k e^{j k w0 t})`` and its two time derivatives at one time ``t``."""
    z = complex(math.cos(2.0 * math.pi * f0 * t), math.sin(2.0 * math.pi * f0 * t))
    z2 = z * z
    p = z
    v = 0.0
    d1 = 0.0
    d2 = 0.0
    for k in range(c.shape[0]):
        if k > 0:
            p = p * z2
        e = c[k] * p
        v += e.imag
        d1 += e.real * w[k]
        d2 -= e.imag * w[k] * w[k]
    return v, d1, d2


@_jit
def _peak_abs_kernel(x, c, w, f0, dt, mask, t_lo, t_hi, seeds, out):
    n, N = x.shape
    m = mask.shape[0]
    score = np.empty(m)
    for r in range(n):
        best = -np.inf
        i_best = 0
        has_nan = False
        for j in range(m):
            if mask[j]:
                s = abs(x[r, j])
                if s != s:
                    has_nan = True
                score[j] = s
                if s > best:
                    best = s
                    i_best = j
            else:
                score[j] = -np.inf
        if has_nan:
            # numpy's max propagates NaN, and so does every later np.maximum
            out[r] = np.nan
            continue
        for seed in range(seeds):
            i = i_best  # the first seed is the largest sample, found in the pass above
            if seed > 0:
                i = 0
                top = score[0]
                for j in range(1, m):
                    if score[j] > top:
                        top = score[j]
                        i = j
            if seed < seeds - 1:
                for j in range(max(i - 3, 0), min(i + 4, m)):
                    score[j] = -np.inf
            lo = t_lo[i]
            hi = t_hi[i]
            sgn = -1.0 if x[r, i] < 0 else 1.0
            y0 = sgn * x[r, i]
            ym = sgn * x[r, (i - 1) % N]
            yp = sgn * x[r, (i + 1) % N]
            curv = yp - 2.0 * y0 + ym
            frac = 0.0
            if curv < 0 and y0 >= ym and y0 >= yp:
                frac = 0.5 * (ym - yp) / curv
            t = min(max((i + frac) * dt, lo), hi)
            v, d1, d2 = _series_at(c[r], w, f0, t)
            step = -d1 / d2
            newton = v + 0.5 * d1 * step
            sv = 1.0 if v > 0 else (-1.0 if v < 0 else 0.0)
            if sv * d2 < 0 and abs(step) <= dt and t + step >= lo and t + step <= hi:
                val = abs(newton)
            else:
                val = abs(v)
            if not math.isfinite(val):
                val = 0.0
            if val > best:
                best = val
        out[r] = best


def _writable_c(a, dtype) -> np.ndarray:
    """``a`` as a writable C-contiguous array of ``dtype`` (a copy only when it is not one already).

    numba compiles a kernel once per argument type, and a read-only array
    (a frozen geometry table, a cached reference) or a real array where a
    complex one also comes is another type: each would cost the first run
    one more compilation of the whole kernel (``_front_kernel`` was compiled
    six times in one study). Given this one type, each kernel compiles once.
    """
    a = np.ascontiguousarray(a, dtype=dtype)
    return a if a.flags.writeable else a.copy()


def peak_abs(x: np.ndarray, c: np.ndarray, harmonic_rad_s: np.ndarray, frequency_hz: float,
             dt: float, mask: np.ndarray, t_lo: np.ndarray, t_hi: np.ndarray,
             seeds: int) -> np.ndarray:
    """Compiled twin of ``model.scan._peak_abs`` (same seeds, parabola and Newton step).

    Parameters
    ----------
    x : ndarray (n, N), float
        Time samples of ``sum Im(c_k exp(j k w0 t))`` over one period.
    c : ndarray (n, n_h), complex
        The harmonic amplitudes behind ``x``.
    harmonic_rad_s : ndarray (n_h,)
        ``k w0`` of the orders in ``c`` (odd orders 1, 3, 5, ...), rad/s.
    frequency_hz : float
        Scan fundamental ``w0 / 2 pi``, Hz.
    dt : float
        Time step of ``x``, s.
    mask, t_lo, t_hi : ndarray (m,)
        Columns searched and, per column, the time interval a peak stays in.
    seeds : int
        Local maxima refined per row.

    Returns
    -------
    ndarray (n,)
        ``max |x(t)|`` of the continuous waveform over the masked columns.
    """
    x, c = _writable_c(x, float), _writable_c(c, complex)
    out = np.empty(x.shape[0])
    _peak_abs_kernel(x, c, _writable_c(harmonic_rad_s, float), float(frequency_hz), float(dt),
                     _writable_c(mask, np.bool_), _writable_c(t_lo, float), _writable_c(t_hi, float), int(seeds), out)
    return out


@_jit
def _ratio_at(P, Q, y):
    """``P(y) / Q(y)`` by Horner (the order of :func:`model.poly.polyval_rows`); NaN becomes ``-inf``."""
    p = P[0]
    for j in range(1, P.shape[0]):
        p = p * y + P[j]
    q = Q[0]
    for j in range(1, Q.shape[0]):
        q = q * y + Q[j]
    v = p / q
    return -np.inf if v != v else v


@_jit
def _golden_max_kernel(P, Q, lo, hi, iterations, golden, nu_out, f_out):
    n, k = lo.shape
    for r in range(n):
        Pr = P[r]
        Qr = Q[r]
        for b_i in range(k):
            a = lo[r, b_i] * lo[r, b_i]
            b = hi[r, b_i] * hi[r, b_i]
            c = b - golden * (b - a)
            d = a + golden * (b - a)
            fc = _ratio_at(Pr, Qr, c)
            fd = _ratio_at(Pr, Qr, d)
            for _ in range(iterations):
                if fc >= fd:
                    b = d
                    probe = b - golden * (b - a)
                    fp = _ratio_at(Pr, Qr, probe)
                    d, fd = c, fc
                    c, fc = probe, fp
                else:
                    a = c
                    probe = a + golden * (b - a)
                    fp = _ratio_at(Pr, Qr, probe)
                    c, fc = d, fd
                    d, fd = probe, fp
            m = 0.5 * (c + d)
            fm = _ratio_at(Pr, Qr, m)
            h = 0.5 * (d - c)
            curv = fc - 2.0 * fm + fd
            v = m + (h * (fc - fd) / (2.0 * curv) if curv < 0 else 0.0)
            if not math.isfinite(v):
                v = m
            v = min(max(v, c - h), d + h)
            fv = _ratio_at(Pr, Qr, v)
            y_best, f_best = c, fc
            if fd > f_best:
                y_best, f_best = d, fd
            if fm > f_best:
                y_best, f_best = m, fm
            if fv > f_best:
                y_best, f_best = v, fv
            nu_out[r, b_i] = math.sqrt(y_best)
            f_out[r, b_i] = f_best


def golden_max(P: np.ndarray, Q: np.ndarray, lo: np.ndarray, hi: np.ndarray, iterations: int,
               golden: float) -> tuple[np.ndarray, np.ndarray]:
    """Compiled twin of ``model.margins.peaks._golden_max``: golden section, then one parabola.

    Parameters
    ----------
    P, Q : ndarray (n, d + 1)
        Numerator and denominator in ``y = nu^2``, highest power first.
    lo, hi : ndarray (n, k)
        Brackets in normalised frequency ``nu``.
    iterations : int
        Golden-section steps per bracket.
    golden : float
        The inverse golden ratio ``(sqrt 5 - 1) / 2``.

    Returns
    -------
    (nu, F) : ndarray (n, k) each
        Best abscissa and value of ``P/Q`` per bracket.
    """
    lo = np.ascontiguousarray(lo, dtype=float)
    hi = np.ascontiguousarray(np.broadcast_to(hi, lo.shape), dtype=float)
    nu = np.empty(lo.shape)
    F = np.empty(lo.shape)
    _golden_max_kernel(np.ascontiguousarray(P, dtype=float), np.ascontiguousarray(Q, dtype=float),
                       lo, hi, int(iterations), float(golden), nu, F)
    return nu, F


@_jit
def _horner(C, y):
    acc = C[0]
    for j in range(1, C.shape[0]):
        acc = acc * y + C[j]
    return acc


@_jit
def _lti_run_kernel(Phi, G0, G1, C, Dff, U, y, x, nx):
    """Per plant ``p``, from ``x = 0``: ``y_k = C x_k + D u_k``, ``x_{k+1} = Phi x_k + G0 u_k + G1 u_{k+1}``.

    ``u_m`` past the last sample is ``u_{m-1}`` (as the numpy recursion of
    ``model.simulate`` takes it); ``x`` and ``nx`` are ``(d,)`` scratch.
    """
    n, d = G0.shape
    m = U.shape[1]
    for p in range(n):
        for i in range(d):
            x[i] = 0.0
        for k in range(m):
            uk = U[p, k]
            un = U[p, k + 1] if k + 1 < m else uk
            s = 0.0
            for i in range(d):
                s += C[p, i] * x[i]
            y[p, k] = s + Dff[p] * uk
            for i in range(d):
                s = 0.0
                for j in range(d):
                    s += Phi[p, i, j] * x[j]
                nx[i] = s + G0[p, i] * uk + G1[p, i] * un
            for i in range(d):
                x[i] = nx[i]


def lti_run(Phi: np.ndarray, G0: np.ndarray, G1: np.ndarray, C: np.ndarray, Dff: np.ndarray,
            U: np.ndarray) -> np.ndarray:
    """Compiled twin of the time recursion of :func:`model.simulate` (one compiled loop over the samples).

    Parameters
    ----------
    Phi : ndarray (n, d, d)
        Discrete state matrix per plant.
    G0, G1 : ndarray (n, d)
        Input vectors of ``u_k`` and ``u_{k+1}`` (``G1 = 0``: zero-order hold).
    C : ndarray (n, d)
    Dff : ndarray (n,)
    U : ndarray (n, m)
        Input samples per plant.

    Returns
    -------
    ndarray (n, m)
        The response from rest.
    """
    f = lambda a: np.ascontiguousarray(a, dtype=float)  # noqa: E731 - one layout, one compiled signature
    Phi, G0, G1, C, Dff, U = f(Phi), f(G0), f(G1), f(C), f(Dff), f(U)
    y = np.empty(U.shape)
    d = G0.shape[1]
    _lti_run_kernel(Phi, G0, G1, C, Dff, U, y, np.empty(d), np.empty(d))
    return y
