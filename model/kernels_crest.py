"""Peak search of a half-period waveform (compiled): the seeds of ``model.scan._peak_abs_numpy``, pruned.

The search is the reference's: the largest sample, then the largest one
outside +-3 samples of the earlier seeds, each located between samples by the
parabola through three samples and one Newton step on ``x' = 0`` evaluated
exactly from the harmonics. Two savings leave the result the same float:

- *pruning*: a seed ``i`` whose refined value cannot beat the best so far is
  not refined. The refined value is ``|x(t)|`` with ``t`` within one sample
  of ``t_i``, or the Newton value at ``t + step`` (``|step| <= dt``), which
  is ``x(t + step)`` up to ``M3 dt^3 / 6``. The largest ``|x|`` between two
  samples exceeds the larger of them by at most ``M2 dt^2 / 8`` (Taylor at the
  crest, ``x' = 0`` there). With ``Mp = sum_k |c_k| w_k^p >= max |x^(p)|``::

      refined <= max(|x_{i-2}|, ..., |x_{i+2}|) + M2 dt^2 / 8 + M3 dt^3 / 6,

  plus a rounding allowance of ``1e-9`` times the row's coefficient scale
  (the evaluation itself errs by ~1e-14 of it). A seed whose bound stays
  below the best so far leaves the maximum unchanged, so skipping it is
  exact: the result is the same float (``tests/test_kernels.py`` checks it).
  The central search also prunes against the exact ramp-end values it is
  maxed with anyway (its ``floor``).
- *sharing*: when the central search refines at the same time as the
  whole-period search did (its peak lies in the central part), the harmonic
  sums, which depend on the time only, are reused.
"""

from __future__ import annotations

import math

import numpy as np

from .kernels import _jit

__all__: list[str] = []

# bound slack relative to the row's coefficient scale: far above the rounding of the
# sums (~64 eps), far below any gap that decides a seed
_ROUNDING = 1e-9


@_jit
def _series4(c, w, w2, f0, t):
    """``sum Im(c_k e^{j k w0 t})`` and its two time derivatives at ``t`` (``kernels._series_at``).

    Four interleaved running products (step ``e^{j 8 w0 t}``) instead of one:
    the same sums, with a quarter of the dependency chain.
    """
    th = 2.0 * math.pi * f0 * t
    z = complex(math.cos(th), math.sin(th))
    z2 = z * z
    z8 = z2 * z2
    z8 = z8 * z8
    p0 = z
    p1 = z * z2
    p2 = p1 * z2
    p3 = p2 * z2
    v0 = v1 = v2 = v3 = 0.0
    a0 = a1 = a2 = a3 = 0.0
    b0 = b1 = b2 = b3 = 0.0
    M = c.shape[0]
    m = 0
    while m + 4 <= M:
        e0 = c[m] * p0
        e1 = c[m + 1] * p1
        e2 = c[m + 2] * p2
        e3 = c[m + 3] * p3
        v0 += e0.imag
        v1 += e1.imag
        v2 += e2.imag
        v3 += e3.imag
        a0 += e0.real * w[m]
        a1 += e1.real * w[m + 1]
        a2 += e2.real * w[m + 2]
        a3 += e3.real * w[m + 3]
        b0 -= e0.imag * w2[m]
        b1 -= e1.imag * w2[m + 1]
        b2 -= e2.imag * w2[m + 2]
        b3 -= e3.imag * w2[m + 3]
        p0 = p0 * z8
        p1 = p1 * z8
        p2 = p2 * z8
        p3 = p3 * z8
        m += 4
    p = p0  # e^{j k w0 t} of the first order left over
    while m < M:
        e0 = c[m] * p
        v0 += e0.imag
        a0 += e0.real * w[m]
        b0 -= e0.imag * w2[m]
        p = p * z2
        m += 1
    return (v0 + v1) + (v2 + v3), (a0 + a1) + (a2 + a3), (b0 + b1) + (b2 + b3)


@_jit
def _bounds(c, wq2, wq3, ab):
    """``sum |c_k|`` and the slack ``M2 dt^2 / 8 + M3 dt^3 / 6`` (``wq2 = w^2 dt^2 / 8``, ``wq3 = w^3 dt^3 / 6``)."""
    M = c.shape[0]
    for k in range(M):  # moduli first: a loop the compiler vectorises
        ab[k] = math.sqrt(c[k].real * c[k].real + c[k].imag * c[k].imag)
    m0 = s = 0.0
    u0 = u1 = u2 = u3 = 0.0  # four partial sums: independent chains
    k = 0
    while k + 4 <= M:
        m0 += (ab[k] + ab[k + 1]) + (ab[k + 2] + ab[k + 3])
        u0 += ab[k] * (wq2[k] + wq3[k])
        u1 += ab[k + 1] * (wq2[k + 1] + wq3[k + 1])
        u2 += ab[k + 2] * (wq2[k + 2] + wq3[k + 2])
        u3 += ab[k + 3] * (wq2[k + 3] + wq3[k + 3])
        k += 4
    while k < M:
        m0 += ab[k]
        s += ab[k] * (wq2[k] + wq3[k])
        k += 1
    return m0, s + (u0 + u1) + (u2 + u3)


