"""The raw scans' static calibration, against python-control and Parseval written here.

``open_loop_raw`` sends ``f_d / G_dq(0)`` through the tube (the static calibration),
``feedback_raw`` sends ``f_d / g1`` through the closed loop with ``g1 = |T_d(j w0)|``
signed by ``Re T_d(j w0)``, the loop's gain at the scan fundamental (issue 11: the
closed loop's DC gain is an artefact of eq. (4)); both are designed on the nominal
model. On the nominal tube itself the error harmonics
are then ``a_k (H(j k w) / g - 1)`` with ``a_k`` the triangle's closed-form
series ``8 A (-1)^((k-1)/2) / (pi k)^2``, and the whole-period rms error is
``sqrt(sum |e_k|^2 / 2) / A`` (Parseval). ``H`` is closed by python-control
(``feedback``), not by the code under test.
"""

import control as ct
import numpy as np
import pytest

from pmbc import model
from pmbc import robustness as rb


def _rms_reference(H, scan, at="dc"):
    k = np.arange(1, scan.max_harmonic + 1, 2)
    a = 8 * scan.amplitude * (-1.0) ** ((k - 1) // 2) / (np.pi * k) ** 2
    Hk = H(1j * 2 * np.pi * scan.frequency_hz * k)
    g = H.dcgain() if at == "dc" else np.sign(Hk[0].real) * abs(Hk[0])
    e = a * (Hk / g - 1.0)
    return np.sqrt(np.sum(np.abs(e) ** 2) / 2) / scan.amplitude


@pytest.mark.parametrize("piston_pole", [None, 40.0])
def test_raw_scans_are_calibrated_on_their_own_nominal_model(piston_pole):
    cfg = rb.SweepConfig(samples=1, worst_case=False, tube=model.PAPER_TUBE.perturbed(piston_pole=piston_pole)
                         if piston_pole else model.PAPER_TUBE)
    tube = cfg.tube
    tf = model.tube_tf(tube)
    K = model.controller(cfg.design, tube.params)
    Gd, Gv = ct.tf(list(tf.num_d), list(tf.den)), ct.tf(list(tf.num_v), list(tf.den))
    Kc = ct.tf(list(K.num), list(K.den))
    # q = r + sign K v2: d = G_d / (1 - sign K G_v) r; python-control's feedback(1, KG, sign) is 1/(1 - sign KG)
    Td = Gd * ct.feedback(ct.tf([1.0], [1.0]), Kc * Gv, sign=cfg.feedback_sign)
    pert = rb.Perturbations(resonance_factor=[1.0], gain_factor=[1.0], damping_factor=[1.0],
                            piston_pole=[np.nan if piston_pole is None else piston_pole])
    tab = rb.evaluate(rb.Evaluator(cfg), pert)
    rows = {cfg.methods[int(code)]: j for j, code in enumerate(tab["method"])}
    assert tab["status"][rows["feedback_raw"]] == "ok"
    assert tab["rms_error"][rows["feedback_raw"]] == pytest.approx(_rms_reference(Td, cfg.scan, at="fundamental"), rel=1e-6)
    assert tab["rms_error"][rows["open_loop_raw"]] == pytest.approx(_rms_reference(Gd, cfg.scan), rel=1e-6)
