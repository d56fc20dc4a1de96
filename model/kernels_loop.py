"""Compiled per-row kernels of the loop figures: band peaks, peak gains, root polish.

Twins of numpy reference code kept beside it:

- :func:`band_peak_rows`: the whole of ``model.damping.band_peak`` after its
  pole brackets are formed (grid, grid bracket, safeguarded Newton per
  bracket with golden section as the fallback, best candidate);
- :func:`grid_top_maxima`: the grid scan of ``model.margins.peaks.peak_gains``
  (``|num/den|^2`` on the fixed grid and its largest local maxima);
- :func:`newton_max`: the safeguarded Newton search of ``peak_gains``;
- :func:`polish_roots`: the Newton polish of ``model.poly.roots_rows``.

They use the reference's arithmetic in the reference's order, so both paths
agree to rounding (``tests/test_kernels_loop.py``); what they save is the
dozens of whole-batch numpy passes, each over ``(n, grid)`` arrays.

Every row's coefficients are taken out of the batch once per row (a view
per polynomial outside the inner loops): indexing ``C[r]`` at each
evaluation costs more than the evaluation itself.

The switch is :data:`model.kernels.ENABLED`, as for every kernel.
"""

from __future__ import annotations

import math

import numpy as np

from .kernels import _horner, _jit, numba

__all__ = ["band_peak_rows", "grid_top_maxima", "newton_max", "polish_roots"]


def _inline(fn):
    """Compile a small helper to be inlined into its callers (numba IR inlining).

    Helpers that return tuples cost several times their arithmetic when called; inlined they
    cost what they compute (measured: the slope of ``ln F`` went from 5x to 1.3x one gain).
    """
    return fn if numba is None else numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")(fn)


@_inline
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


@_inline
def _horner2(C, x):
    """``C(x)`` and its first two derivatives (``model.damping._horner2``)."""
    p = C[0]
    d1 = 0.0
    d2 = 0.0
    for j in range(1, C.shape[0]):
        d2 = d2 * x + 2.0 * d1
        d1 = d1 * x + p
        p = p * x + C[j]
    return p, d1, d2


@_inline
def _mag2_d2(E, O, nu):
    e, e1, e2 = _horner2(E, nu)
    o, o1, o2 = _horner2(O, nu)
    P = e * e + nu * (o * o)
    P1 = 2.0 * e * e1 + o * o + 2.0 * nu * o * o1
    P2 = 2.0 * (e1 * e1 + e * e2) + 4.0 * o * o1 + 2.0 * nu * (o1 * o1 + o * o2)
    return P, P1, P2


@_inline
def _logderiv(ne, no, de, do, nu):
    """``F = |num/den|^2`` at ``nu`` and the first two derivatives of ``ln F`` (``model.damping._newton_log``)."""
    P, P1, P2 = _mag2_d2(ne, no, nu)
    Q, Q1, Q2 = _mag2_d2(de, do, nu)
    p1 = P1 / P
    q1 = Q1 / Q
    return P / Q, p1 - q1, (P2 / P - p1 * p1) - (Q2 / Q - q1 * q1)


@_inline
def _horner1(C, x):
    p = C[0]
    d1 = 0.0
    for j in range(1, C.shape[0]):
        d1 = d1 * x + p
        p = p * x + C[j]
    return p, d1


@_inline
def _slope(ne, no, de, do, nu):
    """``d ln F / d nu`` alone (``model.damping._slope``): the sign test at a bracket's ends."""
    e, e1 = _horner1(ne, nu)
    o, o1 = _horner1(no, nu)
    P = e * e + nu * (o * o)
    P1 = 2.0 * e * e1 + o * o + 2.0 * nu * o * o1
    e, e1 = _horner1(de, nu)
    o, o1 = _horner1(do, nu)
    Q = e * e + nu * (o * o)
    Q1 = 2.0 * e * e1 + o * o + 2.0 * nu * o * o1
    return P1 / P - Q1 / Q


