"""Distributions of the uncertain parameters, their TOML tables and frozen ``scipy.stats`` objects."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, ClassVar

import numpy as np

from pmbc.model import ConfigError, check_keys, json_safe
from pmbc.model._checks import check_choice, check_real

# Unbounded distributions (normal, log-normal) are searched by the worst-case
# optimiser between these quantiles: +-3 sigma. Phi(-3) = erfc(3/sqrt 2)/2, so that importing this
# module (a sweep worker does) does not import scipy.stats
_TAIL = 0.5 * math.erfc(3.0 / math.sqrt(2.0))


def _cfg_real(path: str, value: Any, **kw) -> float:
    """``check_real`` whose error is a ConfigError naming the dotted path."""
    try:
        return check_real(path, value, **kw)
    except ConfigError:
        raise
    except ValueError as exc:
        raise ConfigError(str(exc), key=path) from None


def _require(path: str, kind: str, table: dict, names: tuple) -> None:
    missing = [k for k in names if k not in table]
    if missing:
        raise ConfigError(
            f"{path}: distribution {kind!r} needs {' and '.join(repr(k) for k in names)}; "
            f"missing {', '.join(repr(k) for k in missing)}",
            key=path,
        )


@dataclass(frozen=True)
class Distribution:
    """Base class: a one-dimensional distribution given by its quantile function."""

    kind: ClassVar[str] = ""
    #: bins of tables and plots are log-spaced for log-type distributions
    log_scale: ClassVar[bool] = False
    #: unbounded distributions are searched between their +-3 sigma quantiles
    bounded: ClassVar[bool] = True

    def __post_init__(self):
        # every parameter of every distribution here is a positive number
        for f in fields(self):
            object.__setattr__(self, f.name, check_real(f.name, getattr(self, f.name), lo=0.0))
        if hasattr(self, "low") and hasattr(self, "high") and not self.low < self.high:
            raise ValueError(f"low = {self.low!r} must be < high = {self.high!r} "
                             "(the bounds are inverted or equal)")

    @property
    def is_fixed(self) -> bool:
        """True for :class:`Fixed` (no sampling dimension)."""
        return False

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Quantile function, vectorised over ``u`` in [0, 1]."""
        raise NotImplementedError

    def search_quantiles(self) -> tuple[float, float]:
        """Quantile range of the worst-case box (all of it when bounded, +-3 sigma if not)."""
        return (0.0, 1.0) if self.bounded else (_TAIL, 1.0 - _TAIL)

    @property
    def support(self) -> tuple[float, float]:
        """Values at :meth:`search_quantiles` (the worst-case search box of this parameter)."""
        lo, hi = self.search_quantiles()
        return float(self.ppf(np.array([lo]))[0]), float(self.ppf(np.array([hi]))[0])

    def to_dict(self) -> dict:
        """The TOML table of the distribution (``distribution`` plus its parameters)."""
        out = {"distribution": self.kind}
        out.update({f.name: json_safe(getattr(self, f.name)) for f in fields(self)})
        return out

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """The parameters of the distribution (the keys of its config table)."""
        return tuple(f.name for f in fields(cls))

    @classmethod
    def _from_table(cls, path: str, table: dict) -> Distribution:
        _require(path, cls.kind, table, cls.keys())
        vals = {k: _cfg_real(f"{path}.{k}", table[k]) for k in cls.keys()}
        try:
            return cls(**vals)
        except ConfigError:
            raise
        except ValueError as exc:
            raise ConfigError(f"{path}: {exc}", key=path) from None


@dataclass(frozen=True)
class Fixed(Distribution):
    """A parameter held at ``value`` (no randomness, no sampling dimension)."""

    value: float
    kind: ClassVar[str] = "fixed"


    @property
    def is_fixed(self) -> bool:
        """Always True: a fixed value is not sampled."""
        return True

    def ppf(self, u):
        return np.full(np.shape(u), self.value)


@dataclass(frozen=True)
class Uniform(Distribution):
    """Uniform on ``[low, high]``, ``0 < low < high``."""

    low: float
    high: float
    kind: ClassVar[str] = "uniform"

    def ppf(self, u):
        return self.low + np.asarray(u, float) * (self.high - self.low)


@dataclass(frozen=True)
class LogUniform(Distribution):
    """Log-uniform (reciprocal) on ``[low, high]``, ``0 < low < high``."""

    low: float
    high: float
    kind: ClassVar[str] = "loguniform"
    log_scale: ClassVar[bool] = True

    def ppf(self, u):
        a, b = math.log(self.low), math.log(self.high)
        return np.exp(a + np.asarray(u, float) * (b - a))


@dataclass(frozen=True)
class Normal(Distribution):
    """Normal ``N(mean, std^2)``, ``mean > 0``, ``std > 0``.

    Unbounded: a draw below zero is a physically impossible tube and is kept
    as a failed sample (status ``failed: invalid perturbation``). Prefer
    :class:`TruncatedNormal` when ``std`` is not small against ``mean``.
    """

    mean: float
    std: float
    kind: ClassVar[str] = "normal"
    bounded: ClassVar[bool] = False

    def ppf(self, u):
        from scipy import stats  # on first use: see _TAIL

        return self.mean + self.std * stats.norm.ppf(np.asarray(u, float))


