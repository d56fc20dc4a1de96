"""Speed of the Monte-Carlo sweep against a plain python-control loop (same run, same metric set).

Baseline (named): for each sample, one at a time, python-control builds the
perturbed tube and the loop (``control.tf``, ``control.feedback``) and
computes the sample table's figures of the default methods the obvious way
(:func:`_baseline_sample`): the verdicts of the tube, the loop and the
calibration loop from ``control.poles``; gain, phase and delay margins from
``control.stability_margins``; modulus and disk margins and the peak-gain
change from ``control.frequency_response`` on a 4000-point grid, both
damping figures on 2000 points of the resonance band; per method the eight
tracking figures from the responses at the scan harmonics (one inverse FFT
per waveform: error, charge, shape error), the calibrated method with its
per-sample reference. That is the "obvious" way to get the same table; the
run first checks that it is the same table (:func:`baseline_agreement`:
equal verdicts, figures equal to rounding or to the grid's resolution).
Until this release the baseline computed a subset (four methods, no
shape-error or calibration figures, no ``damping_v2_db`` or delay margin)
and built each tube by ``control.tf("s")`` algebra, which cost about what
the missing figures cost: 10.6 and 10.5 ms per sample, measured the same
day, so the ratios of the two releases compare.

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
    python benchmarks/bench_sweep.py --scaling 3 --scaling-samples 1000000   # the --jobs ratio at 1e6, 3 pairs
    python benchmarks/bench_sweep.py --profile        # where the time goes in one chunk
    python benchmarks/bench_sweep.py --tracking       # model.tracking_metrics alone, kernels on and off

Targets (issues 5, 16): >= 300x the python-control loop per sample on one core
(compiled kernels of model.kernels; the numpy reference path is timed beside
them); 1e6 samples in <= 30 s wall on 2 cores with --jobs 2 >= 1.8x --jobs 1;
memory bounded by the chunk size. The first-run compile time is printed too.

Bound. Each round also profiles one more chunk and sums the own time of the
calls into pmbc's numba kernels and numpy's FFTs (:func:`compiled_seconds`):
the cost of the evaluate if every line of Python and numpy between the
kernels cost nothing. The python-control loop over that time is the most any
fusion of the remaining glue into compiled code could reach with the present
kernels and figure definitions.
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
from pmbc.model.damping import resonance_band


# ----------------------------------------------------------------------------- baseline
def _waveforms(c, scan):
    """One period of ``sum_k Im(c_k e^{j k w0 t})`` (``c`` at the scan's orders), by one inverse real FFT."""
    N = scan.samples_per_period
    X = np.zeros(N // 2 + 1, complex)
    X[scan.orders] = -0.5j * N * c
    return np.fft.irfft(X, n=N)


def _tracking_figures(r, H, Hq, scan, a):
    """Every tracking figure of the sample table for reference harmonics ``r`` through ``H`` (charge through ``Hq``)."""
    y = r * H
    err = _waveforms(y - a, scan) / scan.amplitude
    q = _waveforms(r * Hq, scan)
    g = float(np.sum(y.real * a) / np.sum(a * a))  # the recalibrated gain g* = <y, f_d> / <f_d, f_d>
    shape = _waveforms(y / g - a, scan) / scan.amplitude
    mask = scan.central_mask
    return {"rms_error": np.sqrt(np.mean(err**2)), "peak_error": np.abs(err).max(),
            "rms_error_central": np.sqrt(np.mean(err[mask] ** 2)), "peak_error_central": np.abs(err[mask]).max(),
            "peak_charge": np.abs(q).max(), "gain_error": g - 1.0,
            "rms_shape_error": np.sqrt(np.mean(shape**2)), "peak_shape_error": np.abs(shape).max()}


def _baseline_sample(lam, gam, zeta, pole, Kc, refs, scan, grid, band_points=2000):
    """The sample table's figures of one tube, the obvious python-control way (grid maxima, FFTs per waveform).

    Every figure ``robustness.evaluate`` reports for the default methods: the verdicts of the open loop,
    the closed loop and the calibration loop from their poles; both damping figures over the resonance
    band and the peak-gain change; gain, phase, modulus, disk and delay margins; the eight tracking
    figures of each method, the calibrated one with its per-sample reference (eq. 5 on the closed
    loop of the calibration tube: nominal drift factors, the sample's piston pole).
    """
    import control

    e = model.PAPER_EMPIRICAL

    def tube(lam, gam, zeta):  # eqs. (3)-(4) from their coefficients, over one common denominator
        Kp, a1, a2, d = gam * lam**2 * e.K, zeta * lam * e.a1, lam**2 * e.a2, gam * e.d
        den = np.array([1.0, a1, a2])
        num_v = np.polyadd([Kp], -d * den)
        if not np.isnan(pole):  # - (Kp / a2 - d) p / (s + p)
            num_v = np.polysub(np.polymul(num_v, [1.0, pole]), (Kp / a2 - d) * pole * den)
            den_v = np.polymul(den, [1.0, pole])
        else:
            den_v = den
        return control.tf(num_v, den_v), control.tf([gam * a2], den), a2

    Gv, Gd, a2 = tube(lam, gam, zeta)
    w = scan.harmonic_rad_s
    a = model.triangle_harmonics(scan)
    out = {"open_stable": bool(np.all(control.poles(Gv).real < 0))}  # the tube's poles (G_dq's among them)
    cl = control.feedback(Gv, Kc, sign=+1)  # r -> v2 closed; its poles are the loop's
    P = control.poles(cl)
    stable = bool(np.all(P.real < 0))
    out["stable"] = stable
    L = -Kc * Gv
    Sens = control.feedback(1, -L, sign=+1)  # 1 / (1 + L)
    Td = Gd * Sens
    mag = lambda H, g: np.abs(np.asarray(control.frequency_response(H, g).complex)).ravel()  # noqa: E731
    if stable:
        gm, pm, _, _, wgc, _ = control.stability_margins(L, returnall=True)
        out["gain_margin"] = float(np.min(gm)) if np.size(gm) else np.inf
        pm, wgc = np.atleast_1d(pm), np.atleast_1d(wgc)
        out["phase_margin_deg"] = float(pm[np.argmin(np.abs(pm))]) if pm.size else np.inf  # smallest |PM|
        out["delay_margin_s"] = float(np.min(np.deg2rad(pm[pm > 0]) / wgc[pm > 0])) if np.any(pm > 0) else np.inf
        # the band is pmbc's definition (the bending mode and the closed-loop modes near it)
        band = np.geomspace(*(float(x[0]) for x in resonance_band(np.sqrt([a2]), P[None, :])), band_points)
        out["damping_db"] = 20 * np.log10(mag(Gd, band).max() / mag(Td, band).max())
        out["damping_v2_db"] = 20 * np.log10(mag(Gv, band).max() / mag(cl, band).max())
        out["peak_gain_change_db"] = 20 * np.log10(mag(Gd, grid).max() / mag(Td, grid).max())
        S = np.asarray(control.frequency_response(Sens, grid).complex).ravel()
        out["modulus_margin"] = 1 / np.abs(S).max()
        out["disk_margin"] = 1 / np.abs(S - 0.5).max()
    Gd_w, Td_w, S_w = Gd(1j * w), Td(1j * w), Sens(1j * w)
    for m, r in refs.items():
        fb = m.startswith("feedback")
        if fb and not stable:
            continue
        if r is None:  # calibrated: eq. (5) on the calibration loop, if it is stable
            Gv_c, Gd_c, _ = tube(1.0, 1.0, 1.0)
            cl_c = control.feedback(Gv_c, Kc, sign=+1)
            out[m + ":calibration_stable"] = bool(np.all(control.poles(cl_c).real < 0))
            if not out[m + ":calibration_stable"]:
                continue
            r = a / (Gd_c(1j * w) / (1 + (-Kc * Gv_c)(1j * w)))
        out[m] = _tracking_figures(r, Td_w if fb else Gd_w, S_w if fb else 1.0, scan, a)
    return out


def _baseline_inputs(n: int):
    """The default sweep's config and nominal design, ``n`` tubes (seed 1) and the rest of
    :func:`_baseline_sample`'s arguments: ``K(s)`` as ``control.tf``, the references, the scan, the grid."""
    import control

    cfg = rb.SweepConfig()
    ev = rb.Evaluator(cfg)
    K = ev.controller
    Kc = control.tf(np.asarray(K.num, float), np.asarray(K.den, float))
    grid = np.concatenate([[0.0], np.logspace(-1, 5, 4000)])
    # None: the calibrated method, whose reference is made per sample
    return cfg, ev, rb.DEFAULT_UNCERTAINTY.sample(n, seed=1), (Kc, dict(ev.references), cfg.scan, grid)


def _baseline_runs(n: int):
    """Yield seconds per sample of the python-control loop over ``n`` tubes, one pass per ``next`` (one BLAS thread)."""
    cfg, ev, p, args = _baseline_inputs(n)
    while True:
        with threadpool_limits(limits=1, user_api="blas"):  # one core means one BLAS thread, for both
            t0 = time.perf_counter()
            for i in range(n):
                _baseline_sample(p.resonance_factor[i], p.gain_factor[i], p.damping_factor[i], p.piston_pole[i],
                                 *args)
            yield (time.perf_counter() - t0) / n


def baseline_agreement(n: int) -> dict:
    """How closely the python-control loop's figures match ``robustness.evaluate`` on the same ``n`` tubes.

    The verdicts, and which figures exist, must be equal; per figure the
    largest difference is returned (in dB for the decibel figures, else
    relative). Grid maxima stand against refined peaks and FFT samples
    against refined crests, so the peak figures differ by the grid's
    resolution: most for the all-frequency peak of a lightly damped open
    loop (``peak_gain_change_db``), which the 4000-point grid can miss by
    more than a decibel.
    """
    cfg, ev, p, args = _baseline_inputs(n)
    tab = rb.evaluate(ev, p)
    methods = cfg.methods
    row = {(int(s), methods[m]): i for i, (s, m) in enumerate(zip(tab["sample"], tab["method"]))}
    verdicts, diffs = 0, {}
    for i in range(n):
        b = _baseline_sample(p.resonance_factor[i], p.gain_factor[i], p.damping_factor[i], p.piston_pole[i], *args)
        for m in methods:
            j = row[(int(p.sample[i]), m)]
            fb = m in rb.config.FEEDBACK_METHODS
            if bool(tab["stable"][j]) != (b["stable"] if fb else b["open_stable"]):
                raise AssertionError(f"tube {i}, {m}: the verdicts differ")
            verdicts += 1
            figs = dict(b.get(m, {}))
            if fb and b["stable"]:
                figs.update({c: b[c] for c in ("damping_db", "damping_v2_db", "peak_gain_change_db",
                                               "modulus_margin", "disk_margin", "gain_margin", "phase_margin_deg",
                                               "delay_margin_s")})
            for c, v in figs.items():
                if np.isfinite(v) != np.isfinite(tab[c][j]):
                    raise AssertionError(f"tube {i}, {m}: {c} is {v} here and {tab[c][j]} in pmbc")
                if np.isfinite(v):  # decibels as a difference in dB, the others relative
                    d = abs(tab[c][j] - v) / (1.0 if c.endswith("_db") else max(abs(v), 1e-12))
                    diffs[c] = max(diffs.get(c, 0.0), float(d))
    return {"verdicts": verdicts, "diffs": diffs}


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
    slow spell of the shared machine hits all three, then profiles one more
    chunk with the kernels for the time inside them (:func:`compiled_seconds`);
    the ratios are taken per round and their medians reported (with the
    medians of the times).
    """
    cfg = rb.SweepConfig(chunk_size=chunk, methods=methods)
    p = rb.DEFAULT_UNCERTAINTY.sample_chunk(0, chunk, chunk, seed=1)
    ev = rb.Evaluator(cfg)
    base, runs = _baseline_runs(n_base), _interleaved_runs(ev, p, repeats)
    rows = []
    for _ in range(repeats):
        b = next(base)
        (f1, t1), (f2, t2) = next(runs), next(runs)
        assert (f1, f2) == (True, False)
        saved = kernels.ENABLED
        kernels.ENABLED = True  # the paused generator left the numpy path on
        try:
            c = compiled_seconds(ev, p)
        finally:
            kernels.ENABLED = saved
        rows.append((b, t1 / chunk, t2 / chunk, c / chunk))
    b, k, n, c = (np.array(v) for v in zip(*rows))
    return {"base": float(np.median(b)), "kernels": float(np.median(k)), "numpy": float(np.median(n)),
            "compiled": float(np.median(c)), "ratio": float(np.median(b / k)),
            "ratio_numpy": float(np.median(b / n)), "ratio_compiled": float(np.median(b / c)),
            "ratio_range": (float(np.min(b / k)), float(np.max(b / k)))}


def _compiled_code_keys() -> set:
    """``(file, line, name)`` of every numba kernel pmbc has loaded: how cProfile names a call to one."""
    keys = set()
    for name, mod in list(sys.modules.items()):
        if name.startswith("pmbc.") and mod is not None:
            for v in vars(mod).values():
                py = getattr(v, "py_func", None)  # a numba dispatcher
                if py is not None and hasattr(v, "signatures"):
                    c = py.__code__
                    keys.add((c.co_filename, c.co_firstlineno, c.co_name))
    return keys


def compiled_seconds(ev, p) -> float:
    """Seconds of one evaluate spent inside the compiled kernels and numpy's FFTs alone.

    The own time (cProfile) of every call into a numba kernel of pmbc and of
    numpy's ``_raw_fft`` (pocketfft's transform), one BLAS thread. It is what
    the evaluate would cost if every line of Python and numpy between the
    kernels cost nothing: a bound on what fusing the rest into compiled code
    could give.
    """
    keys = _compiled_code_keys()
    if not keys:
        raise RuntimeError("no compiled kernel to time: is numba installed?")
    with threadpool_limits(limits=1, user_api="blas"):
        prof = cProfile.Profile()
        prof.enable()
        rb.evaluate(ev, p)
        prof.disable()
    st = pstats.Stats(prof).stats
    return sum(v[2] for k, v in st.items() if k in keys or (k[2] == "_raw_fft" and k[0].endswith("_pocketfft.py")))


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
import gc
gc.freeze()  # and ends as the pmbc console script does (pmbc.reports.cli.entry)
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
    ap.add_argument("--scaling-samples", type=int, nargs="+", default=None, metavar="N",
                    help="sizes of the scaling sweeps, one ratio each (default --samples and --big: the "
                    "target is stated at 1e6, and 1e5 shows what the fixed costs take)")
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
    agree = baseline_agreement(args.baseline_samples)
    print(f"python-control loop against pmbc on the same {args.baseline_samples} tubes: {agree['verdicts']} "
          "verdicts equal; largest difference per figure (dB for *_db, else relative): "
          + ", ".join(f"{c} {d:.1g}" for c, d in sorted(agree["diffs"].items())))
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
    print(f"  of which inside the compiled kernels and FFTs (cProfile own time): {1e6 * r['compiled']:.1f} us/sample; "
          f"with every line of Python and numpy between them removed, at most {r['ratio_compiled']:.0f}x")
    if args.profile:
        print(profile_chunk(args.chunk_size))
    sizes = args.scaling_samples or [n for n in (args.samples, args.big) if n]
    for n_scal in sizes if args.scaling else ():
        walls = {1: [], args.jobs: []}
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
