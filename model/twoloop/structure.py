"""Outer-controller families and the polynomials of the two-loop structure (see :mod:`pmbc.model.twoloop`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .._checks import check_choice, check_real, json_safe
from ..poly import Rational, padd, pmul, pscale, stack


#: Outer-controller families: ``none`` (C = 0), ``integral`` ``k_i/s`` and ``pi``
#: ``(k_p s + k_i) w_r / (s (s + w_r))`` (PI with a first-order roll-off at ``w_r`` rad/s).
FAMILIES = ("none", "integral", "pi")
#: Parameters of each family.
FAMILY_PARAMS = {"none": (), "integral": ("k_i",), "pi": ("k_i", "k_p", "rolloff_rad_s")}


def outer_polys(family: str, k_i: Any = 0.0, k_p: Any = 0.0, rolloff_rad_s: Any = 1.0) -> tuple[list, list]:
    """Numerator and denominator of ``C(s)`` for a family, over any scalar.

    ``none``: ``0/1``; ``integral``: ``k_i/s``; ``pi``:
    ``(k_p s + k_i) w_r / (s^2 + w_r s)``.

    Parameters
    ----------
    family : str
        One of :data:`FAMILIES`.
    k_i : scalar
        Integral gain (charge per unit of tip error per second); unused by ``none``.
    k_p : scalar
        Proportional gain; used by ``pi`` only.
    rolloff_rad_s : scalar
        Roll-off frequency ``w_r`` (rad/s) of ``pi``.

    Returns
    -------
    Nc, Dc : list
        Coefficients of ``C(s) = Nc/Dc``, highest power first.

    Raises
    ------
    ValueError
        ``family`` is not one of :data:`FAMILIES`.
    """
    check_choice("family", family, FAMILIES)
    if family == "none":
        return [0.0], [1.0]
    if family == "integral":
        return [k_i], [1.0, 0.0]
    return [k_p * rolloff_rad_s, k_i * rolloff_rad_s], [1.0, rolloff_rad_s, 0.0]


@dataclass(frozen=True)
class OuterLoop:
    """The tracking controller ``C(s)`` on the tip error ``f_d - d``.

    Parameters
    ----------
    family : {"none", "integral", "pi"}
        See :data:`FAMILIES`.
    k_i : float
        Integral gain (charge per unit tip error per second), > 0 for
        ``integral`` and ``pi``.
    k_p : float
        Proportional gain (``pi`` only), >= 0.
    rolloff_rad_s : float
        Roll-off pole ``w_r`` (``pi`` only), > 0 and above the PI corner
        ``k_i / k_p`` (where the integrator hands over to the proportional
        part), else the "PI" is an integrator with a lag.
    """

    family: str = "integral"
    k_i: float = 0.0
    k_p: float = 0.0
    rolloff_rad_s: float = 1.0

    def __post_init__(self):
        check_choice("family", self.family, FAMILIES)
        s = object.__setattr__
        if self.family == "none":
            for name in ("k_i", "k_p"):
                if getattr(self, name) != 0.0:
                    raise ValueError(f"{name} = {getattr(self, name)!r} is not allowed for family 'none' (C = 0); "
                                     "use family 'integral' or 'pi'")
            return
        s(self, "k_i", check_real("k_i", self.k_i, lo=0.0))
        if self.family == "integral":
            if self.k_p != 0.0:
                raise ValueError(f"k_p = {self.k_p!r} is not allowed for family 'integral'; use family 'pi'")
            return
        s(self, "k_p", check_real("k_p", self.k_p, lo=0.0, lo_open=False))
        s(self, "rolloff_rad_s", check_real("rolloff_rad_s", self.rolloff_rad_s, lo=0.0))
        if self.k_p > 0 and self.rolloff_rad_s <= self.k_i / self.k_p:
            raise ValueError(
                f"rolloff_rad_s = {self.rolloff_rad_s!r} is not allowed; it must be above the PI corner "
                f"k_i/k_p = {self.k_i / self.k_p:.6g} rad/s (a roll-off below the integrator's corner)")

    @property
    def params(self) -> dict:
        """The family's parameters by name."""
        return {n: getattr(self, n) for n in FAMILY_PARAMS[self.family]}

    @property
    def rational(self) -> Rational:
        """``C(s)`` with float coefficients."""
        return Rational.of(*outer_polys(self.family, self.k_i, self.k_p, self.rolloff_rad_s))

    def to_dict(self) -> dict:
        """JSON-safe ``{family, params, num, den}`` (``C(s)`` coefficients, highest power first)."""
        C = self.rational
        return json_safe({"family": self.family, "params": self.params, "num": list(C.num), "den": list(C.den)})


