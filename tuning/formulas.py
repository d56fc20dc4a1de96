"""Closed-loop quantities of the tuning problem, written once over any scalar.

Every function here uses only the model core's formulas
(:func:`model.controller_chain`, :func:`model.tube_tf`, the loop of
:func:`model.loop.loop_polys`) and its any-scalar polynomial algebra
(:mod:`model.poly`), so that the same lines serve

- the CasADi NLP (coefficients are ``SX`` expressions in the scaled knobs),
- the numpy path (coefficients are arrays, broadcast over many designs and
  many tubes at once: the start-point screen, the finite-difference and
  1e-12 cross-checks of the tests, and the differential-evolution baseline
  of ``benchmarks/bench_tuning.py``).

Scaling (why IPOPT's "success" can be trusted):

- the knobs enter as ``u = (ln g, ln r_c/r, ln alpha)``;
- frequency is normalised by the resonance ``w_0`` of the nominal tube
  (``s = w_0 z``), and every polynomial is divided by ``w_0^n`` (``n`` the
  degree of the characteristic polynomial), which makes the characteristic
  polynomial monic with O(1) coefficients in ``z``;
- magnitude constraints are logarithms of ratios of ``|.|^2`` (never
  square roots, never raw magnitudes of 1e-10 or 1e+10).

With ``G_v = Nv/D``, ``G_d = Nd/D``, ``K = NK/DK`` and the loop
``q = r + sign K v2``, every polynomial comes from the model core's one
loop formula (:func:`model.loop.loop_polys`, also behind :class:`model.ClosedLoop`)::

    A = D DK,  B = sign Nv NK,  char = A - B,  L = -B/A
    S = A / char,  T_d = Nd DK / char,  K S = NK D / char

Stability and the margins become Hurwitz conditions on real polynomials
(smooth in the knobs, no frequency grid):

- decay rate sigma: every root of ``char`` lies left of ``-sigma``;
- gain margin >= GM: ``A - k B`` is Hurwitz for every ``k`` in
  ``[1/GM, GM]`` (a crossing of the Nyquist curve through ``-1/k`` puts a
  closed-loop pole on the imaginary axis);
- phase margin >= PM: the complex polynomial ``A - e^{j theta} B`` (the loop
  with a phase lag ``theta``) has every root in the left half plane for every
  ``theta`` in ``(0, PM]``;
- damping ratio >= sin(phi): every root of ``char`` lies in the sector
  ``|arg(-z)| < pi/2 - phi``.

The gain family is imposed by Routh-Hurwitz (all entries of the Routh column
positive, :func:`model.poly.routh_column`): smooth, and at a boundary only
the second-to-last entry vanishes. That stops being true when two root pairs
reach the boundary together: by Orlando's formula that entry then vanishes to
second order, and IPOPT stalls. Max-min optima sit exactly there often enough
to matter: two gain crossovers at the phase-margin bound, two pole pairs at
the decay-rate bound or at the least damping ratio. For those the polynomial
is written by its factors, extra variables of the NLP tied to it by equality
constraints, so that each root (pair) gets its own smooth inequality or bound:

- the characteristic polynomial by real quadratics ``z^2 + b z + c`` (and a
  linear factor for odd degree), :func:`factor_residual`, with
  :func:`decay_terms` and :func:`sector_terms`;
- the phase family by its ``n`` complex roots ``r_k`` (Re ``r_k <= 0``),
  :func:`complex_factor_residual`: as a real polynomial it would have each
  root of ``A`` twice wherever ``|L|`` is small, and a factorisation with
  near-double roots is ill-conditioned.

The Routh test also screens the starting points (:meth:`tuning.nlp.Problem.screen`).

The interval conditions are imposed on a few points of ``k`` and ``theta``
and verified exactly afterwards with the model core's crossovers (exchange
method, :mod:`tuning.optimise`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from pmbc import model
from pmbc.model.loop import loop_polys as _model_loop
from pmbc.model.poly import peval_jw, pmul, pscale, pscale_s, psub, routh_column

__all__ = [
    "knobs",
    "controller_polys",
    "ZLoop",
    "loop_polys",
    "frequency_terms",
    "hf_gain_term",
    "gain_routh",
    "gain_poly",
    "phase_poly",
    "factor_product",
    "factor_residual",
    "complex_factor_residual",
    "decay_terms",
    "sector_terms",
]


def _symbolic(x: Any) -> bool:
    return isinstance(x, (ca.SX, ca.MX, ca.DM))


def _exp(x):
    return ca.exp(x) if _symbolic(x) else np.exp(x)


def _log(x):
    return ca.log(x) if _symbolic(x) else np.log(x)


def _cos(x):
    return ca.cos(x) if _symbolic(x) else np.cos(x)


def _sin(x):
    return ca.sin(x) if _symbolic(x) else np.sin(x)


def knobs(u: Sequence[Any]) -> tuple[Any, Any, Any]:
    """``(g, r_c/r, alpha)`` from the scaled variables ``u = (ln g, ln r_c/r, ln alpha)``."""
    return _exp(u[0]), _exp(u[1]), _exp(u[2])


def controller_polys(u: Sequence[Any], nominal: model.PhysicalParams, c_t: float) -> tuple[list, list]:
    """Numerator and denominator of ``K(s)``, eq. (10), in the scaled knobs ``u``.

    ``nominal`` is the designer's model (Table 2): the controller is always
    built from it, whatever tube it then acts on.

    Parameters
    ----------
    u : sequence
        ``(ln g, ln r_c/r, ln alpha)``, numbers or CasADi symbols.
    nominal : model.PhysicalParams
        The designer's model (scalar parameters).
    c_t : float
        The tube capacitance of eq. (10) (F).

    Returns
    -------
    tuple of list
        ``(NK, DK)``: coefficient lists of ``K(s)``, highest power first.
    """
    g, rcr, alpha = knobs(u)
    K = model.controller_chain(nominal.k, nominal.k0, nominal.m, nominal.r, g, rcr, alpha, c_t)["K"]
    return list(K.num), list(K.den)


class ZLoop(NamedTuple):
    """The tuner's loop polynomials in ``z = s / w0``, each divided by ``w0**n`` (``n = deg A``)."""

    A: list
    B: list
    char: list
    Td: list
    KS: list


