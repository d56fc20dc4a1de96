"""Verification by the model core: the paper's loop (sign +1) as the reference.

References, computed here independently of the tuner and of ``model.ClosedLoop``: the
loop is closed by python-control (``feedback``) from the tube of Table 1 and the
controller of eq. (10); its margins are python-control's ``stability_margins``, its
decay rate the real part of python-control's poles, and its peaks (damping, modulus
margin) are read off a dense frequency grid written in this file. Roughly: damping
23.5 dB (the paper's "about 25 dB"), gain margin 1.146 (1.19 dB) at DC, phase margin
55.2 deg, modulus margin 0.128. Tolerances as stated in each test.
"""

import json

import numpy as np
import pytest

from pmbc import model
from pmbc.tuning import TuningSpec, scenario_box
from pmbc.tuning.nlp import PlantSet
from pmbc.tuning.spec import dense_grid, solver_grid
from pmbc.tuning.verify import constraint_checks, evaluate, objective_value, verify, worst_case

P = model.PAPER_PHYSICAL
SPEC = TuningSpec(max_controller_effort=100.0, max_hf_gain=0.05)
GOOD = model.Design(g=5.5, r_c_over_r=270.0, alpha=6300.0)


@pytest.fixture(scope="module")
def reference():
    """The paper's loop (sign +1) by python-control and a dense grid: what ``evaluate`` must report."""
    import control as ct

    tf = model.tube_tf(model.PAPER_TUBE)
    K = model.controller(model.PAPER_DESIGN, P)
    Gv, Gd = ct.tf(list(tf.num_v), list(tf.den)), ct.tf(list(tf.num_d), list(tf.den))
    Kc = ct.tf(list(K.num), list(K.den))
    L = -1 * Kc * Gv  # q = r + K v2: negative-feedback form L = -K G_v
    S = ct.feedback(ct.tf([1.0], [1.0]), L)  # 1 / (1 + L)
    Td = Gd * S
    gm, pm, _, _ = ct.stability_margins(L)[:4]
    w = np.r_[0.0, np.geomspace(1.0, 1e6, 400_001)]
    mag = {name: np.abs(H(1j * w)) for name, H in (("open", Gd), ("Td", Td), ("S", S))}
    return dict(gm=gm, pm=pm, decay=-np.max(np.real(Td.poles())),
                damping_db=20 * np.log10(mag["open"].max() / mag["Td"].max()),
                modulus=1.0 / mag["S"].max())


@pytest.fixture(scope="module")
def nominal():
    plants = PlantSet.build(model.PAPER_TUBE, P)
    return plants, evaluate([model.PAPER_DESIGN, GOOD], plants, SPEC)


def test_the_paper_design_as_python_control_and_a_dense_grid_see_it(nominal, reference):
    _, ev = nominal
    ref = reference
    assert ev.stable.shape == (2, 1) and ev.stable[0, 0]
    # the grid's peak is a lower bound within (grid step)^2 of the true one: 1e-3 dB here
    assert ev.damping_db[0, 0] == pytest.approx(ref["damping_db"], abs=2e-3)
    assert ev.gain_margin_db[0, 0] == pytest.approx(20 * np.log10(ref["gm"]), abs=1e-6)
    assert ev.phase_margin_deg[0, 0] == pytest.approx(ref["pm"], abs=1e-4)
    assert ev.modulus_margin[0, 0] == pytest.approx(ref["modulus"], rel=1e-6)
    assert ev.decay_rate[0, 0] == pytest.approx(ref["decay"], rel=1e-8)  # the slow pole near -alpha
    m = model.ClosedLoop(model.PAPER_TUBE, model.controller(model.PAPER_DESIGN, P), 1).metrics()
    assert ev.controller_effort[0, 0] == pytest.approx(m.controller_effort, rel=1e-9)


