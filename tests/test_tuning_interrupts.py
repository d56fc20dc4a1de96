"""Ctrl-C during an IPOPT solve reaches the caller (tuning.interrupts).

Reference: CasADi's own behaviour, shown in the first test. SIGINT arriving
inside a solve makes CasADi stop it and return with IPOPT's status
``NonIpopt_Exception_Thrown``, the status a failed start has, so that a tuner
going on to its next start swallowed the user's Ctrl-C.
"""

from __future__ import annotations

import os
import signal

import casadi as ca
import pytest

from pmbc import model, tuning
from pmbc.tuning import interrupts
from pmbc.tuning.cotune import CotuneSpec, cotune

ROBUST = model.Design(g=4.7175881909, r_c_over_r=150.6916000368, alpha=3356.512022979)


class _SigintOnce(ca.Callback):
    """``(x - 1)^2``, sending this process SIGINT from inside its first evaluation (a Ctrl-C mid-solve)."""

    def __init__(self):
        ca.Callback.__init__(self)
        self.sent = False
        self.construct("sigint_once", {"enable_fd": True})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def eval(self, arg):
        if not self.sent:
            self.sent = True
            os.kill(os.getpid(), signal.SIGINT)
        return [(arg[0] - 1) ** 2]


def _solver():
    x = ca.MX.sym("x")
    cb = _SigintOnce()
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
            "ipopt.hessian_approximation": "limited-memory"}
    return ca.nlpsol("s", "ipopt", {"x": x, "f": cb(x)}, opts), cb


def test_casadi_alone_swallows_the_interrupt():
    solver, cb = _solver()
    solver(x0=3.0)  # returns: no KeyboardInterrupt
    assert cb.sent and solver.stats()["return_status"] == "NonIpopt_Exception_Thrown"


def test_the_guarded_call_raises_it_after_the_solve_and_restores_the_handler():
    before = signal.getsignal(signal.SIGINT)
    solver, cb = _solver()
    with pytest.raises(KeyboardInterrupt):
        interrupts.solve(solver, x0=3.0)
    assert cb.sent and signal.getsignal(signal.SIGINT) is before
    y = ca.MX.sym("y")
    quiet = ca.nlpsol("t", "ipopt", {"x": y, "f": (y - 2) ** 2},
                      {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"})
    assert float(interrupts.solve(quiet, x0=0.0)["x"]) == pytest.approx(2.0)  # no signal: the plain result


def _interrupted_solves(monkeypatch):
    """Make every guarded solve of the tuners see a Ctrl-C (the guard's own verdict), counting them."""
    calls = []

    def interrupted(solver, **kw):
        calls.append(solver.name())
        raise KeyboardInterrupt

    monkeypatch.setattr(interrupts, "solve", interrupted)
    return calls


def test_both_tuners_solve_through_the_guard(monkeypatch):
    calls = _interrupted_solves(monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        tuning.tune(model.PAPER_TUBE, tuning.TuningSpec())
    with pytest.raises(KeyboardInterrupt):
        cotune(tuning.scenario_box(model.PAPER_TUBE, points_per_axis=2),
               CotuneSpec(tune_inner=False, n_starts=1, grid_points=30, band_points=20), start=ROBUST)
    assert calls == ["tune", "cotune"]
