"""The scaled uncertainty box of the certificate: parameters, nominal point and scaling (see :mod:`pmbc.robustness.certify`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from pmbc import model
from pmbc.model import json_safe
from pmbc.model._checks import check_real

from ..uncertainty import PARAMETERS, Uncertainty


#: statuses of a stability-margin result
STATUSES = ("converged", "certified_to_extent", "budget", "nominal_unstable")
#: a destabilising tube has a closed-loop pole at Re s > UNSTABLE_TOL * w_ref
UNSTABLE_TOL = 1e-6
_WIDEN = 1e-12
_EPS_FLOOR = 1e-9
_MAX_EXTENT = 10.0


class CertificationError(ValueError):
    """The certificate cannot be computed (e.g. the loop is not multilinear in the box's parameters)."""


# --------------------------------------------------------------------------
# the box
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class BoxParameter:
    """One uncertain parameter of the box: interval, nominal value, scale.

    Parameters
    ----------
    name : str
        One of :data:`robustness.uncertainty.PARAMETERS`.
    low, high : float
        The unscaled interval, ``0 < low < high``.
    nominal : float
        The centre of scaling, ``low <= nominal <= high``.
    log : bool
        Scale ``log x`` instead of ``x`` (log-type distributions).
    """

    name: str
    low: float
    high: float
    nominal: float
    log: bool = False

    def __post_init__(self):
        if self.name not in PARAMETERS:
            raise ValueError(f"name = {self.name!r} is not an uncertain parameter; use one of {', '.join(PARAMETERS)}")
        for f in ("low", "high", "nominal"):
            object.__setattr__(self, f, check_real(f"{self.name}.{f}", getattr(self, f), lo=0.0))
        if not self.low < self.high:
            raise ValueError(f"{self.name}: low = {self.low!r} must be < high = {self.high!r}")
        if not self.low <= self.nominal <= self.high:
            raise ValueError(f"{self.name}: nominal = {self.nominal!r} must lie in [{self.low!r}, {self.high!r}]")
        if self.nominal in (self.low, self.high):
            raise ValueError(f"{self.name}: nominal = {self.nominal!r} must lie strictly inside "
                             f"({self.low!r}, {self.high!r}) so that every scaled box grows both ways")
        object.__setattr__(self, "log", bool(self.log))

    def _steps(self):
        if self.log:
            return math.log(self.high / self.nominal), math.log(self.nominal / self.low)
        return self.high - self.nominal, self.nominal - self.low

    def value(self, u):
        """Parameter value at box coordinate ``u`` (array): ``u = +-1`` are the interval ends."""
        u = np.asarray(u, float)
        up, down = self._steps()
        step = np.where(u >= 0, u * up, u * down)
        return self.nominal * np.exp(step) if self.log else self.nominal + step

    def coordinate(self, x):
        """Inverse of :meth:`value`."""
        x = np.asarray(x, float)
        up, down = self._steps()
        step = np.log(x / self.nominal) if self.log else x - self.nominal
        return np.where(step >= 0, step / up, step / down)

    def scaled(self, k: float) -> tuple[float, float]:
        """The interval scaled by ``k`` about the nominal value."""
        return float(self.value(-k)), float(self.value(k))

    @property
    def max_scaling(self) -> float:
        """Largest scaling that keeps the parameter positive (inf on a log scale)."""
        if self.log:
            return math.inf
        return self.nominal / (self.nominal - self.low)


@dataclass(frozen=True)
class CertificationBox:
    """The uncertainty box: the uncertain parameters and the fixed ones.

    Parameters
    ----------
    parameters : tuple of BoxParameter
        The uncertain parameters (at least one).
    fixed : tuple of (name, value)
        The other parameters at their fixed values; a piston pole of None is
        absent (the plant of eq. 4).
    """

    parameters: tuple
    fixed: tuple = ()

    def __post_init__(self):
        params = tuple(self.parameters)
        if not params or not all(isinstance(p, BoxParameter) for p in params):
            raise ValueError("parameters must be a non-empty tuple of BoxParameter")
        fixed = tuple((str(n), v) for n, v in dict(self.fixed).items())
        names = [p.name for p in params] + [n for n, _ in fixed]
        if len(set(names)) != len(names):
            raise ValueError(f"a parameter is named twice in the box: {names}")
        for n, v in fixed:
            if n not in PARAMETERS:
                raise ValueError(f"fixed parameter {n!r} is not one of {', '.join(PARAMETERS)}")
            if v is None and n != "piston_pole":
                raise ValueError(f"only piston_pole may be absent (None), not {n}")
            if v is not None:
                check_real(n, v, lo=0.0)
        object.__setattr__(self, "parameters", params)
        object.__setattr__(self, "fixed", fixed)

    @classmethod
    def from_uncertainty(cls, uncertainty: Uncertainty, tube: model.Tube = model.PAPER_TUBE) -> CertificationBox:
        """The box of an :class:`~robustness.uncertainty.Uncertainty` (supports of its random parameters).

        The nominal point is the unperturbed tube (factors 1, the tube's own
        piston pole) where it lies strictly inside the interval, else the
        interval's (geometric, for log-scale parameters) centre.
        """
        if not isinstance(uncertainty, Uncertainty):
            raise ValueError(f"uncertainty must be an Uncertainty, got {type(uncertainty).__name__}")
        params, fixed = [], []
        for name in PARAMETERS:
            dist = getattr(uncertainty, name)
            if dist is None:
                fixed.append((name, None))
            elif dist.is_fixed:
                fixed.append((name, dist.value))
            else:
                lo, hi = dist.support
                log = bool(dist.log_scale)
                x0 = tube.piston_pole if name == "piston_pole" else 1.0
                if x0 is None or np.ndim(x0) or not lo < x0 < hi:
                    x0 = math.sqrt(lo * hi) if log else 0.5 * (lo + hi)
                params.append(BoxParameter(name, lo, hi, float(x0), log))
        if not params:
            raise ValueError("the uncertainty has no random parameter: there is no box to certify")
        return cls(tuple(params), tuple(fixed))

    @property
    def names(self) -> tuple[str, ...]:
        """Names of the uncertain parameters, in box-coordinate order."""
        return tuple(p.name for p in self.parameters)

    @property
    def piston_present(self) -> bool:
        """Whether the plant has the piston term (eq. 3) rather than eq. (4)."""
        return "piston_pole" in self.names or dict(self.fixed).get("piston_pole", 1.0) is not None

    def nominal(self) -> dict[str, Any]:
        """Nominal value of every parameter (fixed ones included)."""
        out = {p.name: p.nominal for p in self.parameters}
        out.update(dict(self.fixed))
        return {n: out.get(n, 1.0) for n in PARAMETERS}

    def scaled(self, k: float = 1.0) -> dict[str, list[float]]:
        """``{param: [low, high]}`` of the box scaled by ``k`` (uncertain parameters only)."""
        return {p.name: list(p.scaled(k)) for p in self.parameters}

    def point(self, u: np.ndarray) -> dict[str, np.ndarray]:
        """Parameter columns (every parameter) at coordinates ``u (n, d)``."""
        u = np.atleast_2d(u)
        n = u.shape[0]
        cols = {p.name: p.value(u[:, i]) for i, p in enumerate(self.parameters)}
        for name, v in self.fixed:
            cols[name] = None if v is None else np.full(n, float(v))
        for name in PARAMETERS:
            cols.setdefault(name, np.ones(n))
        return cols

    def scaling(self, values: dict[str, Any]) -> float:
        """``rho``: the least scaling of the box that contains the point ``values``."""
        return float(max(abs(float(p.coordinate(values[p.name]))) for p in self.parameters))

    @property
    def max_scaling(self) -> float:
        """Largest scaling that keeps every tube physical (positive factors)."""
        return min(p.max_scaling for p in self.parameters)

    def to_dict(self) -> dict:
        """JSON-safe box, nominal point and log-scale flags."""
        return json_safe({"box": self.scaled(1.0), "nominal": self.nominal(),
                          "log_scale": {p.name: p.log for p in self.parameters}})