@_jit
def _newton_log(ne, no, de, do, w2, x0, lo, hi, f_ref, steps, tol):
    """Safeguarded Newton to a maximum in ``[lo, hi]`` (``ln w``): ``(ln w, F, ok)``, as the numpy reference."""
    nu = math.exp(2.0 * x0) / w2
    a = math.exp(2.0 * lo) / w2
    b = math.exp(2.0 * hi) / w2
    if not (_slope(ne, no, de, do, a) > 0 and _slope(ne, no, de, do, b) < 0):
        return x0, -np.inf, False
    F, h, hp = _logderiv(ne, no, de, do, nu)
    f_ref = max(f_ref, F)
    ok = False
    for _ in range(steps):
        if h > 0:
            a = nu
        if h < 0:
            b = nu
        nu_new = nu - h / hp
        if not (hp < 0 and nu_new > a and nu_new < b):
            nu_new = 0.5 * (a + b)
        step = nu_new - nu
        nu = nu_new
        F, h, hp = _logderiv(ne, no, de, do, nu)
        if abs(step) <= tol * nu:
            ok = True
            break
    ok = ok and math.isfinite(F) and F >= f_ref
    return 0.5 * math.log(nu * w2), F, ok


@_jit
def _golden_steps(ne, no, de, do, w2, a, b, c1, c2, f1, f2, steps, invphi):
    for _ in range(steps):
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
    return a, b, c1, c2, f1, f2


