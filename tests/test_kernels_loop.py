"""Loop-figure kernels (model.kernels_loop) against the numpy reference path and closed forms.

References: the numpy implementation kept beside each kernel (``model.damping``
band peak, ``model.margins.peaks`` grid scan and Newton search,
``model.poly.roots_rows`` polish); the resonant peak of a second-order mode
written here, ``max_w |1/(s^2 + 2 zeta s + 1)| = 1/(2 zeta sqrt(1 - zeta^2))``
at ``w = sqrt(1 - 2 zeta^2)``; ``numpy.roots``; a dense frequency grid.
"""

import numpy as np
import pytest

from pmbc import model
from pmbc.model import damping, kernels, kernels_loop, poly
from pmbc.model.margins import peaks

pytestmark = pytest.mark.skipif(kernels.numba is None, reason="numba not installed")


@pytest.fixture(params=[True, False], ids=["kernels", "numpy"])
def path(request):
    """Run a test on the compiled path and on the numpy reference path."""
    saved = kernels.ENABLED
    kernels.ENABLED = request.param
    yield request.param
    kernels.ENABLED = saved


def _second_order(zeta, w_n):
    """Rows of ``w_n^2 / (s^2 + 2 zeta w_n s + w_n^2)`` and their exact peak and peak frequency."""
    n = zeta.size
    num = np.column_stack([np.zeros(n), np.zeros(n), w_n**2])
    den = np.column_stack([np.ones(n), 2 * zeta * w_n, w_n**2])
    return num, den, 1.0 / (2 * zeta * np.sqrt(1 - zeta**2)), w_n * np.sqrt(1 - 2 * zeta**2)


def _both_paths(fn):
    saved = kernels.ENABLED
    try:
        kernels.ENABLED = True
        got = fn()
        kernels.ENABLED = False
        ref = fn()
    finally:
        kernels.ENABLED = saved
    return got, ref


def test_band_peak_is_the_closed_form_peak_of_a_second_order_mode(path):
    rng = np.random.default_rng(1)
    zeta = np.exp(rng.uniform(np.log(1e-4), np.log(0.3), 400))
    w_n = rng.uniform(0.5, 2.0, 400)
    num, den, peak, w_peak = _second_order(zeta, w_n)
    poles = np.array([np.roots(d) for d in den])
    pk, w = damping.band_peak(num, den, w_n / 2, w_n * 2, poles=poles)
    np.testing.assert_allclose(pk, peak, rtol=1e-10)
    np.testing.assert_allclose(w, w_peak, rtol=1e-7)


def test_peak_gains_are_the_closed_form_peak_of_a_second_order_mode(path):
    rng = np.random.default_rng(2)
    zeta = np.exp(rng.uniform(np.log(1e-4), np.log(0.5), 400))
    w_n = rng.uniform(0.5, 2.0, 400)
    num, den, peak, w_peak = _second_order(zeta, w_n)
    (pk, w), = peaks.peak_gains([num], den, np.ones(400))
    # |den(jw)|^2 as a polynomial in w^2 loses about eps / zeta^2 relative near the peak
    rounding = 1e-11 + 20 * np.finfo(float).eps / zeta**2
    assert np.all(np.abs(pk - peak) <= rounding * peak)
    np.testing.assert_allclose(w, w_peak, rtol=1e-7)


def _two_mode_rows(n, rng, lo=0.005, hi=0.3):
    """Numerators and quartic denominators with two modes of damping ``lo``-``hi`` near ``w = 1``."""
    from numpy.polynomial import polynomial as npoly

    den = np.empty((n, 5))
    for r in range(n):
        w = rng.uniform(0.3, 3.0, 2)
        z = rng.uniform(lo, hi, 2)
        den[r] = npoly.polymul([w[0] ** 2, 2 * z[0] * w[0], 1.0], [w[1] ** 2, 2 * z[1] * w[1], 1.0])[::-1]
    return rng.normal(size=(n, 4)), den


