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


# ------------------------------------------------------------------ tracking figures (model.kernels_scan)
from pmbc.model import kernels_scan  # noqa: E402


@pytest.mark.parametrize("max_harmonic,N", [(127, 512), (7, 16), (12, 32)])
def test_half_period_pairs_are_the_harmonic_series(max_harmonic, N):
    """Two waveforms per complex FFT against the series written out here and the reference's ``_waveform``.

    The second waveform is 1e6 times larger: each keeps the rounding of its own
    size (1e-12 of its own peak), not of the larger one.
    """
    scan = model.Scan(max_harmonic=max_harmonic, samples_per_period=N)
    rng = np.random.default_rng(max_harmonic)
    M = scan.orders.size
    c1 = rng.normal(size=(3, M)) + 1j * rng.normal(size=(3, M))
    c2 = 1e6 * (rng.normal(size=(3, M)) + 1j * rng.normal(size=(3, M)))
    x1, x2 = kernels_scan.half_period_waveforms(c1, c2, N)
    t = scan.time_s[: N // 2]
    for c, x in ((c1, x1), (c2, x2)):
        direct = np.imag(c @ np.exp(1j * np.outer(scan.harmonic_rad_s, t)))
        scale = np.abs(direct).max()
        np.testing.assert_allclose(x, direct, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(x, scan_mod._waveform(c, scan)[:, : N // 2], rtol=0, atol=1e-12 * scale)


def _tracking_inputs(n, rng, kind, bump_height=20.0):
    """References, tip and charge responses at the paper scan's harmonics: a drifted loop with a resonance bump."""
    a = model.triangle_harmonics(SCAN)
    k = SCAN.orders.astype(float)
    H = (1.0 + 0.05 * rng.normal(size=(n, 1))) * np.exp(-1j * 1e-3 * k[None, :])
    bump = rng.integers(3, k.size - 3, size=n)
    H[np.arange(n), bump] *= 1.0 + rng.uniform(0.0, bump_height, n) * np.exp(1j * rng.uniform(0, 2 * np.pi, n))
    Hq = 1e-3 * (1.0 + rng.normal(size=(n, k.size)) * 0.1) / (1.0 + 1j * k / 30.0)
    if kind == "closed":
        return a, H, Hq
    if kind == "per_sample":
        return a[None, :] * (1.0 + 0.1 * rng.normal(size=(n, 1))), H, None
    return a * (1.0 + 0.3j), H, None  # one reference for every sample: the charge peak once


_FIGS = ("rms_error", "peak_error", "rms_error_central", "peak_error_central", "peak_charge", "gain_error",
         "rms_shape_error", "peak_shape_error")


@pytest.mark.parametrize("kind", ["closed", "per_sample", "shared"])
def test_tracking_kernel_path_matches_the_numpy_reference(numpy_path, kind):
    """Same algorithm, cheaper waveforms: every figure to 1e-12.

    The kernel path's waveforms come from a different FFT (two half periods per
    complex FFT) and its sums run in another order, so the figures agree to
    rounding, not bitwise. ``g* - 1`` cancels: it is held to 1e-14 absolute
    (a few ulps of ``g*``) besides 1e-12 relative.
    """
    rng = np.random.default_rng({"closed": 1, "per_sample": 2, "shared": 3}[kind])
    ref_, H, Hq = _tracking_inputs(300, rng, kind)
    valid = rng.random(300) > 0.1
    numpy_path(False)
    want = model.tracking_metrics(ref_, H, Hq, SCAN, valid=valid)
    numpy_path(True)
    got = model.tracking_metrics(ref_, H, Hq, SCAN, valid=valid)
    for name in _FIGS:
        g, w = getattr(got, name), getattr(want, name)
        np.testing.assert_array_equal(np.isnan(g), ~valid, err_msg=name)
        atol = 1e-14 if name == "gain_error" else 0.0
        np.testing.assert_allclose(g[valid], w[valid], rtol=1e-12, atol=atol, err_msg=name)


def _kernel_calls(kind, n=200, seed=4):
    """The kernel path's inputs, captured from ``tracking_metrics`` itself."""
    rng = np.random.default_rng(seed)
    ref_, H, Hq = _tracking_inputs(n, rng, kind)
    seen = []
    real = kernels_scan.tracking_rows

    def spy(*args, **kw):
        seen.append(args)
        return real(*args, **kw)

    kernels_scan.tracking_rows = spy
    try:
        model.tracking_metrics(ref_, H, Hq, SCAN)
    finally:
        kernels_scan.tracking_rows = real
    return seen


@pytest.mark.parametrize("kind", ["closed", "per_sample", "shared"])
def test_pruned_refinements_change_no_figure(kind):
    """Skipping the refinements the bound rules out gives the same floats as refining every seed."""
    for args in _kernel_calls(kind):
        got = {}
        for prune in (True, False):
            out = np.full_like(args[-1], np.nan)
            kernels_scan.tracking_rows(*args[:-1], out, prune=prune)
            got[prune] = out
        np.testing.assert_array_equal(got[True], got[False])


def test_tracking_kernel_peaks_are_the_continuous_peaks():
    """Peaks against the series on a grid 64x finer than the samples, written out here.

    The refined crest is the grid's peak to the refinement's documented accuracy
    (1e-4, ``Scan``), and to the grid's resolution for most samples.
    """
    rng = np.random.default_rng(9)
    a = model.triangle_harmonics(SCAN)
    ref_, H, Hq = _tracking_inputs(40, rng, "closed", bump_height=2.0)
    tr = model.tracking_metrics(ref_, H, Hq, SCAN)
    T = SCAN.period_s
    h = 0.25 * SCAN.central_fraction
    # the fine grid, plus the four ends of the central parts (where a central peak may sit)
    t = np.sort(np.concatenate([np.linspace(0.0, T, 64 * SCAN.samples_per_period + 1),
                                T * np.array([h, 0.5 - h, 0.5 + h, 1.0 - h])]))
    E = np.exp(1j * np.outer(SCAN.harmonic_rad_s, t))
    y = ref_[None, :] * H
    g = (y.real @ a) / (a @ a)
    err = np.imag((y - a) @ E)
    shape = np.imag((y / g[:, None] - a) @ E)
    charge = np.imag((ref_[None, :] * Hq) @ E)
    u = np.mod(t / T, 0.5)
    central = (u <= h * (1 + 1e-12)) | (u >= (0.5 - h) * (1 - 1e-12))
    for name, got, fine in (("peak_error", tr.peak_error, np.abs(err).max(axis=1) / SCAN.amplitude),
                      ("peak_error_central", tr.peak_error_central, np.abs(err[:, central]).max(axis=1) / SCAN.amplitude),
                      ("peak_shape_error", tr.peak_shape_error, np.abs(shape).max(axis=1) / SCAN.amplitude),
                      ("peak_charge", tr.peak_charge, np.abs(charge).max(axis=1))):
        # never above the continuous peak by more than 1e-4, the accuracy Scan documents for
        # the one Newton step (corners and the bump's high orders); a few seeds can miss a crest
        # among near-equal lobes (the reference's own limit: the kernel equals it to 1e-12,
        # above), so below it by 1e-3 at most, and typically within the grid's resolution
        # (the shape error, a ripple rich in high orders, overshoots by up to 4e-4 and its
        # four seeds miss a lobe by up to 2 % on these synthetic bumps: ten times wider)
        tol = 10.0 if name == "peak_shape_error" else 1.0
        rel = got / fine - 1.0
        assert np.all(rel <= tol * 1e-4) and np.all(rel >= -tol * 2e-3), name
        assert np.median(np.abs(rel)) < tol * 1e-5, name
    np.testing.assert_allclose(tr.rms_error_central, np.sqrt(np.mean(err[:, central] ** 2, axis=1)) / SCAN.amplitude,
                               rtol=2e-3)


@pytest.mark.parametrize("kind", ["closed", "shared"])
def test_non_finite_samples_get_nan_and_spoil_no_other(numpy_path, kind):
    """A sample with NaN harmonics gets NaN figures on both paths; the sample it shares an FFT with does not."""
    rng = np.random.default_rng(12)
    ref_, H, Hq = _tracking_inputs(8, rng, kind)
    H = H.copy()
    H[0, 5] = np.nan
    if Hq is not None:
        Hq = Hq.copy()
        Hq[2, 3] = np.inf
    got = {}
    for flag in (False, True):
        numpy_path(flag)
        with np.errstate(invalid="ignore"):  # the numpy path multiplies the infinite charge response
            got[flag] = model.tracking_metrics(ref_, H, Hq, SCAN)
            clean = model.tracking_metrics(ref_, H[1:], None if Hq is None else Hq[1:], SCAN)
        for name in ("peak_error", "peak_error_central", "rms_error_central", "peak_shape_error"):
            v = getattr(got[flag], name)
            assert np.isnan(v[0]), name
            np.testing.assert_allclose(v[1:], getattr(clean, name), rtol=1e-12, err_msg=name)
    if Hq is not None:
        assert np.isnan(got[True].peak_charge[2]) and np.isnan(got[False].peak_charge[2])
        assert np.isfinite(got[True].peak_error[2])


def test_near_equal_lobes_and_crests_beside_t0_match_the_reference(numpy_path):
    """Errors that are one harmonic, crest offset from t = 0 by a fraction of a sample, lobes equal to 1e-4.

    Every lobe is a candidate crest, between samples: a pruning bound that forgot
    the crest between two samples would skip a lobe that wins, and the sample
    before ``t = 0`` (the end of the period, ``-x(T/2 - dt)`` by anti-periodicity)
    sets the first seed's parabola. Both paths to 1e-12.
    """
    rng = np.random.default_rng(21)
    a = model.triangle_harmonics(SCAN)
    n = 60
    dt = SCAN.period_s / SCAN.samples_per_period
    m = rng.integers(3, 30, size=n)  # order 2m + 1
    tau = rng.uniform(0.05, 0.45, n) * dt
    w = SCAN.harmonic_rad_s
    b = np.zeros((n, a.size), complex)
    rows = np.arange(n)
    b[rows, m] = 1j * 1e-7 * np.exp(-1j * w[m] * tau)  # 1e-7 cos(k w0 (t - tau))
    b[rows, m + 1] = 1e-11 * np.exp(1j * rng.uniform(0, 2 * np.pi, n))  # lobes differ by 1e-4
    H = 1.0 + b / a[None, :]
    Hq = 1e-3 * (1.0 + b / a[None, :]) ** 2
    got = {}
    for flag in (False, True):
        numpy_path(flag)
        got[flag] = model.tracking_metrics(a, H, Hq, SCAN)
    for name in ("peak_error", "peak_error_central", "peak_shape_error", "peak_charge"):
        np.testing.assert_allclose(getattr(got[True], name), getattr(got[False], name), rtol=1e-12, err_msg=name)


def test_kernel_geometry_is_per_scan_and_read_only(numpy_path):
    """Scans of other grids and central parts, interleaved, each match the numpy path (the cache keys on the scan)."""
    scans = [model.Scan(central_fraction=0.5), model.Scan(samples_per_period=1024), SCAN]
    rng = np.random.default_rng(31)
    for scan in scans + scans[::-1]:
        k = scan.orders.astype(float)
        a = model.triangle_harmonics(scan)
        H = (1.0 + 0.05 * rng.normal(size=(150, 1))) * np.exp(-1j * 1e-3 * k[None, :])
        Hq = 1e-3 / (1.0 + 1j * k / 30.0)
        got = {}
        for flag in (False, True):
            numpy_path(flag)
            got[flag] = model.tracking_metrics(a, H, Hq[None, :] * np.ones((150, 1)), scan)
        for name in _FIGS:
            np.testing.assert_allclose(getattr(got[True], name), getattr(got[False], name), rtol=1e-12, atol=1e-14,
                                       err_msg=name)
    G = scan_mod._kernel_geometry(SCAN)
    assert G is scan_mod._kernel_geometry(model.Scan())
    with pytest.raises(ValueError):
        G["cols"][0, 0] = 1.0


def test_real_and_read_only_inputs_give_the_same_figures_from_one_compiled_signature():
    """The study passes real triangles and read-only cached references as well as fresh complex arrays.

    Each distinct argument type used to cost the first run one more compilation of the
    whole front kernel (six in one default study). The entry points now convert to one
    type: the figures are those of the plain complex inputs, bit for bit, and every
    tracking and peak kernel holds a single compiled signature.
    """
    rng = np.random.default_rng(7)
    a = model.triangle_harmonics(SCAN)  # real coefficients
    assert not np.iscomplexobj(a)
    _, H, Hq = _tracking_inputs(50, rng, "closed")
    frozen = [x.copy() for x in (a, H, Hq)]
    for x in frozen:
        x.setflags(write=False)
    want = model.tracking_metrics(a.astype(complex), H, Hq, SCAN)
    for args in ((a, H, Hq), tuple(frozen), (a.astype(complex), frozen[1], None)):
        got = model.tracking_metrics(*args, SCAN)
        if args[2] is None:
            want_i = model.tracking_metrics(a.astype(complex), H, None, SCAN)
        else:
            want_i = want
        for name in _FIGS:
            np.testing.assert_array_equal(getattr(got, name), getattr(want_i, name), err_msg=name)
    c = _coefficients(4, rng)
    x = np.fft.irfft(np.zeros((4, SCAN.samples_per_period // 2 + 1)), n=SCAN.samples_per_period)
    x.setflags(write=False)
    c.setflags(write=False)
    _kernel(x, c, _masks()["whole"], 2)
    from pmbc.model import kernels_crest

    for k in (kernels_crest._front_kernel, kernels_crest._tracking_kernel, kernels._peak_abs_kernel):
        assert len(k.signatures) == (1 if kernels.ENABLED else 0), (k.__name__, k.signatures)


@pytest.mark.parametrize("hold", ["foh", "zoh"])
def test_simulate_recursion_is_the_numpy_one_and_the_closed_form(numpy_path, hold):
    """``model.simulate``'s compiled time recursion against its numpy reference, batched over plants,
    and a first-order lag's step response from rest against its closed form written here."""
    K = model.controller(model.PAPER_DESIGN, model.PAPER_TUBE.params)
    tubes = model.PAPER_TUBE.perturbed(resonance_factor=np.array([0.95, 1.0, 1.07]), piston_pole=20.0)
    T = model.ClosedLoop(tubes, K, sign=1).transfer("d")
    rng = np.random.default_rng(4)
    u = np.cumsum(rng.normal(size=(3, 3000)), axis=1)
    dt = 1e-5
    got = model.simulate(T, u, dt, hold=hold)
    numpy_path(False)
    want = model.simulate(T, u, dt, hold=hold)
    numpy_path(True)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12 * np.max(np.abs(want)))
    # y' = -a y + a u, u = 1 from t = 0: y = 1 - exp(-a t) at the samples (exact for either hold)
    a = 37.0
    t = np.arange(500) * 1e-3
    y = model.simulate(model.Rational.of([a], [1.0, a]), np.ones_like(t), 1e-3, hold=hold)
    np.testing.assert_allclose(y, 1.0 - np.exp(-a * t), atol=1e-12)
