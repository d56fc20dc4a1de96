"""``tuning.json``: paper vs nominal vs robust optimum, evaluated on the nominal tube.

Shared by ``pmbc tune`` and the study pipeline, so that both write the same
document. Every figure is the model core's (via :func:`tuning.compare_designs`)
and comes with its stability verdict.
"""

from __future__ import annotations

from typing import Any

from pmbc import model
from pmbc import tuning
from pmbc.model import json_safe

__all__ = ["tuning_document"]

_FIGURES = ("damping_db", "peak_gain_change_db", "stable", "gain_margin_db", "phase_margin_deg", "modulus_margin", "disk_margin",
            "damping_ratio", "decay_rate", "dc_gain_change_db", "controller_effort", "hf_gain", "meets_spec")


def _constraints(result: tuning.TuningResult) -> list[dict]:
    return [c.to_dict() for c in result.constraints]


def tuning_document(tube: model.Tube, spec: tuning.TuningSpec, designs: dict[str, model.Design],
                    results: dict[str, Any], scenarios: tuning.ScenarioSet | None) -> dict:
    """The tuning.json contract.

    Parameters
    ----------
    tube : model.Tube
        The nominal tube every figure is evaluated on.
    spec : tuning.TuningSpec
        The constraints (their values and slacks are reported per design).
    designs : dict name -> model.Design
        Every design that exists (paper, tuned optima, user designs).
    results : dict name -> TuningResult or TuningError
        The solver's outcome for the tuned designs; a TuningError keeps the
        design's row with ``verified: false`` and the reason.
    scenarios : ScenarioSet or None
        The robust tuning's scenario tubes (their worst case is reported for
        every design).
    """
    rows = {r.name: r for r in tuning.compare_designs(tube, designs, scenarios=scenarios, spec=spec)} \
        if designs else {}
    doc: dict[str, Any] = {"designs": {}, "spec": spec.to_dict(), "feedback_sign": spec.feedback_sign}
    names = list(designs) + [n for n in results if n not in designs]
    for name in names:
        res = results.get(name)
        if isinstance(res, tuning.TuningError):
            doc["designs"][name] = {
                "g": None, "r_c_over_r": None, "alpha": None, "c_t": spec.c_t, "verified": False,
                "stable": None, "error": str(res), "solver": {"status": res.status, "iterations": None,
                                                              "seconds": None},
                "most_violated": res.most_violated, "violation": res.violation,
            }
            continue
        row = rows[name]
        entry = {**row.design.to_dict()}
        entry.pop("integrator", None)
        entry.update({k: getattr(row, k) for k in _FIGURES})
        entry["violations"] = list(row.violations)
        if res is None:
            # not tuned here (the paper's or a user's design): checked, not solved
            entry["verified"] = bool(row.meets_spec)
            entry["solver"] = {"status": "not tuned (given design)", "iterations": 0, "seconds": 0.0}
        else:
            entry["verified"] = bool(res.verified)
            entry["solver"] = {"status": res.solver.status, "iterations": res.solver.iterations,
                               "seconds": res.solver.seconds, "starts_tried": res.solver.starts_tried,
                               "starts_verified": res.solver.starts_verified}
            entry["constraints"] = _constraints(res)
            entry["spread"] = res.spread.to_dict() if hasattr(res.spread, "to_dict") else None
            entry["active_bounds"] = list(res.active_bounds)
        if row.worst is not None:
            entry["worst_case"] = row.worst
        doc["designs"][name] = entry
    if scenarios is not None:
        doc["scenarios"] = scenarios.to_dict()
        robust = doc["designs"].get("robust")
        if robust is not None:
            robust["scenarios"] = doc["scenarios"]
    return json_safe(doc)
