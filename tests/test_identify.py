"""Identification of the tube from FRF data (paper section 4, Table 1, eqs. 3-4).

Reference: Table 1 of the paper, K = 2.3768e6, a1 = 46.211, a2 = 2.9157e7,
d = 0.029854, fitted to a 10 Hz-2.5 kHz measurement. From noise-free
synthetic data of that tube the fit must return Table 1 to 6 significant
figures (rtol 5e-7); Table 2 follows to its printed digits.
"""

from __future__ import annotations

import dataclasses
import json

import control
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pmbc import model
from pmbc.model.identify import (
    LOSSES,
    PAPER_BAND_HZ,
    FRFData,
    FRFDataError,
    IdentificationResult,
    eq3_response,
    eq4_response,
    fit_empirical,
    fit_full,
    frequency_grid,
    linear_start,
    peak_start,
    synthetic_frf,
)
from pmbc.model.identify.structures import _eq3_jac, _eq4_jac

TABLE1 = {"K": 2.3768e6, "a1": 46.211, "a2": 2.9157e7, "d": 0.029854}
TABLE1_VEC = np.array(list(TABLE1.values()))
#: Table 2 as printed. The paper computed it from unrounded fit values: from the
#: printed Table 1, k = K/a2 = 0.081517 (printed 0.081520) and k0 = 0.051663
#: (printed 0.051666), so the printed digits agree to 1e-4 relative, not 1e-5.
TABLE2 = {"k0": (0.051666, 1e-4), "k": (0.081520, 1e-4), "m": (2.7959e-9, 1e-4), "r": (1.292e-7, 5e-4)}
CONTRACT_KEYS = {"empirical", "std_errors", "physical", "resonance_hz", "damping_ratio", "residual_rms", "warnings"}


def params(res: IdentificationResult) -> np.ndarray:
    return np.array([res.params[n] for n in ("K", "a1", "a2", "d")])


def errors(res: IdentificationResult) -> np.ndarray:
    return np.array([res.std_errors[n] for n in ("K", "a1", "a2", "d")])


@pytest.fixture(scope="module")
def clean_fit():
    return fit_empirical(synthetic_frf())


@pytest.fixture(scope="module")
def noisy():
    return synthetic_frf(noise=0.01, seed=7)


# --------------------------------------------------------------------------
# the paper's Table 1 and Table 2
# --------------------------------------------------------------------------


def test_noise_free_recovers_table1_to_6_significant_figures(clean_fit):
    assert clean_fit.status == "converged" and clean_fit.converged
    np.testing.assert_allclose(params(clean_fit), TABLE1_VEC, rtol=5e-7)
    assert clean_fit.residual_rms < 1e-9
    assert clean_fit.warnings == ()


def test_noise_free_gives_table2_to_printed_digits(clean_fit):
    phys = clean_fit.physical
    for name, (printed, rtol) in TABLE2.items():
        assert getattr(phys, name) == pytest.approx(printed, rel=rtol), name


def test_resonance_and_damping_follow_from_the_fit(clean_fit):
    # 859.4 Hz (sqrt(a2)/2pi) and zeta = a1/(2 sqrt(a2)) of Table 1.
    assert clean_fit.resonance_hz == pytest.approx(model.PAPER_EMPIRICAL.resonance_hz, rel=1e-9)
    assert clean_fit.resonance_hz == pytest.approx(859.4, abs=0.05)
    assert clean_fit.damping_ratio == pytest.approx(model.PAPER_EMPIRICAL.damping_ratio, rel=1e-9)


def test_tube_round_trip(clean_fit):
    tube = clean_fit.tube()
    assert isinstance(tube, model.Tube) and tube.piston_pole is None
    np.testing.assert_allclose([tube.empirical.K, tube.empirical.a1, tube.empirical.a2, tube.empirical.d],
                               TABLE1_VEC, rtol=5e-7)
    assert isinstance(clean_fit.fit, model.EmpiricalFit)


