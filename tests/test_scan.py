"""Triangle scan, eq. (5) shaping, periodic steady state and the time-domain check.

References: the triangle's Fourier series; eq. (5) "applying u(t) would give
f_d(t)" on the model it was designed for (exact to rounding, 1e-12); the
steady state of the transient simulation after it has died out (FOH: 1e-4 of
the amplitude; ZOH: half a sample of delay, 2e-2).
"""

import numpy as np
import pytest

from pmbc import model
from pmbc.model import PAPER_SCAN, ClosedLoop, Scan
from pmbc.model.scan import _waveform, harmonic_response, raw_reference, shaped_reference, simulate, tracking_metrics


def test_triangle_series_converges_to_the_triangle():
    scan = Scan(max_harmonic=2047, samples_per_period=8192)
    t = scan.time_s / scan.period_s
    tri = scan.amplitude * (2 / np.pi) * np.arcsin(np.sin(2 * np.pi * t))
    f = _waveform(model.triangle_harmonics(scan), scan)[0]
    # truncation error of a 1/k^2 series: about 4 A / (pi^2 N)
    assert np.max(np.abs(f - tri)) / scan.amplitude < 8 / (np.pi**2 * 2047)


@pytest.mark.parametrize("max_harmonic", [1, 7, 15])
def test_triangle_coefficients_are_the_fourier_series_of_the_triangle(max_harmonic):
    """Every coefficient against the closed-form series and a numerical integral of the waveform.

    Reference 1 (closed form, written here): the triangle ``A (2/pi) arcsin(sin(w t))``
    has the sine series ``8 A / pi^2 sum_n (-1)^n sin((2n+1) w t) / (2n+1)^2``.
    Reference 2: ``b_k = (2/T) int_0^T f(t) sin(k w t) dt`` by ``scipy.integrate.quad``.
    The harmonic orders are written here too (1, 3, ..., N), so that a scan missing its
    highest harmonic fails on the count and on the waveform (its term is
    ``8 A / (pi N)^2``, far above the 1e-12 tolerance).
    """
    from scipy.integrate import quad

    scan = Scan(amplitude=3e-6, max_harmonic=max_harmonic, samples_per_period=64)
    A, T = scan.amplitude, scan.period_s
    orders = list(range(1, max_harmonic + 1, 2))
    closed = np.array([8 * A / np.pi**2 * (-1) ** ((k - 1) // 2) / k**2 for k in orders])

    def tri(t):
        return A * (2 / np.pi) * np.arcsin(np.sin(2 * np.pi * t / T))

    integral = np.array([2 / T * quad(lambda t, k=k: tri(t) * np.sin(2 * np.pi * k * t / T), 0.0, T,
                                      points=[T / 4, 3 * T / 4], epsabs=1e-16 * A, limit=200)[0]
                         for k in orders])
    np.testing.assert_allclose(closed, integral, rtol=1e-9, atol=1e-12 * A)  # the two references agree
    a = model.triangle_harmonics(scan)
    assert a.shape == (len(orders),)
    np.testing.assert_allclose(a, closed, rtol=1e-13, atol=0)
    np.testing.assert_allclose(a, integral, rtol=1e-9, atol=1e-12 * A)
    # and the waveform is that partial sum, sample by sample
    t = scan.time_s
    partial = sum(c * np.sin(2 * np.pi * k * t / T) for c, k in zip(closed, orders))
    np.testing.assert_allclose(_waveform(a, scan)[0], partial, rtol=0, atol=1e-12 * A)


def test_central_mask_covers_80_percent():
    assert PAPER_SCAN.central_mask.mean() == pytest.approx(0.8, abs=2 / PAPER_SCAN.samples_per_period)


@pytest.mark.parametrize("output", ["open_d", "d"])
def test_shaping_is_exact_on_the_model_it_inverts(paper_loop, output):
    H = paper_loop.transfer(output)
    Hk = harmonic_response(H, PAPER_SCAN)
    tr = tracking_metrics(shaped_reference(H, PAPER_SCAN), Hk, None, PAPER_SCAN)
    assert tr.peak_error < 1e-12 and tr.rms_error < 1e-12


def test_raw_open_loop_shows_the_corrugations_of_fig5(paper_loop):
    """Fig. 5: harmonics near 859 Hz ripple the raw open-loop response; shaping removes them."""
    G = paper_loop.transfer("open_d")
    Gk = harmonic_response(G, PAPER_SCAN)
    raw = tracking_metrics(raw_reference(G, PAPER_SCAN), Gk, None, PAPER_SCAN)
    w = model.waveforms(raw_reference(G, PAPER_SCAN), Gk, None, PAPER_SCAN)
    spectrum = np.abs(np.fft.rfft(w["error"]))
    k = np.argmax(spectrum)
    assert abs(k * PAPER_SCAN.frequency_hz - 859.4) < 2 * PAPER_SCAN.frequency_hz
    assert raw.rms_error > 1e-3
    assert raw.peak_charge == pytest.approx(PAPER_SCAN.amplitude / G.num[0] * G.den[-1], rel=1e-2)


def test_unstable_samples_get_nan_not_numbers(paper_loop):
    G = paper_loop.transfer("open_d")
    Gk = harmonic_response(G, PAPER_SCAN)
    tr = tracking_metrics(raw_reference(G, PAPER_SCAN), np.stack([Gk, Gk]), None, PAPER_SCAN,
                          valid=np.array([True, False]))
    assert np.isfinite(tr.rms_error[0]) and np.isnan(tr.rms_error[1]) and np.isnan(tr.peak_charge[1])


@pytest.mark.parametrize("hold,tol", [("foh", 1e-4), ("zoh", 2e-2)])
def test_periodic_steady_state_matches_time_simulation(paper_K, hold, tol):
    """Batched over three perturbed closed loops; 40 periods let the transient die out."""
    # 32 samples per period of the highest harmonic keep the hold's interpolation error small
    scan = Scan(max_harmonic=63, samples_per_period=2048)
    tubes = model.PAPER_TUBE.perturbed(resonance_factor=np.array([0.97, 1.0, 1.03]), piston_pole=20.0)
    loop = ClosedLoop(tubes, paper_K, sign=1)
    assert np.all(loop.stable)
    T = loop.transfer("d")
    nominal_T = ClosedLoop(model.PAPER_TUBE.perturbed(piston_pole=20.0), paper_K, sign=1).transfer("d")
    ref = shaped_reference(nominal_T, scan)
    u = np.tile(_waveform(ref, scan)[0], 40)
    y = simulate(T, u, scan.period_s / scan.samples_per_period, hold=hold)
    pss = _waveform(ref[None, :] * harmonic_response(T, scan), scan)
    err = np.max(np.abs(y[:, -scan.samples_per_period:] - pss)) / scan.amplitude
    assert err < tol


def test_simulate_matches_python_control_step():
    import control as ct

    H = model.Rational.of([1.0, 3.0], [1.0, 0.4, 4.0])
    t = np.arange(0, 20, 0.01)
    y = simulate(H, np.ones_like(t), 0.01)
    _, ref = ct.step_response(ct.tf([1.0, 3.0], [1.0, 0.4, 4.0]), t)
    np.testing.assert_allclose(y, ref, atol=2e-3)


@pytest.mark.parametrize("kw,field", [
    ({"frequency_hz": 0.0}, "frequency_hz"),
    ({"amplitude": -1.0}, "amplitude"),
    ({"max_harmonic": 0}, "max_harmonic"),
    ({"samples_per_period": 1000}, "power of two"),
    ({"samples_per_period": 128, "max_harmonic": 127}, "too small"),
    ({"central_fraction": 1.5}, "central_fraction"),
    ({"max_harmonic": 12.5}, "max_harmonic"),
])
def test_bad_scan(kw, field):
    with pytest.raises(ValueError, match=field):
        Scan(**kw)


def test_shaping_refuses_a_model_with_a_zero_at_a_harmonic():
    scan = Scan(frequency_hz=1.0 / (2 * np.pi), max_harmonic=3, samples_per_period=16)
    H = model.Rational.of([1.0, 0.0, 1.0], [1.0, 1.0, 1.0])  # zero at s = +-j (the fundamental)
    with pytest.raises(ValueError, match="eq. \\(5\\)"):
        shaped_reference(H, scan)


def test_simulate_validates():
    with pytest.raises(ValueError, match="hold"):
        simulate(model.Rational.of([1.0], [1.0, 1.0]), np.ones(3), 0.1, hold="spline")
    with pytest.raises(ValueError, match="proper"):
        simulate(model.Rational.of([1.0, 0.0, 0.0], [1.0, 1.0]), np.ones(3), 0.1)
    with pytest.raises(ValueError, match="dt"):
        simulate(model.Rational.of([1.0], [1.0, 1.0]), np.ones(3), 0.0)
    lag = model.Rational.of([1.0], [1.0, 1.0])
    batch = model.Rational.of([1.0], [np.ones(2), np.array([1.0, 2.0])])  # two plants
    for u, match in ((np.ones((2, 2, 2)), r"shape \(2, 2, 2\)"), (np.array([]), "at least one sample"),
                     (["a"], "real input samples"), (np.array([1.0, np.nan, 1.0]), "1 non-finite samples .* index 1")):
        with pytest.raises(ValueError, match=match):
            simulate(lag, u, 0.1)
    with pytest.raises(ValueError, match="3 rows but H has 2 plants"):
        simulate(batch, np.ones((3, 5)), 0.1)
    assert simulate(batch, np.ones((2, 5)), 0.1).shape == (2, 5) == simulate(batch, np.ones(5), 0.1).shape


def test_default_grid_peaks_are_the_continuous_waveforms_to_the_stated_accuracy():
    # Scan docstring: the refined error peaks agree with a 32x finer grid's to a median of ~1e-10, the
    # charge peak (at the triangle's rounded corner) to ~1e-5, all at most 2e-3 (relative). Reference:
    # the same waveforms searched on 16384 samples per period, where the refinement starts within
    # 1/16384 of a period of every crest.
    import dataclasses

    from pmbc import robustness as rb

    cfg = rb.SweepConfig()
    fine = dataclasses.replace(cfg, scan=dataclasses.replace(cfg.scan, samples_per_period=16384))
    p = rb.DEFAULT_UNCERTAINTY.sample_chunk(0, 256, 256, seed=3)
    a, b = rb.evaluate(rb.Evaluator(cfg), p), rb.evaluate(rb.Evaluator(fine), p)
    for c in ("peak_error", "peak_error_central", "peak_shape_error", "peak_charge"):
        x, y = np.asarray(a[c], float), np.asarray(b[c], float)
        ok = np.isfinite(y) & (y > 0)
        assert ok.sum() > 500, c
        assert np.array_equal(np.isfinite(x), np.isfinite(y)), c
        rel = np.abs(x[ok] - y[ok]) / y[ok]
        assert np.max(rel) < 2e-3, (c, np.max(rel))
        assert np.median(rel) < (3e-5 if c == "peak_charge" else 1e-8), (c, np.median(rel))
