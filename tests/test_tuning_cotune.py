"""tuning.cotune: co-tuning of the damping and tracking loops, verified by the model core.

The acceptance reference (issue 13): on 10^5 default-drift samples the tuned
tracking design has P(unstable) = 0, median absolute rms error <= 2.5 %, p95
<= 5 %, evaluated with model.twoloop.tracking_samples, a subset re-checked
with python-control (Parseval written in the test).
"""

from __future__ import annotations

import control
import numpy as np
import pytest

from pmbc import model, tuning
from pmbc.model.twoloop import OuterLoop, TrackingDesign, tracking_samples
from pmbc.tuning.cotune import CotuneProblem, CotuneSpec, cotune, verify

ROBUST = model.Design(g=4.7175881909, r_c_over_r=150.6916000368, alpha=3356.512022979)
NOM = model.PAPER_TUBE


@pytest.fixture(scope="module")
def small_set():
    return tuning.scenario_box(NOM, points_per_axis=2)


def _rms_control(design, tube, scan):
    """Parseval rms of e_k = a_k (T/T_nom - 1)/(1 + C T), every factor from python-control."""
    def inner(t):
        tf = model.tube_tf(t)
        K = model.controller(design.inner, NOM.params)
        Gv = control.tf(np.array(tf.num_v, float), np.array(tf.den, float))
        Gd = control.tf(np.array(tf.num_d, float), np.array(tf.den, float))
        Kc = control.tf(np.array(K.num, float), np.array(K.den, float))
        return Gd * control.feedback(control.tf([1], [1]), Kc * Gv, sign=design.sign)

    C = control.tf(np.array(design.outer.rational.num, float), np.array(design.outer.rational.den, float))
    s = 1j * scan.harmonic_rad_s
    T, Tn = inner(tube)(s), inner(NOM)(s)
    e = model.triangle_harmonics(scan) * (T / Tn - 1) / (1 + C(s) * T)
    return np.sqrt(0.5 * np.sum(np.abs(e) ** 2)) / scan.amplitude


def test_integral_outer_loop_on_a_fixed_inner_design(small_set):
    spec = CotuneSpec(tune_inner=False, n_starts=1, grid_points=30, band_points=20)
    r = cotune(small_set, spec, start=ROBUST)
    assert r.design.inner == ROBUST and r.design.outer.family == "integral"
    # the worst case is set by a bound: the outer or the inner modulus margin is active
    active = min(r.per_loop["outer"]["modulus_margin"] / 0.5, r.per_loop["inner"]["modulus_margin"] / 0.35)
    assert 1.0 <= active < 1.01
    # verification is the model core's, re-derived here with python-control
    tubes = small_set.tubes
    p = tubes.params
    worst = max(_rms_control(r.design, model.Tube(model.PhysicalParams(
        k=float(p.k[i]), k0=float(p.k0[i]), m=float(p.m[i]), r=float(p.r[i])),
        piston_pole=float(tubes.piston_pole[i]), displacement_gain=float(tubes.displacement_gain[i])),
        model.PAPER_SCAN) for i in range(small_set.size))
    assert r.worst_rms_error == pytest.approx(worst, rel=1e-8)
    # a larger integral gain would break a margin, a smaller one tracks worse
    lo = verify(TrackingDesign(ROBUST, OuterLoop("integral", k_i=0.8 * r.design.outer.k_i)), small_set, spec,
                model.PAPER_SCAN)
    hi = verify(TrackingDesign(ROBUST, OuterLoop("integral", k_i=1.2 * r.design.outer.k_i)), small_set, spec,
                model.PAPER_SCAN)
    assert lo["verified"] and lo["worst_case"]["rms_error"] > r.worst_rms_error
    assert not hi["verified"] and "modulus margin" in hi["reason"]
    entry = r.design_entry()
    assert entry["structure"] == "tracking" and entry["feedforward"] == "nominal_inverse"
    assert entry["outer"]["family"] == "integral"
    assert entry["outer"]["num"] == [pytest.approx(r.design.outer.k_i)] and entry["outer"]["den"] == [1.0, 0.0]
    assert set(entry["loops"]["inner"]) == {"stable", "modulus_margin", "gain_margin_db", "phase_margin_deg"}


def test_verify_rejects_an_unstable_design(small_set):
    ver = verify(TrackingDesign(ROBUST, OuterLoop("integral", k_i=3e5)), small_set, CotuneSpec(),
                 model.PAPER_SCAN)
    assert not ver["verified"] and "unstable" in ver["reason"]
    assert ver["worst_case"]["rms_error"] == np.inf


@pytest.mark.parametrize("kwargs, match", [
    ({"objective": "speed"}, "objective"),
    ({"objective": "damping"}, "max_rms_error"),
    ({"min_outer_modulus_margin": 1.0}, "min_outer_modulus_margin"),
    ({"k_i_bounds": (10.0, 1.0)}, "k_i_bounds"),
    ({"family": "none", "tune_inner": False}, "nothing to tune"),
    ({"feedback_sign": True}, "boolean"),
    ({"weight": float("nan")}, "weight"),
])
def test_bad_specs_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CotuneSpec(**kwargs)


