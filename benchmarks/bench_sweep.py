"""Speed of the Monte-Carlo sweep against a plain python-control loop (same run, same metric set).

Baseline (named): for each sample, one at a time, python-control builds the
perturbed tube and the loop (``control.tf``, ``control.feedback``), takes
the closed-loop poles (``control.poles``), the gain/phase margins
(``control.stability_margins``), the damping, modulus and disk margins from
``control.frequency_response`` on a 4000-point grid, and the tracking
figures of the four methods from the responses at the scan harmonics (one
inverse FFT per waveform). That is the "obvious" way to get the same table.

pmbc: :func:`robustness.evaluate` on whole chunks (one numpy pass per
method), and :func:`robustness.run_sweep` with ``--jobs`` streams (this
process and ``--jobs - 1`` loky workers, :mod:`robustness.pool`) into
a Parquet run directory, then its Monte-Carlo summary
(:func:`robustness.summarise_run` without the worst-case search and the
Sobol analysis, whose cost does not grow with the samples), in a
subprocess whose process tree is sampled for
its peak resident memory (psutil; ``ru_maxrss`` of the largest process as a
cross-check).

Run::

    python benchmarks/bench_sweep.py                  # 1e5 and 1e6 samples, --jobs 2
    python benchmarks/bench_sweep.py --big 0          # skip the 1e6 run
    python benchmarks/bench_sweep.py --profile        # where the time goes in one chunk
    python benchmarks/bench_sweep.py --tracking       # model.tracking_metrics alone, kernels on and off

Targets (issues 5, 16): >= 300x the python-control loop per sample on one core
(compiled kernels of model.kernels; the numpy reference path is timed beside
them); 1e6 samples in <= 30 s wall on 2 cores with --jobs 2 >= 1.8x --jobs 1;
memory bounded by the chunk size. The first-run compile time is printed too.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import resource
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
from threadpoolctl import threadpool_limits

from pmbc import model
from pmbc import robustness as rb
from pmbc.model import kernels


# ----------------------------------------------------------------------------- baseline
def _baseline_sample(lam, gam, zeta, pole, Kc, refs, scan, grid):
    import control

    e = model.PAPER_EMPIRICAL
    s = control.tf("s")
    Kp, a1, a2, d = gam * lam**2 * e.K, zeta * lam * e.a1, lam**2 * e.a2, gam * e.d
    den = s**2 + a1 * s + a2
    Gv = Kp / den - d
    if not np.isnan(pole):
        Gv = Gv - (Kp / a2 - d) * pole / (s + pole)
    Gd = gam * a2 / den
    cl = control.feedback(Gv, Kc, sign=+1)
    stable = bool(np.all(control.poles(cl).real < 0))
    out = {"stable": stable}
    L = -Kc * Gv
    Sens = control.feedback(1, -L, sign=+1)  # 1 / (1 + L)
    Td = Gd * Sens
    if stable:
        gm, pm, _, _, _, _ = control.stability_margins(L, returnall=True)
        out["gm"], out["pm"] = gm, pm
        mag = lambda H: np.abs(control.frequency_response(H, grid).complex).ravel()  # noqa: E731
        out["damping_db"] = 20 * np.log10(mag(Gd).max() / mag(Td).max())
        s_abs = mag(Sens)
        out["modulus_margin"] = 1 / s_abs.max()
        out["disk_margin"] = 1 / np.abs(control.frequency_response(Sens, grid).complex.ravel() - 0.5).max()
    w = scan.harmonic_rad_s
    a = model.triangle_harmonics(scan)
    N = scan.samples_per_period
    for m, r in refs.items():
        if m.startswith("feedback") and not stable:
            continue
        H = (Td if m.startswith("feedback") else Gd)(1j * w)
        X = np.zeros(N // 2 + 1, complex)
        X[scan.orders] = -0.5j * N * (r * H - a)
        err = np.fft.irfft(X, n=N) / scan.amplitude
        Xq = np.zeros(N // 2 + 1, complex)
        Xq[scan.orders] = -0.5j * N * (r * (Sens(1j * w) if m.startswith("feedback") else 1.0))
        q = np.fft.irfft(Xq, n=N)
        mask = scan.central_mask
        out[m] = (np.sqrt(np.mean(err**2)), np.abs(err).max(), np.sqrt(np.mean(err[mask] ** 2)),
                  np.abs(err[mask]).max(), np.abs(q).max())
    return out


def _baseline_runs(n: int):
    """Yield seconds per sample of the python-control loop over ``n`` tubes, one pass per ``next`` (one BLAS thread)."""
    import control

    cfg = rb.SweepConfig()
    ev = rb.Evaluator(cfg)
    K = ev.controller
    Kc = control.tf(np.asarray(K.num, float), np.asarray(K.den, float))
    p = rb.DEFAULT_UNCERTAINTY.sample(n, seed=1)
    grid = np.concatenate([[0.0], np.logspace(-1, 5, 4000)])
    refs = {m: r for m, r in ev.references.items() if r is not None}  # per-sample refs skipped
    while True:
        with threadpool_limits(limits=1, user_api="blas"):  # one core means one BLAS thread, for both
            t0 = time.perf_counter()
            for i in range(n):
                _baseline_sample(p.resonance_factor[i], p.gain_factor[i], p.damping_factor[i], p.piston_pole[i],
                                 Kc, refs, cfg.scan, grid)
            yield (time.perf_counter() - t0) / n


def _interleaved_runs(ev, p, repeats: int, before=lambda: None):
    """Yield ``(kernels on?, seconds)`` of ``rb.evaluate(ev, p)``, the compiled and numpy paths interleaved.

    One warm-up (and compile) per path first; one BLAS thread, as in a sweep
    worker (:func:`robustness.sweep.compute_chunk`); ``before()`` runs just
    before each timed call. The kernel switch is restored afterwards.
    """
    saved = kernels.ENABLED
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            for flag in (True, False):
                kernels.ENABLED = flag
                rb.evaluate(ev, p)
            for _ in range(repeats):
                for flag in (True, False):
                    kernels.ENABLED = flag
                    before()
                    t0 = time.perf_counter()
                    rb.evaluate(ev, p)
                    yield flag, time.perf_counter() - t0
    finally:
        kernels.ENABLED = saved


def per_sample_rounds(n_base: int, chunk: int, repeats: int, methods: tuple = rb.METHODS) -> dict:
    """Seconds per sample of the python-control loop, pmbc's kernels and its numpy path, in interleaved rounds.

    Each round times one pass of the baseline over ``n_base`` tubes, then one
    chunk with the kernels and one on the numpy path, back to back, so that a
    slow spell of the shared machine hits all three; the ratios are taken per
    round and their medians reported (with the medians of the times).
    """
    cfg = rb.SweepConfig(chunk_size=chunk, methods=methods)
    p = rb.DEFAULT_UNCERTAINTY.sample_chunk(0, chunk, chunk, seed=1)
    base, runs = _baseline_runs(n_base), _interleaved_runs(rb.Evaluator(cfg), p, repeats)
    rows = []
    for _ in range(repeats):
        b = next(base)
        (f1, t1), (f2, t2) = next(runs), next(runs)
        assert (f1, f2) == (True, False)
        rows.append((b, t1 / chunk, t2 / chunk))
    b, k, n = (np.array(c) for c in zip(*rows))
    return {"base": float(np.median(b)), "kernels": float(np.median(k)), "numpy": float(np.median(n)),
            "ratio": float(np.median(b / k)), "ratio_numpy": float(np.median(b / n)),
            "ratio_range": (float(np.min(b / k)), float(np.max(b / k)))}


def tracking_seconds_per_sample(chunk: int, repeats: int) -> dict:
    """Median seconds per sample in ``model.tracking_metrics`` and in the whole evaluate, kernels on and off.

    One chunk of the default sweep, one BLAS thread, the two paths interleaved;
    the time inside ``tracking_metrics`` is summed over its calls (one per method).
    """
    cfg = rb.SweepConfig(chunk_size=chunk)
    p = rb.DEFAULT_UNCERTAINTY.sample_chunk(0, chunk, chunk, seed=1)
    real = model.tracking_metrics
    spent = [0.0]

    def timed(*args, **kw):
        t0 = time.perf_counter()
        try:
            return real(*args, **kw)
        finally:
            spent[0] += time.perf_counter() - t0

    def reset():
        spent[0] = 0.0

    times = {(flag, part): [] for flag in (True, False) for part in ("tracking", "evaluate")}
    model.tracking_metrics = timed  # robustness.evaluate looks it up on pmbc.model at call time
    try:
        for flag, seconds in _interleaved_runs(rb.Evaluator(cfg), p, repeats, before=reset):
            times[flag, "evaluate"].append(seconds / chunk)
            times[flag, "tracking"].append(spent[0] / chunk)
    finally:
        model.tracking_metrics = real
    return {key: statistics.median(v) for key, v in times.items()}


_COMPILE_CHILD = r"""
import json, time
t0 = time.perf_counter()
from pmbc import robustness as rb
t1 = time.perf_counter()
p = rb.DEFAULT_UNCERTAINTY.sample_chunk(0, 64, 64, seed=1)
rb.evaluate(rb.Evaluator(rb.SweepConfig(chunk_size=64)), p)
print(json.dumps({"import": t1 - t0, "first": time.perf_counter() - t1}))
"""


def first_call_seconds(cache_dir: str, kernels_on: bool) -> dict:
    """Import and first evaluate of a 64-sample chunk in a fresh process (numba cache in ``cache_dir``)."""
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir, PMBC_KERNELS="1" if kernels_on else "0")
    out = subprocess.run([sys.executable, "-c", _COMPILE_CHILD], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def profile_chunk(chunk: int) -> str:
    cfg = rb.SweepConfig(chunk_size=chunk)
    ev = rb.Evaluator(cfg)
    p = rb.DEFAULT_UNCERTAINTY.sample_chunk(0, chunk, chunk, seed=1)
    rb.evaluate(ev, p)
    prof = cProfile.Profile()
    prof.enable()
    t0 = time.perf_counter()
    rb.evaluate(ev, p)
    total = time.perf_counter() - t0
    prof.disable()
    st = pstats.Stats(prof)
    groups = {
        "ClosedLoop.metrics (poles, peaks, margins)": ("loop.py", "metrics"),
        "tracking_metrics (4 methods; waveforms, stats)": ("scan.py", "tracking_metrics"),
        "  of which inverse FFTs (numpy path)": ("scan.py", "_waveform"),
        "  of which the fused kernel path": ("kernels_scan.py", "tracking_rows"),
        "freqresps (d, S, open_d at 64 harmonics)": ("loop.py", "freqresps"),
        "ClosedLoop construction (2 loops)": ("loop.py", "__post_init__"),
        "Tube.perturbed": ("params.py", "perturbed"),
    }
    lines = [f"profile of one chunk of {chunk} samples: {1e6 * total / chunk:.1f} us/sample "
             "(cProfile overhead included)"]
    for label, (fname, func) in groups.items():
        cum = sum(v[3] for k, v in st.stats.items() if k[0].endswith(fname) and k[2] == func)
        lines.append(f"  {label:<50} {1e6 * cum / chunk:7.1f} us/sample  {100 * cum / total:5.1f} %")
    s = io.StringIO()
    pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(8)
    lines.append("  top functions by own time:")
    lines += ["    " + ln for ln in s.getvalue().splitlines() if ln.strip() and ("/" in ln or "{" in ln)][:8]
    return "\n".join(lines)


_CHILD = r"""
import json, sys, time
from pmbc import robustness as rb
out, samples, jobs, chunk = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
summary = sys.argv[5] == "1"
cfg = rb.SweepConfig(samples=samples, chunk_size=chunk, seed=1, worst_case=False, sensitivity=False)
t0 = time.perf_counter()
run = rb.run_sweep(cfg, out=out, n_jobs=jobs, progress=False)
t1 = time.perf_counter()
if summary:  # the Monte-Carlo statistics of summary.json, as `pmbc sweep` writes them (same streams)
    s = rb.summarise_run(run, cfg, rb.DEFAULT_UNCERTAINTY, n_jobs=jobs)
    assert s["samples"] == samples
