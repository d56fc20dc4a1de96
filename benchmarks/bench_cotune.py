"""Speed of co-tuning (tuning.cotune) and of the Pareto front (tuning.pareto).

Lines:

1. co-tuning over the 27 scenario tubes of :func:`tuning.scenario_box`
   (inner knobs and the integral gain), including the model core's
   verification on every tube; target <= 15 s;
2. baseline on the same problem: ``scipy.optimize.differential_evolution``
   over the same box of ``(ln g, ln r_c/r, ln alpha, ln k_i)``, minimising the
   same worst-case rms error with the same verified constraints (stability,
   decay rate, modulus margins of both loops) as penalties, every candidate
   evaluated by the model core (:func:`tuning.cotune.verify`); it stops when
   its best point is within 1 % of the co-tuned worst-case rms error (time to
   the same optimum) or after ``--de-maxiter`` generations (then the line
   says so and gives the gap);
3. the Pareto front of 8 points of the two-loop structure; target <= 60 s.

Each line is a median over ``--repeats`` runs (default 1: the runs take tens
of seconds on a shared machine); the ratio is baseline / co-tuning.

Run: ``python benchmarks/bench_cotune.py [--repeats 1] [--de-maxiter 40] [--skip-pareto]``
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np
from scipy.optimize import differential_evolution

from pmbc import model, tuning
from pmbc.model.twoloop import OuterLoop, TrackingDesign
from pmbc.tuning.cotune import CotuneSpec, cotune, verify
from pmbc.tuning.pareto import pareto_front

PENALTY = 10.0


def _de_objective(spec, scen, scan):
    def f(v):
        g, rcr, alpha, k_i = np.exp(v)
        d = TrackingDesign(model.Design(g=g, r_c_over_r=rcr, alpha=alpha), OuterLoop("integral", k_i=k_i),
                           spec.feedback_sign)
        ver = verify(d, scen, spec, scan)
        wc = ver["worst_case"]
        if not wc["stable"]:
            return 1e3
        pen = 0.0
        pl = ver["per_loop"]
        pen += max(0.0, math.log(spec.min_outer_modulus_margin / pl["outer"]["modulus_margin"]))
        pen += max(0.0, math.log(spec.min_inner_modulus_margin / pl["inner"]["modulus_margin"]))
        pen += max(0.0, (-spec.min_decay_rate - wc["max_real_pole"]) / spec.min_decay_rate)
        return wc["rms_error"] + PENALTY * pen
    return f


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--de-maxiter", type=int, default=40)
    ap.add_argument("--skip-pareto", action="store_true")
    a = ap.parse_args()
    scen = tuning.scenario_box(model.PAPER_TUBE)
    scan = model.PAPER_SCAN
    robust = tuning.tune_robust(scen)
    spec = CotuneSpec(n_starts=1)

    times, res = [], None
    for _ in range(a.repeats):
        t = time.perf_counter()
        res = cotune(scen, spec, start=robust.design)
        times.append(time.perf_counter() - t)
    t_co = statistics.median(times)
    print(f"cotune 27 tubes (incl. verification): {t_co:.2f} s  worst rms {res.worst_rms_error:.4%}  "
          f"median {res.median_rms_error:.4%}  damping {res.damping_db:.2f} dB  "
          f"IPOPT {res.solver['status']} in {res.solver['iterations']} iterations "
          f"(build {res.solver['build_seconds']:.2f} s)  [target <= 15 s]")

    lo = np.log([spec.g_bounds[0], spec.r_c_over_r_bounds[0], spec.alpha_bounds[0], spec.k_i_bounds[0]])
    hi = np.log([spec.g_bounds[1], spec.r_c_over_r_bounds[1], spec.alpha_bounds[1], spec.k_i_bounds[1]])
    d0 = robust.design
    x0 = np.log([d0.g, d0.r_c_over_r, d0.alpha, 100.0])
    times, de = [], None
    fun = _de_objective(spec, scen, scan)
    target = 1.01 * res.worst_rms_error

    def reached(intermediate_result):
        return intermediate_result.fun <= target

    for _ in range(a.repeats):
        t = time.perf_counter()
        de = differential_evolution(fun, list(zip(lo, hi)), x0=x0, seed=0, maxiter=a.de_maxiter, popsize=6,
                                    polish=False, tol=0.0, callback=reached)
        times.append(time.perf_counter() - t)
    t_de = statistics.median(times)
    g, rcr, alpha, k_i = np.exp(de.x)
    ver = verify(TrackingDesign(model.Design(g=g, r_c_over_r=rcr, alpha=alpha), OuterLoop("integral", k_i=k_i)),
                 scen, spec, scan)
    wc = ver["worst_case"]
    hit = wc["rms_error"] <= target
    print(f"baseline scipy differential_evolution ({de.nfev} model evaluations, {de.nit} generations, "
          f"{'reached' if hit else 'did NOT reach'} the co-tuned optimum + 1 %): "
          f"{t_de:.2f} s  worst rms {wc['rms_error']:.4%}  verified {ver['verified']} "
          f"({ver['reason'] or 'all constraints met'})")
    print(f"ratio DE / cotune: {t_de / t_co:.2f}x  (objective gap DE - cotune: "
          f"{(wc['rms_error'] - res.worst_rms_error) * 100:+.3f} percentage points)")

    if not a.skip_pareto:
        times, front = [], None
        for _ in range(a.repeats):
            t = time.perf_counter()
            front = pareto_front(scen, "tracking", 8, robust=robust, spec=spec)
            times.append(time.perf_counter() - t)
        pts = ", ".join(f"({p.damping_db:.2f} dB, {p.worst_rms_error:.3%})" for p in front.points)
        print(f"pareto front 8 points (two-loop): {statistics.median(times):.2f} s  kept {len(front.points)}, "
              f"dropped {len(front.dropped)}: {pts}  [target <= 60 s]")


if __name__ == "__main__":
    main()
