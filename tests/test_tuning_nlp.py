"""The CasADi NLP: the same numbers as numpy (1e-12), derivatives as finite differences of the model core."""

import numpy as np
import pytest

from pmbc import model
from pmbc.tuning import TuningSpec, scenario_box
from pmbc.tuning.nlp import BACKOFF, PlantSet, Problem, gain_grid, get_problem, phase_grid
from pmbc.tuning.optimise import _starts, _State
from pmbc.tuning.spec import dense_grid, solver_grid

P = model.PAPER_PHYSICAL
SPEC = TuningSpec(max_controller_effort=50.0, max_hf_gain=1.0)


def _problem(tubes, spec=SPEC, slots=1):
    plants = PlantSet.build(tubes, P)
    prob = get_problem(plants, spec, solver_grid(spec), gain_grid(spec), phase_grid(spec), slots)
    state = _State(spec, plants)
    state.active = list(range(slots))
    return plants, prob, state


def _points(plants, prob, state, p, spec=SPEC, seed=0):
    U = _starts(prob, plants, state, spec)
    X = prob.start_x(U, prob.initial_t(U, plants, state.active), plants, state.active, p)
    # away from an exact factorisation, so that the equality rows are not all zero
    X[:, 4:] *= 1 + 0.01 * np.random.default_rng(seed).standard_normal(X[:, 4:].shape)
    return X


def test_plant_set_holds_the_model_core_coefficients_and_open_loop_peak():
    plants = PlantSet.build(model.PAPER_TUBE, P)
    tf = model.tube_tf(model.PAPER_TUBE)
    np.testing.assert_allclose(plants.D[0], np.array(tf.den, float))
    w = np.geomspace(0.99, 1.01, 200001) * plants.w0
    dense = np.max(np.abs(model.ClosedLoop(model.PAPER_TUBE, model.controller(model.PAPER_DESIGN, P), 1)
                          .freqresp("open_d", w)))
    assert plants.open_peak[0] == pytest.approx(dense, rel=1e-8)
    assert plants.w0 == pytest.approx(2 * np.pi * 859.38, rel=1e-4)  # Table 1: 859.4 Hz


def test_spread_order_lists_the_centre_then_the_vertices_of_a_box():
    sc = scenario_box(model.PAPER_TUBE, points_per_axis=3)
    order = PlantSet.build(sc.tubes, P).spread_order()
    assert sorted(order) == list(range(27))
    assert order[0] == 13  # the centre of the 3x3x3 grid
    vertices = {i for i in range(27) if all(c in (0, 2) for c in np.unravel_index(i, (3, 3, 3)))}
    assert set(order[1:9]) == vertices


@pytest.mark.parametrize("bad", [lambda: PlantSet.build("tube", P),
                                 lambda: PlantSet.build(model.PAPER_TUBE, "params"),
                                 lambda: PlantSet.build(model.PAPER_TUBE, scenario_box(model.PAPER_TUBE).tubes.params)])
def test_plant_set_rejects_bad_input(bad):
    with pytest.raises(ValueError):
        bad()


CASES = [
    ("damping_db", model.PAPER_TUBE, 1),
    ("damping_ratio", model.PAPER_TUBE, 1),
    ("damping_db", model.Tube(P, piston_pole=10.0), 1),
    ("damping_db", scenario_box(model.PAPER_TUBE, points_per_axis=2).tubes, 3),
]


@pytest.mark.parametrize("objective, tubes, slots", CASES)
def test_numpy_and_casadi_constraints_agree_to_1e12(objective, tubes, slots):
    spec = SPEC.replace(objective=objective)
    plants, prob, state = _problem(tubes, spec, slots)
    p, used = prob.params(plants, state.active, [0.7, 1.3], [1.5], [0.5])
    X = _points(plants, prob, state, p, spec)
    Gn = prob.g_numpy(X, p)
    Gc = np.array([np.asarray(prob.g_fn(x, p)).ravel() for x in X])
    assert Gn.shape == (len(X), prob.n_g)
    # relative to the magnitude of each value, with a floor of 1 (values near zero are the
    # differences of O(1) terms: bounds and logs of ratios)
    assert np.max(np.abs(Gn - Gc) / (1.0 + np.abs(Gc))) < 1e-12