@pytest.mark.parametrize("alpha", [None, 10.0])
def test_model_forms_match_tube_tf_and_python_control(alpha):
    """eq4_response / eq3_response (used by the fit) against model.tube_tf and python-control."""
    tube = model.Tube(model.PAPER_PHYSICAL, piston_pole=alpha)
    w = 2 * np.pi * np.geomspace(1, 5000, 300)
    tf = model.tube_tf(tube).g_vq
    nr, ni, dr, di = tf.eval_jw(w)
    ref = (nr + 1j * ni) / (dr + 1j * di)
    sys = control.TransferFunction([float(c) for c in tf.num], [float(c) for c in tf.den])
    theta = TABLE1_VEC if alpha is None else np.append(TABLE1_VEC, alpha)
    ours = (eq4_response if alpha is None else eq3_response)(theta, w)
    np.testing.assert_allclose(ours, ref, rtol=1e-12)
    np.testing.assert_allclose(ours, sys(1j * w), rtol=1e-10)


@pytest.mark.parametrize("jac, resp, theta", [
    (_eq4_jac, eq4_response, TABLE1_VEC),
    (_eq3_jac, eq3_response, np.append(TABLE1_VEC, 10.0)),
])
def test_analytic_jacobian_matches_finite_differences(jac, resp, theta):
    w = 2 * np.pi * np.linspace(10, 2500, 200)
    J = jac(theta, w)
    for j in range(theta.size):
        # the response goes through the model core's polynomial form, whose rounding near the
        # resonance limits central differences to about 1e-5 (a wrong Jacobian is off by O(1))
        h = 1e-5 * theta[j]
        tp, tm = theta.copy(), theta.copy()
        tp[j] += h
        tm[j] -= h
        fd = (resp(tp, w) - resp(tm, w)) / (2 * h)
        np.testing.assert_allclose(J[:, j], fd, rtol=1e-5, atol=1e-5 * np.abs(fd).max())


# --------------------------------------------------------------------------
# noise: unbiased, honest error bars
# --------------------------------------------------------------------------


def test_one_percent_noise_50_realisations_unbiased_with_honest_errors():
    """Issue 3: over 50 seeded 1 % realisations the estimates are unbiased within
    their reported standard errors, and their spread matches the reported
    errors within a factor of 2."""
    fits = [fit_empirical(synthetic_frf(noise=0.01, seed=seed)) for seed in range(50)]
    est = np.array([params(f) for f in fits])
    se = np.array([errors(f) for f in fits])
    assert all(f.converged for f in fits)
    mean_se = se.mean(axis=0)
    assert np.all(np.abs(est.mean(axis=0) - TABLE1_VEC) < mean_se)
    ratio = est.std(axis=0, ddof=1) / mean_se
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio
    # the reported noise level is the one put in
    assert np.median([f.noise_rms for f in fits]) == pytest.approx(0.01, rel=0.05)
    assert np.median([f.residual_rms for f in fits]) == pytest.approx(0.01, rel=0.05)


def test_synthetic_noise_level_and_seeding():
    a = synthetic_frf(noise=0.02, seed=3)
    b = synthetic_frf(noise=0.02, seed=3)
    c = synthetic_frf(noise=0.02, seed=4)
    clean = synthetic_frf()
    np.testing.assert_array_equal(a.response, b.response)
    assert not np.array_equal(a.response, c.response)
    rel = np.abs(a.response / clean.response - 1)
    assert np.sqrt(np.mean(rel**2)) == pytest.approx(0.02, rel=0.05)
    # outliers come from their own stream: the noise of the other points is unchanged
    o = synthetic_frf(noise=0.02, seed=3, outliers=0.1)
    same = o.response == a.response
    assert same.sum() == a.n_points - round(0.1 * a.n_points)


def test_default_grid_is_the_paper_band():
    f = frequency_grid()
    assert (f[0], f[-1]) == PAPER_BAND_HZ
    d = synthetic_frf()
    np.testing.assert_array_equal(d.freq_hz, f)
    assert np.all(np.diff(frequency_grid(spacing="log")) > 0)


# --------------------------------------------------------------------------
# starts, robustness
# --------------------------------------------------------------------------


def test_same_answer_from_three_starts(noisy):
    default = fit_empirical(noisy)
    far = {"K": 0.5 * TABLE1["K"], "a1": 5 * TABLE1["a1"], "a2": 1.2**2 * TABLE1["a2"], "d": 0.5 * TABLE1["d"]}
    low = model.EmpiricalFit(K=1.5 * TABLE1["K"], a1=0.2 * TABLE1["a1"], a2=0.85**2 * TABLE1["a2"], d=0.04)
    for start in (far, low, peak_start(noisy)):
        r = fit_empirical(noisy, start=start)
        assert r.converged and r.start == "user"
        np.testing.assert_allclose(params(r), params(default), rtol=1e-7)
    assert default.start.startswith("linear")


