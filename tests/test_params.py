"""Tables 1 and 2 of the paper and the perturbation conventions.

Reference: Table 1 (eq. 4 fit) and Table 2 (physical parameters), printed to
4-5 significant figures; we require 4 significant figures (relative 5e-4).
"""

import math

import numpy as np
import pytest

from pmbc import model

from pmbc.model import PAPER_EMPIRICAL, PAPER_PHYSICAL, PAPER_TUBE, EmpiricalFit, PhysicalParams, Tube

TABLE2 = {"k0": 0.051666, "k": 0.081520, "m": 2.7959e-9, "r": 1.292e-7}  # printed, Table 2
SIG4 = 5e-4  # half a unit in the 4th significant figure, relative


@pytest.mark.parametrize("name", sorted(TABLE2))
def test_table2_from_table1_to_4_significant_figures(name):
    assert getattr(PAPER_PHYSICAL, name) == pytest.approx(TABLE2[name], rel=SIG4)


def test_resonance_is_859_hz_and_lightly_damped():
    # section 1 of the design notes: "a lightly damped 859 Hz bending mode"
    assert PAPER_EMPIRICAL.resonance_hz == pytest.approx(859.0, abs=0.5)
    assert 0 < PAPER_EMPIRICAL.damping_ratio < 0.01


def test_round_trip_empirical_physical():
    back = PAPER_PHYSICAL.to_empirical()
    for name in ("K", "a1", "a2", "d"):
        assert getattr(back, name) == pytest.approx(getattr(PAPER_EMPIRICAL, name), rel=1e-14)


def test_batched_round_trip():
    rng = np.random.default_rng(0)
    fit = EmpiricalFit(K=rng.uniform(1e6, 3e6, 50), a1=rng.uniform(10, 90, 50),
                       a2=rng.uniform(2e7, 4e7, 50), d=rng.uniform(0.0, 0.03, 50))
    back = fit.to_physical().to_empirical()
    np.testing.assert_allclose(back.K, fit.K, rtol=1e-13)
    np.testing.assert_allclose(back.d, fit.d, rtol=1e-12, atol=1e-16)


def test_perturbation_conventions():
    lam, gam, dam = 1.05, 0.8, 2.0
    t = PAPER_TUBE.perturbed(resonance_factor=lam, gain_factor=gam, damping_factor=dam)
    e, e0 = t.empirical, PAPER_EMPIRICAL
    assert e.a2 == pytest.approx(lam**2 * e0.a2)
    assert e.a1 == pytest.approx(dam * lam * e0.a1)
    assert e.K == pytest.approx(gam * lam**2 * e0.K)
    assert e.d == pytest.approx(gam * e0.d)
    # constant damping ratio under lambda alone, constant static bending stiffness k = K/a2
    t2 = PAPER_TUBE.perturbed(resonance_factor=lam)
    assert t2.empirical.damping_ratio == pytest.approx(e0.damping_ratio)
    assert t2.params.k == pytest.approx(PAPER_PHYSICAL.k)
    # the gain factor scales both outputs
    assert t.displacement_gain == pytest.approx(gam)


def test_perturbed_batch_and_sample():
    lam = np.linspace(0.95, 1.05, 7)
    t = PAPER_TUBE.perturbed(resonance_factor=lam, piston_pole=10.0)
    assert t.batch_size == 7
    s = t.sample(3)
    assert s.batch_size is None
    assert s.resonance_rad_s == pytest.approx(lam[3] * math.sqrt(PAPER_EMPIRICAL.a2))
    assert s.piston_pole == 10.0


BAD_FIT = [
    ("K", 0.0), ("K", -1.0), ("K", float("nan")), ("a1", float("inf")), ("a1", 0.0),
    ("a2", -2.0), ("d", float("nan")), ("d", 1.0),  # d >= K/a2 makes k0 <= 0
]


@pytest.mark.parametrize("field,value", BAD_FIT)
def test_bad_empirical_fit_names_the_field(field, value):
    kw = PAPER_EMPIRICAL.to_dict()
    kw[field] = value
    with pytest.raises(ValueError, match=rf"\b{field}\b"):
        EmpiricalFit(**kw)


@pytest.mark.parametrize("field", ["k", "k0", "m", "r"])
@pytest.mark.parametrize("value", [0.0, -1e-3, float("nan"), float("inf")])
def test_bad_physical_params_name_the_field(field, value):
    kw = PAPER_PHYSICAL.to_dict()
    kw[field] = value
    with pytest.raises(ValueError, match=rf"{field} = .* must be > 0"):
        PhysicalParams(**kw)


@pytest.mark.parametrize("kw,field", [
    ({"piston_pole": 0.0}, "piston_pole"),
    ({"piston_pole": -10.0}, "piston_pole"),
    ({"piston_pole": float("nan")}, "piston_pole"),
    ({"displacement_gain": 0.0}, "displacement_gain"),
    ({"piston_pole": np.ones((2, 2))}, "piston_pole"),
])
def test_bad_tube_fields(kw, field):
    with pytest.raises(ValueError, match=field):
        Tube(PAPER_PHYSICAL, **kw)


@pytest.mark.parametrize("kw,field", [
    ({"resonance_factor": 0.0}, "resonance_factor"),
    ({"gain_factor": -1.0}, "gain_factor"),
    ({"damping_factor": np.array([1.0, np.nan])}, r"damping_factor\[1\]"),
    ({"resonance_factor": np.ones(3), "gain_factor": np.ones(4)}, "samples"),
    ({"piston_pole": "sometimes"}, "piston_pole"),
])
def test_bad_perturbations(kw, field):
    with pytest.raises(ValueError, match=field):
        PAPER_TUBE.perturbed(**kw)


def test_boolean_is_not_a_number():
    with pytest.raises(ValueError, match="boolean"):
        Tube(PAPER_PHYSICAL, piston_pole=True)


@pytest.mark.parametrize("make, needle", [
    (lambda: model.Tube.from_empirical("x"), "fit must be an EmpiricalFit"),
    (lambda: model.Tube.from_empirical(None), "fit must be an EmpiricalFit"),
    (lambda: model.EmpiricalFit(K=1e308, a1=1.0, a2=1e-308, d=0.0), "k = K/a2 = inf"),
    (lambda: model.EmpiricalFit(K=1e-300, a1=1.0, a2=1e300, d=0.0), "not a finite positive number"),
    (lambda: model.EmpiricalFit(K=np.array([1.0, 1e308]), a1=1.0, a2=np.array([1.0, 1e-308]), d=0.0),
     "sample 1"),
])
def test_api_gaps_are_clear_value_errors(make, needle):
    with pytest.raises(ValueError, match=needle):
        make()


@pytest.mark.parametrize("num, den, needle", [
    ([], [1.0], "at least one numerator"),
    ([1.0], [], "at least one numerator"),
    ([1.0], [0.0], "identically zero"),
    ([1.0, 2.0], [0, 0.0, 0.0], "identically zero"),
])
def test_rational_refuses_empty_and_zero_denominators(num, den, needle):
    from pmbc.model.poly import Rational

    with pytest.raises(ValueError, match=needle):
        Rational(num, den)


def test_rational_accepts_leading_zeros_and_batches():
    from pmbc.model.poly import Rational

    r = Rational((1.0,), (0.0, 1.0))  # 1/1: a zero leading coefficient is no zero denominator
    assert r.at_jw(3.0) == 1.0
    b = Rational((1.0,), (np.zeros(3), np.ones(3)))
    np.testing.assert_array_equal(b.at_jw(2.0), np.ones(3))
