"""``pmbc tune`` end to end: the tuning.json contract, the table, and one-line errors."""

import json

import pytest

from pmbc import model
from pmbc.reports import cmd_tune
from pmbc.reports.cli import main

SMALL = """
[tuning]
n_starts = 2
min_modulus_margin = 0.5

[scenarios]
points_per_axis = 2
"""

CONTRACT = {"g", "r_c_over_r", "alpha", "c_t", "damping_db", "stable", "gain_margin_db", "phase_margin_deg",
            "modulus_margin", "disk_margin", "verified", "solver"}


def _config(tmp_path, text):
    path = tmp_path / "tune.toml"
    path.write_text(text)
    return str(path)


@pytest.mark.slow
def test_tune_writes_the_contract_and_prints_the_table(tmp_path, capsys):
    out = tmp_path / "t"
    assert main(["tune", "--config", _config(tmp_path, SMALL), "--out", str(out), "--seed", "1"]) == 0
    data = json.loads((out / "tuning.json").read_text())
    designs = data["designs"]
    assert set(designs) == {"paper", "nominal", "robust"}
    for name, entry in designs.items():
        assert CONTRACT <= set(entry), name
        assert {"status", "iterations", "seconds"} <= set(entry["solver"])
        assert entry["stable"] is True
    assert designs["paper"]["g"] == 1.6 and designs["paper"]["verified"] is False
    # the resonant-peak reduction (issue 11; tests/test_damping.py holds it against a dense grid)
    # and the all-frequency figure the tuner maximises, which the paper design puts at DC
    assert designs["paper"]["damping_db"] == pytest.approx(25.29, abs=0.01)
    assert designs["paper"]["peak_gain_change_db"] == pytest.approx(23.47, abs=0.01)
    assert designs["nominal"]["verified"] and designs["robust"]["verified"]
    assert designs["nominal"]["damping_db"] > designs["paper"]["damping_db"] + 10
    robust = designs["robust"]
    assert robust["scenarios"]["n_tubes"] == 8 and robust["worst_case"]["meets_spec"]
    assert robust["objective_worst_case"] == pytest.approx(robust["worst_case"]["peak_gain_change_db"])
    assert robust["worst_case"]["damping_db"] >= robust["worst_case"]["peak_gain_change_db"] - 1e-9
    assert data["spec"]["n_starts"] == 2 and data["spec"]["seed"] == 1 and data["feedback_sign"] == 1
    printed = capsys.readouterr().out
    assert "paper" in printed and "robust" in printed and "modulus margin" in printed


def _one_line_error(capsys, argv):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("pmbc tune: error:")
    return err[0]


@pytest.mark.parametrize("text, needle", [
    ("[tunning]\nn_starts = 2\n", "did you mean 'tuning'"),
    ("[tuning]\nmin_modulus_margn = 0.5\n", "did you mean 'min_modulus_margin'"),
    ("[tuning]\ng_bounds = [5.0, 1.0]\n", "g_bounds"),
    ("[plant]\nK = -1.0\n", "K"),
    ("[plant]\nKK = 1.0\n", "did you mean 'K'"),
    ("[scenarios]\npoints_per_axis = 1\n", "points_per_axis"),
    ("tuning = 3\n", "must be a table"),
    ("[tuning\n", "not valid TOML"),
    ("[tuning]\nmin_decay_rate = 5000.0\nn_starts = 2\n", "decay_rate"),  # no design can meet it
])
def test_bad_or_infeasible_configs_are_one_line_errors(tmp_path, capsys, text, needle):
    line = _one_line_error(capsys, ["tune", "--config", _config(tmp_path, text), "--out", str(tmp_path / "o")])
    assert needle in line
    assert not (tmp_path / "o" / "tuning.json").exists()


def test_bad_flags_and_missing_files_are_one_line_errors(tmp_path, capsys):
    assert "n_starts" in _one_line_error(capsys, ["tune", "--starts", "0", "--out", str(tmp_path)])
    assert "missing.toml" in _one_line_error(capsys, ["tune", "--config", str(tmp_path / "missing.toml")])


def test_plant_table_builds_the_nominal_tube():
    assert cmd_tune.plant_from_dict(None) is model.PAPER_TUBE
    tube = cmd_tune.plant_from_dict({"a2": 3.0e7, "piston_pole": 20.0})
    assert tube.piston_pole == 20.0 and tube.empirical.a2 == pytest.approx(3.0e7)
    assert tube.empirical.K == pytest.approx(model.PAPER_EMPIRICAL.K)


def test_table_lines_show_every_design_column():
    entry = {k: 1.0 for k in ("g", "r_c_over_r", "alpha", "damping_db", "damping_ratio", "gain_margin_db",
                              "phase_margin_deg", "modulus_margin", "disk_margin", "dc_gain_change_db",
                              "controller_effort", "hf_gain")}
    entry.update(stable=True, meets_spec=False, verified=True, worst_case=None)
    lines = cmd_tune.table_lines({"paper": entry, "nominal": dict(entry, damping_db=float("nan"))}, 8)
    assert "paper" in lines[0] and "nominal" in lines[0]
    assert any(line.startswith("damping (dB, tip)") and line.rstrip().endswith("-") for line in lines)
    assert any("[8]" in line for line in lines)


def test_config_errors_name_the_line(tmp_path, capsys):
    f = tmp_path / "tune.toml"
    f.write_text("[tuning]\nn_starts = 2\nmin_modulus_margin = -1\n")
    assert main(["tune", "--config", str(f), "--out", str(tmp_path / "o")]) == 2
    assert "tune.toml:3" in capsys.readouterr().err


def test_plant_table_is_read_as_a_study_reads_it():
    tube = cmd_tune.plant_from_dict({"displacement_gain": 2.0})
    assert tube.displacement_gain == 2.0
    with pytest.raises(model.ConfigError, match="did you mean"):
        cmd_tune.plant_from_dict({"piston_pol": 3.0})


def test_the_worst_margin_rows_are_of_the_sizes_the_spec_bounds():
    """A stable loop can have a signed phase margin of -62.7 deg; its worst case over the tubes is of |PM|
    (tuning.verify), so the row says |phase margin| and a worst case above the nominal's signed value reads right."""
    import numpy as np

    from pmbc.tuning import TuningSpec, scenario_box
    from pmbc.tuning.nlp_plants import PlantSet
    from pmbc.tuning.verify import evaluate, worst_case

    spec = TuningSpec()
    scen = scenario_box(model.PAPER_TUBE, gain_factor=(0.9, 1.1), points_per_axis=2)
    design = model.Design(5.51, 271.4, 6329.0)  # the nominal optimum: signed PM < 0, |PM| > 45
    ev = evaluate([design], PlantSet.build(scen.tubes, model.PAPER_TUBE.params), spec)
    wc = worst_case(ev, 0)
    pm = np.asarray(ev.phase_margin_deg[0], float)
    assert np.min(pm) < 0 < wc["phase_margin_deg"] == pytest.approx(np.min(np.abs(pm)))
    entry = {"worst_case": wc, "phase_margin_deg": float(pm[0])}
    lines = cmd_tune.table_lines({"nominal": entry}, scen.tubes.batch_size)
    row = next(line for line in lines if line.startswith("worst |phase margin| (deg)"))
    assert float(row.split()[-1]) == pytest.approx(wc["phase_margin_deg"], rel=1e-3)