def test_band_peak_kernel_matches_the_numpy_reference_and_a_dense_grid():
    rng = np.random.default_rng(8)
    num, den = _two_mode_rows(300, rng)
    w_lo = rng.uniform(0.2, 0.8, 300)
    w_hi = w_lo * rng.uniform(2.0, 6.0, 300)
    poles = np.array([np.roots(d) for d in den])  # some outside the band: whole-band brackets
    got, ref = _both_paths(lambda: damping.band_peak(num, den, w_lo, w_hi, poles=poles))
    for g, r in zip(got, ref):
        np.testing.assert_allclose(g, r, rtol=1e-12, atol=0.0)
    w = np.geomspace(w_lo, w_hi, 200001, axis=1)
    H = np.abs(np.array([np.polyval(a, 1j * wr) / np.polyval(b, 1j * wr) for a, b, wr in zip(num, den, w)]))
    assert np.all(got[0] >= H.max(axis=1) * (1 - 1e-12))
    np.testing.assert_allclose(got[0], H.max(axis=1), rtol=1e-6)


def test_newton_falls_back_to_golden_section_without_a_maximum_inside():
    # |1/(s + 1)|^2 falls monotonically: no sign change of the slope, so no Newton result
    num_eo = damping._even_odd(np.array([[0.0, 1.0]]), np.ones(1))
    den_eo = damping._even_odd(np.array([[1.0, 1.0]]), np.ones(1))
    x, F, ok = damping._newton_log(num_eo, den_eo, np.ones(1), np.array([[0.0]]), np.array([[-1.0]]),
                                   np.array([[1.0]]), np.array([[-np.inf]]))
    assert not ok.any()
    # and band_peak still returns the band edge, |1/(j w_lo + 1)|, on both paths
    got, ref = _both_paths(lambda: damping.band_peak(np.array([[1.0]]), np.array([[1.0, 1.0]]), 0.5, 2.0))
    for pk, w in (got, ref):
        np.testing.assert_allclose(pk, 1 / np.sqrt(1.25), rtol=1e-12)
        np.testing.assert_allclose(w, 0.5, rtol=1e-12)


def test_newton_max_kernel_matches_the_numpy_reference():
    rng = np.random.default_rng(11)
    num, den = _two_mode_rows(300, rng)
    P, Q = peaks._abs2(num, np.ones(300)), peaks._abs2(den, np.ones(300))
    lo = rng.uniform(0.1, 2.0, (300, 3))
    hi = lo * rng.uniform(1.01, 3.0, (300, 3))
    nu, F, ok = kernels_loop.newton_max(P, Q, lo, hi, peaks._NEWTON, peaks._NEWTON_TOL)
    nu_r, F_r, ok_r = peaks._newton_max_numpy(P, Q, lo, hi)
    np.testing.assert_array_equal(ok, ok_r)
    assert 0.2 < ok.mean() < 1.0  # both outcomes exercised
    np.testing.assert_allclose(nu[ok], nu_r[ok], rtol=1e-12)
    np.testing.assert_allclose(F[ok], F_r[ok], rtol=1e-12)
    # a success is a local maximum inside its bracket: no higher value just beside it
    y = nu[ok] ** 2
    rows = np.nonzero(ok)[0]
    for eps in (1e-6, -1e-6):
        Fy = poly.polyval_rows(P[rows], (y * (1 + eps))[:, None])[:, 0] / poly.polyval_rows(
            Q[rows], (y * (1 + eps))[:, None])[:, 0]
        assert np.all(Fy <= F[ok] * (1 + 1e-12))
    assert np.all((nu[ok] >= lo[ok]) & (nu[ok] <= hi[ok]))


def test_grid_scan_kernel_matches_the_numpy_local_maxima():
    rng = np.random.default_rng(5)
    num, den = _two_mode_rows(200, rng)
    w_ref = np.ones(200)
    Q = peaks._abs2(den, w_ref)
    Ps = [peaks._abs2(num, w_ref), peaks._abs2(num[:, 2:], w_ref)]  # two widths: padded in the kernel
    Ps[1][:3] = 0.0  # rows with a single (flat) maximum repeat their best one
    Ps[0][3, 0] = np.nan  # non-finite values are never a maximum
    got, ref = _both_paths(lambda: peaks._grid_top_maxima(Ps, Q))
    for g, r in zip(got, ref):
        np.testing.assert_array_equal(g, r)


