"""Disk margins of any skew, and the paper loop's every crossover, against independent references.

Disk margin (Seiler, Packard & Gahinet 2020, "An introduction to disk
margins", IEEE Control Systems Magazine 40(5)): the loop stays stable for
every multiplicative perturbation ``f = (1 + (1 - sigma) delta/2) /
(1 - (1 + sigma) delta/2)`` with ``|delta| <= alpha``, where ``alpha = 1 /
max_w |S + (sigma - 1)/2|``. Inverting the Moebius map,
``delta(f) = (f - 1) / ((1 - sigma)/2 + f (1 + sigma)/2)``, so a gain ``g > 0``
(resp. a phase ``e^{j phi}``) is covered exactly when ``|delta(g)| <= alpha``
(resp. ``|delta(e^{j phi})| <= alpha``). The tests scan those sets on dense
grids (the gain interval and the phase range that contain 1), which for
``alpha (1 + sigma) < 2`` reproduces the paper's closed forms

    g_min = (2 - alpha (1 - sigma)) / (2 + alpha (1 + sigma))
    g_max = (2 + alpha (1 - sigma)) / (2 - alpha (1 + sigma))
    cos(phi_max) = (1 + g_min g_max) / (g_min + g_max)

also written out below, and python-control 0.10.2's ``disk_margins`` (which
scans a frequency grid; tolerances are set by that grid).
"""

import control as ct
import numpy as np
import pytest

from pmbc import model
from pmbc.model.margins import disk_gain_phase, margins


def moebius_delta(f, sigma):
    return (f - 1) / ((1 - sigma) / 2 + f * (1 + sigma) / 2)


def covered_gain_interval(alpha, sigma):
    """The interval of positive gains around 1 inside the disk, on a dense log grid."""
    g = np.logspace(-4, 4, 800_001)
    ok = np.abs(moebius_delta(g, sigma)) <= alpha
    i1 = np.searchsorted(g, 1.0)
    lo = i1
    while lo > 0 and ok[lo - 1]:
        lo -= 1
    hi = i1
    while hi < g.size - 1 and ok[hi + 1]:
        hi += 1
    return (0.0 if lo == 0 else g[lo]), (np.inf if hi == g.size - 1 else g[hi])


def covered_phase(alpha, sigma):
    """Largest phi such that every phase in [0, phi] is inside the disk (degrees)."""
    phi = np.linspace(0.0, np.pi, 1_000_001)
    ok = np.abs(moebius_delta(np.exp(1j * phi), sigma)) <= alpha
    bad = np.flatnonzero(~ok)
    return 180.0 if bad.size == 0 else np.degrees(phi[bad[0] - 1])


CASES = [(a, sg) for sg in (-1.0, -0.5, 0.0, 0.5, 1.0, 2.0) for a in (0.1, 0.5, 0.9, 1.3, 1.9)]


@pytest.mark.parametrize("alpha, sigma", CASES)
def test_gain_interval_and_phase_against_the_disk_itself(alpha, sigma):
    g_min, g_max, phi = disk_gain_phase(alpha, sigma)
    lo, hi = covered_gain_interval(alpha, sigma)
    assert g_min == pytest.approx(lo, rel=5e-5, abs=1e-4)
    if np.isinf(hi):
        assert np.isinf(g_max)
    else:
        assert g_max == pytest.approx(hi, rel=5e-5)
    assert np.degrees(phi) == pytest.approx(covered_phase(alpha, sigma), abs=1e-3)
    if alpha * (1 + sigma) < 2:  # the paper's closed forms, written out
        a_min = (2 - alpha * (1 - sigma)) / (2 + alpha * (1 + sigma))
        a_max = (2 + alpha * (1 - sigma)) / (2 - alpha * (1 + sigma))
        assert (g_min, g_max) == (pytest.approx(max(a_min, 0.0), rel=1e-12), pytest.approx(a_max, rel=1e-12))
        if a_min > 0:
            c = (1 + a_min * a_max) / (a_min + a_max)
            assert phi == pytest.approx(np.arccos(np.clip(c, -1, 1)), rel=1e-12, abs=1e-12)


