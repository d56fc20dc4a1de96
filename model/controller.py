"""The PMBC controller chain, eqs. (6)-(10).

Shunt (eq. 6). The shunt has the bending mode's components with ``r``
replaced by ``r_c`` and a coupling gain ``g``, i.e. ``g^2`` times the
bending-mode impedance of eq. (1) with ``r -> r_c``::

    N(s) = g^2 k (m s + r_c) / (m s^2 + r_c s + k)
         = g^2 k (s + r_c/m) / (s^2 + (r_c/m) s + k/m).

The paper prints the numerator as ``k m s + r_c``; that form puts the zero at
``-r_c/(k m)`` (about -2.3e4 rad/s for Table 2) instead of the ``-1848`` of
eq. (8). Only the form above reproduces eq. (8); see
:func:`shunt_as_printed`.

Scaling by the tube capacitance. Eqs. (8)-(10) are consistent with each other
only if the shunt is divided by ``c_t`` *before* the augmentation of eq. (7):
the printed denominator ``s^3 + 1858 s^2 + 3.025e7 s + 2.285e9`` contains
``k0 g^2 k / c_t``. pmbc follows the paper's numbers: ``N_c = N / c_t``, then
``N_a = (s + alpha) N_c / ((s + alpha) + k0 N_c)`` (eq. 7), then
``N_q = N_a / s`` (eq. 9, exact) or, dropping the factor ``(s + alpha)/s``
which is close to 1 near resonance, ``K = N_c / (1 + k0 N_c/(s + alpha))`` --
exactly eq. (10).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ._checks import check_bool, check_real, json_safe
from .params import PhysicalParams
from .poly import Rational, padd, pmul, pscale

__all__ = [
    "Design",
    "PAPER_DESIGN",
    "shunt",
    "shunt_as_printed",
    "augment",
    "controller",
    "controller_chain",
]


@dataclass(frozen=True)
class Design:
    """The designer's knobs of the PMBC controller.

    Parameters
    ----------
    g : float
        Shunt coupling gain (``TF:g`` of Fig. 6), > 0.
    r_c_over_r : float
        Shunt damping ``r_c`` as a multiple of the tube's ``r``, > 0.
    alpha : float
        The designer's augmentation pole of eq. (7) in rad/s, > 0 (distinct
        from the tube's true piston pole).
    c_t : float
        Nominal tube capacitance in F, > 0 (10 nF in the paper).
    integrator : bool
        Keep the integrator of the exact charge controller of eq. (9);
        False (default) is the paper's approximation, eq. (10).
    """

    g: float
    r_c_over_r: float
    alpha: float
    c_t: float = 10e-9
    integrator: bool = False

    def __post_init__(self):
        object.__setattr__(self, "g", check_real("g", self.g, lo=0.0))
        object.__setattr__(self, "r_c_over_r", check_real("r_c_over_r", self.r_c_over_r, lo=0.0))
        object.__setattr__(self, "alpha", check_real("alpha", self.alpha, lo=0.0))
        object.__setattr__(self, "c_t", check_real("c_t", self.c_t, lo=0.0))
        object.__setattr__(self, "integrator", check_bool("integrator", self.integrator))

    def to_dict(self) -> dict:
        """JSON-safe dict of the knobs (``alpha`` in rad/s, ``c_t`` in F)."""
        return json_safe({"g": self.g, "r_c_over_r": self.r_c_over_r, "alpha": self.alpha,
                          "c_t": self.c_t, "integrator": self.integrator})


#: The paper's hand-tuned design (section 5): g = 1.6, r_c = 40 r, alpha = 10, c_t = 10 nF.
PAPER_DESIGN = Design(g=1.6, r_c_over_r=40.0, alpha=10.0, c_t=10e-9)


def shunt(k: Any, m: Any, r_c: Any, g: Any) -> Rational:
    """Eq. (6), corrected: ``N(s) = g^2 k (s + r_c/m) / (s^2 + (r_c/m) s + k/m)``."""
    gk = g * g * k
    return Rational.of([gk, gk * r_c / m], [1.0, r_c / m, k / m])


def shunt_as_printed(k: Any, m: Any, r_c: Any, g: Any) -> Rational:
    """Eq. (6) exactly as printed: ``g^2 (k m s + r_c) / (k + m s^2 + r_c s)``.

    Kept only to document the erratum; its zero is at ``-r_c / (k m)``.
    """
    return Rational.of([g * g * k * m, g * g * r_c], [m, r_c, k])


def augment(N: Rational, k0: Any, alpha: Any) -> Rational:
    """Eq. (7): ``N_a = (s + alpha) N / ((s + alpha) + k0 N)``."""
    sa = [1.0, alpha]
    return Rational.of(pmul(sa, N.num), padd(pmul(sa, N.den), pscale(N.num, k0)))


def controller_chain(k: Any, k0: Any, m: Any, r: Any, g: Any, r_c_over_r: Any,
                     alpha: Any, c_t: Any) -> dict[str, Rational]:
    """Every stage of the chain, eqs. (6)-(10), as any-scalar rationals.

    Parameters
    ----------
    k, k0, m, r : any scalar
        The designer's model of the tube (Table 2).
    g, r_c_over_r : any scalar
        Shunt coupling gain and shunt damping ``r_c / r`` (eq. 6).
    alpha : any scalar
        The designer's augmentation pole of eq. (7), rad/s.
    c_t : any scalar
        Tube capacitance, F (the ``1/c_t`` scaling of eqs. 8-10).

    Returns
    -------
    dict of str to Rational
        ``N`` (eq. 6), ``N_a`` (eq. 7 without the c_t scaling, the form
        eq. (8) claims), ``N_a_scaled`` (eq. 7 applied to ``N / c_t``: the
        denominator printed in eqs. 8-10), ``N_q`` (exact, ``N_a_scaled / s``)
        and ``K`` (eq. 10).
    """
    N = shunt(k, m, r_c_over_r * r, g)
    Nc = N.scaled(1.0 / c_t)
    Na_scaled = augment(Nc, k0, alpha)
    K = Rational.of(Nc.num, Na_scaled.den)
    return {
        "N": N,
        "N_a": augment(N, k0, alpha),
        "N_a_scaled": Na_scaled,
        "N_q": Rational.of(Na_scaled.num, pmul(Na_scaled.den, [1.0, 0.0])),
        "K": K,
    }


def controller(design: Design, nominal: PhysicalParams) -> Rational:
    """The charge controller ``K(s)`` of eq. (10), or eq. (9) exact with ``design.integrator``.

    Parameters
    ----------
    design : Design
        The designer's knobs.
    nominal : PhysicalParams
        The *model* the designer used (Table 2), not the drifted tube.

    Notes
    -----
    For CasADi, call :func:`controller_chain` with symbols for the knobs.
    """
    if not isinstance(design, Design):
        raise ValueError(f"design must be a Design, got {type(design).__name__}")
    if not isinstance(nominal, PhysicalParams):
        raise ValueError(f"nominal must be the PhysicalParams of the model, got {type(nominal).__name__}")
    chain = controller_chain(nominal.k, nominal.k0, nominal.m, nominal.r, g=design.g,
                             r_c_over_r=design.r_c_over_r, alpha=design.alpha, c_t=design.c_t)
    return chain["N_q"] if design.integrator else chain["K"]
