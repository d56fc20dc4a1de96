"""
Certify a design over an uncertainty box and show the destabilising tube
========================================================================

Monte-Carlo finds unstable tubes; it never proves there are none. The
certificate of :mod:`pmbc.robustness.certify` does: a branch and bound over the
box of drifted tubes (and over frequency) gives a *lower* bound ``k`` such that
every tube in the box scaled by less than ``k`` about the nominal tube has a
stable loop, and a concrete destabilising tube at scaling ``upper``, verified by
its closed-loop poles. ``lower > 1`` certifies the whole box.

We certify the paper's design and a design tuned robustly over the default drift
box (resonance +-5 %, gain +-20 %, true piston pole 1-100 rad/s), both over the
default uncertainty of the sweeps, then draw the destabilising tube's closed-loop
poles. With ``PMBC_EXAMPLES_SMALL=1`` (tests, documentation build) the
requested gap between the bounds is 5 % instead of 1 % and the robust tuning uses
2 grid points per axis instead of 3.
"""

# %%
# The box and the two designs
# ---------------------------
import os

import matplotlib.pyplot as plt
import numpy as np

import pmbc
from pmbc import robustness as rb

SMALL = os.environ.get("PMBC_EXAMPLES_SMALL") == "1"
tol = 0.05 if SMALL else 0.01

box = rb.DEFAULT_UNCERTAINTY
print(box)
spec = pmbc.TuningSpec(min_modulus_margin=0.5)
robust = pmbc.tune_robust(pmbc.scenario_box(pmbc.PAPER_TUBE, points_per_axis=2 if SMALL else 3), spec)
designs = {"paper": pmbc.PAPER_DESIGN, "robust": robust.design}
print("robust design:", robust.design, f"verified={robust.verified}")

# %%
# The certified stability margin of each
# --------------------------------------
margins = {}
for name, design in designs.items():
    sm = rb.stability_margin(design, box, tube=pmbc.PAPER_TUBE, sign=+1, tol=tol, max_seconds=25)
    margins[name] = sm
    upper = "none up to the extent" if sm.upper is None else f"{sm.upper:.4f}"
    verdict = "the whole box is certified stable" if sm.lower > 1 else "the box holds an unstable tube"
    print(f"{name}: {sm.lower:.4f} <= k* <= {upper} ({sm.status}; {sm.boxes} cells in {sm.seconds:.1f} s): "
          f"{verdict}")

# %%
# The destabilising tube
# ----------------------
# The tube the certificate found at scaling ``upper`` (every parameter given), closed with
# the same controller: its poles come from the model's own loop, and one of them has a
# non-negative real part.
name = min(margins, key=lambda n: margins[n].upper if margins[n].upper is not None else np.inf)
sm = margins[name]
if sm.destabilising is None:
    print("no destabilising tube up to the searched extent")
else:
    p = sm.destabilising
    print(f"{name} design, destabilising tube at k = {sm.upper:.4f}:")
    for key, value in p.items():
        print(f"  {key} = {value}")
    bad = pmbc.PAPER_TUBE.perturbed(resonance_factor=p["resonance_factor"], gain_factor=p["gain_factor"],
                                    damping_factor=p["damping_factor"], feedthrough_factor=p["feedthrough_factor"],
                                    piston_pole=p["piston_pole"])
    K = pmbc.controller(designs[name], pmbc.PAPER_PHYSICAL)
    loop = pmbc.ClosedLoop(bad, K, sign=+1)
    nominal = pmbc.ClosedLoop(pmbc.PAPER_TUBE, K, sign=+1)
    worst = loop.poles[np.argmax(loop.poles.real)]
    print(f"  closed loop stable: {loop.stable}; rightmost pole {worst.real:.2f} {worst.imag:+.1f}j rad/s "
          f"({abs(worst.imag) / (2 * np.pi):.0f} Hz)")

    # all poles (the bending-mode pair near 859 Hz and the controller's), then a zoom on the
    # one that crossed: the piston-mode region at a few rad/s
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.8), layout="constrained")
    span = 5 * abs(worst)
    for lp, label, marker in ((nominal, "nominal tube", "o"), (loop, "destabilising tube", "x")):
        for a in ax:
            a.plot(lp.poles.real, lp.poles.imag, marker, ls="none", label=label, mfc="none")
    ax[0].set_xscale("symlog", linthresh=10.0)
    ax[0].set_title(f"closed-loop poles, {name} design")
    ax[1].set_xlim(-span, span)
    ax[1].set_ylim(-span, span)
    ax[1].set_title("zoom on the rightmost pole")
    for a in ax:
        a.axvline(0, color="k", lw=0.8)
        a.set_xlabel("Re s (rad/s)")
        a.grid(True, which="both", alpha=0.3)
    ax[0].set_ylabel("Im s (rad/s)")
    ax[1].legend(fontsize=8)

# %%
# A Monte-Carlo check of the same box
# -----------------------------------
# The sweep estimates P(unstable) under the distribution; the certificate says whether it
# can be zero. Both come from the closed-loop poles.
n = 2_000 if SMALL else 10_000
for name, design in designs.items():
    run = rb.run_sweep(rb.SweepConfig(samples=n, chunk_size=1_000, seed=5, design=design,
                                      methods=("feedback_raw",)), box, out=None, n_jobs=1, progress=False)
    df = run.to_frame()
    print(f"{name}: {int((~df['stable']).sum())} unstable of {n} random tubes "
          f"(certified lower bound {margins[name].lower:.3f})")
