"""Compiled per-row kernels of the loop figures: resonance-band peaks and peak-gain grids.

Twins of numpy reference code kept beside it: :func:`band_peak_rows` is the
whole of ``model.damping.band_peak`` after its brackets are formed (grid,
bracket choice, golden-section refinement, best candidate), and
:func:`grid_top_maxima` is the grid scan of ``model.margins.peaks.peak_gains``
(``|num/den|^2`` on the fixed grid and its largest local maxima). They use
the reference's arithmetic in the reference's order, so both paths agree to
rounding (``tests/test_kernels_loop.py``); what they save is the dozens of
whole-batch numpy passes, each over ``(n, grid)`` arrays.

Every row's coefficients are taken out of the batch once per row (a view
per polynomial outside the inner loops): indexing ``C[r]`` at each
evaluation costs more than the evaluation itself.

The switch is :data:`model.kernels.ENABLED`, as for every kernel.
"""

from __future__ import annotations

import math

import numpy as np

from .kernels import _horner, _jit

__all__ = ["band_peak_rows", "grid_top_maxima"]


@_jit
def _gain2(ne, no, de, do, w2, x):
    """``|num/den|^2`` at ``w = exp(x)`` from the even/odd parts; non-finite to ``-inf``."""
    nu = math.exp(2.0 * x) / w2
    e = _horner(ne, nu)
    o = _horner(no, nu)
    num = e * e + nu * (o * o)
    e = _horner(de, nu)
    o = _horner(do, nu)
    g = num / (e * e + nu * (o * o))
    return g if math.isfinite(g) else -np.inf


@_jit
def _band_peak_kernel(NE, NO, DE, DO, w_ref, x_lo, x_hi, t, pa, pb, iterations, invphi, peak, w_peak):
    n = NE.shape[0]
    m = t.shape[0]
    kp = pa.shape[1]
    k = kp + 1
    xg = np.empty(m)
    g = np.empty(m)
    A = np.empty(k)
    B = np.empty(k)
    X1 = np.empty(k)
    X2 = np.empty(k)
    F1 = np.empty(k)
    F2 = np.empty(k)
    for r in range(n):
        ne = NE[r]
        no = NO[r]
        de = DE[r]
        do = DO[r]
        w2 = w_ref[r] * w_ref[r]
        lo = x_lo[r]
        span = x_hi[r] - lo
        i = 0
        for j in range(m):
            xg[j] = lo + span * t[j]
            g[j] = _gain2(ne, no, de, do, w2, xg[j])
            if g[j] > g[i]:
                i = j
        A[0] = xg[max(i - 1, 0)]
        B[0] = xg[min(i + 1, m - 1)]
        for c in range(kp):
            A[c + 1] = pa[r, c]
            B[c + 1] = pb[r, c]
        for c in range(k):
            # a bracket met before in this row (every pole outside the band gets the whole
            # band) has the same search and the same result
            seen = -1
            for c0 in range(c):
                if A[c0] == A[c] and B[c0] == B[c]:
                    seen = c0
                    break
            if seen >= 0:
                X1[c], X2[c], F1[c], F2[c] = X1[seen], X2[seen], F1[seen], F2[seen]
                continue
            a = A[c]
            b = B[c]
            c1 = b - invphi * (b - a)
            c2 = a + invphi * (b - a)
            f1 = _gain2(ne, no, de, do, w2, c1)
            f2 = _gain2(ne, no, de, do, w2, c2)
            for _ in range(iterations):
                if f1 >= f2:
                    b = c2
                    c2 = c1
                    c1 = b - invphi * (b - a)
                    f2 = f1
                    f1 = _gain2(ne, no, de, do, w2, c1)
                else:
                    a = c1
                    c1 = c2
                    c2 = a + invphi * (b - a)
                    f1 = f2
                    f2 = _gain2(ne, no, de, do, w2, c2)
            X1[c], X2[c], F1[c], F2[c] = c1, c2, f1, f2
        # the reference's candidate order (all first points, all second points, the grid):
        # the first of equal maxima wins, as with numpy.argmax
        best_x = X1[0]
        best_f = F1[0]
        for c in range(1, k):
            if F1[c] > best_f:
                best_x, best_f = X1[c], F1[c]
        for c in range(k):
            if F2[c] > best_f:
                best_x, best_f = X2[c], F2[c]
        for j in range(m):
            if g[j] > best_f:
                best_x, best_f = xg[j], g[j]
        peak[r] = math.sqrt(max(best_f, 0.0))
        w_peak[r] = math.exp(best_x)


