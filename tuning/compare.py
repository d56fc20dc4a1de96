"""What optimisation buys and costs: designs side by side on the nominal tube and a scenario set.

:func:`compare_designs` returns data only (one :class:`DesignRow` per
design); rendering the table is the job of ``reports``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields

import numpy as np

from pmbc import model
from pmbc.model import json_safe

from .nlp import PlantSet
from .scenarios import ScenarioSet
from .spec import TuningSpec
from .verify import constraint_checks, evaluate, worst_case

__all__ = ["DesignRow", "compare_designs"]


@dataclass(frozen=True)
class DesignRow:
    """One design evaluated by the model core.

    Figures on the nominal tube (margins signed as the model reports them;
    every one comes with ``stable`` from the closed-loop poles), whether the
    spec's constraints hold there (``meets_spec``, ``violations``), and, when
    scenarios are given, the worst case over them (``worst``: the keys of
    :func:`tuning.verify.worst_case` plus ``meets_spec``/``violations``).
    """

    name: str
    design: model.Design
    stable: bool
    damping_db: float
    damping_ratio: float
    decay_rate: float
    gain_margin_db: float
    phase_margin_deg: float
    modulus_margin: float
    disk_margin: float
    dc_gain_change_db: float
    controller_effort: float
    hf_gain: float
    meets_spec: bool
    violations: tuple
    worst: dict | None

    def to_dict(self) -> dict:
        """The row as a flat JSON-safe dict (the design's knobs inlined).

        Returns
        -------
        dict
        """
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "design"}
        d.update(self.design.to_dict())
        d["violations"] = list(self.violations)
        return json_safe(d)


def _violations(ev, i, spec) -> tuple[str, ...]:
    return tuple(c.name for c in constraint_checks(ev, i, spec) if not c.satisfied)


def compare_designs(nominal_tube: model.Tube, designs: Mapping[str, model.Design],
                    scenarios: ScenarioSet | model.Tube | None = None, spec: TuningSpec | None = None,
                    nominal: model.PhysicalParams | None = None) -> tuple[DesignRow, ...]:
    """Evaluate named designs on the nominal tube (and the worst case over scenarios).

    Parameters
    ----------
    nominal_tube : model.Tube
        The tube of the comparison; also the designer's model unless
        ``nominal`` is given.
    designs : mapping of name -> model.Design
        E.g. ``{"paper": model.PAPER_DESIGN, "nominal": r.design, "robust": rr.design}``.
    scenarios : ScenarioSet or batched model.Tube, optional
        Tubes for the worst-case columns.
    spec : TuningSpec, optional
        Feedback sign, roll-off frequency, dense grid and the bounds that
        ``meets_spec`` checks.
    nominal : model.PhysicalParams, optional
        The designer's model (default ``nominal_tube.params``).

    Returns
    -------
    tuple of DesignRow, in the order of ``designs``.
    """
    spec = TuningSpec() if spec is None else spec
    if not designs:
        raise ValueError("designs is empty; give at least one name -> model.Design")
    names = list(designs)
    items = [designs[n] for n in names]
    params = nominal_tube.params if nominal is None else nominal
    ev = evaluate(items, PlantSet.build(nominal_tube, params), spec)
    ev_s = None
    if scenarios is not None:
        tubes = scenarios.tubes if isinstance(scenarios, ScenarioSet) else scenarios
        ev_s = evaluate(items, PlantSet.build(tubes, params), spec)
    rows = []
    for i, name in enumerate(names):
        d = ev.design(i)
        stable = bool(d["stable"][0])
        worst = None
        if ev_s is not None:
            worst = worst_case(ev_s, i)
            worst["n_tubes"] = int(ev_s.stable.shape[1])
            v = _violations(ev_s, i, spec)
            worst["meets_spec"] = not v
            worst["violations"] = list(v)
        viol = _violations(ev, i, spec)

        def one(key):
            return float(np.asarray(d[key]).ravel()[0])

        rows.append(DesignRow(
            name=name, design=items[i], stable=stable, damping_db=one("damping_db"),
            damping_ratio=one("damping_ratio"), decay_rate=one("decay_rate"),
            gain_margin_db=one("gain_margin_db"), phase_margin_deg=one("phase_margin_deg"),
            modulus_margin=one("modulus_margin"), disk_margin=one("disk_margin"),
            dc_gain_change_db=one("dc_gain_change_db"), controller_effort=one("controller_effort"),
            hf_gain=float(d["hf_gain"]), meets_spec=stable and not viol, violations=viol, worst=worst,
        ))
    return tuple(rows)
