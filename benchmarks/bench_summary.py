"""Memory of the sweep summary (10^5 against 10^6 samples) and the time of the Sobol analysis.

Summary memory. A stored sweep of ``n`` samples is made by evaluating one
real chunk of 2048 samples (:func:`robustness.evaluate`, the default config
and drift) and writing it ``n / 2048`` times as Parquet chunk files with
shifted sample indices (the summary reads the same columns and types as
from a real run; computing 10^6 samples would only add minutes). The
summary (:func:`robustness.summarise`, exact quantiles, paired statistics,
worst samples, bins) then runs in a fresh subprocess; its peak resident
memory (``ru_maxrss``) is compared with the same process's RSS after the
imports and before the summary, at both sizes. Named baseline: the summary
of 10^5 samples; the target (issue 9) is a peak within +-20 % of it at 10^6.

Sobol. :func:`robustness.sensitivity.sobol_analysis` for the 4 random
parameters of the default drift at N = 4096 base samples (N (d + 2) =
24576 evaluations of all five methods) and 200 bootstrap resamples; target
(issue 11) <= 30 s on 2 cores. Named baseline: the same number of tubes
through :func:`robustness.evaluate` alone.

Run::

    python benchmarks/bench_summary.py                # both
    python benchmarks/bench_summary.py --sobol 0      # memory only
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from pmbc import robustness as rb
from pmbc.robustness.store import to_arrow

_CHILD = r"""
import json, resource, sys
from pathlib import Path
from pmbc import robustness as rb
import psutil

class Chunks:
    # the part of a RunStore the summary reads: its finished chunk files
    def __init__(self, path):
        self.path = Path(path)
    def chunk_files(self):
        return sorted(self.path.glob("chunk-*.parquet"))
    def read_arrow(self, columns=None):
        raise RuntimeError("the summary must read chunk by chunk")

cfg = rb.SweepConfig(worst_case=False)
before = psutil.Process().memory_info().rss
s = rb.summarise(Chunks(sys.argv[1]), cfg, rb.DEFAULT_UNCERTAINTY)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps({"before": before, "peak": peak, "samples": s["samples"], "rows": s["rows"]}))
"""


def write_chunks(path: Path, samples: int, chunk: int = 2048) -> None:
    cfg = rb.SweepConfig(chunk_size=chunk)
    p = rb.DEFAULT_UNCERTAINTY.sample_chunk(0, chunk, chunk, seed=1)
    cols = rb.evaluate(rb.Evaluator(cfg), p)
    n_m = len(cfg.methods)
    for k in range(-(-samples // chunk)):
        m = min(chunk, samples - k * chunk)
        part = {c: v[: m * n_m] for c, v in cols.items()}
        part["sample"] = part["sample"] + k * chunk
        pq.write_table(to_arrow(part, cfg.methods), path / f"chunk-{k:06d}.parquet")


def summary_memory(samples: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="pmbc-bench-summary-") as tmp:
        write_chunks(Path(tmp), samples)
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", _CHILD, tmp], capture_output=True, text=True, check=True)
        res = json.loads(out.stdout.strip().splitlines()[-1])
        res["seconds"] = time.perf_counter() - t0
    if res["samples"] != samples:
        raise RuntimeError(f"the summary saw {res['samples']} samples, not {samples}")
    return res


def sobol_seconds(n: int) -> tuple[float, float]:
    from pmbc.robustness.sensitivity import sobol_analysis

    cfg = rb.SweepConfig(worst_case=False)
    d = len(rb.DEFAULT_UNCERTAINTY.random_parameters)
    t0 = time.perf_counter()
    sobol_analysis(cfg, rb.DEFAULT_UNCERTAINTY, n, seed=0)
    t_sobol = time.perf_counter() - t0
    p = rb.DEFAULT_UNCERTAINTY.sample(n * (d + 2), seed=0)
    ev = rb.Evaluator(cfg)
    t0 = time.perf_counter()
    for lo in range(0, len(p), 8192):
        rb.evaluate(ev, p.take(slice(lo, lo + 8192)))
    return t_sobol, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", type=int, default=100_000)
    ap.add_argument("--big", type=int, default=1_000_000)
    ap.add_argument("--sobol", type=int, default=4096, help="Sobol base samples (0 skips)")
    args = ap.parse_args(argv)
    print(f"pmbc summary benchmark: {os.cpu_count()} cores")
    base = None
    for n in (args.small, args.big):
        r = summary_memory(n)
        mb = {k: r[k] / 2**20 for k in ("before", "peak")}
        line = (f"summary of {n:.0e} samples ({r['rows']} rows): RSS after imports {mb['before']:.0f} MB, "
                f"peak {mb['peak']:.0f} MB, {r['seconds']:.1f} s (incl. start-up)")
        if base is None:
            base = r["peak"]
        else:
            ratio = r["peak"] / base
            line += f"; peak ratio vs {args.small:.0e}: {ratio:.3f} ({'within' if abs(ratio - 1) <= 0.2 else 'outside'} +-20 %)"
        print(line)
    if args.sobol:
        t_s, t_e = sobol_seconds(args.sobol)
        d = len(rb.DEFAULT_UNCERTAINTY.random_parameters)
        print(f"Sobol indices, {d} parameters, N = {args.sobol} ({args.sobol * (d + 2)} evaluations, 5 methods): "
              f"{t_s:.1f} s ({'meets' if t_s <= 30 else 'misses'} <= 30 s); evaluate alone {t_e:.1f} s, "
              f"ratio {t_s / t_e:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