def test_linear_start_is_exact_on_noise_free_data():
    theta, n_it = linear_start(synthetic_frf())
    np.testing.assert_allclose(theta, TABLE1_VEC, rtol=1e-10)
    assert n_it <= 5


@pytest.mark.parametrize("loss", ["soft_l1", "huber", "cauchy"])
def test_robust_loss_survives_ten_percent_outliers(loss):
    clean = fit_empirical(synthetic_frf(noise=0.01, seed=11))
    dirty = synthetic_frf(noise=0.01, seed=11, outliers=0.1)
    robust = fit_empirical(dirty, loss=loss)
    assert robust.converged
    assert np.all(np.abs(params(robust) - TABLE1_VEC) < 4 * errors(robust))
    assert np.all(errors(robust) < 1.5 * errors(clean))
    assert robust.n_outliers == pytest.approx(160, abs=10)
    assert robust.residual_rms == pytest.approx(0.01, rel=0.2)
    assert any("outliers" in w for w in robust.warnings)
    # plain least squares is dragged: error bars ~30x wider, and it says so
    plain = fit_empirical(dirty)
    assert np.all(errors(plain) > 10 * errors(robust))
    assert any("robust loss" in w for w in plain.warnings)


def test_uniform_and_user_weights():
    """Uniform weights are maximum likelihood for noise of constant absolute size."""
    clean = synthetic_frf()
    rng = np.random.default_rng(0)
    noise = 0.005 * (rng.standard_normal(clean.n_points) + 1j * rng.standard_normal(clean.n_points))
    data = FRFData(clean.freq_hz, clean.response + noise)
    u = fit_empirical(data, weights="uniform")
    assert u.weights == "uniform" and u.converged
    assert np.all(np.abs(params(u) - TABLE1_VEC) < 4 * errors(u))
    same = fit_empirical(data, weights=np.ones(data.n_points))
    assert same.weights == "user"
    np.testing.assert_allclose(params(same), params(u), rtol=1e-9)


# --------------------------------------------------------------------------
# eq. (3) with the piston pole
# --------------------------------------------------------------------------


def test_full_fit_identifies_a_piston_pole_the_data_see():
    tube = model.Tube(model.PAPER_PHYSICAL, piston_pole=10.0)
    data = synthetic_frf(tube, noise=0.01, seed=2)
    r = fit_full(data)
    assert r.model == "eq3" and r.converged and r.piston_pole_identified
    assert abs(r.piston_pole - 10.0) < 3 * r.std_errors["piston_pole"]
    assert np.all(np.abs(params(r) - TABLE1_VEC) < 4 * errors(r))
    assert r.tube().piston_pole == pytest.approx(r.piston_pole)
    d = r.to_dict()
    assert d["piston_pole"]["identified"] is True
    # eq. (4) misses the low-frequency high-pass and says where
    e4 = fit_empirical(data)
    assert any("--full" in w for w in e4.warnings)


def test_full_fit_exact_on_noise_free_data():
    tube = model.Tube(model.PAPER_PHYSICAL, piston_pole=50.0)
    r = fit_full(synthetic_frf(tube))
    np.testing.assert_allclose(params(r), TABLE1_VEC, rtol=1e-6)
    assert r.piston_pole == pytest.approx(50.0, rel=1e-6)


def test_full_fit_reports_an_unidentified_piston_pole():
    tube = model.Tube(model.PAPER_PHYSICAL, piston_pole=0.1)
    r = fit_full(synthetic_frf(tube, noise=0.01, seed=5))
    assert r.piston_pole_identified is False
    msg = [w for w in r.warnings if "piston pole" in w]
    assert msg and "lowest measured frequency 10 Hz" in msg[0]
    # the eq. (4) part is still good
    assert np.all(np.abs(params(r) - TABLE1_VEC) < 4 * errors(r))


# --------------------------------------------------------------------------
# hypothesis: exact recovery across plausible tubes
# --------------------------------------------------------------------------


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    fn=st.floats(100.0, 2000.0),
    zeta=st.floats(0.001, 0.2),
    k=st.floats(1e-3, 10.0),
    d_over_k=st.floats(0.05, 0.95),
)
def test_noise_free_recovery_over_tubes(fn, zeta, k, d_over_k):
    wn = 2 * np.pi * fn
    truth = model.EmpiricalFit(K=k * wn**2, a1=2 * zeta * wn, a2=wn**2, d=d_over_k * k)
    f = np.linspace(fn / 20, fn * 3, 800)
    r = fit_empirical(synthetic_frf(truth, freq_hz=f))
    np.testing.assert_allclose(params(r), [truth.K, truth.a1, truth.a2, truth.d], rtol=1e-6)


