"""
Reproduce the paper's loop and its errata
=========================================

The paper's tube (Table 1, eq. 4) with its hand-tuned shunt controller
(g = 1.6, r_c = 40 r, alpha = 10, eq. 10). We rebuild the controller, close the
loop with both feedback signs, list where the paper's printed numbers differ
from their recomputation, and draw Fig. 8 (open against closed loop) from
python-control objects.
"""

# %%
# The controller of eq. (10) and the closed loop of eq. (11)
# ----------------------------------------------------------
# ``sign`` is explicit: ``q = r + sign K v2``. Eq. (11) as printed is ``sign = -1``.
import control
import matplotlib.pyplot as plt
import numpy as np

import pmbc
from pmbc.reports.reproduce import reproduce

K = pmbc.controller(pmbc.PAPER_DESIGN, pmbc.PAPER_PHYSICAL)
for sign in (-1, +1):
    loop = pmbc.ClosedLoop(pmbc.PAPER_TUBE, K, sign=sign)
    worst = loop.poles[np.argmax(loop.poles.real)]
    print(f"sign {sign:+d}: stable={bool(loop.stable)}, rightmost pole {worst:.1f} rad/s")

# %%
# The damping of the resonant peak ("about 25 dB", section 6), with its stability verdict.
loop = pmbc.ClosedLoop(pmbc.PAPER_TUBE, K, sign=+1)
m = loop.metrics()
print(f"stable={bool(m.stable)}  tip damping {float(m.damping_db):.2f} dB  "
      f"v2 damping {float(m.damping_v2_db):.2f} dB")

# %%
# The paper's errata, each recomputed from Table 1
# ------------------------------------------------
for e in reproduce()["errata"]:
    print(f"- {e['where']}: {e['note']}")

# %%
# Fig. 8 from python-control objects
# ----------------------------------
# ``to_control`` gives a ``control.TransferFunction`` for any named output of the loop.
G_open = loop.to_control("open_v2")
G_closed = loop.to_control("v2")
f_hz = np.logspace(np.log10(100.0), np.log10(3000.0), 800)
w = 2 * np.pi * f_hz
fig, ax = plt.subplots(figsize=(7, 3.5), layout="constrained")
for G, label in ((G_open, "open loop"), (G_closed, "closed loop, sign +1")):
    mag = np.abs(G(1j * w))
    ax.semilogx(f_hz, 20 * np.log10(mag), label=label)
ax.set_xlabel("frequency (Hz)")
ax.set_ylabel("|v2 / q| (dB)")
ax.set_title("Fig. 8: sensor voltage, open and closed loop")
ax.legend(loc="lower left")
ax.grid(True, which="both", alpha=0.3)

# %%
# The same poles from python-control's own feedback interconnection (eq. 11, sign +1):
# a positive feedback of K around G_v.
cl = control.feedback(loop.to_control("open_v2"), control.tf(K.num, K.den), sign=+1)
print(np.sort_complex(control.poles(cl))[:3])
