"""robustness.evaluate: batched per-sample figures against python-control, one sample at a time.

Reference: every figure of 200 random perturbed tubes recomputed from
transfer functions built here from eqs. (3)-(4) and the perturbation
definitions (not from model.tube_tf), with python-control for the poles and
the crossover margins, a dense frequency grid (including w = 0, which
python-control's modulus margin ignores) refined by a bounded scalar search
for the peaks, and the scan waveforms by direct summation of the harmonic
sines (not by FFT).

Tolerances: stability exactly; peaks, modulus and disk margins rtol 1e-6;
gain/phase/delay margins rtol 1e-6; tracking figures rtol 1e-8.
"""

from __future__ import annotations

import math
from dataclasses import replace

import control
import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from pmbc import model
from pmbc import robustness as rb
from pmbc.robustness.evaluate import LOOP_COLUMNS, MULTILOOP_COLUMNS, TRACKING_COLUMNS

N_CHECK = 200
SIGN = 1
E = model.PAPER_EMPIRICAL
S = control.tf("s")


def _plant(lam, gam, zeta, pole, fdt=1.0):
    """(G_v, G_d) of one perturbed tube from eq. (4) / corrected eq. (3) and the perturbation rules."""
    Kp, a1, a2, d = gam * lam**2 * E.K, zeta * lam * E.a1, lam**2 * E.a2, gam * fdt * E.d
    den = S**2 + a1 * S + a2
    Gv = Kp / den - d
    if not math.isnan(pole):
        k0 = Kp / a2 - d
        Gv = Gv - k0 * pole / (S + pole)
    Gd = gam * a2 / den
    return Gv, Gd


def _peak(H, lo=-3.0, hi=5.5):
    """max_w |H(jw)| on a dense grid (w = 0 included), refined by a bounded search in log w."""
    w = np.concatenate([[0.0], np.logspace(lo, hi, 12000)])
    mag = np.abs(H(1j * w))
    i = int(np.argmax(mag))
    if i == 0:
        return mag[0]
    a, b = np.log(w[max(i - 1, 1)]), np.log(w[min(i + 1, w.size - 1)])
    r = minimize_scalar(lambda u: -abs(H(1j * np.exp(u))), bounds=(a, b), method="bounded",
                        options={"xatol": 1e-12})
    return max(mag[i], -r.fun)


def _band_peak(H, lo, hi):
    """max |H(jw)| over [lo, hi] (rad/s): dense log grid, refined by a bounded search."""
    w = np.geomspace(lo, hi, 20000)
    mag = np.abs(H(1j * w))
    i = int(np.argmax(mag))
    a, b = np.log(w[max(i - 1, 0)]), np.log(w[min(i + 1, w.size - 1)])
    r = minimize_scalar(lambda u: -abs(H(1j * np.exp(u))), bounds=(a, b), method="bounded",
                        options={"xatol": 1e-12})
    return max(mag[i], -r.fun)


def _band(w_b, cl_poles):
    """The resonance band of model.damping, from the poles: the bending mode and the closed-loop
    complex modes within an octave of it, widened by sqrt(2) beyond the outermost one."""
    modes = [abs(p) for p in cl_poles if p.imag > 0 and w_b / 2 <= abs(p) <= 2 * w_b]
    return min([w_b] + modes) / np.sqrt(2), max([w_b] + modes) * np.sqrt(2)


