"""Pareto front damping vs worst-case tracking error, by an epsilon-constraint sweep.

For a structure (``"pmbc"``: the damping loop alone with the nominal-inverse
feedforward; ``"tracking"``: the two-loop structure of
:mod:`model.twoloop`), the front is traced between

- the tracking-optimal design (:func:`tuning.cotune.cotune`, objective
  ``tracking``, inner loop tuned too), and
- the end point: the damping-optimal robust design (:func:`tuning.tune_robust`)
  as the inner loop, alone (``pmbc``) or with its outer loop tuned for
  tracking with the inner loop fixed (``tracking``),

by minimising the worst-case rms error subject to a worst-case damping of
at least ``delta`` for ``delta`` evenly spaced between the two ends' damping
(one NLP, built once: ``delta`` is a bound of the epigraph variable). Every
point is verified by the model core. When the tracking-optimal end has no verified design
(recorded in :attr:`ParetoFront.dropped`), the sweep covers
:data:`FALLBACK_SPAN_DB` below the end point instead. Local optima can make a point
dominated (less damping *and* worse tracking than another); such points are
left off the front and listed in :attr:`ParetoFront.dropped`, so the front
is monotone: more damping never comes with strictly better worst-case
tracking. The end point is always kept.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from pmbc import model
from pmbc.model import json_safe
from pmbc.model._checks import check_choice, check_int
from pmbc.model.twoloop import OuterLoop, TrackingDesign

from .cotune import CotuneProblem, CotuneSpec, cotune, verify
from .optimise import TuningError, TuningResult, tune_robust
from .scenarios import ScenarioSet
from .spec import TuningSpec

__all__ = ["ParetoPoint", "ParetoFront", "pareto_front", "STRUCTURES"]

#: Structures of a front.
STRUCTURES = ("pmbc", "tracking")
#: Damping span (dB) below the end point swept when the tracking-optimal end has no verified design.
FALLBACK_SPAN_DB = 6.0


@dataclass(frozen=True)
class ParetoPoint:
    """One verified design of a front (figures worst/median over the scenario tubes)."""

    structure: str
    damping_db: float
    worst_rms_error: float
    median_rms_error: float
    design: TrackingDesign
    end_point: bool = False

    def to_dict(self) -> dict:
        """One ``pareto.json`` entry; a ``pmbc`` point's design has no outer loop."""
        d = self.design.to_dict()
        if self.structure == "pmbc":
            d = {k: v for k, v in d.items() if k not in ("outer", "feedforward")} | {"structure": "pmbc"}
        return json_safe({"structure": self.structure, "damping_db": self.damping_db,
                          "worst_rms_error": self.worst_rms_error, "median_rms_error": self.median_rms_error,
                          "design": d, "end_point": self.end_point})


@dataclass(frozen=True)
class ParetoFront:
    """A verified, monotone front, sorted by increasing damping (the end point last).

    Attributes
    ----------
    structure : str
    points : tuple of ParetoPoint
    dropped : tuple of dict
        Points of the sweep left off: dominated ones, and bounds without a
        verified design (``{"min_damping_db", "reason", ...}``).
    seconds : float
    """

    structure: str
    points: tuple
    dropped: tuple
    seconds: float

    def to_dict(self) -> list:
        """The ``pareto.json`` list: ``{structure, damping_db, worst_rms_error, median_rms_error, design}``."""
        return [p.to_dict() for p in self.points]

    def summary(self) -> dict:
        """JSON-safe summary with the dropped points and the run time."""
        return json_safe({"structure": self.structure, "points": self.to_dict(), "dropped": list(self.dropped),
                          "seconds": self.seconds})


def _point(structure, design, ver, end=False) -> ParetoPoint:
    wc = ver["worst_case"]
    return ParetoPoint(structure, wc["damping_db"], wc["rms_error"], wc["median_rms_error"], design, end)


