"""Compiled twin of :func:`model.twoloop.margin.multiloop_disk_margin` (one pass per row).

The numpy function evaluates ``mu(S - I/2)^2`` on a (rows x 490) grid of
complex polynomial values (seven polynomials, each a whole-batch Horner
pass) and then runs 30 golden-section steps, each two more whole-batch
passes: about 70 numpy passes per call, most of a two-loop sweep's time.
This kernel does the same arithmetic row by row: the same grid (the fixed
log grid merged with the row's pole frequencies, in ascending order), the
same first-maximum bracket, the same golden-section steps and the same two
end points, so it returns the same margins to rounding
(``tests/test_kernels_twoloop.py`` holds it against the numpy path).
:data:`model.kernels.ENABLED` selects it.
"""

from __future__ import annotations

import math

import numpy as np

from .kernels import _jit

__all__ = ["multiloop_disk_margin"]


@_jit
def _horner_c(C, s):
    acc = complex(C[0], 0.0)
    for j in range(1, C.shape[0]):
        acc = acc * s + C[j]
    return acc


@_jit
def _mu_sq_at(D, Nv, Nd, NK, DK, Nc, Dc, sg, w):
    """``mu(S - I/2)^2`` at one frequency ``w`` (rad/s): ``model.twoloop.margin._mu_sq``, one row."""
    s = complex(0.0, w)
    eD, eNv, eNd = _horner_c(D, s), _horner_c(Nv, s), _horner_c(Nd, s)
    eNK, eDK, eNc, eDc = _horner_c(NK, s), _horner_c(DK, s), _horner_c(Nc, s), _horner_c(Dc, s)
    char = eDc * (eD * eDK - sg * eNv * eNK) + eNc * eNd * eDK
    inv = 1.0 / char  # one division for the four entries (the numpy path divides four times)
    u = -sg * eNK * eDc * inv
    t = eNc * eDK * inv
    a = 0.5 - eNv * u
    b = -(eNv * t)
    c = -(eNd * u)
    e = 0.5 - eNd * t
    det = a * e - b * c
    aa = a.real * a.real + a.imag * a.imag
    ee = e.real * e.real + e.imag * e.imag
    F = aa + ee + 2.0 * abs(b) * abs(c)
    dd = det.real * det.real + det.imag * det.imag
    v = 0.5 * (F + math.sqrt(max(F * F - 4.0 * dd, 0.0)))
    return v if math.isfinite(v) else np.inf


@_jit
def _ascending(x, out):
    """``out`` = the values of ``x`` in ascending order (finite values; a few: insertion sort).

    ``np.sort`` in a kernel made the first run compile numba's quicksort for the handful of
    pole frequencies of a row: 1.4 s of the kernel's first call (5.97 -> 4.60 s, empty cache).
    """
    for i in range(x.shape[0]):
        v = x[i]
        j = i
        while j > 0 and v < out[j - 1]:
            out[j] = out[j - 1]
            j -= 1
        out[j] = v


@_jit
def _margin_kernel(D, Nv, Nd, NK, DK, Nc, Dc, sg, w_ref, grid, wp, iterations, golden, margin, w_peak):
    n = D.shape[0]
    g = grid.shape[0]
    k = wp.shape[1]
    m = g + k
    nu = np.empty(m)
    p = np.empty(k)
    for r in range(n):
        # the grid merged with the row's pole frequencies (finite and > 0, as the caller makes
        # them), ascending: as np.sort of the concatenation
        _ascending(wp[r], p)
        i_g = 0
        i_p = 0
        for j in range(m):
            if i_p >= k or (i_g < g and grid[i_g] <= p[i_p]):
                nu[j] = grid[i_g]
                i_g += 1
            else:
                nu[j] = p[i_p]
                i_p += 1
        wr = w_ref[r]
        args = (D[r], Nv[r], Nd[r], NK[r], DK[r], Nc[r], Dc[r])
        best_v = -np.inf
        i = 0
        for j in range(m):  # the first maximum, as np.argmax
            v = _mu_sq_at(args[0], args[1], args[2], args[3], args[4], args[5], args[6], sg, nu[j] * wr)
            if v > best_v:
                best_v = v
                i = j
        lo = nu[max(i - 1, 0)]
        hi = nu[min(i + 1, m - 1)]
        best_nu = nu[i]
        a = math.log(lo)
        b = math.log(hi)
        for _ in range(iterations):
            c = b - golden * (b - a)
            d = a + golden * (b - a)
            fc = _mu_sq_at(args[0], args[1], args[2], args[3], args[4], args[5], args[6], sg, math.exp(c) * wr)
            fd = _mu_sq_at(args[0], args[1], args[2], args[3], args[4], args[5], args[6], sg, math.exp(d) * wr)
            if fc >= fd:
                b = d
            else:
                a = c
            if fc > best_v:
                best_nu = math.exp(c)
                best_v = fc
            if fd > best_v and fd > fc:
                best_nu = math.exp(d)
            best_v = max(best_v, fd)
        e0 = _mu_sq_at(args[0], args[1], args[2], args[3], args[4], args[5], args[6], sg, 0.0)
        e1 = _mu_sq_at(args[0], args[1], args[2], args[3], args[4], args[5], args[6], sg, 1e6 * wr)
        top = max(e0, e1)
        if top > best_v:
            best_nu = 0.0 if e0 >= e1 else np.inf
        best_v = max(best_v, top)
        margin[r] = 1.0 / math.sqrt(best_v) if best_v > 0 else np.inf
        w_peak[r] = best_nu * wr


def multiloop_disk_margin(p: dict, sign: int, wp: np.ndarray, grid: np.ndarray, iterations: int,
                          golden: float) -> tuple[np.ndarray, np.ndarray]:
    """Compiled ``multiloop_disk_margin`` from the two-loop blocks ``p`` and the pole frequencies ``wp``.

    Parameters
    ----------
    p : dict
        ``TwoLoop._p``: row polynomials ``D, Nv, Nd, NK, DK, Nc, Dc`` (powers of
        ``s``, highest first), ``n`` and ``w_ref``.
    sign : {+1, -1}
        Inner feedback sign.
    wp : ndarray (n, k)
        Pole frequencies per row divided by ``w_ref`` (the grid's extra points), finite and > 0.
    grid : ndarray (g,)
        The fixed ascending grid in units of ``w_ref``.
    iterations : int
        Golden-section steps.
    golden : float
        The inverse golden ratio.

    Returns
    -------
    margin, w_peak : ndarray (n,)
    """
    f = lambda k: np.ascontiguousarray(p[k], dtype=float)  # noqa: E731
    n = p["n"]
    margin, w_peak = np.empty(n), np.empty(n)
    _margin_kernel(f("D"), f("Nv"), f("Nd"), f("NK"), f("DK"), f("Nc"), f("Dc"), float(sign),
                   np.ascontiguousarray(p["w_ref"], dtype=float), np.ascontiguousarray(grid, dtype=float),
                   np.ascontiguousarray(wp, dtype=float), int(iterations), float(golden), margin, w_peak)
    return margin, w_peak
