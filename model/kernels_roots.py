"""Compiled batched roots of small real polynomials, with a verified inclusion per row.

:func:`aberth_rows` finds all roots of every row of ``B (n, k + 1)`` (degree
``k`` up to a dozen, leading coefficient nonzero) by Aberth-Ehrlich simultaneous
iteration (Gauss-Seidel form), from starting points on the circles of the
Newton polygon of the coefficients (Bini 1996, "Numerical computation of
polynomial zeros by means of Aberth's method"): one circle per edge of the upper
convex hull of ``(power, log|b|)``, so roots spread over many orders of magnitude
start near their own modulus. It then applies the Newton polish of
:func:`model.poly.roots_rows` (a step kept only where it lowers ``|B(z)|``).

Each row's result is *verified* before it is accepted. With the Weierstrass
corrections ``W_i = B(z_i) / (b_0 prod_{j != i} (z_i - z_j))`` the roots of ``B``
are the eigenvalues of ``diag(z) - W 1^T``, whose Gershgorin discs lie inside
the discs ``|z - z_i| <= k |W_i|``; where those discs are pairwise disjoint each
holds exactly one root (Braess & Hadeler 1973; Carstensen 1991). The kernel
evaluates ``|B(z_i)|`` plus the rounding bound of Horner's rule
(Higham 2002, eq. 5.3), so the radius ``rho_i`` bounds the true error of
``z_i``, and accepts a row only if every disc is disjoint from the others and
``rho_i <= rtol |z_i|``. The coefficients are real, so the conjugate of a
root is a root: a disc whose mirror image meets no other disc holds a real
root, returned with imaginary part exactly 0; a disc whose mirror meets
exactly one other disc holds the conjugate of that disc's root, and the two
are returned as an exact conjugate pair, upper root first, as LAPACK returns
them (a row where neither holds is handed back).

Rows that fail (clusters and multiple roots, a root at 0, a huge dynamic range,
no convergence within the iteration cap, non-finite values) are flagged, and
:func:`model.poly.roots_rows` solves them by its LAPACK path, so the result is
never less accurate than the companion-matrix eigenvalues.

The order of the roots within a row is the order the iteration ends in, not
LAPACK's; no caller of :func:`model.poly.roots_rows` depends on that order.
"""

from __future__ import annotations

import math

import numpy as np

from .kernels import _jit

__all__ = ["RTOL", "MAX_ITERATIONS", "aberth_rows"]

#: Largest accepted verified radius of a root, relative to its modulus. The
#: LAPACK path's backward-stable eigenvalues, polished, are this accurate for
#: the well-separated roots the kernel accepts; a root conditioned worse than
#: this is left to LAPACK.
RTOL = 1e-10

#: Aberth sweeps per row before the row is given up to the LAPACK path.
MAX_ITERATIONS = 60

_EPS = float(np.finfo(float).eps)


@_jit
def _start(B, k, zr, zi, hull, lg, trig):
    """Starting points on the circles of the upper convex hull of ``(power, log|b_power|)``.

    ``trig[e]`` holds ``cos, sin`` of edge ``e``'s offset angle and ``trig[k + c]`` of
    ``2 pi / c`` (computed once per call): no trigonometry per row.
    """
    # hull[0..m] holds powers, ascending; the coefficient of s^p is B[k - p]
    m = 0
    for p in range(k + 1):
        a = abs(B[k - p])
        if a == 0.0:
            continue
        lg[p] = math.log(a)
        while m >= 2:
            p1 = hull[m - 2]
            p2 = hull[m - 1]
            # drop p2 unless it lies strictly above the chord p1 -> p
            if (lg[p2] - lg[p1]) * (p - p1) <= (lg[p] - lg[p1]) * (p2 - p1):
                m -= 1
            else:
                break
        hull[m] = p
        m += 1
    idx = 0
    for e in range(m - 1):
        cnt = hull[e + 1] - hull[e]
        radius = math.exp((lg[hull[e]] - lg[hull[e + 1]]) / cnt)
        # an offset keeps every start off the real axis and the circles' points apart
        x = radius * trig[e, 0]
        y = radius * trig[e, 1]
        c = trig[k + cnt, 0]
        sn = trig[k + cnt, 1]
        for _ in range(cnt):
            zr[idx] = x
            zi[idx] = y
            x, y = x * c - y * sn, x * sn + y * c
            idx += 1
    # a zero constant term leaves roots at 0 the hull does not place: start them near 0
    while idx < k:
        zr[idx] = 1e-3 * (idx + 1)
        zi[idx] = 1e-3
        idx += 1


