"""robustness.sensitivity: Sobol indices and one-at-a-time sweeps.

References: the Ishigami function (a = 7, b = 0.1; Ishigami & Homma 1990,
indices in closed form, written here) and a linear model with independent
uniform inputs (S_i = ST_i = c_i^2 / sum c^2); for the tube, facts derived
in the tests: a pure gain drift leaves shaping a gain error and no shape
error (eq. 5 inverts the nominal G_dq exactly).
"""

import math

import numpy as np
import pytest
from scipy import stats

from pmbc import robustness as rb
from pmbc.robustness.sensitivity import one_at_a_time, sobol, sobol_analysis


def _ishigami_truth(a=7.0, b=0.1):
    v1 = 0.5 * (1 + b * math.pi**4 / 5) ** 2
    v2 = a * a / 8
    v13 = b * b * math.pi**8 * (1 / 18 - 1 / 50)
    v = v1 + v2 + v13
    return np.array([v1, v2, 0.0]) / v, np.array([v1 + v13, v2, v13]) / v


def _inside(est, ci, truth, slack):
    """Truth within the interval; a degenerate interval (NaN: no variance to resample, e.g. an
    input the output ignores) must come with the exact estimate."""
    lo, hi = ci
    degenerate = np.isnan(lo) | np.isnan(hi)
    inside = (truth >= lo - slack) & (truth <= hi + slack)
    return np.all(np.where(degenerate, np.abs(est - truth) < 1e-9, inside)), (est, lo, hi, truth)


def test_ishigami_indices_are_recovered_within_their_intervals():
    u = stats.uniform(-math.pi, 2 * math.pi)
    res = sobol(lambda x: (np.sin(x[0]) + 7 * np.sin(x[1]) ** 2 + 0.1 * x[2] ** 4 * np.sin(x[0]))[None, :],
                [u, u, u], 4096, seed=0)
    first, total = _ishigami_truth()
    ok, info = _inside(res.first[0], res.first_ci[:, 0], first, 0.0)
    assert ok, info
    ok, info = _inside(res.total[0], res.total_ci[:, 0], total, 0.0)
    assert ok, info
    # and the intervals say something: narrower than 0.1
    assert np.all(res.first_ci[1] - res.first_ci[0] < 0.1)


def test_linear_model_indices_with_two_outputs():
    c = np.array([1.0, 2.0, 0.5, 0.0])
    u = stats.uniform(0, 1)
    res = sobol(lambda x: np.stack([c @ x, (c[::-1]) @ x]), [u] * 4, 2048, seed=3)
    for row, coef in enumerate((c, c[::-1])):
        want = coef**2 / np.sum(coef**2)
        np.testing.assert_allclose(res.first[row], want, atol=0.03)
        np.testing.assert_allclose(res.total[row], want, atol=0.03)
        ok, info = _inside(res.total[row], res.total_ci[:, row], want, 0.01)
        assert ok, info


def test_bad_base_sample_counts_are_refused():
    with pytest.raises(ValueError, match="power of two"):
        sobol(lambda x: x[:1], [stats.uniform()], 100)


@pytest.fixture(scope="module")
def default_sobol():
    cfg = rb.SweepConfig(methods=("shaping", "feedback_shaping"), worst_case=False)
    return sobol_analysis(cfg, rb.DEFAULT_UNCERTAINTY, 256, seed=1, n_resamples=50)


def test_default_drift_gain_dominates_shaping_absolute_error(default_sobol):
    sh = default_sobol["methods"]["shaping"]["rms_error"]
    first = {p: v["first"] for p, v in sh.items()}
    assert max(first, key=first.get) == "gain_factor"
    lo = sh["gain_factor"]["first_ci"][0]
    others = [v["total_ci"][1] for p, v in sh.items() if p != "gain_factor"]
    assert lo > max(others)  # separated by more than the sampling error


def test_default_drift_resonance_dominates_shaping_shape_error(default_sobol):
    sh = default_sobol["methods"]["shaping"]["rms_shape_error"]
    total = {p: v["total"] for p, v in sh.items()}
    assert max(total, key=total.get) == "resonance_factor"
    assert sh["resonance_factor"]["first_ci"][0] > max(v["total_ci"][1] for p, v in sh.items()
                                                        if p not in ("resonance_factor", "damping_factor"))
    # the gain cannot change a shape: its total index is zero within the sampling error
    assert abs(sh["gain_factor"]["total"]) < 0.02
    assert "unstable" not in default_sobol["methods"]["shaping"]  # an open loop is never unstable
    assert set(default_sobol["methods"]["feedback_shaping"]) >= {"rms_error", "rms_shape_error", "unstable"}


def test_one_at_a_time_gain_alone_is_a_pure_gain_error_for_shaping():
    cfg = rb.SweepConfig(methods=("shaping", "feedback_shaping"), worst_case=False)
    oat = one_at_a_time(cfg, rb.DEFAULT_UNCERTAINTY, n_points=9)
    assert set(oat) == set(rb.DEFAULT_UNCERTAINTY.random_parameters)
    g = oat["gain_factor"]
    gam = np.array(g["values"])
    np.testing.assert_allclose(gam, 0.8 + 0.4 * (np.arange(9) + 0.5) / 9)
    sh = g["methods"]["shaping"]
    np.testing.assert_allclose(sh["gain_error"], gam - 1, atol=1e-12)
    assert max(sh["rms_shape_error"]) < 1e-12
    # the others sit at their medians: resonance alone moves the shape error, monotonically away from 1
    r = oat["resonance_factor"]["methods"]["shaping"]["rms_shape_error"]
    assert r[0] > r[4] < r[-1] and r[4] < 1e-3
    assert oat["gain_factor"]["others"]["piston_pole"] == pytest.approx(10.0)
    # the statistics are those of the curve (unstable = inf)
    fb = g["methods"]["feedback_shaping"]
    x = np.where(np.array(fb["stable"]), np.array(fb["rms_error"], dtype=float), np.inf)
    assert fb["median"]["rms_error"] == pytest.approx(np.sort(x)[4])
    assert fb["p_unstable"] == pytest.approx(np.mean(~np.array(fb["stable"])))


def test_one_at_a_time_points_are_validated():
    with pytest.raises(ValueError, match="n_points"):
        one_at_a_time(rb.SweepConfig(methods=("shaping",)), rb.DEFAULT_UNCERTAINTY, n_points=1)


def test_one_random_parameter_keeps_the_parameter_axis():
    """Regression: scipy drops the parameter axis for d = 1; all variance is then that parameter's."""
    res = sobol(lambda x: np.vstack([3.0 * x[0], x[0] ** 2, np.exp(x[0])]), [stats.uniform(0, 1)], 256, seed=1)
    assert res.first.shape == (3, 1) and res.total.shape == (3, 1)
    np.testing.assert_allclose(res.first[:, 0], 1.0, atol=0.05)
    np.testing.assert_allclose(res.total[:, 0], 1.0, atol=0.05)