def band_peak_rows(num_eo: tuple, den_eo: tuple, w_ref: np.ndarray, x_lo: np.ndarray, x_hi: np.ndarray,
                   t: np.ndarray, pole_lo: np.ndarray, pole_hi: np.ndarray, iterations: int,
                   invphi: float) -> tuple[np.ndarray, np.ndarray]:
    """Compiled twin of ``model.damping.band_peak`` from the grid on (grid, brackets, golden section).

    Parameters
    ----------
    num_eo, den_eo : (ndarray (n, .), ndarray (n, .))
        Even and odd parts in ``nu = (w / w_ref)^2`` (``model.damping._even_odd``).
    w_ref : ndarray (n,)
        Frequency scale per row, rad/s.
    x_lo, x_hi : ndarray (n,)
        Band edges in ``ln w``.
    t : ndarray (m,)
        Grid positions across the band, from 0 to 1.
    pole_lo, pole_hi : ndarray (n, k)
        Pole brackets in ``ln w`` (the whole band for a pole outside it).
    iterations : int
        Golden-section steps per bracket.
    invphi : float
        The inverse golden ratio.

    Returns
    -------
    (peak, w_peak) : ndarray (n,) each
        The largest gain (not squared) and its frequency in rad/s.
    """
    f = lambda v: np.ascontiguousarray(v, dtype=float)  # noqa: E731
    n = w_ref.shape[0]
    pole_lo = f(np.reshape(pole_lo, (n, -1)))
    pole_hi = f(np.broadcast_to(np.reshape(pole_hi, (n, -1)), pole_lo.shape))
    peak = np.empty(n)
    w_peak = np.empty(n)
    _band_peak_kernel(f(num_eo[0]), f(num_eo[1]), f(den_eo[0]), f(den_eo[1]), f(w_ref), f(x_lo), f(x_hi),
                      f(t), pole_lo, pole_hi, int(iterations), float(invphi), peak, w_peak)
    return peak, w_peak


@_jit
def _grid_top_maxima_kernel(P, Q, y, k, out):
    n_p, n, _ = P.shape
    m = y.shape[0]
    qg = np.empty(m)
    F = np.empty(m)
    score = np.empty(m)
    for r in range(n):
        Qr = Q[r]
        for j in range(m):
            qg[j] = _horner(Qr, y[j])
        for p in range(n_p):
            Pr = P[p, r]
            for j in range(m):
                v = _horner(Pr, y[j]) / qg[j]
                F[j] = v if math.isfinite(v) else -np.inf
            for j in range(m):
                score[j] = F[j]
            for j in range(1, m - 1):
                if F[j] < F[j - 1] or F[j] < F[j + 1]:
                    score[j] = -np.inf
            if F[0] < F[1]:
                score[0] = -np.inf
            if F[m - 1] < F[m - 2]:
                score[m - 1] = -np.inf
            for c in range(k):
                i = 0
                for j in range(1, m):
                    if score[j] > score[i]:
                        i = j
                # rows with fewer than k local maxima repeat their best one
                out[p, r, c] = i if (math.isfinite(score[i]) or c == 0) else out[p, r, 0]
                score[i] = -np.inf


def grid_top_maxima(P: np.ndarray, Q: np.ndarray, y: np.ndarray, k: int) -> np.ndarray:
    """Compiled twin of the grid scan of ``model.margins.peaks.peak_gains``.

    Parameters
    ----------
    P : ndarray (p, n, d + 1)
        Numerators in ``y = nu^2`` (``p`` functions over one denominator), highest power first.
    Q : ndarray (n, e + 1)
        The common denominator in ``y``.
    y : ndarray (m,)
        The grid in ``y``, ascending.
    k : int
        Local maxima wanted per row (``m >= 2``).

    Returns
    -------
    ndarray (p, n, k), int
        Grid indices of the ``k`` largest local maxima of ``P/Q`` (grid ends
        included, non-finite values never a maximum), largest first; a row
        with fewer repeats its best one (``model.margins.peaks._top_local_maxima``).
    """
    out = np.empty((P.shape[0], P.shape[1], int(k)), dtype=np.intp)
    _grid_top_maxima_kernel(np.ascontiguousarray(P, dtype=float), np.ascontiguousarray(Q, dtype=float),
                            np.ascontiguousarray(y, dtype=float), int(k), out)
    return out
