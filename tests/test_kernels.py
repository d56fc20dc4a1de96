"""Compiled kernels (model.kernels) against the numpy reference path and an explicit fine grid.

References: the numpy implementation kept beside each kernel
(``model.scan._peak_abs_numpy``), and the continuous peak of
``sum_k Im(c_k exp(j k w0 t))`` written here on a fine time grid.
"""

import numpy as np
import pytest

from pmbc import model
from pmbc import robustness as rb
from pmbc.model import kernels, scan as scan_mod

SCAN = model.PAPER_SCAN
pytestmark = pytest.mark.skipif(kernels.numba is None, reason="numba not installed")


@pytest.fixture
def numpy_path():
    """Run a block with the numpy reference path, restoring the switch after."""
    saved = kernels.ENABLED

    def use(flag):
        kernels.ENABLED = flag

    yield use
    kernels.ENABLED = saved


def _coefficients(n, rng):
    """Triangle-like harmonics (1/k^2) plus a resonance bump of random height, phase and order."""
    k = SCAN.orders.astype(float)
    c = (rng.normal(size=(n, k.size)) + 1j * rng.normal(size=(n, k.size))) / k**2
    bump = rng.integers(3, k.size - 3, size=n)
    c[np.arange(n), bump] += rng.uniform(0.0, 0.3, n) * np.exp(1j * rng.uniform(0, 2 * np.pi, n))
    return c


def _masks():
    N2 = SCAN.samples_per_period // 2
    whole = (np.ones(N2, bool), np.zeros(N2), np.full(N2, 0.5 * SCAN.period_s))
    t = SCAN.time_s[:N2]
    half = 0.25 * SCAN.central_fraction
    first = t < 0.25 * SCAN.period_s
    central = (SCAN.central_mask[:N2], np.where(first, 0.0, (0.5 - half) * SCAN.period_s),
               np.where(first, half * SCAN.period_s, 0.5 * SCAN.period_s))
    return {"whole": whole, "central": central}


def _kernel(x, c, masks, seeds):
    return kernels.peak_abs(x, c, SCAN.harmonic_rad_s, SCAN.frequency_hz, SCAN.period_s / x.shape[1],
                            *masks, seeds)


@pytest.mark.parametrize("seeds", [1, 2, 4])
@pytest.mark.parametrize("part", ["whole", "central"])
def test_peak_kernel_matches_the_numpy_reference_on_random_batches(seeds, part):
    rng = np.random.default_rng(16 + seeds)
    c = _coefficients(400, rng)
    x = scan_mod._waveform(c, SCAN)
    masks = _masks()[part]
    ref = scan_mod._peak_abs_numpy(x, c, SCAN, *masks, seeds=seeds)
    got = _kernel(x, c, masks, seeds)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=0.0)


