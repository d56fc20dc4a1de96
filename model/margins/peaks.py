"""Peak gains of batched rational functions, ``max_w |num(jw)/den(jw)|``.

Peaks are found on a log grid over eight decades around ``w_ref``
(``1e-5 .. 1e3 w_ref``, denser over the resonance band), plus a candidate at
the frequency of the least-damped poles of the function (a narrow peak
needs a lightly damped pole next to it, so it cannot hide between grid
points), each refined by a safeguarded Newton iteration on ``d ln F/dy = 0``
(``F = |num/den|^2`` a ratio of polynomials in ``y = (w/w_ref)^2``, exact
derivatives), kept inside a sub-bracket on which that derivative falls from
positive to negative (bisection where Newton would leave it); brackets
without that sign change, or not finished in ``_NEWTON`` steps, are searched
by golden section and one parabolic step instead. Plus the exact values at
DC and at infinity. Every returned value is an actual evaluation of the
function, so it can only err low (Newton stops at a relative step of 1e-7
in ``y``, quadratically convergent, so the value is exact to rounding; for
a pole with damping ratio ``zeta`` the rounding of ``|den|^2`` near its peak
is about ``eps / zeta^2`` relative).

Everything works on stacked coefficient arrays ``(n, deg + 1)`` (one row per
sample) in frequency normalised by a per-sample reference ``w_ref`` (the
tube's bending-mode frequency), which keeps companion matrices well
conditioned even though the physical frequencies are ~5e3 rad/s.
"""

from __future__ import annotations

import numpy as np

from .. import kernels, kernels_loop
from ..newton import bracketed_newton_max
from ..poly import pabs2_jw, polyval_rows, polyval_rows_d2, pscale_s, roots_rows, stack

__all__ = ["peak_gain", "peak_gains"]

_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0
# Grid in normalised frequency: eight decades (the piston pole and the
# designer's alpha sit near 1e-3 w_ref) at 10 points per decade, plus 1.6 %
# spacing over the resonance band (0.5-2 w_ref) where peaks of the loop crowd.
# The best few grid maxima and the least-damped poles seed the refinement.
_GRID = np.unique(np.concatenate([np.logspace(-5, 3, 81), np.geomspace(0.5, 2.0, 90)]))
_N_GRID_CANDIDATES = 2
_N_POLE_CANDIDATES = 2
#: Newton steps at most per bracket, and the relative step that ends them (then golden section).
_NEWTON = 40
_NEWTON_TOL = 1e-7


def _cols(C: np.ndarray) -> list:
    return [C[:, j] for j in range(C.shape[1])]


def _powers(w_ref: np.ndarray, d: int) -> np.ndarray | None:
    """``(n, d + 1)`` table of ``w_ref ** k``, highest power first: the factors of :func:`model.poly.pscale_s`.

    Each column is the very expression ``pscale_s`` evaluates (``w_ref ** k``, ``k`` an int),
    so a polynomial normalised with the table has the same coefficients, without taking
    the powers again for every polynomial of a batch. None for a scalar ``w_ref``.
    """
    if np.ndim(w_ref) != 1:
        return None  # a scalar scale: pscale_s's own (Python or numpy scalar) powers, as before
    return np.stack([w_ref ** k for k in range(d, -1, -1)], axis=1)


def _normalise(C: np.ndarray, w_ref: np.ndarray, powers: np.ndarray | None = None) -> np.ndarray:
    """Rows of ``p(w_ref z)`` as polynomials in ``z`` (``powers``: a :func:`_powers` table of degree >= deg p)."""
    if powers is None:
        return stack(pscale_s(_cols(C), w_ref), C.shape[0])
    return np.asarray(C, dtype=float) * powers[:, powers.shape[1] - C.shape[1]:]


def _abs2(C: np.ndarray, w_ref: np.ndarray, powers: np.ndarray | None = None) -> np.ndarray:
    """``|p(j w_ref sqrt(y))|^2`` as a polynomial in ``y`` (rows)."""
    return stack(pabs2_jw(_cols(_normalise(C, w_ref, powers))), C.shape[0])


