"""The comparison table's data: designs side by side on the nominal tube and over scenarios."""

import json

import pytest

from pmbc import model
from pmbc.tuning import TuningSpec, compare_designs, scenario_box

P = model.PAPER_PHYSICAL
TUNED = model.Design(g=5.51, r_c_over_r=271.4, alpha=6329.0)


@pytest.fixture(scope="module")
def rows():
    sc = scenario_box(model.PAPER_TUBE, points_per_axis=2)
    return compare_designs(model.PAPER_TUBE, {"paper": model.PAPER_DESIGN, "tuned": TUNED}, scenarios=sc,
                           spec=TuningSpec())


def test_rows_follow_the_order_of_the_designs_and_carry_them(rows):
    assert [r.name for r in rows] == ["paper", "tuned"]
    assert rows[0].design == model.PAPER_DESIGN


def test_paper_row_matches_the_model_core(rows):
    paper = rows[0]
    m = model.ClosedLoop(model.PAPER_TUBE, model.controller(model.PAPER_DESIGN, P), sign=1).metrics()
    assert paper.stable
    assert paper.damping_db == pytest.approx(m.damping_db, rel=1e-9)  # about 23.5; the paper says "about 25 dB"
    assert paper.gain_margin_db == pytest.approx(m.margins.gain_margin_db, rel=1e-9)
    assert paper.phase_margin_deg == pytest.approx(m.margins.phase_margin_deg, rel=1e-9)
    assert paper.dc_gain_change_db == pytest.approx(m.dc_gain_change_db, rel=1e-9)
    assert paper.controller_effort == pytest.approx(m.controller_effort, rel=1e-9)
    assert not paper.meets_spec and "gain_margin_db" in paper.violations


def test_worst_case_over_scenarios(rows):
    paper, tuned = rows
    assert paper.worst["n_tubes"] == 8
    assert tuned.worst["stable"] and tuned.worst["damping_db"] < tuned.damping_db
    assert tuned.worst["modulus_margin"] <= tuned.modulus_margin
    json.dumps([r.to_dict() for r in rows], allow_nan=False)


def test_without_scenarios_there_is_no_worst_case():
    (row,) = compare_designs(model.PAPER_TUBE, {"tuned": TUNED})
    assert row.worst is None and row.meets_spec


def test_empty_designs_is_an_error():
    with pytest.raises(ValueError, match="empty"):
        compare_designs(model.PAPER_TUBE, {})
