"""tuning.shaping: robust input shaping over a family of tubes (cvxpy).

References: eq. (5) of the paper (``c_k = a_k / H_nom(j w_k)``, model.scan's
shaped_reference), shape/absolute errors recomputed per tube with
model.feedforward.shape_figures (itself held to time-domain period means in
test_feedforward), the CVaR written here as the mean of the worst (1 - beta)
share, and optimality cross-checks between objectives.
"""

import numpy as np
import pytest

from pmbc import model
from pmbc.model.feedforward import shape_figures
from pmbc.tuning import scenario_box
from pmbc.tuning.shaping import ShapingError, ShapingSpec, design_shaping, loop_responses, verify_shaping

SCAN = model.PAPER_SCAN  # 64 odd harmonics up to 127
NOM = model.PAPER_TUBE
K = model.controller(model.PAPER_DESIGN, NOM.params)


def drift(n, seed, piston=True):
    """Resonance +-5 %, damping x0.5-2 (log), piston pole 1-100 rad/s (log); gain fixed."""
    rng = np.random.default_rng(seed)
    return NOM.perturbed(resonance_factor=rng.uniform(0.95, 1.05, n),
                         damping_factor=np.exp(rng.uniform(np.log(0.5), np.log(2.0), n)),
                         piston_pole=np.exp(rng.uniform(0.0, np.log(100.0), n)) if piston else "keep")


@pytest.fixture(scope="module")
def train():
    return drift(200, 0)


@pytest.fixture(scope="module")
def small():
    return drift(60, 5)


@pytest.fixture(scope="module")
def fresh():
    return drift(2000, 1)


def _errors(result, tubes, error, controller=None):
    Hd, _, stable = loop_responses(tubes, SCAN, controller)
    f = shape_figures(result.signal.response(Hd[stable]), SCAN)
    return f.rms_shape_error if error == "shape" else f.rms_error


@pytest.mark.parametrize("error", ["absolute", "shape"])
@pytest.mark.parametrize("closed", [False, True])
def test_one_nominal_training_tube_reproduces_eq5(error, closed):
    ctrl = K if closed else None
    r = design_shaping(NOM, NOM, SCAN, ShapingSpec(error=error), controller=ctrl)
    H = model.ClosedLoop(NOM, K, 1).transfer("d" if closed else "open_d")
    ref = model.shaped_reference(H, SCAN)  # eq. (5)
    np.testing.assert_allclose(r.signal.coefficients, ref, rtol=0, atol=1e-7 * np.max(np.abs(ref)))
    np.testing.assert_allclose(r.eq5.coefficients, ref, rtol=1e-12)
    np.testing.assert_allclose(r.nominal_response * r.eq5.coefficients, model.triangle_harmonics(SCAN), rtol=1e-12)
    assert r.status == "optimal" and r.constraints == () and r.objective_value < 1e-7


def test_resonance_damping_piston_drift_worst_case_third_of_eq5(train, fresh):
    r = design_shaping(train, NOM, SCAN, ShapingSpec(objective="worst", error="shape"))
    v = verify_shaping(r, fresh)
    assert v.n == v.n_stable == 2000
    assert v.robust.max <= v.eq5.max / 3
    assert v.robust.p95 <= v.eq5.p95
    # the reported objective is the metric's worst case on the training tubes, recomputed
    e = _errors(r, train, "shape")
    assert r.objective_value == pytest.approx(e.max(), rel=1e-12)
    assert r.objective_eq5 > 3 * r.objective_value
    # the scale of a shape design is fixed at the least training gain = 1
    Hd, _, _ = loop_responses(train, SCAN)
    assert np.min(shape_figures(r.signal.response(Hd), SCAN).static_gain) == pytest.approx(1.0, abs=1e-9)


def test_feedback_robust_shaping_beats_eq5_on_the_closed_loop(train, fresh):
    r = design_shaping(train, NOM, SCAN, ShapingSpec(objective="worst"), controller=K, sign=1)
    assert r.closed_loop and r.n_train == 200
    v = verify_shaping(r, fresh, controller=K, sign=1)
    assert v.n_stable == 2000
    assert v.robust.max <= v.eq5.max / 1.5
    assert v.robust.p95 <= v.eq5.p95
    with pytest.raises(ValueError, match="loop"):
        verify_shaping(r, fresh)