# --------------------------------------------------------------------------
# weak data: warnings in the result
# --------------------------------------------------------------------------


@pytest.mark.parametrize("band, expect", [
    ((10.0, 500.0), "lies above the measured band"),
    ((1200.0, 2500.0), "lies below the measured band"),
    ((845.0, 880.0), "at the edge of the measured band"),
])
def test_resonance_outside_or_at_the_edge_of_the_band_warns(band, expect):
    r = fit_empirical(synthetic_frf(freq_hz=np.linspace(*band, 300), noise=0.01, seed=1))
    assert any(expect in w for w in r.warnings), r.warnings


def test_sparse_data_around_the_resonance_warns():
    r = fit_empirical(synthetic_frf(freq_hz=np.linspace(10, 2500, 60), noise=0.01, seed=1))
    assert any("half-power band" in w and "resolution finer than" in w for w in r.warnings)


def test_poor_fit_warns():
    # a second mode in the band that eq. (4) cannot follow
    data = synthetic_frf(noise=0.01, seed=1)
    w = data.w_rad_s
    w2 = 2 * np.pi * 1800
    second = 3e6 / (w2**2 - w**2 + 1j * 20 * w)
    r = fit_empirical(FRFData(data.freq_hz, data.response + second))
    assert r.residual_rms > 0.1
    assert any(w.startswith("poor fit") for w in r.warnings)


@pytest.mark.parametrize("flip, expect", [
    (np.negative, "opposite sign (phase off by 180 degrees)"),
    (np.conj, "opposite sign convention: negate the phase"),
])
def test_wrong_sign_or_phase_convention_is_diagnosed(flip, expect):
    data = synthetic_frf(noise=0.01, seed=1)
    r = fit_empirical(FRFData(data.freq_hz, flip(data.response)))
    assert r.residual_rms > 0.1
    assert any(w.startswith("poor fit") for w in r.warnings)
    assert any(expect in w for w in r.warnings), r.warnings


def test_non_physical_fit_has_status_and_no_tube():
    # k0 < 0: a response that is negative at low frequency and positive beyond
    truth = np.array([TABLE1["K"], TABLE1["a1"], TABLE1["a2"], 1.5 * TABLE1["K"] / TABLE1["a2"]])
    f = frequency_grid()
    r = fit_empirical(FRFData(f, eq4_response(truth, 2 * np.pi * f)))
    assert r.status == "nonphysical" and r.fit is None and not r.converged
    assert r.physical is None and r.to_dict()["physical"] is None
    assert any("not physical" in w for w in r.warnings)
    with pytest.raises(ValueError, match="not physical"):
        r.tube()


# --------------------------------------------------------------------------
# result contract
# --------------------------------------------------------------------------


def test_to_dict_contract_and_json_safety(noisy):
    d = fit_empirical(noisy).to_dict()
    assert CONTRACT_KEYS <= set(d)
    assert set(d["empirical"]) == set(d["std_errors"]) == {"K", "a1", "a2", "d"}
    assert set(d["physical"]) == {"k", "k0", "m", "r"}
    assert isinstance(d["warnings"], list)
    for key in ("correlation", "residual_per_decade", "status", "n_points", "iterations", "converged"):
        assert key in d
    assert [x["f_lo_hz"] for x in d["residual_per_decade"]] == [10.0, 100.0, 1000.0]
    json.dumps(d, allow_nan=False)
    corr = np.array(d["correlation"]["matrix"])
    np.testing.assert_allclose(np.diag(corr), 1.0)
    assert np.all(np.abs(corr) <= 1 + 1e-12)


def test_result_and_data_are_frozen(noisy):
    r = fit_empirical(noisy)
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.status = "x"
    with pytest.raises(TypeError):
        r.params["K"] = 1.0
    with pytest.raises(ValueError):
        r.correlation[0, 0] = 2.0
    with pytest.raises(ValueError):
        noisy.response[0] = 0.0


