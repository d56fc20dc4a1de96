"""pmbc's margins held against python-control 0.10.2's own margin test cases.

Source: python-control/python-control, ``control/tests/margin_test.py`` (v0.10.2):
the SISO continuous-time systems of the ``tsys`` fixture (checked there with
``stability_margins(sys)`` and ``returnall=True``, ``atol=1.5e-2``), the
"tricky systems" of ``tsys_zmoresystems`` (Bavafi-Toosi 2015, checked with
``margin()`` at the stated ``atol``), ``test_phase_crossover_frequencies``
(``atol=1.5e-3``) and the SISO disk-margin tests (``atol=0.1``). Reference
values and tolerances are copied from that file.

Where the peer's reference is wrong pmbc keeps its own value and the test
checks it against an exact or dense-grid computation written here:

- python-control's stability margin ``sm`` keeps only stationary points of
  ``|1 + L|`` with ``w > 0``, so a minimum at DC or at ``w -> inf`` is
  missed (it reports ``inf`` or a larger interior minimum). pmbc's modulus
  margin ``1/max|S|`` includes both ends.
- ``test_siso_disk_margin_return_all`` asserts the disk-margin peak at
  1.94 +- 0.01 rad/s, the nearest point of its 1001-point grid; the peak is
  at 1.9550 rad/s.
"""

import control as ct
import numpy as np
import pytest
from numpy import inf, nan

from pmbc import model
from pmbc.model.margins import margins

s = ct.TransferFunction.s
TWO_PI = 2 * np.pi


def dense_abs_1_plus_L(L, lo=-6, hi=6, n=400_001):
    """``min_w |1 + L(jw)|`` and its argument on a log grid (plus DC), written here."""
    w = np.concatenate([[0.0], np.logspace(lo, hi, n)])
    num, den = L.num[0][0], L.den[0][0]
    with np.errstate(divide="ignore", invalid="ignore"):  # an integrator makes L(0) infinite
        v = np.abs(1 + np.polyval(num, 1j * w) / np.polyval(den, 1j * w))
    i = np.nanargmin(v)
    return v[i], w[i]


def as_rad_s(hz):
    return np.asarray(hz) * TWO_PI


# ---------------------------------------------------------------- tsys fixture
# (system, (gm, pm, sm, wpc, wgc, wms), returnall (gm, pm, wpc, wgc) lists); sm lists are not compared
TSYS = [
    ("tf (s+2)/(s^2+2s+3)", ct.tf([1, 2], [1, 2, 3]), (inf, inf, inf, nan, nan, nan), ([], [], [], [])),
    ("tf 1/(s^3+2s^2+3s+4)", ct.tf([1], [1, 2, 3, 4]), (2., inf, 0.4170, 1.7321, nan, 1.6620),
     ([2.], [], [1.7321], [])),
    ("ss", ct.ss([[1., 4.], [3., 2.]], [[1.], [-4.]], [[1., 0.]], [[0.]]),
     (inf, 147.0743, inf, nan, 2.5483, nan), ([], [147.0743], [], [2.5483])),
    ("lightly damped 8.75(...)",
     (8.75 * (4 * s**2 + 0.4 * s + 1)) / ((100 * s + 1) * (s**2 + 0.22 * s + 1)) / (s**2 / 10.**2 + 2 * 0.04 * s / 10. + 1),
     (2.2716, 97.5941, 0.5591, 10.0053, 0.0850, 9.9918),
     ([2.2716], [97.5941, -157.7844, 134.7359], [10.0053], [0.0850, 0.9373, 1.0919])),
    ("1/(1+s)", 1 / (1 + s), (inf, inf, inf, nan, nan, nan), ([], [], [], [])),
    ("3(10+s)/(2+s)", 3 * (10 + s) / (2 + s), (inf, inf, inf, nan, nan, nan), ([], [], [], [])),
    ("0.01(10-s)/(2+s)/(1+s)", 0.01 * (10 - s) / (2 + s) / (1 + s), (300.0, inf, 0.9917, 5.6569, nan, 2.3171),
     ([300.0], [], [5.6569], [])),
]

