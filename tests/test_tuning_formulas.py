"""The tuner's any-scalar formulas against the model core (numpy) and against polynomial roots.

Reference: the paper's loop (Table 1, eq. 10, sign +1) has its gain margin (about 1.146)
at DC and a phase margin (about 55.2 deg at 929 Hz); both are python-control's
``stability_margins`` of ``L = -K G_v`` here, tolerance 1e-6 relative.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pmbc import model
from pmbc.model.poly import psub
from pmbc.tuning import formulas as fm

P = model.PAPER_PHYSICAL
W0 = float(np.sqrt(P.k / P.m))


def _polys(tube, g, rcr, alpha, sign=1):
    tf = model.tube_tf(tube)
    NK, DK = fm.controller_polys([np.log(g), np.log(rcr), np.log(alpha)], P, 10e-9)
    return (NK, DK), fm.loop_polys(NK, DK, list(tf.den), list(tf.num_v), list(tf.num_d), sign, W0)


def _abs2(p, z):
    re, im = model.poly.peval_jw(p, z)
    return re * re + im * im


DESIGNS = [(1.6, 40.0, 10.0), (5.5, 270.0, 6300.0), (0.5, 5.0, 300.0), (3.0, 1000.0, 50.0)]
TUBES = [model.PAPER_TUBE, model.Tube(P, piston_pole=10.0),
         model.PAPER_TUBE.perturbed(resonance_factor=1.04, gain_factor=0.85)]


@pytest.mark.parametrize("design", DESIGNS)
@pytest.mark.parametrize("tube", TUBES)
@pytest.mark.parametrize("sign", [1, -1])
def test_frequency_terms_match_the_model_core(design, tube, sign):
    (NK, DK), (A, B, char, Td, KS) = _polys(tube, *design, sign=sign)
    K = model.controller(model.Design(*design), P)
    loop = model.ClosedLoop(tube, K, sign=sign)
    z = np.r_[0.0, np.geomspace(1e-3, 1e2, 60)]
    lT, lS, lKS = fm.frequency_terms(char, A, Td, KS, z)
    for out, term in (("d", lT), ("S", lS), ("KS", lKS)):
        ref = np.abs(loop.freqresp(out, z * W0)) ** 2
        np.testing.assert_allclose(np.exp(term), ref, rtol=1e-9)
    ref_k = np.abs(loop.freqresp("K", [10 * W0]))[0] ** 2
    assert np.exp(fm.hf_gain_term(NK, DK, 10 * W0)) == pytest.approx(ref_k, rel=1e-12)


def test_characteristic_polynomial_is_monic_and_matches_the_loop_poles():
    _, (A, B, char_z, _, _) = _polys(model.PAPER_TUBE, *DESIGNS[0])
    char = np.array(psub(A, B), float)  # the module notes' char = A - B, written here
    np.testing.assert_allclose(np.array(char_z, float), char, rtol=1e-13, atol=1e-13)
    assert char[0] == pytest.approx(1.0, abs=1e-14)
    loop = model.ClosedLoop(model.PAPER_TUBE, model.controller(model.PAPER_DESIGN, P), sign=1)
    np.testing.assert_allclose(np.sort_complex(np.roots(char) * W0), np.sort_complex(loop.poles), rtol=1e-8)


@pytest.fixture(scope="module")
def paper():
    loop = model.ClosedLoop(model.PAPER_TUBE, model.controller(model.PAPER_DESIGN, P), sign=1)
    _, (A, B, _, _, _) = _polys(model.PAPER_TUBE, *DESIGNS[0])
    import control as ct

    tf = model.tube_tf(model.PAPER_TUBE)
    K = model.controller(model.PAPER_DESIGN, P)
    gm, pm = ct.stability_margins(-ct.tf(list(K.num), list(K.den)) * ct.tf(list(tf.num_v), list(tf.den)))[:2]
    m = loop.metrics().margins
    assert m.gain_margin == pytest.approx(gm, rel=1e-6) and m.phase_margin_deg == pytest.approx(pm, rel=1e-6)
    return m, A, B


def test_gain_family_has_its_root_on_the_axis_at_the_gain_margin(paper):
    m, A, B = paper
    assert m.gain_margin_hz == 0.0
    C = np.array(fm.gain_poly(A, B, m.gain_margin), float)
    assert abs(C[-1]) < 1e-9 * np.max(np.abs(C))  # a root at z = 0: the DC crossing
    # just inside the margin Routh says stable, just outside unstable
    assert all(c > 0 for c in fm.gain_routh(A, B, m.gain_margin * (1 - 1e-6)))
    assert not all(c > 0 for c in fm.gain_routh(A, B, m.gain_margin * (1 + 1e-6)))


def test_phase_family_has_its_root_on_the_axis_at_the_phase_margin(paper):
    m, A, B = paper
    theta = np.radians(abs(m.phase_margin_deg))
    re, im = fm.phase_poly(A, B, theta)
    roots = np.roots(np.array(re) + 1j * np.array(im))
    i = np.argmin(np.abs(roots.real))
    assert abs(roots[i].real) < 1e-7
    assert abs(roots[i].imag) * W0 / (2 * np.pi) == pytest.approx(m.phase_margin_hz, rel=1e-6)
    # below the margin the phase-shifted loop is stable, above it is not
    for th, stable in ((0.99 * theta, True), (1.01 * theta, False)):
        re, im = fm.phase_poly(A, B, th)
        assert np.all(np.roots(np.array(re) + 1j * np.array(im)).real < 0) == stable


@given(st.lists(st.floats(-3.0, 3.0), min_size=2, max_size=8), st.floats(0.01, 10.0))
@settings(max_examples=60, deadline=None)
def test_gain_routh_agrees_with_roots(coeffs, k):
    A = [np.float64(1.0)] + [np.float64(abs(c) + 0.1) for c in coeffs]
    B = [np.float64(c) for c in coeffs[1:]]
    C = np.array(fm.gain_poly(A, B, k), float)
    r = np.roots(C)
    with np.errstate(all="ignore"):
        routh = np.array(fm.gain_routh(A, B, k), float)
    # decisive cases only: no root near the axis, no Routh entry near zero
    if np.all(np.isfinite(routh)) and np.min(np.abs(routh)) > 1e-9 and np.min(np.abs(r.real)) > 1e-6:
        assert bool(np.all(routh > 0)) == bool(np.all(r.real < 0))


roots_strategy = st.lists(st.tuples(st.floats(-5.0, 5.0), st.floats(0.0, 5.0)), min_size=1, max_size=4)


@given(roots_strategy, st.booleans())
@settings(max_examples=60, deadline=None)
def test_factor_residual_vanishes_at_a_factorisation(pairs, odd):
    y = []
    for b, c in pairs:
        y += [b, c]
    if odd:
        y.append(1.7)
    n = len(y)
    p = fm.factor_product(y, n)
    assert len(p) == n + 1 and p[0] == 1.0
    assert np.max(np.abs(fm.factor_residual(p, y))) < 1e-9 * max(1.0, np.max(np.abs(p)))


@given(st.lists(st.complex_numbers(max_magnitude=4.0, allow_nan=False, allow_infinity=False), min_size=1, max_size=6))
@settings(max_examples=60, deadline=None)
def test_complex_factor_residual_vanishes_at_the_roots(roots):
    p = np.poly(np.asarray(roots, complex))
    v = [x for r in roots for x in (r.real, r.imag)]
    res = fm.complex_factor_residual(list(p.real), list(p.imag), v)
    assert len(res) == 2 * len(roots)
    assert np.max(np.abs(res)) < 1e-9 * max(1.0, np.max(np.abs(p)))


@given(st.floats(0.01, 10.0), st.floats(0.01, 10.0), st.floats(0.0, 3.0))
@settings(max_examples=100, deadline=None)
def test_decay_terms_hold_iff_the_roots_are_left_of_minus_sigma(b, c, sigma):
    r = np.roots([1.0, b, c])
    left = bool(np.all(r.real < -sigma))
    terms = fm.decay_terms([b, c], sigma, 2)
    if np.min(np.abs(terms)) > 1e-9:
        assert all(t > 0 for t in terms) == left


def test_decay_and_sector_terms_on_a_grid_match_the_roots():
    # the same two criteria as the property tests above, on a fixed grid of factors s^2 + b s + c
    # (hypothesis's 100 draws may miss a narrow wrong band, e.g. a sign slip in the sigma^2 term)
    for b in np.linspace(0.05, 10.0, 25):
        for c in np.linspace(0.05, 10.0, 25):
            r = np.roots([1.0, b, c])
            for sigma in np.linspace(0.0, 3.0, 13):
                terms = fm.decay_terms([b, c], sigma, 2)
                if np.min(np.abs(terms)) > 1e-9:
                    assert all(t > 0 for t in terms) == bool(np.all(r.real < -sigma)), (b, c, sigma)
            zeta = np.min(-r.real / np.abs(r))
            for phi in np.linspace(0.0, 1.5, 13):
                if abs(zeta - np.sin(phi)) > 1e-9:
                    assert (fm.sector_terms([b, c], phi, 2)[0] >= 0) == (zeta >= np.sin(phi)), (b, c, phi)


@given(st.floats(0.01, 10.0), st.floats(0.01, 10.0), st.floats(0.0, 1.5))
@settings(max_examples=100, deadline=None)
def test_sector_terms_hold_iff_the_damping_ratio_is_at_least_sin_phi(b, c, phi):
    r = np.roots([1.0, b, c])
    zeta = np.min(-r.real / np.abs(r))
    terms = fm.sector_terms([b, c], phi, 2)
    if abs(zeta - np.sin(phi)) > 1e-9:
        assert (terms[0] >= 0) == (zeta >= np.sin(phi))


def test_knobs_are_the_exponentials_of_the_scaled_variables():
    assert fm.knobs(np.log([1.6, 40.0, 10.0])) == pytest.approx((1.6, 40.0, 10.0))
