"""Compiled kernels of the tracking figures (numba): packing, per-sample harmonics, peak search, fused pass.

Every kernel that calls another lives in this one file, so that numba's
on-disk cache (keyed by the file it compiles) never keeps a caller compiled
against an edited callee. The Python side, and the half-period waveform
identity the kernels rely on, are :mod:`model.kernels_scan`.

Peak search of a half-period waveform: the seeds of ``model.scan._peak_abs_numpy``,
pruned. The search is the reference's: the largest sample, then the largest one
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

from .kernels import _jit, numba

__all__: list[str] = []


def _jit_inline(fn):
    """``kernels._jit``, inlined into every caller at numba's IR level (``inline="always"``).

    A call from one compiled function to another passes its arrays with an
    atomic reference-count increment and decrement each (``NRT_incref`` /
    ``NRT_decref``), and LLVM does not inline across the two; for the small
    helpers called per seed and per block below that overhead was a good part
    of the fused kernel's time. Inlined, the counts are pruned and the
    arithmetic is the same (the results are the same floats). ``_crest``
    itself stays a call: inlined four times it tripled the first compile for
    2 % of the kernel's time.
    """
    if numba is None:  # pragma: no cover - exercised only where numba is missing
        return fn
    return numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")(fn)

# bound slack relative to the row's coefficient scale: far above the rounding of the
# sums (~64 eps), far below any gap that decides a seed
_ROUNDING = 1e-9


@_jit_inline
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


@_jit_inline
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


@_jit_inline
def _slack(s, m0, extra):
    """The bound's slack plus the rounding allowance; non-finite rows never prune."""
    s = s + _ROUNDING * (m0 + extra)
    return s if math.isfinite(s) else np.inf


@_jit_inline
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
        # the largest block maximum by four independent chains of max (no branch per block
        # to mispredict: this scan was a tenth of the kernel), then the first block holding it,
        # the block the strict ">" scan found (no NaN here)
        t0 = t1 = t2 = t3 = -np.inf
        k = 0
        while k + 4 <= nb:
            t0 = max(t0, bmax[k])
            t1 = max(t1, bmax[k + 1])
            t2 = max(t2, bmax[k + 2])
            t3 = max(t3, bmax[k + 3])
            k += 4
        while k < nb:
            t0 = max(t0, bmax[k])
            k += 1
        top = max(max(t0, t1), max(t2, t3))
        kb = 0
        while kb < nb - 1 and bmax[kb] != top:
            kb += 1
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


@_jit_inline
def _pow2(sumsq):
    """A power of two near ``sqrt(sumsq)`` (exact to divide by); 1 for zero or non-finite."""
    if not (sumsq > 0.0 and math.isfinite(sumsq)):
        return 1.0
    return math.ldexp(1.0, math.frexp(math.sqrt(sumsq))[1])


@_jit_inline
def _pack_row(c1, r1, c2, r2, s1, s2, D, r):
    """Row ``r`` of ``D``: the pair identity of the module docstring for ``c1[r1] / s1`` and ``c2[r2] / s2``.

    Each waveform is divided by its power of two (exact), so that the FFT's
    rounding stays relative to each of the two, not to the larger one; a
    source row ``< 0`` packs zeros.
    """
    M = c1.shape[1]
    L = D.shape[1]
    i1 = 1.0 / s1
    i2 = 1.0 / s2
    for k in range(M, L - M):
        D[r, k] = 0.0
    for m in range(M):
        u = c1[r1, m] * i1 if r1 >= 0 else 0j  # a non-finite row times 0 would still be NaN
        v = c2[r2, m] * i2 if r2 >= 0 else 0j
        D[r, m] = 0.5 * complex(v.real + u.imag, v.imag - u.real)
        D[r, L - 1 - m] = 0.5 * complex(u.imag - v.real, u.real + v.imag)


@_jit
def _pack_kernel(c1, src1, c2, src2, scale, L, D):
    """Fill ``D`` (rows of ``L`` bins) with :func:`_pack_row` of ``c1[src1]`` and ``c2[src2]``, scaled by ``scale``."""
    for r in range(D.shape[0]):
        _pack_row(c1, src1[r], c2, src2[r], scale[0, r], scale[1, r], D, r)


@_jit_inline
def _unpack(S, s, part, scale, z, x):
    """The real (``part`` 0) or imaginary part of ``z_n S_n``, times its power-of-two scale."""
    sc = scale[part, s]
    if part == 0:
        for j in range(x.shape[0]):
            x[j] = sc * (z[j].real * S[s, j].real - z[j].imag * S[s, j].imag)
    else:
        for j in range(x.shape[0]):
            x[j] = sc * (z[j].real * S[s, j].imag + z[j].imag * S[s, j].real)


