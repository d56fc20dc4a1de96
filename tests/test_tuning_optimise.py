"""Tuning end to end: the nominal optimum under a modulus margin, the robust optimum, infeasible specs.

Reference: the paper's hand-tuned design (section 5, g = 1.6, r_c = 40 r, alpha = 10) gives
23.47 dB of tip damping on the eq. (4) tube with the stabilising sign +1, a modulus margin of
0.128 and a damping ratio of 0.0615 (model core). Every check below recomputes the figures
with the model core on grids of its own, independently of the tuner's verification.
"""

import json

import numpy as np
import pytest

from pmbc import model
from pmbc.tuning import TuningError, TuningSpec, compare_designs, scenario_box, tune, tune_robust
from pmbc.tuning.spec import BAND

P = model.PAPER_PHYSICAL
W0 = float(np.sqrt(P.k / P.m))
SPEC = TuningSpec(min_modulus_margin=0.5, n_starts=4, seed=0)
PAPER_DAMPING_DB = 23.47


@pytest.fixture(scope="module")
def nominal():
    return tune(model.PAPER_TUBE, SPEC)


def _independent_grid(r):
    """A frequency grid ten times denser than the solver's final grid (DC included)."""
    n = 10 * r.solver.grid_points
    return np.unique(np.r_[0.0, np.geomspace(r.spec.grid_min, r.spec.grid_max, n),
                           np.geomspace(BAND[0], BAND[1], n)]) * W0


def _check_every_constraint(design, tubes, spec, w, damping_db):
    """Model-core check of every constraint of ``spec`` on each tube, on the grid ``w`` (rad/s)."""
    K = model.controller(design, P)
    loop = model.ClosedLoop(tubes, K, sign=spec.feedback_sign)
    m = loop.metrics()
    stable = np.atleast_1d(m.stable)
    assert np.all(stable)
    assert np.all(-np.atleast_1d(m.max_real_pole) >= spec.min_decay_rate)
    mg = m.margins
    assert np.all(np.atleast_1d(mg.modulus_margin) >= spec.min_modulus_margin * (1 - 1e-7))
    assert np.all(np.abs(np.atleast_1d(mg.gain_margin_db)) >= spec.min_gain_margin_db * (1 - 1e-7))
    assert np.all(np.abs(np.atleast_1d(mg.phase_margin_deg)) >= spec.min_phase_margin_deg * (1 - 1e-7))
    S = np.atleast_2d(np.abs(loop.freqresp("S", w)))
    assert np.all(S <= (1 + 1e-7) / spec.min_modulus_margin)
    Td = np.atleast_2d(np.abs(loop.freqresp("d", w)))
    open_d = np.atleast_2d(np.abs(loop.freqresp("open_d", np.geomspace(0.9, 1.1, 20001) * W0)))
    grid_damping = 20 * np.log10(np.max(open_d, axis=1) / np.max(Td, axis=1))
    # no peak hides between the tuner's points: the dense grid sees no more than it reported
    assert np.min(grid_damping) >= damping_db - 1e-3
    return m


def test_nominal_optimum_is_verified_and_meets_every_constraint_on_a_denser_grid(nominal):
    r = nominal
    assert r.verified and r.verification.verified and not r.robust and r.n_tubes == 1
    assert all(c.satisfied for c in r.constraints)
    assert {c.name for c in r.constraints} == {"decay_rate", "modulus_margin", "gain_margin_db", "phase_margin_deg"}
    _check_every_constraint(r.design, model.PAPER_TUBE, r.spec, _independent_grid(r), r.objective_value)
    assert abs(r.objective_solver - r.objective_value) <= r.spec.objective_tol_db


def test_nominal_optimum_beats_the_paper_design(nominal):
    assert nominal.objective_value > PAPER_DAMPING_DB + 10.0  # dB: 35.7 against 23.5
    assert nominal.worst_case["modulus_margin"] >= 0.5 > 0.128  # and with 4x the paper's modulus margin


def test_nominal_optimum_is_found_reliably_from_several_starts(nominal):
    # a second local optimum 0.54 dB lower catches about a third of the starts; four starts
    # find the better one every time
    runs = [nominal] + [tune(model.PAPER_TUBE, SPEC.replace(seed=seed)) for seed in (1, 2)]
    values = [r.objective_value for r in runs]
    knobs = [r.design for r in runs]
    assert max(values) - min(values) < 0.01  # dB
    assert sum(r.spread.n_at_best for r in runs) >= 6  # of 12 starts
    assert all(r.spread.n_distinct <= 3 for r in runs)
    for d in knobs[1:]:
        assert d.g == pytest.approx(knobs[0].g, rel=0.02)
        assert d.alpha == pytest.approx(knobs[0].alpha, rel=0.05)


def test_result_reports_solver_statistics_and_is_json_safe(nominal):
    r = nominal
    s = r.solver
    assert s.status == "Solve_Succeeded" and s.iterations > 0 and s.seconds > 0
    assert s.starts_converged >= 3 and s.grid_points >= 51
    assert len(r.starts) == 4 and all(st.final["g"] > 0 for st in r.starts)
    assert r.spread.best == pytest.approx(r.objective_value) and r.spread.spread >= 0
    d = r.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["design"]["g"] == r.design.g and d["verification"]["verified"]
    assert r.constraint("modulus_margin").value >= 0.5
    with pytest.raises(KeyError):
        r.constraint("no_such")


