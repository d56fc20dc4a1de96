"""The calibration loop's verdict and what a sweep does with it.

Reference: python-control's ``feedback(...).poles()``, written in the test.
The sweep rows follow the status rules of :mod:`robustness.evaluate`.
"""

import control as ct
import numpy as np
import pytest

from pmbc import model
from pmbc import robustness as rb


@pytest.fixture(scope="module")
def calibration_rows():
    """Drifted tubes whose calibration loop (feedthrough 0.5, piston pole 0.3 rad/s) is unstable, and one whose is not."""
    cfg = rb.SweepConfig(chunk_size=64, methods=("feedback_shaping", "feedback_shaping_calibrated"))
    ev = rb.Evaluator(cfg)
    pert = rb.Perturbations(resonance_factor=np.array([1.05, 1.05]), gain_factor=np.array([0.8, 0.8]),
                            damping_factor=np.array([1.0, 1.0]), piston_pole=np.array([0.3, 50.0]),
                            feedthrough_factor=np.array([0.5, 0.5]))
    return cfg, ev, pert, rb.evaluate(ev, pert)


def test_unstable_calibration_loop_fails_only_the_calibrated_method(calibration_rows):
    cfg, ev, pert, table = calibration_rows
    # python-control: the perturbed loops are stable, the first calibration loop is not
    K = ct.tf(list(ev.controller.num), list(ev.controller.den))
    for i, (cal_stable, piston) in enumerate(((False, 0.3), (True, 50.0))):
        drifted = cfg.tube.perturbed(resonance_factor=1.05, gain_factor=0.8, feedthrough_factor=0.5, piston_pole=piston)
        cal = cfg.tube.perturbed(feedthrough_factor=0.5, piston_pole=piston)
        for tube, want in ((drifted, True), (cal, cal_stable)):
            tf = model.tube_tf(tube)
            poles = ct.feedback(ct.tf(list(tf.num_v), list(tf.den)), K, sign=cfg.feedback_sign).poles()
            assert bool(np.all(poles.real < 0)) is want
    status = table["status"].reshape(2, 2)
    assert list(status[0]) == [rb.STATUS_OK, "failed: calibration loop unstable (no closed-loop FRF to measure)"]
    assert list(status[1]) == [rb.STATUS_OK, rb.STATUS_OK]
    rms = table["rms_error"].reshape(2, 2)
    assert np.isnan(rms[0, 1]) and np.all(np.isfinite(rms[1])) and np.isfinite(rms[0, 0])
    assert table["stable"].reshape(2, 2)[0, 1]  # the loop itself is stable: only its reference failed


def test_a_missing_figure_of_a_stable_row_names_the_first_one(monkeypatch):
    """A NaN tracking figure of a stable row fails it, naming the first missing column of TRACKING_COLUMNS."""
    from dataclasses import replace

    import pmbc.model

    from pmbc.robustness.evaluate import TRACKING_COLUMNS

    cfg = rb.SweepConfig(chunk_size=64, methods=("shaping", "feedback_shaping"))
    ev = rb.Evaluator(cfg)
    pert = rb.DEFAULT_UNCERTAINTY.sample_chunk(0, 6, 6, seed=3)
    clean = rb.evaluate(ev, pert)
    original = pmbc.model.tracking_metrics
    first, second = TRACKING_COLUMNS[0], TRACKING_COLUMNS[3]

    def holed(*args, **kwargs):
        tr = original(*args, **kwargs)
        a, b = np.array(getattr(tr, first), float), np.array(getattr(tr, second), float)
        a[0] = np.nan  # row 0: the first column missing
        b[[0, 1]] = np.nan  # row 1: a later one only (row 0 has both: the first is named)
        return replace(tr, **{first: a, second: b})

    monkeypatch.setattr(pmbc.model, "tracking_metrics", holed)
    table = rb.evaluate(ev, pert)
    status, was = table["status"].reshape(6, 2), clean["status"].reshape(6, 2)
    stable = table["stable"].reshape(6, 2)
    for j in range(2):
        want = [f"failed: {first} is NaN for a stable loop", f"failed: {second} is NaN for a stable loop"]
        for i in (0, 1):
            assert status[i, j] == (want[i] if stable[i, j] else was[i, j])
        assert list(status[2:, j]) == list(was[2:, j])
    assert stable[:2].any()  # the check above saw at least one stable row