def test_balanced_disk_is_symmetric_in_db_with_phase_2_atan_half_alpha():
    a = np.linspace(0.01, 1.99, 50)
    g_min, g_max, phi = disk_gain_phase(a, 0.0)
    np.testing.assert_allclose(g_min * g_max, 1.0, rtol=1e-12)
    np.testing.assert_allclose(phi, 2 * np.arctan(a / 2), rtol=1e-9)  # arccos near 1 costs digits


def test_half_plane_disk_phase_is_not_90_degrees():
    # sigma = 1, alpha = 1: f = 1/(1 - delta) maps |delta| <= 1 onto Re f >= 1/2, which meets the unit
    # circle at 60 deg. python-control's disk_margins returns 90 deg whenever g_max is infinite.
    _, g_max, phi = disk_gain_phase(1.0, 1.0)
    assert np.isinf(g_max) and np.degrees(phi) == pytest.approx(60.0, rel=1e-12)
    assert covered_phase(1.0, 1.0) == pytest.approx(60.0, abs=1e-3)


LOOPS = {
    "25/(s^3+10s^2+10s+10)": ct.tf(25, [1, 10, 10, 10]),
    "type0 K=2": 2 / ct.tf([1, 3, 3, 1], [1]),
    "lead-lag": ct.tf([3.0, 1.5], [1.0, 2.0, 1.2, 0.4]),
}


@pytest.mark.parametrize("name", LOOPS)
@pytest.mark.parametrize("sigma", [-0.5, 0.0, 0.5, 1.0])
def test_disk_margins_against_python_control(name, sigma):
    L = LOOPS[name]
    m = margins(L, skew=sigma)
    assert m.stable
    omega = np.logspace(-3, 3, 30001)
    dm, dgm, dpm = ct.disk_margins(L, omega, skew=sigma)
    # pmbc's alpha is the exact peak; the grid's can only be larger, by the grid's resolution
    assert m.disk_margin <= dm * (1 + 1e-9) and m.disk_margin == pytest.approx(dm, rel=1e-5)
    assert min(-m.disk_gain_min_db, m.disk_gain_max_db) == pytest.approx(dgm, rel=1e-4)
    assert m.disk_phase_margin_deg == pytest.approx(dpm, rel=1e-4)
    # and alpha against a dense grid of |S + (sigma - 1)/2| written here
    w = np.concatenate([[0.0], omega])
    Lw = np.polyval(L.num[0][0], 1j * w) / np.polyval(L.den[0][0], 1j * w)
    assert m.disk_margin == pytest.approx(1 / np.max(np.abs(1 / (1 + Lw) + (sigma - 1) / 2)), rel=1e-5)
    assert m.disk_skew == sigma


# --------------------------------------------------------------- the paper loop
@pytest.fixture(scope="module")
def paper_loop():
    K = model.controller(model.PAPER_DESIGN, model.PAPER_PHYSICAL)  # eq. (10)
    return model.ClosedLoop(model.PAPER_TUBE, K, sign=+1)


def test_paper_loop_both_gain_crossovers_against_python_control(paper_loop):
    # issue 11: the paper loop crosses unit gain twice, PM -79.6 deg at 786 Hz and +55.2 deg at 929 Hz
    L = paper_loop.to_control("L")
    gm, pm, sm, wpc, wgc, wms = ct.stability_margins(L, returnall=True)
    order = np.argsort(wgc)
    for m in (paper_loop.margins(), margins(L)):
        assert m.stable
        np.testing.assert_allclose(m.gain_crossovers_hz * 2 * np.pi, np.asarray(wgc)[order], rtol=1e-8)
        np.testing.assert_allclose(m.phase_margins_deg, np.asarray(pm)[order], atol=1e-6)
        np.testing.assert_allclose(m.phase_crossovers_hz * 2 * np.pi, wpc, atol=1e-9)
        np.testing.assert_allclose(m.gain_margins, gm, rtol=1e-8)
        np.testing.assert_allclose(m.delay_margins_s, np.radians(np.remainder(np.asarray(pm)[order], 360)) /
                                   np.asarray(wgc)[order], rtol=1e-8)
        assert m.phase_margins_deg == pytest.approx([-79.6, 55.2], abs=0.05)
        assert m.gain_crossovers_hz == pytest.approx([786.4, 929.5], abs=0.1)
        # headline: smallest |PM|, signed; the delay margin is the smaller of the two delays
        assert m.phase_margin_deg == pytest.approx(55.16, abs=0.01) and m.phase_margin_hz == pytest.approx(929.5, abs=0.1)
        assert m.delay_margin_s == pytest.approx(min(m.delay_margins_s), rel=1e-12)