#: python-control's sm misses the minimum of |1 + L| at w -> inf for these (reports inf);
#: pmbc's value is the exact limit |1 + L(inf)| = 1 + lim L.
SM_AT_INFINITY = {"tf (s+2)/(s^2+2s+3)": 1.0, "ss": 1.0, "1/(1+s)": 1.0, "3(10+s)/(2+s)": 4.0}


@pytest.mark.parametrize("name, sys, ref, ref_all", TSYS, ids=[t[0] for t in TSYS])
def test_tsys_cases(name, sys, ref, ref_all):
    # the "ss" loop, (s - 18)/(s^2 - 3s - 10), is unstable in closed loop (1 + L has a root at 6.39):
    # python-control reports its crossovers anyway, pmbc only on request and flagged raw
    stable = bool(np.all(np.roots(np.polyadd(ct.tf(sys).num[0][0], ct.tf(sys).den[0][0])).real < 0))
    assert stable == (name != "ss")
    m = margins(sys, raw=not stable)
    assert m.stable == stable and m.raw == (not stable)
    if not stable:
        assert np.isnan(margins(sys).phase_margin_deg)
    gm, pm, sm, wpc, wgc, wms = ref
    got = (m.gain_margin, m.phase_margin_deg, as_rad_s(m.gain_margin_hz), as_rad_s(m.phase_margin_hz))
    np.testing.assert_allclose(got, (gm, pm, wpc, wgc), atol=1.5e-2)
    if name in SM_AT_INFINITY:
        exact = SM_AT_INFINITY[name]
        assert np.isinf(sm)  # the peer's reference, which misses the limit
        assert m.modulus_margin == pytest.approx(exact, rel=1e-12) and np.isinf(m.modulus_margin_hz)
        grid_min, _ = dense_abs_1_plus_L(ct.tf(sys))
        assert grid_min >= exact * (1 - 1e-9) and grid_min == pytest.approx(exact, rel=1e-5)
    else:
        np.testing.assert_allclose((m.modulus_margin, as_rad_s(m.modulus_margin_hz)), (sm, wms), atol=1.5e-2)
    gm_l, pm_l, wpc_l, wgc_l = ref_all
    np.testing.assert_allclose(m.gain_margins, gm_l, atol=1.5e-2)
    np.testing.assert_allclose(as_rad_s(m.phase_crossovers_hz), wpc_l, atol=1.5e-2)
    # pmbc lists gain crossovers by frequency, python-control in its own order: compare as pairs
    order = np.argsort(wgc_l)
    np.testing.assert_allclose(as_rad_s(m.gain_crossovers_hz), np.asarray(wgc_l)[order], atol=1.5e-2)
    np.testing.assert_allclose(m.phase_margins_deg, np.asarray(pm_l)[order], atol=1.5e-2)
    assert len(m.gain_crossovers_hz) == len(m.phase_margins_deg) == len(m.delay_margins_s)


# --------------------------------------------------------------- tricky systems
ZMORE = {
    "typem1": s / (s + 1),
    "type0": 1 / (s + 1)**3,
    "type1": (s + 0.1) / s / (s + 1),
    "type2": (s + 0.1) / s**2 / (s + 1),
    "type3": (s + 0.1) * (s + 0.1) / s**3 / (s + 1),
    "example21": 0.002 * (s + 0.02) * (s + 0.05) * (s + 5) * (s + 10) / (
        (s - 0.0005) * (s + 0.0001) * (s + 0.01) * (s + 0.2) * (s + 1) * (s + 100)**2),
    "example26b": ((s - 0.1)**2 + 1) / ((s - 0.3) * ((s - 0.2)**2 + 4)),
}

