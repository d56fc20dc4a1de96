"""Uncertain tube parameters, their distributions and the Monte-Carlo samplers.

The paper (section 4) warns that "piezoelectric tube characteristics such as
gain and resonance frequency are prone to minor changes" and that input
shaping, eq. (5), "is heavily dependent on the correctness of the model".
This module turns that sentence into data: named uncertain parameters, each
with a distribution, sampled in fixed-size chunks.

Parameters (their meaning is fixed by :meth:`model.Tube.perturbed`):

``resonance_factor`` (lambda)
    bending frequency scale: ``a2 -> lambda^2 a2, a1 -> lambda a1, K -> lambda^2 K``.
``gain_factor`` (gamma)
    multiplies the whole plant, both outputs.
``damping_factor``
    scales ``a1`` alone.
``piston_pole`` (alpha_true, rad/s)
    the true piston-mode pole of eq. (3); the section-4 data never
    identified it. ``None`` (absent) keeps the plant of eq. (4); in tables an
    absent piston pole is NaN.
``feedthrough_factor``
    scales ``d`` alone (optional; fixed at 1 by default).

Every sampler draws points in the unit cube and maps them through each
parameter's quantile function, so random, Latin-hypercube and Sobol sampling
all use the same distributions. Chunk ``i`` draws with its own generator
``SeedSequence(seed).spawn(n_chunks)[i]`` (equivalently
``SeedSequence(seed, spawn_key=(i,))``), so a chunk's samples depend only on
the seed, the chunk size and ``i`` -- never on which worker computes it or
when. With ``lhs`` and ``sobol`` each chunk is its own independently
randomised design (a Latin hypercube / a scrambled Sobol net of
``chunk_size`` points); the union is an unbiased randomised-QMC estimate with
the chunks as replicates. Sobol nets are balanced when ``chunk_size`` is a
power of two (the default 2048).
"""

from __future__ import annotations

import hashlib
import math
import warnings
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np
from scipy import stats
from scipy.stats import qmc

from pmbc.model import ConfigError, check_keys, json_safe
from pmbc.model._checks import check_choice, check_real

__all__ = [
    "PARAMETERS",
    "SAMPLERS",
    "Distribution",
    "Fixed",
    "Uniform",
    "LogUniform",
    "Normal",
    "TruncatedNormal",
    "LogNormal",
    "Uncertainty",
    "Perturbations",
    "DEFAULT_UNCERTAINTY",
    "chunk_seed",
    "chunk_bounds",
    "n_chunks",
    "distribution_from_dict",
]

#: Uncertain parameters, in table-column order.
PARAMETERS = ("resonance_factor", "gain_factor", "damping_factor", "piston_pole", "feedthrough_factor")
#: Sampling schemes of the unit cube.
SAMPLERS = ("random", "lhs", "sobol")