def _scan_reference(scan):
    k = scan.orders
    a = 8 * scan.amplitude * (-1.0) ** ((k - 1) // 2) / (np.pi * k) ** 2
    w = 2 * np.pi * scan.frequency_hz * k
    t = np.arange(scan.samples_per_period) / scan.samples_per_period / scan.frequency_hz
    basis = np.exp(1j * np.outer(w, t))  # (n_h, N)
    T = 1 / scan.frequency_hz
    dist = np.min(np.abs(t[:, None] - np.array([0.0, T / 2, T])[None, :]), axis=1)
    central = dist <= 0.5 * scan.central_fraction * (T / 2)
    return a, w, basis, central


def _wave(c, basis):
    return np.imag(c @ basis)


@pytest.fixture(scope="module")
def case():
    unc = rb.Uncertainty(gain_factor=rb.Uniform(0.8, 1.3))  # wider than default: some loops go unstable
    p = unc.sample(N_CHECK, seed=7)
    pole = np.array(p.piston_pole)
    pole[::2] = np.nan  # half of the block has no piston term (eq. 4): both plant structures in one pass
    p = rb.Perturbations(resonance_factor=p.resonance_factor, gain_factor=p.gain_factor,
                         damping_factor=p.damping_factor, piston_pole=pole)
    cfg = rb.SweepConfig()
    table = rb.evaluate(rb.Evaluator(cfg), p)
    n_m = len(cfg.methods)
    cols = {c: np.asarray(v).reshape(N_CHECK, n_m) for c, v in table.items()}
    return cfg, p, cols


@pytest.fixture(scope="module")
def reference(case):
    """Every figure recomputed one sample at a time with python-control."""
    cfg, p, _ = case
    K = model.controller(cfg.design, cfg.tube.params)
    Kc = control.tf(np.asarray(K.num, float), np.asarray(K.den, float))
    a, w, basis, central = _scan_reference(cfg.scan)
    Gv0, Gd0 = _plant(1.0, 1.0, 1.0, math.nan)
    T0 = lambda s: Gd0(s) / (1 - SIGN * Kc(s) * Gv0(s))  # noqa: E731
    t1 = T0(1j * w[0])
    refs = {"shaping": a / Gd0(1j * w), "open_loop_raw": a / Gd0(0j),
            "feedback_shaping": a / T0(1j * w), "feedback_raw": a / (np.sign(t1.real) * abs(t1))}
    desired = _wave(a.astype(complex), basis)
    # peaks are of the continuous waveform: a 64x finer time grid, plus the exact
    # ends of the central ramp parts (where a central peak often sits)
    fine = replace(cfg.scan, samples_per_period=64 * cfg.scan.samples_per_period)
    _, _, basis_f, central_f = _scan_reference(fine)
    T = 1 / cfg.scan.frequency_hz
    h = 0.25 * cfg.scan.central_fraction
    ends = np.exp(1j * np.outer(w, T * np.array([h, 0.5 - h, 0.5 + h, 1 - h])))
    basis_f = np.concatenate([basis_f, ends], axis=1)
    central_f = np.concatenate([central_f, np.ones(4, bool)])
    desired_f = _wave(a.astype(complex), basis_f)
    out = {k: np.full((N_CHECK, len(cfg.methods)), np.nan) for k in
           ("stable",) + LOOP_COLUMNS + TRACKING_COLUMNS}
    for i in range(N_CHECK):
        Gv, Gd = _plant(p.resonance_factor[i], p.gain_factor[i], p.damping_factor[i], p.piston_pole[i])
        cl_poles = control.poles(control.feedback(Gv, Kc, sign=SIGN))
        stable = bool(np.all(cl_poles.real < 0))
        L = -SIGN * Kc * Gv
        Sens = lambda s, L=L: 1 / (1 + L(s))  # noqa: E731
        Td = lambda s, Gd=Gd, Sens=Sens: Gd(s) * Sens(s)  # noqa: E731
        # the loop measured at calibration: nominal drift factors, the sample's piston pole
        Gv_c, Gd_c = _plant(1.0, 1.0, 1.0, p.piston_pole[i])
        T_c = lambda s, Gv_c=Gv_c, Gd_c=Gd_c: Gd_c(s) / (1 - SIGN * Kc(s) * Gv_c(s))  # noqa: E731
        refs["feedback_shaping_calibrated"] = a / T_c(1j * w)
        for j, m in enumerate(cfg.methods):
            fb = m.startswith("feedback")
            ok = stable if fb else bool(np.all(control.poles(Gd).real < 0))
            out["stable"][i, j] = ok
            if not ok:
                continue
            if fb:
                out["peak_gain_change_db"][i, j] = 20 * np.log10(_peak(Gd) / _peak(Td))
                lo, hi = _band(np.sqrt(p.resonance_factor[i] ** 2 * E.a2), cl_poles)
                out["damping_db"][i, j] = 20 * np.log10(_band_peak(Gd, lo, hi) / _band_peak(Td, lo, hi))
                Tv = lambda s, Gv=Gv, Sens=Sens: Gv(s) * Sens(s)  # noqa: E731
                out["damping_v2_db"][i, j] = 20 * np.log10(_band_peak(Gv, lo, hi) / _band_peak(Tv, lo, hi))
                gm, pm, _, wpc, wgc, _ = control.stability_margins(L, returnall=True)
                gm = np.atleast_1d(gm)
                gm = gm[np.isfinite(gm) & (gm > 0)]
                out["gain_margin"][i, j] = gm[np.argmin(np.abs(np.log(gm)))] if gm.size else np.inf
                out["gain_margin_db"][i, j] = 20 * np.log10(out["gain_margin"][i, j])
                pm = np.atleast_1d(pm)
                out["phase_margin_deg"][i, j] = pm[np.argmin(np.abs(pm))] if pm.size else np.inf
                tau = np.remainder(np.radians(pm), 2 * np.pi) / np.atleast_1d(wgc)
                out["delay_margin_s"][i, j] = np.min(tau) if tau.size else np.inf
                out["modulus_margin"][i, j] = 1 / _peak(Sens)
                out["disk_margin"][i, j] = 1 / _peak(lambda s, Sens=Sens: Sens(s) - 0.5)
                H, Hq = Td(1j * w), Sens(1j * w)
            else:
                H, Hq = Gd(1j * w), np.ones_like(w)
            r = refs[m] * np.ones_like(w)
            e = (_wave(r * H, basis) - desired) / cfg.scan.amplitude
            e_f = (_wave(r * H, basis_f) - desired_f) / cfg.scan.amplitude
            q_f = _wave(r * Hq, basis_f)
            out["rms_error"][i, j] = np.sqrt(np.mean(e**2))
            out["peak_error"][i, j] = np.max(np.abs(e_f))
            out["rms_error_central"][i, j] = np.sqrt(np.mean(e[central] ** 2))
            out["peak_error_central"][i, j] = np.max(np.abs(e_f[central_f]))
            out["peak_charge"][i, j] = np.max(np.abs(q_f))
            y, f = _wave(r * H, basis), desired
            g = np.mean(y * f) / np.mean(f * f)
            out["gain_error"][i, j] = g - 1
            e_s = (y / g - f) / cfg.scan.amplitude
            out["rms_shape_error"][i, j] = np.sqrt(np.mean(e_s**2))
            out["peak_shape_error"][i, j] = np.max(np.abs(_wave(r * H, basis_f) / g - desired_f)) / cfg.scan.amplitude
    return out


@pytest.mark.slow
def test_block_has_both_stable_and_unstable_loops(case, reference):
    # not a result, a precondition: the comparison below must exercise both verdicts
    st = reference["stable"][:, 1].astype(bool)
    assert 0 < st.sum() < N_CHECK


@pytest.mark.slow
def test_stability_matches_python_control_poles_exactly(case, reference):
    _, _, cols = case
    np.testing.assert_array_equal(cols["stable"], reference["stable"].astype(bool))


def test_status_follows_the_verdict(case):
    cfg, _, cols = case
    expected = np.where(cols["stable"], rb.STATUS_OK, rb.STATUS_UNSTABLE)
    np.testing.assert_array_equal(cols["status"], expected)


@pytest.mark.slow
@pytest.mark.parametrize("column", LOOP_COLUMNS)
def test_loop_figures_match_python_control(case, reference, column):
    cfg, _, cols = case
    for j, m in enumerate(cfg.methods):
        got, want = cols[column][:, j], reference[column][:, j]
        if m.startswith("feedback"):
            np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-9, equal_nan=True, err_msg=f"{m} {column}")
        else:  # no loop: NaN by definition
            assert np.all(np.isnan(got)), f"{m} {column} should be NaN (no loop)"


