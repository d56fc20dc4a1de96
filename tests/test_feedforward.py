"""model.feedforward: the harmonic feedforward signal, eq. (5) as a constructor, gain and shape figures.

References are independent of the code: the closed-form triangle
``f(t) = (2A/pi) arcsin(sin(w0 t))`` (its Fourier series truncated at N differs
by at most 8A/pi^2 sum_{k>N, odd} 1/k^2 < 8A/(pi^2 2N)), its rms ``A/sqrt(3)``,
single sines, and period means of waveforms summed term by term on a dense grid.
"""

import numpy as np
import pytest

from pmbc import model
from pmbc.model.feedforward import Feedforward, evaluate_feedforward, shape_figures

SCAN = model.Scan()


def _series(c, t, scan):
    """Independent sum of Im(c_k exp(j k w0 t)), term by term."""
    return sum((ck * np.exp(1j * k * 2 * np.pi * scan.frequency_hz * t)).imag for ck, k in zip(c, scan.orders))


def test_triangle_waveform_is_the_closed_form_triangle():
    ff = Feedforward.triangle(SCAN)
    t = SCAN.time_s
    exact = 2 * SCAN.amplitude / np.pi * np.arcsin(np.sin(2 * np.pi * SCAN.frequency_hz * t))
    bound = 8 * SCAN.amplitude / (np.pi**2 * 2 * SCAN.max_harmonic)
    assert np.max(np.abs(ff.waveform() - exact)) < bound
    assert ff.peak == pytest.approx(SCAN.amplitude, rel=2 * bound / SCAN.amplitude)
    assert ff.rms == pytest.approx(SCAN.amplitude / np.sqrt(3), rel=1e-4)


def test_single_sine_peak_slew_and_waveform():
    c = np.zeros(SCAN.orders.size, complex)
    c[1] = 2.0 * np.exp(0.3j)  # 3rd harmonic, amplitude 2
    ff = Feedforward(SCAN, c)
    assert ff.peak == pytest.approx(2.0, rel=1e-6)
    assert ff.slew_rate == pytest.approx(2.0 * 3 * 2 * np.pi * SCAN.frequency_hz, rel=1e-6)
    t = np.linspace(0, SCAN.period_s, 37)
    np.testing.assert_allclose(ff.waveform(t), 2.0 * np.sin(3 * 2 * np.pi * SCAN.frequency_hz * t + 0.3), atol=1e-12)


def test_peak_of_a_mixed_signal_against_a_dense_grid():
    rng = np.random.default_rng(5)
    c = (rng.normal(size=SCAN.orders.size) + 1j * rng.normal(size=SCAN.orders.size)) / SCAN.orders
    ff = Feedforward(SCAN, c)
    t = np.linspace(0, SCAN.period_s, 40001)
    q = _series(c, t, SCAN)
    dq = _series(1j * SCAN.harmonic_rad_s * c, t, SCAN)
    assert ff.peak == pytest.approx(np.max(np.abs(q)), rel=1e-4)
    assert ff.slew_rate == pytest.approx(np.max(np.abs(dq)), rel=1e-3)
    np.testing.assert_allclose(ff.waveform(), _series(c, SCAN.time_s, SCAN), atol=1e-12)


def test_inverse_is_eq5_and_exact_on_its_own_model():
    G = model.tube_tf(model.PAPER_TUBE).g_dq
    ff = Feedforward.inverse(G, SCAN)
    np.testing.assert_array_equal(ff.coefficients, model.shaped_reference(G, SCAN))
    y = ff.response(G)
    np.testing.assert_allclose(y, model.triangle_harmonics(SCAN), rtol=1e-12)
    tr = evaluate_feedforward(ff, G)
    assert tr.rms_error < 1e-12 and tr.peak_error < 1e-12
    # the open-loop charge is the input itself
    assert tr.peak_charge == pytest.approx(ff.peak, rel=1e-12)