@_jit
def _front_kernel(ref, Ho, Hq, rows, q_mode, a, a_norm, amplitude, b, bs, cq, g, scale, src, D, out):
    """One block's harmonics, Parseval figures and FFT spectra, for the samples ``rows``.

    ``y = r H``, ``b = y - f_d``, ``g* = <y, f_d> / <f_d, f_d>``, ``bs = y / g* - f_d``
    and the charge ``cq`` (``q_mode`` 1: the reference, 2: ``r H_q``), in the
    block's rows; ``out`` columns ``rows`` get rows 4, 6, 7 (shape rms, gain
    error, rms error). A one-row ``ref``, ``Ho`` or ``Hq`` serves every sample.
    Then the spectra ``D`` (:func:`_pack_row`): without the charge the errors of
    block rows ``k`` and ``h + k`` share FFT row ``k`` (``h`` half the block),
    else each row's error and charge share one. ``src`` gets, per block row,
    where its waveforms lie: FFT row and part of the error, then of the charge
    (``-1``: none, the harmonics are not finite). Returns the FFT rows used.
    """
    n = rows.shape[0]
    M = b.shape[1]
    sums = np.empty((2, n))
    ok = np.empty((2, n), dtype=np.bool_)
    for i in range(n):
        r = rows[i]
        rr = r if ref.shape[0] > 1 else 0
        ro = r if Ho.shape[0] > 1 else 0
        rq = r if Hq.shape[0] > 1 else 0
        gy = 0.0
        e2 = 0.0
        bad = False
        for m in range(M):
            yv = ref[rr, m] * Ho[ro, m]
            bs[i, m] = yv
            bv = yv - a[m]
            b[i, m] = bv
            gy += yv.real * a[m]
            e2 += bv.real * bv.real + bv.imag * bv.imag
            bad |= not (math.isfinite(bv.real) and math.isfinite(bv.imag))
        gr = gy / a_norm
        g[i] = gr
        ig = 1.0 / gr
        s2 = 0.0
        for m in range(M):
            # numpy's y / g (complex by real-valued complex) is y * (1 / g)
            v = complex(bs[i, m].real * ig - a[m], bs[i, m].imag * ig)
            bs[i, m] = v
            s2 += v.real * v.real + v.imag * v.imag
        out[4, r] = math.sqrt(0.5 * s2) / amplitude
        out[6, r] = gr - 1.0
        out[7, r] = math.sqrt(0.5 * e2) / amplitude
        ok[0, i] = not bad
        q2 = 0.0
        bad = False
        if q_mode > 0:
            for m in range(M):
                qv = ref[rr, m] if q_mode == 1 else ref[rr, m] * Hq[rq, m]
                cq[i, m] = qv
                q2 += qv.real * qv.real + qv.imag * qv.imag
                bad |= not (math.isfinite(qv.real) and math.isfinite(qv.imag))
        sums[0, i] = _pow2(e2)
        sums[1, i] = _pow2(q2)
        ok[1, i] = not bad
    if q_mode == 0:
        h = (n + 1) // 2
        for k in range(h):
            k2 = k + h if k + h < n and ok[0, k + h] else -1
            scale[0, k] = sums[0, k]
            scale[1, k] = sums[0, k2] if k2 >= 0 else 1.0
            _pack_row(b, k if ok[0, k] else -1, b, k2, scale[0, k], scale[1, k], D, k)
        for i in range(n):
            src[0, i] = i % h if ok[0, i] else -1
            src[1, i] = i // h
            src[2, i] = -1
            src[3, i] = -1
        return h
    for i in range(n):
        scale[0, i] = sums[0, i]
        scale[1, i] = sums[1, i]
        src[0, i] = i if ok[0, i] else -1
        src[1, i] = 0
        src[2, i] = i if ok[1, i] else -1
        src[3, i] = 1
        _pack_row(b, src[0, i], cq, src[2, i], scale[0, i], scale[1, i], D, i)
    return n