@_jit
def _slack(s, m0, extra):
    """The bound's slack plus the rounding allowance; non-finite rows never prune."""
    s = s + _ROUNDING * (m0 + extra)
    return s if math.isfinite(s) else np.inf


@_jit
def _block_max(score, j0, j1):
    if j1 - j0 == 8:  # a tree, not a chain of dependent comparisons
        a = max(score[j0], score[j0 + 1])
        b = max(score[j0 + 2], score[j0 + 3])
        c = max(score[j0 + 4], score[j0 + 5])
        d = max(score[j0 + 6], score[j0 + 7])
        return max(max(a, b), max(c, d))
    top = -np.inf
    for j in range(j0, j1):
        top = max(top, score[j])
    return top


@_jit
def _block_maxima(score, bmax, B):
    L = score.shape[0]
    for k in range(bmax.shape[0]):
        bmax[k] = _block_max(score, k * B, min(k * B + B, L))


@_jit
def _crest(x, score, bmax, B, c, w, w2, f0, dt, t_lo, t_hi, seeds, slack, floor, memo, n_memo, store):
    """``max |x(t)|`` of a half-period waveform: ``model.scan._peak_abs_numpy``, pruned.

    ``score`` holds ``|x|`` on the searched columns and ``-inf`` elsewhere (no
    NaN: the caller has dealt with those), ``bmax`` its maxima over blocks of
    ``B`` columns, through which each seed (the reference's: largest sample,
    then the largest one outside +-3 samples of the earlier seeds, first index
    on ties) is a short search. ``memo`` holds ``(t, v, d1, d2)`` of earlier
    refinements of the same coefficient row; ``store`` adds this search's to
    it. A refinement that cannot beat ``max(best, floor)`` is skipped:
    ``floor`` is a value the caller takes the maximum with anyway.
    Returns the peak and the new memo count.
    """
    L = x.shape[0]
    nb = bmax.shape[0]
    best = -np.inf
    for seed in range(seeds):
        kb = 0
        top = bmax[0]
        for k in range(1, nb):
            if bmax[k] > top:
                top = bmax[k]
                kb = k
        i = kb * B
        for j in range(kb * B, min(kb * B + B, L)):
            if score[j] == top:
                i = j
                break
        if seed == 0:
            best = top
        if seed < seeds - 1:
            j0 = max(i - 3, 0)
            j1 = min(i + 4, L)
            for j in range(j0, j1):
                score[j] = -np.inf
            for k in range(j0 // B, (j1 - 1) // B + 1):
                bmax[k] = _block_max(score, k * B, min(k * B + B, L))
        lo = t_lo[i]
        hi = t_hi[i]
        # samples beyond the half period follow from anti-periodicity, x(t + T/2) = -x(t)
        xm = x[i - 1] if i > 0 else -x[L - 1]
        xp = x[i + 1] if i < L - 1 else -x[0]
        sgn = -1.0 if x[i] < 0 else 1.0
        y0 = sgn * x[i]
        ym = sgn * xm
        yp = sgn * xp
        curv = yp - 2.0 * y0 + ym
        frac = 0.0
        if curv < 0 and y0 >= ym and y0 >= yp:
            frac = 0.5 * (ym - yp) / curv
        t = min(max((i + frac) * dt, lo), hi)
        if (i - 1) * dt <= t <= (i + 1) * dt:
            near = 0.0
            for d in range(-2, 3):
                j = i + d  # |x| is periodic in L; no integer division in this hot loop
                j = j + L if j < 0 else (j - L if j >= L else j)
                near = max(near, abs(x[j]))
            if near + slack < max(best, floor):
                continue  # its refined value is below the best: the maximum stays the same
        found = False
        v = d1 = d2 = 0.0
        for q in range(n_memo):
            if memo[q, 0] == t:
                v, d1, d2 = memo[q, 1], memo[q, 2], memo[q, 3]
                found = True
                break
        if not found:
            v, d1, d2 = _series4(c, w, w2, f0, t)
            if store and n_memo < memo.shape[0]:
                memo[n_memo, 0] = t
                memo[n_memo, 1] = v
                memo[n_memo, 2] = d1
                memo[n_memo, 3] = d2
                n_memo += 1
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
    return best, n_memo
