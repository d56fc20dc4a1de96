"""
Robust input shaping against eq. (5) on drifted tubes
=====================================================

Eq. (5) shapes the 40 Hz triangle by inverting the nominal model harmonic by
harmonic, so it trusts the model. Here the input's harmonics are instead chosen
by a convex program (cvxpy) that minimises the worst rms shape error over a set
of *training* tubes drawn from the drift of the sweep example (resonance +-3 %,
gain ~ N(1, 0.1), damping x0.5-2, the true piston pole 1-100 rad/s). Both inputs
are then scored on *fresh* tubes from the same drift, which the design never
saw, in open loop (pure shaping) and inside the paper's feedback loop (feedback
plus shaping).

The shape error is the error after the static gain recalibration, ``y/g* - f_d``
(the gain drift itself no input can know). With ``PMBC_EXAMPLES_SMALL=1`` (tests,
documentation build) 60 training and 300 fresh tubes are used instead of 200
and 2 000.
"""

# %%
# Training and fresh tubes from one drift
# ---------------------------------------
import os

import matplotlib.pyplot as plt
import numpy as np

import pmbc
from pmbc import model, robustness as rb, tuning

SMALL = os.environ.get("PMBC_EXAMPLES_SMALL") == "1"
n_train, n_fresh = (60, 300) if SMALL else (200, 2_000)

uncertainty = rb.Uncertainty(
    resonance_factor=rb.Uniform(0.97, 1.03),
    gain_factor=rb.TruncatedNormal(1.0, 0.1, 0.7, 1.3),
    damping_factor=rb.LogUniform(0.5, 2.0),
    piston_pole=rb.LogUniform(1.0, 100.0),
)


def tubes(p: rb.Perturbations) -> pmbc.Tube:
    """The drawn perturbations as one batched tube (every draw has a piston pole here)."""
    return pmbc.PAPER_TUBE.perturbed(resonance_factor=p.resonance_factor, gain_factor=p.gain_factor,
                                     damping_factor=p.damping_factor, piston_pole=p.piston_pole)


train = tubes(uncertainty.sample(n_train, seed=1))
fresh = tubes(uncertainty.sample(n_fresh, seed=2))  # a different seed: independent draws
scan = pmbc.PAPER_SCAN
print(f"scan: {scan.frequency_hz:g} Hz triangle, odd harmonics up to {scan.max_harmonic}")

# %%
# Design in open loop and in the paper's loop, score on the fresh tubes
# ---------------------------------------------------------------------
spec = tuning.ShapingSpec(objective="worst", error="shape")
K = pmbc.controller(pmbc.PAPER_DESIGN, pmbc.PAPER_PHYSICAL)
cases = {"open loop": None, "paper loop, sign +1": K}
results = {}
for label, controller in cases.items():
    design = tuning.design_shaping(train, pmbc.PAPER_TUBE, scan, spec, controller=controller, sign=+1)
    check = tuning.verify_shaping(design, fresh, controller=controller, sign=+1)
    results[label] = design, check
    print(f"{label}: solved ({design.status}) on {design.n_train} training tubes in {design.seconds:.2f} s")
    print(f"  training worst shape error: eq. (5) {100 * design.objective_eq5:.3f} %, "
          f"robust {100 * design.objective_value:.3f} %")
    print(f"  fresh tubes, stable loops {check.n_stable}/{check.n}:")
    for name, dist in (("eq. (5)", check.eq5), ("robust", check.robust)):
        print(f"    {name:8s} median {100 * dist.median:.3f} %, p95 {100 * dist.p95:.3f} %, "
              f"max {100 * dist.max:.3f} %")

# %%
# Per-tube errors, paired
# -----------------------
# The same fresh tube under both inputs: the model's exact periodic steady state of the
# tip, ``y_k = c_k H(j w_k)`` with ``H`` the reference -> tip response (``G_dq`` in open
# loop, ``T_d`` of the loop), scored by :func:`pmbc.model.shape_figures`. Unstable loops
# have no steady state and are left out (their count is printed).
fig, axes = plt.subplots(1, 2, figsize=(8, 3.6), layout="constrained", sharey=True)
for ax, (label, controller) in zip(axes, cases.items()):
    design, _ = results[label]
    loop = pmbc.ClosedLoop(fresh, K if controller is None else controller, sign=+1)
    if controller is None:
        H, valid = loop.transfer("open_d"), np.ones(n_fresh, bool)  # the tube alone
    else:
        H, valid = loop.transfer("d"), np.asarray(loop.stable)
    for name, ff in (("eq. (5)", design.eq5), ("robust", design.signal)):
        e = np.sort(model.shape_figures(ff.response(H), scan).rms_shape_error[valid])
        ax.step(100 * e, np.arange(1, e.size + 1) / e.size, where="post",
                label=f"{name}: max {100 * e[-1]:.2f} %")
    print(f"{label}: {valid.sum()} of {n_fresh} fresh loops stable")
    ax.set_xscale("log")
    ax.set_title(label)
    ax.set_xlabel("rms shape error (% of amplitude)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
axes[0].set_ylabel("fraction of fresh tubes")

# %%
# The two inputs
# --------------
# One period of the drive charge, in open loop: the robust input gives up some of eq. (5)'s
# exact cancellation at the nominal resonance for less sensitivity to where the resonance is.
design, _ = results["open loop"]
t_ms = 1e3 * scan.time_s
fig, ax = plt.subplots(figsize=(7, 3.2), layout="constrained")
ax.plot(t_ms, 1e6 * design.eq5.waveform(), label="eq. (5)")
ax.plot(t_ms, 1e6 * design.signal.waveform(), label="robust", alpha=0.8)
ax.set_xlabel("time (ms)")
ax.set_ylabel("charge (uC)")
ax.legend()
ax.grid(True, alpha=0.3)
