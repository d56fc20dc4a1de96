"""
A custom uncertainty sweep, analysed in pandas
==============================================

How do feedback plus input shaping and pure input shaping (eq. 5) survive a
tube that drifts in service? We choose our own uncertainty (a narrower resonance
drift than the default, a normal gain drift, the true piston pole log-uniform),
run the Monte-Carlo sweep on two worker processes, and analyse the sample table
with pandas: quantiles per method, a paired comparison (the same tube under both
methods), and the error against one parameter.

With ``PMBC_EXAMPLES_SMALL=1`` (tests, documentation build) the sweep has 1 000
samples instead of 5 000 (the study's default is 10 000).

``n_jobs`` is the ``--jobs`` of ``pmbc sweep``; the numbers do not depend on it
(each chunk draws from its own ``SeedSequence`` child). On a cluster, pass
``backend="dask"`` and ``scheduler="tcp://host:8786"`` instead (``pmbc sweep
--scheduler``); ``backend="dask"`` without a scheduler starts a local cluster.
"""

# %%
# The uncertainty and the sweep
# -----------------------------
import os

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

import pmbc
from pmbc import robustness as rb

pd.set_option("display.width", 120)
pd.set_option("display.max_columns", 12)
SMALL = os.environ.get("PMBC_EXAMPLES_SMALL") == "1"
samples = 1_000 if SMALL else 5_000

uncertainty = rb.Uncertainty(
    resonance_factor=rb.Uniform(0.97, 1.03),
    gain_factor=rb.TruncatedNormal(1.0, 0.1, 0.7, 1.3),
    damping_factor=rb.LogUniform(0.5, 2.0),
    piston_pole=rb.LogUniform(1.0, 100.0),
)
config = rb.SweepConfig(samples=samples, chunk_size=250, seed=2026, design=pmbc.PAPER_DESIGN,
                        feedback_sign=+1)
# out=None keeps the table in memory; give a directory to store it (resumable Parquet chunks)
run = rb.run_sweep(config, uncertainty, out=None, n_jobs=2, progress=False)
print(f"{samples} samples x {len(config.methods)} methods in {run.seconds:.1f} s "
      f"({run.samples_per_second:.0f} samples/s), complete={run.complete}")

# %%
# One row per (sample, method)
# ----------------------------
df = run.to_frame()
print(df[["sample", "method", "gain_factor", "stable", "damping_db", "rms_error", "status"]].head(8))

# %%
# Stability first: every figure below is over the stable loops, and unstable ones are counted
stab = df.groupby("method", observed=True)["stable"].agg(n="size", stable="sum")
stab["p_unstable"] = 1 - stab["stable"] / stab["n"]
print(stab)

# %%
# Quantiles of the tracking error per method
# ------------------------------------------
# ``rms_error`` is relative to the scan amplitude, in periodic steady state; an unstable
# loop has no steady state, so its error is counted as infinite (it moves the upper
# quantiles, never the median unless half the loops are unstable).
err = df.assign(rms_error=df["rms_error"].where(df["stable"], np.inf))
q = err.groupby("method", observed=True)["rms_error"].quantile([0.5, 0.95, 0.99]).unstack()
print((100 * q).round(3).rename(columns=lambda c: f"p{round(100 * c)} (%)"))

# %%
# A paired comparison: the same tube under both methods
# -----------------------------------------------------
# ``sample`` identifies the tube, so pivoting puts both methods of each tube on one row.
wide = df.pivot(index="sample", columns="method", values="rms_error")
both = df.pivot(index="sample", columns="method", values="stable")
pair = both["feedback_shaping"] & both["shaping"]
ratio = (wide["feedback_shaping"] / wide["shaping"])[pair]
print(f"jointly stable tubes: {pair.sum()} of {len(pair)}")
print(f"feedback + shaping beats pure shaping on {100 * (ratio < 1).mean():.1f} % of them; "
      f"median error ratio {ratio.median():.3f}, 95th percentile {ratio.quantile(0.95):.3f}")

# %%
# The error against one parameter
# -------------------------------
# Binned by the gain factor (the parameter eq. 5 cannot correct), median and 95th
# percentile per bin, for both methods on the jointly stable tubes.
sub = df[df["sample"].isin(pair.index[pair]) & df["method"].isin(["shaping", "feedback_shaping"])].copy()
sub["method"] = sub["method"].cat.remove_unused_categories()
sub["gain_bin"] = np.round(sub["gain_factor"] * 20) / 20
stats = sub.groupby(["method", "gain_bin"], observed=True)["rms_error"].quantile([0.5, 0.95]).unstack()
fig, ax = plt.subplots(figsize=(7, 3.8), layout="constrained")
for method, g in stats.groupby(level="method", observed=True):
    x = g.index.get_level_values("gain_bin")
    line, = ax.plot(x, 100 * g[0.5], marker="o", label=f"{method}, median")
    ax.plot(x, 100 * g[0.95], ls="--", color=line.get_color(), label=f"{method}, 95th pct")
ax.set_yscale("log")
ax.set_xlabel("gain factor (bins of 0.05)")
ax.set_ylabel("rms tracking error (% of amplitude)")
ax.set_title(f"{pair.sum()} jointly stable tubes, paper design, sign +1")
ax.legend(fontsize=8)
ax.grid(True, which="both", alpha=0.3)

# %%
# The same summary the study report uses, as tables
summary = run.summary()
print(rb.stability_frame(summary))
frame = rb.summary_frame(summary)
print(frame.query("figure == 'rms_error'"))
