"""Transfer functions of the piezo tube, eqs. (1)-(4), and its displacement output.

Every function takes the physical parameters as "any scalar" (float, numpy
batch or CasADi symbol) and returns :class:`~model.poly.Rational` objects, so
the numpy batch and the CasADi optimiser use the same formula.

Derivation of the corrected eq. (3). From eq. (2),
``G_vq = s G_vi = s k0/(s + alpha) - s P(s)``. With
``s k0/(s + alpha) = k0 - k0 alpha/(s + alpha)`` and
``s P(s) = k - k (k/m)/(s^2 + (r/m) s + k/m)`` this is

    G_vq = (k0 - k) + k (k/m)/(s^2 + (r/m) s + k/m) - k0 alpha/(s + alpha).

The paper prints the last term as ``alpha/(s + alpha)``, without ``k0``.

Displacement output. The tip displacement is the motion of the bending-mode
mass ``I:m``: the charge ``q`` drives the compliance ``C:k`` in parallel with
the mass-damper branch, so ``d/q = c_d (k/m)/(s^2 + (r/m) s + k/m)`` with the
same poles as the bending term of ``G_vq`` (section 6: "share the same
dynamics"). The piston mode is vertical and does not move the tip sideways.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .params import Tube
from .poly import Rational, padd, pmul, pscale

__all__ = [
    "TubeTF",
    "bending_impedance",
    "g_vi",
    "g_vq_full",
    "g_vq_empirical",
    "g_dq",
    "tube_tf",
    "g_dq_peak",
]


def _bending_den(k: Any, m: Any, r: Any) -> list:
    return [1.0, r / m, k / m]


def bending_impedance(k: Any, m: Any, r: Any) -> Rational:
    """Eq. (1): ``P(s) = k (s + r/m) / (s^2 + (r/m) s + k/m)``."""
    return Rational.of([k, k * r / m], _bending_den(k, m, r))


def g_vi(k: Any, k0: Any, m: Any, r: Any, alpha: Any) -> Rational:
    """Eq. (2): ``G_vi = k0/(s + alpha) - P(s)`` (sensor voltage per current)."""
    return Rational.of([k0], [1.0, alpha]) - bending_impedance(k, m, r)


def g_vq_full(k: Any, k0: Any, m: Any, r: Any, alpha: Any) -> Rational:
    """Eq. (3) with the corrected third term: ``s G_vi`` over one common denominator.

    ``(k0 - k) + k (k/m)/(s^2 + (r/m)s + k/m) - k0 alpha/(s + alpha)``,
    denominator ``(s^2 + (r/m) s + k/m)(s + alpha)``.
    """
    bend = _bending_den(k, m, r)
    den = pmul(bend, [1.0, alpha])
    num = padd(
        padd(pscale(den, k0 - k), pscale([1.0, alpha], k * k / m)),
        pscale(bend, -k0 * alpha),
    )
    return Rational.of(num, den)


def g_vq_empirical(k: Any, k0: Any, m: Any, r: Any) -> Rational:
    """Eq. (4) written in the physical parameters: ``K/(s^2 + a1 s + a2) - d``.

    With ``K = k^2/m, a1 = r/m, a2 = k/m, d = k - k0``.
    """
    bend = _bending_den(k, m, r)
    return Rational.of(padd(pscale(bend, k0 - k), [k * k / m]), bend)


def g_dq(k: Any, m: Any, r: Any, c_d: Any) -> Rational:
    """Tip displacement per charge: ``c_d (k/m) / (s^2 + (r/m) s + k/m)``."""
    return Rational.of([c_d * k / m], _bending_den(k, m, r))


@dataclass(frozen=True)
class TubeTF:
    """The tube as one system with two outputs over a common denominator.

    ``v2 = num_v / den * q`` (sensor voltage, fed back) and
    ``d = num_d / den * q`` (tip displacement, the performance output).
    Coefficients are lists of any-scalar values, highest power first.
    """

    num_v: tuple
    num_d: tuple
    den: tuple

    @property
    def g_vq(self) -> Rational:
        return Rational.of(self.num_v, self.den)

    @property
    def g_dq(self) -> Rational:
        return Rational.of(self.num_d, self.den)


def tube_tf(tube: Tube | None = None, *, k=None, k0=None, m=None, r=None,
            piston_pole=None, c_d=1.0) -> TubeTF:
    """Two-output transfer functions of a tube.

    Pass a :class:`~model.params.Tube` (numpy path), or the parameters as
    keywords (any scalar, e.g. CasADi symbols). With no piston pole the
    voltage output is eq. (4); with one it is the corrected eq. (3), and the
    displacement output carries the extra pole as a cancelled factor so that
    both outputs share one denominator.
    """
    if tube is not None:
        p = tube.params
        k, k0, m, r = p.k, p.k0, p.m, p.r
        piston_pole = tube.piston_pole
        c_d = tube.displacement_gain
    if any(v is None for v in (k, k0, m, r)):
        raise ValueError("tube_tf needs a Tube or all of k, k0, m and r")
    disp = g_dq(k, m, r, c_d)
    if piston_pole is None:
        v = g_vq_empirical(k, k0, m, r)
        return TubeTF(v.num, disp.num, v.den)
    v = g_vq_full(k, k0, m, r, piston_pole)
    return TubeTF(v.num, tuple(pmul(disp.num, [1.0, piston_pole])), v.den)


def g_dq_peak(tube: Tube):
    """Peak gain of the displacement output and its frequency (rad/s), in closed form.

    ``c_d a2/(s^2 + a1 s + a2)`` peaks at ``c_d / (2 zeta sqrt(1 - zeta^2))``,
    ``w = sqrt(a2) sqrt(1 - 2 zeta^2)`` when ``zeta < 1/sqrt(2)``, and at DC
    (gain ``c_d``) otherwise. numpy only (scalars or batches).
    """
    import numpy as np

    e = tube.empirical
    zeta = np.asarray(e.damping_ratio, float)
    c_d = tube.displacement_gain
    resonant = zeta < np.sqrt(0.5)
    with np.errstate(invalid="ignore", divide="ignore"):
        peak = np.where(resonant, c_d / (2 * zeta * np.sqrt(np.abs(1 - zeta**2))), c_d)
        w = np.where(resonant, np.sqrt(e.a2) * np.sqrt(np.abs(1 - 2 * zeta**2)), 0.0)
    return peak, w
