"""Parameters of the piezo tube (paper Tables 1 and 2) and their perturbations.

Every dataclass here is frozen and validated in ``__post_init__``. A field may
be a float or, for Monte-Carlo batches, a 1-D numpy array with one entry per
sample; all array fields of one object must have the same length.

Units: the paper quotes Table 2 in mechanical units (N/m, kg, Ns/m), but the
parameters are identified from ``v2/q`` in V/C, so ``k`` and ``k0`` carry the
units of the frequency response; only the ratios ``k/m`` (rad^2/s^2) and
``r/m`` (rad/s) are mechanical. pmbc keeps the paper's names and numbers.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from ._checks import check_real, common_batch, json_safe

__all__ = [
    "EmpiricalFit",
    "PhysicalParams",
    "Tube",
    "PAPER_EMPIRICAL",
    "PAPER_PHYSICAL",
    "PAPER_TUBE",
]

Scalar = Any  # float or np.ndarray of shape (n,)


def _to_dict(obj) -> dict:
    return {f.name: json_safe(getattr(obj, f.name)) for f in fields(obj)}


@dataclass(frozen=True)
class EmpiricalFit:
    """Empirical model of eq. (4): ``G_vq(s) = K / (s^2 + a1 s + a2) - d``.

    Parameters
    ----------
    K : float or array
        Modal gain, > 0 (V/C rad^2/s^2).
    a1 : float or array
        Modal damping coefficient, > 0 (rad/s).
    a2 : float or array
        Squared natural frequency, > 0 (rad^2/s^2).
    d : float or array
        Feedthrough, must satisfy ``d < K / a2`` so that ``k0 = K/a2 - d > 0``.
    """

    K: Scalar
    a1: Scalar
    a2: Scalar
    d: Scalar

    def __post_init__(self):
        for name in ("K", "a1", "a2"):
            object.__setattr__(self, name, check_real(name, getattr(self, name), lo=0.0, allow_array=True))
        object.__setattr__(self, "d", check_real("d", self.d, allow_array=True))
        common_batch(K=self.K, a1=self.a1, a2=self.a2, d=self.d)
        with np.errstate(over="ignore", under="ignore", divide="ignore", invalid="ignore"):
            k = self.K / self.a2
            m = k / self.a2
            r = m * self.a1
        # Table 2 must come out as finite positive numbers (K = 1e308, a2 = 1e-308 overflows k to inf)
        for name, v, how in (("k", k, "K/a2"), ("m", m, "K/a2**2"), ("r", r, "K a1/a2**2")):
            bad_v = ~np.isfinite(np.atleast_1d(v)) | (np.atleast_1d(v) <= 0)
            if np.any(bad_v):
                i = int(np.flatnonzero(bad_v)[0])
                K, a1, a2 = (float(np.atleast_1d(x)[i] if np.ndim(x) else x) for x in (self.K, self.a1, self.a2))
                raise ValueError(
                    f"K = {K!r}, a1 = {a1!r}, a2 = {a2!r} give {name} = {how} = {float(np.atleast_1d(v)[i])!r}"
                    f"{f' (sample {i})' if np.ndim(v) else ''}, not a finite positive number; give the fit of a "
                    "real tube (Table 1 is model.PAPER_EMPIRICAL)")
        bad = np.asarray(self.d >= k)
        if np.any(bad):
            i = int(np.flatnonzero(np.atleast_1d(bad))[0])
            dv = float(np.atleast_1d(self.d)[i] if np.ndim(self.d) else self.d)
            kv = float(np.atleast_1d(k)[i] if np.ndim(k) else k)
            raise ValueError(
                f"d = {dv!r} is not allowed; it must be < K/a2 = {kv:.6g} so that the "
                "piston stiffness k0 = K/a2 - d is positive"
            )

    @property
    def resonance_rad_s(self) -> Scalar:
        """Undamped natural frequency ``sqrt(a2)`` in rad/s."""
        return np.sqrt(self.a2)

    @property
    def resonance_hz(self) -> Scalar:
        """Undamped natural frequency in Hz (859.4 Hz for Table 1)."""
        return np.sqrt(self.a2) / (2 * np.pi)

    @property
    def damping_ratio(self) -> Scalar:
        """Bending-mode damping ratio ``a1 / (2 sqrt(a2))``."""
        return self.a1 / (2 * np.sqrt(self.a2))

    def to_physical(self) -> PhysicalParams:
        """Table 2 from Table 1: ``k = K/a2, k0 = k - d, m = k/a2, r = m a1``."""
        k = self.K / self.a2
        m = k / self.a2
        return PhysicalParams(k=k, k0=k - self.d, m=m, r=m * self.a1)

    def to_dict(self) -> dict:
        """``K, a1, a2, d`` as JSON-safe values (arrays as lists, NaN -> None, inf -> "inf")."""
        return _to_dict(self)


@dataclass(frozen=True)
class PhysicalParams:
    """Physical parameters of the bending and piston modes (Table 2).

    Parameters
    ----------
    k : float or array
        Bending-mode stiffness ``C:k``, > 0.
    k0 : float or array
        Piston-mode stiffness ``C:k0``, > 0.
    m : float or array
        Bending-mode mass ``I:m``, > 0.
    r : float or array
        Bending-mode damping ``R:r``, > 0.
    """

    k: Scalar
    k0: Scalar
    m: Scalar
    r: Scalar

    def __post_init__(self):
        for name in ("k", "k0", "m", "r"):
            object.__setattr__(self, name, check_real(name, getattr(self, name), lo=0.0, allow_array=True))
        common_batch(k=self.k, k0=self.k0, m=self.m, r=self.r)

    def to_empirical(self) -> EmpiricalFit:
        """Table 1 from Table 2: ``K = k^2/m, a1 = r/m, a2 = k/m, d = k - k0``."""
        return EmpiricalFit(K=self.k * self.k / self.m, a1=self.r / self.m, a2=self.k / self.m, d=self.k - self.k0)

    def to_dict(self) -> dict:
        """``k, k0, m, r`` as JSON-safe values (arrays as lists, NaN -> None, inf -> "inf")."""
        return _to_dict(self)


@dataclass(frozen=True)
class Tube:
    """The plant: one piezo tube with two outputs.

    Parameters
    ----------
    params : PhysicalParams
        Bending and piston-mode parameters (possibly batched).
    piston_pole : float, array or None
        The *true* piston-mode pole ``alpha = k0 / r0`` of eq. (2)-(3), rad/s,
        > 0. The frequency-response data of section 4 never identify it; None
        means the term is absent and the plant is the empirical eq. (4).
    displacement_gain : float or array
        Static tip displacement per coulomb of the capacitive sensor (m/C),
        > 0. The paper does not publish it; with the default 1.0 the tip
        displacement is measured in "static-equivalent coulombs", and every
        relative tracking error is independent of it.
    """

    params: PhysicalParams
    piston_pole: Scalar | None = None
    displacement_gain: Scalar = 1.0

    def __post_init__(self):
        if not isinstance(self.params, PhysicalParams):
            raise ValueError(
                f"params must be a PhysicalParams, got {type(self.params).__name__}; "
                "build one with EmpiricalFit(...).to_physical() or Tube.from_empirical(...)"
            )
        if self.piston_pole is not None:
            object.__setattr__(
                self, "piston_pole", check_real("piston_pole", self.piston_pole, lo=0.0, allow_array=True)
            )
        object.__setattr__(
            self,
            "displacement_gain",
            check_real("displacement_gain", self.displacement_gain, lo=0.0, allow_array=True),
        )
        p = self.params
        common_batch(k=p.k, k0=p.k0, m=p.m, r=p.r, piston_pole=self.piston_pole,
                     displacement_gain=self.displacement_gain)

    @classmethod
    def from_empirical(cls, fit: EmpiricalFit, piston_pole: Scalar | None = None,
                       displacement_gain: Scalar = 1.0) -> Tube:
        """Tube of an eq. (4) fit, with an optional true piston pole.

        Parameters
        ----------
        fit : EmpiricalFit
            ``K, a1, a2, d`` of eq. (4), converted to Table 2 by
            :meth:`EmpiricalFit.to_physical`.
        piston_pole : float, array or None
            True piston-mode pole ``alpha`` (rad/s) of eq. (3); None for the
            plant of eq. (4) without the piston term.
        displacement_gain : float or array
            Static tip displacement per coulomb (m/C) of the sensor output.

        Returns
        -------
        Tube

        Raises
        ------
        ValueError
            If ``fit`` is not an :class:`EmpiricalFit` or a field is out of range.
        """
        if not isinstance(fit, EmpiricalFit):
            raise ValueError(f"fit must be an EmpiricalFit(K, a1, a2, d) (eq. 4), got {type(fit).__name__} "
                             f"{fit!r}")
        return cls(fit.to_physical(), piston_pole=piston_pole, displacement_gain=displacement_gain)

    @property
    def empirical(self) -> EmpiricalFit:
        """The eq. (4) fit of the bending mode (Table 1 from Table 2); the piston pole is not part of it."""
        return self.params.to_empirical()

    @property
    def batch_size(self) -> int | None:
        """Number of samples, or None for a single tube."""
        p = self.params
        return common_batch(k=p.k, k0=p.k0, m=p.m, r=p.r, piston_pole=self.piston_pole,
                            displacement_gain=self.displacement_gain)

    @property
    def resonance_rad_s(self) -> Scalar:
        """Undamped bending-mode frequency ``sqrt(k/m)`` in rad/s (equal to ``sqrt(a2)`` of eq. 4)."""
        return np.sqrt(self.params.k / self.params.m)

    def sample(self, i: int) -> Tube:
        """The ``i``-th tube of a batch, as a scalar tube."""
        n = self.batch_size
        if n is None:
            return self
        if not 0 <= i < n:
            raise ValueError(f"sample index {i} is outside the batch of {n} tubes")

        def pick(v):
            return float(v[i]) if isinstance(v, np.ndarray) else v

        p = self.params
        return Tube(
            PhysicalParams(k=pick(p.k), k0=pick(p.k0), m=pick(p.m), r=pick(p.r)),
            piston_pole=None if self.piston_pole is None else pick(self.piston_pole),
            displacement_gain=pick(self.displacement_gain),
        )

    def perturbed(
        self,
        *,
        resonance_factor: Scalar = 1.0,
        gain_factor: Scalar = 1.0,
        damping_factor: Scalar = 1.0,
        feedthrough_factor: Scalar = 1.0,
        piston_pole: Scalar | None | str = "keep",
    ) -> Tube:
        """A drifted copy of the tube (batched when any factor is an array).

        The meaning of each factor is fixed for the whole of pmbc:

        - ``resonance_factor`` lambda scales the bending natural frequency at
          constant damping ratio and static bending stiffness:
          ``a2 -> lambda^2 a2, a1 -> lambda a1, K -> lambda^2 K``;
        - ``gain_factor`` gamma multiplies the whole plant, both outputs;
        - ``damping_factor`` scales ``a1`` alone;
        - ``feedthrough_factor`` scales ``d`` alone (k0 = k - d changes);
        - ``piston_pole`` sets the true piston pole (None removes the term;
          ``"keep"`` leaves it as it is).
        """
        lam = check_real("resonance_factor", resonance_factor, lo=0.0, allow_array=True)
        gam = check_real("gain_factor", gain_factor, lo=0.0, allow_array=True)
        dam = check_real("damping_factor", damping_factor, lo=0.0, allow_array=True)
        fdt = check_real("feedthrough_factor", feedthrough_factor, lo=0.0, allow_array=True)
        if isinstance(piston_pole, str):
            if piston_pole != "keep":
                raise ValueError(
                    f"piston_pole must be a positive number, an array, None or 'keep', got {piston_pole!r}"
                )
            piston_pole = self.piston_pole
        e = self.empirical
        # check the lengths before any arithmetic, so that a mismatch is named, not a numpy error
        n = common_batch(resonance_factor=lam, gain_factor=gam, damping_factor=dam,
                         feedthrough_factor=fdt, tube=e.K, piston_pole=piston_pole)
        fit = EmpiricalFit(K=gam * lam * lam * e.K, a1=dam * lam * e.a1, a2=lam * lam * e.a2, d=gam * fdt * e.d)
        return Tube.from_empirical(_broadcast_fit(fit, n), piston_pole=piston_pole,
                                   displacement_gain=gam * self.displacement_gain)

    def to_dict(self) -> dict:
        """Physical and empirical parameters, piston pole and displacement gain, JSON-safe."""
        return {
            "physical": self.params.to_dict(),
            "empirical": self.empirical.to_dict(),
            "piston_pole": json_safe(self.piston_pole),
            "displacement_gain": json_safe(self.displacement_gain),
        }


def _broadcast_fit(fit: EmpiricalFit, n: int | None) -> EmpiricalFit:
    """Give every field of a batched fit the same length."""
    if n is None:
        return fit
    vals = {f.name: np.broadcast_to(np.asarray(getattr(fit, f.name), float), (n,)).copy() for f in fields(fit)}
    return EmpiricalFit(**vals)


#: Table 1 of the paper: the eq. (4) fit of the measured 10 Hz-2.5 kHz FRF.
PAPER_EMPIRICAL = EmpiricalFit(K=2.3768e6, a1=46.211, a2=2.9157e7, d=0.029854)
#: Table 2 as computed from Table 1 (not the printed, rounded values).
PAPER_PHYSICAL = PAPER_EMPIRICAL.to_physical()
#: The paper's tube as used in eq. (11): eq. (4), no piston term.
PAPER_TUBE = Tube(PAPER_PHYSICAL)