def _model_ln_abs2(tube, u, output, w):
    d = model.Design(*np.exp(u))
    loop = model.ClosedLoop(tube, model.controller(d, P), sign=1)
    return np.log(np.abs(loop.freqresp(output, w)) ** 2)


def test_casadi_derivatives_agree_with_finite_differences_of_the_model_core():
    """Jacobian rows of the grid constraints vs central differences of model.ClosedLoop.freqresp."""
    import casadi as ca

    plants, prob, state = _problem(model.PAPER_TUBE)
    p, _ = prob.params(plants, [0])
    J = ca.Function("J", [prob.x_sym, prob.p_sym], [ca.jacobian(prob.g_sym, prob.x_sym)])
    rng = np.random.default_rng(7)
    z = prob.z
    w = z * plants.w0
    lo, hi = SPEC.log_bounds
    for _ in range(4):
        u = lo + (hi - lo) * rng.uniform(0.2, 0.8, 3)
        x = np.r_[u, 0.0, np.ones(prob.n_x - 4)]
        Jx = np.asarray(J(x, p).full())
        for group, output in (("peak", "d"), ("modulus", "S"), ("effort", "KS")):
            rows = Jx[prob.groups[group][0]][: z.size, :3]
            h = 1e-6
            fd = np.stack([(_model_ln_abs2(model.PAPER_TUBE, u + h * e, output, w)
                            - _model_ln_abs2(model.PAPER_TUBE, u - h * e, output, w)) / (2 * h)
                           for e in np.eye(3)], axis=1)
            np.testing.assert_allclose(rows, fd, rtol=1e-5, atol=1e-6 * (1 + np.max(np.abs(fd))))
        # the epigraph variable enters the peak rows with -1, nothing else does
        assert np.all(Jx[prob.groups["peak"][0], 3] == -1.0)


def test_casadi_derivatives_of_the_hurwitz_rows_agree_with_numpy_differences():
    import casadi as ca

    plants, prob, state = _problem(model.PAPER_TUBE)
    p, _ = prob.params(plants, [0], [], [1.5], [0.4])
    J = ca.Function("J", [prob.x_sym, prob.p_sym], [ca.jacobian(prob.g_sym, prob.x_sym)])
    X = _points(plants, prob, state, p, seed=3)
    for x in X[:2]:
        Jx = np.asarray(J(x, p).full())
        h = 1e-6 * np.maximum(1.0, np.abs(x))
        fd = np.stack([(prob.g_numpy(x + h[i] * e, p)[0] - prob.g_numpy(x - h[i] * e, p)[0]) / (2 * h[i])
                       for i, e in enumerate(np.eye(prob.n_x))], axis=1)
        for group in ("char", "decay", "gain", "phase"):
            sl = prob.groups[group][0]
            np.testing.assert_allclose(Jx[sl], fd[sl], rtol=1e-5, atol=1e-6 * (1 + np.max(np.abs(fd[sl]))))


def test_unused_slots_are_switched_off_and_used_ones_bounded():
    plants, prob, _ = _problem(model.PAPER_TUBE)
    lbg, ubg = prob.g_bounds((1, 0, 0, 0))
    sl, _, _, _ = prob.groups["modulus"]
    assert np.all(np.isinf(ubg[sl][prob.z.size:])) and np.all(ubg[sl][: prob.z.size] == 0.0)
    lbg2, ubg2 = prob.g_bounds((1, 2, 0, 0))
    assert np.all(ubg2[sl][: prob.z.size + 2] == 0.0) and np.all(np.isinf(ubg2[sl][prob.z.size + 2:]))
    sl, _, _, _ = prob.groups["char"]
    assert np.all(lbg[sl] == 0.0) and np.all(ubg[sl] == 0.0)
    with pytest.raises(ValueError, match="slots"):
        prob.params(plants, [0], z_extra=np.ones(100))


