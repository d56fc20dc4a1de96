"""
The tracking loop: co-tune it, then compare every scheme on one plot
====================================================================

Damping the resonance is half of the job; the tip must also follow the 40 Hz
triangle when the tube drifts. Eq. (5) corrects the resonance only as far as
the model is right, and nothing in the damping loop corrects a drifted static
gain. The two-loop structure of :mod:`pmbc.model.twoloop` adds a tracking loop
``C(s)`` on the tip sensor around the damping loop (plus the nominal-inverse
feedforward). Here CasADi co-tunes the damping knobs and the integral gain of
``C`` for the worst rms tracking error over a scenario box, and we compare, on
the same fresh drifted tubes,

- the raw triangle in open loop, and pure input shaping (eq. 5),
- the damping loop with and without shaping (the damping-optimal robust design),
- the co-tuned two-loop design.

The scenario box is the corners of the default drift box (resonance +-5 %, gain
+-20 %, true piston pole 1-100 rad/s: 8 tubes). With ``PMBC_EXAMPLES_SMALL=1``
(tests, documentation build) the comparison uses 400 fresh tubes instead of
4 000.
"""

# %%
# The scenario box and the damping-optimal start
# ----------------------------------------------
import os

import matplotlib.pyplot as plt
import numpy as np

import pmbc
from pmbc import robustness as rb
from pmbc.model.twoloop import tracking_samples
from pmbc.tuning import CotuneSpec
from pmbc.tuning.cotune import cotune

SMALL = os.environ.get("PMBC_EXAMPLES_SMALL") == "1"
scan = pmbc.PAPER_SCAN
scenarios = pmbc.scenario_box(pmbc.PAPER_TUBE, points_per_axis=2)  # the corners of the default box
robust = pmbc.tune_robust(scenarios, pmbc.TuningSpec())
print(f"damping-optimal robust design: {robust.design}")
print(f"  worst damping {robust.objective_value:.2f} dB over {robust.n_tubes} tubes, verified={robust.verified}")

# %%
# Co-tune the damping and tracking loops
# --------------------------------------
# The objective is the worst rms error of the shaped triangle over the scenario tubes;
# both loops keep a modulus margin (each broken with the other closed) and every pole of
# the two closed loops lies left of the decay-rate bound.
result = cotune(scenarios, CotuneSpec(objective="tracking", family="integral", n_starts=1), scan=scan,
                start=robust.design)
d = result.design
print(f"inner: g={d.inner.g:.3f} r_c/r={d.inner.r_c_over_r:.1f} alpha={d.inner.alpha:.0f} rad/s; "
      f"outer: {d.outer.family}, k_i={d.outer.k_i:.1f} 1/s")
print(f"over the scenario tubes: worst rms error {100 * result.worst_rms_error:.2f} %, "
      f"median {100 * result.median_rms_error:.2f} %, worst damping {result.damping_db:.2f} dB")
for loop, figures in result.per_loop.items():
    print(f"  {loop} loop (other closed): stable={figures['stable']}, modulus margin "
          f"{figures['modulus_margin']:.3f}, gain margin {figures['gain_margin_db']:.2f} dB, "
          f"phase margin {figures['phase_margin_deg']:.1f} deg")

# %%
# Every scheme on the same fresh tubes
# ------------------------------------
# Drawn from the sweeps' default drift (never the scenario tubes). The sweep evaluates the
# single-loop schemes sample by sample; :func:`~pmbc.model.twoloop.tracking_samples` the
# two-loop design on the very same tubes. Errors are rms, relative to the amplitude, in
# periodic steady state, so only stable loops are scored (the stability verdict comes from
# the closed-loop poles, and unstable counts are printed).
n = 400 if SMALL else 4_000
draws = rb.DEFAULT_UNCERTAINTY.sample(n, seed=11)
run = rb.run_sweep(rb.SweepConfig(design=robust.design, scan=scan, chunk_size=n), draws, out=None,
                   progress=False)
df = run.to_frame()
fresh = pmbc.PAPER_TUBE.perturbed(resonance_factor=draws.resonance_factor, gain_factor=draws.gain_factor,
                                  damping_factor=draws.damping_factor, piston_pole=draws.piston_pole)
two_loop = tracking_samples(d, pmbc.PAPER_TUBE, fresh, scan, margins=False)

schemes = {
    "open loop, raw triangle": df[df["method"] == "open_loop_raw"],
    "open loop, eq. (5)": df[df["method"] == "shaping"],
    "damping loop, raw triangle": df[df["method"] == "feedback_raw"],
    "damping loop, eq. (5)": df[df["method"] == "feedback_shaping"],
}
errors = {name: (rows["rms_error"].to_numpy(), rows["stable"].to_numpy()) for name, rows in schemes.items()}
errors["two-loop, co-tuned"] = (two_loop["rms_error"], np.asarray(two_loop["stable"], bool))

fig, ax = plt.subplots(figsize=(7.5, 4), layout="constrained")
print(f"{'scheme':28s} {'stable':>9s} {'median':>8s} {'p95':>8s} {'max':>8s}   (rms error, % of amplitude)")
for name, (err, stable) in errors.items():
    e = np.sort(err[stable])
    print(f"{name:28s} {stable.sum():4d}/{n:<4d} {100 * np.median(e):8.3f} {100 * np.quantile(e, 0.95):8.3f} "
          f"{100 * e[-1]:8.3f}")
    ax.step(100 * e, np.arange(1, e.size + 1) / n, where="post", label=name)
ax.set_xscale("log")
ax.set_xlabel("rms tracking error (% of amplitude)")
ax.set_ylabel("fraction of fresh tubes (stable and below)")
ax.set_title(f"{n} drifted tubes, 40 Hz triangle")
ax.legend(fontsize=8)
ax.grid(True, which="both", alpha=0.3)

# %%
# Where the tracking loop helps: the static gain
# ----------------------------------------------
# The integral action removes the static gain error ``g* - 1`` that a drifted gain factor
# leaves in every feedforward-only scheme.
for name, gain_error, stable in (
        ("damping loop, eq. (5)", schemes["damping loop, eq. (5)"]["gain_error"].to_numpy(),
         schemes["damping loop, eq. (5)"]["stable"].to_numpy()),
        ("two-loop, co-tuned", two_loop["gain_error"], np.asarray(two_loop["stable"], bool))):
    print(f"{name:24s} |g* - 1|: median {np.median(np.abs(gain_error[stable])):.4f}, "
          f"max {np.max(np.abs(gain_error[stable])):.4f}")

# %%
# Beyond the samples: a certificate with both loops closed
# --------------------------------------------------------
# The fresh tubes are samples. :func:`~pmbc.robustness.stability_margin` proves more: every tube of
# the drift box scaled by less than ``lower`` is stable with both loops closed (the characteristic
# polynomial of :class:`~pmbc.model.TwoLoop`), and the tube at scaling ``upper`` is unstable by its
# poles. ``lower > 1`` covers the whole box.
cert = rb.stability_margin(d, rb.DEFAULT_UNCERTAINTY, tol=0.05 if SMALL else 0.01)
print(f"two-loop robust stability margin k* in [{cert.lower:.3f}, {cert.upper:.3f}] ({cert.status})")