def loop_polys(NK: Sequence[Any], DK: Sequence[Any], D: Sequence[Any], Nv: Sequence[Any],
               Nd: Sequence[Any], sign: float, w0: float) -> ZLoop:
    """``A, B, char, Td, KS`` (see module notes) as polynomials in ``z = s / w0``.

    All are taken from :func:`model.loop.loop_polys` and divided by
    ``w0**n`` with ``n = deg A``: ratios of them are unchanged and
    ``char = A - B`` is monic with O(1) coefficients.

    Parameters
    ----------
    NK, DK : sequence
        Controller numerator and denominator (:func:`controller_polys`).
    D, Nv, Nd : sequence
        The tube's common denominator and its sensor-voltage and
        displacement numerators (:func:`model.tube_tf`).
    sign : float
        Feedback sign of the loop (+1 or -1, eq. 11).
    w0 : float
        Frequency scale (rad/s).

    Returns
    -------
    ZLoop
        The five polynomials in ``z``, highest power first.
    """
    lp = _model_loop(D, Nv, Nd, NK, DK, float(sign))
    n = len(lp.A) - 1
    scale = 1.0 / float(w0) ** n

    def z_poly(p):
        return pscale(pscale_s(p, float(w0)), scale)

    return ZLoop(z_poly(lp.A), z_poly(lp.B), z_poly(lp.char), z_poly(lp.ratio("d")[0]), z_poly(lp.ratio("KS")[0]))


def _abs2(p: Sequence[Any], z: Any) -> Any:
    re, im = peval_jw(p, z)
    return re * re + im * im


def frequency_terms(char, A, Td, KS, z) -> tuple[Any, Any, Any]:
    """``ln|T_d|^2, ln|S|^2, ln|K S|^2`` at ``s = j w0 z`` (ratio forms over ``char``).

    Parameters
    ----------
    char, A, Td, KS : sequence
        Coefficients (in ``z``) of the characteristic polynomial, the loop's
        ``A`` and the numerators of ``T_d`` and ``K S`` (:func:`loop_polys`).
    z : scalar or array
        Normalised frequency ``w / w0``.

    Returns
    -------
    tuple
        ``(ln|T_d|^2, ln|S|^2, ln|K S|^2)``, each shaped like ``z`` (broadcast).
    """
    Q = _abs2(char, z)
    return _log(_abs2(Td, z) / Q), _log(_abs2(A, z) / Q), _log(_abs2(KS, z) / Q)


def hf_gain_term(NK: Sequence[Any], DK: Sequence[Any], w: float) -> Any:
    """``ln|K(j w)|^2`` (roll-off of the controller at ``w`` rad/s).

    Parameters
    ----------
    NK, DK : sequence
        Numerator and denominator coefficients of ``K(s)`` (:func:`controller_polys`).
    w : float
        Frequency (rad/s).

    Returns
    -------
    scalar
        ``ln |NK(j w)|^2 - ln |DK(j w)|^2``.
    """
    return _log(_abs2(NK, float(w)) / _abs2(DK, float(w)))


def gain_routh(A, B, k) -> list:
    """Routh column of ``A - k B`` without its leading 1: the loop with its gain multiplied by ``k``."""
    return routh_column(gain_poly(A, B, k))[1:]