@_jit
def _band_peak_kernel(NE, NO, DE, DO, w_ref, x_lo, x_hi, t, pa, pb, pwide, iterations, invphi, prefix,
                      newton, tol, peak, w_peak):
    n = NE.shape[0]
    m = t.shape[0]
    kp = pa.shape[1]
    k = kp + 1
    xg = np.empty(m)
    g = np.empty(m)
    A = np.empty(k)
    B = np.empty(k)
    W = np.zeros(k, dtype=np.bool_)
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
            W[c + 1] = pwide[r, c]
        for c in range(k):
            # a bracket met before in this row (every pole outside the band gets the whole
            # band) has the same search and the same result
            seen = -1
            for c0 in range(c):
                if A[c0] == A[c] and B[c0] == B[c] and W[c0] == W[c]:
                    seen = c0
                    break
            if seen >= 0:
                X1[c], X2[c], F1[c], F2[c] = X1[seen], X2[seen], F1[seen], F2[seen]
                continue
            a = A[c]
            b = B[c]
            if not W[c]:
                x_n, f_n, ok = _newton_log(ne, no, de, do, w2, 0.5 * (a + b), a, b, -np.inf, newton, tol)
                if ok:
                    X1[c], X2[c], F1[c], F2[c] = x_n, x_n, f_n, f_n
                    continue
            c1 = b - invphi * (b - a)
            c2 = a + invphi * (b - a)
            f1 = _gain2(ne, no, de, do, w2, c1)
            f2 = _gain2(ne, no, de, do, w2, c2)
            done = 0
            if W[c]:
                a, b, c1, c2, f1, f2 = _golden_steps(ne, no, de, do, w2, a, b, c1, c2, f1, f2, prefix, invphi)
                done = prefix
                x_n, f_n, ok = _newton_log(ne, no, de, do, w2, c1 if f1 >= f2 else c2, a, b, max(f1, f2),
                                           newton, tol)
                if ok:
                    X1[c], X2[c], F1[c], F2[c] = x_n, x_n, f_n, f_n
                    continue
            # Newton failed: golden section to the end, as without Newton
            a, b, c1, c2, f1, f2 = _golden_steps(ne, no, de, do, w2, a, b, c1, c2, f1, f2,
                                                 iterations - done, invphi)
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
                   t: np.ndarray, pole_lo: np.ndarray, pole_hi: np.ndarray, pole_wide: np.ndarray,
                   iterations: int, invphi: float, prefix: int, newton: int,
                   tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Compiled twin of ``model.damping.band_peak`` from the grid on (grid, brackets, Newton, golden section).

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
    pole_wide : ndarray (n, k), bool
        The brackets that are the whole band (``prefix`` golden steps before Newton).
    iterations : int
        Golden-section steps per bracket where Newton fails.
    invphi : float
        The inverse golden ratio.
    prefix : int
        Golden-section steps before Newton on a whole-band bracket.
    newton : int
        Newton steps at most per bracket.
    tol : float
        Relative Newton step that ends the search.

    Returns
    -------
    (peak, w_peak) : ndarray (n,) each
        The largest gain (not squared) and its frequency in rad/s.
    """
    f = lambda v: np.ascontiguousarray(v, dtype=float)  # noqa: E731
    n = w_ref.shape[0]
    pole_lo = f(np.reshape(pole_lo, (n, -1)))
    pole_hi = f(np.broadcast_to(np.reshape(pole_hi, (n, -1)), pole_lo.shape))
    pole_wide = np.ascontiguousarray(np.broadcast_to(np.reshape(pole_wide, (n, -1)), pole_lo.shape), dtype=np.bool_)
    peak = np.empty(n)
    w_peak = np.empty(n)
    _band_peak_kernel(f(num_eo[0]), f(num_eo[1]), f(den_eo[0]), f(den_eo[1]), f(w_ref), f(x_lo), f(x_hi),
                      f(t), pole_lo, pole_hi, pole_wide, int(iterations), float(invphi), int(prefix),
                      int(newton), float(tol), peak, w_peak)
    return peak, w_peak


@_jit
def _grid_top_maxima_kernel(P, Q, y, k, out):
    n_p, n, _ = P.shape
    m = y.shape[0]
    qg = np.empty(m)
    F = np.empty(m)
    acc = np.empty(m)
    top_v = np.empty(k)
    top_i = np.empty(k, dtype=np.intp)
    for r in range(n):
        # Horner over the whole grid one coefficient at a time: the inner loop runs over
        # independent points, which the compiler vectorises
        Qr = Q[r]
        for j in range(m):
            qg[j] = Qr[0]
        for i in range(1, Qr.shape[0]):
            c = Qr[i]
            for j in range(m):
                qg[j] = qg[j] * y[j] + c
        for p in range(n_p):
            Pr = P[p, r]
            for j in range(m):
                acc[j] = Pr[0]
            for i in range(1, Pr.shape[0]):
                c = Pr[i]
                for j in range(m):
                    acc[j] = acc[j] * y[j] + c
            for j in range(m):
                F[j] = acc[j] / qg[j]
            for j in range(m):  # a pass of its own: the division above stays vectorised
                F[j] = F[j] if math.isfinite(F[j]) else -np.inf
            # the k largest local maxima in one pass, kept sorted: a value enters before the
            # first kept one it exceeds, so equal values stay in index order, which is the order
            # of the reference's repeated first argmax (ties to the lowest index)
            for c in range(k):
                top_v[c], top_i[c] = -np.inf, 0
            for j in range(m):
                v = F[j]
                if (j > 0 and v < F[j - 1]) or (j < m - 1 and v < F[j + 1]) or not v > top_v[k - 1]:
                    continue
                c = k - 1
                while c > 0 and v > top_v[c - 1]:
                    top_v[c] = top_v[c - 1]
                    top_i[c] = top_i[c - 1]
                    c -= 1
                top_v[c] = v
                top_i[c] = j
            # rows with fewer than k local maxima repeat their best one (index 0 if none)
            for c in range(k):
                out[p, r, c] = top_i[c] if (c == 0 or top_v[c] > -np.inf) else top_i[0]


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


@_inline
def _ratio_logderiv(P, Q, y):
    p, p1, p2 = _horner2(P, y)
    q, q1, q2 = _horner2(Q, y)
    r1 = p1 / p
    s1 = q1 / q
    return p / q, r1 - s1, (p2 / p - r1 * r1) - (q2 / q - s1 * s1)


@_jit
def _newton_max_kernel(P, Q, lo, hi, steps, tol, nu_out, f_out, ok_out):
    n, k = lo.shape
    for r in range(n):
        Pr = P[r]
        Qr = Q[r]
        for c in range(k):
            a = lo[r, c] * lo[r, c]
            b = hi[r, c] * hi[r, c]
            mid = 0.5 * (lo[r, c] + hi[r, c])
            y = mid * mid
            ok = False
            F = -np.inf
            if _ratio_logderiv(Pr, Qr, a)[1] > 0 and _ratio_logderiv(Pr, Qr, b)[1] < 0:
                F, h, hp = _ratio_logderiv(Pr, Qr, y)
                f_ref = F
                for _ in range(steps):
                    if h > 0:
                        a = y
                    if h < 0:
                        b = y
                    y_new = y - h / hp
                    if not (hp < 0 and y_new > a and y_new < b):
                        y_new = 0.5 * (a + b)
                    step = y_new - y
                    y = y_new
                    F, h, hp = _ratio_logderiv(Pr, Qr, y)
                    if abs(step) <= tol * y:
                        ok = True
                        break
                ok = ok and math.isfinite(F) and F >= f_ref
            nu_out[r, c] = math.sqrt(y)
            f_out[r, c] = F
            ok_out[r, c] = ok


def newton_max(P: np.ndarray, Q: np.ndarray, lo: np.ndarray, hi: np.ndarray, steps: int,
               tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Compiled twin of ``model.margins.peaks._newton_max_numpy``: safeguarded Newton per bracket.

    Parameters
    ----------
    P, Q : ndarray (n, d + 1)
        Numerator and denominator in ``y = nu^2``, highest power first.
    lo, hi : ndarray (n, k)
        Brackets in normalised frequency ``nu``.
    steps : int
        Newton (or bisection) steps at most.
    tol : float
        Relative step in ``y`` that ends the search.

    Returns
    -------
    (nu, F, ok) : ndarray (n, k) each
        The abscissa and value reached, and where the search succeeded (elsewhere the
        caller falls back to golden section).
    """
    lo = np.ascontiguousarray(lo, dtype=float)
    hi = np.ascontiguousarray(np.broadcast_to(hi, lo.shape), dtype=float)
    nu, F = np.empty(lo.shape), np.empty(lo.shape)
    ok = np.empty(lo.shape, dtype=np.bool_)
    _newton_max_kernel(np.ascontiguousarray(P, dtype=float), np.ascontiguousarray(Q, dtype=float), lo, hi,
                       int(steps), float(tol), nu, F, ok)
    return nu, F, ok