def test_dense_grid_values_never_exceed_the_refined_model_values(nominal):
    _, ev = nominal
    # the verified figure is the worse of the refined peak and the dense grid
    assert np.all(ev.damping_db <= ev.damping_db_model + 1e-12)
    assert np.all(ev.damping_db_dense >= ev.damping_db_model - 1e-6)
    assert ev.dense_points >= 10 * (solver_grid(SPEC).size - 1)


def test_constraint_checks_report_value_bound_and_slack(nominal, reference):
    _, ev = nominal
    checks = {c.name: c for c in constraint_checks(ev, 0, SPEC)}
    assert set(checks) == {"decay_rate", "modulus_margin", "gain_margin_db", "phase_margin_deg",
                           "controller_effort", "hf_gain"}
    mm = checks["modulus_margin"]
    assert not mm.satisfied and mm.value == pytest.approx(reference["modulus"], rel=1e-6)
    assert mm.slack == pytest.approx(mm.value - 0.5) and mm.relative_slack == pytest.approx(mm.slack / 0.5)
    eff = checks["controller_effort"]
    assert eff.sense == "<=" and not eff.satisfied and eff.slack == pytest.approx(100.0 - eff.value)
    assert checks["phase_margin_deg"].satisfied and checks["hf_gain"].satisfied
    json.dumps([c.to_dict() for c in checks.values()], allow_nan=False)


def test_verification_of_the_paper_design_fails_on_its_gain_margin(nominal, reference):
    _, ev = nominal
    ver = verify(ev, 0, SPEC)
    assert not ver.verified and ver.stable
    # 1.19 dB against 6 dB is the largest relative shortfall (0.80; the modulus margin's is 0.74)
    assert ver.most_violated.name == "gain_margin_db"
    assert ver.worst_violation == pytest.approx(1 - 20 * np.log10(reference["gm"]) / 6.0, abs=1e-6)
    assert ver.exchange["k"] == [pytest.approx(reference["gm"], rel=1e-6)]  # the destabilising gain factor
    assert "gain_margin_db" in ver.reason
    json.dumps(ver.to_dict(), allow_nan=False)


def test_an_optimistic_solver_objective_proposes_the_peak_frequencies(nominal):
    _, ev = nominal
    true = objective_value(ev, 1, SPEC)
    ver = verify(ev, 1, SPEC.replace(max_hf_gain=None), solver_objective=true + 0.5)
    assert not ver.verified and ver.objective_gap == pytest.approx(0.5)
    z = np.array(ver.exchange["z"])
    assert z.size >= 1 and np.any(np.abs(z - ev.peak_z[1, 0]) < 1e-12)
    assert verify(ev, 1, SPEC.replace(max_hf_gain=None), solver_objective=true).verified


def test_scenario_violations_propose_the_unseen_tubes(reference):
    sc = scenario_box(model.PAPER_TUBE, points_per_axis=2, piston_pole=None)
    plants = PlantSet.build(sc.tubes, P)
    ev = evaluate([model.PAPER_DESIGN], plants, SPEC)
    # gain factor 1.2 with the eq. (4) tube: DC loop gain 0.872 * 1.2 > 1, unstable
    unstable = np.flatnonzero(~ev.stable[0])
    assert set(unstable) == set(np.flatnonzero(sc.gain_factor > reference["gm"]))
    ver = verify(ev, 0, SPEC, active=[0])
    assert not ver.stable and set(unstable) <= set(ver.exchange["tubes"])
    assert 0 not in ver.exchange["tubes"]
    wc = worst_case(ev, 0)
    assert wc["n_unstable"] == unstable.size and np.isnan(wc["damping_db"])


def test_evaluate_rejects_integrator_designs_and_non_designs(nominal):
    plants, _ = nominal
    with pytest.raises(ValueError, match="integrator"):
        evaluate([model.Design(1.6, 40, 10, integrator=True)], plants, SPEC)
    with pytest.raises(ValueError, match="Design"):
        evaluate([(1.6, 40, 10)], plants, SPEC)


def test_dense_grid_is_ten_times_the_solver_grid():
    spec = TuningSpec()
    assert dense_grid(spec).size >= 10 * (solver_grid(spec).size - 1)
