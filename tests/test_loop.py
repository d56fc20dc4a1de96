"""The closed loop of eq. (11): the paper's claim with a stability verdict, and
vectorised poles, margins and peaks against python-control one loop at a time.

Reference: section 5.3, "a damping of about 25dB" for G_vq (Fig. 8); we
require 25 +- 1 dB on the sensor-voltage peak of the *stable* loop.
Cross-check tolerances (stated per quantity below): poles 1e-7 relative;
gain margin 1e-6 relative; phase margin 1e-5 deg; delay margin 1e-6
relative; modulus, disk margin and peaks 1e-9 relative against exact
stationary points, and no worse than a 2e5-point dense grid.
"""

import control as ct
import numpy as np
import pytest

from pmbc import model
from pmbc.model import PAPER_PHYSICAL as P, PAPER_TUBE, ClosedLoop

from .conftest import random_loops

N_RANDOM = 120


def test_printed_sign_of_eq11_is_unstable(paper_K):
    loop = ClosedLoop(PAPER_TUBE, paper_K, sign=-1)
    assert not loop.stable
    ref = ct.feedback(loop.to_control("open_v2"), loop.to_control("K"), sign=-1).poles()
    np.testing.assert_allclose(np.sort_complex(loop.poles), np.sort_complex(ref), rtol=1e-7)
    assert np.max(loop.poles.real) > 300.0
    m = loop.metrics()
    assert not m.stable and np.isnan(m.damping_db) and np.isnan(m.margins.modulus_margin)


def test_positive_feedback_is_stable_and_damps_about_25_db(paper_loop):
    m = paper_loop.metrics()
    assert m.stable
    ref = ct.feedback(paper_loop.to_control("open_v2"), paper_loop.to_control("K"), sign=1).poles()
    assert np.all(ref.real < 0)
    assert m.damping_v2_db == pytest.approx(25.0, abs=1.0)
    # the tip displacement is damped as well (Fig. 4); its all-frequency maximum is the DC rise
    assert 20.0 < m.peak_gain_change_db < m.damping_db
    assert m.peak_closed_hz == 0.0
    assert m.peak_open_hz == pytest.approx(859.4, abs=0.5)


def test_paper_loop_margins_match_python_control(paper_loop):
    m = paper_loop.metrics().margins
    gm, pm, sm, wpc, wgc, wms = ct.stability_margins(paper_loop.to_control("L"), returnall=True)
    assert m.gain_margin == pytest.approx(gm[np.argmin(np.abs(np.log(gm)))], rel=1e-6)
    assert m.phase_margin_deg == pytest.approx(pm[np.argmin(np.abs(pm))], abs=1e-5)
    assert m.n_gain_crossovers == len(wgc) == 2
    # the frequencies belong to the crossover each margin was read at
    i, j = np.argmin(np.abs(np.log(gm))), np.argmin(np.abs(pm))
    assert m.gain_margin_hz == pytest.approx(wpc[i] / (2 * np.pi), abs=1e-6)
    assert m.phase_margin_hz == pytest.approx(wgc[j] / (2 * np.pi), rel=1e-6)
    # python-control's sm skips w = 0, where this loop comes closest to -1
    L0 = paper_loop.to_control("L")(0.0)
    assert m.modulus_margin == pytest.approx(abs(1 + L0), rel=1e-9)
    assert m.modulus_margin < np.min(sm)


def test_dc_gain_change_and_effort(paper_loop):
    m = paper_loop.metrics()
    Td, Gd = paper_loop.to_control("d"), paper_loop.to_control("open_d")
    assert m.dc_gain_change_db == pytest.approx(20 * np.log10(abs(Td(0) / Gd(0))), rel=1e-9)
    w = np.linspace(0, 2e4, 200001)
    assert m.controller_effort == pytest.approx(np.max(np.abs(paper_loop.to_control("KS")(1j * w))), rel=1e-6)


@pytest.fixture(scope="module")
def random_batch():
    loop = random_loops(N_RANDOM, seed=42)
    return loop, loop.metrics()