def _limit_at_infinity(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """``lim_{y->inf} P(y)/Q(y)`` per row, ignoring leading zero coefficients."""
    def lead(C):
        nz = C != 0
        first = np.argmax(nz, axis=1)
        deg = np.where(nz.any(axis=1), C.shape[1] - 1 - first, -1)
        return deg, C[np.arange(C.shape[0]), first]

    dp, lp = lead(P)
    dq, lq = lead(Q)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(dp < dq, 0.0, np.where(dp == dq, lp / lq, np.inf))


def _pole_brackets(poles: np.ndarray, w_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Brackets (normalised frequency) around the least-damped poles' frequencies."""
    with np.errstate(invalid="ignore", divide="ignore"):
        nu = np.abs(poles.imag) / w_ref[:, None]
        zeta = np.where(np.abs(poles) > 0, -poles.real / np.abs(poles), 1.0)
    usable = np.isfinite(nu) & np.isfinite(zeta) & (poles.imag > 0)
    key = np.where(usable, np.abs(zeta), np.inf)
    k = min(_N_POLE_CANDIDATES, poles.shape[1])
    order = np.argsort(key, axis=1)[:, :k]
    rows = np.arange(poles.shape[0])[:, None]
    nu = np.where(usable[rows, order], nu[rows, order], 1.0)
    half = np.minimum(2.0 * np.abs(zeta[rows, order]) + 1e-2, 0.9)
    half = np.where(usable[rows, order], half, 0.5)
    return nu * (1.0 - half), nu * (1.0 + half)


def peak_gains(nums: list[np.ndarray], den: np.ndarray, w_ref: np.ndarray,
               poles: np.ndarray | None = None, iterations: int = 20) -> list[tuple[np.ndarray, np.ndarray]]:
    """Peaks ``max_w |num(jw)/den(jw)|`` of several numerators over one denominator.

    Parameters
    ----------
    nums : list of ndarray (n, deg + 1)
        Stacked numerator coefficients, highest power first.
    den : ndarray (n, deg + 1)
        Common denominator (e.g. the closed-loop characteristic polynomial).
    w_ref : ndarray (n,)
        Frequency scale (rad/s) of each row.
    poles : ndarray (n, p), complex, optional
        Roots of ``den`` if known (saves an eigenvalue call).

    Returns
    -------
    list of (peak, w_peak)
        Per numerator: the largest gain, ``inf`` if ``den`` has a root on the
        imaginary axis, and its frequency in rad/s (0 for DC, ``inf`` for the
        high-frequency limit).
    """
    n = den.shape[0]
    powers = _powers(w_ref, max([den.shape[1]] + [num.shape[1] for num in nums]) - 1)
    den_z = _normalise(den, w_ref, powers)
    scale = np.max(np.abs(den_z), axis=1, keepdims=True) ** 2
    scale[scale == 0] = 1.0
    Q = stack(pabs2_jw(_cols(den_z)), n) / scale
    if poles is None:
        poles = roots_rows(den)
    on_axis = np.any(np.abs(poles.real) <= 1e-12 * np.maximum(np.abs(poles), w_ref[:, None]), axis=1)
    lo_p, hi_p = _pole_brackets(poles, w_ref)
    rows = np.arange(n)
    Ps = [_abs2(num, w_ref, powers) / scale for num in nums]
    tops = _grid_top_maxima(Ps, Q)
    out = []
    for P, i_top in zip(Ps, tops):
        lo = np.concatenate([_GRID[np.maximum(i_top - 1, 0)], lo_p], axis=1)
        hi = np.concatenate([_GRID[np.minimum(i_top + 1, _GRID.size - 1)], hi_p], axis=1)
        nu_best, F_best = _golden_max(P, Q, lo, hi, iterations)
        with np.errstate(divide="ignore", invalid="ignore"):
            f0 = P[:, -1] / Q[:, -1]
        cand_nu = np.concatenate([nu_best, np.zeros((n, 1)), np.full((n, 1), np.inf)], axis=1)
        cand_F = np.concatenate([F_best, f0[:, None], _limit_at_infinity(P, Q)[:, None]], axis=1)
        cand_F = np.where(np.isnan(cand_F), -np.inf, cand_F)
        j = np.argmax(cand_F, axis=1)
        peak = np.where(on_axis, np.inf, np.sqrt(np.maximum(cand_F[rows, j], 0.0)))
        out.append((peak, cand_nu[rows, j] * w_ref))
    return out


def peak_gain(num: np.ndarray, den: np.ndarray, w_ref: np.ndarray,
              poles: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Peak of one ``num/den`` per row; see :func:`peak_gains`.

    Parameters
    ----------
    num, den : ndarray (n, deg + 1)
        Stacked numerator and denominator coefficients, highest power first.
    w_ref : ndarray (n,)
        Frequency scale (rad/s) of each row.
    poles : ndarray (n, p), complex, optional
        Roots of ``den`` if known (saves an eigenvalue call).

    Returns
    -------
    peak, w_peak : ndarray (n,)
        The largest gain (``inf`` for a root of ``den`` on the imaginary
        axis) and its frequency in rad/s (0 for DC, ``inf`` for the
        high-frequency limit).
    """
    return peak_gains([num], den, w_ref, poles)[0]


def _grid_top_maxima(Ps: list, Q: np.ndarray) -> list:
    """Per numerator, the grid indices ``(n, k)`` of the best local maxima of ``P/Q`` on ``_GRID``."""
    if kernels.ENABLED:
        width = max(P.shape[1] for P in Ps)
        stacked = np.stack([np.pad(P, ((0, 0), (width - P.shape[1], 0))) for P in Ps])
        return list(kernels_loop.grid_top_maxima(stacked, Q, _GRID**2, _N_GRID_CANDIDATES))
    y_grid = (_GRID**2)[None, :]
    Q_grid = polyval_rows(Q, y_grid)
    out = []
    for P in Ps:
        with np.errstate(divide="ignore", invalid="ignore"):
            F_grid = polyval_rows(P, y_grid) / Q_grid
        out.append(_top_local_maxima(np.where(np.isfinite(F_grid), F_grid, -np.inf), _N_GRID_CANDIDATES))
    return out


def _top_local_maxima(F: np.ndarray, k: int) -> np.ndarray:
    """Indices ``(n, k)`` of the ``k`` largest local maxima of each row (grid ends included).

    Rows with fewer than ``k`` maxima repeat their best one.
    """
    score = F.copy()
    inner = score[:, 1:-1]
    inner[(F[:, 1:-1] < F[:, :-2]) | (F[:, 1:-1] < F[:, 2:])] = -np.inf
    score[F[:, 0] < F[:, 1], 0] = -np.inf
    score[F[:, -1] < F[:, -2], -1] = -np.inf
    rows = np.arange(F.shape[0])
    out = np.empty((F.shape[0], k), dtype=np.intp)
    for j in range(k):
        i = np.argmax(score, axis=1)
        out[:, j] = np.where(np.isfinite(score[rows, i]), i, out[:, 0] if j else i)
        score[rows, i] = -np.inf
    return out


def _golden_max(P: np.ndarray, Q: np.ndarray, lo: np.ndarray, hi: np.ndarray, iterations: int):
    """Maximum of ``P(y)/Q(y)`` in each bracket: safeguarded Newton, golden section where it fails.

    The compiled kernels, or the numpy reference (:func:`_newton_max_numpy`,
    :func:`_golden_max_numpy`).
    """
    if kernels.ENABLED:
        nu, F, ok = kernels_loop.newton_max(P, Q, lo, hi, _NEWTON, _NEWTON_TOL)
    else:
        nu, F, ok = _newton_max_numpy(P, Q, lo, hi)
    if not ok.all():
        r, c = np.nonzero(~ok)
        golden = (lambda *a: kernels.golden_max(*a, _GOLDEN)) if kernels.ENABLED else _golden_max_numpy
        nu_g, F_g = golden(P[r], Q[r], lo[r, c][:, None], hi[r, c][:, None], iterations)
        nu[r, c], F[r, c] = nu_g[:, 0], F_g[:, 0]
    return nu, F


def _newton_max_numpy(P: np.ndarray, Q: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Safeguarded Newton to a maximum of ``F = P(y)/Q(y)`` in each bracket (numpy reference of the kernel).

    Newton on ``h = d ln F / dy = 0`` in ``y = nu^2`` from the bracket's middle, kept inside a
    bracket on which ``h`` falls from positive to negative (so it holds a maximum): each point
    shrinks the bracket by the sign of ``h``, and where a Newton step would leave it, or ``ln F``
    is not concave, the step is a bisection. A bracket succeeds when a step falls below
    ``_NEWTON_TOL`` relative within ``_NEWTON`` steps and ``F`` is at least its start value.
    Returns the normalised frequency, ``F`` and the success mask.
    """
    with np.errstate(all="ignore"):
        a, b = lo * lo, hi * hi
        y = (0.5 * (lo + hi)) ** 2

        def logderiv(v):
            p, p1, p2 = polyval_rows_d2(P, v)
            q, q1, q2 = polyval_rows_d2(Q, v)
            r1, s1 = p1 / p, q1 / q
            return p / q, r1 - s1, (p2 / p - r1 * r1) - (q2 / q - s1 * s1)

        active = (logderiv(a)[1] > 0) & (logderiv(b)[1] < 0)
        y, F, ok = bracketed_newton_max(logderiv, y, a, b, active, -np.inf, _NEWTON, _NEWTON_TOL)
        return np.sqrt(y), F, ok


def _golden_max_numpy(P: np.ndarray, Q: np.ndarray, lo: np.ndarray, hi: np.ndarray, iterations: int):
    """Golden-section search for the maximum of ``P(y)/Q(y)`` in each bracket.

    Brackets are given in normalised frequency and searched in ``y = nu^2``
    (no transcendental functions in the loop). Returns the best abscissa
    (normalised frequency) and value per bracket.
    """
    def f(y):
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            v = polyval_rows(P, y) / polyval_rows(Q, y)
        v[np.isnan(v)] = -np.inf
        return v

    a, b = lo * lo, hi * hi
    c = b - _GOLDEN * (b - a)
    d = a + _GOLDEN * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(iterations):
        left = fc >= fd
        b = np.where(left, d, b)
        a = np.where(left, a, c)
        probe = np.where(left, b - _GOLDEN * (b - a), a + _GOLDEN * (b - a))
        fp = f(probe)
        c_new, fc_new = np.where(left, probe, d), np.where(left, fp, fd)
        d, fd = np.where(left, c, probe), np.where(left, fc, fp)
        c, fc = c_new, fc_new
    # one parabolic step through c, (c + d)/2, d: golden section converges linearly,
    # a parabola through three points at a smooth maximum gains several digits
    m = 0.5 * (c + d)
    fm = f(m)
    h = 0.5 * (d - c)
    curv = fc - 2.0 * fm + fd
    with np.errstate(divide="ignore", invalid="ignore"):
        v = m + np.where(curv < 0, h * (fc - fd) / (2.0 * curv), 0.0)
    v = np.clip(np.where(np.isfinite(v), v, m), c - h, d + h)
    fv = f(v)
    ys = np.stack([c, d, m, v])
    fs = np.stack([fc, fd, fm, fv])
    k = np.argmax(fs, axis=0)
    return np.sqrt(np.take_along_axis(ys, k[None], 0)[0]), np.take_along_axis(fs, k[None], 0)[0]