def test_polished_roots_match_the_numpy_reference_and_numpy_roots():
    rng = np.random.default_rng(3)
    C = rng.normal(size=(500, 7))
    C[:4, 0] = 0.0  # a degree drop
    # multiple roots, where a Newton step can raise the residual and must be refused
    C[-3:] = [np.poly([1, 1, 1, -0.5, 2, -3]), np.poly([0.3, 0.3, -1, -1, 2, 1e-3]), np.poly([1, 1, 1, 1, 2, 3])]
    got, ref = _both_paths(lambda: poly.roots_rows(C))
    # the kernel path's Aberth roots come in another order within a row than LAPACK's
    got_s, ref = np.sort_complex(got), np.sort_complex(ref)
    np.testing.assert_array_equal(np.isnan(got_s), np.isnan(ref))
    fin = np.isfinite(ref)
    fin[-3:] = False  # clusters are conditioned to eps^(1/multiplicity): checked by residual below
    np.testing.assert_allclose(got_s[fin], ref[fin], rtol=1e-12, atol=1e-14)
    unpolished = poly.roots_rows(C[-3:], polish=0)
    for r in range(3):
        z0 = unpolished[r]
        floor = 8 * np.finfo(float).eps * np.polyval(np.abs(C[-3 + r]), np.abs(z0))  # rounding of B(z)
        res = np.abs(np.polyval(C[-3 + r], got[-3 + r]))
        assert np.all(res <= np.abs(np.polyval(C[-3 + r], z0)) + floor), r
    for r in (0, 10, 499):
        np.testing.assert_allclose(np.sort_complex(got[r][np.isfinite(got[r])]),
                                   np.sort_complex(np.roots(np.trim_zeros(C[r], "f"))), rtol=1e-9)


def test_loop_metrics_are_the_same_on_both_paths():
    rng = np.random.default_rng(4)
    n = 200
    tubes = model.PAPER_TUBE.perturbed(resonance_factor=rng.uniform(0.8, 1.2, n), gain_factor=rng.uniform(0.6, 1.4, n),
                                       damping_factor=np.exp(rng.uniform(np.log(0.3), np.log(3.0), n)),
                                       piston_pole=np.exp(rng.uniform(0.0, np.log(100.0), n)))
    K = model.controller(model.PAPER_DESIGN, model.PAPER_PHYSICAL)
    got, ref = _both_paths(lambda: model.ClosedLoop(tubes, K, 1).metrics()._columns())
    assert np.asarray(ref["stable"]).sum() > n // 2
    for key, r in ref.items():
        g = got[key]
        if r is None:
            continue
        np.testing.assert_array_equal(np.isnan(np.asarray(g, float)), np.isnan(np.asarray(r, float)), err_msg=key)
        # a peak's frequency is set by a flat maximum: to about the square root of the value's rounding
        tol = 1e-6 if key.endswith("_hz") else 1e-9
        np.testing.assert_allclose(np.asarray(g, float), np.asarray(r, float), rtol=tol, atol=0.0, err_msg=key)


def test_pmul_of_numpy_batches_is_the_per_sample_convolution():
    rng = np.random.default_rng(6)
    p = [rng.normal(size=50) for _ in range(4)]
    q = [rng.normal(size=50) + 1j * rng.normal(size=50) for _ in range(3)]
    got = np.stack(poly.pmul(p, q), axis=1)
    ref = np.array([np.polymul(np.array(p)[:, r], np.array(q)[:, r]) for r in range(50)])
    np.testing.assert_allclose(got, ref, rtol=1e-14, atol=1e-14)
    # and a batch gives what the any-scalar loop gives sample by sample
    one = poly.pmul([c[7] for c in p], [c[7] for c in q])
    np.testing.assert_array_equal(got[7], np.array(one))