@_inline
def _cpoly(B, z):
    """``B(z)`` and ``B'(z)`` at a complex ``z`` (``B'`` from the coefficients ``B_j (k - j)``)."""
    k = B.shape[0] - 1
    p = complex(B[0])
    dp = complex(B[0] * k)
    for j in range(1, k + 1):
        p = p * z + B[j]
        if j < k:
            dp = dp * z + B[j] * (k - j)
    return p, dp


@_jit
def _polish_kernel(B, z, steps):
    for r in range(z.shape[0]):
        Br = B[r]
        for i in range(z.shape[1]):
            zi = z[r, i]
            for _ in range(steps):
                pv, dv = _cpoly(Br, zi)
                step = pv / dv if dv != 0 else 0j
                z_new = zi - step
                # a Newton step is kept only where it improves the residual
                if abs(_cpoly(Br, z_new)[0]) < abs(pv) and math.isfinite(z_new.real) and math.isfinite(z_new.imag):
                    zi = z_new
            z[r, i] = zi


def polish_roots(B: np.ndarray, z: np.ndarray, steps: int) -> np.ndarray:
    """Compiled twin of the Newton polish in ``model.poly.roots_rows``.

    Parameters
    ----------
    B : ndarray (n, k + 1)
        Polynomials, highest power first, leading coefficient nonzero.
    z : ndarray (n, k), complex
        Their roots (companion eigenvalues).
    steps : int
        Newton steps per root; a step is kept only where it lowers ``|B(z)|``.

    Returns
    -------
    ndarray (n, k), complex
        The polished roots.
    """
    z = np.array(z, dtype=complex, order="C")
    _polish_kernel(np.ascontiguousarray(B, dtype=float), z, int(steps))
    return z
