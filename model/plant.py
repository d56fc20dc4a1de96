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

import numpy as np

from .params import EmpiricalFit, Tube
from .poly import Rational, _is_control_lti, padd, pmul, pscale, to_tf

__all__ = [
    "TubeTF",
    "bending_impedance",
    "g_vi",
    "g_vq_full",
    "g_vq_empirical",
    "g_dq",
    "tube_tf",
    "g_dq_peak",
    "tube_from_tf",
    "as_tube",
]

#: Relative tolerance of the structure check of :func:`tube_from_tf`.
STRUCTURE_RTOL = 1e-9


def _bending_den(k: Any, m: Any, r: Any) -> list:
    return [1.0, r / m, k / m]


def bending_impedance(k: Any, m: Any, r: Any) -> Rational:
    """Eq. (1): ``P(s) = k (s + r/m) / (s^2 + (r/m) s + k/m)``."""
    return Rational.of([k, k * r / m], _bending_den(k, m, r))


def g_vi(k: Any, k0: Any, m: Any, r: Any, alpha: Any) -> Rational:
    """Eq. (2): ``G_vi = k0/(s + alpha) - P(s)`` (sensor voltage per current).

    Parameters
    ----------
    k, k0, m, r : any scalar
        Table 2 parameters (bending stiffness, piston stiffness, mass, damping).
    alpha : any scalar
        The piston-mode pole, rad/s.
    """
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
        """Sensor voltage per charge ``v2/q`` (V/C), eq. (4) or the corrected eq. (3)."""
        return Rational.of(self.num_v, self.den)

    @property
    def g_dq(self) -> Rational:
        """Tip displacement per charge ``d/q`` (m/C with the tube's displacement gain)."""
        return Rational.of(self.num_d, self.den)

    def to_control(self, index: int | None = None):
        """Both outputs as one python-control system, input ``q``, outputs ``v2`` and ``d``.

        Parameters
        ----------
        index : int, optional
            Sample of a batched tube (required for a batch).

        Returns
        -------
        control.TransferFunction
            Two outputs, one input; ``sys[0, 0]`` is ``v2/q``, ``sys[1, 0]`` is ``d/q``.
        """
        import control

        v = to_tf(self.num_v, self.den, index)
        d = to_tf(self.num_d, self.den, index)
        return control.TransferFunction([[v.num[0][0]], [d.num[0][0]]], [[v.den[0][0]], [d.den[0][0]]],
                                        inputs=["q"], outputs=["v2", "d"])


def tube_tf(tube: Tube | None = None, *, k=None, k0=None, m=None, r=None,
            piston_pole=None, c_d=1.0) -> TubeTF:
    """Two-output transfer functions of a tube.

    Pass a :class:`~model.params.Tube` (numpy path), or the parameters as
    keywords (any scalar, e.g. CasADi symbols). With no piston pole the
    voltage output is eq. (4); with one it is the corrected eq. (3), and the
    displacement output carries the extra pole as a cancelled factor so that
    both outputs share one denominator.

    Parameters
    ----------
    tube : Tube, optional
        The tube (scalar or batched); its parameters win over the keywords.
    k, k0, m, r : any scalar, optional
        Table 2 parameters, when no tube is given.
    piston_pole : any scalar or None
        The true piston pole ``alpha`` (rad/s); None: eq. (4).
    c_d : any scalar
        Static tip displacement per coulomb (m/C).

    Returns
    -------
    TubeTF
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


def _coeff_mismatch(label: str, got: np.ndarray, want: np.ndarray) -> str | None:
    """The first coefficient of ``got`` that differs from the structure's ``want`` (or None)."""
    n = max(got.size, want.size)
    got, want = np.pad(got, (n - got.size, 0)), np.pad(want, (n - want.size, 0))
    scale = np.max(np.abs(want))
    for i, (g, w) in enumerate(zip(got, want)):
        if abs(g - w) > STRUCTURE_RTOL * scale:
            return f"the {label} coefficient of s^{n - 1 - i} is {g:.6g} but the structure needs {w:.6g}"
    return None


