"""Wall time of the default ``pmbc study`` (the README's main job): first run and cached runs.

The first run starts with an empty numba cache (``NUMBA_CACHE_DIR`` in a
fresh temporary directory), so it pays the kernels' compilation; the later
runs load them from that cache, as every run after the first on a machine
does. Each run is a fresh ``pmbc study`` process on a fresh output
directory; stage times come from its ``study.json``.

Baseline (named): the same command with the compiled kernels switched off
(``PMBC_KERNELS=0``, the numpy reference path), interleaved with the cached
runs, so the ratio is measured under the same load.

Run::

    python benchmarks/bench_study.py            # 1 first run, 3 cached + 3 numpy runs
    python benchmarks/bench_study.py --repeats 1

Target (issue 16): <= 45 s after the first compile on the 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run_study(cache: str, kernels: bool, samples: int | None) -> dict:
    with tempfile.TemporaryDirectory(prefix="pmbc-bench-study-") as tmp:
        out = Path(tmp) / "study"
        cmd = [sys.executable, "-m", "pmbc", "study", "--out", str(out)]
        if samples:
            cmd += ["--samples", str(samples)]
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, PMBC_KERNELS="1" if kernels else "0")
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode:
            raise RuntimeError(f"pmbc study failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")
        stages = {k: v["seconds"] for k, v in json.loads((out / "study.json").read_text())["stages"].items()}
    return {"wall": wall, "stages": stages}


def _fmt(r: dict) -> str:
    return f"{r['wall']:.1f} s (" + ", ".join(f"{k} {v:.1f}" for k, v in r["stages"].items()) + ")"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="cached runs and numpy runs (default 3 each)")
    ap.add_argument("--samples", type=int, default=None, help="override the study's sample count")
    args = ap.parse_args(argv)
    print(f"pmbc study benchmark: {os.cpu_count()} cores")
    with tempfile.TemporaryDirectory(prefix="pmbc-numba-") as cache:
        first = run_study(cache, True, args.samples)
        print(f"first run (empty numba cache: compiles the kernels): {_fmt(first)}")
        cached, numpy_runs = [], []
        for _ in range(args.repeats):
            cached.append(run_study(cache, True, args.samples))
            print(f"  cached kernels: {_fmt(cached[-1])}")
            numpy_runs.append(run_study(cache, False, args.samples))
            print(f"  numpy path    : {_fmt(numpy_runs[-1])}")
    c = statistics.median(r["wall"] for r in cached)
    n = statistics.median(r["wall"] for r in numpy_runs)
    print(f"median of {args.repeats}: cached kernels {c:.1f} s, numpy path {n:.1f} s (kernels {n / c:.2f}x); "
          f"first run {first['wall']:.1f} s; target <= 45 s after the first compile: "
          f"{'meets' if c <= 45 else 'misses'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
