"""Batched peaks and crossovers on hand-made systems with known answers.

Each case has an analytic reference; tolerance 1e-9 relative unless stated.
"""

import control as ct
import numpy as np
import pytest

from pmbc.model.margins import gain_crossovers, loop_margins, peak_gain, peak_gains, phase_crossovers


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
    # it counts as a phase crossover, with gain margin 1/|L(inf)| = 2 (peaks are not needed here)
    one = np.ones(1)
    m = loop_margins(rows([-0.5, 0.5]), rows([1.0, 1.0]), one, np.array([True]), one, one, one, one)
    assert m.n_phase_crossovers[0] == 1 and m.n_gain_crossovers[0] == 0
    assert np.isinf(m.phase_crossovers_hz[0, 0]) and m.gain_margins[0, 0] == pytest.approx(2.0, rel=1e-12)
    assert m.gain_margin[0] == pytest.approx(2.0, rel=1e-12) and np.isinf(m.gain_margin_hz[0])


# ----------------------------------------------------------------------------
# pmbc.model.margins on random proper loops: batched vs scalar vs a dense grid
# ----------------------------------------------------------------------------

from pmbc import model  # noqa: E402
from pmbc.model.margins import margins  # noqa: E402

WIDTH = 7  # degree 6 + 1: lower-degree rows are padded with leading zeros in the batch


def _random_roots(rng, k):
    out = []
    while len(out) < k:
        mag = 10 ** rng.uniform(-1, 1)
        if k - len(out) >= 2 and rng.random() < 0.5:
            zeta = rng.uniform(0.02, 0.9) * (1 if rng.random() < 0.85 else -1)
            z = mag * (-zeta + 1j * np.sqrt(1 - zeta**2))
            out += [z, np.conj(z)]
        else:
            out.append(-mag if rng.random() < 0.85 else mag)
    return np.array(out)


def random_loops(n, seed=2024):
    """Proper loops of degree 1-6: a third bi-proper, one in ten with |L(inf)| = 1 exactly."""
    rng = np.random.default_rng(seed)
    num = np.zeros((n, WIDTH))
    den = np.zeros((n, WIDTH))
    for i in range(n):
        dd = int(rng.integers(1, 7))
        u = rng.random()
        dn = dd if u < 0.33 else int(rng.integers(0, dd + 1))
        d = np.real(np.poly(_random_roots(rng, dd)))
        z = np.real(np.poly(_random_roots(rng, dn))) if dn else np.array([1.0])
        k = (1.0 if u < 0.1 else 10 ** rng.uniform(-1, 1.5)) * rng.choice([-1.0, 1.0])
        if u < 0.1:
            z = np.real(np.poly(_random_roots(rng, dd)))  # monic over monic, gain +-1
        den[i, WIDTH - dd - 1:] = d
        num[i, WIDTH - z.size:] = k * z
    return num, den


def dense_crossings(num, den, w):
    """Grid brackets of |L| = 1 and of Im L = 0 with Re L < 0, written here (numpy polyval)."""
    jw = 1j * w[None, :]
    N = np.zeros((num.shape[0], w.size), complex)
    D = np.zeros_like(N)
    for j in range(WIDTH):  # Horner
        N = N * jw + num[:, j:j + 1]
        D = D * jw + den[:, j:j + 1]
    L = N / D
    g = np.abs(L) - 1.0
    gain = [w[np.flatnonzero(np.sign(r[:-1]) * np.sign(r[1:]) < 0)] for r in g]
    im = L.imag
    flip = (np.sign(im[:, :-1]) * np.sign(im[:, 1:]) < 0) & (L.real[:, :-1] < 0) & (L.real[:, 1:] < 0)
    phase = [w[np.flatnonzero(f)] for f in flip]
    return L, gain, phase


def _inside(w_hz, lo, hi):
    w = np.asarray(w_hz) * 2 * np.pi
    return np.sort(w[np.isfinite(w) & (w > lo) & (w < hi)])


