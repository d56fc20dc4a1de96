"""
The Pareto front: damping against tracking
==========================================

More damping of the bending mode and better tracking of the triangle pull the
controller knobs in different directions. :func:`pmbc.tuning.pareto_front` traces
the trade-off over a scenario box by an epsilon-constraint sweep: minimise the
worst-case rms tracking error subject to a worst-case damping of at least
``delta``, for ``delta`` between the tracking-optimal design and the
damping-optimal robust design. Every point is a design verified by the model's
exact poles and margins on every scenario tube; dominated points and bounds
without a verified design are listed, not drawn.

The scenario box is the corners of the default drift box (8 tubes). The front is
that of the two-loop structure (:mod:`pmbc.model.twoloop`); the damping loop
alone appears as its damping-optimal design (``pareto_front(..., "pmbc")``
sweeps that structure too, at several times the cost). With
``PMBC_EXAMPLES_SMALL=1`` (tests, documentation build) the sweep has 4 points
instead of 8.
"""

# %%
# The damping-optimal end
# -----------------------
import os

import matplotlib.pyplot as plt
import numpy as np

import pmbc
from pmbc.model.twoloop import OuterLoop, TrackingDesign, tracking_samples
from pmbc.tuning import CotuneSpec, pareto_front

SMALL = os.environ.get("PMBC_EXAMPLES_SMALL") == "1"
scenarios = pmbc.scenario_box(pmbc.PAPER_TUBE, points_per_axis=2)
robust = pmbc.tune_robust(scenarios, pmbc.TuningSpec())
print(f"damping-optimal robust design: worst damping {robust.objective_value:.2f} dB, verified={robust.verified}")

# %%
# The fronts
# ----------
spec = CotuneSpec(n_starts=1, grid_points=30, band_points=20)
fronts = {"tracking": pareto_front(scenarios, "tracking", 4 if SMALL else 8, spec=spec, robust=robust)}
for structure, front in fronts.items():
    print(f"{structure}: {len(front.points)} verified points in {front.seconds:.1f} s, "
          f"{len(front.dropped)} left off")
    for p in front.points:
        print(f"  damping {p.damping_db:6.2f} dB  worst rms error {100 * p.worst_rms_error:6.2f} %  "
              f"median {100 * p.median_rms_error:6.2f} %{'  (end point)' if p.end_point else ''}")
    for dropped in front.dropped:
        print("  left off:", {k: v for k, v in dropped.items() if k != "design"})

# %%
# Stability of every point, from the closed-loop poles of every scenario tube
# ---------------------------------------------------------------------------
# The damping loop alone (no outer loop, the nominal-inverse feedforward) is evaluated the
# same way, so that its point is comparable with the fronts.
alone = TrackingDesign(robust.design, OuterLoop("none"))
alone_figures = tracking_samples(alone, scenarios.nominal, scenarios.tubes, pmbc.PAPER_SCAN, margins=False)
print(f"damping loop alone: stable on {int(np.sum(alone_figures['stable']))}/{scenarios.tubes.batch_size} "
      f"tubes, worst rms error {100 * np.nanmax(alone_figures['rms_error']):.2f} %")
for structure, front in fronts.items():
    n_stable = [int(np.sum(tracking_samples(p.design, scenarios.nominal, scenarios.tubes, pmbc.PAPER_SCAN,
                                            margins=False)["stable"])) for p in front.points]
    print(f"{structure}: stable tubes per point {n_stable} of {scenarios.tubes.batch_size}")

# %%
# The trade-off
# -------------
fig, ax = plt.subplots(figsize=(7, 4), layout="constrained")
labels = {"pmbc": "damping loop alone (co-tuned for tracking)", "tracking": "two-loop (tracking loop added)"}
for structure, front in fronts.items():
    damping = [p.damping_db for p in front.points]
    worst = [100 * p.worst_rms_error for p in front.points]
    ax.plot(damping, worst, marker="o", label=labels[structure])
ax.plot(robust.objective_value, 100 * np.nanmax(alone_figures["rms_error"]), "s", color="k",
        label="damping-optimal design alone")
ax.set_yscale("log")
ax.set_xlabel("worst-case damping over the scenario tubes (dB)")
ax.set_ylabel("worst-case rms tracking error (%)")
ax.set_title("Pareto front over the corners of the drift box")
ax.legend(fontsize=8)
ax.grid(True, which="both", alpha=0.3)