print(json.dumps({"seconds": t1 - t0, "summary_seconds": time.perf_counter() - t1, "complete": run.complete}))
"""


def sweep_subprocess(samples: int, jobs: int, chunk: int, summary: bool = True) -> dict:
    """Run a stored sweep (and its summary) in a subprocess; wall time and peak RSS of its process tree."""
    try:
        import psutil
    except ImportError:  # pragma: no cover
        psutil = None
    with tempfile.TemporaryDirectory(prefix="pmbc-bench-") as tmp:
        t0 = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-c", _CHILD, os.path.join(tmp, "run"), str(samples), str(jobs),
                                 str(chunk), "1" if summary else "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        peak_tree = 0
        if psutil is not None:
            root = psutil.Process(proc.pid)
            while proc.poll() is None:
                try:
                    procs = [root] + root.children(recursive=True)
                    peak_tree = max(peak_tree, sum(p.memory_info().rss for p in procs if p.is_running()))
                except psutil.Error:
                    pass
                time.sleep(0.05)
        out, err = proc.communicate()
        wall = time.perf_counter() - t0
        if proc.returncode:
            raise RuntimeError(f"sweep subprocess failed: {err[-2000:]}")
        res = json.loads(out.strip().splitlines()[-1])
        size = sum(os.path.getsize(os.path.join(dp, f)) for dp, _, fs in os.walk(tmp) for f in fs)
    maxrss_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return {"samples": samples, "sweep_seconds": res["seconds"], "summary_seconds": res["summary_seconds"],
            "wall_seconds": wall,
            "samples_per_second": samples / res["seconds"], "peak_tree_rss_mb": peak_tree / 2**20,
            "max_process_rss_mb": maxrss_kb / 1024, "store_mb": size / 2**20}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=100_000, help="samples of the main sweep (0 skips; default 1e5)")
    ap.add_argument("--big", type=int, default=1_000_000, help="samples of the large sweep (0 skips; default 1e6)")
    ap.add_argument("--jobs", type=int, default=2, help="loky workers (default 2)")
    ap.add_argument("--chunk-size", type=int, default=2048)
    ap.add_argument("--baseline-samples", type=int, default=40, help="python-control subset (default 40)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--scaling", type=int, default=1, help="interleaved --jobs 1 / --jobs N sweep pairs "
                    "for the scaling ratio (0 skips; default 1)")
    ap.add_argument("--scaling-samples", type=int, default=None, help="samples of each scaling sweep "
                    "(default --samples)")
    ap.add_argument("--profile", action="store_true", help="print where the time goes in one chunk")
    ap.add_argument("--methods", default=",".join(rb.METHODS), help="comma-separated methods of the "
                    "evaluate timing (default all)")
    ap.add_argument("--tracking", action="store_true", help="only time model.tracking_metrics inside one "
                    "chunk's evaluate, kernels on and off (median of max(--repeats, 5)), then stop")
    args = ap.parse_args(argv)
    if args.tracking:
        reps = max(args.repeats, 5)
        t = tracking_seconds_per_sample(args.chunk_size, reps)
        print(f"tracking_metrics in one chunk of {args.chunk_size} (default methods, one BLAS thread, "
              f"median of {reps}):")
        for flag, label in ((True, "compiled kernels"), (False, "numpy reference ")):
            print(f"  {label}  tracking {1e6 * t[flag, 'tracking']:7.1f} us/sample, whole evaluate "
                  f"{1e6 * t[flag, 'evaluate']:7.1f} us/sample")
        print(f"  kernels vs numpy reference: tracking {t[False, 'tracking'] / t[True, 'tracking']:.2f}x, "
              f"evaluate {t[False, 'evaluate'] / t[True, 'evaluate']:.2f}x")
        return 0

    print(f"pmbc sweep benchmark: {os.cpu_count()} cores, chunk {args.chunk_size}, methods {', '.join(rb.METHODS)}")
    with tempfile.TemporaryDirectory(prefix="pmbc-numba-") as cache:
        cold = first_call_seconds(cache, True)
        warm = first_call_seconds(cache, True)
        ref = first_call_seconds(cache, False)
    print(f"first evaluate in a fresh process: {cold['first']:.1f} s with an empty numba cache (compile), "
          f"{warm['first']:.1f} s with the cache, {ref['first']:.1f} s on the numpy path; "
          f"compile cost {cold['first'] - ref['first']:.1f} s, paid once per machine")
    r = per_sample_rounds(args.baseline_samples, args.chunk_size, args.repeats, tuple(args.methods.split(",")))
    base, ours, ours_numpy = r["base"], r["kernels"], r["numpy"]
    print(f"per-sample timing, one core, {args.repeats} interleaved rounds (python-control loop over "
          f"{args.baseline_samples} tubes, then one chunk of {args.chunk_size} each way; medians):")
    print(f"  python-control loop {1e6 * base:9.1f} us/sample = {1 / base:9.1f} samples/s")
    print(f"  pmbc, kernels      {1e6 * ours:9.1f} us/sample = {1 / ours:9.1f} samples/s  ({args.methods})")
    print(f"  pmbc, numpy path   {1e6 * ours_numpy:9.1f} us/sample  (kernels {ours_numpy / ours:.2f}x faster)")
    print(f"ratio per sample on one core (median of the rounds' ratios): {r['ratio']:.1f}x with kernels "
          f"(rounds {r['ratio_range'][0]:.0f}-{r['ratio_range'][1]:.0f}x), {r['ratio_numpy']:.1f}x numpy "
          "(target >= 300x)")
    if args.profile:
        print(profile_chunk(args.chunk_size))
    if args.scaling and (args.scaling_samples or args.samples):
        walls = {1: [], args.jobs: []}
        n_scal = args.scaling_samples or args.samples
        for _ in range(args.scaling):
            for j in walls:
                r = sweep_subprocess(n_scal, j, args.chunk_size)
                walls[j].append(r["sweep_seconds"] + r["summary_seconds"])
        w1, wj = statistics.median(walls[1]), statistics.median(walls[args.jobs])
        print(f"scaling (sweep + summary), {n_scal:.0e} samples, median of {args.scaling} interleaved: "
              f"--jobs 1 {w1:.1f} s, "
              f"--jobs {args.jobs} {wj:.1f} s; ratio {w1 / wj:.2f}x (target >= 1.8)")
    runs = ([args.samples] if args.samples else []) + ([args.big] if args.big else [])
    for n in runs:
        r = sweep_subprocess(n, args.jobs, args.chunk_size)
        print(f"sweep of {n:.0e} samples, --jobs {args.jobs}: {r['samples_per_second']:9.0f} samples/s, "
              f"sweep {r['sweep_seconds']:.1f} s + summary {r['summary_seconds']:.1f} s (wall incl. start-up "
              f"{r['wall_seconds']:.1f} s), "
              f"ratio vs python-control loop {r['samples_per_second'] * base:.0f}x; "
              f"peak RSS of the process tree {r['peak_tree_rss_mb']:.0f} MB, largest process "
              f"{r['max_process_rss_mb']:.0f} MB; store {r['store_mb']:.0f} MB")
        if n >= 1_000_000:
            verdict = "meets" if r["wall_seconds"] <= 30 else "misses"
            print(f"  1e6 target (<= 30 s wall on 2 cores, Parquet writes and summary included): {verdict} "
                  f"({r['wall_seconds']:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
