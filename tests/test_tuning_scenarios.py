"""Scenario sets for robust tuning: a full deterministic grid, vertices included."""

import itertools
import json

import numpy as np
import pytest

from pmbc import model
from pmbc.model import ConfigError
from pmbc.tuning import DEFAULT_BOX, ScenarioBox, scenario_box


def test_default_box_is_the_drift_of_the_sweeps():
    assert DEFAULT_BOX.resonance_factor == (0.95, 1.05)
    assert DEFAULT_BOX.gain_factor == (0.8, 1.2)
    assert DEFAULT_BOX.piston_pole == (1.0, 100.0)


def test_grid_has_every_combination_and_every_vertex():
    sc = scenario_box(model.PAPER_TUBE, points_per_axis=4)
    assert sc.size == 64 and sc.tubes.batch_size == 64
    combos = set(zip(np.round(sc.resonance_factor, 12), np.round(sc.gain_factor, 12), np.round(sc.piston_pole, 9)))
    assert len(combos) == 64
    for v in itertools.product((0.95, 1.05), (0.8, 1.2), (1.0, 100.0)):
        assert tuple(np.round(v, 9)) in {(round(a, 9), round(b, 9), round(c, 9)) for a, b, c in combos}
    assert np.allclose(np.unique(sc.piston_pole), np.geomspace(1, 100, 4))  # log-spaced


def test_tubes_are_the_model_perturbations():
    sc = scenario_box(model.PAPER_TUBE, points_per_axis=2)
    i = int(np.argmax(sc.resonance_factor * 10 + sc.gain_factor))
    ref = model.PAPER_TUBE.perturbed(resonance_factor=sc.resonance_factor[i], gain_factor=sc.gain_factor[i],
                                     piston_pole=sc.piston_pole[i])
    got = sc.tubes.sample(i)
    assert got.params.k == pytest.approx(ref.params.k) and got.params.m == pytest.approx(ref.params.m)
    assert got.resonance_rad_s == pytest.approx(1.05 * model.PAPER_TUBE.resonance_rad_s)
    assert got.piston_pole == pytest.approx(ref.piston_pole)


def test_without_piston_pole_the_scenarios_keep_eq4_and_are_deterministic():
    a = scenario_box(model.PAPER_TUBE, piston_pole=None, points_per_axis=3)
    b = scenario_box(model.PAPER_TUBE, piston_pole=None, points_per_axis=3)
    assert a.size == 9 and a.tubes.piston_pole is None
    np.testing.assert_array_equal(a.tubes.params.k, b.tubes.params.k)
    json.dumps(a.to_dict(), allow_nan=False)


def test_a_range_with_equal_ends_is_one_point():
    sc = scenario_box(model.PAPER_TUBE, resonance_factor=(1.0, 1.0), piston_pole=None, points_per_axis=3)
    assert sc.size == 3


@pytest.mark.parametrize("kwargs, field", [
    ({"resonance_factor": (1.05, 0.95)}, "resonance_factor"),
    ({"gain_factor": (0.0, 1.0)}, "gain_factor"),
    ({"piston_pole": (10.0,)}, "piston_pole"),
    ({"points_per_axis": 1}, "points_per_axis"),
])
def test_bad_box_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        ScenarioBox(**kwargs)


def test_build_needs_a_single_nominal_tube():
    with pytest.raises(ValueError, match="single"):
        DEFAULT_BOX.build(scenario_box(model.PAPER_TUBE).tubes)


def test_from_dict_reads_a_toml_table():
    box = ScenarioBox.from_dict({"gain_factor": [0.9, 1.1], "piston_pole": False, "points_per_axis": 2})
    assert box.gain_factor == (0.9, 1.1) and box.piston_pole is None
    with pytest.raises(ConfigError, match="did you mean 'gain_factor'"):
        ScenarioBox.from_dict({"gain_factr": [0.9, 1.1]})
    with pytest.raises(ConfigError, match="points_per_axis"):
        ScenarioBox.from_dict({"points_per_axis": 0})