# (name, K, atol, margin() result (gm, pm, wpc, wgc))
ZMORE_CASES = [
    ("typem1", 2.0, 1.5e-3, (inf, -120.0007, nan, 0.5774)),
    ("type0", 0.8, 1.5e-3, (10.0014, inf, 1.7322, nan)),
    ("type0", 2.0, 1e-2, (4.000, 67.6058, 1.7322, 0.7663)),
    ("type1", 1.0, 1e-4, (inf, 144.9032, nan, 0.3162)),
    ("type2", 1.0, 1e-4, (inf, 44.4594, nan, 0.7907)),
    ("type3", 1.0, 1.5e-3, (0.0626, 37.1748, 0.1119, 0.7951)),
    ("example21", 1.0, 1e-2, (0.0100, -14.5640, 0, 0.0022)),
    ("example21", 1000.0, 1e-2, (0.1793, 22.5215, 0.0243, 0.0630)),
    ("example21", 5000.0, 1.5e-3, (4.5596, 21.2101, 0.4385, 0.1868)),
]


@pytest.mark.parametrize("name, K, atol, ref", ZMORE_CASES, ids=[f"{c[0]}-K{c[1]:g}" for c in ZMORE_CASES])
def test_zmore_margin(name, K, atol, ref):
    L = ZMORE[name] * K
    stable = bool(np.all(np.roots(np.polyadd(L.num[0][0], L.den[0][0])).real < 0))
    m = margins(L, raw=True)
    assert m.stable == stable
    got = (m.gain_margin, m.phase_margin_deg, as_rad_s(m.gain_margin_hz), as_rad_s(m.phase_margin_hz))
    np.testing.assert_allclose(got, ref, atol=atol)
    if not stable:
        # example21 with K = 1 is unstable in closed loop: by default pmbc gives no margins at all
        plain = margins(L)
        assert not plain.stable and np.isnan(plain.gain_margin) and plain.gain_crossovers_hz.size == 0
        assert "raw" in repr(m)