def _exact_peak(H):
    """Peak of |H(jw)| from the real stationary points of |H|^2 (numpy.roots, one system)."""
    num, den = np.atleast_1d(np.squeeze(H.num[0][0])), np.atleast_1d(np.squeeze(H.den[0][0]))
    sgn = lambda p: p * (-1.0) ** np.arange(len(p) - 1, -1, -1)  # noqa: E731
    Pn, Qd = np.polymul(num, sgn(num)), np.polymul(den, sgn(den))
    R = np.polysub(np.polymul(np.polyder(Pn), Qd), np.polymul(Pn, np.polyder(Qd)))
    r = np.roots(R)
    w = np.concatenate([[0.0], np.abs(r[np.abs(r.real) < 1e-6 * np.abs(r)].imag)])
    vals = np.abs(np.polyval(num, 1j * w) / np.polyval(den, 1j * w))
    inf_limit = abs(num[0] / den[0]) if len(num) == len(den) else 0.0
    return max(vals.max(), inf_limit)


def test_vectorised_poles_and_stability_match_python_control(random_batch):
    loop, m = random_batch
    n_stable = 0
    for i in range(N_RANDOM):
        ref = ct.feedback(loop.to_control("open_v2", i), loop.to_control("K", i), sign=1).poles()
        np.testing.assert_allclose(np.sort_complex(loop.poles[i]), np.sort_complex(ref), rtol=1e-7)
        assert bool(m.stable[i]) == bool(np.all(ref.real < 0))
        n_stable += bool(m.stable[i])
    assert 10 < n_stable < N_RANDOM  # the sample holds both verdicts


def test_vectorised_margins_match_python_control(random_batch):
    loop, m = random_batch
    checked = 0
    for i in np.flatnonzero(m.stable):
        L = loop.to_control("L", i)
        gm, pm, sm, wpc, wgc, wms = ct.stability_margins(L, returnall=True)
        if len(gm):
            ref_gm = gm[np.argmin(np.abs(np.log(gm)))]
            assert m.margins.gain_margin[i] == pytest.approx(ref_gm, rel=1e-6)
        else:
            assert np.isinf(m.margins.gain_margin[i])
        if len(pm):
            assert m.margins.phase_margin_deg[i] == pytest.approx(pm[np.argmin(np.abs(pm))], abs=1e-5)
            tau = np.min(np.radians(np.remainder(pm, 360.0)) / wgc)
            assert m.margins.delay_margin_s[i] == pytest.approx(tau, rel=1e-6)
        else:
            assert np.isinf(m.margins.phase_margin_deg[i])
        # python-control ignores w = 0: our modulus margin can only be smaller
        if len(sm):
            assert m.margins.modulus_margin[i] <= np.min(sm) * (1 + 1e-9)
        checked += 1
    assert checked > 10


def test_peaks_match_exact_stationary_points_and_a_dense_grid(random_batch):
    loop, m = random_batch
    w = np.concatenate([[0.0], np.geomspace(1e-2, 1e6, 200_000)])
    for i in np.flatnonzero(m.stable)[:60]:
        S = loop.to_control("S", i)
        assert 1 / m.margins.modulus_margin[i] == pytest.approx(_exact_peak(S), rel=1e-9)
        Sw = S(1j * w)
        assert 1 / m.margins.modulus_margin[i] >= np.max(np.abs(Sw)) * (1 - 1e-12)
        disk_grid = 2 / np.max(np.abs(2 * Sw - 1))
        assert m.margins.disk_margin[i] == pytest.approx(disk_grid, rel=1e-4)
        assert m.margins.disk_margin[i] <= disk_grid * (1 + 1e-12)
        peak_cl, peak_ol = _exact_peak(loop.to_control("d", i)), _exact_peak(loop.to_control("open_d", i))
        assert m.peak_gain_change_db[i] == pytest.approx(20 * np.log10(peak_ol / peak_cl), abs=1e-7)


def test_sign_and_inputs_are_validated(paper_K):
    with pytest.raises(ValueError, match="sign"):
        ClosedLoop(PAPER_TUBE, paper_K, sign=0)
    with pytest.raises(ValueError, match=r"^sign = 3 is not one of 1, -1$"):  # a numpy integer reads as a number
        ClosedLoop(PAPER_TUBE, paper_K, sign=np.int64(3))
    with pytest.raises(ValueError, match="controller must be a Rational"):
        ClosedLoop(PAPER_TUBE, "K", sign=1)
    with pytest.raises(ValueError, match="tube must be a Tube"):
        ClosedLoop(P, paper_K, sign=1)
    batch = PAPER_TUBE.perturbed(gain_factor=np.ones(3))
    Kb = model.controller_chain(P.k, P.k0, P.m, P.r, np.ones(4), 40.0, 10.0, 1e-8)["K"]
    with pytest.raises(ValueError, match="3 samples .* 4"):
        ClosedLoop(batch, Kb, sign=1)
    with pytest.raises(ValueError, match="output"):
        ClosedLoop(PAPER_TUBE, paper_K, sign=1).transfer("x")
    with pytest.raises(ValueError, match="w_rad_s"):
        ClosedLoop(PAPER_TUBE, paper_K, sign=1).freqresp("d", [-1.0])