def test_bounds_are_tightened_by_the_backoff():
    plants, prob, _ = _problem(model.PAPER_TUBE)
    assert gain_grid(SPEC)[-1] == pytest.approx(SPEC.min_gain_margin * (1 + BACKOFF))
    assert prob.sigma_z * plants.w0 > SPEC.min_decay_rate


def test_grid_bounds_sit_inside_the_spec_by_the_backoff():
    """The modulus, effort and roll-off rows are the model core's ln|.|^2 plus a bound tightened by BACKOFF.

    Reference: ``ln|S|^2 <= -2 ln m'``, ``ln|K S|^2 <= 2 ln E'``, ``ln|K(j w_hf)|^2 <= 2 ln K'`` with
    ``m' = m (1 + b)``, ``E' = E (1 - b)``, ``K' = K (1 - b)``, the values from model.ClosedLoop.
    """
    plants, prob, state = _problem(model.PAPER_TUBE)
    p, used = prob.params(plants, [0])
    u = np.log([1.6, 40.0, 10.0])
    x = np.zeros(prob.n_x)
    x[:3] = u
    g = np.asarray(prob.g_fn(x, p)).ravel()
    w = prob.z * plants.w0
    b = BACKOFF
    expected = {
        "modulus": _model_ln_abs2(model.PAPER_TUBE, u, "S", w) + 2 * np.log(SPEC.min_modulus_margin * (1 + b)),
        "effort": _model_ln_abs2(model.PAPER_TUBE, u, "KS", w) - 2 * np.log(SPEC.max_controller_effort * (1 - b)),
        "hf_gain": _model_ln_abs2(model.PAPER_TUBE, u, "K", [prob.w_hf]) - 2 * np.log(SPEC.max_hf_gain * (1 - b)),
    }
    for name, ref in expected.items():
        sl = prob.groups[name][0]
        np.testing.assert_allclose(g[sl][:ref.size], ref, rtol=1e-9, atol=1e-9, err_msg=name)


def test_problems_are_cached_per_structure_spec_and_grids():
    plants = PlantSet.build(model.PAPER_TUBE, P)
    z, k, th = solver_grid(SPEC), gain_grid(SPEC), phase_grid(SPEC)
    a = get_problem(plants, SPEC, z, k, th)
    assert get_problem(plants, SPEC.replace(seed=5, n_starts=2), z, k, th) is a  # starts do not matter
    # the knob box is passed per solve, never read from the cached problem
    assert get_problem(plants, SPEC.replace(g_bounds=(1.0, 2.0)), z, k, th) is a
    assert get_problem(plants, SPEC.replace(min_modulus_margin=0.4), z, k, th) is not a
    assert get_problem(plants, SPEC, dense_grid(SPEC), k, th) is not a
    assert isinstance(a, Problem) and a.build_seconds > 0


def test_a_screened_start_solves_to_a_local_optimum():
    plants, prob, state = _problem(model.PAPER_TUBE)
    p, used = prob.params(plants, [0])
    U = _starts(prob, plants, state, SPEC)
    assert np.all(prob.screen(U, plants, [0]) == 0.0)  # the starts meet every Hurwitz condition
    x0 = prob.start_x(U[:1], prob.initial_t(U[:1], plants, [0]), plants, [0], p)[0]
    sol = prob.solve(x0, p, used, SPEC.log_bounds)
    assert sol.success and sol.iterations > 0 and sol.seconds > 0
    assert -10 * sol.t / np.log(10) > 30.0  # dB, far above the paper's 23.5