def test_zmore_stability_margins_returnall():
    # python-control test_zmore_stability_margins: example21, rtol = atol = 1e-3 (an unstable loop: raw)
    m = margins(ZMORE["example21"], raw=True)
    kw = dict(rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(m.gain_margins, [0.01, 179.2931, 2.2798e+4, 1.5946e+07, 7.2477e+08], **kw)
    np.testing.assert_allclose(as_rad_s(m.phase_crossovers_hz), [0, 0.0243, 0.4385, 6.8640, 84.9323], **kw)
    np.testing.assert_allclose(m.phase_margins_deg, [-14.5640], **kw)
    np.testing.assert_allclose(as_rad_s(m.gain_crossovers_hz), [0.0022], **kw)
    assert len(m.gain_margins_db) == 5 and m.gain_margins_db[0] == pytest.approx(-40.0, abs=1e-9)


@pytest.mark.parametrize("name", ["typem1", "type1"])
def test_stability_margin_at_dc_or_infinity_that_the_peer_misses(name):
    # python-control's stability_margins gives sm = inf here (no stationary point with w > 0);
    # |1 + L| is smallest at DC for typem1 (|1 + 2 s/(s+1)| = |1 + 3s|/|1 + s| >= 1) and at
    # w -> inf for type1 (L(inf) = 0)
    L = ZMORE[name] * (2.0 if name == "typem1" else 1.0)
    assert np.isinf(ct.stability_margins(L)[2])
    m = margins(L)
    grid_min, grid_w = dense_abs_1_plus_L(L)
    assert m.modulus_margin == pytest.approx(1.0, rel=1e-12)
    assert grid_min == pytest.approx(1.0, rel=1e-5)
    assert (m.modulus_margin_hz == 0.0) if name == "typem1" else np.isinf(m.modulus_margin_hz)


def test_example26b_stability_margin_is_at_dc():
    # L(0) = ((-0.1)^2 + 1)/((-0.3)((-0.2)^2 + 4)) = 1.01/(-1.212) = -5/6, so |1 + L(0)| = 1/6 exactly;
    # python-control reports 0.856, the smallest interior stationary point. The loop is unstable in
    # closed loop, so the figure is raw.
    L = ZMORE["example26b"]
    assert ct.stability_margins(L)[2] == pytest.approx(0.856, abs=1e-3)
    m = margins(L, raw=True)
    assert not m.stable and m.raw
    assert m.modulus_margin == pytest.approx(1 / 6, rel=1e-12) and m.modulus_margin_hz == 0.0
    grid_min, grid_w = dense_abs_1_plus_L(L)
    assert grid_w == 0.0 and grid_min == pytest.approx(1 / 6, rel=1e-12)
    assert m.gain_margins[0] == pytest.approx(1.2, rel=1e-12)  # 1/|L(0)| = 6/5


# ---------------------------------------------------------- phase crossovers
# test_phase_crossover_frequencies lists every w where Im L = 0 (positive real values too);
# pmbc's phase crossovers are where L is real and negative, so only those entries are compared.
PHASE_CASES = [
    (([1], [1, 2, 3, 4]), [1.7325, 0.], [-0.5, 0.25]),
    (([1], [1, 1]), [0.], [1.]),
    (([2], [1, 3, 3, 1]), [1.732, 0.], [-0.25, 2.]),
    (([200.0], [1.0, 21.0, 20.0, 0.0]), [4.47213595, 0], [-0.47619048, inf]),
    # pmbc's own leading-zero case: the same loop as the first with a zero-padded numerator
    (([0, 0, 0, 1], [1, 2, 3, 4]), [1.7321, 0.], [-0.5, 0.25]),
]


@pytest.mark.parametrize("tfargs, omega_ref, gain_ref", PHASE_CASES)
def test_phase_crossover_frequencies(tfargs, omega_ref, gain_ref):
    negative = [(w, g) for w, g in zip(omega_ref, gain_ref) if g < 0]
    for L in (ct.tf(*tfargs), model.Rational.of(*tfargs)):  # the Rational keeps the leading zeros
        m = margins(L, raw=True)
        np.testing.assert_allclose(as_rad_s(m.phase_crossovers_hz), [w for w, _ in negative], atol=1.5e-3)
        np.testing.assert_allclose(-1 / m.gain_margins, [g for _, g in negative], atol=1.5e-3)


def test_leading_zero_numerator_keeps_the_phase_crossover_at_sqrt3():
    # L = 1/(s^3 + 2s^2 + 3s + 4) with numerator [0, 0, 0, 1]: Im L = 0 where 3w - w^3 = 0, w = sqrt(3);
    # there L = 1/(4 - 2*3) = -1/2, gain margin 2
    m = margins(model.Rational.of([0.0, 0.0, 0.0, 1.0], [1.0, 2.0, 3.0, 4.0]))
    np.testing.assert_allclose(as_rad_s(m.phase_crossovers_hz), [np.sqrt(3.0)], rtol=1e-12)
    np.testing.assert_allclose(m.gain_margins, [2.0], rtol=1e-12)
    assert m.gain_margin == pytest.approx(2.0, rel=1e-12) and m.stable


def test_discrete_and_mimo_loops_are_refused():
    with pytest.raises(ValueError, match="continuous-time"):
        margins(ct.tf([2], [1, 3, 2, 0]).sample(1e-2))
    with pytest.raises(ValueError, match="SISO"):
        margins(ct.tf([[[1], [2]], [[3], [4]]], [[[1, 2, 3, 4], [1, 1]], [[1, 1], [1, 1]]]))


# ------------------------------------------------------------- bi-proper loop
def test_biproper_loop_with_unit_gain_at_infinity():
    # L = (s^2 + s + 4)/(s^2 + 2s + 1): |N|^2 - |D|^2 = (w^4 - 7w^2 + 16) - (w^4 + 2w^2 + 1) = 15 - 9 w^2,
    # so the only finite gain crossover is w = sqrt(15)/3 and |L(inf)| = 1 (the cancelled top coefficient)
    L = (s**2 + s + 4) / (s**2 + 2 * s + 1)
    w_c = np.sqrt(15.0) / 3.0
    pm_exact = np.degrees(np.angle(np.polyval([1, 1, 4], 1j * w_c) / np.polyval([1, 2, 1], 1j * w_c))) + 180.0
    m = margins(L)
    assert m.stable and np.all(np.roots([2, 3, 5]).real < 0)  # 1 + L = (2s^2 + 3s + 5)/D
    assert m.phase_margin_deg == pytest.approx(104.48, abs=0.005)
    assert m.phase_margin_deg == pytest.approx(pm_exact, rel=1e-10)
    assert as_rad_s(m.phase_margin_hz) == pytest.approx(1.2910, abs=5e-5)
    np.testing.assert_allclose(as_rad_s(m.gain_crossovers_hz), [w_c], rtol=1e-12)
    assert m.gain_crossover_at_infinity
    assert m.delay_margin_s == pytest.approx(np.radians(pm_exact) / w_c, rel=1e-10)
    # the same loop with coefficients that carry rounding (0.1 * 3 != 0.3 in binary): the top coefficient
    # of |N|^2 - |D|^2 is then 1e-16-sized noise, not zero, and must still count as cancelled; a root of
    # it would be a spurious crossover near 1e8 rad/s
    noisy = model.Rational.of([0.1 * 3 * c for c in (1.0, 1.0, 4.0)], [0.3 * c for c in (1.0, 2.0, 1.0)])
    assert 0.1 * 3 != 0.3
    mn = margins(noisy)
    np.testing.assert_allclose(as_rad_s(mn.gain_crossovers_hz), [w_c], rtol=1e-12)
    assert mn.gain_crossover_at_infinity and mn.phase_margin_deg == pytest.approx(pm_exact, rel=1e-10)
    # python-control agrees on the finite crossover
    _, pm, _, _, wgc, _ = ct.stability_margins(L)
    assert (m.phase_margin_deg, as_rad_s(m.phase_margin_hz)) == (pytest.approx(pm, abs=1e-6), pytest.approx(wgc, rel=1e-6))


# ------------------------------------------------------------------ disk margin
def test_siso_disk_margin():
    # test_siso_disk_margin: L = 25/(s^3 + 10 s^2 + 10 s + 10), atol 0.1
    L = ct.tf(25, [1, 10, 10, 10])
    m = margins(L, skew=0.0)
    assert m.disk_margin == pytest.approx(0.46, abs=0.1)
    assert min(-m.disk_gain_min_db, m.disk_gain_max_db) == pytest.approx(4.05, abs=0.1)
    assert m.disk_phase_margin_deg == pytest.approx(25.8, abs=0.1)
    # the S-based disk margin (skew 1) is the distance of the Nyquist curve to -1
    assert margins(L, skew=1.0).disk_margin == pytest.approx(ct.stability_margins(L)[2], abs=0.01)
    assert margins(L, skew=1.0).disk_margin == pytest.approx(m.modulus_margin, rel=1e-9)


def test_siso_disk_margin_peak_frequency():
    # test_siso_disk_margin_return_all asserts the peak at 1.94 +- 0.01 rad/s: the nearest point of its
    # logspace(-1, 2, 1001) grid. A dense grid of |S - 1/2| written here puts it at 1.9550 rad/s.
    L = ct.tf(25, [1, 10, 10, 10])
    m = margins(L, skew=0.0)
    w = np.linspace(1.8, 2.1, 300_001)
    Lw = 25 / np.polyval([1, 10, 10, 10], 1j * w)
    w_peak = w[np.argmax(np.abs(1 / (1 + Lw) - 0.5))]
    assert as_rad_s(m.disk_margin_hz) == pytest.approx(w_peak, abs=2e-5)
    assert as_rad_s(m.disk_margin_hz) == pytest.approx(1.95503, abs=1e-4)
    assert m.disk_margin == pytest.approx(1 / np.max(np.abs(1 / (1 + Lw) - 0.5)), rel=1e-9)
