"""Memory and time of the sweep summary (10^5 against 10^6 samples) and the time of the Sobol analysis.

Summary memory. A stored sweep of ``n`` samples is made by evaluating one
real chunk of 2048 samples (:func:`robustness.evaluate`, the default config
and drift) and writing it ``n / 2048`` times as Parquet chunk files with
shifted sample indices (the summary reads the same columns and types as
from a real run; computing 10^6 samples would only add minutes). The
summary (:func:`robustness.summarise`, exact quantiles, paired statistics,
worst samples, bins) then runs in a fresh subprocess; its peak resident
memory (``ru_maxrss``) is compared with the same process's RSS after the
imports and before the summary ("growth" is the difference), and timed
(wall and CPU seconds of the summary alone). Named baseline: the summary of
10^5 samples; the target (issue 9) is a peak within +-20 % of it at 10^6.

With ``--baseline-tree DIR`` (another checkout of pmbc, e.g. ``git archive
REV | tar -x -C DIR``), the same chunk files are also summarised by that
tree's code, in a subprocess of its own, so that before and after are
measured in one run on the same files.

Sobol. :func:`robustness.sensitivity.sobol_analysis` for the 4 random
parameters of the default drift at N = 4096 base samples (N (d + 2) =
24576 evaluations of all five methods) and 200 bootstrap resamples; target
(issue 11) <= 30 s on 2 cores. Named baseline: the same number of tubes
through :func:`robustness.evaluate` alone.

Run::

    python benchmarks/bench_summary.py                        # both
    python benchmarks/bench_summary.py --sobol 0              # memory only
    python benchmarks/bench_summary.py --sobol 0 --sizes 100000 1000000 3000000 --repeat 1
    python benchmarks/bench_summary.py --sobol 0 --baseline-tree /tmp/pmbc-old
    python benchmarks/bench_summary.py --sizes --sobol 0          # the worst-case search alone

Worst case. :func:`robustness.worst_case_search` of the default methods on
one stream, each objective evaluating its own figure only, against the same
search evaluating every figure (named baseline, interleaved; the points found
must be the same).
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
import json, resource, sys, time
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
t0, c0 = time.perf_counter(), time.process_time()
s = rb.summarise(Chunks(sys.argv[1]), cfg, rb.DEFAULT_UNCERTAINTY)
wall, cpu = time.perf_counter() - t0, time.process_time() - c0
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps({"before": before, "peak": peak, "samples": s["samples"], "rows": s["rows"], "wall": wall,
                  "cpu": cpu, "code": str(Path(rb.__file__).parent)}))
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


def _shim(tree: Path, where: Path) -> Path:
    """A folder where ``import pmbc`` finds the checkout ``tree`` (its root folders under one namespace)."""
    pkg = where / "pmbc"
    pkg.mkdir()
    (pkg / "__init__.py").symlink_to(tree / "src" / "pmbc" / "__init__.py")
    for sub in ("model", "tuning", "robustness", "reports"):
        (pkg / sub).symlink_to(tree / sub, target_is_directory=True)
    return where


def _child(chunks: Path, pythonpath: Path | None) -> dict:
    env = dict(os.environ)
    if pythonpath is not None:  # before the editable install's finder
        env["PYTHONPATH"] = os.pathsep.join([str(pythonpath)] + [p for p in [env.get("PYTHONPATH")] if p])
    out = subprocess.run([sys.executable, "-c", _CHILD, str(chunks)], capture_output=True, text=True, check=True,
                         env=env)
    return json.loads(out.stdout.strip().splitlines()[-1])


def summary_memory(samples: int, trees: dict, repeat: int = 1) -> dict:
    """``{name: child result}``: the summary of ``samples`` stored samples by each code tree (None: this one).

    With ``repeat`` > 1 the trees take turns and each figure is the median
    over the repeats (the peak varies by some 10 MB from run to run: numpy
    asks for transparent huge pages, which the kernel grants or not).
    """
    with tempfile.TemporaryDirectory(prefix="pmbc-bench-summary-") as tmp:
        chunks = Path(tmp) / "chunks"
        chunks.mkdir()
        write_chunks(chunks, samples)
        runs = [{name: _child(chunks, path) for name, path in trees.items()} for _ in range(repeat)]
    res = {}
    for name in trees:
        rs = [r[name] for r in runs]
        if any(r["samples"] != samples for r in rs):
            raise RuntimeError(f"the summary ({name}) did not see {samples} samples")
        res[name] = {**rs[0], **{k: float(np.median([r[k] for r in rs])) for k in ("before", "peak", "wall", "cpu")}}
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


def worst_case_seconds(repeats: int) -> tuple[float, float]:
    """The worst-case search of the default methods (one stream), and the same search evaluating every figure.

    Named baseline: each objective's evaluation computing every figure of
    the sample table (:func:`robustness.evaluate` without ``figures``, as
    before the objectives asked for their own figure only), interleaved. The
    two searches must find the same points: the results are compared.
    """
    from unittest import mock

    from pmbc.robustness import worst_case

    def every_figure(ev, pert, figures=None):
        return rb.evaluate(ev, pert)

    cfg = rb.SweepConfig()
    rb.evaluate(rb.Evaluator(cfg), rb.DEFAULT_UNCERTAINTY.sample(4, seed=0))  # kernels loaded before timing
    fast, slow = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        a = [w.to_dict() for w in rb.worst_case_search(cfg, rb.DEFAULT_UNCERTAINTY)]
        fast.append(time.perf_counter() - t0)
        with mock.patch.object(worst_case, "evaluate", every_figure):
            t0 = time.perf_counter()
            b = [w.to_dict() for w in rb.worst_case_search(cfg, rb.DEFAULT_UNCERTAINTY)]
            slow.append(time.perf_counter() - t0)
        if repr(a) != repr(b):
            raise AssertionError("the worst-case search found other points when it evaluated every figure")
    return float(np.median(fast)), float(np.median(slow))


def summary_memory_lines(args) -> None:
    """Print the summary's memory and time at each of ``args.sizes`` (for each tree)."""
    with tempfile.TemporaryDirectory(prefix="pmbc-bench-shim-") as shim:
        trees = {"this tree": None}
        if args.baseline_tree is not None:
            trees = {"baseline tree": _shim(args.baseline_tree.resolve(), Path(shim)), **trees}
        summary_memory(2048, trees)  # warm-up: each tree's compiled kernels are cached before anything is measured
        base: dict = {}
        for n in args.sizes:
            for name, r in summary_memory(n, trees, args.repeat).items():
                mb = {k: r[k] / 2**20 for k in ("before", "peak")}
                line = (f"[{name}] summary of {n:.0e} samples ({r['rows']} rows): RSS after imports "
                        f"{mb['before']:.0f} MB, peak {mb['peak']:.0f} MB (growth {mb['peak'] - mb['before']:.0f} MB), "
                        f"{r['wall']:.1f} s wall, {r['cpu']:.1f} s CPU")
                if name not in base:
                    base[name] = r["peak"]
                else:
                    ratio = r["peak"] / base[name]
                    line += (f"; peak ratio vs {args.sizes[0]:.0e}: {ratio:.3f} "
                             f"({'within' if abs(ratio - 1) <= 0.2 else 'outside'} +-20 %)")
                print(line, flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="*", default=[100_000, 1_000_000],
                    help="sample counts; the first is the named baseline (none: skip the memory part)")
    ap.add_argument("--baseline-tree", type=Path, help="another pmbc checkout to summarise the same files with")
    ap.add_argument("--repeat", type=int, default=3, help="summaries per size and tree (medians)")
    ap.add_argument("--sobol", type=int, default=4096, help="Sobol base samples (0 skips)")
    ap.add_argument("--worst-case", type=int, default=3, help="interleaved worst-case searches each way (0 skips)")
    args = ap.parse_args(argv)
    print(f"pmbc summary benchmark: {os.cpu_count()} cores, medians of {args.repeat} runs")
    if args.worst_case:
        t_f, t_a = worst_case_seconds(args.worst_case)
        print(f"worst-case search, default methods, one stream (median of {args.worst_case}): {t_f:.2f} s with "
              f"each objective's own figure, {t_a:.2f} s evaluating every figure (baseline); ratio {t_a / t_f:.2f}x, "
              "same points found", flush=True)
    if args.sizes:
        summary_memory_lines(args)
    if args.sobol:
        t_s, t_e = sobol_seconds(args.sobol)
        d = len(rb.DEFAULT_UNCERTAINTY.random_parameters)
        print(f"Sobol indices, {d} parameters, N = {args.sobol} ({args.sobol * (d + 2)} evaluations, 5 methods): "
              f"{t_s:.1f} s ({'meets' if t_s <= 30 else 'misses'} <= 30 s); evaluate alone {t_e:.1f} s, "
              f"ratio {t_s / t_e:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