def pareto_front(scenarios: ScenarioSet, structure: str = "tracking", n_points: int = 8, *,
                 spec: CotuneSpec | None = None, scan: model.Scan | None = None,
                 robust: TuningResult | None = None) -> ParetoFront:
    """Trace the damping vs worst-case tracking front of one structure.

    Parameters
    ----------
    scenarios : ScenarioSet
    structure : {"pmbc", "tracking"}
    n_points : int
        Points of the sweep including both ends, >= 2.
    spec : CotuneSpec, optional
        Constraints (its ``objective``, ``family`` for ``pmbc``, and the
        epsilon bounds are set here); default :class:`CotuneSpec()`.
    scan : model.Scan, optional
    robust : TuningResult, optional
        The damping-optimal robust design (default: :func:`tuning.tune_robust`
        over ``scenarios`` with the spec's sign).
    """
    t0 = time.perf_counter()
    check_choice("structure", structure, STRUCTURES)
    n_points = check_int("n_points", n_points, lo=2, hi=100)
    scan = model.PAPER_SCAN if scan is None else scan
    base = CotuneSpec() if spec is None else spec
    if not isinstance(base, CotuneSpec):
        raise ValueError(f"spec must be a CotuneSpec, got {type(base).__name__}")
    if robust is None:
        robust = tune_robust(scenarios, TuningSpec(feedback_sign=base.feedback_sign))
    family = "none" if structure == "pmbc" else (base.family if base.family != "none" else "integral")
    spec = base.replace(objective="tracking", family=family, max_rms_error=None, min_damping_db=None,
                        tune_inner=True)
    inner = robust.design
    problem = CotuneProblem(scenarios, spec, scan, inner.c_t)
    if structure == "pmbc":
        end_design = TrackingDesign(inner, OuterLoop("none"), spec.feedback_sign)
        end = _point(structure, end_design, verify(end_design, scenarios, spec, scan), end=True)
    else:
        r = cotune(scenarios, spec.replace(tune_inner=False), scan=scan, start=inner, problem=problem)
        end = ParetoPoint(structure, r.damping_db, r.worst_rms_error, r.median_rms_error, r.design, True)
    # the tracking end of the damping loop alone runs to the small-g bound (less feedback tracks
    # better with the nominal-inverse feedforward), where IPOPT stops at its iteration limit
    dropped = []
    try:
        best = cotune(scenarios, spec.replace(require_converged=structure == "tracking"), scan=scan,
                      start=end.design if structure == "tracking" else inner, problem=problem)
        pts = [ParetoPoint(structure, best.damping_db, best.worst_rms_error, best.median_rms_error, best.design)]
        low, prev = best.damping_db, best.design
    except TuningError as exc:
        # no verified tracking optimum: sweep a fixed span below the end point instead, from its design
        dropped.append({"min_damping_db": None, "reason": f"tracking-optimal end: {exc}"})
        pts, low, prev = [], end.damping_db - FALLBACK_SPAN_DB, end.design
    deltas = np.linspace(low, end.damping_db, n_points)[1:-1] if pts else \
        np.linspace(low, end.damping_db, n_points)[:-1]
    for delta in deltas:
        try:
            r = cotune(scenarios, spec.replace(min_damping_db=float(delta)), scan=scan, start=prev,
                       problem=problem)
        except TuningError as exc:
            dropped.append({"min_damping_db": float(delta), "reason": str(exc)})
            continue
        pts.append(ParetoPoint(structure, r.damping_db, r.worst_rms_error, r.median_rms_error, r.design))
        prev = r.design
    # keep the non-dominated points below the end point: more damping never tracks strictly better
    kept = [end]
    for p in sorted(pts, key=lambda q: -q.damping_db):
        if p.damping_db >= end.damping_db and p.worst_rms_error <= end.worst_rms_error:
            dropped.append({"min_damping_db": None, "damping_db": p.damping_db,
                            "worst_rms_error": p.worst_rms_error,
                            "reason": "at least the end point's damping and tracking: its inner loop meets the "
                                      "co-tuning constraints, not every constraint of the robust tuning"})
            continue
        if p.damping_db < kept[-1].damping_db and p.worst_rms_error <= kept[-1].worst_rms_error:
            kept.append(p)
        else:
            dropped.append({"min_damping_db": None, "damping_db": p.damping_db,
                            "worst_rms_error": p.worst_rms_error, "reason": "dominated (a local optimum)"})
    return ParetoFront(structure, tuple(reversed(kept)), tuple(dropped), time.perf_counter() - t0)