def test_pure_gain_drift_ties_eq5_and_has_no_shape_error():
    box = scenario_box(NOM, resonance_factor=(1.0, 1.0), gain_factor=(0.8, 1.2), piston_pole=None,
                       points_per_axis=5)
    rng = np.random.default_rng(4)
    fresh = NOM.perturbed(gain_factor=rng.uniform(0.8, 1.2, 500))
    r = design_shaping(box.tubes, NOM, SCAN, ShapingSpec(error="absolute"))
    v = verify_shaping(r, fresh)
    # no worse than eq. (5) on absolute error (the worst gains are the box ends)
    assert r.objective_value <= r.objective_eq5 * (1 + 1e-7)
    assert v.robust.max <= v.eq5.max * (1 + 1e-7)
    # and: nothing without a sensor fixes a gain error -- the best is a rescaled eq. (5), shape error 0
    assert v.figures["robust"]["rms_shape_error"].max < 1e-7
    assert v.figures["eq5"]["rms_shape_error"].max < 1e-12
    # the minimax scale: error |gamma s - 1| / sqrt(3) with s = 2 / (0.8 + 1.2) = 1: ties eq. (5)'s 0.2/sqrt(3)
    assert r.objective_value == pytest.approx(0.2 / np.sqrt(3), rel=1e-4)
    rs = design_shaping(box.tubes, NOM, SCAN, ShapingSpec(error="shape"))
    assert rs.objective_value < 1e-7


def test_peak_charge_bound_is_active_and_met(small):
    r0 = design_shaping(small, NOM, SCAN, ShapingSpec(error="absolute"))
    bound = 0.8 * r0.eq5.peak
    r = design_shaping(small, NOM, SCAN, ShapingSpec(error="absolute", max_charge=bound))
    (c,) = r.constraints
    assert c.name == "peak_charge" and c.active and c.bound == bound
    assert r.active_constraints == ("peak_charge",)
    q = r.signal.waveform()
    assert np.max(np.abs(q)) <= bound * (1 + 1e-7)
    assert np.max(np.abs(q)) == pytest.approx(bound, rel=1e-5)
    assert r.signal.peak <= bound * (1 + 2e-3)  # between the samples, too
    assert r.objective_value > r0.objective_value  # the bound costs accuracy
    # the same bound through the voltage and c_t
    rv = design_shaping(small, NOM, SCAN, ShapingSpec(error="absolute", max_voltage=bound / 10e-9))
    np.testing.assert_allclose(rv.signal.coefficients, r.signal.coefficients, rtol=0, atol=1e-6 * bound)


def test_slew_and_hf_bounds(small):
    r0 = design_shaping(small, NOM, SCAN, ShapingSpec(error="absolute"))
    slew = 0.7 * r0.signal.slew_rate
    r = design_shaping(small, NOM, SCAN, ShapingSpec(error="absolute", max_slew=slew, hf_cutoff_hz=2000.0,
                                                     max_hf_rms=1e3))
    by = {c.name: c for c in r.constraints}
    assert by["peak_slew"].active and not by["hf_rms"].active
    assert np.max(np.abs(r.signal.derivative().waveform())) <= slew * (1 + 1e-7)
    hf = SCAN.frequency_hz * SCAN.orders > 2000.0
    rms0 = np.sqrt(0.5 * np.sum(np.abs(r0.signal.coefficients[hf]) ** 2))
    rh = design_shaping(small, NOM, SCAN, ShapingSpec(error="absolute", hf_cutoff_hz=2000.0,
                                                      max_hf_rms=0.5 * rms0))
    assert rh.active_constraints == ("hf_rms",)
    assert np.sqrt(0.5 * np.sum(np.abs(rh.signal.coefficients[hf]) ** 2)) <= 0.5 * rms0 * (1 + 1e-6)


