"""tuning.pareto: the damping vs worst-case tracking front by epsilon-constraint.

Must show (issue 13): the front is monotone (more damping never comes with
strictly better worst-case tracking among its points) and its end point is
the damping-optimal robust design; every point is the model core's verified
figure (re-evaluated here with model.twoloop on the scenario tubes).
"""

from __future__ import annotations

import numpy as np
import pytest

from pmbc import model, tuning
from pmbc.model.twoloop import tracking_samples
from pmbc.tuning.cotune import CotuneSpec
from pmbc.tuning.pareto import ParetoFront, ParetoPoint, pareto_front

NOM = model.PAPER_TUBE


def _check_front(front: ParetoFront, scen, robust):
    pts = front.points
    assert len(pts) >= 2
    d = np.array([p.damping_db for p in pts])
    e = np.array([p.worst_rms_error for p in pts])
    assert np.all(np.diff(d) > 0)
    assert np.all(np.diff(e) >= 0)  # monotone
    end = pts[-1]
    assert end.end_point and end.design.inner == robust.design
    assert end.damping_db == pytest.approx(robust.damping_db, abs=1e-6)
    for p in pts:  # the model core's own figures
        out = tracking_samples(p.design, NOM, scen.tubes, model.PAPER_SCAN)
        assert out["stable"].all()
        assert p.worst_rms_error == pytest.approx(np.max(out["rms_error"]), rel=1e-9)
        assert p.damping_db == pytest.approx(np.min(out["damping_db"]), rel=1e-9)
    json = front.to_dict()
    assert [j["structure"] for j in json] == [front.structure] * len(pts)
    assert set(json[0]) >= {"structure", "damping_db", "worst_rms_error", "median_rms_error", "design"}


@pytest.mark.slow
@pytest.mark.parametrize("structure", ["tracking", "pmbc"])
def test_front_is_monotone_and_ends_at_the_robust_design(structure):
    scen = tuning.scenario_box(NOM, points_per_axis=2)
    robust = tuning.tune_robust(scen)
    front = pareto_front(scen, structure, 4, robust=robust,
                         spec=CotuneSpec(n_starts=1, grid_points=30, band_points=20))
    _check_front(front, scen, robust)


def test_bad_structure_and_point_count():
    scen = tuning.scenario_box(NOM, points_per_axis=2)
    with pytest.raises(ValueError, match="structure"):
        pareto_front(scen, "both")
    with pytest.raises(ValueError, match="n_points"):
        pareto_front(scen, "tracking", 1)


def test_pmbc_points_leave_out_the_outer_loop():
    d = model.twoloop.TrackingDesign(model.PAPER_DESIGN, model.twoloop.OuterLoop("none"))
    j = ParetoPoint("pmbc", 20.0, 0.1, 0.05, d, True).to_dict()
    assert j["design"]["structure"] == "pmbc" and "outer" not in j["design"]
    assert j["design"]["g"] == pytest.approx(1.6)
