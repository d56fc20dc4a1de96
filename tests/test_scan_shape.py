"""Gain and shape error of a scan (model.scan.tracking_metrics), and the fundamental calibration.

References are written here, harmonic by harmonic on a fine time grid:
``y(t) = sum_k Im(c_k exp(j k w0 t))``, ``g* = <y, f_d>/<f_d, f_d>``
(DESIGN.md, "Tracking"), shape error ``y/g* - f_d``.
"""

import numpy as np
import pytest

from pmbc import model
from pmbc.model.scan import harmonic_response, raw_reference, shaped_reference, tracking_metrics

SCAN = model.PAPER_SCAN


def _by_hand(c, scan, n_t=16384):
    """Figures from an explicit sum over harmonics on a fine grid (one period)."""
    t = np.arange(n_t) / n_t / scan.frequency_hz
    a = model.triangle_harmonics(scan)
    y = np.zeros(n_t)
    f = np.zeros(n_t)
    for k, ck, ak in zip(scan.orders, c, a):
        ph = 2 * np.pi * scan.frequency_hz * k * t
        y += ck.real * np.sin(ph) + ck.imag * np.cos(ph)
        f += ak * np.sin(ph)
    g = np.mean(y * f) / np.mean(f * f)
    e = y / g - f
    A = scan.amplitude
    return {"gain_error": g - 1, "rms_shape_error": np.sqrt(np.mean(e * e)) / A,
            "peak_shape_error": np.max(np.abs(e)) / A, "rms_error": np.sqrt(np.mean((y - f) ** 2)) / A}


@pytest.mark.parametrize("gamma", [0.8, 0.93, 1.2])
def test_pure_gain_drift_with_shaping_is_a_gain_error_and_no_shape_error(gamma):
    nominal = model.PAPER_TUBE
    G = model.ClosedLoop(nominal, model.Rational.of([0.0], [1.0]), 1).transfer("open_d")
    drifted = nominal.perturbed(gain_factor=gamma)
    Gk = harmonic_response(model.ClosedLoop(drifted, model.Rational.of([0.0], [1.0]), 1).transfer("open_d"), SCAN)
    tr = tracking_metrics(shaped_reference(G, SCAN), Gk, None, SCAN)
    assert tr.gain_error == pytest.approx(gamma - 1, abs=1e-12)
    assert tr.rms_shape_error < 1e-12 and tr.peak_shape_error < 1e-12
    # the absolute error of a perfectly shaped triangle of the wrong size: |gamma - 1| / sqrt(3)
    assert tr.rms_error == pytest.approx(abs(gamma - 1) / np.sqrt(3), rel=2e-3)


@pytest.mark.parametrize("lam", [0.95, 1.03])
def test_resonance_drift_leaves_a_shape_error_matching_the_harmonic_sum(lam):
    zero = model.Rational.of([0.0], [1.0])
    G = model.ClosedLoop(model.PAPER_TUBE, zero, 1).transfer("open_d")
    drifted = model.PAPER_TUBE.perturbed(resonance_factor=lam, gain_factor=1.1)
    Gk = harmonic_response(model.ClosedLoop(drifted, zero, 1).transfer("open_d"), SCAN)
    ref = shaped_reference(G, SCAN)
    tr = tracking_metrics(ref, Gk, None, SCAN)
    hand = _by_hand(ref * Gk, SCAN)
    assert tr.gain_error == pytest.approx(hand["gain_error"], abs=1e-9)
    assert tr.rms_shape_error == pytest.approx(hand["rms_shape_error"], rel=1e-6)
    assert tr.peak_shape_error == pytest.approx(hand["peak_shape_error"], rel=1e-3)
    assert tr.rms_error == pytest.approx(hand["rms_error"], rel=1e-6)
    assert tr.rms_shape_error > 1e-4


def test_batched_figures_equal_the_one_by_one_figures():
    zero = model.Rational.of([0.0], [1.0])
    G = model.ClosedLoop(model.PAPER_TUBE, zero, 1).transfer("open_d")
    lam = np.array([0.95, 1.0, 1.05])
    drifted = model.PAPER_TUBE.perturbed(resonance_factor=lam, gain_factor=np.array([0.9, 1.0, 1.1]))
    Gk = harmonic_response(model.ClosedLoop(drifted, zero, 1).transfer("open_d"), SCAN)
    ref = shaped_reference(G, SCAN)
    tr = tracking_metrics(ref, Gk, None, SCAN)
    for i in range(3):
        hand = _by_hand(ref * Gk[i], SCAN)
        assert tr.gain_error[i] == pytest.approx(hand["gain_error"], abs=1e-9)
        assert tr.rms_shape_error[i] == pytest.approx(hand["rms_shape_error"], rel=1e-6, abs=1e-12)


def test_feedback_raw_calibrated_at_the_fundamental_scans_the_right_size():
    K = model.controller(model.PAPER_DESIGN, model.PAPER_TUBE.params)
    loop = model.ClosedLoop(model.PAPER_TUBE, K, 1)
    T = loop.transfer("d")
    Tk = harmonic_response(T, SCAN)
    t1 = loop.freqresp("d", np.array([2 * np.pi * SCAN.frequency_hz]))[0]
    ref = raw_reference(T, SCAN, calibration="fundamental")
    np.testing.assert_allclose(ref, model.triangle_harmonics(SCAN) / abs(t1), rtol=1e-12)
    fund = tracking_metrics(ref, Tk, None, SCAN)
    dc = tracking_metrics(raw_reference(T, SCAN), Tk, None, SCAN)
    # DC calibration: the loop's |T_d(0)| = 7.8 makes the scan about 7x too small
    assert dc.gain_error == pytest.approx(_by_hand(raw_reference(T, SCAN) * Tk, SCAN)["gain_error"], abs=1e-9)
    assert dc.gain_error < -0.8
    assert abs(fund.gain_error) < 0.1
    with pytest.raises(ValueError, match="calibration"):
        raw_reference(T, SCAN, calibration="ac")
