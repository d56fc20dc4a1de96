"""Polynomial and rational algebra written once over "any scalar".

A polynomial is a sequence of coefficients, highest power first, exactly as in
``numpy.polyval`` and ``control.TransferFunction``. Each coefficient may be a
Python float, a numpy array of shape ``(n_samples,)`` (one entry per
Monte-Carlo sample) or a CasADi ``SX``/``MX`` expression: every function in the
first half of this module uses only ``+ - * /`` on coefficients, so the same
formula serves the numpy batch and the CasADi optimiser (DESIGN.md, "One
formula, three number types").

Evaluation at ``s = j w`` is done in real arithmetic (CasADi has no complex
numbers): the complex Horner step ``(re, im) <- (re, im) * (j w) + c`` is
``(c - w im, w re)``.

The second half holds numpy-only helpers for batches: stacking coefficient
lists into ``(n, deg + 1)`` arrays, batched polynomial roots through companion
matrices, and conversion to python-control at the edges.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import kernels, kernels_loop, kernels_roots

Poly = list  # list of coefficients, highest power first

__all__ = [
    "Poly", "Rational", "padd", "psub", "pmul", "pscale", "pneg_s", "pscale_s", "pshift", "peval",
    "peval_jw", "pabs2_jw", "pjw_parts", "pderiv", "routh_column", "stack", "polyval_rows",
    "polyval_rows_d2", "roots_rows", "to_tf", "as_rational",
]


# --------------------------------------------------------------------------
# any-scalar algebra
# --------------------------------------------------------------------------


def _pad(p: Sequence[Any], n: int) -> list:
    return [0.0] * (n - len(p)) + list(p)


def padd(p: Sequence[Any], q: Sequence[Any]) -> Poly:
    """Sum of two polynomials (coefficients aligned at the constant term)."""
    n = max(len(p), len(q))
    return [a + b for a, b in zip(_pad(p, n), _pad(q, n))]


def psub(p: Sequence[Any], q: Sequence[Any]) -> Poly:
    """Difference ``p - q``."""
    n = max(len(p), len(q))
    return [a - b for a, b in zip(_pad(p, n), _pad(q, n))]


def pmul(p: Sequence[Any], q: Sequence[Any]) -> Poly:
    """Product of two polynomials (a convolution of the coefficients)."""
    out = []
    for k in range(len(p) + len(q) - 1):
        lo = max(0, k - len(q) + 1)  # the first product as it is: no whole-batch pass adding it to 0
        acc = p[lo] * q[k - lo]
        for i in range(lo + 1, min(k, len(p) - 1) + 1):
            acc = acc + p[i] * q[k - i]
        out.append(acc)
    return out


def pscale(p: Sequence[Any], c: Any) -> Poly:
    """``c * p(s)``."""
    return [c * a for a in p]


def pneg_s(p: Sequence[Any]) -> Poly:
    """``p(-s)``: flip the sign of the odd-power coefficients."""
    n = len(p) - 1
    return [a if (n - i) % 2 == 0 else -a for i, a in enumerate(p)]


def pscale_s(p: Sequence[Any], w0: Any) -> Poly:
    """Coefficients of ``p(w0 * z)`` in ``z``: normalise frequency by ``w0``."""
    n = len(p) - 1
    return [a * w0 ** (n - i) for i, a in enumerate(p)]


def pshift(p: Sequence[Any], sigma: Any) -> Poly:
    """Coefficients of ``p(z - sigma)`` in ``z`` (repeated synthetic division).

    All roots of ``p`` lie left of ``-sigma`` exactly when ``p(z - sigma)`` is
    Hurwitz, which is how a minimum decay rate becomes a Routh-Hurwitz test.
    """
    c = list(p)
    n = len(c) - 1
    for k in range(n):
        for i in range(1, n - k + 1):
            c[i] = c[i] - sigma * c[i - 1]
    return c


def peval(p: Sequence[Any], s: Any) -> Any:
    """Horner evaluation of ``p`` at a real (or symbolic) ``s``."""
    acc: Any = 0.0
    for a in p:
        acc = acc * s + a
    return acc


def peval_jw(p: Sequence[Any], w: Any) -> tuple[Any, Any]:
    """Real and imaginary parts of ``p(j w)`` in real arithmetic."""
    re: Any = 0.0
    im: Any = 0.0
    for a in p:
        re, im = a - w * im, w * re
    return re, im


def pabs2_jw(p: Sequence[Any]) -> Poly:
    """Polynomial ``q`` in ``x = w**2`` with ``|p(j w)|**2 == q(w**2)``."""
    re_x, _ = pjw_parts(pmul(p, pneg_s(p)))
    return re_x


def pjw_parts(r: Sequence[Any]) -> tuple[Poly, Poly]:
    """Split ``r(j w)`` into polynomials in ``x = w**2``.

    Returns ``(E, O)`` with ``r(j w) = E(w**2) + j w O(w**2)``. Applied to
    ``N(s) D(-s)`` this gives the real and imaginary parts of ``N(jw)/D(jw)``
    up to the positive factor ``|D(jw)|**2``, so phase crossovers are the
    roots of ``O``.
    """
    n = len(r) - 1
    even: dict[int, Any] = {}
    odd: dict[int, Any] = {}
    for i, a in enumerate(r):
        power = n - i
        m = power // 2
        sign = -1.0 if m % 2 else 1.0
        if power % 2 == 0:
            even[m] = sign * a
        else:
            odd[m] = sign * a
    def _poly(d: dict[int, Any]) -> Poly:
        if not d:
            return [0.0]
        top = max(d)
        return [d.get(k, 0.0) for k in range(top, -1, -1)]
    return _poly(even), _poly(odd)


def pderiv(p: Sequence[Any]) -> Poly:
    """Derivative ``dp/ds``."""
    n = len(p) - 1
    if n == 0:
        return [0.0 * p[0]]
    return [a * (n - i) for i, a in enumerate(p[:-1])]


def routh_column(p: Sequence[Any]) -> Poly:
    """First column of the Routh array of ``p`` (any scalar type).

    For a polynomial with positive leading coefficient, all roots lie in the
    open left half plane iff every returned entry is positive. Entries are
    rational, smooth functions of the coefficients away from zero, which is
    what a gradient-based optimiser needs.
    """
    n = len(p) - 1
    row_a = list(p[0::2])
    row_b = list(p[1::2])
    col = [row_a[0]]
    for _ in range(n):
        if not row_b:
            break
        col.append(row_b[0])
        new = []
        for j in range(len(row_a) - 1):
            b_next = row_b[j + 1] if j + 1 < len(row_b) else 0.0
            new.append(row_a[j + 1] - row_a[0] * b_next / row_b[0])
        row_a, row_b = row_b, new
    return col


@dataclass(frozen=True)
class Rational:
    """A ratio ``num(s) / den(s)`` of any-scalar polynomials.

    Arithmetic never cancels common factors: the degrees are structural, so
    that the same formula has the same shape for every number type.
    """

    num: tuple
    den: tuple

    def __post_init__(self):
        if len(self.num) == 0 or len(self.den) == 0:
            raise ValueError(f"Rational needs at least one numerator and one denominator coefficient, "
                             f"got num = {self.num!r}, den = {self.den!r}")
        # plain numbers can be checked here; numpy batches and CasADi symbols are checked where evaluated
        if all(isinstance(c, (int, float, np.number)) for c in self.den) and not any(self.den):
            raise ValueError(f"Rational denominator den = {self.den!r} is identically zero; give a non-zero "
                             "coefficient")

    @classmethod
    def of(cls, num: Sequence[Any], den: Sequence[Any]) -> Rational:
        """A rational function from coefficient sequences (highest power first)."""
        return cls(tuple(num), tuple(den))

    @classmethod
    def from_tf(cls, sys: Any) -> Rational:
        """A rational function from a SISO, continuous-time python-control system.

        Parameters
        ----------
        sys : control.TransferFunction or control.StateSpace
            One input, one output, ``dt = 0`` (continuous time).

        Returns
        -------
        Rational
            Plain float coefficients, highest power first, as python-control
            stores them (no cancellation, no normalisation).

        Raises
        ------
        ValueError
            For a MIMO or discrete-time system, or anything that is not a
            python-control LTI system.
        """
        import control

        if isinstance(sys, control.StateSpace):
            sys = control.ss2tf(sys)
        if not isinstance(sys, control.TransferFunction):
            raise ValueError(
                f"expected a control.TransferFunction or control.StateSpace, got {type(sys).__name__}; "
                "build one with control.tf(num, den)"
            )
        if (sys.ninputs, sys.noutputs) != (1, 1):
            raise ValueError(
                f"the system has {sys.ninputs} inputs and {sys.noutputs} outputs; pass one SISO channel, "
                "e.g. sys[0, 0]"
            )
        if sys.dt not in (0, None):
            raise ValueError(f"the system is discrete-time (dt = {sys.dt}); pmbc needs continuous time "
                             "(convert with control.d2c or give the continuous model)")
        num = np.atleast_1d(np.asarray(sys.num[0][0], float))
        den = np.atleast_1d(np.asarray(sys.den[0][0], float))
        return cls(tuple(float(c) for c in num), tuple(float(c) for c in den))

    def to_control(self, index: int | None = None):
        """This function as a ``control.TransferFunction``.

        Parameters
        ----------
        index : int, optional
            Sample to take when the coefficients are batched (one per
            Monte-Carlo sample); ``None`` for a scalar function.

        Returns
        -------
        control.TransferFunction
        """
        return to_tf(self.num, self.den, index)

    def __call__(self, s: Any) -> Any:
        """Value at complex ``s`` (numpy; batched coefficients broadcast against ``s``).

        ``G(2j * np.pi * f_hz)`` is the frequency response at ``f_hz``; see
        :meth:`at_jw` for ``s = j w`` in rad/s.
        """
        s = np.asarray(s, dtype=complex)
        return peval(self.num, s) / peval(self.den, s)

    def __mul__(self, other: Rational) -> Rational:
        """Product (series connection); no common factor is cancelled."""
        return Rational.of(pmul(self.num, other.num), pmul(self.den, other.den))

    def __add__(self, other: Rational) -> Rational:
        """Sum (parallel connection) over the product of the denominators."""
        return Rational.of(
            padd(pmul(self.num, other.den), pmul(other.num, self.den)),
            pmul(self.den, other.den),
        )

    def __sub__(self, other: Rational) -> Rational:
        """Difference ``self - other``."""
        return self + other.scaled(-1.0)

    def scaled(self, c: Any) -> Rational:
        """The function times the (any-scalar) gain ``c``."""
        return Rational.of(pscale(self.num, c), self.den)

    def eval_jw(self, w: Any) -> tuple[Any, Any, Any, Any]:
        """``(num_re, num_im, den_re, den_im)`` at ``s = j w``."""
        nr, ni = peval_jw(self.num, w)
        dr, di = peval_jw(self.den, w)
        return nr, ni, dr, di

    def at_jw(self, w: Any) -> Any:
        """Complex value at ``s = j w`` (numpy; batched coefficients broadcast against ``w``)."""
        nr, ni, dr, di = self.eval_jw(w)
        return (nr + 1j * ni) / (dr + 1j * di)

    def abs2_jw(self, w: Any) -> Any:
        """``|num(jw)/den(jw)|**2`` in real arithmetic."""
        nr, ni, dr, di = self.eval_jw(w)
        return (nr * nr + ni * ni) / (dr * dr + di * di)

    def stacked(self, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Numerator and denominator as numpy arrays ``(..., deg + 1)``."""
        return stack(self.num, n), stack(self.den, n)