def gain_poly(A, B, k) -> list:
    """``A - k B``: the characteristic polynomial with the loop gain multiplied by ``k``."""
    return psub(A, pscale(B, k))


def phase_poly(A, B, theta) -> tuple[list, list]:
    """Real and imaginary coefficients of ``A - e^{j theta} B``: the loop with a phase lag ``theta``.

    Its roots, with those of the conjugate polynomial (``-theta``), are the
    roots of the real ``A^2 - 2 cos(theta) A B + B^2``; a root at ``j w`` (or
    ``-j w``) is a gain crossover with a phase margin of ``theta`` (or
    ``-theta``). Writing it by its ``n`` complex roots keeps them apart: the
    real product has each root of ``A`` twice wherever ``|L|`` is small.
    """
    c, s = _cos(theta), _sin(theta)
    n = len(A)
    Bp = [0.0] * (n - len(B)) + list(B)
    return [a - c * b for a, b in zip(A, Bp)], [-s * b for b in Bp]


def complex_factor_residual(pre: Sequence[Any], pim: Sequence[Any], v: Sequence[Any]) -> list:
    """``p - prod_k (z - r_k)`` for a monic complex ``p = pre + j pim`` and roots ``r_k = v[2k] + j v[2k+1]``.

    Returns the real parts, then the imaginary parts, of the coefficients
    below the leading one (``2n`` values, zero at a factorisation).
    """
    n = len(pre) - 1
    re: list = [1.0]
    im: list = [0.0]
    for k in range(n):
        x, y = v[2 * k], v[2 * k + 1]
        re_next = re + [0.0]
        im_next = im + [0.0]
        for i in range(1, len(re_next)):
            re_next[i] = re_next[i] - (x * re[i - 1] - y * im[i - 1])
            im_next[i] = im_next[i] - (x * im[i - 1] + y * re[i - 1])
        re, im = re_next, im_next
    return [a - b for a, b in zip(pre[1:], re[1:])] + [a - b for a, b in zip(pim[1:], im[1:])]


def factor_product(y: Sequence[Any], n: int) -> list:
    """Monic degree-``n`` polynomial ``prod_i (z^2 + b_i z + c_i) [* (z + r)]``.

    ``y = (b_1, c_1, b_2, c_2, ..., [r])``: ``n // 2`` quadratics and, for odd
    ``n``, one linear factor. With real coefficients, the product is Hurwitz
    iff every ``b_i, c_i`` (and ``r``) is positive, one condition per root
    pair: unlike a Routh column, nothing degenerates when several pairs reach
    the boundary at once.
    """
    p: list = [1.0]
    for i in range(n // 2):
        p = pmul(p, [1.0, y[2 * i], y[2 * i + 1]])
    if n % 2:
        p = pmul(p, [1.0, y[n - 1]])
    return p


def factor_residual(p: Sequence[Any], y: Sequence[Any]) -> list:
    """``p - prod(factors(y))`` without the leading coefficient (``p`` monic): zero at a factorisation."""
    return psub(p, factor_product(y, len(p) - 1))[1:]


def decay_terms(y: Sequence[Any], sigma: Any, n: int) -> list:
    """Factor conditions for roots left of ``-sigma``, each ``>= 0``.

    ``(z - sigma)^2 + b (z - sigma) + c`` is Hurwitz iff ``b - 2 sigma > 0`` and
    ``c - sigma b + sigma^2 > 0``; the linear factor needs ``r - sigma > 0``.

    Parameters
    ----------
    y : sequence
        Factor coefficients ``(b_1, c_1, ..., [r])`` of the characteristic polynomial.
    sigma : scalar
        Required decay rate in ``z`` units (``sigma / w0``).
    n : int
        Degree of the characteristic polynomial.

    Returns
    -------
    list
        One condition per factor coefficient (``2 (n // 2) + n % 2`` of them), each ``>= 0``.
    """
    out = []
    for i in range(n // 2):
        b, c = y[2 * i], y[2 * i + 1]
        out += [b - 2.0 * sigma, c - sigma * b + sigma * sigma]
    if n % 2:
        out.append(y[n - 1] - sigma)
    return out


def sector_terms(y, phi, n: int) -> list:
    """``b_i^2 - 4 sin(phi)^2 c_i`` per quadratic factor: ``>= 0`` (with ``b_i, c_i >= 0``) iff
    both its roots have a damping ratio of at least ``sin(phi)``.

    A real pair (``b^2 >= 4c``) meets it for any ``phi``; a linear factor
    ``z + r`` with ``r >= 0`` has damping ratio 1.
    """
    s2 = _sin(phi) * _sin(phi)
    return [y[2 * i] * y[2 * i] - 4.0 * s2 * y[2 * i + 1] for i in range(n // 2)]