def test_problem_reuse_is_checked(small_set):
    spec = CotuneSpec(tune_inner=False, n_starts=1, grid_points=10, band_points=5)
    prob = CotuneProblem(small_set, spec, model.PAPER_SCAN, ROBUST.c_t)
    with pytest.raises(ValueError, match="problem was built"):
        cotune(small_set, spec.replace(min_inner_modulus_margin=0.3), start=ROBUST, problem=prob)
    # the NLP's tracking term is the model core's squared rms error, tube by tube
    k_i = 700.0
    x = np.r_[np.log([ROBUST.g, ROBUST.r_c_over_r, ROBUST.alpha, k_i]), 0.0, 0.0]
    J = np.asarray(prob.j_fn(x)).ravel()
    out = tracking_samples(TrackingDesign(ROBUST, OuterLoop("integral", k_i=k_i)), NOM, small_set.tubes,
                           model.PAPER_SCAN, margins=False)
    np.testing.assert_allclose(np.exp(0.5 * J), out["rms_error"], rtol=1e-9)


@pytest.mark.slow
def test_cotuned_design_meets_the_acceptance_on_1e5_default_drift_samples():
    from pmbc.robustness.uncertainty import DEFAULT_UNCERTAINTY

    scen = tuning.scenario_box(NOM)
    r = cotune(scen, CotuneSpec(n_starts=1), start=ROBUST)
    assert r.solver["n_tubes"] == 27
    p = DEFAULT_UNCERTAINTY.sample(100_000, seed=0)
    tubes = NOM.perturbed(resonance_factor=p.resonance_factor, gain_factor=p.gain_factor,
                          damping_factor=p.damping_factor, piston_pole=p.piston_pole)
    out = tracking_samples(r.design, NOM, tubes, model.PAPER_SCAN, margins=False)
    assert out["stable"].all()  # P(unstable) = 0
    e = out["rms_error"]
    assert np.median(e) <= 0.025
    assert np.percentile(e, 95) <= 0.05
    for i in range(0, 100_000, 12_500):  # a subset with python-control
        one = NOM.perturbed(resonance_factor=float(p.resonance_factor[i]), gain_factor=float(p.gain_factor[i]),
                            damping_factor=float(p.damping_factor[i]), piston_pole=float(p.piston_pole[i]))
        assert e[i] == pytest.approx(_rms_control(r.design, one, model.PAPER_SCAN), rel=1e-7)


def test_tracking_aware_damping_loop_meets_a_sensitivity_bound(small_set):
    """The damping loop alone (family none), |S| <= 1.2 up to the tenth scan harmonic."""
    spec = CotuneSpec(family="none", objective="damping", max_rms_error=0.5, max_sensitivity=1.2,
                      n_starts=1, grid_points=30, band_points=20)
    r = cotune(small_set, spec, start=ROBUST)
    K = model.controller(r.design.inner, NOM.params)
    w = np.linspace(0.0, 2 * np.pi * 400.0, 4001)
    S = np.abs(model.ClosedLoop(small_set.tubes, K, 1).freqresp("S", w))
    assert np.max(S) <= 1.2 * (1 + 1e-3)
    assert r.worst_case["max_sensitivity_band"] <= 1.2
    # the robust optimum has |S| ~ 1.7-1.9 at scan frequencies: the bound costs damping
    S_rob = np.abs(model.ClosedLoop(small_set.tubes, model.controller(ROBUST, NOM.params), 1).freqresp("S", w))
    assert np.max(S_rob) > 1.2
    assert r.damping_db < verify(TrackingDesign(ROBUST, OuterLoop("none")), small_set, spec,
                                 model.PAPER_SCAN)["worst_case"]["damping_db"]


def _slowest_pole_control(design, scen):
    """Largest real part of the closed two-loop poles over the scenario tubes, from python-control:
    the damping loop ``G_d / (1 - sign K G_v)`` inside the unity outer loop ``C``."""
    K = model.controller(design.inner, NOM.params)
    Kc = control.tf(np.array(K.num, float), np.array(K.den, float))
    C = control.tf(np.array(design.outer.rational.num, float), np.array(design.outer.rational.den, float))
    tubes, p = scen.tubes, scen.tubes.params
    worst = -np.inf
    for i in range(scen.size):
        tf = model.tube_tf(model.Tube(model.PhysicalParams(k=float(p.k[i]), k0=float(p.k0[i]), m=float(p.m[i]),
                                                           r=float(p.r[i])),
                                      piston_pole=float(tubes.piston_pole[i]),
                                      displacement_gain=float(tubes.displacement_gain[i])))
        Gv = control.tf(np.array(tf.num_v, float), np.array(tf.den, float))
        Gd = control.tf(np.array(tf.num_d, float), np.array(tf.den, float))
        inner = Gd * control.feedback(control.tf([1], [1]), Kc * Gv, sign=design.sign)
        # the product keeps the tube's own (stable, uncancelled) poles; they lie left of the slowest one
        worst = max(worst, float(np.max(control.feedback(C * inner, 1).poles().real)))
    return worst


def test_verify_holds_the_decay_rate_against_python_control_poles(small_set):
    design = TrackingDesign(ROBUST, OuterLoop("integral", k_i=700.0))
    spec = CotuneSpec(tune_inner=False, n_starts=1, grid_points=30, band_points=20, min_inner_modulus_margin=0.3)
    slowest = _slowest_pole_control(design, small_set)
    assert slowest < 0  # stable: the verdict below is about the decay rate, not stability
    ok = verify(design, small_set, spec, model.PAPER_SCAN)
    assert ok["verified"], ok["reason"]
    assert ok["worst_case"]["max_real_pole"] == pytest.approx(slowest, rel=1e-8)
    # a required decay just faster than the slowest pole must fail, just slower must pass
    fast = verify(design, small_set, spec.replace(min_decay_rate=-1.01 * slowest), model.PAPER_SCAN)
    assert not fast["verified"] and "decay rate" in fast["reason"]
    slow = verify(design, small_set, spec.replace(min_decay_rate=-0.99 * slowest), model.PAPER_SCAN)
    assert slow["verified"], slow["reason"]