@pytest.mark.slow
@pytest.mark.parametrize("column", TRACKING_COLUMNS)
def test_tracking_figures_match_direct_summation(case, reference, column):
    """RMS figures exactly (Parseval / the same samples); peaks against the continuous
    waveform (pmbc refines them between samples; the reference grid is good to ~1e-4)."""
    _, _, cols = case
    rtol = {"peak_error": 2e-4, "peak_error_central": 2e-4, "peak_charge": 2e-4,
            "peak_shape_error": 2e-4}.get(column, 1e-8)
    np.testing.assert_allclose(cols[column], reference[column], rtol=rtol, atol=1e-12, equal_nan=True)


def test_unstable_loops_have_no_tracking_figures(case):
    _, _, cols = case
    uns = ~cols["stable"]
    assert uns.any()
    for c in TRACKING_COLUMNS + LOOP_COLUMNS:
        assert np.all(np.isnan(cols[c][uns])), c
    assert np.all(np.isfinite(cols["max_real_pole"][uns]))
    assert np.all(cols["max_real_pole"][uns] > 0)


def test_piston_pole_is_nan_where_absent(case):
    _, p, cols = case
    np.testing.assert_array_equal(np.isnan(cols["piston_pole"][:, 0]), np.isnan(p.piston_pole))


