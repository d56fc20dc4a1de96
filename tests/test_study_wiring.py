"""The study's wiring of robust shaping (issue 12) and the tracking loop (issue 13), without running a study.

References: the objects themselves round-tripped through the study's JSON
files (a design read back must equal the design written), the shaping
result's own signal, the TOML tables written by ``--show-defaults``
read back to the same configuration, and python-control's poles of the
two-loop block diagram (``tests/test_robustness_certify.py``).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from pmbc import model
from pmbc.model import ConfigError
from pmbc.reports.config import StudyConfig, defaults_toml, load_config
from pmbc.reports.shaping import feedforward_from_document, shaping_document
from pmbc.reports.study import certified_margin, config_hash, designs_from, tracking_design_from
from pmbc.tuning.shaping import ShapingSpec

TD = model.TrackingDesign(model.Design(g=4.7, r_c_over_r=150.0, alpha=3356.0),
                          model.OuterLoop("pi", k_i=700.0, k_p=0.05, rolloff_rad_s=3e4), -1)


def _doc():
    entry = {**TD.to_dict(), "loops": {"inner": {"stable": True}, "outer": {"stable": True}}, "worst_case": {}}
    return json.loads(json.dumps({"designs": {"paper": {**model.PAPER_DESIGN.to_dict()}, "tracking": entry}}))


def test_designs_from_returns_only_pmbc_designs():
    out = designs_from(_doc())
    assert list(out) == ["paper"] and isinstance(out["paper"], model.Design)


def test_tracking_design_reads_back_from_tuning_json():
    assert tracking_design_from(_doc()) == TD
    failed = {"designs": {"tracking": {"structure": "tracking", "g": None, "verified": False, "error": "x"}}}
    assert tracking_design_from(failed) is None
    assert tracking_design_from({"designs": {}}) is None


def test_the_swept_signal_is_the_documented_robust_design():
    result, doc = shaping_document(model.PAPER_TUBE, model.PAPER_SCAN, ShapingSpec(), n_train=20, n_fresh=20)
    ff = feedforward_from_document(json.loads(json.dumps(doc)))
    np.testing.assert_array_equal(ff.coefficients, result.signal.coefficients)
    assert ff.scan == model.PAPER_SCAN
    doc["harmonics"] = doc["harmonics"][:-1]
    with pytest.raises(ValueError, match="orders"):
        feedforward_from_document(doc)


def test_default_study_shapes_and_tracks_and_documents_both_tables(tmp_path):
    cfg = StudyConfig()
    assert cfg.shaping.enabled and cfg.tracking.enabled
    text = defaults_toml()
    assert "\n[shaping]\n" in text and "\n[tracking]\n" in text and "pareto_points = 0" in text
    f = tmp_path / "defaults.toml"
    f.write_text(text)
    assert config_hash(load_config(f)) == config_hash(cfg)


@pytest.mark.parametrize("table, change", [
    ("shaping", "train = 201"), ("shaping", "objective = \"mean\""), ("shaping", "max_charge = 6e-6"),
    ("shaping", "source = \"both\""), ("shaping", "enabled = false"), ("tracking", "objective = \"weighted\""),
    ("tracking", "pareto_points = 4"), ("tracking", "enabled = false"),
])
def test_the_new_tables_enter_the_study_hash(tmp_path, table, change):
    f = tmp_path / "s.toml"
    f.write_text(f"[{table}]\n{change}\n")
    assert config_hash(load_config(f)) != config_hash(StudyConfig())


@pytest.mark.parametrize("text, fragment", [
    ("[shaping]\ntrian = 3\n", "trian"),
    ("[shaping]\nsource = \"grid\"\n", "source"),
    ("[shaping]\nobjective = \"best\"\n", "objective"),
    ("[tracking]\npareto_points = 1\n", "pareto_points"),
    ("[tracking]\nobjective = \"damping\"\n", "max_rms_error"),
    ("[designs]\n[[designs.custom]]\nname = \"tracking\"\ng = 1\nr_c_over_r = 40\nalpha = 10\n", "taken"),
])
def test_bad_tables_give_one_clear_line(tmp_path, text, fragment):
    f = tmp_path / "s.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(f)
    assert fragment in str(err.value) and "\n" not in str(err.value)


#: the default drift box widened 1.5 times about its nominal point (the piston pole's is 10 rad/s, the
#: geometric centre of 1-100); the study's tracking design goes unstable on it below the scaling 2
#: up to which the study certifies, its damping loop alone does not
WIDE_BOX = """
[uncertainty]
resonance_factor = { distribution = "uniform", low = 0.925, high = 1.075 }
gain_factor = { distribution = "uniform", low = 0.7, high = 1.3 }
damping_factor = { distribution = "loguniform", low = 0.35355339, high = 2.82842712 }
piston_pole = { distribution = "loguniform", low = 0.31622777, high = 316.22777 }
"""


def test_the_study_certifies_a_tracking_sweep_with_both_loops_closed(tmp_path):
    from tests.test_robustness_certify import TRACKING, _closed_loop_poles, _two_loop_poles

    f = tmp_path / "study.toml"
    f.write_text(WIDE_BOX)
    cfg = load_config(f)
    sm = certified_margin(cfg, model.PAPER_TUBE, TRACKING.inner, TRACKING)
    assert sm["status"] == "converged" and 0 < sm["lower"] <= sm["upper"] < 2
    assert np.max(_two_loop_poles(sm["destabilising"]).real) > 0  # unstable with both loops closed
    assert np.max(_closed_loop_poles(sm["destabilising"], TRACKING.inner).real) < 0  # not by the damping loop
    inner = certified_margin(cfg, model.PAPER_TUBE, TRACKING.inner)
    assert inner["status"] == "certified_to_extent" and inner["lower"] == 2.0


def test_a_directory_that_is_not_a_study_is_refused_untouched(tmp_path):
    from pmbc.reports.documents import StudyError
    from pmbc.reports.study import run_study

    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / "study.json.tmp-99").write_text("")  # a temporary of an interrupted run is a run's own, not the user's
    with pytest.raises(StudyError, match=r"not a pmbc study directory \(it holds 'notes.txt' and no study.json\)"):
        run_study(StudyConfig(out=str(out)), progress=None)
    assert sorted(p.name for p in out.iterdir()) == [".pmbc-lock", "notes.txt", "study.json.tmp-99"]
    assert (out / "notes.txt").read_text() == "mine"