# --------------------------------------------------------------------------
# bad input: errors naming the row / field and the fix
# --------------------------------------------------------------------------

F = np.array([10.0, 20.0, 30.0, 40.0])
G = np.array([1 + 1j, 1 + 2j, 1 + 3j, 1 + 4j])


@pytest.mark.parametrize("freq, resp, match", [
    ([10.0, np.nan, 30.0, 40.0], G, r"freq_hz\[1\].*not a finite number.*remove the row"),
    (F, [1, np.inf, 1, 1], r"response\[1\].*not a finite"),
    ([10.0, 30.0, 20.0, 40.0], G, r"freq_hz\[2\].*below the previous row.*sort the rows"),
    ([10.0, 20.0, 20.0, 40.0], G, r"freq_hz\[2\].*repeats.*remove or average"),
    ([-10.0, 20.0, 30.0, 40.0], G, r"freq_hz\[0\].*not positive.*drop DC"),
    ([0.0, 20.0, 30.0, 40.0], G, r"freq_hz\[0\].*not positive"),
    (F, G[:3], r"response has 3 values but freq_hz has 4"),
    ([[10.0, 20.0]], [[1, 2]], r"1-D"),
    ([], [], r"empty"),
    (["a", "b"], [1, 2], r"cannot be read"),
])
def test_frfdata_rejects_bad_arrays(freq, resp, match):
    with pytest.raises(FRFDataError, match=match):
        FRFData(freq, resp)


def test_frfdata_error_carries_field_and_index():
    with pytest.raises(FRFDataError) as exc:
        FRFData.from_re_im(F, [1, 2, 3, 4], [0, 0, np.nan, 0])
    assert (exc.value.field, exc.value.index) == ("im", 2)
    assert isinstance(exc.value, ValueError)


def test_from_mag_phase_units():
    g = eq4_response(TABLE1_VEC, 2 * np.pi * F)
    lin = FRFData.from_mag_phase(F, np.abs(g), np.angle(g, deg=True))
    db = FRFData.from_mag_phase(F, 20 * np.log10(np.abs(g)), np.angle(g), magnitude_unit="db", phase_unit="rad")
    np.testing.assert_allclose(lin.response, g, rtol=1e-12)
    np.testing.assert_allclose(db.response, g, rtol=1e-12)
    with pytest.raises(FRFDataError, match=r"magnitude\[1\].*negative.*db"):
        FRFData.from_mag_phase(F, [1, -1, 1, 1], [0, 0, 0, 0])
    with pytest.raises(FRFDataError, match=r"phase\[3\]"):
        FRFData.from_mag_phase(F, [1, 1, 1, 1], [0, 0, 0, np.nan])
    upper = FRFData.from_mag_phase(F, 20 * np.log10(np.abs(g)), np.angle(g, deg=True), magnitude_unit="dB",
                                   phase_unit="Deg")
    np.testing.assert_allclose(upper.response, g, rtol=1e-12)
    with pytest.raises(ValueError, match="did you mean 'db'"):
        FRFData.from_mag_phase(F, [1, 1, 1, 1], [0, 0, 0, 0], magnitude_unit="dbb")


def test_band_selection():
    d = synthetic_frf()
    sub = d.band(100, 1000)
    assert sub.band_hz[0] >= 100 and sub.band_hz[1] <= 1000
    with pytest.raises(ValueError, match="no measured frequency"):
        d.band(3000, 4000)
    with pytest.raises(ValueError, match=r"fmin_hz = 1000 Hz is above fmax_hz = 100 Hz"):
        d.band(1000, 100)  # the bounds swapped: said so, not "no measured frequency"


@pytest.mark.parametrize("fit, n, match", [
    (fit_empirical, 3, r"3 points but the eq\. \(4\) fit has 4 parameters"),
    (fit_full, 4, r"4 points but the eq\. \(3\) fit has 5 parameters"),
])
def test_fewer_points_than_parameters(fit, n, match):
    with pytest.raises(ValueError, match=match):
        fit(synthetic_frf(freq_hz=np.linspace(800, 900, n)))


