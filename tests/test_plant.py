"""Eqs. (1)-(4) and the displacement output: derived, not trusted.

Reference: eq. (2) G_vi = k0/(s + alpha) - P(s), eq. (3) G_vq = s G_vi, eq. (4)
the empirical form with Table 1. Tolerances: 1e-12 relative for identities.
"""

import casadi as ca
import numpy as np
import pytest

from pmbc import model
from pmbc.model import PAPER_EMPIRICAL as E
from pmbc.model import PAPER_PHYSICAL as P
from pmbc.model.plant import bending_impedance, g_dq, g_vi, g_vq_empirical, g_vq_full, tube_tf
from pmbc.model.poly import peval

S = np.array([1.0 + 2.0j, 30.0j, 5400.0j, -7.0 + 900.0j, 2e4j])


def ev(H, s):
    return peval(H.num, s) / peval(H.den, s)


def test_eq3_is_s_times_eq2_with_k0_in_the_third_term():
    alpha = 10.0
    lhs = ev(g_vq_full(P.k, P.k0, P.m, P.r, alpha), S)
    sgvi = S * ev(g_vi(P.k, P.k0, P.m, P.r, alpha), S)
    np.testing.assert_allclose(lhs, sgvi, rtol=1e-12)
    bend = P.k * (P.k / P.m) / (S**2 + (P.r / P.m) * S + P.k / P.m)
    printed = (P.k0 - P.k) + bend - alpha / (S + alpha)  # eq. (3) as printed
    corrected = (P.k0 - P.k) + bend - P.k0 * alpha / (S + alpha)
    np.testing.assert_allclose(lhs, corrected, rtol=1e-12)
    assert np.max(np.abs(printed - sgvi) / np.abs(sgvi)) > 1e-3


def test_eq4_in_physical_parameters_is_table1():
    ref = E.K / (S**2 + E.a1 * S + E.a2) - E.d
    np.testing.assert_allclose(ev(g_vq_empirical(P.k, P.k0, P.m, P.r), S), ref, rtol=1e-12)


def test_eq1_bending_impedance():
    ref = P.k * (S + P.r / P.m) / (S**2 + (P.r / P.m) * S + P.k / P.m)
    np.testing.assert_allclose(ev(bending_impedance(P.k, P.m, P.r), S), ref, rtol=1e-12)


def test_full_model_tends_to_eq4_as_the_piston_pole_vanishes():
    full = ev(g_vq_full(P.k, P.k0, P.m, P.r, 1e-9), S[1:])
    emp = ev(g_vq_empirical(P.k, P.k0, P.m, P.r), S[1:])
    np.testing.assert_allclose(full, emp, rtol=1e-8)


def test_non_minimum_phase_zero_with_the_piston_mode():
    """Section 3: the piston mode makes v2/q non-minimum phase (a zero in the RHP)."""
    z = np.roots(np.asarray(g_vq_full(P.k, P.k0, P.m, P.r, 10.0).num, float))
    assert np.any(z.real > 1e-9)


def test_displacement_shares_the_bending_poles_and_ignores_the_piston():
    t = tube_tf(model.Tube(P, piston_pole=10.0, displacement_gain=2.0))
    d = ev(model.Rational.of(t.num_d, t.den), S)
    np.testing.assert_allclose(d, ev(g_dq(P.k, P.m, P.r, 2.0), S), rtol=1e-12)
    assert ev(g_dq(P.k, P.m, P.r, 2.0), 0.0) == pytest.approx(2.0)


def test_gain_factor_scales_both_outputs():
    t0 = tube_tf(model.Tube(P, piston_pole=5.0))
    t1 = tube_tf(model.Tube(P, piston_pole=5.0).perturbed(gain_factor=1.3))
    np.testing.assert_allclose(ev(t1.g_vq, S), 1.3 * ev(t0.g_vq, S), rtol=1e-12)
    np.testing.assert_allclose(ev(t1.g_dq, S), 1.3 * ev(t0.g_dq, S), rtol=1e-12)