# --------------------------------------------------------------------------
# numpy-only batch helpers
# --------------------------------------------------------------------------


def stack(p: Sequence[Any], n: int | None = None) -> np.ndarray:
    """Stack a coefficient list into an array of shape ``(n, deg + 1)``.

    Scalars are broadcast against per-sample arrays; with every coefficient a
    scalar and ``n`` None, the result has shape ``(deg + 1,)``.
    """
    cols = [np.asarray(a, dtype=float) for a in p]
    shapes = [c.shape for c in cols]
    if n is None:
        sizes = {c.size for c in cols if c.ndim == 1}
        if len(sizes) > 1:
            raise ValueError(f"coefficients have inconsistent batch sizes {sorted(sizes)}")
        n = sizes.pop() if sizes else None
    if n is None:
        return np.array([float(c) for c in cols])
    out = np.empty((n, len(cols)))
    for j, c in enumerate(cols):
        if c.ndim not in (0, 1) or (c.ndim == 1 and c.size != n):
            raise ValueError(f"coefficient {j} has shape {shapes[j]}, expected () or ({n},)")
        out[:, j] = c
    return out


def polyval_rows(C: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Evaluate row-wise polynomials ``C (n, d+1)`` at points ``x (n, m)`` (Horner, in place)."""
    C = np.asarray(C)
    x = np.asarray(x)
    shape = np.broadcast_shapes(C.shape[:-1] + (1,), x.shape)
    acc = np.empty(shape, dtype=np.result_type(C, x))
    acc[...] = C[..., 0, None]
    for j in range(1, C.shape[-1]):
        acc *= x
        acc += C[..., j, None]
    return acc


def polyval_rows_d2(C: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Row-wise polynomials ``C (n, d+1)`` and their first two derivatives at ``x (n, m)``.

    Horner's scheme carried to the derivatives, in the order the kernels of
    :mod:`model.kernels_loop` use. Returns ``(p, dp, d2p)``, each of the broadcast shape.
    """
    C, x = np.asarray(C, dtype=float), np.asarray(x)
    p = np.broadcast_to(C[:, :1], np.broadcast_shapes(C.shape[:1] + (1,), x.shape)).copy()
    d1, d2 = np.zeros(p.shape), np.zeros(p.shape)
    for j in range(1, C.shape[1]):
        d2 = d2 * x + 2.0 * d1
        d1 = d1 * x + p
        p = p * x + C[:, j:j + 1]
    return p, d1, d2


def roots_rows(C: np.ndarray, polish: int = 2) -> np.ndarray:
    """Roots of every row of ``C (n, d+1)`` as a complex array ``(n, d)``.

    Eigenvalues of the batched companion matrices (what ``numpy.roots`` does
    for one polynomial), followed by ``polish`` Newton steps on the original
    coefficients. With the compiled kernels on, rows are first solved by
    :func:`model.kernels_roots.aberth_rows` (Aberth iteration, the same polish,
    a verified inclusion radius of at most ``kernels_roots.RTOL`` relative per
    root); only the rows it cannot verify go to the eigenvalues. Within a row
    the roots are in no set order (the two paths order them differently).

    Rows may have fewer roots than columns suggest: leading zero
    coefficients are trimmed row by row (a degree drop, e.g. a cancelled
    leading coefficient of ``|N|^2 - |D|^2`` when ``|L(inf)| = 1``), the
    row's own roots come first and the lost positions are ``nan`` (roots gone
    to infinity). Rows are grouped by effective degree, so the work stays
    batched. A row that is all zeros, or holds a non-finite coefficient, has
    only ``nan`` roots.

    Parameters
    ----------
    C : ndarray (n, d + 1) or (d + 1,)
        Coefficients, highest power first.
    polish : int
        Newton steps per root; a step is kept only where it lowers the residual.

    Returns
    -------
    ndarray (n, d), complex
    """
    C = np.atleast_2d(np.asarray(C, dtype=float))
    n, d1 = C.shape
    d = d1 - 1
    r = np.full((n, max(d, 0)), np.nan, dtype=complex)
    if d < 1:
        return r
    finite = np.all(np.isfinite(C), axis=1)
    nz = (C != 0) & finite[:, None]
    first = np.where(nz.any(axis=1), np.argmax(nz, axis=1), d1)
    deg = d - first  # effective degree; -1 for an all-zero row
    scale = np.max(np.abs(np.where(finite[:, None], C, 0.0)), axis=1, keepdims=True)
    scale[scale == 0] = 1.0
    Cs = C / scale
    todo = deg >= 1
    if kernels.ENABLED and np.all(deg == d):  # the usual batch, one degree: verified rows as they are
        r, ok = kernels_roots.aberth_rows(Cs, polish)
        todo = ~ok  # the others as below (Aberth fails on them again, LAPACK solves them)
    for k in np.unique(deg[todo]):
        idx = np.flatnonzero((deg == k) & todo)
        B = Cs[idx, d - k:]  # trimmed rows, leading coefficient nonzero
        if kernels.ENABLED:
            # verified Aberth roots; the rows it cannot verify take the LAPACK path below
            z, ok = kernels_roots.aberth_rows(B, polish)
            r[idx[ok], :k] = z[ok]
            idx, B = idx[~ok], B[~ok]
            if idx.size == 0:
                continue
        comp = np.zeros((idx.size, k, k))
        comp[:, 0, :] = -B[:, 1:] / B[:, :1]
        if k > 1:
            j = np.arange(k - 1)
            comp[:, j + 1, j] = 1.0
        with np.errstate(all="ignore"):
            z = np.linalg.eigvals(comp).astype(complex)
            if kernels.ENABLED:
                r[idx, :k] = kernels_loop.polish_roots(B, z, polish)
                continue
            dB = B[:, :-1] * np.arange(k, 0, -1)
            for _ in range(polish):
                pv = polyval_rows(B, z)
                dv = polyval_rows(dB, z)
                step = np.where(dv != 0, pv / np.where(dv != 0, dv, 1.0), 0.0)
                # a Newton step is kept only where it improves the residual
                z_new = z - step
                better = np.abs(polyval_rows(B, z_new)) < np.abs(pv)
                z = np.where(better & np.isfinite(z_new), z_new, z)
        r[idx, :k] = z
    return r


def to_tf(num: Sequence[Any], den: Sequence[Any], index: int | None = None):
    """Convert (one sample of) a rational function to ``control.TransferFunction``.

    Parameters
    ----------
    num, den : coefficient lists, highest power first
    index : int, optional
        Sample to take when the coefficients are batched.
    """
    import control

    def pick(p):
        a = stack(p)
        if a.ndim == 2:
            if index is None:
                raise ValueError(
                    f"the polynomial is batched over {a.shape[0]} samples; pass index= to pick one"
                )
            a = a[index]
        return a

    return control.TransferFunction(pick(num), pick(den))


def _is_control_lti(x: Any) -> bool:
    """A python-control LTI system (checked without importing control for pmbc's own types)."""
    if not type(x).__module__.startswith("control"):
        return False
    import control

    return isinstance(x, control.LTI)


def as_rational(x: Any) -> Any:
    """A python-control system converted with :meth:`Rational.from_tf`; anything else unchanged.

    The conversion at the edges: entry points that expect a controller call
    this first, so that ``control.tf(...)`` works wherever a :class:`Rational` does.

    Parameters
    ----------
    x : control.TransferFunction, control.StateSpace or any object

    Returns
    -------
    Rational or x
    """
    return Rational.from_tf(x) if _is_control_lti(x) else x
