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
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pmbc.model import ConfigError, check_keys
from pmbc.model._checks import check_choice

from .distributions import (
    Distribution,
    Fixed,
    LogNormal,
    LogUniform,
    Normal,
    TruncatedNormal,
    Uniform,
    distribution_from_dict,
    from_scipy,
    is_frozen_scipy,
)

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
    "from_scipy",
]

#: Uncertain parameters, in table-column order.
PARAMETERS = ("resonance_factor", "gain_factor", "damping_factor", "piston_pole", "feedthrough_factor")
#: Sampling schemes of the unit cube.
SAMPLERS = ("random", "lhs", "sobol")

def chunk_seed(seed: int, chunk: int) -> np.random.SeedSequence:
    """``SeedSequence(seed).spawn(n)[chunk]`` for any ``n > chunk``, without spawning them all."""
    return np.random.SeedSequence(seed, spawn_key=(chunk,))


def n_chunks(samples: int, chunk_size: int) -> int:
    """Number of chunks of ``chunk_size`` samples that hold ``samples`` (the last may be short)."""
    return -(-samples // chunk_size)


def chunk_bounds(chunk: int, samples: int, chunk_size: int) -> tuple[int, int]:
    """Global sample indices ``[start, stop)`` of chunk ``chunk`` of ``samples`` in chunks of ``chunk_size``."""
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
    from scipy.stats import qmc  # here, not at import: a worker sampling "random" chunks never needs it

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
                raise ValueError(f"{name}[{i}] = {a[i].item()!r} is not allowed; it must be {allowed}")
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

    def columns(self) -> dict[str, Any]:
        """The keyword arguments of :meth:`model.Tube.perturbed` for these samples.

        An absent piston pole (NaN in every sample) is ``piston_pole=None``,
        as ``Tube.perturbed`` expects. A mix of present and absent poles
        cannot be one batched tube: split it first.

        Raises
        ------
        ValueError
            When some samples have a piston pole and others do not.
        """
        out = {k: getattr(self, k) for k in PARAMETERS}
        absent = np.isnan(self.piston_pole)
        if absent.all():
            out["piston_pole"] = None
        elif absent.any():
            raise ValueError(
                f"{int(absent.sum())} of {len(self)} samples have no piston pole (NaN) and the others have one; "
                "a batched tube has one structure: split with p.take(np.isnan(p.piston_pole)) and its complement"
            )
        return out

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
    Each parameter takes a :class:`Distribution`, a number (fixed) or a
    frozen ``scipy.stats`` distribution with a TOML form (:func:`from_scipy`).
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
            elif is_frozen_scipy(v):
                object.__setattr__(self, name, from_scipy(v))
            elif not isinstance(v, Distribution):
                raise ValueError(f"{name} must be a Distribution (e.g. Uniform(0.9, 1.1)) "
                                 f"{'or None ' if name == 'piston_pole' else ''}, got {type(v).__name__}")


    @classmethod
    def only(cls, **varying: Any) -> Uncertainty:
        """Only the named parameters vary; every other one is nominal.

        Nominal means factor 1 and no piston term (the plant of eq. 4), so
        ``Uncertainty.only(resonance_factor=Uniform(0.95, 1.05))`` is "only
        resonance drift".

        Parameters
        ----------
        **varying
            Parameter name -> Distribution, number or frozen ``scipy.stats``
            distribution (names from :data:`PARAMETERS`).
        """
        check_keys("Uncertainty.only", varying, PARAMETERS)
        base = {n: Fixed(1.0) for n in PARAMETERS}
        base["piston_pole"] = None
        return cls(**{**base, **varying})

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
        """The samples of chunk ``chunk`` of a sweep (see the module notes on seeding).

        Parameters
        ----------
        chunk : int
            0-based chunk index.
        samples, chunk_size : int
            Size of the whole sweep and of its chunks.
        seed : int
            Seed of the sweep; chunk ``i`` draws from ``SeedSequence(seed, spawn_key=(i,))``.
        sampler : {"random", "lhs", "sobol"}
        """
        check_choice("sampler", sampler, SAMPLERS)
        start, stop = chunk_bounds(chunk, samples, chunk_size)
        rng = np.random.default_rng(chunk_seed(seed, chunk))
        u = _unit_cube(sampler, stop - start, len(self.random_parameters), rng)
        return self.from_unit(u, sample=np.arange(start, stop, dtype=np.int64))

    def sample(self, n: int, seed: int = 0, sampler: str = "random") -> Perturbations:
        """``n`` samples as one chunk (convenience for interactive use).

        Parameters
        ----------
        n : int
        seed : int
        sampler : {"random", "lhs", "sobol"}
        """
        return self.sample_chunk(0, n, n, seed, sampler)

    def to_dict(self) -> dict:
        """The ``[uncertainty]`` TOML table (None for an absent piston pole)."""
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