def test_paper_loop_metrics_carry_every_crossover_and_the_disk(paper_loop):
    L = paper_loop.to_control("L")
    gm, pm, sm, wpc, wgc, wms = ct.stability_margins(L, returnall=True)
    mm = paper_loop.metrics().margins
    assert mm.n_gain_crossovers == len(wgc) == 2
    assert mm.n_phase_crossovers == len(wpc) == 1
    got = mm.gain_crossovers_hz[np.isfinite(mm.gain_crossovers_hz)] * 2 * np.pi
    np.testing.assert_allclose(got, np.sort(wgc), rtol=1e-8)
    np.testing.assert_allclose(mm.phase_margins_deg[np.isfinite(mm.phase_margins_deg)],
                               np.asarray(pm)[np.argsort(wgc)], atol=1e-6)
    np.testing.assert_allclose(mm.gain_margins[np.isfinite(mm.gain_margins)], gm, rtol=1e-8)
    # the disk: its peak sits at DC, so the grid starts next to it
    omega = np.concatenate([[1e-6], np.logspace(0, 5, 20001)])
    dm, dgm, dpm = ct.disk_margins(L, omega, skew=0.0)
    assert mm.disk_margin == pytest.approx(dm, rel=1e-6)
    assert mm.disk_gain_margin_db == pytest.approx(dgm, rel=1e-6)
    assert mm.disk_phase_margin_deg == pytest.approx(dpm, rel=1e-6)
    # the same numbers from the allmargin result
    m = paper_loop.margins()
    for f in ("gain_margin", "phase_margin_deg", "modulus_margin", "disk_margin", "delay_margin_s"):
        assert getattr(m, f) == pytest.approx(getattr(mm, f), rel=1e-12), f
    assert m.disk_gain_max_db == pytest.approx(mm.disk_gain_margin_db, rel=1e-12)


def test_unstable_loop_gives_raw_crossovers_only_on_request(paper_loop):
    # the paper design with the printed sign (-1) is unstable in closed loop
    bad = model.ClosedLoop(model.PAPER_TUBE, paper_loop.controller, sign=-1)
    plain, raw = bad.margins(), bad.margins(raw=True)
    assert not plain.stable and not raw.stable and raw.raw and not plain.raw
    assert np.isnan(plain.phase_margin_deg) and plain.gain_crossovers_hz.size == 0
    assert np.isnan(bad.metrics().margins.phase_margin_deg)
    L = bad.to_control("L")
    gm, pm, sm, wpc, wgc, wms = ct.stability_margins(L, returnall=True)
    np.testing.assert_allclose(raw.gain_crossovers_hz * 2 * np.pi, np.sort(wgc), rtol=1e-8)
    np.testing.assert_allclose(raw.phase_margins_deg, np.asarray(pm)[np.argsort(wgc)], atol=1e-6)
    assert "raw" in repr(raw) and "not margins" in repr(raw)
    d = raw.to_dict()
    assert d["stable"] is False and d["raw"] is True and len(d["gain_crossovers_hz"]) == len(wgc)


def test_stability_rule_is_the_loop_one():
    import importlib
    margins_module = importlib.import_module("pmbc.model.margins")  # pmbc.model.margins is the function
    assert margins_module._STABILITY_TOL == model.STABILITY_TOL
