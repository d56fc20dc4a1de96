"""Robust input shaping as a document: design, verify on fresh tubes, write the ``shaping.json`` contract.

Shared by ``pmbc shape`` (:mod:`reports.cmd_shape`) and the study's shape
stage (:mod:`reports.study`), so that both write the same document::

    {scan: {frequency_hz, amplitude, max_harmonic}, loop: "open" | design dict,
     objective, error, train: {n, source}, solver: {name, status, seconds},
     harmonics: [{order, freq_hz, target: [re, im], nominal_inverse: [re, im],
                  robust: [re, im], nominal_response: [re, im]}],
     constraints: [{name, bound, value, active}],
     fresh: {n, eq5: {median, p95, max}, robust: {median, p95, max}}}

:func:`feedforward_from_document` reads the designed signal back (the
``robust`` coefficients), as the study does before it sweeps the signal.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pmbc import model
from pmbc.model import json_safe
from pmbc.model._checks import check_choice
from pmbc.robustness import DEFAULT_UNCERTAINTY, Perturbations, Uncertainty
from pmbc.tuning import DEFAULT_BOX, ScenarioBox, ScenarioSet
from pmbc.tuning.shaping import ShapingSpec, design_shaping, verify_shaping

__all__ = ["SOURCES", "shaping_document", "feedforward_from_document"]

#: Where the training tubes come from.
SOURCES = ("draws", "box", "both")


def _tubes(nominal: model.Tube, pert: Perturbations) -> list[model.Tube]:
    """Perturbed tubes, one batch per plant structure (with and without the piston term)."""
    out = []
    present = ~np.isnan(pert.piston_pole)
    for has_pole in (False, True):
        idx = np.flatnonzero(present == has_pole)
        if idx.size:
            p = pert.take(idx)
            out.append(nominal.perturbed(resonance_factor=p.resonance_factor, gain_factor=p.gain_factor,
                                         damping_factor=p.damping_factor, feedthrough_factor=p.feedthrough_factor,
                                         piston_pole=p.piston_pole if has_pole else None))
    return out


def _pair(z: complex) -> list[float]:
    return [float(np.real(z)), float(np.imag(z))]


def shaping_document(tube: model.Tube, scan: model.Scan, spec: ShapingSpec, *, design: model.Design | None = None,
                     sign: int = 1, uncertainty: Uncertainty = DEFAULT_UNCERTAINTY,
                     box: ScenarioBox | ScenarioSet = DEFAULT_BOX,
                     source: str = "draws", n_train: int = 200, n_fresh: int = 2000,
                     seed: int = 0) -> tuple[Any, dict[str, Any]]:
    """Design, verify on fresh tubes and document one robust shaped input (the ``shaping.json`` contract).

    Also what a study calls for its ``[shaping]`` table: the returned
    result's ``signal`` (a :class:`model.Feedforward`) is what the sweep's
    ``robust_shaping`` / ``feedback_robust_shaping`` methods take as data.

    Parameters
    ----------
    tube : model.Tube
        The nominal tube.
    design : model.Design or None
        The controller of the loop the input drives (None: open loop).
    sign : {+1, -1}
        Feedback sign of that loop.
    box : tuning.ScenarioBox or tuning.ScenarioSet
        The scenario grid (built on ``tube``) or the scenario tubes themselves
        (e.g. the study's robust-tuning scenarios).
    source : {"draws", "box", "both"}
        Training tubes: chunk 0 of ``seed`` from ``uncertainty``, the ``box``
        grid, or both. The fresh tubes are chunk 1 of the same seed.

    Returns
    -------
    (tuning.ShapingResult, dict)
        The design and the JSON-safe document.

    Raises
    ------
    tuning.ShapingError
        The solve failed or the bounds are infeasible (status carried).
    """
    check_choice("source", source, SOURCES)
    K = None if design is None else model.controller(design, tube.params)
    size = max(n_train, n_fresh)
    train_tubes: list[model.Tube] = []
    if source in ("draws", "both"):
        train_tubes += _tubes(tube, uncertainty.sample_chunk(0, 2 * size, size, seed).take(slice(0, n_train)))
    if source in ("box", "both"):
        train_tubes.append((box.build(tube) if isinstance(box, ScenarioBox) else box).tubes)
    fresh = _tubes(tube, uncertainty.sample_chunk(1, 2 * size, size, seed).take(slice(0, n_fresh)))
    result = design_shaping(train_tubes, tube, scan, spec, controller=K, sign=sign)
    ver = verify_shaping(result, fresh, controller=K, sign=sign)
    a = model.triangle_harmonics(scan)
    harmonics = [{"order": int(k), "freq_hz": float(f), "target": _pair(t), "nominal_inverse": _pair(c5),
                  "robust": _pair(cr), "nominal_response": _pair(h)}
                 for k, f, t, c5, cr, h in zip(scan.orders, result.signal.freq_hz, a, result.eq5.coefficients,
                                               result.signal.coefficients, result.nominal_response)]
    data = {
        "scan": {"frequency_hz": scan.frequency_hz, "amplitude": scan.amplitude, "max_harmonic": scan.max_harmonic},
        "loop": "open" if design is None else {**design.to_dict(), "feedback_sign": sign},
        "objective": spec.objective, "error": spec.error, "beta": spec.beta,
        "train": {"n": result.n_train + result.n_dropped_unstable, "n_used": result.n_train,
                  "n_dropped_unstable": result.n_dropped_unstable, "source": source, "seed": seed},
        "solver": {"name": result.solver, "status": result.status, "seconds": result.seconds},
        "objective_value": result.objective_value, "objective_eq5": result.objective_eq5,
        "harmonics": harmonics,
        "constraints": [c.to_dict() for c in result.constraints],
        "fresh": {"n": ver.n, "n_stable": ver.n_stable, "eq5": ver.eq5.to_dict(), "robust": ver.robust.to_dict(),
                  "seconds": ver.seconds,
                  "figures": {m: {k: d.to_dict() for k, d in v.items()} for m, v in ver.figures.items()}},
        "plant": json_safe(tube.to_dict()),
    }
    return result, data


def feedforward_from_document(data: dict) -> model.Feedforward:
    """The designed signal of a ``shaping.json`` document (its ``robust`` coefficients).

    Raises
    ------
    ValueError
        The document lacks its scan or harmonics, or they do not match.
    """
    if not isinstance(data, dict) or not {"scan", "harmonics"} <= set(data):
        raise ValueError("a shaping document needs 'scan' and 'harmonics' (as written by shaping_document)")
    scan = model.Scan(**data["scan"])
    rows = data["harmonics"]
    if [int(h["order"]) for h in rows] != scan.orders.tolist():
        raise ValueError("the shaping document's harmonic orders do not match its scan")
    return model.Feedforward(scan, [complex(*h["robust"]) for h in rows], "robust")