def test_shaping_error_under_pure_gain_drift_is_the_gain_error():
    """Eq. (5) inverts the nominal G_dq exactly, so a gain drift gamma alone leaves
    e = (gamma - 1) f_d: rms = |gamma - 1| sqrt(sum a_k^2 / 2) / A (Parseval)."""
    gam = np.array([0.8, 0.95, 1.0, 1.07, 1.2])
    one = np.ones_like(gam)
    p = rb.Perturbations(resonance_factor=one, gain_factor=gam, damping_factor=one, piston_pole=one * np.nan)
    cfg = rb.SweepConfig(methods=("shaping",))
    tab = rb.evaluate(rb.Evaluator(cfg), p)
    a, *_ = _scan_reference(cfg.scan)
    expected = np.abs(gam - 1) * np.sqrt(np.sum(a**2) / 2) / cfg.scan.amplitude
    np.testing.assert_allclose(tab["rms_error"], expected, rtol=1e-9, atol=1e-12)


def test_table_layout_sample_major(case):
    cfg, p, cols = case
    np.testing.assert_array_equal(cols["sample"], np.repeat(p.sample, len(cfg.methods)).reshape(N_CHECK, -1))
    np.testing.assert_array_equal(cols["method"][0], np.arange(len(cfg.methods)))
    assert set(rb.COLUMNS) == set(cols)


@pytest.mark.parametrize("field, value, reason", [
    ("gain_factor", -0.1, "gain_factor <= 0"),
    ("resonance_factor", 0.0, "resonance_factor <= 0"),
    ("feedthrough_factor", 5.0, "k0 = k - d <= 0"),
    ("piston_pole", -3.0, "piston_pole <= 0"),
])
def test_impossible_tubes_are_kept_as_failed(field, value, reason):
    kw = {"resonance_factor": [1.0, 1.01], "gain_factor": [1.0, 1.1], "damping_factor": [1.0, 0.9],
          "piston_pole": [np.nan, 10.0], "feedthrough_factor": [1.0, 1.0]}
    kw[field] = [kw[field][0], value]
    tab = rb.evaluate(rb.Evaluator(rb.SweepConfig()), rb.Perturbations(**kw))
    n_m = len(rb.METHODS)
    status = tab["status"].reshape(2, n_m)
    assert np.all(status[0] == rb.STATUS_OK)
    assert all(s.startswith("failed:") and reason in s for s in status[1])
    for c in TRACKING_COLUMNS:
        assert np.all(np.isnan(tab[c].reshape(2, n_m)[1]))


def test_open_loop_methods_report_the_tube_poles():
    p = rb.Uncertainty().sample(20, seed=3)
    cfg = rb.SweepConfig(methods=("open_loop_raw",))
    tab = rb.evaluate(rb.Evaluator(cfg), p)
    for i in range(len(p)):
        Gv, Gd = _plant(p.resonance_factor[i], p.gain_factor[i], p.damping_factor[i], p.piston_pole[i])
        want = max(np.max(control.poles(Gv).real), np.max(control.poles(Gd).real))
        assert tab["stable"][i]
        np.testing.assert_allclose(tab["max_real_pole"][i], want, rtol=1e-6)