def test_casadi_and_numpy_evaluations_agree_to_1e_12():
    """DESIGN.md: one formula, three number types; random parameters."""
    x = ca.SX.sym("x", 5)
    tf = tube_tf(k=x[0], k0=x[1], m=x[2], r=x[3], piston_pole=x[4], c_d=1.0)
    w = ca.SX.sym("w")
    vals = []
    for p in (tf.num_v, tf.num_d, tf.den):
        vals += list(model.poly.peval_jw(p, w))
    f = ca.Function("f", [x, w], [ca.vertcat(*vals)])
    rng = np.random.default_rng(11)
    for _ in range(25):
        xv = np.array([P.k, P.k0, P.m, P.r, 10.0]) * rng.uniform(0.5, 2.0, 5)
        wv = rng.uniform(10.0, 2e4)
        tn = tube_tf(k=xv[0], k0=xv[1], m=xv[2], r=xv[3], piston_pole=xv[4])
        ref = np.concatenate([model.poly.peval_jw(p, wv) for p in (tn.num_v, tn.num_d, tn.den)])
        got = np.array(f(xv, wv)).ravel()
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12 * np.max(np.abs(ref)))


def test_batched_numpy_matches_scalar_evaluation():
    rng = np.random.default_rng(5)
    lam = rng.uniform(0.9, 1.1, 30)
    batch = model.PAPER_TUBE.perturbed(resonance_factor=lam, piston_pole=rng.uniform(1, 100, 30))
    tf = tube_tf(batch)
    w = 5400.0
    re, im = model.poly.peval_jw(tf.num_v, w)
    for i in (0, 17, 29):
        ti = tube_tf(batch.sample(i))
        r1, i1 = model.poly.peval_jw(ti.num_v, w)
        assert re[i] == pytest.approx(r1, rel=1e-13)
        assert im[i] == pytest.approx(i1, rel=1e-13)


def test_tube_tf_needs_parameters():
    with pytest.raises(ValueError, match="k, k0, m and r"):
        tube_tf(k=1.0)


# --------------------------------------------------------------------------
# python-control at the edges (reference: python-control itself)
# --------------------------------------------------------------------------

import control  # noqa: E402


def _coeffs(tf, i=0, j=0):
    return np.asarray(tf.num[i][j], float), np.asarray(tf.den[i][j], float)


@pytest.mark.parametrize("piston_pole", [None, 10.0, 250.0])
def test_tube_round_trip_through_control_to_1e_12(piston_pole):
    tube = model.Tube.from_empirical(E, piston_pole=piston_pole)
    G = model.tube_tf(tube).to_control()
    assert (G.noutputs, G.ninputs) == (2, 1) and G.output_labels == ["v2", "d"]
    back = model.tube_from_tf(G[0, 0])
    for name in ("K", "a1", "a2", "d"):
        assert getattr(back.empirical, name) == pytest.approx(getattr(E, name), rel=1e-12)
    if piston_pole is None:
        assert back.piston_pole is None
    else:
        assert back.piston_pole == pytest.approx(piston_pole, rel=1e-12)
    n0, d0 = _coeffs(G)
    n1, d1 = _coeffs(model.tube_tf(back).to_control())
    np.testing.assert_allclose(n1, n0, rtol=1e-12, atol=1e-12 * np.abs(n0).max())
    np.testing.assert_allclose(d1, d0, rtol=1e-12)


def test_tube_to_control_matches_the_formulas_of_eq4():
    G = model.tube_tf(model.PAPER_TUBE).to_control()
    w = np.array([100.0, 5000.0, 5400.0, 2e4])
    # eq. (4) written in the test: K/(s^2 + a1 s + a2) - d
    s = 1j * w
    ref = E.K / (s * s + E.a1 * s + E.a2) - E.d
    np.testing.assert_allclose(G[0, 0](s), ref, rtol=1e-12)
    np.testing.assert_allclose(G[1, 0](s), E.a2 / (s * s + E.a1 * s + E.a2), rtol=1e-12)