@_jit
def _eval(B, k, x, y):
    """``B(z)``, ``B'(z)`` at ``z = x + j y`` and the rounding bound of Horner's ``B(z)``.

    Real arithmetic: numba's complex division and ``abs`` (``hypot``) cost several times
    the rest of a step. The bound is Higham's (2002, eq. 5.3) ``gamma_2k`` times
    ``sum |b_j| |z|^(k-j)``, doubled for the complex products.
    """
    pr = B[0]
    pi = 0.0
    dr = 0.0
    di = 0.0
    mag = abs(B[0])
    az = math.sqrt(x * x + y * y)
    for j in range(1, k + 1):
        t = dr * x - di * y + pr
        di = dr * y + di * x + pi
        dr = t
        t = pr * x - pi * y + B[j]
        pi = pr * y + pi * x
        pr = t
        mag = mag * az + abs(B[j])
    return pr, pi, dr, di, 4.0 * (2 * k + 1) * _EPS * mag


@_jit
def _aberth_row(B, k, zr, zi, res, last, iterations):
    """Gauss-Seidel Aberth sweeps in place.

    A root stops when its residual is rounding noise (no step can improve it; ``res``
    then holds ``|B(z)|`` + rounding bound and ``last`` the evaluation at ``z``) or
    when its correction is below the last bit (``res`` -2). Returns False on a
    non-finite step.
    """
    for i in range(k):
        res[i] = -1.0  # not yet stopped
    for _ in range(iterations):
        moving = 0
        for i in range(k):
            if res[i] >= 0.0:
                continue
            x = zr[i]
            y = zi[i]
            pr, pi, dr, di, bound = _eval(B, k, x, y)
            p2 = pr * pr + pi * pi
            if p2 <= bound * bound:
                res[i] = math.sqrt(p2) + bound
                last[i, 0] = pr
                last[i, 1] = pi
                last[i, 2] = dr
                last[i, 3] = di
                last[i, 4] = bound
                continue
            sr = 0.0
            si = 0.0
            for j in range(k):
                if j != i:
                    ar = x - zr[j]
                    ai = y - zi[j]
                    a2 = ar * ar + ai * ai
                    sr += ar / a2
                    si -= ai / a2
            d2 = dr * dr + di * di
            nr = (pr * dr + pi * di) / d2  # N = B / B'
            ni = (pi * dr - pr * di) / d2
            qr = 1.0 - (nr * sr - ni * si)  # 1 - N S
            qi = -(nr * si + ni * sr)
            q2 = qr * qr + qi * qi
            wr = (nr * qr + ni * qi) / q2  # w = N / (1 - N S)
            wi = (ni * qr - nr * qi) / q2
            if not (math.isfinite(wr) and math.isfinite(wi)):
                return False
            x -= wr
            y -= wi
            zr[i] = x
            zi[i] = y
            if wr * wr + wi * wi <= 4.0 * _EPS * _EPS * (x * x + y * y):
                res[i] = -2.0  # converged by its step: residual taken in the polish
            else:
                moving += 1
        if moving == 0:
            return True
    return False


@_jit
def _polish_row(B, k, zr, zi, res, last, steps):
    """Newton steps kept only where they lower ``|B(z)|`` (``model.poly.roots_rows``).

    ``res`` ends as ``|B(z)|`` + its rounding bound at the returned root.
    """
    for i in range(k):
        x = zr[i]
        y = zi[i]
        if res[i] >= 0.0:  # the iteration's last evaluation was at this very z
            pr, pi, dr, di, bound = last[i, 0], last[i, 1], last[i, 2], last[i, 3], last[i, 4]
        else:
            pr, pi, dr, di, bound = _eval(B, k, x, y)
        p2 = pr * pr + pi * pi
        for _ in range(steps):
            d2 = dr * dr + di * di
            if d2 == 0.0:
                break
            xn = x - (pr * dr + pi * di) / d2
            yn = y - (pi * dr - pr * di) / d2
            qr, qi, er, ei, bn = _eval(B, k, xn, yn)
            q2 = qr * qr + qi * qi
            if not (q2 < p2 and math.isfinite(xn) and math.isfinite(yn)):
                break
            x, y, pr, pi, dr, di, bound, p2 = xn, yn, qr, qi, er, ei, bn, q2
        zr[i] = x
        zi[i] = y
        res[i] = math.sqrt(p2) + bound


@_jit
def _verify_row(B, k, zr, zi, res, dist, rho, rtol):
    """Inclusion radii ``rho``; True when every disc is small enough and isolated."""
    lead = abs(B[0])
    for i in range(k):
        for j in range(i + 1, k):
            ar = zr[i] - zr[j]
            ai = zi[i] - zi[j]
            d = math.sqrt(ar * ar + ai * ai)
            dist[i, j] = d
            dist[j, i] = d
    for i in range(k):
        den = lead
        for j in range(k):
            if j != i:
                den *= dist[i, j]
        # 1.01: the rounding of the products above, with a wide margin
        r = 1.01 * k * res[i] / den
        if not (math.isfinite(r) and r * r <= rtol * rtol * (zr[i] * zr[i] + zi[i] * zi[i])):
            return False
        rho[i] = r
    for i in range(k):
        for j in range(i + 1, k):
            if dist[i, j] <= rho[i] + rho[j]:
                return False
    return True