# ---------------------------------------------------------------------------
# designed signals and the two-loop structure (issues 12 and 13), as data
# ---------------------------------------------------------------------------
# References: the tube from eqs. (3)-(4) (_plant above), python-control for the
# loops (control.feedback once for the damping loop, twice for the tracking
# loop) evaluated at the scan harmonics, the triangle's sine series a_k written
# here, and Parseval for the whole-period rms error relative to the amplitude:
# rms = sqrt(sum_k |y_k - a_k|^2 / 2) / A. Tolerance rtol 1e-8.

TRACK = model.TrackingDesign(model.PAPER_DESIGN, model.OuterLoop("integral", k_i=800.0), SIGN)
N_NEW = 6


def _signal(scan, seed=3):
    """A made-up shaped input (not eq. 5): the sweep must apply exactly these coefficients."""
    a, *_ = _scan_reference(scan)
    rng = np.random.default_rng(seed)
    c = a * 2.0e-6 * (1 + 0.2 * rng.standard_normal(a.size)) * np.exp(0.3j * rng.standard_normal(a.size))
    return model.Feedforward(scan, c, "robust")


def _at(H, w):
    return np.array([complex(control.evalfr(H, 1j * x)) for x in w])


def _parseval_rms(y, a, amplitude):
    return math.sqrt(0.5 * np.sum(np.abs(y - a) ** 2)) / amplitude


@pytest.fixture(scope="module")
def designed():
    scan = model.PAPER_SCAN
    ff_open, ff_fb = _signal(scan, 3), _signal(scan, 4)
    cfg = rb.SweepConfig(methods=("shaping", "robust_shaping", "feedback_robust_shaping", "tracking_loop"),
                         feedforward={"robust_shaping": ff_open, "feedback_robust_shaping": ff_fb},
                         tracking_design=TRACK)
    p = rb.Uncertainty(gain_factor=rb.Uniform(0.9, 1.1)).sample(N_NEW, seed=11)
    pole = np.array(p.piston_pole)
    pole[::3] = np.nan
    p = rb.Perturbations(resonance_factor=p.resonance_factor, gain_factor=p.gain_factor,
                         damping_factor=p.damping_factor, piston_pole=pole)
    table = rb.evaluate(rb.Evaluator(cfg), p)
    cols = {c: np.asarray(v).reshape(N_NEW, len(cfg.methods)) for c, v in table.items()}
    return cfg, p, cols, ff_open, ff_fb


def test_default_methods_need_no_data_and_data_methods_are_opt_in():
    assert not set(rb.METHODS) & {"robust_shaping", "feedback_robust_shaping", "tracking_loop"}
    assert rb.SweepConfig().methods == rb.METHODS


def test_robust_shaping_column_is_the_harmonic_sum_on_the_open_loop(designed):
    cfg, p, cols, ff_open, _ = designed
    j = cfg.methods.index("robust_shaping")
    a, w, *_ = _scan_reference(cfg.scan)
    for i in range(N_NEW):
        _, Gd = _plant(p.resonance_factor[i], p.gain_factor[i], p.damping_factor[i], p.piston_pole[i])
        y = ff_open.coefficients * _at(Gd, w)
        assert cols["rms_error"][i, j] == pytest.approx(_parseval_rms(y, a, cfg.scan.amplitude), rel=1e-8)
        # the open-loop charge is the input itself
        assert cols["peak_charge"][i, j] == pytest.approx(ff_open.peak, rel=1e-9)
    assert np.all(cols["status"][:, j] == rb.STATUS_OK)
    assert np.all(np.isnan(cols["damping_db"][:, j])) and np.all(cols["inverse"][:, j] == "robust")


def test_robust_shaping_column_equals_evaluate_feedforward(designed):
    cfg, p, cols, ff_open, ff_fb = designed
    has = ~np.isnan(p.piston_pole)
    for name, ff, loop in (("robust_shaping", ff_open, False), ("feedback_robust_shaping", ff_fb, True)):
        j = cfg.methods.index(name)
        for present in (False, True):
            idx = np.flatnonzero(has == present)
            q = p.take(idx)
            batch = cfg.tube.perturbed(resonance_factor=q.resonance_factor, gain_factor=q.gain_factor,
                                       damping_factor=q.damping_factor,
                                       piston_pole=q.piston_pole if present else None)
            K = model.controller(cfg.design, cfg.tube.params) if loop else model.Rational.of([0.0], [1.0])
            cl = model.ClosedLoop(batch, K, SIGN)
            w = cfg.scan.harmonic_rad_s
            if loop:
                tr = model.evaluate_feedforward(ff, cl.freqresp("d", w), cl.freqresp("S", w), valid=cl.stable)
            else:
                tr = model.evaluate_feedforward(ff, cl.freqresp("open_d", w))
            for c in TRACKING_COLUMNS:
                np.testing.assert_allclose(cols[c][idx, j], getattr(tr, c), rtol=1e-12, err_msg=f"{name} {c}")


