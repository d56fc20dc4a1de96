"""The spec and result of co-tuning the damping and tracking loops (:mod:`tuning.cotune` runs it).

:class:`CotuneSpec` validates the objective, the outer-loop family, the
constraints and the search box; :class:`CotuneResult` is the verified,
JSON-safe outcome. The constants here are shared with the NLP of
:mod:`tuning.cotune_problem`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from pmbc.model import json_safe
from pmbc.model._checks import check_choice, check_int, check_real
from pmbc.model.twoloop import FAMILIES, TrackingDesign

from .spec import check_range

__all__ = ["CotuneSpec", "CotuneResult", "COTUNE_OBJECTIVES"]

#: Spec fields that only set bounds of the decision variables or drive the starts: a
#: :class:`CotuneProblem` built for one spec serves every spec that differs only in these.
BOUND_FIELDS = frozenset({"max_rms_error", "min_damping_db", "tune_inner", "require_converged", "k_i_bounds", "k_p_bounds",
                          "rolloff_bounds", "g_bounds", "r_c_over_r_bounds", "alpha_bounds", "n_starts",
                          "seed"})

#: Objectives of :class:`CotuneSpec`.
COTUNE_OBJECTIVES = ("tracking", "weighted", "damping")
#: Relative tightening of the bounds inside the NLP (verification checks the untightened ones).
BACKOFF = 1e-3
#: Weight of the epigraph variable the objective does not name (ln|.|^2 units).
TIE_WEIGHT = 1e-4
#: Band (normalised frequency) where the margin peaks crowd; extra grid points there.
BAND = (0.5, 2.0)
#: Tightening rounds after a verification that misses a grid-bounded constraint between grid
#: points, and the extra relative tightening (on top of the observed miss) of each.
TIGHTEN_ROUNDS, TIGHTEN_EXTRA = 3, 2e-3


@dataclass(frozen=True)
class CotuneSpec:
    """What the co-tuning optimises and which constraints every design must meet.

    Parameters
    ----------
    objective : {"tracking", "weighted", "damping"}
        See the module notes.
    family : {"integral", "pi", "none"}
        Outer controller family (:data:`model.twoloop.FAMILIES`); ``none`` tunes
        the damping loop alone for tracking (feedforward only).
    weight : float
        ``w`` of the weighted objective, in (0, 1).
    max_rms_error : float or None
        Worst-case rms error bound (relative to the amplitude), required by
        ``damping``, optional otherwise.
    min_damping_db : float or None
        Worst-case inner-loop damping bound (dB), optional (the other
        epsilon-constraint of :mod:`tuning.pareto`).
    tune_inner : bool
        Optimise ``(g, r_c/r, alpha)`` too (True) or keep the start's inner design.
    min_outer_modulus_margin, min_inner_modulus_margin : float
        ``1/max|S|`` of each loop broken with the other closed, in [0, 1).
    min_decay_rate : float
        Every pole of both loops closed left of ``-min_decay_rate`` (1/s), >= 0.
    max_noise_gain : float or None
        ``max |n_d -> q|`` (charge per unit tip-sensor noise) on the grid.
    max_controller_effort : float or None
        ``max |n_v -> q|`` (C/V, the inner loop's ``|K S|``) on the grid.
    max_sensitivity : float or None
        Tracking-aware damping loop: ``max |S(jw)| <= max_sensitivity`` of the
        damping loop (``S = 1/(1 + L)``, ``L = -sign K G_v``) from DC to
        ``sensitivity_band_hz`` (default 400 Hz: the tenth harmonic of the 40 Hz
        scan), on the band grid plus every scan harmonic below it.
    sensitivity_band_hz : float
        Upper edge of that band, Hz, > 0.
    feedback_sign : {+1, -1}
        Inner sign (``q = u + sign K v2``).
    k_i_bounds, k_p_bounds, rolloff_bounds : (float, float)
        Search box of the outer parameters (``k_i`` 1/s per unit gain, ``w_r`` rad/s).
    g_bounds, r_c_over_r_bounds, alpha_bounds : (float, float)
        Search box of the inner knobs (as :class:`TuningSpec`).
    grid_min, grid_max, grid_points : float, float, int
        Log grid of the margin and damping constraints, normalised by the resonance.
    band_points : int
        Extra log-spaced points over :data:`BAND` (0.5-2 x resonance).
    n_starts, seed, max_iter : int
    require_converged : bool
        Accept only IPOPT-converged points (default). False also accepts a
        verified point at the iteration limit (its status says so): for flat
        problems such as the tracking end of the damping loop alone, whose
        optimum runs to the bound of small ``g``.
    """

    objective: str = "tracking"
    family: str = "integral"
    weight: float = 0.5
    max_rms_error: float | None = None
    min_damping_db: float | None = None
    tune_inner: bool = True
    min_outer_modulus_margin: float = 0.5
    min_inner_modulus_margin: float = 0.35
    min_decay_rate: float = 0.1
    max_noise_gain: float | None = None
    max_controller_effort: float | None = None
    max_sensitivity: float | None = None
    sensitivity_band_hz: float = 400.0
    feedback_sign: int = 1
    k_i_bounds: tuple = (1.0, 1e5)
    k_p_bounds: tuple = (1e-4, 10.0)
    rolloff_bounds: tuple = (10.0, 1e5)
    g_bounds: tuple = (0.1, 20.0)
    r_c_over_r_bounds: tuple = (1.0, 1e4)
    alpha_bounds: tuple = (1.0, 1e4)
    grid_min: float = 1e-3
    grid_max: float = 1e2
    grid_points: int = 30
    band_points: int = 30
    n_starts: int = 3
    seed: int = 0
    max_iter: int = 300
    require_converged: bool = True

    def __post_init__(self):
        s = object.__setattr__
        check_choice("objective", self.objective, COTUNE_OBJECTIVES)
        check_choice("family", self.family, tuple(f for f in FAMILIES))
        s(self, "weight", check_real("weight", self.weight, lo=0.0, hi=1.0, hi_open=True))
        if self.max_rms_error is not None:
            s(self, "max_rms_error", check_real("max_rms_error", self.max_rms_error, lo=0.0))
        if self.min_damping_db is not None:
            s(self, "min_damping_db", check_real("min_damping_db", self.min_damping_db, lo=0.0))
        if self.objective == "damping" and self.max_rms_error is None:
            raise ValueError("objective 'damping' needs max_rms_error (the tracking bound), got None")
        if not isinstance(self.require_converged, bool):
            raise ValueError(f"require_converged must be True or False, got {self.require_converged!r}")
        if not isinstance(self.tune_inner, bool):
            raise ValueError(f"tune_inner must be True or False, got {self.tune_inner!r}")
        if self.family == "none" and not self.tune_inner:
            raise ValueError("family 'none' with tune_inner=False leaves nothing to tune")
        for name in ("min_outer_modulus_margin", "min_inner_modulus_margin"):
            s(self, name, check_real(name, getattr(self, name), lo=0.0, lo_open=False, hi=1.0, hi_open=True))
        s(self, "min_decay_rate", check_real("min_decay_rate", self.min_decay_rate, lo=0.0, lo_open=False))
        s(self, "sensitivity_band_hz", check_real("sensitivity_band_hz", self.sensitivity_band_hz, lo=0.0))
        for name in ("max_noise_gain", "max_controller_effort", "max_sensitivity"):
            if getattr(self, name) is not None:
                s(self, name, check_real(name, getattr(self, name), lo=0.0))
        if isinstance(self.feedback_sign, (bool, np.bool_)):
            raise ValueError(f"feedback_sign must be +1 or -1, got the boolean {self.feedback_sign!r}")
        s(self, "feedback_sign", int(check_choice("feedback_sign", self.feedback_sign, (1, -1))))
        for name in ("k_i_bounds", "k_p_bounds", "rolloff_bounds", "g_bounds", "r_c_over_r_bounds",
                     "alpha_bounds"):
            s(self, name, check_range(name, getattr(self, name)))
        s(self, "grid_min", check_real("grid_min", self.grid_min, lo=0.0))
        s(self, "grid_max", check_real("grid_max", self.grid_max, lo=self.grid_min))
        s(self, "grid_points", check_int("grid_points", self.grid_points, lo=2, hi=10_000))
        s(self, "band_points", check_int("band_points", self.band_points, lo=0, hi=10_000))
        s(self, "n_starts", check_int("n_starts", self.n_starts, lo=1, hi=100))
        s(self, "seed", check_int("seed", self.seed, lo=0))
        s(self, "max_iter", check_int("max_iter", self.max_iter, lo=1))

    @property
    def n_outer(self) -> int:
        """Number of outer-loop variables of the family."""
        return {"none": 0, "integral": 1, "pi": 3}[self.family]

    def replace(self, **changes) -> CotuneSpec:
        """A copy with some fields changed (validated again)."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d.update(changes)
        return CotuneSpec(**d)

    def to_dict(self) -> dict:
        """JSON-safe dict of every field."""
        return json_safe({f.name: getattr(self, f.name) for f in fields(self)})


@dataclass(frozen=True)
class CotuneResult:
    """A co-tuned, verified two-loop design.

    Attributes
    ----------
    design : model.twoloop.TrackingDesign
    worst_rms_error : float
        Verified worst-case rms error over the scenario tubes (relative).
    median_rms_error : float
        Median over the scenario tubes.
    damping_db : float
        Verified worst-case inner-loop damping over the scenario tubes (dB).
    worst_case : dict
        Worst over the tubes of every verified figure (margins of both loops,
        decay rate, noise gain, disk margin), with ``stable`` for all tubes.
    per_loop : dict
        ``{"inner": {...}, "outer": {...}}`` with ``stable``, ``modulus_margin``,
        ``gain_margin_db``, ``phase_margin_deg`` (worst over the tubes).
    solver : dict
        status, iterations, seconds, starts tried/verified.
    spec : CotuneSpec
    """

    design: TrackingDesign
    worst_rms_error: float
    median_rms_error: float
    damping_db: float
    worst_case: dict
    per_loop: dict
    solver: dict
    spec: CotuneSpec

    def design_entry(self) -> dict:
        """The ``tuning.json`` entry of a two-loop design (issue 13's contract).

        ``structure: "tracking"``, the inner design fields, ``sign``, ``outer: {family,
        params, num, den}``, ``feedforward: "nominal_inverse"``, ``loops: {inner, outer}``
        each ``{stable, modulus_margin, gain_margin_db, phase_margin_deg}`` (worst over
        the scenario tubes) and ``worst_case``.
        """
        return json_safe({**self.design.to_dict(), "loops": self.per_loop, "worst_case": self.worst_case})

    def to_dict(self) -> dict:
        """JSON-safe summary: design, figures, per-loop margins, solver statistics, spec."""
        return json_safe({"design": self.design.to_dict(), "worst_rms_error": self.worst_rms_error,
                          "median_rms_error": self.median_rms_error, "damping_db": self.damping_db,
                          "worst_case": self.worst_case, "per_loop": self.per_loop, "solver": self.solver,
                          "spec": self.spec.to_dict()})
