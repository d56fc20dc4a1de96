"""Batched peaks and crossovers on hand-made systems with known answers.

Each case has an analytic reference; tolerance 1e-9 relative unless stated.
"""

import control as ct
import numpy as np
import pytest

from pmbc.model.margins import gain_crossovers, peak_gain, peak_gains, phase_crossovers


def rows(*polys):
    width = max(len(p) for p in polys)
    return np.array([[0.0] * (width - len(p)) + list(p) for p in polys])


@pytest.mark.parametrize("zeta", [1e-4, 1e-3, 0.004279, 0.05, 0.3, 0.69])
def test_second_order_resonance_peak(zeta):
    w0 = 5400.0
    num, den = rows([w0**2]), rows([1.0, 2 * zeta * w0, w0**2])
    pk, wp = peak_gain(num, den, np.array([w0]))
    assert pk[0] == pytest.approx(1 / (2 * zeta * np.sqrt(1 - zeta**2)), rel=1e-9)
    assert wp[0] == pytest.approx(w0 * np.sqrt(1 - 2 * zeta**2), rel=1e-6)


def test_peak_at_dc_and_at_infinity_and_on_the_axis():
    w = np.array([1.0, 1.0, 1.0])
    # 1/(s+1): max at DC; (2s+1)/(s+1): max at infinity (limit 2); 1/(s^2+1): pole on the axis
    num = rows([0.0, 1.0], [2.0, 1.0], [0.0, 0.0, 1.0])
    den = rows([1.0, 1.0], [1.0, 1.0], [1.0, 0.0, 1.0])
    pk_a, w_a = peak_gain(num[:1], den[:1], w[:1])
    pk_b, w_b = peak_gain(num[1:2], den[1:2], w[:1])
    assert (pk_a[0], w_a[0]) == (pytest.approx(1.0), 0.0)
    assert pk_b[0] == pytest.approx(2.0) and np.isinf(w_b[0])
    pk_c, _ = peak_gain(rows([1.0]), rows([1.0, 0.0, 1.0]), w[:1])
    assert np.isinf(pk_c[0])


def test_two_separated_resonances_pick_the_larger():
    # two modes four decades apart; the low one (|H| = 50) dominates the high one (2.5e-6)
    a = np.polymul([1, 2 * 0.01 * 0.01, 1e-4], [1, 2 * 0.002 * 100, 1e4])
    num = rows(list(np.polymul([1e-4], [1e4])))
    pk, wp = peak_gain(num, rows(list(a)), np.array([1.0]))
    w = np.geomspace(1e-4, 1e4, 2_000_001)
    ref = np.max(np.abs(np.polyval(num[0], 1j * w) / np.polyval(a, 1j * w)))
    assert pk[0] == pytest.approx(ref, rel=1e-6)
    assert wp[0] == pytest.approx(0.01, rel=1e-3)


def test_shared_denominator_batch_equals_one_at_a_time():
    rng = np.random.default_rng(0)
    den = rows(*[list(np.poly(-rng.uniform(0.1, 3, 2) + 1j * rng.uniform(0.2, 3, 2)).real) for _ in range(5)])
    den = np.real(np.array([np.polymul(np.poly([-0.01 + 1j, -0.01 - 1j]).real, d) for d in den]))
    nums = [rng.normal(size=(5, 4)), rng.normal(size=(5, 6))]
    w_ref = np.ones(5)
    both = peak_gains(nums, den, w_ref)
    for k, num in enumerate(nums):
        alone = peak_gain(num, den, w_ref)
        np.testing.assert_allclose(both[k][0], alone[0], rtol=1e-12)


def test_crossovers_far_outside_the_band_and_several_of_them():
    # L = 50 (s + 1)/((s + 0.01)(s^2 + 0.2 s + 1)) * 1/(s/1e4 + 1): crossovers near 1e-2..1e2 and beyond
    num = np.polymul([50.0], [1.0, 1.0])
    den = np.polymul(np.polymul([1.0, 0.01], [1.0, 0.2, 1.0]), [1e-4, 1.0])
    L = ct.tf(num, den)
    gm, pm, sm, wpc, wgc, wms = ct.stability_margins(L, returnall=True)
    w_gc, L_gc = gain_crossovers(rows(list(num)), rows(list(den)), np.array([1.0]))
    np.testing.assert_allclose(np.sort(w_gc[0][np.isfinite(w_gc[0])]), np.sort(wgc), rtol=1e-8)
    w_pc, L_pc = phase_crossovers(rows(list(num)), rows(list(den)), np.array([1.0]))
    found = np.sort(w_pc[0][np.isfinite(w_pc[0])])
    np.testing.assert_allclose(found, np.sort(wpc), rtol=1e-8)
    np.testing.assert_allclose(np.sort(1 / np.abs(L_pc[0][np.isfinite(L_pc[0])])), np.sort(gm), rtol=1e-8)


def test_biproper_loop_has_a_phase_crossover_at_infinity():
    # L = -0.5 (s - 1)/(s + 1): L(inf) = -0.5 is real negative
    w, L = phase_crossovers(rows([-0.5, 0.5]), rows([1.0, 1.0]), np.array([1.0]))
    assert np.isinf(w[0, -1]) and L[0, -1] == pytest.approx(-0.5)