def test_feedback_robust_shaping_drives_the_sweeps_loop(designed):
    cfg, p, cols, _, ff_fb = designed
    j = cfg.methods.index("feedback_robust_shaping")
    a, w, *_ = _scan_reference(cfg.scan)
    K = model.controller(cfg.design, cfg.tube.params)
    Kc = control.tf(np.asarray(K.num, float), np.asarray(K.den, float))
    for i in range(N_NEW):
        Gv, Gd = _plant(p.resonance_factor[i], p.gain_factor[i], p.damping_factor[i], p.piston_pole[i])
        Sq = control.feedback(control.tf([1], [1]), Kc * Gv, sign=SIGN)  # r -> q, q = r + K v2
        y = ff_fb.coefficients * _at(Gd * Sq, w)
        assert cols["rms_error"][i, j] == pytest.approx(_parseval_rms(y, a, cfg.scan.amplitude), rel=1e-8)
        assert bool(cols["stable"][i, j]) == bool(np.all(control.poles(Sq).real < 0))


def test_tracking_loop_column_is_model_tracking_samples(designed):
    cfg, p, cols, *_ = designed
    j = cfg.methods.index("tracking_loop")
    has = ~np.isnan(p.piston_pole)
    for present in (False, True):
        idx = np.flatnonzero(has == present)
        q = p.take(idx)
        batch = cfg.tube.perturbed(resonance_factor=q.resonance_factor, gain_factor=q.gain_factor,
                                   damping_factor=q.damping_factor, piston_pole=q.piston_pole if present else None)
        tl = model.tracking_samples(TRACK, cfg.tube, batch, cfg.scan)
        for c in ("stable", "max_real_pole", "damping_db") + TRACKING_COLUMNS:
            np.testing.assert_allclose(cols[c][idx, j].astype(float), np.asarray(tl[c], float), rtol=1e-12,
                                       err_msg=c)
        for c in ("modulus_margin", "gain_margin_db", "phase_margin_deg", "disk_margin", "delay_margin_s"):
            np.testing.assert_allclose(cols[c][idx, j], tl[f"outer_{c}"], rtol=1e-12, err_msg=c)
        for c in ("inner_modulus_margin", "outer_modulus_margin", "inner_phase_margin_deg",
                  "outer_phase_margin_deg", "disk_margin_multiloop"):
            np.testing.assert_allclose(cols[c][idx, j], tl[c], rtol=1e-12, err_msg=c)
    assert np.all(np.isnan(cols["damping_v2_db"][:, j]))
    # the multi-loop columns exist for the two-loop method alone
    for m in ("shaping", "robust_shaping", "feedback_robust_shaping"):
        assert np.all(np.isnan(cols["disk_margin_multiloop"][:, cfg.methods.index(m)]))


def test_tracking_loop_rms_error_is_python_controls_two_loops(designed):
    cfg, p, cols, *_ = designed
    j = cfg.methods.index("tracking_loop")
    a, w, *_ = _scan_reference(cfg.scan)
    K = model.controller(TRACK.inner, cfg.tube.params)
    Kc = control.tf(np.asarray(K.num, float), np.asarray(K.den, float))
    Cc = control.tf([800.0], [1.0, 0.0])
    one = control.tf([1], [1])
    Gv0, Gd0 = _plant(1.0, 1.0, 1.0, np.nan if cfg.tube.piston_pole is None else cfg.tube.piston_pole)
    F = 1.0 / _at(Gd0 * control.feedback(one, Kc * Gv0, sign=SIGN), w)  # F = 1/T_inner,nominal
    checked = 0
    for i in range(N_NEW):
        Gv, Gd = _plant(p.resonance_factor[i], p.gain_factor[i], p.damping_factor[i], p.piston_pole[i])
        Ti = Gd * control.feedback(one, Kc * Gv, sign=SIGN)   # first loop: u -> d with the damping loop closed
        u_d = control.feedback(Ti, Cc)                         # second loop: the tracking loop on d
        fd_d = control.feedback(Cc * Ti, one)
        stable = bool(np.all(control.poles(control.feedback(Cc * Ti, one)).real < 0)
                      and np.all(control.poles(control.feedback(one, Kc * Gv, sign=SIGN)).real < 0))
        assert bool(cols["stable"][i, j]) == stable
        if stable:
            y = (_at(u_d, w) * F + _at(fd_d, w)) * a
            assert cols["rms_error"][i, j] == pytest.approx(_parseval_rms(y, a, cfg.scan.amplitude), rel=1e-8)
            checked += 1
    assert checked >= 3


