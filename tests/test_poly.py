"""Any-scalar polynomial algebra: numpy, floats and CasADi give the same numbers."""

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pmbc.model import poly
from pmbc.model.poly import (Rational, pabs2_jw, padd, pderiv, peval, peval_jw, pjw_parts, pmul, pneg_s,
                        pscale_s, pshift, roots_rows, routh_column, stack)

coef = st.floats(min_value=-10, max_value=10, allow_nan=False, allow_infinity=False)
polys = st.lists(coef, min_size=1, max_size=7)


@given(polys, polys, st.floats(min_value=-3, max_value=3))
def test_product_and_sum_match_numpy(p, q, s):
    # structural degrees: compare values, since numpy trims leading zeros and we do not
    assert len(pmul(p, q)) == len(p) + len(q) - 1
    prod = np.polyval(p, s) * np.polyval(q, s)
    assert peval(pmul(p, q), s) == pytest.approx(prod, abs=1e-9 * (1 + abs(prod)))
    ref = np.polyval(p, s) + np.polyval(q, s)
    assert peval(padd(p, q), s) == pytest.approx(ref, abs=1e-9 * (1 + abs(ref)))


@given(polys, st.floats(min_value=-5, max_value=5))
def test_evaluation_at_jw_in_real_arithmetic(p, w):
    re, im = peval_jw(p, w)
    z = np.polyval(p, 1j * w)
    assert re == pytest.approx(z.real, abs=1e-9 * (1 + abs(z)))
    assert im == pytest.approx(z.imag, abs=1e-9 * (1 + abs(z)))


@given(polys, st.floats(min_value=-3, max_value=3))
def test_abs2_and_parts_in_w_squared(p, w):
    z = np.polyval(p, 1j * w)
    assert peval(pabs2_jw(p), w * w) == pytest.approx(abs(z) ** 2, rel=1e-9, abs=1e-9)
    E, O = pjw_parts(p)
    assert peval(E, w * w) == pytest.approx(z.real, abs=1e-8 * (1 + abs(z)))
    assert w * peval(O, w * w) == pytest.approx(z.imag, abs=1e-8 * (1 + abs(z)))


@given(polys, st.floats(min_value=-3, max_value=3), st.floats(min_value=0.1, max_value=5))
def test_substitutions(p, s, c):
    assert peval(pneg_s(p), s) == pytest.approx(np.polyval(p, -s), abs=1e-8 * (1 + abs(np.polyval(p, -s))))
    assert peval(pscale_s(p, c), s) == pytest.approx(np.polyval(p, c * s), rel=1e-9, abs=1e-8)
    assert peval(pshift(p, c), s) == pytest.approx(np.polyval(p, s - c), rel=1e-8, abs=1e-7)
    if len(p) > 1:
        np.testing.assert_allclose(pderiv(p), np.polyder(p), atol=1e-12)


@settings(max_examples=60)
@given(st.lists(st.floats(min_value=-4, max_value=4), min_size=1, max_size=6))
def test_routh_column_decides_hurwitz(roots_re):
    rng = np.random.default_rng(len(roots_re))
    roots = np.array(roots_re) + 0.0j
    # turn half of them into complex pairs
    p = np.real(np.poly(np.concatenate([roots, np.conj(roots[: len(roots) // 2] + 1j * rng.uniform(0.5, 2))])))
    if np.min(np.abs(np.roots(p).real)) < 1e-3:
        return  # too close to the axis for a sign test in floating point
    col = routh_column(list(p))
    assert all(c > 0 for c in col) == bool(np.all(np.roots(p).real < 0))


def test_batched_roots_match_numpy():
    rng = np.random.default_rng(3)
    C = rng.normal(size=(200, 6))
    R = roots_rows(C)
    for i in range(200):
        np.testing.assert_allclose(np.sort_complex(R[i]), np.sort_complex(np.roots(C[i])), rtol=1e-8, atol=1e-10)


def test_degree_drops_keep_the_other_roots_and_pad_with_nan():
    # leading zeros are trimmed per row: the row keeps its own roots, the lost ones are nan
    C = np.array([[0.0, 1.0, 2.0], [1.0, 3.0, 2.0], [0.0, 0.0, 5.0], [0.0, 0.0, 0.0], [1.0, np.nan, 1.0]])
    R = roots_rows(C)
    np.testing.assert_allclose(R[0, 0], -2.0, rtol=1e-14)
    assert np.isnan(R[0, 1])
    np.testing.assert_allclose(np.sort(R[1].real), [-2.0, -1.0])
    assert np.isnan(R[2:]).all()


def test_batched_roots_with_mixed_degrees_match_numpy_roots():
    # numpy.roots trims leading zeros too: every row against it, degrees 0-6 mixed in one batch
    rng = np.random.default_rng(11)
    C = rng.normal(size=(300, 7))
    lead = rng.integers(0, 7, size=300)
    C[np.arange(7)[None, :] < lead[:, None]] = 0.0
    R = roots_rows(C)
    for i in range(300):
        ref = np.roots(C[i])
        got = R[i][np.isfinite(R[i])]
        assert got.size == ref.size == 6 - lead[i]
        np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(ref), rtol=1e-7, atol=1e-9)
        assert np.isnan(R[i, ref.size:]).all()


def test_stack_broadcasts_scalars_and_rejects_ragged_batches():
    a = stack([1.0, np.arange(3.0), 2.0])
    assert a.shape == (3, 3)
    with pytest.raises(ValueError, match="inconsistent batch sizes"):
        stack([np.ones(2), np.ones(3)])


def test_casadi_and_numpy_agree_to_1e_12():
    """DESIGN.md: the same formula evaluated by numpy and by CasADi SX."""
    x = ca.SX.sym("x", 3)
    p = [x[0], x[1] * x[2], 2.0, x[0] / x[2]]
    q = [1.0, x[1], x[2] * x[2]]
    H = Rational.of(p, q) * Rational.of([x[0], 1.0], [1.0, x[1]]) + Rational.of([3.0], [1.0, x[2]])
    w = ca.SX.sym("w")
    out = ca.vertcat(*H.eval_jw(w), peval(routh_column(H.den), 1.3))
    f = ca.Function("f", [x, w], [out])
    rng = np.random.default_rng(7)
    for _ in range(20):
        xv = rng.uniform(0.5, 2.0, 3)
        wv = rng.uniform(0.1, 10.0)
        pn = [xv[0], xv[1] * xv[2], 2.0, xv[0] / xv[2]]
        qn = [1.0, xv[1], xv[2] * xv[2]]
        Hn = Rational.of(pn, qn) * Rational.of([xv[0], 1.0], [1.0, xv[1]]) + Rational.of([3.0], [1.0, xv[2]])
        ref = np.array([*Hn.eval_jw(wv), peval(routh_column(Hn.den), 1.3)])
        got = np.array(f(xv, wv)).ravel()
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12 * np.max(np.abs(ref)))


def test_to_tf_needs_an_index_for_a_batch():
    with pytest.raises(ValueError, match="index="):
        poly.to_tf([np.ones(3)], [1.0, 1.0])
    tf = poly.to_tf([np.arange(1.0, 4.0)], [1.0, 1.0], index=2)
    assert tf(0) == pytest.approx(3.0)