@pytest.mark.parametrize("sys, fragment", [
    (control.tf([1.0, 2.0, 3.0], [1.0, 46.0, 2.9e7]), "coefficient of s\\^1 is 2 but"),
    (control.tf([1.0], [1.0, 2.0, 3.0, 4.0, 5.0]), "denominator has order 4"),
    (control.tf([1.0], [1.0, -46.0, 2.9e7]), "not stable"),
    (control.tf([1.0, 0, 0, 0], [1.0, 46.0, 2.9e7]), "not proper"),
    (control.tf([[[1.0]], [[1.0]]], [[[1.0, 1.0]], [[1.0, 1.0]]]), "2 outputs"),
    (control.tf([1.0], [1.0, 1.0], dt=0.1), "discrete-time"),
    ("G", "control.TransferFunction"),
])
def test_tube_from_tf_names_what_does_not_fit(sys, fragment):
    with pytest.raises(ValueError, match=fragment):
        model.tube_from_tf(sys)


def test_rational_round_trip_and_call():
    r = model.controller(model.PAPER_DESIGN, P)
    tf = r.to_control()
    back = model.Rational.from_tf(tf)
    np.testing.assert_allclose(back.num, r.num, rtol=1e-12)
    np.testing.assert_allclose(back.den, r.den, rtol=1e-12)
    s = np.array([1j * 50.0, 2.0 + 3000j, -7.0])
    np.testing.assert_allclose(r(s), tf(s), rtol=1e-12)
    np.testing.assert_allclose(r(1j * np.array([10.0, 5e3])), r.at_jw(np.array([10.0, 5e3])), rtol=1e-14)
    ss = model.Rational.from_tf(control.tf2ss(tf))
    np.testing.assert_allclose(ss(s), tf(s), rtol=1e-9)


@pytest.mark.parametrize("num, den, fragment", [([], [1.0], "at least one numerator"),
                                                ([1.0], [], "at least one numerator"),
                                                ([1.0], [0.0, 0.0], "identically zero")])
def test_rational_rejects_empty_or_zero(num, den, fragment):
    with pytest.raises(ValueError, match=fragment):
        model.Rational.of(num, den)


@pytest.mark.parametrize("sign", [1, -1])
def test_python_control_controller_in_closed_loop_gives_control_feedback_poles(sign):
    K = model.controller(model.PAPER_DESIGN, P).to_control()
    G = model.tube_tf(model.PAPER_TUBE).to_control()[0, 0]
    loop = model.ClosedLoop(G, K, sign=sign)
    ref = np.sort_complex(control.poles(control.feedback(G, K, sign=sign)))
    got = np.sort_complex(np.asarray(loop.poles).ravel())
    np.testing.assert_allclose(got, ref, rtol=1e-9)
    assert bool(loop.stable) == bool(np.all(ref.real < 0))


def test_tube_from_frd_identifies_table1():
    w = 2 * np.pi * np.linspace(10.0, 2500.0, 1600)
    frd = control.frd(model.tube_tf(model.PAPER_TUBE).to_control()[0, 0], w)
    tube = model.tube_from_frd(frd)
    for name in ("K", "a1", "a2", "d"):
        assert getattr(tube.empirical, name) == pytest.approx(getattr(E, name), rel=1e-8)
    flat = control.frd(np.full(w.size, 0.3 + 0j), w)
    with pytest.raises(ValueError, match="same value .* at every frequency: it has no resonance"):
        model.tube_from_frd(flat)
    # an overdamped response (zeta = 3): no resonant peak, so no tube
    s = 1j * w
    over = control.frd(1e6 / (s * s + 2 * 3.0 * 3000.0 * s + 3000.0**2) - 0.01, w)
    with pytest.raises(ValueError, match="no resonant peak"):
        model.tube_from_frd(over)