def two_loop_polys(D, Nv, Nd, NK, DK, Nc, Dc, sign) -> dict[str, list]:
    """Every polynomial of the two-loop structure (notes of :mod:`pmbc.model.twoloop`), over any scalar.

    Coefficient lists are highest power first; entries may be floats,
    numpy batches or CasADi symbols (only ``+ - *`` is used).

    Parameters
    ----------
    D, Nv, Nd : list
        Tube: common denominator and the numerators of ``G_v = Nv/D`` (v2)
        and ``G_d = Nd/D`` (tip displacement).
    NK, DK : list
        Inner (PMBC damping) controller ``K = NK/DK``.
    Nc, Dc : list
        Outer (tracking) controller ``C = Nc/Dc`` (:func:`outer_polys`).
    sign : int
        Feedback sign of the inner loop, ``q = u + sign K v2`` (+1 or -1).

    Returns
    -------
    dict of list
        ``char_i``, ``char``, ``d_ff`` (``u -> d`` numerator), ``d_c``
        (``f_d -> d`` through ``C``), ``q_ff``, ``q_c``, ``noise_v_q``,
        ``noise_d_q``, ``L_outer`` / ``L_outer_den`` and ``L_inner`` /
        ``L_inner_den``; every numerator is over ``char``.
    """
    sg = float(sign)
    NdDK = pmul(Nd, DK)
    DDK = pmul(D, DK)
    char_i = padd(DDK, pscale(pmul(Nv, NK), -sg))
    char = padd(pmul(Dc, char_i), pmul(Nc, NdDK))
    return {
        "char_i": char_i,
        "char": char,
        "d_ff": pmul(NdDK, Dc),
        "d_c": pmul(NdDK, Nc),
        "q_ff": pmul(DDK, Dc),
        "q_c": pmul(DDK, Nc),
        "noise_v_q": pscale(pmul(pmul(NK, D), Dc), sg),
        "noise_d_q": pscale(pmul(DDK, Nc), -1.0),
        "L_outer": pmul(Nc, NdDK),
        "L_outer_den": pmul(Dc, char_i),
        "L_inner": pscale(pmul(pmul(NK, Nv), Dc), -sg),
        "L_inner_den": pmul(DK, padd(pmul(D, Dc), pmul(Nc, Nd))),
    }


def _cols(C: np.ndarray) -> list:
    return [C[:, j] for j in range(C.shape[1])]


def _rows(p, n: int) -> np.ndarray:
    return np.atleast_2d(stack(p, n))


def _jw(C: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Rows of ``C`` at ``s = j w``, ``(n, m)`` (powers table, two real products)."""
    d = C.shape[1] - 1
    V = (1j * w[None, :]) ** np.arange(d, -1, -1)[:, None]
    return C @ V.real + 1j * (C @ V.imag)


def _pad_same(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w = max(A.shape[1], B.shape[1])
    pa = np.zeros((A.shape[0], w))
    pb = np.zeros((B.shape[0], w))
    pa[:, w - A.shape[1]:] = A
    pb[:, w - B.shape[1]:] = B
    return pa, pb