@_jit
def _tracking_kernel(S, scale, src, rows, b, bs, g, cq, cols, harm, z, edges, consts, prune, out):
    """The peak figures of one block (rows 0-3 and 5 of ``out``, columns ``rows``), from its FFT ``S``.

    ``src`` is :func:`_front_kernel`'s; ``cols`` holds per half-period sample
    the triangle ``f``, the central part's ``-inf`` mask and 0/1 weight, and
    the time bounds of the whole and the central searches; ``harm`` per
    harmonic ``w``, ``w^2``, ``(w dt)^2 / 8``, ``(w dt)^3 / 6``; ``consts``
    ``sum |a_k|``, ``f0``, ``dt``, the central sample count and the amplitude.
    """
    n, M = b.shape
    L = z.shape[0]
    B = min(8, L)  # L is a power of two >= 4
    nb = L // B
    f, cadd, cmul, w_lo, w_hi, c_lo, c_hi = cols[0], cols[1], cols[2], cols[3], cols[4], cols[5], cols[6]
    w, w2, wq2, wq3 = harm[0], harm[1], harm[2], harm[3]
    a_abs, f0, dt, n_central, amplitude = consts[0], consts[1], consts[2], consts[3], consts[4]
    xe = np.empty(L)
    xs = np.empty(L)
    sw = np.empty(L)
    sc = np.empty(L)
    ss = np.empty(L)
    bw = np.empty(nb)
    bc = np.empty(nb)
    bsh = np.empty(nb)
    ab = np.empty(M)
    memo = np.empty((4, 4))
    # the constant arguments of _crest as numpy scalars, not literals: numba compiles a callee
    # once per literal value it is given, and the four calls would compile _crest four times
    # (1.4 s each on a first run)
    ZERO, TWO, FOUR = np.int64(0), np.int64(2), np.int64(4)
    YES, NO = np.bool_(True), np.bool_(False)
    for i in range(n):
        r = rows[i]
        s = src[0, i]
        if s >= 0:
            gr = g[i]
            inv = 1.0 / gr - 1.0
            _unpack(S, s, src[1, i], scale, z, xe)
            q0 = q1 = q2 = q3 = 0.0
            for j in range(0, L, 4):
                q0 += xe[j] * xe[j] * cmul[j]
                q1 += xe[j + 1] * xe[j + 1] * cmul[j + 1]
                q2 += xe[j + 2] * xe[j + 2] * cmul[j + 2]
                q3 += xe[j + 3] * xe[j + 3] * cmul[j + 3]
            # the three scores of the searches in one elementwise pass (the compiler vectorises
            # it), then their block maxima; finite harmonics (src >= 0) give finite samples
            # of e; e / g need not be
            bad_s = 0
            for j in range(L):
                v = xe[j]
                u = v / gr + inv * f[j]  # the reference's e / g + (1 / g - 1) f_d
                xs[j] = u
                av = abs(v)
                sw[j] = av
                sc[j] = av + cadd[j]
                ss[j] = abs(u)
                bad_s += u != u
            for k in range(nb):
                bw[k] = _block_max(sw, k * B, k * B + B)
                bc[k] = _block_max(sc, k * B, k * B + B)
                bsh[k] = _block_max(ss, k * B, k * B + B)
            br = b[i]
            m0, sl = _bounds(br, wq2, wq3, ab)
            sl = _slack(sl, m0, 0.0) if prune else np.inf
            pe, n_memo = _crest(xe, sw, bw, B, br, w, w2, f0, dt, w_lo, w_hi, TWO, sl, 0.0, memo, ZERO, YES)
            # the central peak may sit on a ramp's end, between samples: its exact value there
            ends = 0.0
            for k in range(edges.shape[1]):
                v = 0.0
                for m in range(M):
                    v += br[m].real * edges[m, k].imag + br[m].imag * edges[m, k].real
                ends = max(ends, abs(v))
            pc, n_memo = _crest(xe, sc, bc, B, br, w, w2, f0, dt, c_lo, c_hi, TWO, sl, ends, memo, n_memo, NO)
            out[0, r] = pe / amplitude
            out[1, r] = max(pc, ends) / amplitude
            out[2, r] = math.sqrt(((q0 + q1) + (q2 + q3)) / n_central) / amplitude
            if bad_s:
                out[3, r] = np.nan  # whole-period search: one NaN sample makes the peak NaN
            else:
                ms, sl = _bounds(bs[i], wq2, wq3, ab)
                # the shape waveform's samples carry the rounding of e / g: allow for it in the bound
                sl = _slack(sl, ms, m0 / abs(gr) + abs(inv) * a_abs) if prune else np.inf
                ps, n_memo = _crest(xs, ss, bsh, B, bs[i], w, w2, f0, dt, w_lo, w_hi, FOUR, sl, 0.0, memo, ZERO, NO)
                out[3, r] = ps / amplitude
        else:
            for k in range(4):
                out[k, r] = np.nan
        s = src[2, i]
        if s >= 0:
            _unpack(S, s, src[3, i], scale, z, xe)
            for j in range(L):
                sw[j] = abs(xe[j])
            for k in range(nb):
                bw[k] = _block_max(sw, k * B, k * B + B)
            cr = cq[i]
            m0, sl = _bounds(cr, wq2, wq3, ab)
            sl = _slack(sl, m0, 0.0) if prune else np.inf
            pq, n_memo = _crest(xe, sw, bw, B, cr, w, w2, f0, dt, w_lo, w_hi, TWO, sl, 0.0, memo, ZERO, NO)
            out[5, r] = pq
        else:
            out[5, r] = np.nan
