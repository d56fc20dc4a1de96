"""Resonant-peak damping (model.damping), Figs. 4 and 8 of the paper.

Reference: the paper's Figs. 4 and 8 show the resonant peak reduced by about
25 dB; pmbc's resonance-band figure for the paper design is 25.29 dB on the
tip and 24.76 dB on v2 (tolerance 0.01 dB against the dense grid written
here), and the all-frequency ratio, a different figure, 23.47 dB.
"""

import control as ct
import numpy as np
import pytest

from pmbc import model
from pmbc.model.damping import band_peak, resonance_band, resonance_peaks


@pytest.fixture(scope="module")
def paper_loop():
    K = model.controller(model.PAPER_DESIGN, model.PAPER_TUBE.params)
    return model.ClosedLoop(model.PAPER_TUBE, K, 1)


def _band_from_poles(loop, i=None):
    """The documented band, recomputed from python-control's closed-loop poles."""
    G = loop.to_control("open_v2", i)
    K = loop.to_control("K", i)
    cl = ct.feedback(G, K, sign=1).poles()
    e = loop.tube.empirical
    w_b = float(np.sqrt(e.a2 if i is None else np.asarray(e.a2)[i]))
    modes = [abs(p) for p in cl if p.imag > 0 and w_b / 2 <= abs(p) <= 2 * w_b]
    return min([w_b] + modes) / np.sqrt(2), max([w_b] + modes) * np.sqrt(2)


def _dense_band_db(loop, out, i=None, n=400_000):
    lo, hi = _band_from_poles(loop, i)
    w = np.geomspace(lo, hi, n)
    cl = np.abs(loop.to_control(out, i)(1j * w))
    ol = np.abs(loop.to_control("open_" + out, i)(1j * w))
    return 20 * np.log10(ol.max() / cl.max()), w[np.argmax(cl)]


def test_paper_design_damps_the_resonant_peak_by_25_3_db_tip_and_24_76_db_v2(paper_loop):
    m = paper_loop.metrics()
    assert m.stable
    tip, w_tip = _dense_band_db(paper_loop, "d")
    v2, _ = _dense_band_db(paper_loop, "v2")
    assert m.damping_db == pytest.approx(tip, abs=1e-4)
    assert m.damping_v2_db == pytest.approx(v2, abs=1e-4)
    assert m.damping_db == pytest.approx(25.3, abs=0.05)   # Fig. 4 (tip)
    assert m.damping_v2_db == pytest.approx(24.76, abs=0.01)  # Fig. 8 (v2)
    lp = paper_loop
    r = resonance_peaks(lp._rows("open_d")[0], lp._rows("open_d")[1], *lp._rows("d"), lp.poles[None, :],
                        model.PAPER_EMPIRICAL.a1, model.PAPER_EMPIRICAL.a2)
    assert r.closed_w_rad_s[0] == pytest.approx(w_tip, rel=1e-3)
    assert r.damping_db[0] == pytest.approx(m.damping_db, abs=1e-9)


def test_all_frequency_ratio_keeps_its_own_name_and_ignores_nothing(paper_loop):
    m = paper_loop.metrics()
    w = np.concatenate([[0.0], np.geomspace(1e-2, 1e6, 100_000), np.geomspace(4000.0, 7000.0, 400_000)])
    ratio = 20 * np.log10(np.abs(paper_loop.to_control("open_d")(1j * w)).max()
                          / np.abs(paper_loop.to_control("d")(1j * w)).max())
    assert m.peak_gain_change_db == pytest.approx(ratio, abs=1e-4)
    assert m.peak_gain_change_db == pytest.approx(23.47, abs=0.01)


def test_a_closed_loop_peak_at_dc_is_ignored_by_the_resonance_damping(paper_loop):
    # the paper loop's largest closed-loop gain is the static rise (|T_d(0)| = 7.8 |G_dq(0)|)
    T = paper_loop.to_control("d")
    w = np.geomspace(1e-2, 1e5, 200_000)
    assert np.argmax(np.abs(T(1j * w))) == 0
    m = paper_loop.metrics()
    lo, hi = _band_from_poles(paper_loop)
    assert lo > 2 * np.pi * 400 and hi < 2 * np.pi * 1400
    assert m.damping_db > m.peak_gain_change_db + 1.5
    assert m.peak_closed_hz == 0.0  # the all-frequency peak is the DC rise