def test_evaluate_on_a_batch_equals_one_by_one_and_a_closed_loop():
    tubes = model.PAPER_TUBE.perturbed(resonance_factor=np.array([0.95, 1.0, 1.04]))
    K = model.controller(model.PAPER_DESIGN, model.PAPER_PHYSICAL)
    loop = model.ClosedLoop(tubes, K, 1)
    nominal = model.ClosedLoop(model.PAPER_TUBE, K, 1)
    ff = Feedforward.inverse(nominal.transfer("d"), SCAN)
    Hd = model.harmonic_response(loop.transfer("d"), SCAN)
    HS = model.harmonic_response(loop.transfer("S"), SCAN)
    batch = evaluate_feedforward(ff.coefficients, loop.transfer("d"), loop.transfer("S"), scan=SCAN)
    for i in range(3):
        one = model.tracking_metrics(ff.coefficients, Hd[i], HS[i], SCAN)
        assert batch.rms_error[i] == pytest.approx(one.rms_error, rel=1e-12)
        assert batch.peak_charge[i] == pytest.approx(one.peak_charge, rel=1e-12)
    # time-domain check of the absolute rms error of sample 0 (independent of Parseval)
    t = np.linspace(0, SCAN.period_s, 4096, endpoint=False)
    e = _series(ff.coefficients * Hd[0], t, SCAN) - _series(model.triangle_harmonics(SCAN), t, SCAN)
    assert batch.rms_error[0] == pytest.approx(np.sqrt(np.mean(e**2)) / SCAN.amplitude, rel=1e-9)


def test_shape_figures_against_period_means():
    rng = np.random.default_rng(2)
    a = model.triangle_harmonics(SCAN)
    y = 1.07 * a * (1 + 0.05 * rng.normal(size=a.size)) + 1e-7j * rng.normal(size=a.size)
    t = np.linspace(0, SCAN.period_s, 4096, endpoint=False)
    yt, ft = _series(y, t, SCAN), _series(a, t, SCAN)
    g = np.mean(yt * ft) / np.mean(ft * ft)
    f = shape_figures(y, SCAN)
    assert f.static_gain == pytest.approx(g, rel=1e-10)
    assert f.gain_error == pytest.approx(g - 1, rel=1e-8)
    assert f.rms_shape_error == pytest.approx(np.sqrt(np.mean((yt / g - ft) ** 2)) / SCAN.amplitude, rel=1e-9)
    assert f.rms_error == pytest.approx(np.sqrt(np.mean((yt - ft) ** 2)) / SCAN.amplitude, rel=1e-9)
    # batched rows equal the single evaluation
    fb = shape_figures(np.stack([y, 0.9 * a]), SCAN)
    assert fb.rms_shape_error[0] == pytest.approx(f.rms_shape_error, rel=1e-12)
    assert fb.static_gain[1] == pytest.approx(0.9, rel=1e-12) and fb.rms_shape_error[1] < 1e-14
    # a pure gain: the absolute error is |g - 1| times the triangle's rms A/sqrt(3)
    assert fb.rms_error[1] == pytest.approx(0.1 / np.sqrt(3), rel=1e-4)


@pytest.mark.parametrize("kw, match", [
    (dict(coefficients=np.ones(3)), r"shape \(64,\)"),
    (dict(coefficients=np.r_[np.nan, np.ones(63)]), r"coefficients\[0\]"),
    (dict(scan="paper"), "scan must be a model.Scan"),
    (dict(label=3), "label"),
])
def test_bad_input(kw, match):
    args = dict(scan=SCAN, coefficients=np.ones(64), label="x")
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        Feedforward(**args)


def test_frozen_and_json():
    ff = Feedforward.triangle(SCAN)
    with pytest.raises(ValueError):
        ff.coefficients[0] = 1.0
    d = ff.to_dict()
    assert d["coefficients"][0] == [pytest.approx(8 * SCAN.amplitude / np.pi**2), 0.0]
    assert d["orders"][:3] == [1, 3, 5]
    import json

    back = Feedforward.from_dict(json.loads(json.dumps(d)))
    assert back == ff and hash(back) == hash(ff) and back != Feedforward(SCAN, 2 * ff.coefficients, 'triangle')
    assert back.scan == SCAN and back.label == "triangle"
    with pytest.raises(ValueError, match="orders"):
        Feedforward.from_dict({**d, "orders": [1, 2]})
    with pytest.raises(ValueError, match="scan"):
        Feedforward.from_dict({"coefficients": d["coefficients"]})


def test_bare_coefficients_need_a_scan_and_matching_responses():
    with pytest.raises(ValueError, match="scan"):
        evaluate_feedforward(np.ones(64), np.ones(64))
    with pytest.raises(ValueError, match="harmonic responses"):
        evaluate_feedforward(Feedforward.triangle(SCAN), np.ones(10))