# Unbounded distributions (normal, log-normal) are searched by the worst-case
# optimiser between these quantiles: +-3 sigma.
_TAIL = stats.norm.cdf(-3.0)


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
        return False

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Quantile function, vectorised over ``u`` in [0, 1]."""
        raise NotImplementedError

    def search_quantiles(self) -> tuple[float, float]:
        """Quantile range of the worst-case box (all of it when bounded, +-3 sigma if not)."""
        return (0.0, 1.0) if self.bounded else (_TAIL, 1.0 - _TAIL)

    @property
    def support(self) -> tuple[float, float]:
        lo, hi = self.search_quantiles()
        return float(self.ppf(np.array([lo]))[0]), float(self.ppf(np.array([hi]))[0])

    def to_dict(self) -> dict:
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


def chunk_seed(seed: int, chunk: int) -> np.random.SeedSequence:
    """``SeedSequence(seed).spawn(n)[chunk]`` for any ``n > chunk``, without spawning them all."""
    return np.random.SeedSequence(seed, spawn_key=(chunk,))


def n_chunks(samples: int, chunk_size: int) -> int:
    return -(-samples // chunk_size)


def chunk_bounds(chunk: int, samples: int, chunk_size: int) -> tuple[int, int]:
    """Global sample indices ``[start, stop)`` of a chunk."""
    start = chunk * chunk_size
    if not 0 <= start < samples:
        raise ValueError(f"chunk {chunk} is outside a sweep of {samples} samples in chunks of {chunk_size}")
    return start, min(start + chunk_size, samples)


def _qmc_engine(cls, d: int, rng: np.random.Generator):
    try:
        return cls(d, rng=rng)
    except TypeError:  # scipy < 1.15 names the argument ``seed``
        return cls(d, seed=rng)


def _unit_cube(sampler: str, n: int, d: int, rng: np.random.Generator) -> np.ndarray:
    if d == 0:
        return np.empty((n, 0))
    if sampler == "random":
        return rng.random((n, d))
    if sampler == "lhs":
        return _qmc_engine(qmc.LatinHypercube, d, rng).random(n)
    with warnings.catch_warnings():
        # non-power-of-two chunks (the last one) lose the net's balance, not its validity
        warnings.simplefilter("ignore", UserWarning)
        return _qmc_engine(qmc.Sobol, d, rng).random(n)


@dataclass(frozen=True)
class Perturbations:
    """One block of perturbed tubes: one entry per sample in every array.

    Also the way to give explicit, user-made perturbations to a sweep.

    Parameters
    ----------
    resonance_factor, gain_factor, damping_factor, feedthrough_factor : array (n,)
        Factors of :meth:`model.Tube.perturbed`. Non-positive entries are
        kept and evaluated as failed samples, never dropped.
    piston_pole : array (n,)
        True piston pole in rad/s; NaN where the term is absent (eq. 4).
    sample : array (n,) of int, optional
        Global sample indices (default ``0..n-1``).
    """

    resonance_factor: np.ndarray
    gain_factor: np.ndarray
    damping_factor: np.ndarray
    piston_pole: np.ndarray
    feedthrough_factor: np.ndarray | None = None
    sample: np.ndarray | None = None

    def __post_init__(self):
        arrays = {}
        n = None
        for name in PARAMETERS + ("sample",):
            v = getattr(self, name)
            if v is None:
                continue
            a = np.atleast_1d(np.asarray(v, dtype=np.int64 if name == "sample" else float))
            if a.ndim != 1:
                raise ValueError(f"{name} must be a 1-D array (one entry per sample), got shape {a.shape}")
            if n is None:
                n = a.size
            elif a.size != n:
                raise ValueError(f"{name} has {a.size} entries but resonance_factor has {n}; "
                                 "every perturbation array must have the same length")
            if name == "piston_pole":
                bad = np.isinf(a)
            elif name == "sample":
                bad = a < 0
            else:
                bad = ~np.isfinite(a)
            if np.any(bad):
                i = int(np.flatnonzero(bad)[0])
                allowed = ("finite or NaN (absent)" if name == "piston_pole"
                           else ">= 0" if name == "sample" else "finite")
                raise ValueError(f"{name}[{i}] = {a[i]!r} is not allowed; it must be {allowed}")
            a = a.copy()
            a.setflags(write=False)
            arrays[name] = a
        if not n:
            raise ValueError("Perturbations need at least one sample")
        if "feedthrough_factor" not in arrays:
            arrays["feedthrough_factor"] = np.ones(n)
        if "sample" not in arrays:
            arrays["sample"] = np.arange(n, dtype=np.int64)
        if np.unique(arrays["sample"]).size != n:
            raise ValueError("sample indices must be unique")
        for k, v in arrays.items():
            object.__setattr__(self, k, v)

    def __len__(self) -> int:
        return int(self.resonance_factor.size)

    def take(self, idx) -> Perturbations:
        """The samples at positions ``idx`` (a slice, mask or index array)."""
        return Perturbations(**{k: getattr(self, k)[idx] for k in PARAMETERS + ("sample",)})

    def columns(self) -> dict[str, np.ndarray]:
        return {k: getattr(self, k) for k in PARAMETERS}

    def digest(self) -> str:
        """SHA-256 of the arrays (identifies explicit perturbations in a run manifest)."""
        h = hashlib.sha256()
        for k in ("sample",) + PARAMETERS:
            h.update(k.encode())
            h.update(np.ascontiguousarray(getattr(self, k)).tobytes())
        return h.hexdigest()


@dataclass(frozen=True)
class Uncertainty:
    """The uncertain parameters of a drifting tube, each with a distribution.

    Defaults (the paper's tube drifting in service): resonance factor uniform
    0.95-1.05, gain factor uniform 0.8-1.2, damping factor log-uniform 0.5-2,
    true piston pole log-uniform 1-100 rad/s, feedthrough fixed.

    ``piston_pole = None`` keeps the plant of eq. (4) for every sample.
    """

    resonance_factor: Distribution = field(default_factory=lambda: Uniform(0.95, 1.05))
    gain_factor: Distribution = field(default_factory=lambda: Uniform(0.8, 1.2))
    damping_factor: Distribution = field(default_factory=lambda: LogUniform(0.5, 2.0))
    piston_pole: Distribution | None = field(default_factory=lambda: LogUniform(1.0, 100.0))
    feedthrough_factor: Distribution = field(default_factory=lambda: Fixed(1.0))

    def __post_init__(self):
        for name in PARAMETERS:
            v = getattr(self, name)
            if v is None and name == "piston_pole":
                continue
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                object.__setattr__(self, name, Fixed(v))
            elif not isinstance(v, Distribution):
                raise ValueError(f"{name} must be a Distribution (e.g. Uniform(0.9, 1.1)) "
                                 f"{'or None ' if name == 'piston_pole' else ''}, got {type(v).__name__}")


    @property
    def random_parameters(self) -> tuple[str, ...]:
        """Names of the parameters that vary (one unit-cube dimension each)."""
        return tuple(n for n in PARAMETERS
                     if getattr(self, n) is not None and not getattr(self, n).is_fixed)

    def from_unit(self, u: np.ndarray, sample: np.ndarray | None = None) -> Perturbations:
        """Map unit-cube points ``u (n, d)`` (d = len(random_parameters)) to perturbations."""
        u = np.atleast_2d(np.asarray(u, float))
        names = self.random_parameters
        if u.shape[1] != len(names):
            raise ValueError(f"u has {u.shape[1]} columns but there are {len(names)} random parameters {names}")
        n = u.shape[0]
        cols = {}
        for name in PARAMETERS:
            dist = getattr(self, name)
            if dist is None:
                cols[name] = np.full(n, np.nan)
            elif dist.is_fixed:
                cols[name] = np.full(n, dist.value)
            else:
                cols[name] = dist.ppf(u[:, names.index(name)])
        return Perturbations(**cols, sample=sample)

    def sample_chunk(self, chunk: int, samples: int, chunk_size: int, seed: int,
                     sampler: str = "random") -> Perturbations:
        """The samples of chunk ``chunk`` of a sweep (see the module notes on seeding)."""
        check_choice("sampler", sampler, SAMPLERS)
        start, stop = chunk_bounds(chunk, samples, chunk_size)
        rng = np.random.default_rng(chunk_seed(seed, chunk))
        u = _unit_cube(sampler, stop - start, len(self.random_parameters), rng)
        return self.from_unit(u, sample=np.arange(start, stop, dtype=np.int64))

    def sample(self, n: int, seed: int = 0, sampler: str = "random") -> Perturbations:
        """``n`` samples as one chunk (convenience for interactive use)."""
        return self.sample_chunk(0, n, n, seed, sampler)

    def to_dict(self) -> dict:
        return {n: (None if getattr(self, n) is None else getattr(self, n).to_dict()) for n in PARAMETERS}

    @classmethod
    def from_dict(cls, table: dict | None) -> Uncertainty:
        """The ``[uncertainty]`` table of a TOML file.

        Each key is a parameter name; its value is a table
        ``{distribution = "uniform", low = .., high = ..}`` (``loguniform``:
        low, high; ``normal``: mean, std; ``truncnormal``: mean, std, low,
        high; ``lognormal``: median, sigma; ``fixed``: value), a bare number
        (fixed) or ``"none"`` (piston pole only: absent, eq. 4). Parameters
        not named keep their defaults.

        Raises
        ------
        ConfigError
            One clear message for the first bad entry (unknown parameter with
            a did-you-mean hint, inverted bounds, non-positive spread, ...).
        """
        table = {} if table is None else table
        check_keys("uncertainty", table, PARAMETERS)
        kw = {}
        for name, value in table.items():
            path = f"uncertainty.{name}"
            dist = distribution_from_dict(path, value)
            if dist is None and name != "piston_pole":
                raise ConfigError(f"{path} cannot be absent; only piston_pole can be \"none\" "
                                  f"(fix a factor with e.g. {name} = 1.0)", key=path)
            kw[name] = dist
        return cls(**kw)


#: The issue's default drift of the paper's tube.
DEFAULT_UNCERTAINTY = Uncertainty()