def test_damping_ratio_objective_matches_the_closed_loop_poles():
    r = tune(model.PAPER_TUBE, SPEC.replace(objective="damping_ratio"))
    poles = model.ClosedLoop(model.PAPER_TUBE, model.controller(r.design, P), sign=1).poles
    zeta = np.min(-poles.real / np.abs(poles))
    assert r.objective_value == pytest.approx(zeta, rel=1e-9)
    assert abs(r.objective_solver - zeta) < 1e-6 and zeta > 0.0615  # the paper's least damping ratio


def test_infeasible_spec_is_a_tuning_error_with_status_and_most_violated_constraint():
    # no design within the knob box puts every closed-loop pole left of -5000 1/s
    with pytest.raises(TuningError) as exc:
        tune(model.PAPER_TUBE, SPEC.replace(min_decay_rate=5000.0))
    e = exc.value
    assert isinstance(e, RuntimeError)
    assert e.most_violated == "decay_rate" and 0 < e.violation < 1
    assert isinstance(e.status, str) and e.status in str(e)
    assert "decay_rate" in str(e) and len(e.attempts) == 4
    # the shortfall is stated, so that a value that rounds to the bound still reads as a miss
    import re
    m = re.search(r"decay_rate = (\S+) (\S+ )?against >= 5000 \(short by (\S+) (\S+ )?on tube 0\)", str(e))
    assert m, str(e)
    assert float(m.group(3)) == pytest.approx(5000 - float(m.group(1)), rel=2e-3, abs=1.0)
    assert not any(a.verified for a in e.attempts)


@pytest.mark.parametrize("call", [
    lambda: tune(scenario_box(model.PAPER_TUBE).tubes, SPEC),
    lambda: tune("tube", SPEC),
    lambda: tune(model.PAPER_TUBE, {"n_starts": 2}),
    lambda: tune_robust(scenario_box(model.PAPER_TUBE).tubes, SPEC),
    lambda: tune(model.PAPER_TUBE, SPEC, nominal="Table 2"),
])
def test_bad_arguments_are_value_errors(call):
    with pytest.raises(ValueError):
        call()


@pytest.fixture(scope="module")
def robust_case(nominal):
    sc = scenario_box(model.PAPER_TUBE, points_per_axis=2)
    return sc, tune_robust(sc, SPEC), nominal


@pytest.mark.slow
def test_robust_optimum_keeps_every_scenario_stable_within_the_spec(robust_case):
    sc, rob, _ = robust_case
    assert rob.verified and rob.robust and rob.n_tubes == sc.size and rob.scenarios["n_tubes"] == sc.size
    assert rob.worst_case["stable"] and rob.worst_case["n_unstable"] == 0
    w = _independent_grid(rob)
    _check_every_constraint(rob.design, sc.tubes, rob.spec, w, rob.objective_value)
    for i in range(sc.size):  # and tube by tube, as single loops
        _check_every_constraint(rob.design, sc.tubes.sample(i), rob.spec, w, rob.objective_value)


@pytest.mark.slow
def test_nominal_optimum_is_worse_over_the_same_scenarios(robust_case):
    sc, rob, nom = robust_case
    rows = compare_designs(model.PAPER_TUBE, {"nominal": nom.design, "robust": rob.design}, scenarios=sc, spec=SPEC)
    nominal_row, robust_row = rows
    assert robust_row.worst["meets_spec"] and not nominal_row.worst["meets_spec"]
    assert nominal_row.worst["modulus_margin"] < SPEC.min_modulus_margin
    assert nominal_row.worst["damping_db"] < robust_row.worst["damping_db"]
    # on the nominal tube the nominal optimum is the better one: robustness has a price
    assert nominal_row.damping_db > robust_row.damping_db


_FRESH = """
import json, sys
from pmbc import model
from pmbc.tuning import TuningSpec, tune
spec = TuningSpec(min_modulus_margin=0.5, n_starts=4, seed=0, g_bounds=(1.0, 2.0))
r = tune(model.PAPER_TUBE, spec)
json.dump({"g": r.design.g, "r_c_over_r": r.design.r_c_over_r, "alpha": r.design.alpha,
           "active": list(r.active_bounds)}, sys.stdout)
"""


def test_two_boxes_in_one_process_match_a_fresh_process(nominal):
    """Regression: the problem cache once kept the first box, so a second tune() ran in the old one."""
    import subprocess
    import sys

    boxed = tune(model.PAPER_TUBE, SPEC.replace(g_bounds=(1.0, 2.0)))  # after `nominal` in this process
    fresh = json.loads(subprocess.run([sys.executable, "-c", _FRESH], capture_output=True, text=True,
                                      check=True).stdout)
    assert 1.0 <= boxed.design.g <= 2.0 * (1 + 1e-7)  # IPOPT relaxes bounds by 1e-8
    assert "g_max" in boxed.active_bounds and fresh["active"] == list(boxed.active_bounds)
    for knob in ("g", "r_c_over_r", "alpha"):
        assert getattr(boxed.design, knob) == pytest.approx(fresh[knob], rel=1e-6)
    assert nominal.design.g > 2.0  # the default box's optimum lies outside the small box
