"""The spec and result types of robust input shaping (:mod:`tuning.shaping` designs and verifies).

:class:`ShapingSpec` validates what the program minimises and its bounds;
:class:`ShapingResult` and :class:`ShapingVerification` are the JSON-safe
outcomes; :class:`ShapingError` carries a solver status that is not ``optimal``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from pmbc.model import ConfigError, check_keys, json_safe
from pmbc.model._checks import check_bool, check_choice, check_real
from pmbc.model.feedforward import Feedforward

__all__ = ["OBJECTIVES", "ERRORS", "ShapingSpec", "ShapingError", "ConstraintReport", "ShapingResult",
           "Distribution", "ShapingVerification"]

#: Statistics of the per-tube error that can be minimised.
OBJECTIVES = ("worst", "mean", "cvar")
#: Which error: absolute ``y - f_d`` or shape ``y/g* - f_d``.
ERRORS = ("absolute", "shape")

#: A constraint counts as active when its value is within this fraction of its bound.
ACTIVE_TOL = 1e-4

#: Each solver's names for the stopping tolerances of :attr:`ShapingSpec.accuracy`.
_TOLERANCE_OPTIONS = {
    "CLARABEL": ("tol_gap_abs", "tol_gap_rel", "tol_feas"),
    "ECOS": ("abstol", "reltol", "feastol"),
    "SCS": ("eps_abs", "eps_rel"),
}


def _opt_pos(name: str, value: Any) -> float | None:
    return None if value is None else check_real(name, value, lo=0.0)


@dataclass(frozen=True)


class ShapingSpec:
    """What the robust shaping minimises and under which bounds.

    Parameters
    ----------
    objective : {"worst", "mean", "cvar"}
        Statistic over the training tubes of the per-tube rms error.
    error : {"absolute", "shape"}
        ``y - f_d``, or ``y/g* - f_d`` after the static gain recalibration.
    beta : float
        CVaR level in (0, 1): the mean of the worst ``1 - beta`` share (0.9).
    max_charge : float or None
        Bound on the peak tube charge of the nominal model, C (> 0).
    max_voltage : float or None
        Bound on the peak drive voltage ``q / c_t``, V (> 0); combined with
        ``max_charge`` the tighter one binds.
    c_t : float
        Tube capacitance in F for ``max_voltage`` (10 nF, section 5).
    max_slew : float or None
        Bound on the peak charge rate ``|dq/dt|``, C/s (> 0).
    hf_cutoff_hz, max_hf_rms : float or None
        Bound (C rms) on the input content at harmonics above the cut-off
        frequency (Hz); both or neither.
    solver : str
        A cvxpy conic solver name (``"CLARABEL"``, ``"SCS"``, ``"ECOS"`` ...),
        one of ``cvxpy.installed_solvers()``.
    accuracy : float
        Stopping tolerance handed to CLARABEL, ECOS or SCS (gap and
        feasibility), in (0, 0.1]; other solvers keep their defaults.
    working_set : bool
        Worst-case objective only: solve on a growing working set of the
        worst tubes until every training tube meets the subset's bound
        (the same optimum, to a relative max(1e-6, 100 accuracy)). Measured
        (benchmarks/bench_shaping.py): 3-4x faster for the absolute error
        and for 1000 tubes, but CLARABEL's time on some subsets of the shape
        program is erratic (up to 4x slower at 200 tubes), so the default
        (False) solves the program over all tubes at once.
    """

    objective: str = "worst"
    error: str = "shape"
    beta: float = 0.9
    max_charge: float | None = None
    max_voltage: float | None = None
    c_t: float = 10e-9
    max_slew: float | None = None
    hf_cutoff_hz: float | None = None
    max_hf_rms: float | None = None
    solver: str = "CLARABEL"
    accuracy: float = 1e-8
    working_set: bool = False

    def __post_init__(self):
        check_choice("objective", self.objective, OBJECTIVES)
        check_choice("error", self.error, ERRORS)
        object.__setattr__(self, "beta", check_real("beta", self.beta, lo=0.0, hi=1.0, hi_open=True))
        for name in ("max_charge", "max_voltage", "max_slew", "hf_cutoff_hz", "max_hf_rms"):
            object.__setattr__(self, name, _opt_pos(name, getattr(self, name)))
        object.__setattr__(self, "c_t", check_real("c_t", self.c_t, lo=0.0))
        object.__setattr__(self, "accuracy", check_real("accuracy", self.accuracy, lo=0.0, hi=0.1))
        object.__setattr__(self, "working_set", check_bool("working_set", self.working_set))
        if (self.hf_cutoff_hz is None) != (self.max_hf_rms is None):
            raise ValueError("hf_cutoff_hz and max_hf_rms go together: give both (a cut-off in Hz and an "
                             "rms bound in C) or neither")
        if not isinstance(self.solver, str) or not self.solver:
            raise ValueError(f"solver must be a cvxpy solver name such as 'CLARABEL', got {self.solver!r}")
        object.__setattr__(self, "solver", self.solver.upper())

    @property
    def charge_bound(self) -> float | None:
        """The peak-charge bound in C implied by ``max_charge`` and ``max_voltage``."""
        b = [v for v in (self.max_charge, None if self.max_voltage is None else self.max_voltage * self.c_t)
             if v is not None]
        return min(b) if b else None

    def replace(self, **changes) -> ShapingSpec:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def to_dict(self) -> dict:
        """The spec as JSON-safe values."""
        return json_safe({f.name: getattr(self, f.name) for f in fields(self)})

    @classmethod
    def from_dict(cls, table: Mapping[str, Any], section: str = "shaping") -> ShapingSpec:
        """From a TOML table (unknown keys are errors naming the section)."""
        check_keys(section, table, [f.name for f in fields(cls)])
        try:
            return cls(**dict(table))
        except (ValueError, TypeError) as exc:
            raise ConfigError(f"[{section}] {exc}", key=section) from None


class ShapingError(RuntimeError):
    """The convex program did not end with a trustworthy optimum.

    Attributes
    ----------
    status : str
        cvxpy's status (``"infeasible"``, ``"optimal_inaccurate"``, ``"solver_error"``, ...).
    solver : str
        The solver that was asked.
    """

    def __init__(self, message: str, status: str, solver: str):
        super().__init__(message)
        self.status = status
        self.solver = solver


@dataclass(frozen=True)


class ConstraintReport:
    """One waveform constraint at the design: bound, attained value, whether it binds."""

    name: str
    bound: float
    value: float
    active: bool

    def to_dict(self) -> dict:
        """The report as JSON-safe values."""
        return json_safe({f.name: getattr(self, f.name) for f in fields(self)})


@dataclass(frozen=True)


class ShapingResult:
    """A robust feedforward design and how it was found.

    Attributes
    ----------
    signal : model.Feedforward
        The designed input (label ``"robust"``).
    eq5 : model.Feedforward
        Eq. (5) on the nominal model, the baseline.
    nominal_response : ndarray (n_h,) complex
        The nominal model's reference -> tip response at each harmonic
        (``eq5 = target / nominal_response``).
    spec : ShapingSpec
    closed_loop : bool
        Whether the design is for the given closed loop (else the open loop ``G_dq``).
    n_train : int
        Training tubes used (stable loops only).
    n_dropped_unstable : int
        Training tubes dropped because their closed loop is unstable (no steady state).
    solver, status : str
    seconds : float
        Wall time of building and solving the program(s).
    n_solves : int
        Conic solves (more than one with the working set of the worst-case objective).
    n_working : int
        Tubes in the last program (all of them without a working set).
    objective_value : float
        The chosen statistic of the chosen error over the training tubes,
        recomputed exactly from :attr:`signal` (the metric, relative to the amplitude).
    objective_eq5 : float
        The same statistic for eq. (5) on the same tubes.
    constraints : tuple of ConstraintReport
    """

    signal: Feedforward
    eq5: Feedforward
    nominal_response: np.ndarray
    spec: ShapingSpec
    closed_loop: bool
    n_train: int
    n_dropped_unstable: int
    solver: str
    status: str
    seconds: float
    n_solves: int
    n_working: int
    objective_value: float
    objective_eq5: float
    constraints: tuple

    @property
    def active_constraints(self) -> tuple[str, ...]:
        """Names of the constraints that bind at the design."""
        return tuple(c.name for c in self.constraints if c.active)

    def to_dict(self) -> dict:
        """Summary of the design (the coefficients are in :attr:`signal`) as JSON-safe values."""
        return json_safe({
            "objective": self.spec.objective, "error": self.spec.error, "spec": self.spec.to_dict(),
            "closed_loop": self.closed_loop, "n_train": self.n_train,
            "n_dropped_unstable": self.n_dropped_unstable,
            "solver": {"name": self.solver, "status": self.status, "seconds": self.seconds,
                       "n_solves": self.n_solves, "n_working": self.n_working},
            "objective_value": self.objective_value, "objective_eq5": self.objective_eq5,
            "constraints": [c.to_dict() for c in self.constraints],
            "active_constraints": list(self.active_constraints),
        })


@dataclass(frozen=True)


class Distribution:
    """Median, 95th percentile and maximum of one error over the evaluated samples."""

    median: float
    p95: float
    max: float

    @classmethod
    def of(cls, v: np.ndarray) -> Distribution:
        """The distribution of the values ``v`` (NaN figures when ``v`` is empty)."""
        if v.size == 0:
            return cls(float("nan"), float("nan"), float("nan"))
        return cls(float(np.median(v)), float(np.percentile(v, 95)), float(np.max(v)))

    def to_dict(self) -> dict:
        """The three figures as JSON-safe values."""
        return json_safe({"median": self.median, "p95": self.p95, "max": self.max})


@dataclass(frozen=True)


class ShapingVerification:
    """The designed input against eq. (5) on the same fresh tubes (exact steady state).

    Statistics are over the stable loops (``n_stable`` of ``n``; the loop is
    the same for both inputs, so the samples are paired); unstable loops have
    no steady state and are counted, not scored.

    Attributes
    ----------
    n, n_stable : int
    error : str
        The error the design minimised; ``eq5``/``robust`` are its distributions.
    eq5, robust : Distribution
    figures : dict
        Per input (``"eq5"``, ``"robust"``), the distributions of
        ``rms_error``, ``rms_shape_error``, ``peak_error`` and ``peak_charge``.
    seconds : float
        Wall time of the evaluation.
    """

    n: int
    n_stable: int
    error: str
    eq5: Distribution
    robust: Distribution
    figures: dict = field(repr=False)
    seconds: float = 0.0

    def to_dict(self) -> dict:
        """The comparison as JSON-safe values."""
        return json_safe({
            "n": self.n, "n_stable": self.n_stable, "error": self.error,
            "eq5": self.eq5.to_dict(), "robust": self.robust.to_dict(), "seconds": self.seconds,
            "figures": {m: {k: d.to_dict() for k, d in v.items()} for m, v in self.figures.items()},
        })