@dataclass(frozen=True)
class TruncatedNormal(Distribution):
    """Normal ``N(mean, std^2)`` truncated to ``[low, high]``, ``0 < low < high``."""

    mean: float
    std: float
    low: float
    high: float
    kind: ClassVar[str] = "truncnormal"

    def _frozen(self):
        from scipy import stats

        return stats.truncnorm((self.low - self.mean) / self.std, (self.high - self.mean) / self.std,
                               loc=self.mean, scale=self.std)

    def ppf(self, u):
        return np.clip(self._frozen().ppf(np.asarray(u, float)), self.low, self.high)


@dataclass(frozen=True)
class LogNormal(Distribution):
    """Log-normal: ``log(x) ~ N(log(median), sigma^2)``, ``median > 0``, ``sigma > 0``."""

    median: float
    sigma: float
    kind: ClassVar[str] = "lognormal"
    log_scale: ClassVar[bool] = True
    bounded: ClassVar[bool] = False

    def ppf(self, u):
        from scipy import stats

        return self.median * np.exp(self.sigma * stats.norm.ppf(np.asarray(u, float)))


_KINDS = {c.kind: c for c in (Fixed, Uniform, LogUniform, Normal, TruncatedNormal, LogNormal)}
_ABSENT = ("none", "absent")


def distribution_from_dict(path: str, value: Any) -> Distribution | None:
    """One ``[uncertainty.<name>]`` entry: a table, a number (fixed) or ``"none"``.

    Returns None for an absent parameter (only meaningful for ``piston_pole``).
    """
    if isinstance(value, str):
        if value.lower() in _ABSENT:
            return None
        raise ConfigError(
            f"{path} = {value!r} is not allowed; give a number (fixed value), \"none\" (absent) "
            f"or a table with distribution = one of {', '.join(map(repr, _KINDS))}",
            key=path,
        )
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return Fixed(_cfg_real(path, value, lo=0.0))
    if not isinstance(value, dict):
        raise ConfigError(f"{path} must be a table, a number or \"none\", got {type(value).__name__}", key=path)
    if "distribution" not in value:
        raise ConfigError(
            f"{path} needs a 'distribution' key, one of {', '.join(map(repr, _KINDS))}", key=path)
    kind = value["distribution"]
    if isinstance(kind, str) and kind.lower() in _ABSENT:
        check_keys(path, value, ("distribution",))
        return None
    try:
        cls = _KINDS[check_choice(f"{path}.distribution", kind, tuple(_KINDS))]
    except ValueError as exc:
        raise ConfigError(str(exc), key=f"{path}.distribution") from None
    check_keys(path, value, ("distribution",) + cls.keys())
    return cls._from_table(path, value)


def _frozen_parts(frozen: Any) -> tuple[str, tuple, dict]:
    return frozen.dist.name, tuple(frozen.args), dict(frozen.kwds)


def from_scipy(frozen: Any) -> Distribution:
    """The pmbc distribution equal to a frozen ``scipy.stats`` distribution.

    ``uniform``, ``loguniform``/``reciprocal``, ``norm``, ``truncnorm`` and
    ``lognorm`` (``loc = 0``) have a TOML form and convert exactly; any other
    raises, because a sweep must be able to write down what it sampled.

    Parameters
    ----------
    frozen : scipy.stats frozen distribution, e.g. ``stats.uniform(0.9, 0.2)``

    Returns
    -------
    Distribution

    Raises
    ------
    ValueError
        For a distribution without a TOML form, naming the ones that have one.
    """
    name, args, kw = _frozen_parts(frozen)
    shapes = [s.strip() for s in (frozen.dist.shapes or "").split(",") if s.strip()]
    vals = dict(zip(shapes + ["loc", "scale"], args))
    vals.update(kw)
    loc, scale = float(vals.get("loc", 0.0)), float(vals.get("scale", 1.0))
    if name == "uniform":
        return Uniform(loc, loc + scale)
    if name in ("loguniform", "reciprocal") and loc == 0.0:
        return LogUniform(float(vals["a"]) * scale, float(vals["b"]) * scale)
    if name == "norm":
        return Normal(loc, scale)
    if name == "truncnorm":
        return TruncatedNormal(loc, scale, loc + float(vals["a"]) * scale, loc + float(vals["b"]) * scale)
    if name == "lognorm" and loc == 0.0:
        return LogNormal(scale, float(vals["s"]))
    raise ValueError(
        f"scipy.stats.{name}({', '.join(f'{k}={v!r}' for k, v in vals.items())}) has no TOML form in pmbc; use "
        "one of stats.uniform, stats.loguniform, stats.norm, stats.truncnorm or stats.lognorm (loc = 0), "
        "or a pmbc Distribution"
    )


def is_frozen_scipy(value: Any) -> bool:
    """Is ``value`` a frozen ``scipy.stats`` distribution?"""
    if not (hasattr(value, "dist") and hasattr(value, "ppf")):
        return False
    from scipy import stats

    return isinstance(value.dist, stats.rv_continuous)