def tube_from_tf(sys: Any, *, displacement_gain: float = 1.0) -> Tube:
    """The tube whose ``v2/q`` is the python-control system ``sys``.

    The way back is ``tube_tf(tube).to_control()`` (both outputs). These are
    functions, not ``Tube`` classmethods, because ``Tube`` lives in
    :mod:`model.params`, which this module imports: a classmethod would close
    an import circle.

    Two structures are recognised: eq. (4), ``K/(s^2 + a1 s + a2) - d``
    (second-order denominator), and the corrected eq. (3), which adds
    ``-k0 alpha/(s + alpha)`` (third-order denominator, ``k0 = K/a2 - d``,
    the real pole ``-alpha`` becomes the tube's piston pole).

    Parameters
    ----------
    sys : control.TransferFunction or control.StateSpace or Rational
        SISO, continuous time.
    displacement_gain : float
        Static tip displacement per coulomb (m/C) of the returned tube (the
        voltage response does not contain it).

    Returns
    -------
    Tube

    Raises
    ------
    ValueError
        Naming what does not fit: the denominator order, a pole that is not
        in the left half plane, or the numerator coefficient that eq. (4)/(3)
        does not allow (relative tolerance :data:`STRUCTURE_RTOL`).
    """
    g = sys if isinstance(sys, Rational) else Rational.from_tf(sys)
    num = np.asarray(g.num, float)
    den = np.asarray(g.den, float)
    num = np.trim_zeros(num, "f") if np.any(num) else num[-1:]
    den = np.trim_zeros(den, "f")
    if den.size not in (3, 4):
        raise ValueError(
            f"the denominator has order {den.size - 1}; a tube is eq. (4) (order 2: s^2 + a1 s + a2) or the "
            "corrected eq. (3) (order 3: (s^2 + a1 s + a2)(s + alpha))"
        )
    num, den = num / den[0], den / den[0]
    if num.size > den.size:
        raise ValueError(f"the numerator has order {num.size - 1} above the denominator's {den.size - 1}: "
                         "not proper, not a tube")
    alpha = None
    bend = den
    if den.size == 4:
        roots = np.roots(den)
        real = roots[np.abs(roots.imag) <= 1e-12 * np.abs(roots)].real
        if real.size == 0 or np.all(real >= 0):
            raise ValueError(f"the denominator's poles {np.round(roots, 6).tolist()} have no real pole in the "
                             "left half plane to be the piston pole -alpha of eq. (3)")
        # the piston pole is the slow real pole (the paper: alpha ~ 10 rad/s against ~5400 rad/s)
        alpha = float(-real[real < 0][np.argmin(np.abs(real[real < 0]))])
        bend = np.polydiv(den, [1.0, alpha])[0]
    a1, a2 = float(bend[1]), float(bend[2])
    if not (a1 > 0 and a2 > 0):
        raise ValueError(f"the bending-mode denominator s^2 + {a1:.6g} s + {a2:.6g} is not stable "
                         "(a1 and a2 must be > 0)")
    full = np.pad(num, (den.size - num.size, 0))
    d = -float(full[0])
    if alpha is None:
        K = float(full[-1]) + d * a2
    else:
        # residue at s = -alpha is -k0 alpha
        k0 = -float(np.polyval(full, -alpha) / np.polyval(bend, -alpha)) / alpha
        K = (k0 + d) * a2
    if alpha is None:
        want = np.polyadd(-d * den, [K])
    else:
        want = np.polyadd(np.polyadd(-d * den, K * np.array([1.0, alpha])), -k0 * alpha * bend)
    miss = _coeff_mismatch("numerator", full, want)
    if miss:
        label = "eq. (4), K/(s^2 + a1 s + a2) - d" if alpha is None else \
            "the corrected eq. (3), K/(s^2 + a1 s + a2) - d - k0 alpha/(s + alpha)"
        raise ValueError(f"{miss}: the system does not have the structure of {label}")
    try:
        fit = EmpiricalFit(K=K, a1=a1, a2=a2, d=d)
        tube = Tube.from_empirical(fit, piston_pole=alpha, displacement_gain=displacement_gain)
    except ValueError as exc:
        raise ValueError(f"the system is not a physical tube (K = {K:.6g}, a1 = {a1:.6g}, a2 = {a2:.6g}, "
                         f"d = {d:.6g}): {exc}") from None
    return tube


def as_tube(x: Any) -> Any:
    """A python-control system of ``v2/q`` converted with :func:`tube_from_tf`; anything else unchanged.

    Entry points that expect a plant call this first, so that a
    ``control.tf(...)`` works wherever a :class:`~model.Tube` does.

    Parameters
    ----------
    x : control.TransferFunction, control.StateSpace or any object

    Returns
    -------
    Tube or x
    """
    return tube_from_tf(x) if _is_control_lti(x) else x
