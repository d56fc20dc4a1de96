"""The result types of tuning: the verified design, solver statistics, every start, the spread.

:func:`tuning.optimise.tune` and :func:`tuning.optimise.tune_robust` return a
:class:`TuningResult` or raise :class:`TuningError`; all are JSON-safe through
``to_dict()``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from pmbc import model
from pmbc.model import json_safe

from .spec import TuningSpec
from .verify import ConstraintCheck, Verification

__all__ = ["TuningResult", "TuningError", "SolverStats", "StartOutcome", "OptimaSpread"]


class TuningError(RuntimeError):
    """No design could be verified against the spec.

    Attributes
    ----------
    status : str
        IPOPT's return status of the best attempt.
    most_violated : str or None
        Name of the most violated constraint of that attempt
        (``"stability"`` if its closed loop is unstable).
    violation : float
        Its relative violation (``inf`` for instability).
    attempts : tuple of StartOutcome
        Every start, as in :attr:`TuningResult.starts`.
    """

    def __init__(self, message: str, status: str, most_violated: str | None, violation: float,
                 attempts: tuple = ()):
        super().__init__(message)
        self.status = status
        self.most_violated = most_violated
        self.violation = violation
        self.attempts = attempts


@dataclass(frozen=True)
class SolverStats:
    """Cost and outcome of a tuning run.

    ``status``/``iterations`` are those of the solves that produced the
    returned design (its start plus exchange re-solves); ``seconds`` is the
    wall time of the whole call (build, starts, verification, exchange).
    ``grid_points``, ``gain_points``, ``phase_points``: final sizes of the
    solver's grids; ``tubes_seen``: tubes the solver held at the end (the
    verification always covers all of them); ``evaluations``: constraint
    evaluations of all solves of the run (each one covers every grid point).
    """

    status: str
    iterations: int
    seconds: float
    build_seconds: float
    starts_tried: int
    starts_converged: int
    starts_verified: int
    exchange_rounds: int
    grid_points: int
    gain_points: int
    phase_points: int
    tubes_seen: int
    evaluations: int = 0

    def to_dict(self) -> dict:
        """The solver statistics as a JSON-safe dict.

        Returns
        -------
        dict
            One entry per field (numpy values as plain numbers and lists, NaN/inf as strings).
        """
        return json_safe({f.name: getattr(self, f.name) for f in fields(self)})


@dataclass(frozen=True)
class StartOutcome:
    """One start: where it began, where IPOPT ended and what verification said."""

    index: int
    start: dict
    final: dict
    status: str
    converged: bool
    iterations: int
    seconds: float
    objective_solver: float
    objective: float
    verified: bool
    refined: bool
    reason: str

    def to_dict(self) -> dict:
        """The outcome of this start as a JSON-safe dict.

        Returns
        -------
        dict
            One entry per field (numpy values as plain numbers and lists, NaN/inf as strings).
        """
        return json_safe({f.name: getattr(self, f.name) for f in fields(self)})


@dataclass(frozen=True)
class OptimaSpread:
    """The local optima the starts reached (verified objective of each converged start)."""

    values: tuple
    best: float
    worst: float
    spread: float
    n_distinct: int
    n_at_best: int

    def to_dict(self) -> dict:
        """The spread of the local optima as a JSON-safe dict.

        Returns
        -------
        dict
            One entry per field (numpy values as plain numbers and lists, NaN/inf as strings).
        """
        return json_safe({f.name: getattr(self, f.name) for f in fields(self)})


@dataclass(frozen=True)
class TuningResult:
    """A tuned, verified design.

    Attributes
    ----------
    design : model.Design
        The knobs (``c_t`` from the spec, eq. 10 controller).
    objective : str
        ``"damping_db"`` or ``"damping_ratio"``.
    objective_value : float
        Verified objective (worst case over the tubes for robust tuning).
    objective_solver : float
        The solver's value at the same point (grid / Routh based).
    constraints : tuple of ConstraintCheck
        Every constraint of the spec with its value and slack (worst tube).
    verified : bool
        Always True for a returned result (an unverifiable one raises).
    verification : Verification
        Details (dense grid size, objective gap).
    worst_case : dict
        Closed-loop figures (worst over the tubes; the tube's own for one).
    solver : SolverStats
    starts : tuple of StartOutcome
    spread : OptimaSpread
    active_bounds : tuple of str
        Knobs that ended on a bound of the search box (e.g. ``"alpha_max"``).
    n_tubes : int
    robust : bool
    scenarios : dict or None
        The scenario set of robust tuning (:meth:`ScenarioSet.to_dict`).
    spec : TuningSpec
    """

    design: model.Design
    objective: str
    objective_value: float
    objective_solver: float
    constraints: tuple
    verified: bool
    verification: Verification
    worst_case: dict
    solver: SolverStats
    starts: tuple
    spread: OptimaSpread
    active_bounds: tuple
    n_tubes: int
    robust: bool
    scenarios: dict | None
    spec: TuningSpec

    @property
    def damping_db(self) -> float:
        """Worst-case closed-loop damping (dB) of the verified design."""
        return self.worst_case["damping_db"]

    def constraint(self, name: str) -> ConstraintCheck:
        """The verification of one constraint by its name.

        Parameters
        ----------
        name : str
            A constraint name of the spec (e.g. ``"modulus_margin"``).

        Returns
        -------
        ConstraintCheck

        Raises
        ------
        KeyError
            Naming the constraints the spec has.
        """
        for c in self.constraints:
            if c.name == name:
                return c
        raise KeyError(f"no constraint {name!r}; the spec has {[c.name for c in self.constraints]}")

    def to_dict(self) -> dict:
        """The result as a JSON-safe dict (design, verification, solver, starts, spec).

        Returns
        -------
        dict
            Nested plain values; :meth:`TuningSpec.from_dict` reads its ``"spec"`` entry back.
        """
        return json_safe({
            "design": self.design.to_dict(),
            "objective": self.objective,
            "objective_value": self.objective_value,
            "objective_solver": self.objective_solver,
            "constraints": [c.to_dict() for c in self.constraints],
            "verified": self.verified,
            "verification": self.verification.to_dict(),
            "worst_case": self.worst_case,
            "solver": self.solver.to_dict(),
            "starts": [s.to_dict() for s in self.starts],
            "spread": self.spread.to_dict(),
            "active_bounds": list(self.active_bounds),
            "n_tubes": self.n_tubes,
            "robust": self.robust,
            "scenarios": self.scenarios,
            "spec": self.spec.to_dict(),
        })
