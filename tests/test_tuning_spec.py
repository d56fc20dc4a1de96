"""TuningSpec: validation naming the field, the [tuning] TOML table, the solver's grids."""

import json

import numpy as np
import pytest

from pmbc.model import ConfigError
from pmbc.tuning.spec import BAND, TuningSpec, check_range, dense_grid, solver_grid


def test_defaults_are_valid_and_json_safe():
    spec = TuningSpec()
    assert spec.feedback_sign == 1 and spec.objective == "damping_db"
    json.dumps(spec.to_dict(), allow_nan=False)
    assert spec.to_dict()["max_controller_effort"] is None


@pytest.mark.parametrize("field, value", [
    ("g_bounds", (2.0, 1.0)),                 # inverted
    ("r_c_over_r_bounds", (5.0, 5.0)),        # empty
    ("alpha_bounds", (-1.0, 10.0)),           # not positive
    ("alpha_bounds", (1.0,)),                 # not a pair
    ("min_modulus_margin", -0.1),             # negative margin
    ("min_modulus_margin", 1.0),              # no loop reaches it (|S| -> 1 at high frequency)
    ("min_gain_margin_db", -3.0),
    ("min_phase_margin_deg", -1.0),
    ("min_phase_margin_deg", 180.0),
    ("min_decay_rate", -1.0),
    ("min_decay_rate", float("nan")),
    ("max_controller_effort", 0.0),
    ("max_hf_gain", -1.0),
    ("hf_factor", 0.5),
    ("grid_points", 1),                       # empty grid
    ("grid_points", 2.5),
    ("band_points", -1),
    ("dense_factor", 1),
    ("n_starts", 0),
    ("seed", -1),
    ("objective", "damping"),
    ("feedback_sign", 0),
    ("c_t", 0.0),
    ("objective_tol_db", 0.0),
])
def test_bad_spec_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        TuningSpec(**{field: value})


def test_empty_frequency_range_names_the_field():
    with pytest.raises(ValueError, match="grid_min"):
        TuningSpec(grid_min=10.0, grid_max=1.0)


def test_from_dict_reads_a_toml_table():
    spec = TuningSpec.from_dict({"min_modulus_margin": 0.6, "g_bounds": [0.5, 8], "n_starts": 3,
                                 "max_hf_gain": float("inf")})
    assert spec.min_modulus_margin == 0.6 and spec.g_bounds == (0.5, 8.0) and spec.n_starts == 3
    assert spec.max_hf_gain is None


def test_from_dict_unknown_key_suggests_the_right_one():
    with pytest.raises(ConfigError, match="did you mean 'min_modulus_margin'") as exc:
        TuningSpec.from_dict({"min_modulus_margn": 0.5})
    assert exc.value.key == "tuning.min_modulus_margn"


@pytest.mark.parametrize("key, value", [("n_starts", "four"), ("g_bounds", [1.0, "x"]), ("objective", 3),
                                        ("feedback_sign", True), ("min_phase_margin_deg", 200)])
def test_from_dict_wrong_type_or_range_names_the_key(key, value):
    with pytest.raises(ConfigError, match=key) as exc:
        TuningSpec.from_dict({key: value})
    assert exc.value.key == f"tuning.{key}"


def test_replace_validates_again():
    assert TuningSpec().replace(n_starts=7).n_starts == 7
    with pytest.raises(ValueError, match="n_starts"):
        TuningSpec().replace(n_starts=0)


def test_grids_include_dc_and_the_band_and_the_dense_one_is_ten_times_denser():
    spec = TuningSpec(grid_points=20, band_points=30)
    z, zd = solver_grid(spec), dense_grid(spec)
    assert z[0] == 0.0 and zd[0] == 0.0
    assert np.all(np.diff(z) > 0) and z[-1] == pytest.approx(spec.grid_max)
    assert np.any(np.isclose(z, BAND[0])) and np.any(np.isclose(z, BAND[1]))
    assert zd.size >= 10 * (z.size - 1)


def test_log_bounds_and_gain_margin_ratio():
    spec = TuningSpec(g_bounds=(1.0, np.e), min_gain_margin_db=20.0)
    lo, hi = spec.log_bounds
    assert lo[0] == 0.0 and hi[0] == pytest.approx(1.0)
    assert spec.min_gain_margin == pytest.approx(10.0)


def test_check_range_allows_a_point_when_not_strict():
    assert check_range("r", (1.0, 1.0), strict=False) == (1.0, 1.0)
    with pytest.raises(ValueError, match="r = "):
        check_range("r", (1.0, 1.0))