def test_infeasible_bound_raises_naming_it(small):
    # a shape design must reach the full amplitude (g* >= 1) on every tube: 1 nC is far too little
    with pytest.raises(ShapingError, match=r"infeasible.*peak_charge <= 1e-09") as info:
        design_shaping(small, NOM, SCAN, ShapingSpec(error="shape", max_charge=1e-9))
    assert info.value.status == "infeasible" and info.value.solver == "CLARABEL"


def test_cvar_and_mean_objectives_are_what_they_say(train):  # 200 tubes: the worst 10 % are 20
    worst = design_shaping(train, NOM, SCAN, ShapingSpec(objective="worst", error="absolute"))
    mean = design_shaping(train, NOM, SCAN, ShapingSpec(objective="mean", error="absolute"))
    cvar = design_shaping(train, NOM, SCAN, ShapingSpec(objective="cvar", beta=0.9, error="absolute"))
    e_w, e_m, e_c = (_errors(r, train, "absolute") for r in (worst, mean, cvar))
    assert mean.objective_value == pytest.approx(e_m.mean(), rel=1e-12)
    top = np.sort(e_c)[-20:]  # the worst 10 % of 200 tubes
    assert cvar.objective_value == pytest.approx(top.mean(), rel=1e-9)
    # each design is best at its own statistic
    assert e_m.mean() <= e_w.mean() and e_m.mean() <= e_c.mean()
    assert e_w.max() <= e_m.max() and e_w.max() <= e_c.max() * (1 + 1e-6)
    assert top.mean() <= np.sort(e_w)[-20:].mean() * (1 + 1e-6)
    assert top.mean() <= np.sort(e_m)[-20:].mean()


def test_deterministic(train):
    spec = ShapingSpec(objective="worst", error="shape")
    a = design_shaping(train, NOM, SCAN, spec)
    b = design_shaping(train, NOM, SCAN, spec)
    np.testing.assert_array_equal(a.signal.coefficients, b.signal.coefficients)


@pytest.mark.slow
def test_second_solver_agrees():
    import cvxpy as cp

    spec = ShapingSpec(objective="worst", error="shape")
    others = [s for s in ("ECOS", "SCS") if s in cp.installed_solvers()]
    if not others:
        pytest.skip("no second conic solver installed")
    # first-order SCS on 40 tubes, the same (full) program. Its tolerance is 1e-7:
    # at 1e-5 the worst-case shape error (about 1.7e-3) came out 1.0e-3 relative high with scs 3.4.0
    # (4e-4 with 3.3.2), i.e. 1.7e-6 absolute, which a 1e-5 stopping rule does not promise; at 1e-7 it
    # is within 6e-5 relative with both (about 1 s)
    small = drift(40, 0)
    ref = design_shaping(small, NOM, SCAN, spec)
    c = design_shaping(small, NOM, SCAN, spec.replace(solver=others[0], accuracy=1e-7))
    # stated tolerance: the worst-case shape error within 2e-4 relative, the coefficients within 1e-5 of
    # eq. (5)'s largest coefficient
    assert c.objective_value == pytest.approx(ref.objective_value, rel=2e-4)
    scale = np.max(np.abs(ref.eq5.coefficients))
    np.testing.assert_allclose(c.signal.coefficients, ref.signal.coefficients, rtol=0, atol=1e-5 * scale)


def test_unstable_training_loops_are_dropped_and_counted():
    # without a piston term the paper's loop is unstable above gain ~1.146 (tuning.scenarios)
    tubes = NOM.perturbed(gain_factor=np.array([0.9, 1.0, 1.1, 1.3]))
    r = design_shaping(tubes, NOM, SCAN, controller=K, sign=1)
    assert r.n_train == 3 and r.n_dropped_unstable == 1
    with pytest.raises(ValueError, match="stable loop"):
        design_shaping(NOM.perturbed(gain_factor=np.array([1.3, 1.5])), NOM, SCAN, controller=K, sign=1)


def test_result_json():
    import json

    r = design_shaping(drift(10, 3), NOM, SCAN, ShapingSpec(max_charge=1.0))
    d = json.loads(json.dumps(r.to_dict()))
    assert d["solver"]["name"] == "CLARABEL" and d["solver"]["status"] == "optimal"
    assert d["constraints"][0]["name"] == "peak_charge" and d["constraints"][0]["active"] is False