def test_a_sweep_of_the_tracking_loop_alone_matches_the_mixed_sweep(designed):
    cfg, p, cols, *_ = designed
    alone = rb.evaluate(rb.Evaluator(rb.SweepConfig(methods=("tracking_loop",), tracking_design=TRACK)), p)
    j = cfg.methods.index("tracking_loop")
    np.testing.assert_allclose(alone["rms_error"], cols["rms_error"][:, j], rtol=1e-12)
    assert list(alone["status"]) == list(cols["status"][:, j])


@pytest.mark.parametrize("figure", ["rms_error", "damping_db", "modulus_margin", "peak_shape_error"])
def test_wanted_figures_alone_are_the_full_evaluations_floats(case, figure):
    """``evaluate(figures=...)`` (the worst-case objectives) skips work, never changes a wanted float.

    Reference: the full evaluation of the same block (its figures are held
    against python-control above); both plant structures, stable and
    unstable loops, every default method (the calibrated one included).
    """
    cfg, p, cols = case
    part = rb.evaluate(rb.Evaluator(cfg), p, figures=(figure,))
    n_m = len(cfg.methods)
    part = {c: np.asarray(v).reshape(N_CHECK, n_m) for c, v in part.items()}
    assert (~cols["stable"]).any() and cols["stable"].any()
    for c in ("stable", "max_real_pole", figure):
        np.testing.assert_array_equal(part[c], cols[c], err_msg=c)
    np.testing.assert_array_equal(part["status"], cols["status"])
    skipped = [c for c in (LOOP_COLUMNS if figure in TRACKING_COLUMNS else TRACKING_COLUMNS) if c != figure]
    for c in skipped:  # not computed: left NaN, never a stale or zero value
        assert np.all(np.isnan(part[c])), c


def test_an_unknown_wanted_figure_is_named_and_one_name_is_one_figure():
    cfg = rb.SweepConfig(methods=("shaping",))
    p = rb.Uncertainty().sample(2, seed=0)
    with pytest.raises(ValueError, match=r"\['rms_eror'\] are not figures"):
        rb.evaluate(rb.Evaluator(cfg), p, figures=("rms_eror",))
    one, full = rb.evaluate(rb.Evaluator(cfg), p, figures="rms_error"), rb.evaluate(rb.Evaluator(cfg), p)
    np.testing.assert_array_equal(one["rms_error"], full["rms_error"])


@pytest.mark.parametrize("figure", ["rms_error", "outer_modulus_margin", "modulus_margin"])
def test_wanted_figures_of_the_designed_and_two_loop_methods(designed, figure):
    """The same for designed signals and the two-loop structure (``margins=False`` when no margin is wanted)."""
    cfg, p, cols, _, _ = designed
    part = rb.evaluate(rb.Evaluator(cfg), p, figures=(figure,))
    part = {c: np.asarray(v).reshape(N_NEW, len(cfg.methods)) for c, v in part.items()}
    for c in ("stable", "max_real_pole", figure, "status"):
        np.testing.assert_array_equal(part[c], cols[c], err_msg=c)
    j = cfg.methods.index("tracking_loop")
    if figure == "rms_error":  # the two-loop margins and damping were not computed
        for c in ("damping_db", "modulus_margin") + MULTILOOP_COLUMNS:
            assert np.all(np.isnan(part[c][:, j])), c
    else:
        assert np.isfinite(part[figure][:, j]).any()
