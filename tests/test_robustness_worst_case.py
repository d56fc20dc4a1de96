"""robustness.worst_case: the bounded search beyond sampling.

Checks properties that hold whatever the numbers are: the search is seeded
with the Monte-Carlo worst sample so it can only match or beat it; its
point lies in the box; the reported figure is the figure at that point; an
unstable point is confirmed by python-control's closed-loop poles.
"""

from __future__ import annotations

import control
import numpy as np
import pytest

from pmbc import model
from pmbc import robustness as rb

STABLE_BOX = rb.Uncertainty(resonance_factor=rb.Uniform(0.98, 1.02), gain_factor=rb.Uniform(0.9, 1.05),
                            damping_factor=rb.LogUniform(0.7, 1.4), piston_pole=None)
UNSTABLE_BOX = rb.Uncertainty(resonance_factor=rb.Uniform(0.95, 1.05), gain_factor=rb.Uniform(0.8, 1.3),
                              damping_factor=rb.Fixed(1.0), piston_pole=None)
CFG = rb.SweepConfig(samples=150, chunk_size=150, seed=4, worst_case_budget=240,
                     methods=("shaping", "feedback_shaping"))


@pytest.fixture(scope="module")
def stable_case():
    run = rb.run_sweep(CFG, STABLE_BOX)
    s = rb.summarise_run(run, CFG, STABLE_BOX)
    return s, {(w["method"], w["figure"]): w for w in s["worst_case"]}


def _figure_at(point, figure, method):
    cfg = CFG.with_overrides(methods=(method,))
    p = rb.Perturbations(**{k: [np.nan if v is None else v] for k, v in point.items()})
    return rb.evaluate(rb.Evaluator(cfg), p)


def test_objectives_cover_each_method(stable_case):
    _, wc = stable_case
    assert set(wc) == {("feedback_shaping", "damping_db"), ("feedback_shaping", "modulus_margin"),
                       ("feedback_shaping", "rms_error"), ("shaping", "rms_error")}


@pytest.mark.parametrize("method, figure", [("feedback_shaping", "damping_db"),
                                            ("feedback_shaping", "modulus_margin"),
                                            ("feedback_shaping", "rms_error"), ("shaping", "rms_error")])
def test_search_matches_or_beats_sampling(stable_case, method, figure):
    s, wc = stable_case
    w = wc[(method, figure)]
    q = s["per_method"][method]["quantiles"][figure]
    if s["per_method"][method]["n_unstable"]:
        assert w["status"] == "unstable"
        return
    if w["status"] == "ok":
        if w["sense"] == "min":
            assert w["value"] <= q["min"]
        else:
            assert w["value"] >= q["max"]
        assert w["monte_carlo"] == (q["min"] if w["sense"] == "min" else q["max"])
    for name in STABLE_BOX.random_parameters:
        lo, hi = getattr(STABLE_BOX, name).support
        assert lo - 1e-12 <= w["point"][name] <= hi + 1e-12
    tab = _figure_at(w["point"], figure, method)
    if w["status"] == "ok":
        assert tab[figure][0] == w["value"]
    assert tab["status"][0] == w["status"]
    assert w["evaluations"] <= CFG.worst_case_budget + 15 * len(STABLE_BOX.random_parameters)


def test_worst_case_lands_beside_the_quantiles(stable_case):
    s, _ = stable_case
    assert "worst_case" in s["per_method"]["feedback_shaping"]
    assert set(s["per_method"]["shaping"]["worst_case"]) == {"rms_error"}


def test_an_unstable_box_reports_an_unstable_point_confirmed_by_python_control():
    res = rb.worst_case_search(CFG, UNSTABLE_BOX, budget=150)
    w = next(r for r in res if r.figure == "damping_db")
    assert w.status == "unstable" and np.isnan(w.value)
    lam, gam = w.point["resonance_factor"], w.point["gain_factor"]
    e = model.PAPER_EMPIRICAL
    s = control.tf("s")
    K = model.controller(model.PAPER_DESIGN, model.PAPER_PHYSICAL)
    Kc = control.tf(np.asarray(K.num, float), np.asarray(K.den, float))
    Gv = gam * lam**2 * e.K / (s**2 + lam * e.a1 * s + lam**2 * e.a2) - gam * e.d
    assert np.max(control.poles(control.feedback(Gv, Kc, sign=+1)).real) > 0


def test_no_random_parameter_means_no_search():
    fixed = rb.Uncertainty(resonance_factor=1.0, gain_factor=1.0, damping_factor=1.0, piston_pole=None)
    assert rb.worst_case_search(CFG, fixed) == []


def test_explicit_perturbations_have_no_box():
    with pytest.raises(ValueError, match="needs an Uncertainty"):
        rb.worst_case_search(CFG, rb.Uncertainty().sample(3))
