"""
Identify a tube from a measured FRF and tune a robust design for it
===================================================================

A user brings a swept-sine measurement of their own tube, ``v2/q`` from 10 Hz to
2.5 kHz, exported by the analyser as a CSV file. We fit the empirical model of
eq. (4) to it (with standard errors), turn the fit into a tube, and tune the
controller knobs ``g``, ``r_c/r`` and ``alpha`` twice with CasADi/IPOPT: for the
identified tube alone, and for the worst case over a box of drifted tubes around
it (``pmbc.tune_robust`` over ``pmbc.scenario_box``). Both designs are then
evaluated on tubes whose gain drifts further, with the closed-loop stability
verdict of each.

The "measurement" here is simulated (a tube 3 % stiffer and 10 % weaker than the
paper's, 1 % noise), so that the script runs anywhere; replace the CSV by your own
file. With ``PMBC_EXAMPLES_SMALL=1`` (the tests and the documentation build) the
scenario box has 2 points per axis (4 tubes) instead of 3 (9), and the check
uses 60 drifted tubes instead of 300.
"""

# %%
# A measured FRF as the analyser writes it
# ----------------------------------------
# ``synthetic_frf`` plays the analyser; the file is plain ``freq_hz,re,im``.
import os
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

import pmbc
from pmbc.model.identify import synthetic_frf
from pmbc.reports.frf_io import read_frf

SMALL = os.environ.get("PMBC_EXAMPLES_SMALL") == "1"

true_tube = pmbc.PAPER_TUBE.perturbed(resonance_factor=1.03, gain_factor=0.9)
measured = synthetic_frf(true_tube, noise=0.01, seed=7)
csv = Path(tempfile.mkdtemp()) / "my_tube.csv"
pd.DataFrame({"freq_hz": measured.freq_hz, "re": measured.response.real,
              "im": measured.response.imag}).to_csv(csv, index=False)
print(csv.read_text().splitlines()[:3])

# %%
# Fit eq. (4) to the file
# -----------------------
data = read_frf(csv)
fit = pmbc.fit_empirical(data)
print(f"status: {fit.status} ({fit.reason})")
print(f"resonance {fit.resonance_hz:.2f} +- {fit.resonance_std_error_hz:.2f} Hz, "
      f"damping ratio {fit.damping_ratio:.5f} +- {fit.damping_ratio_std_error:.5f}")
print(f"relative rms misfit {fit.residual_rms:.4f}, estimated noise {fit.noise_rms:.4f}")
for name, value in fit.params.items():
    print(f"  {name:3s} = {value: .6g}  (std error {fit.std_errors[name]:.2g})")
print("warnings:", fit.warnings or "none")
tube = fit.tube()

# %%
# The data against the fitted model
w = data.w_rad_s
G_fit = pmbc.tube_tf(tube)
model_response = np.polyval(G_fit.num_v, 1j * w) / np.polyval(G_fit.den, 1j * w)
fig, ax = plt.subplots(2, 1, figsize=(7, 5), sharex=True, layout="constrained")
ax[0].semilogx(data.freq_hz, 20 * np.log10(np.abs(data.response)), ".", ms=2, label="measured (CSV)")
ax[0].semilogx(data.freq_hz, 20 * np.log10(np.abs(model_response)), label="fitted eq. (4)")
ax[0].set_ylabel("|v2/q| (dB)")
ax[0].legend()
ax[1].semilogx(data.freq_hz, np.degrees(np.angle(data.response)), ".", ms=2)
ax[1].semilogx(data.freq_hz, np.degrees(np.angle(model_response)))
ax[1].set_ylabel("phase (deg)")
ax[1].set_xlabel("frequency (Hz)")
for a in ax:
    a.grid(True, which="both", alpha=0.3)

# %%
# Tune for the identified tube, then robustly over a drift box
# ------------------------------------------------------------
# The same spec for both: a modulus margin of at least 0.5 (``|S| <= 2``). The robust
# design must meet it on every scenario tube of the box (resonance +-5 %, gain +-20 %):
# its corners, edge midpoints and centre. Between them nothing is proven here; ``pmbc certify``
# (``plot_06_certify.py``) bounds the stability margin over the whole box.
spec = pmbc.TuningSpec(min_modulus_margin=0.5)
nominal = pmbc.tune(tube, spec)
box = pmbc.scenario_box(tube, resonance_factor=(0.95, 1.05), gain_factor=(0.8, 1.2), piston_pole=None,
                        points_per_axis=2 if SMALL else 3)
robust = pmbc.tune_robust(box, spec)
for label, res in (("nominal", nominal), ("robust", robust)):
    d = res.design
    print(f"{label:8s} g={d.g:.3f} r_c/r={d.r_c_over_r:.1f} alpha={d.alpha:.0f} rad/s  "
          f"worst damping {res.objective_value:.2f} dB over {res.n_tubes} tube(s), verified={res.verified}")
wc = robust.worst_case
print(f"robust design over the box: stable={wc['stable']}, worst modulus margin {wc['modulus_margin']:.3f}, "
      f"worst phase margin {wc['phase_margin_deg']:.1f} deg")

# %%
# Both designs on drifted tubes
# -----------------------------
# Each design's controller is built from the identified tube (the designer's model) and
# closed around tubes whose gain drifts from 0.5 to 3 times the identified one. Damping
# and margins exist only where the closed-loop poles say the loop is stable; the first
# unstable gain factor of each design is printed.
n = 60 if SMALL else 300
gamma = np.geomspace(0.5, 3.0, n)
drifted = tube.perturbed(gain_factor=gamma)
fig, ax = plt.subplots(2, 1, figsize=(7, 5), sharex=True, layout="constrained")
for label, res in (("nominal design", nominal), ("robust design", robust)):
    K = pmbc.controller(res.design, tube.params)
    m = pmbc.ClosedLoop(drifted, K, sign=spec.feedback_sign).metrics()
    stable = np.asarray(m.stable)
    mm = np.where(stable, m.margins.modulus_margin, np.nan)
    ax[0].semilogx(gamma, mm, label=label)
    ax[1].semilogx(gamma, np.where(stable, m.damping_db, np.nan), label=label)
    in_box = (gamma >= 0.8) & (gamma <= 1.2)
    first_unstable = gamma[~stable][0] if (~stable).any() else None
    print(f"{label}: modulus margin over gain 0.8-1.2 >= {np.nanmin(mm[in_box]):.3f}; "
          f"stable on {stable.sum()}/{n} tubes, first unstable gain factor "
          + (f"{first_unstable:.2f}" if first_unstable is not None else "none up to 3"))
ax[0].axhline(spec.min_modulus_margin, color="k", lw=0.8, ls="--", label="spec")
for a in ax:
    a.axvspan(0.8, 1.2, color="0.9")
    a.grid(True, which="both", alpha=0.3)
ax[0].set_ylabel("modulus margin")
ax[0].legend()
ax[1].set_ylabel("damping (dB)")
ax[1].set_xlabel("gain factor of the true tube (grey: the tuning box)")