def test_peak_kernel_is_the_continuous_peak_of_the_harmonic_series():
    rng = np.random.default_rng(3)
    c = _coefficients(40, rng)
    x = scan_mod._waveform(c, SCAN)
    got = _kernel(x, c, _masks()["whole"], 4)
    # the series written out on a grid 64x finer than the samples (half a period: |x| repeats)
    t = np.linspace(0.0, 0.5 * SCAN.period_s, 64 * SCAN.samples_per_period // 2 + 1)
    fine = np.abs(np.imag(c @ np.exp(1j * np.outer(SCAN.harmonic_rad_s, t)))).max(axis=1)
    coarse = np.abs(x[:, : SCAN.samples_per_period // 2]).max(axis=1)
    # the crest between the samples: never below any point of the fine grid, and above it
    # by no more than the fine grid's own resolution ...
    assert np.all(got >= fine * (1 - 1e-12))
    np.testing.assert_allclose(got, fine, rtol=1e-5)
    # ... where the samples alone miss it by more than that
    assert np.mean(fine - coarse > 1e-4 * fine) > 0.5


def test_peak_kernel_propagates_non_finite_rows_like_numpy():
    rng = np.random.default_rng(5)
    c = _coefficients(6, rng)
    x = scan_mod._waveform(c, SCAN)
    x[1, 7] = np.nan
    x[2, :] = np.nan
    x[3, 11] = np.inf
    c[4] = np.nan  # finite samples, non-finite harmonics: the refinement is dropped, not the sample peak
    masks = _masks()["whole"]
    ref = scan_mod._peak_abs_numpy(x, c, SCAN, *masks, seeds=2)
    got = _kernel(x, c, masks, 2)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
    np.testing.assert_array_equal(np.isinf(got), np.isinf(ref))
    fin = np.isfinite(ref)
    np.testing.assert_allclose(got[fin], ref[fin], rtol=1e-12)
    assert np.isnan(got[1]) and np.isnan(got[2]) and np.isinf(got[3])


def test_sweep_figures_and_verdicts_are_the_same_on_both_paths(numpy_path):
    ev = rb.Evaluator(rb.SweepConfig(chunk_size=256))
    p = rb.DEFAULT_UNCERTAINTY.sample_chunk(0, 256, 256, seed=7)
    numpy_path(False)
    ref = rb.evaluate(ev, p)
    numpy_path(True)
    got = rb.evaluate(ev, p)
    assert ref.keys() == got.keys()
    for key in ref:
        a, b = np.asarray(got[key]), np.asarray(ref[key])
        if a.dtype.kind == "f":
            np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=key)
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-300, err_msg=key)
        else:
            np.testing.assert_array_equal(a, b, err_msg=key)


def _lightly_damped_rows(n, rng):
    """Numerators and quartic denominators with two modes of damping 0.5 % - 30 % near w = 1."""
    from numpy.polynomial import polynomial as npoly

    den = np.empty((n, 5))
    for r in range(n):
        w = rng.uniform(0.3, 3.0, 2)
        z = rng.uniform(0.005, 0.3, 2)
        den[r] = npoly.polymul([w[0] ** 2, 2 * z[0] * w[0], 1.0], [w[1] ** 2, 2 * z[1] * w[1], 1.0])[::-1]
    num = rng.normal(size=(n, 4))
    return num, den


@pytest.mark.parametrize("iterations", [0, 5, 20])
def test_golden_kernel_matches_the_numpy_reference(iterations):
    from pmbc.model.margins import peaks

    rng = np.random.default_rng(11 + iterations)
    num, den = _lightly_damped_rows(300, rng)
    w_ref = np.ones(300)
    P, Q = peaks._abs2(num, w_ref), peaks._abs2(den, w_ref)
    lo = rng.uniform(0.1, 2.0, (300, 3))
    hi = lo * rng.uniform(1.01, 3.0, (300, 3))
    hi[:, 2] = lo[:, 2]  # an empty bracket: the point itself
    ref = peaks._golden_max_numpy(P, Q, lo, hi, iterations)
    got = kernels.golden_max(P, Q, lo, hi, iterations, peaks._GOLDEN)
    for g, r in zip(got, ref):
        np.testing.assert_allclose(g, r, rtol=1e-12, atol=0.0)


def test_peak_gains_on_the_kernel_path_find_the_dense_grid_peak():
    from pmbc.model.margins import peak_gains

    rng = np.random.default_rng(2)
    num, den = _lightly_damped_rows(50, rng)
    pk, w_pk = peak_gains([num], den, np.ones(50))[0]
    w = np.geomspace(1e-3, 1e3, 400001)
    jw = 1j * w
    H = np.abs(np.array([np.polyval(a, jw) / np.polyval(b, jw) for a, b in zip(num, den)]))
    fine = H.max(axis=1)
    assert np.all(pk >= fine * (1 - 1e-9))
    np.testing.assert_allclose(pk, fine, rtol=1e-5)


def test_band_kernels_match_the_numpy_reference(numpy_path):
    from pmbc.model import damping

    rng = np.random.default_rng(8)
    num, den = _lightly_damped_rows(300, rng)
    w_lo = rng.uniform(0.2, 0.8, 300)
    w_hi = w_lo * rng.uniform(2.0, 6.0, 300)
    poles = np.array([np.roots(d) for d in den])
    numpy_path(False)
    ref = damping.band_peak(num, den, w_lo, w_hi, poles=poles)
    numpy_path(True)
    got = damping.band_peak(num, den, w_lo, w_hi, poles=poles)
    for g, r in zip(got, ref):
        np.testing.assert_allclose(g, r, rtol=1e-12, atol=0.0)
    # and the peak is the dense-grid peak of the band, written out here
    w = np.geomspace(w_lo, w_hi, 200001, axis=1)
    H = np.abs(np.array([np.polyval(a, 1j * wr) / np.polyval(b, 1j * wr) for a, b, wr in zip(num, den, w)]))
    assert np.all(got[0] >= H.max(axis=1) * (1 - 1e-9))
    np.testing.assert_allclose(got[0], H.max(axis=1), rtol=1e-6)