def test_random_loops_batched_against_a_dense_grid():
    num, den = random_loops(1000)
    m = margins(model.Rational.of([num[:, j] for j in range(WIDTH)], [den[:, j] for j in range(WIDTH)]), raw=True)
    assert m.batch_size == 1000
    # closed-loop verdict against numpy.roots of num + den (numpy trims the leading zeros itself); where
    # L(inf) = -1 the sum loses its top degree, 1 + L vanishes at infinity (S improper): not stable
    ref_stable = np.array([np.all(np.roots(np.polyadd(a, b)).real < 0)
                           and np.trim_zeros(np.polyadd(a, b), "f").size == np.trim_zeros(b, "f").size
                           for a, b in zip(num, den)])
    np.testing.assert_array_equal(m.stable, ref_stable)
    w = np.logspace(-3, 3, 12001)
    lo, hi = w[1], w[-2]
    step = np.log(w[1] / w[0])
    n_gc = n_pc = 0
    for start in range(0, 1000, 250):
        rows = slice(start, start + 250)
        L, gain, phase = dense_crossings(num[rows], den[rows], w)
        for r, i in enumerate(range(start, start + 250)):
            mine = _inside(m.gain_crossovers_hz[i], lo, hi)
            assert mine.size == gain[r].size, (i, mine, gain[r])
            if mine.size:
                assert np.all(np.abs(np.log(mine / gain[r])) <= 1.01 * step), (i, mine, gain[r])
            mine = _inside(m.phase_crossovers_hz[i], lo, hi)
            assert mine.size == phase[r].size, (i, mine, phase[r])
            if mine.size:
                assert np.all(np.abs(np.log(mine / phase[r])) <= 1.01 * step), (i, mine, phase[r])
            n_gc += mine.size
            n_pc += gain[r].size
            # modulus margin: no grid point (nor DC) comes closer to -1 than pmbc's minimum
            with np.errstate(divide="ignore", invalid="ignore"):
                L0 = num[i, -1] / den[i, -1]
            grid_min = np.nanmin(np.abs(1 + np.concatenate([L[r], [L0]])))
            if ref_stable[i]:
                assert grid_min >= m.modulus_margin[i] * (1 - 1e-7), i
    assert n_gc > 300 and n_pc > 300  # the sample exercises many crossings of both kinds
    # every phase margin and gain margin listed is the value of L at its crossover
    for i in range(0, 1000, 7):
        wg = m.gain_crossovers_hz[i][np.isfinite(m.gain_crossovers_hz[i])] * 2 * np.pi
        Lg = np.polyval(num[i], 1j * wg) / np.polyval(den[i], 1j * wg)
        np.testing.assert_allclose(np.abs(Lg), 1.0, rtol=1e-7)
        pm = m.phase_margins_deg[i][np.isfinite(m.phase_margins_deg[i])]
        np.testing.assert_allclose(pm, np.degrees(np.remainder(np.angle(Lg), 2 * np.pi) - np.pi), atol=1e-7)
    # the |L(inf)| = 1 rows are flagged, and only those
    lead_n = num[np.arange(1000), np.argmax(num != 0, axis=1)]
    lead_d = den[np.arange(1000), np.argmax(den != 0, axis=1)]
    deg_n = WIDTH - 1 - np.argmax(num != 0, axis=1)
    deg_d = WIDTH - 1 - np.argmax(den != 0, axis=1)
    unit = (deg_n == deg_d) & np.isclose(np.abs(lead_n), np.abs(lead_d), rtol=1e-12)
    np.testing.assert_array_equal(m.gain_crossover_at_infinity, unit)
    assert unit.sum() > 50


SCALAR_FIELDS = ("gain_margin", "gain_margin_hz", "phase_margin_deg", "phase_margin_hz", "delay_margin_s",
                 "modulus_margin", "disk_margin", "disk_gain_min", "disk_gain_max", "disk_phase_margin_deg")
LIST_FIELDS = ("gain_crossovers_hz", "phase_margins_deg", "delay_margins_s", "phase_crossovers_hz", "gain_margins")


def _check_scalar_against_batch(num, den, rows):
    mb = margins(model.Rational.of([num[:, j] for j in range(WIDTH)], [den[:, j] for j in range(WIDTH)]), raw=True)
    for i in rows:
        ms = margins(ct.tf(np.trim_zeros(num[i], "f"), np.trim_zeros(den[i], "f")), raw=True)
        assert ms.stable == mb.stable[i]
        for f in SCALAR_FIELDS:
            np.testing.assert_allclose(getattr(ms, f), getattr(mb, f)[i], rtol=1e-9, atol=1e-12, err_msg=f"{f} {i}")
        for f in LIST_FIELDS:
            b = getattr(mb, f)[i]
            np.testing.assert_allclose(getattr(ms, f), b[~np.isnan(b)], rtol=1e-9, atol=1e-12, err_msg=f"{f} {i}")


def test_random_loops_scalar_path_agrees_with_the_batch():
    num, den = random_loops(1000)
    _check_scalar_against_batch(num, den, range(0, 1000, 6))


@pytest.mark.slow
def test_random_loops_scalar_path_agrees_with_the_batch_on_all_1000():
    num, den = random_loops(1000)
    _check_scalar_against_batch(num, den, range(1000))