@pytest.mark.parametrize("kwargs, match", [
    ({"loss": "soft-l1"}, "did you mean 'soft_l1'"),
    ({"weights": "relativ"}, "did you mean 'relative'"),
    ({"weights": np.ones(5)}, "weights has 5 values"),
    ({"weights": np.r_[np.ones(1599), 0.0]}, r"weights\[1599\].*not positive"),
    ({"start": [1, 2, 3]}, "start has 3 values"),
    ({"start": {"K": 1, "a1": 1, "a2": 1}}, "start is missing d"),
    ({"start": [1, -2, 3, 0]}, r"start\.a1"),
    ({"start": "abc"}, "start must be"),
    ({"max_nfev": 0}, "max_nfev"),
])
def test_bad_fit_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        fit_empirical(synthetic_frf(), **kwargs)


def test_fit_rejects_non_frfdata_and_zero_response():
    with pytest.raises(ValueError, match="FRFData.from_re_im"):
        fit_empirical(np.ones(10))
    with pytest.raises(ValueError, match="zero at every frequency"):
        fit_empirical(FRFData(F, np.zeros(4)))


@pytest.mark.parametrize("kwargs, match", [
    ({"noise": -0.1}, "noise"),
    ({"outliers": 0.7}, "outliers"),
    ({"tube": "paper"}, "tube must be"),
    ({"freq_hz": [10.0, 5.0]}, "sort the rows"),
])
def test_synthetic_frf_rejects_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        synthetic_frf(**kwargs)


def test_synthetic_frf_rejects_a_batch():
    batch = model.PAPER_TUBE.perturbed(gain_factor=np.array([1.0, 1.1]))
    with pytest.raises(ValueError, match="batch of 2"):
        synthetic_frf(batch)


def test_all_losses_run(noisy):
    for loss in LOSSES:
        r = fit_empirical(noisy, loss=loss)
        assert r.converged and r.loss == loss
        assert np.all(np.abs(params(r) - TABLE1_VEC) < 5 * errors(r))


def test_full_fit_from_user_starts_agrees():
    tube = model.Tube(model.PAPER_PHYSICAL, piston_pole=20.0)
    data = synthetic_frf(tube, noise=0.01, seed=9)
    default = fit_full(data)
    five = fit_full(data, start=np.append(1.1 * TABLE1_VEC, 5.0))
    pole = fit_full(data, piston_pole_start=80.0)
    for r in (five, pole):
        assert r.converged
        np.testing.assert_allclose(list(r.params.values()), list(default.params.values()), rtol=1e-6)
    assert five.start == "user" and default.start.startswith("eq. (4) fit")


@pytest.mark.parametrize("scale, fragment", [(1e150, r"outside 1e-100\.\.1e\+100"), (1e-150, r"outside 1e-100\.\.1e\+100")])
def test_extreme_magnitudes_are_one_error_naming_the_response(scale, fragment, capfd):
    good = synthetic_frf(model.PAPER_TUBE, frequency_grid(n_points=200))
    data = FRFData(good.freq_hz, good.response * scale)
    with pytest.raises(FRFDataError, match=fragment) as info:
        fit_empirical(data)
    assert info.value.field == "response" and info.value.index == 0
    assert "LAPACK" not in capfd.readouterr().err


def test_a_constant_response_is_not_identified_as_a_tube():
    f = frequency_grid(n_points=200)
    with pytest.raises(FRFDataError, match="same value .* at every frequency"):
        fit_empirical(FRFData(f, np.full(f.size, 0.3 + 0.0j)))


def test_an_overdamped_response_warns_that_it_has_no_resonant_peak():
    f = frequency_grid(n_points=300)
    s = 2j * np.pi * f
    data = FRFData(f, 1e6 / (s * s + 2 * 3.0 * 3000.0 * s + 3000.0**2) - 0.01)
    res = fit_empirical(data)
    assert res.damping_ratio == pytest.approx(3.0, rel=1e-6)
    assert any("no resonant peak" in w for w in res.warnings)


def test_fit_accepts_a_python_control_frd():
    f = frequency_grid(n_points=300)
    G = model.tube_tf(model.PAPER_TUBE).to_control()[0, 0]
    frd = control.frd(G, 2 * np.pi * f)
    data = FRFData.from_control(frd)
    np.testing.assert_allclose(data.freq_hz, f, rtol=1e-15)
    np.testing.assert_allclose(data.response, G(2j * np.pi * f), rtol=1e-12)
    res = fit_empirical(frd)
    for name, ref in TABLE1.items():
        assert res.params[name] == pytest.approx(ref, rel=1e-8)
    with pytest.raises(FRFDataError, match="control.FrequencyResponseData"):
        FRFData.from_control([1, 2])
