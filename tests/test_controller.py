"""The controller chain, eqs. (6)-(10), against the printed numbers.

References (printed): eq. (8) zeros (s + 10)(s + 1848); eq. (10)
K = (2.087e7 s + 3.858e10)/(s^3 + 1858 s^2 + 3.025e7 s + 2.285e9).
Tolerance: 3 significant figures (relative 5e-3 on rounded prints).
"""

import numpy as np
import pytest

from pmbc import model
from pmbc.model import PAPER_DESIGN, PAPER_PHYSICAL as P, Design, controller, controller_chain, shunt_as_printed
from pmbc.model.poly import peval

SIG3 = 5e-3
CHAIN = controller_chain(P.k, P.k0, P.m, P.r, 1.6, 40.0, 10.0, 10e-9)


def test_eq8_zeros():
    z = np.sort(np.roots(np.asarray(CHAIN["N_a_scaled"].num, float)).real)
    assert z[0] == pytest.approx(-1848.0, rel=SIG3)
    assert z[1] == pytest.approx(-10.0, rel=SIG3)


@pytest.mark.parametrize("i,printed", [(0, 1.0), (1, 1858.0), (2, 3.025e7), (3, 2.285e9)])
def test_eq10_denominator(i, printed):
    K = controller(PAPER_DESIGN, P)
    den = np.asarray(K.den, float) / K.den[0]
    assert den[i] == pytest.approx(printed, rel=SIG3)


@pytest.mark.parametrize("i,printed", [(0, 2.087e7), (1, 3.858e10)])
def test_eq10_numerator(i, printed):
    K = controller(PAPER_DESIGN, P)
    num = np.asarray(K.num, float) / K.den[0]
    assert num[i] == pytest.approx(printed, rel=SIG3)


def test_eq8_denominator_needs_the_ct_scaling_before_augmentation():
    printed = np.array([1.0, 1858.0, 3.025e7, 2.285e9])
    scaled = np.asarray(CHAIN["N_a_scaled"].den, float)
    unscaled = np.asarray(CHAIN["N_a"].den, float)
    np.testing.assert_allclose(scaled, printed, rtol=SIG3)
    assert np.max(np.abs(unscaled - printed) / printed) > 0.5


def test_eq8_gain_is_not_g2k():
    """The printed 0.287 matches neither g^2 k nor g^2 k / c_t (erratum)."""
    g2k = 1.6**2 * P.k
    assert CHAIN["N_a"].num[0] == pytest.approx(g2k, rel=1e-12)
    assert abs(0.287 - g2k) / g2k > 0.3


def test_eq6_as_printed_does_not_give_the_zero_of_eq8():
    z = np.roots(np.asarray(shunt_as_printed(P.k, P.m, 40 * P.r, 1.6).num, float))[0]
    assert abs(z / -1848.0 - 1) > 1.0
    zc = np.roots(np.asarray(CHAIN["N"].num, float))[0]
    assert zc == pytest.approx(-40 * P.r / P.m, rel=1e-12)


def test_augmentation_undoes_the_parallel_piston_term():
    """Fig. 7(b): N_a closed in positive feedback with k0/(s + alpha) gives back N."""
    s = np.array([3j, 100j, 5400j, 1.0 + 1e4j])
    N = CHAIN["N"]
    Na = CHAIN["N_a"]
    na = peval(Na.num, s) / peval(Na.den, s)
    back = na / (1 - P.k0 / (s + 10.0) * na)
    np.testing.assert_allclose(back, peval(N.num, s) / peval(N.den, s), rtol=1e-10)


def test_exact_charge_controller_has_the_integrator():
    Nq = controller(Design(1.6, 40.0, 10.0, integrator=True), P)
    poles = np.roots(np.asarray(Nq.den, float))
    assert np.min(np.abs(poles)) == pytest.approx(0.0, abs=1e-9)
    s = np.array([100j, 5400j])
    Na = CHAIN["N_a_scaled"]
    np.testing.assert_allclose(peval(Nq.num, s) / peval(Nq.den, s), peval(Na.num, s) / peval(Na.den, s) / s, rtol=1e-12)


BAD = [
    ("g", 0.0), ("g", -1.6), ("g", float("nan")), ("g", float("inf")),
    ("r_c_over_r", 0.0), ("r_c_over_r", -40.0),
    ("alpha", 0.0), ("alpha", -10.0), ("alpha", float("inf")),
    ("c_t", 0.0), ("c_t", -1e-8),
]


@pytest.mark.parametrize("field,value", BAD)
def test_bad_design_names_the_field_and_range(field, value):
    kw = dict(g=1.6, r_c_over_r=40.0, alpha=10.0, c_t=10e-9)
    kw[field] = value
    with pytest.raises(ValueError, match=rf"{field} = .* must be > 0"):
        Design(**kw)


def test_bad_design_types():
    with pytest.raises(ValueError, match="integrator"):
        Design(1.6, 40.0, 10.0, integrator="yes")
    with pytest.raises(ValueError, match="g must be a single real number"):
        Design([1.6], 40.0, 10.0)
    with pytest.raises(ValueError, match="nominal"):
        controller(PAPER_DESIGN, model.PAPER_TUBE)
    with pytest.raises(ValueError, match="design"):
        controller({"g": 1.6}, P)


def test_paper_design_constant():
    assert PAPER_DESIGN == Design(g=1.6, r_c_over_r=40.0, alpha=10.0, c_t=10e-9)
    assert PAPER_DESIGN.to_dict()["integrator"] is False