@pytest.mark.parametrize("kw, match", [
    (dict(objective="median"), "objective"),
    (dict(error="relative"), "error"),
    (dict(beta=1.0), "beta"),
    (dict(max_charge=-1.0), "max_charge"),
    (dict(max_slew=float("nan")), "max_slew"),
    (dict(hf_cutoff_hz=1000.0), "hf_cutoff_hz and max_hf_rms"),
    (dict(solver=""), "solver"),
])
def test_bad_spec(kw, match):
    with pytest.raises(ValueError, match=match):
        ShapingSpec(**kw)


def test_bad_call():
    with pytest.raises(ValueError, match="not installed"):
        design_shaping(NOM, NOM, SCAN, ShapingSpec(solver="NOSUCH"))
    with pytest.raises(ValueError, match="single"):
        design_shaping(NOM, drift(3, 0), SCAN)
    with pytest.raises(model.ConfigError, match=r"\[shaping\].*objective"):
        ShapingSpec.from_dict({"objective": "best"})
    with pytest.raises(model.ConfigError, match="max_charg"):
        ShapingSpec.from_dict({"max_charg": 1.0})


def test_inaccurate_solve_raises_with_its_status(monkeypatch, small):
    import cvxpy as cp

    solve = cp.Problem.solve

    def inaccurate(self, *args, **kwargs):
        out = solve(self, *args, **kwargs)
        self._status = cp.OPTIMAL_INACCURATE
        return out

    monkeypatch.setattr(cp.Problem, "solve", inaccurate)
    with pytest.raises(ShapingError, match="optimal_inaccurate") as info:
        design_shaping(small, NOM, SCAN)
    assert info.value.status == "optimal_inaccurate"


@pytest.mark.parametrize("error", ["absolute", "shape"])
def test_optimum_equals_the_textbook_program_written_here(error):
    # the same program written plainly: a complex variable, one norm per tube, in a loop
    import cvxpy as cp

    scan = model.Scan(max_harmonic=31, samples_per_period=128)
    tubes = drift(15, 7)
    r = design_shaping(tubes, NOM, scan, ShapingSpec(objective="worst", error=error))
    H, _, _ = loop_responses(tubes, scan)
    a = model.triangle_harmonics(scan) / scan.amplitude
    c = cp.Variable(a.size, complex=True)
    t = cp.Variable()
    cons = []
    for Hi in H:
        y = cp.multiply(Hi * scan.amplitude * 1e6, c)  # c in units of 1e-6 / amplitude
        if error == "shape":
            g = cp.real(a @ y) / (a @ a)  # <y, f_d> / <f_d, f_d>
            cons += [g >= 1, cp.norm(y - g * a, 2) / np.sqrt(2) <= t]
        else:
            cons.append(cp.norm(y - a, 2) / np.sqrt(2) <= t)
    cp.Problem(cp.Minimize(t), cons).solve(solver="CLARABEL")
    assert r.objective_value == pytest.approx(t.value, rel=1e-6)
    assert r.objective_value == pytest.approx(np.max(_errors_on(r, H, scan, error)), rel=1e-12)


def _errors_on(result, H, scan, error):
    f = shape_figures(result.signal.response(H), scan)
    return f.rms_shape_error if error == "shape" else f.rms_error


@pytest.mark.parametrize("error", ["absolute", "shape"])
def test_working_set_gives_the_full_programs_optimum(train, error):
    spec = ShapingSpec(objective="worst", error=error)
    ws = design_shaping(train, NOM, SCAN, spec.replace(working_set=True))
    full = design_shaping(train, NOM, SCAN, spec)
    assert full.n_solves == 1 and full.n_working == 200
    assert ws.n_working < 200
    assert ws.objective_value == pytest.approx(full.objective_value, rel=1e-5)
    scale = np.max(np.abs(full.eq5.coefficients))
    np.testing.assert_allclose(ws.signal.coefficients, full.signal.coefficients, rtol=0, atol=1e-4 * scale)
