"""Speed of the loop side of one sweep chunk: the pieces issue 16 names, each against a named baseline in the same run.

Baselines (named, measured in this run, one core, median of ``--repeats``):

- ``freqresps`` (``d``, ``S``, ``open_d`` at the scan harmonics): the compiled
  pass (:func:`model.loop._freqresps_kernel`) against the numpy reference
  path of the same method (``kernels.ENABLED = False``);
- the calibration loop's verdict: the Routh-Hurwitz test
  (:attr:`model.ClosedLoop.hurwitz_stable`) against the poles' verdict
  (:attr:`model.ClosedLoop.stable`, companion eigenvalues) of a fresh loop;
- the whole ``robustness.evaluate`` of the chunk, kernels on and off.

Run::

    python benchmarks/bench_loop_side.py                  # chunk of 2048, default methods
    python benchmarks/bench_loop_side.py --samples 4096 --repeats 9
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from threadpoolctl import threadpool_limits

from pmbc import model
from pmbc import robustness as rb
from pmbc.model import kernels


def _median_ms(fn, repeats: int) -> float:
    fn()  # warm-up (and compile)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def _with_kernels(flag: bool, fn):
    def run():
        saved = kernels.ENABLED
        kernels.ENABLED = flag
        try:
            return fn()
        finally:
            kernels.ENABLED = saved
    return run


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=2048, help="samples in the chunk (default 2048)")
    ap.add_argument("--repeats", type=int, default=7, help="timed runs per figure (median; default 7)")
    args = ap.parse_args(argv)
    n = args.samples
    cfg = rb.SweepConfig(chunk_size=n)
    ev = rb.Evaluator(cfg)
    p = rb.DEFAULT_UNCERTAINTY.sample_chunk(0, n, n, seed=1)
    q = p.take(np.flatnonzero(~np.isnan(p.piston_pole)))
    batch = cfg.tube.perturbed(resonance_factor=q.resonance_factor, gain_factor=q.gain_factor,
                               damping_factor=q.damping_factor, feedthrough_factor=q.feedthrough_factor,
                               piston_pole=q.piston_pole)
    cal = cfg.tube.perturbed(feedthrough_factor=q.feedthrough_factor, piston_pole=q.piston_pole)
    loop = model.ClosedLoop(batch, ev.controller, cfg.feedback_sign)
    w = cfg.scan.harmonic_rad_s
    outs = ("d", "S", "open_d")
    rows = []
    with threadpool_limits(limits=1, user_api="blas"):  # as in a sweep worker
        fr = {flag: _median_ms(_with_kernels(flag, lambda: loop.freqresps(outs, w)), args.repeats)
              for flag in (True, False)}
        rows.append(("freqresps d, S, open_d", fr[True], "numpy path", fr[False]))
        hz = _median_ms(lambda: model.ClosedLoop(cal, ev.controller, cfg.feedback_sign).hurwitz_stable, args.repeats)
        po = _median_ms(lambda: model.ClosedLoop(cal, ev.controller, cfg.feedback_sign).stable, args.repeats)
        rows.append(("calibration verdict (Routh-Hurwitz)", hz, "poles' verdict", po))
        evs = {flag: _median_ms(_with_kernels(flag, lambda: rb.evaluate(ev, p)), args.repeats) for flag in (True, False)}
        rows.append(("whole evaluate", evs[True], "numpy path", evs[False]))
    print(f"loop side of one chunk of {n} samples ({len(q)} with a piston pole), one core, median of {args.repeats}:")
    for name, t, base, t_base in rows:
        print(f"  {name:38s} {t:8.2f} ms = {1e3 * t / n:6.2f} us/sample   {base}: {t_base:8.2f} ms   "
              f"ratio {t_base / t:5.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