def test_batch_against_a_dense_grid_per_sample():
    tube = model.PAPER_TUBE.perturbed(resonance_factor=np.array([0.95, 1.0, 1.05, 0.97, 1.03]),
                                      gain_factor=np.array([0.8, 1.2, 1.0, 0.9, 1.1]),
                                      damping_factor=np.array([0.5, 2.0, 1.0, 0.7, 1.4]),
                                      piston_pole=np.array([1.0, 100.0, 10.0, 3.0, 30.0]))
    K = model.controller(model.PAPER_DESIGN, model.PAPER_TUBE.params)
    loop = model.ClosedLoop(tube, K, 1)
    m = loop.metrics(extended=False)
    checked = 0
    for i in np.flatnonzero(m.stable):
        tip, _ = _dense_band_db(loop, "d", i, n=200_000)
        v2, _ = _dense_band_db(loop, "v2", i, n=200_000)
        assert m.damping_db[i] == pytest.approx(tip, abs=1e-3)
        assert m.damping_v2_db[i] == pytest.approx(v2, abs=1e-3)
        checked += 1
    assert checked >= 4


def test_band_peak_finds_a_narrow_peak_between_grid_points():
    # zeta = 1e-4: the peak is 1e-4 wide, far narrower than the 64-point grid
    wn, zeta = 1000.0, 1e-4
    num, den = np.array([[wn * wn]]), np.array([[1.0, 2 * zeta * wn, wn * wn]])
    pole = np.array([[-zeta * wn + 1j * wn * np.sqrt(1 - zeta**2)]])
    pk, w = band_peak(num, den, np.array([300.0]), np.array([3000.0]), poles=pole)
    assert pk[0] == pytest.approx(1 / (2 * zeta * np.sqrt(1 - zeta**2)), rel=1e-8)
    assert w[0] == pytest.approx(wn * np.sqrt(1 - 2 * zeta**2), rel=1e-8)


def test_band_includes_only_modes_within_an_octave():
    P = np.array([[-10 + 1j * 900.0, -10 - 1j * 900.0, -5 + 1j * 5000.0, -1.0 + 0j]])
    lo, hi = resonance_band(np.array([1000.0]), P)
    assert lo[0] == pytest.approx(abs(P[0, 0]) / np.sqrt(2))
    assert hi[0] == pytest.approx(1000.0 * np.sqrt(2))


def test_resonance_peaks_is_zero_db_without_a_loop():
    a1, a2 = 100.0, 1e6
    den = np.array([[1.0, a1, a2]])
    poles = np.roots(den[0])[None, :]
    r = resonance_peaks(np.array([[a2]]), den, np.array([[a2]]), den, poles, a1, a2)
    assert r.damping_db[0] == pytest.approx(0.0, abs=1e-12)


def test_the_powers_of_a_stacked_band_peak_are_those_of_every_row_bit_for_bit(paper_K):
    """resonance_damping's stacked call takes the scale's powers once per period (``_copies``):
    the same peaks as taking them for every row."""
    rng = np.random.default_rng(8)
    n = 50
    tubes = model.PAPER_TUBE.perturbed(resonance_factor=rng.uniform(0.8, 1.2, n), damping_factor=rng.uniform(0.5, 2, n))
    loop = model.ClosedLoop(tubes, paper_K, sign=1)
    num_d, char = loop._rows("d")
    P = loop.poles
    w_lo, w_hi = resonance_band(np.sqrt(tubes.empirical.a2) * np.ones(n), P)
    pad = lambda C: np.pad(C, ((0, 0), (char.shape[1] - C.shape[1], 0)))  # noqa: E731
    nums = np.concatenate([pad(num_d), pad(loop._rows("v2")[0]), pad(loop._p["Nv"])])
    dens = np.concatenate([char, char, pad(loop._p["D"])])
    args = nums, dens, np.tile(w_lo, 3), np.tile(w_hi, 3), np.concatenate([P, P, P])
    once, every = band_peak(*args, _copies=3), band_peak(*args)
    assert np.isfinite(once[0]).all()
    assert once[0].tobytes() == every[0].tobytes() and once[1].tobytes() == every[1].tobytes()
