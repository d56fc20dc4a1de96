"""robustness.uncertainty: distributions, samplers, per-chunk seeding and the [uncertainty] table.

References: scipy.stats' own distributions for every quantile function
(rtol 1e-12), the defining properties of a Latin hypercube (one point per
stratum and dimension) and of a Sobol net (balanced dyadic intervals), and
numpy's SeedSequence.spawn for the chunk seeds.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from pmbc import robustness as rb
from pmbc.model import ConfigError
from pmbc.robustness.uncertainty import chunk_bounds, distribution_from_dict, n_chunks

U = np.linspace(0.0, 1.0, 101)[1:-1]


@pytest.mark.parametrize("dist, ref", [
    (rb.Uniform(0.8, 1.2), stats.uniform(0.8, 0.4)),
    (rb.LogUniform(1.0, 100.0), stats.loguniform(1.0, 100.0)),
    (rb.Normal(1.0, 0.05), stats.norm(1.0, 0.05)),
    (rb.TruncatedNormal(1.0, 0.1, 0.9, 1.3), stats.truncnorm(-1.0, 3.0, loc=1.0, scale=0.1)),
    (rb.LogNormal(2.0, 0.3), stats.lognorm(0.3, scale=2.0)),
])
def test_quantile_functions_match_scipy_stats(dist, ref):
    np.testing.assert_allclose(dist.ppf(U), ref.ppf(U), rtol=1e-12)


def test_defaults_are_the_issue_drift():
    unc = rb.DEFAULT_UNCERTAINTY
    assert unc.resonance_factor == rb.Uniform(0.95, 1.05)
    assert unc.gain_factor == rb.Uniform(0.8, 1.2)
    assert unc.damping_factor == rb.LogUniform(0.5, 2.0)
    assert unc.piston_pole == rb.LogUniform(1.0, 100.0)
    assert unc.feedthrough_factor.is_fixed
    assert unc.random_parameters == ("resonance_factor", "gain_factor", "damping_factor", "piston_pole")


@pytest.mark.parametrize("sampler", rb.SAMPLERS)
def test_samples_stay_in_the_support(sampler):
    p = rb.DEFAULT_UNCERTAINTY.sample_chunk(1, 5000, 1024, seed=3, sampler=sampler)
    assert len(p) == 1024
    np.testing.assert_array_equal(p.sample, np.arange(1024, 2048))
    assert np.all((p.resonance_factor >= 0.95) & (p.resonance_factor <= 1.05))
    assert np.all((p.gain_factor >= 0.8) & (p.gain_factor <= 1.2))
    assert np.all((p.damping_factor >= 0.5) & (p.damping_factor <= 2.0))
    assert np.all((p.piston_pole >= 1.0) & (p.piston_pole <= 100.0))
    assert np.all(p.feedthrough_factor == 1.0)


def test_chunk_seed_is_the_spawned_child():
    kids = np.random.SeedSequence(42).spawn(5)
    for i, kid in enumerate(kids):
        a = np.random.default_rng(kid).random(4)
        b = np.random.default_rng(rb.chunk_seed(42, i)).random(4)
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("sampler", rb.SAMPLERS)
def test_a_chunk_depends_only_on_seed_size_and_index(sampler):
    unc = rb.DEFAULT_UNCERTAINTY
    a = unc.sample_chunk(3, 10_000, 256, seed=9, sampler=sampler)
    for _ in range(2):
        unc.sample_chunk(0, 10_000, 256, seed=9, sampler=sampler)  # other chunks drawn in between
    b = unc.sample_chunk(3, 10_000, 256, seed=9, sampler=sampler)
    for name in rb.PARAMETERS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    c = unc.sample_chunk(3, 10_000, 256, seed=10, sampler=sampler)
    assert not np.array_equal(a.gain_factor, c.gain_factor)


def test_lhs_chunk_has_one_point_per_stratum():
    unc = rb.Uncertainty(damping_factor=rb.Uniform(0.5, 2.0), piston_pole=rb.Uniform(1.0, 100.0))
    n = 64
    p = unc.sample_chunk(0, n, n, seed=1, sampler="lhs")
    for name, (lo, hi) in [("resonance_factor", (0.95, 1.05)), ("gain_factor", (0.8, 1.2)),
                           ("damping_factor", (0.5, 2.0)), ("piston_pole", (1.0, 100.0))]:
        strata = np.floor((getattr(p, name) - lo) / (hi - lo) * n).astype(int)
        np.testing.assert_array_equal(np.sort(strata), np.arange(n))


def test_sobol_chunk_is_a_balanced_net():
    unc = rb.Uncertainty(damping_factor=rb.Uniform(0.5, 2.0), piston_pole=None)
    n = 256
    p = unc.sample_chunk(0, n, n, seed=2, sampler="sobol")
    for name, (lo, hi) in [("resonance_factor", (0.95, 1.05)), ("gain_factor", (0.8, 1.2))]:
        u = (getattr(p, name) - lo) / (hi - lo)
        counts = np.bincount(np.floor(u * 16).astype(int), minlength=16)
        np.testing.assert_array_equal(counts, np.full(16, n // 16))


def test_absent_piston_pole_is_nan_and_fixed_values_repeat():
    unc = rb.Uncertainty(piston_pole=None, feedthrough_factor=rb.Fixed(1.5))
    p = unc.sample(10, seed=0)
    assert np.all(np.isnan(p.piston_pole))
    assert np.all(p.feedthrough_factor == 1.5)
    assert unc.random_parameters == ("resonance_factor", "gain_factor", "damping_factor")


@settings(max_examples=30, deadline=None)
@given(samples=st.integers(1, 5000), size=st.integers(1, 700))
def test_chunks_partition_the_samples(samples, size):
    seen = []
    for i in range(n_chunks(samples, size)):
        a, b = chunk_bounds(i, samples, size)
        assert 0 < b - a <= size
        seen.extend(range(a, b))
    assert seen == list(range(samples))


def test_from_dict_round_trip_and_shorthands():
    unc = rb.Uncertainty.from_dict({
        "gain_factor": {"distribution": "normal", "mean": 1.0, "std": 0.05},
        "damping_factor": 1.0,
        "piston_pole": "none",
        "resonance_factor": {"distribution": "truncnormal", "mean": 1, "std": 0.02, "low": 0.95, "high": 1.05},
    })
    assert unc.gain_factor == rb.Normal(1.0, 0.05)
    assert unc.damping_factor == rb.Fixed(1.0)
    assert unc.piston_pole is None
    again = rb.Uncertainty.from_dict({k: v for k, v in unc.to_dict().items() if v is not None} | {"piston_pole": "none"})
    assert again == unc
    assert rb.Uncertainty.from_dict(None) == rb.DEFAULT_UNCERTAINTY


@pytest.mark.parametrize("table, fragment", [
    ({"gain_factr": {"distribution": "uniform", "low": 0.8, "high": 1.2}}, "did you mean 'gain_factor'"),
    ({"gain_factor": {"distribution": "uniform", "low": 1.2, "high": 0.8}}, "inverted"),
    ({"gain_factor": {"distribution": "loguniform", "low": 2.0, "high": 2.0}}, "inverted or equal"),
    ({"gain_factor": {"distribution": "normal", "mean": 1.0, "std": -0.1}}, "std = -0.1"),
    ({"damping_factor": {"distribution": "lognormal", "median": 1.0, "sigma": 0.0}}, "sigma = 0.0"),
    ({"gain_factor": {"distribution": "uniform", "low": -1.0, "high": 1.2}}, "low = -1.0"),
    ({"gain_factor": {"distribution": "uniform", "low": 0.8}}, "missing 'high'"),
    ({"gain_factor": {"distribution": "unifrom", "low": 0.8, "high": 1.2}}, "did you mean 'uniform'"),
    ({"gain_factor": {"low": 0.8, "high": 1.2}}, "needs a 'distribution'"),
    ({"gain_factor": {"distribution": "uniform", "low": 0.8, "high": 1.2, "hgih": 3}}, "uncertainty.gain_factor.hgih"),
    ({"gain_factor": "none"}, "only piston_pole"),
    ({"gain_factor": "wide"}, "is not allowed"),
    ({"gain_factor": {"distribution": "uniform", "low": "a", "high": 1.2}}, "uncertainty.gain_factor.low"),
    ({"piston_pole": {"distribution": "fixed", "value": float("nan")}}, "nan"),
])
def test_bad_uncertainty_tables_give_one_clear_error(table, fragment):
    with pytest.raises(ConfigError) as err:
        rb.Uncertainty.from_dict(table)
    msg = str(err.value)
    assert fragment in msg
    assert "\n" not in msg


def test_distribution_from_dict_none_table():
    assert distribution_from_dict("uncertainty.piston_pole", {"distribution": "none"}) is None


@pytest.mark.parametrize("kw, fragment", [
    ({"resonance_factor": [1.0, 1.0], "gain_factor": [1.0], "damping_factor": [1.0, 1.0],
      "piston_pole": [1.0, 1.0]}, "same length"),
    ({"resonance_factor": [np.inf], "gain_factor": [1.0], "damping_factor": [1.0], "piston_pole": [1.0]},
     "resonance_factor[0] = inf is not allowed"),
    ({"resonance_factor": [1.0, 1.0], "gain_factor": [1.0, np.nan], "damping_factor": [1.0, 1.0],
      "piston_pole": [1.0, 1.0]}, "gain_factor[1] = nan is not allowed; it must be finite"),  # not np.float64(nan)
    ({"resonance_factor": [1.0], "gain_factor": [1.0], "damping_factor": [1.0], "piston_pole": [np.inf]},
     "piston_pole[0] = inf"),
    ({"resonance_factor": [1.0], "gain_factor": [1.0], "damping_factor": [1.0], "piston_pole": [1.0],
      "sample": [-2]}, "sample[0] = -2 is not allowed; it must be >= 0"),
    ({"resonance_factor": [1.0, 1.0], "gain_factor": [1.0, 1.0], "damping_factor": [1.0, 1.0],
      "piston_pole": [1.0, 1.0], "sample": [3, 3]}, "unique"),
])
def test_bad_explicit_perturbations(kw, fragment):
    with pytest.raises(ValueError) as err:
        rb.Perturbations(**kw)
    assert fragment in str(err.value)


# --------------------------------------------------------------------------
# ergonomics (issue 10)
# --------------------------------------------------------------------------

from scipy import stats as _stats  # noqa: E402

from pmbc import model as _model  # noqa: E402
from pmbc.robustness import uncertainty as _unc  # noqa: E402


def test_only_varies_the_named_parameter_and_keeps_the_rest_nominal():
    u = _unc.Uncertainty.only(resonance_factor=_unc.Uniform(0.95, 1.05))
    assert u.random_parameters == ("resonance_factor",)
    p = u.sample(64, seed=1)
    np.testing.assert_array_equal(p.gain_factor, 1.0)
    np.testing.assert_array_equal(p.damping_factor, 1.0)
    assert np.isnan(p.piston_pole).all()
    assert ((p.resonance_factor >= 0.95) & (p.resonance_factor <= 1.05)).all()
    with pytest.raises(Exception, match="resonance_factr"):
        _unc.Uncertainty.only(resonance_factr=1.1)


@pytest.mark.parametrize("frozen, expected", [
    (_stats.uniform(0.9, 0.2), _unc.Uniform(0.9, 1.1)),
    (_stats.loguniform(0.5, 2.0), _unc.LogUniform(0.5, 2.0)),
    (_stats.norm(1.0, 0.02), _unc.Normal(1.0, 0.02)),
    (_stats.truncnorm(-2.0, 2.0, loc=1.0, scale=0.05), _unc.TruncatedNormal(1.0, 0.05, 0.9, 1.1)),
    (_stats.lognorm(0.1, scale=1.2), _unc.LogNormal(1.2, 0.1)),
])
def test_frozen_scipy_distributions_convert_with_the_same_quantiles_and_toml(frozen, expected):
    u = _unc.Uncertainty(gain_factor=frozen)
    got = u.gain_factor
    assert got.to_dict() == pytest.approx(expected.to_dict())
    q = np.array([0.01, 0.3, 0.5, 0.9, 0.99])
    np.testing.assert_allclose(got.ppf(q), frozen.ppf(q), rtol=1e-10)  # reference: scipy itself
    assert _unc.Uncertainty.from_dict(u.to_dict()).gain_factor == got


def test_a_scipy_distribution_without_toml_form_is_a_clear_error():
    with pytest.raises(ValueError, match="scipy.stats.gamma.*no TOML form.*stats.uniform"):
        _unc.Uncertainty(gain_factor=_stats.gamma(2.0))


def test_columns_feed_tube_perturbed_with_an_absent_piston_pole():
    p = _unc.Uncertainty(piston_pole=None).sample(8, seed=2)
    batch = _model.PAPER_TUBE.perturbed(**p.columns())
    assert batch.batch_size == 8 and batch.piston_pole is None
    ref = _model.PAPER_TUBE.perturbed(resonance_factor=p.resonance_factor[3], gain_factor=p.gain_factor[3],
                                     damping_factor=p.damping_factor[3], piston_pole=None)
    assert batch.sample(3).empirical.a2 == pytest.approx(ref.empirical.a2, rel=1e-15)
    with_pole = _unc.Uncertainty().sample(8, seed=2)
    assert _model.PAPER_TUBE.perturbed(**with_pole.columns()).piston_pole.shape == (8,)
    mixed = _unc.Perturbations(np.ones(2), np.ones(2), np.ones(2), np.array([np.nan, 5.0]))
    with pytest.raises(ValueError, match="1 of 2 samples have no piston pole"):
        mixed.columns()