@_jit
def _symmetrise_row(k, zr, zi, rho, out, used):
    """Real roots on the axis, the others as exact conjugate pairs (upper first) into ``out``.

    The conjugate of disc ``i``'s root is a root too, so it lies in a disc that meets the
    mirror image of disc ``i``. If no other disc meets that mirror, the conjugate is disc
    ``i``'s own (single) root, which is therefore real; if exactly one other disc does and
    disc ``i`` stays off the real axis, that disc holds the conjugate. Anything else
    (several candidates, a disc on the axis with a candidate) is not decided here.
    """
    for i in range(k):
        used[i] = False
    o = 0
    for i in range(k):
        if used[i]:
            continue
        partner = -1
        for j in range(k):
            if j != i:
                ar = zr[j] - zr[i]
                ai = zi[j] + zi[i]
                if math.sqrt(ar * ar + ai * ai) <= rho[i] + rho[j]:
                    if partner >= 0:
                        return False
                    partner = j
        if partner < 0:
            if abs(zi[i]) > rho[i]:
                return False  # cannot happen for a real polynomial: it is not one, or the radii are wrong
            out[o] = complex(zr[i], 0.0)
            used[i] = True
            o += 1
            continue
        if abs(zi[i]) <= rho[i] or used[partner]:
            return False
        used[i] = True
        used[partner] = True
        re = 0.5 * (zr[i] + zr[partner])
        im = 0.5 * abs(zi[i] - zi[partner])
        out[o] = complex(re, im)
        out[o + 1] = complex(re, -im)
        o += 2
    return True


@_jit
def _aberth_kernel(B, polish, rtol, iterations, out, ok):
    n, k1 = B.shape
    k = k1 - 1
    trig = np.empty((2 * k + 1, 2))
    for e in range(k):
        trig[e, 0] = math.cos(0.4 + 2.0 * math.pi * e / k)
        trig[e, 1] = math.sin(0.4 + 2.0 * math.pi * e / k)
    for c in range(1, k + 1):
        trig[k + c, 0] = math.cos(2.0 * math.pi / c)
        trig[k + c, 1] = math.sin(2.0 * math.pi / c)
    lg = np.empty(k + 1)
    zr = np.empty(k)
    zi = np.empty(k)
    res = np.empty(k)
    last = np.empty((k, 5))
    rho = np.empty(k)
    dist = np.empty((k, k))
    used = np.empty(k, dtype=np.bool_)
    hull = np.empty(k + 1, dtype=np.int64)
    for r in range(n):
        Br = B[r]
        good = Br[0] != 0.0
        for j in range(k1):
            if not math.isfinite(Br[j]):
                good = False
        if not good:
            ok[r] = False
            continue
        _start(Br, k, zr, zi, hull, lg, trig)
        _aberth_row(Br, k, zr, zi, res, last, iterations)
        _polish_row(Br, k, zr, zi, res, last, polish)
        ok[r] = (_verify_row(Br, k, zr, zi, res, dist, rho, rtol)
                 and _symmetrise_row(k, zr, zi, rho, out[r], used))


def aberth_rows(B: np.ndarray, polish: int = 2, rtol: float = RTOL,
                iterations: int = MAX_ITERATIONS) -> tuple[np.ndarray, np.ndarray]:
    """Roots of every row of ``B`` by Aberth-Ehrlich iteration, verified row by row.

    Parameters
    ----------
    B : ndarray (n, k + 1), float
        Polynomials of one degree ``k >= 1``, highest power first; a row whose
        leading coefficient is zero or that holds a non-finite value is not solved.
    polish : int
        Newton steps per root after the iteration, each kept only where it
        lowers ``|B(z)|`` (the semantics of :func:`model.poly.roots_rows`).
    rtol : float
        Largest accepted inclusion radius relative to the root's modulus.
    iterations : int
        Aberth sweeps at most.

    Returns
    -------
    z : ndarray (n, k), complex
        The roots; real roots with imaginary part exactly 0, complex ones as
        exact conjugate pairs. Meaningful only where ``ok``.
    ok : ndarray (n,), bool
        Rows whose every root lies within ``rtol |z|`` of a distinct true root
        (a verified bound, rounding included); the others must be solved
        another way.
    """
    B = np.ascontiguousarray(B, dtype=float)
    if B.ndim != 2 or B.shape[1] < 2:
        raise ValueError(f"B must have shape (n, k + 1) with k >= 1, got {B.shape}")
    out = np.full((B.shape[0], B.shape[1] - 1), np.nan, dtype=complex)
    ok = np.zeros(B.shape[0], dtype=np.bool_)
    _aberth_kernel(B, int(polish), float(rtol), int(iterations), out, ok)
    return out, ok
