"""The tuning specification: what "best" means and which constraints bind.

A :class:`TuningSpec` is a frozen, validated description of one optimisation
problem over the designer's knobs of the PMBC controller (section 5 of the
paper): the shunt coupling gain ``g``, the shunt damping ``r_c`` (as a
multiple of the tube's ``r``) and the augmentation pole ``alpha`` of eq. (7).
The paper picks ``g = 1.6, r_c = 40 r, alpha = 10`` by hand; pmbc picks them
by maximising damping under hard stability constraints.

Frequencies of the solver's grid are *normalised by the bending resonance*
(``z = w / w_0``), so the same spec serves any tube; the high-frequency point
of the roll-off constraint is likewise a multiple of the resonance.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from pmbc.model import ConfigError, check_keys, json_safe
from pmbc.model._checks import check_choice, check_int, check_real

__all__ = ["TuningSpec", "OBJECTIVES", "BAND", "solver_grid", "dense_grid", "check_range"]

#: Largest solver grid (grid_points, band_points): far above any useful grid, below running out of memory.
MAX_GRID_POINTS = 10_000

#: Objectives: ``damping_db`` maximises the resonance-peak reduction of the tip
#: displacement, ``20 log10(max|G_dq| / max|T_d|)`` (the paper's "about 25 dB",
#: section 5.3); ``damping_ratio`` maximises the damping ratio of the
#: least-damped closed-loop pole.
OBJECTIVES = ("damping_db", "damping_ratio")

#: The band around the resonance (normalised frequency) where the closed-loop
#: peaks crowd; the solver's grid is geometric and denser there.
BAND = (0.25, 4.0)


def check_range(name: str, value: Any, strict: bool = True) -> tuple[float, float]:
    """Validate a ``(low, high)`` pair of positive finite numbers, ``low < high`` (``<=`` if not strict).

    Parameters
    ----------
    name : str
        The field name, for the error message.
    value : pair
        The ``(low, high)`` pair to check.
    strict : bool
        Whether ``low == high`` is rejected.

    Returns
    -------
    tuple of float
        ``(low, high)`` as floats.

    Raises
    ------
    ValueError
        Naming the field, the value and what is allowed.
    """
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
        raise ValueError(f"{name} must be a pair (low, high) of positive numbers, got {value!r}")
    lo = check_real(f"{name}[0]", value[0], lo=0.0)
    hi = check_real(f"{name}[1]", value[1], lo=0.0)
    if lo > hi or (strict and lo == hi):
        rel = "<" if strict else "<="
        raise ValueError(f"{name} = ({lo:g}, {hi:g}) is inverted or empty; it must satisfy low {rel} high")
    return (lo, hi)


def _optional_positive(name: str, value: Any) -> float | None:
    if value is None:
        return None
    return check_real(name, value, lo=0.0)


@dataclass(frozen=True)
class TuningSpec:
    """What to optimise and which constraints every tuned design must meet.

    Parameters
    ----------
    objective : {"damping_db", "damping_ratio"}
        ``damping_db`` (default): maximise the resonance-peak reduction of the
        tip displacement, ``20 log10(max|G_dq| / max|T_d|)`` over all
        frequencies including DC (section 5.3, Fig. 4); for a set of tubes the
        worst case is maximised. ``damping_ratio``: maximise the damping
        ratio of the least-damped closed-loop pole.
    feedback_sign : {+1, -1}
        ``q = r + sign K v2`` (see :class:`model.ClosedLoop`). +1 (default)
        stabilises the paper's design; -1 is eq. (11) as printed.
    min_decay_rate : float
        Every closed-loop pole must lie left of ``-min_decay_rate`` (1/s),
        >= 0 (default 0.1: time constants up to 10 s, which leaves room for
        a true piston pole near 1 rad/s that no controller moves far).
    min_modulus_margin : float
        ``1 / max|S| >=`` this, in [0, 1); 0 disables. ``S = 1/(1 + L)``,
        including ``w = 0`` (the paper's loop has its worst point at DC).
    min_gain_margin_db : float
        ``|gain_margin_db| >=`` this (dB), >= 0; 0 disables. The gain margin
        is the destabilising gain factor nearest to 1 (either direction).
    min_phase_margin_deg : float
        ``|phase_margin_deg| >=`` this (degrees), in [0, 180); 0 disables.
    max_controller_effort : float or None
        ``max|K S|`` (C/V, charge per volt of sensor noise) must not exceed
        this; None: no bound.
    max_hf_gain : float or None
        ``|K(j w_hf)|`` (C/V) at ``w_hf = hf_factor * resonance`` must not
        exceed this (the paper's controller rolls off, eq. 10); None: no bound.
    hf_factor : float
        Where the roll-off is measured, as a multiple of the resonance, > 1.
    g_bounds, r_c_over_r_bounds, alpha_bounds : (float, float)
        Search box of the knobs (``alpha`` in rad/s); each ``0 < low < high``.
    c_t : float
        Nominal tube capacitance (F) of eq. (10); fixed, not optimised
        (it only rescales ``g^2``).
    grid_min, grid_max : float
        Range of the solver's log-spaced frequency grid, normalised by the
        resonance (``0 < grid_min < grid_max``). DC is always added.
    grid_points : int
        Log-spaced points over ``[grid_min, grid_max]``, >= 2.
    band_points : int
        Extra geometric points over :data:`BAND` (0.25-4 x resonance), >= 0.
    dense_factor : int
        Verification evaluates every grid constraint on a grid this many times
        denser than the solver's, >= 2 (default 10).
    n_starts : int
        Number of seeded starting points, >= 1 (default 4: on the paper's
        tube about two thirds of the starts reach the best optimum).
    seed : int
        Seed of the starting points (``numpy.random.SeedSequence``), >= 0.
    max_exchange_rounds : int
        Re-solves with violating frequencies (or gains, phases) added, >= 0.
    max_iter : int
        IPOPT iteration limit per solve, >= 1.
    objective_tol_db : float
        Largest accepted gap between the solver's (grid) damping and the
        verified damping of the model core, dB, > 0.
    """

    objective: str = "damping_db"
    feedback_sign: int = 1
    min_decay_rate: float = 0.1
    min_modulus_margin: float = 0.5
    min_gain_margin_db: float = 6.0
    min_phase_margin_deg: float = 45.0
    max_controller_effort: float | None = None
    max_hf_gain: float | None = None
    hf_factor: float = 10.0
    g_bounds: tuple = (0.1, 20.0)
    r_c_over_r_bounds: tuple = (1.0, 1e4)
    alpha_bounds: tuple = (1.0, 1e4)
    c_t: float = 10e-9
    grid_min: float = 1e-3
    grid_max: float = 1e2
    grid_points: int = 20
    band_points: int = 30
    dense_factor: int = 10
    n_starts: int = 4
    seed: int = 0
    max_exchange_rounds: int = 8
    max_iter: int = 300
    objective_tol_db: float = 1e-3

    def __post_init__(self):
        s = object.__setattr__
        s(self, "objective", check_choice("objective", self.objective, OBJECTIVES))
        if isinstance(self.feedback_sign, (bool, np.bool_)):  # True == 1 would slip through check_choice
            raise ValueError(f"feedback_sign must be +1 or -1, got the boolean {self.feedback_sign!r}")
        s(self, "feedback_sign", int(check_choice("feedback_sign", self.feedback_sign, (1, -1))))
        s(self, "min_decay_rate", check_real("min_decay_rate", self.min_decay_rate, lo=0.0, lo_open=False))
        s(self, "min_modulus_margin", check_real("min_modulus_margin", self.min_modulus_margin,
                                                 lo=0.0, lo_open=False, hi=1.0, hi_open=True))
        s(self, "min_gain_margin_db", check_real("min_gain_margin_db", self.min_gain_margin_db,
                                                 lo=0.0, lo_open=False, hi=60.0))
        s(self, "min_phase_margin_deg", check_real("min_phase_margin_deg", self.min_phase_margin_deg,
                                                   lo=0.0, lo_open=False, hi=180.0, hi_open=True))
        s(self, "max_controller_effort", _optional_positive("max_controller_effort", self.max_controller_effort))
        s(self, "max_hf_gain", _optional_positive("max_hf_gain", self.max_hf_gain))
        s(self, "hf_factor", check_real("hf_factor", self.hf_factor, lo=1.0))
        s(self, "g_bounds", check_range("g_bounds", self.g_bounds))
        s(self, "r_c_over_r_bounds", check_range("r_c_over_r_bounds", self.r_c_over_r_bounds))
        s(self, "alpha_bounds", check_range("alpha_bounds", self.alpha_bounds))
        s(self, "c_t", check_real("c_t", self.c_t, lo=0.0))
        s(self, "grid_min", check_real("grid_min", self.grid_min, lo=0.0))
        s(self, "grid_max", check_real("grid_max", self.grid_max, lo=0.0))
        if not self.grid_min < self.grid_max:
            raise ValueError(
                f"grid_min = {self.grid_min:g} must be < grid_max = {self.grid_max:g} "
                "(the frequency grid would be empty)"
            )
        # upper bounds: every grid point is a constraint row of the NLP (a typo of 1e8 ends in std::bad_alloc)
        s(self, "grid_points", check_int("grid_points", self.grid_points, lo=2, hi=MAX_GRID_POINTS))
        s(self, "band_points", check_int("band_points", self.band_points, lo=0, hi=MAX_GRID_POINTS))
        s(self, "dense_factor", check_int("dense_factor", self.dense_factor, lo=2, hi=1000))
        s(self, "n_starts", check_int("n_starts", self.n_starts, lo=1, hi=1000))
        s(self, "seed", check_int("seed", self.seed, lo=0))
        s(self, "max_exchange_rounds", check_int("max_exchange_rounds", self.max_exchange_rounds, lo=0, hi=100))
        s(self, "max_iter", check_int("max_iter", self.max_iter, lo=1))
        s(self, "objective_tol_db", check_real("objective_tol_db", self.objective_tol_db, lo=0.0))

    # ------------------------------------------------------------------ helpers
    @property
    def log_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Box of the scaled variables ``(ln g, ln r_c/r, ln alpha)``."""
        b = (self.g_bounds, self.r_c_over_r_bounds, self.alpha_bounds)
        return np.log([lo for lo, _ in b]), np.log([hi for _, hi in b])

    @property
    def min_gain_margin(self) -> float:
        """The gain-margin bound as a ratio (> 1), ``10**(dB/20)``."""
        return 10.0 ** (self.min_gain_margin_db / 20.0)

    def replace(self, **changes: Any) -> TuningSpec:
        """A copy with some fields changed (validated again)."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d.update(changes)
        return TuningSpec(**d)

    def to_dict(self) -> dict:
        """The spec (every field; :meth:`from_dict` reads it back) as a JSON-safe dict.

        Returns
        -------
        dict
            One entry per field (numpy values as plain numbers and lists, NaN/inf as strings).
        """
        return json_safe({f.name: getattr(self, f.name) for f in fields(self)})

    @classmethod
    def from_dict(cls, table: Mapping[str, Any], section: str = "tuning") -> TuningSpec:
        """Build a spec from the ``[tuning]`` table of a TOML config.

        Unknown keys raise :class:`model.ConfigError` with a did-you-mean hint;
        wrong types or ranges raise it naming the key. Missing keys keep their
        defaults; ``max_controller_effort`` / ``max_hf_gain`` are unbounded
        when absent.
        """
        names = [f.name for f in fields(cls)]
        check_keys(section, table, names)
        values = {}
        for key, v in table.items():
            if key.endswith("_bounds") and isinstance(v, list):
                v = tuple(v)
            if isinstance(v, float) and math.isinf(v) and key in ("max_controller_effort", "max_hf_gain"):
                v = None
            values[key] = v
        try:
            return cls(**values)
        except ValueError as exc:
            first = re.split(r"[\s\[=]", str(exc), maxsplit=1)[0]
            bad = first if first in names else None
            raise ConfigError(f"[{section}] {exc}", key=f"{section}.{bad}" if bad else section) from None


def solver_grid(spec: TuningSpec) -> np.ndarray:
    """The solver's normalised frequency grid: DC, a log grid and the resonance band."""
    return _grid(spec, 1)


def dense_grid(spec: TuningSpec) -> np.ndarray:
    """The verification grid, ``spec.dense_factor`` times denser than :func:`solver_grid`."""
    return _grid(spec, spec.dense_factor)


def _grid(spec: TuningSpec, factor: int) -> np.ndarray:
    parts = [np.zeros(1), np.geomspace(spec.grid_min, spec.grid_max, factor * spec.grid_points)]
    if spec.band_points:
        parts.append(np.geomspace(BAND[0], BAND[1], factor * spec.band_points))
    return np.unique(np.concatenate(parts))
