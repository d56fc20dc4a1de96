"""Speed of robust input shaping: working set and full vectorised SOCP against a per-tube-loop build.

Problem: 64 input harmonics (40 Hz triangle up to order 127), training tubes
drawn with resonance +-5 %, damping x0.5-2 and the piston pole 1-100 rad/s
(gain fixed), worst-case shape error, open loop, CLARABEL.

Three ways to the same optimum (same run, same tubes, same solver):

- ``design_shaping`` as shipped: the full program over all tubes at once,
  built from stacked matrices (the target is on this one);
- the worst-case program solved on a growing working set of the worst tubes
  (``ShapingSpec(working_set=True)``), for both errors;
- at 200 tubes, the textbook cvxpy build: one complex-affine expression and
  one norm per tube in a Python loop, minimising ``max_i ||c H_i - g_i a||``
  with the same least-squares gains ``g_i >= 1``.

The optima are compared (they must agree).

Targets (issue 12): 200 tubes <= 2 s (build + solve); 1000 tubes reported;
verification on 2000 fresh tubes (model core: exact steady state) reported.

Run: ``python benchmarks/bench_shaping.py [--repeats 3]``
"""

from __future__ import annotations

import argparse
import statistics
import time

import cvxpy as cp
import numpy as np

from pmbc import model
from pmbc.model.feedforward import shape_figures
from pmbc.tuning.shaping import ShapingSpec, design_shaping, loop_responses, verify_shaping

SCAN = model.PAPER_SCAN
NOM = model.PAPER_TUBE


def drift(n: int, seed: int) -> model.Tube:
    rng = np.random.default_rng(seed)
    return NOM.perturbed(resonance_factor=rng.uniform(0.95, 1.05, n),
                         damping_factor=np.exp(rng.uniform(np.log(0.5), np.log(2.0), n)),
                         piston_pole=np.exp(rng.uniform(0.0, np.log(100.0), n)))


def loop_build(tubes: model.Tube) -> tuple[float, float]:
    """Baseline: the same program, one expression per tube. Returns (seconds, worst shape error)."""
    t0 = time.perf_counter()
    H, _, _ = loop_responses(tubes, SCAN)
    a = model.triangle_harmonics(SCAN) / SCAN.amplitude
    Hn, _, _ = loop_responses(NOM, SCAN)
    s = abs(a[0] / Hn[0, 0])
    c = cp.Variable(a.size, complex=True)
    t = cp.Variable()
    cons = []
    for Hi in H:
        y = cp.multiply(Hi * s, c)
        g = cp.real(a @ y) / (a @ a)
        cons += [g >= 1, cp.norm(y - g * a, 2) / np.sqrt(2) <= t]
    cp.Problem(cp.Minimize(t), cons).solve(solver="CLARABEL")
    seconds = time.perf_counter() - t0
    y = (c.value * s * SCAN.amplitude)[None, :] * H
    return seconds, float(np.max(shape_figures(y, SCAN).rms_shape_error))


def median_time(fn, repeats: int):
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    spec = ShapingSpec(objective="worst", error="shape")
    fresh = drift(2000, 1)
    print(f"robust shaping, {SCAN.orders.size} harmonics, worst-case shape error, CLARABEL "
          f"(median of {args.repeats})")
    for n in (200, 1000):
        train = drift(n, 0)
        sec, res = median_time(lambda: design_shaping(train, NOM, SCAN, spec), args.repeats if n <= 200 else 1)
        vsec, ver = median_time(lambda: verify_shaping(res, fresh), args.repeats)
        target = f" (target <= 2 s: {'met' if sec <= 2 else 'MISSED'})" if n == 200 else ""
        print(f"  {n:5d} tubes: full program {sec:6.2f} s{target}; worst shape error {100 * res.objective_value:.3f} % "
              f"vs eq. (5) {100 * res.objective_eq5:.3f} %; verification on {ver.n} fresh tubes {vsec:.2f} s "
              f"(max {100 * ver.robust.max:.3f} % vs {100 * ver.eq5.max:.3f} %)")
        for err in ("shape", "absolute"):
            sp_full = spec.replace(error=err)
            fsec, full = (sec, res) if err == "shape" else median_time(
                lambda: design_shaping(train, NOM, SCAN, sp_full), args.repeats if n <= 200 else 1)
            wsec, ws = median_time(lambda: design_shaping(train, NOM, SCAN, sp_full.replace(working_set=True)),
                                   args.repeats)
            print(f"         {err:8s} error: working set {wsec:6.2f} s ({ws.n_solves} solves, {ws.n_working} tubes) vs "
                  f"full {fsec:6.2f} s: ratio full / working set = {fsec / wsec:.1f}x, optima agree to "
                  f"{abs(ws.objective_value / full.objective_value - 1):.1e}")
        if n == 200:
            bsec, bworst = loop_build(train)
            print(f"         per-tube loop build: {bsec:6.2f} s (worst {100 * bworst:.3f} %, agrees to "
                  f"{abs(bworst / res.objective_value - 1):.1e}); ratio loop build / full program = "
                  f"{bsec / sec:.1f}x")

if __name__ == "__main__":
    main()