def test_freqresp_matches_python_control(paper_loop):
    w = np.geomspace(10, 1e5, 50)
    for out in ("d", "v2", "S", "KS", "L", "open_d"):
        np.testing.assert_allclose(paper_loop.freqresp(out, w), paper_loop.to_control(out)(1j * w), rtol=1e-9)


def test_metrics_to_dict_is_json_safe(paper_loop):
    import json

    d = paper_loop.metrics().to_dict()
    json.dumps(d, allow_nan=False)
    assert d["stable"] is True and d["sign"] == 1


def test_boolean_sign_is_rejected(paper_K):
    with pytest.raises(ValueError, match="boolean"):
        ClosedLoop(PAPER_TUBE, paper_K, sign=True)


def test_modulus_margin_frequency(paper_loop):
    m = paper_loop.metrics().margins
    assert m.modulus_margin_hz == 0.0  # the paper's loop comes closest to -1 at DC
    assert m.disk_margin_hz == 0.0


def test_loop_polys_is_the_same_formula_over_numpy_and_casadi():
    """One formula, three number types: CasADi SX evaluated at numbers equals the numpy batch (1e-12)."""
    import casadi as ca

    loops = random_loops(5, seed=18)
    p = loops._p
    blocks = [p[k] for k in ("D", "Nv", "Nd", "NK", "DK")]
    syms = [ca.SX.sym(k, B.shape[1]) for k, B in zip("abcde", blocks)]
    sx = model.loop.loop_polys(*[[s[i] for i in range(s.numel())] for s in syms], 1.0)
    outs = [ca.vertcat(*sx.char)] + [ca.vertcat(*q) for o in model.loop.OUTPUTS for q in sx.ratio(o)]
    f = ca.Function("loop", syms, outs)
    for j in range(5):
        got = [np.array(v, float).ravel() for v in f(*[B[j] for B in blocks])]
        ref = [loops._p["char"][j]] + [r[j] for o in model.loop.OUTPUTS for r in loops._rows(o)]
        for g, r in zip(got, ref):
            np.testing.assert_allclose(g, r, rtol=1e-12, atol=1e-12 * np.max(np.abs(r)))


@pytest.mark.parametrize("sign", [1, -1])
def test_every_named_output_matches_python_control_feedback(paper_K, sign):
    """Each transfer function of the loop against python-control's own ``feedback`` (independent algebra)."""
    tube = PAPER_TUBE.perturbed(piston_pole=30.0)
    loop = ClosedLoop(tube, paper_K, sign=sign)
    tf = model.tube_tf(tube)
    Gv, Gd = ct.tf(list(tf.num_v), list(tf.den)), ct.tf(list(tf.num_d), list(tf.den))
    K = ct.tf(list(paper_K.num), list(paper_K.den))
    # q = r + sign K v2: python-control's feedback(G, K, sign) is G / (1 - sign K G)
    S = ct.feedback(ct.tf([1.0], [1.0]), K * Gv, sign=sign)
    ref = {"d": Gd * S, "v2": Gv * S, "S": S, "KS": K * ct.feedback(ct.tf([1.0], [1.0]), Gv * K, sign=sign),
           "L": -sign * K * Gv, "open_d": Gd, "open_v2": Gv, "K": K}
    w = np.geomspace(10.0, 1e5, 40)
    got = loop.freqresps(model.loop.OUTPUTS, w)
    for name, H in ref.items():
        np.testing.assert_allclose(got[name], H(1j * w), rtol=1e-7, err_msg=name)
        np.testing.assert_allclose(loop.transfer(name).num[-1] / loop.transfer(name).den[-1], H.dcgain(),
                                   rtol=1e-7, err_msg=name)
