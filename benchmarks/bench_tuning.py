"""Speed of tuning: CasADi/IPOPT (with verification) against differential evolution on the same problem.

Baseline: ``scipy.optimize.differential_evolution`` over the same box of
``(ln g, ln r_c/r, ln alpha)``, maximising the same objective (the worst
tip-displacement damping) under the same constraints (decay rate, modulus,
gain and phase margins) in penalty form, in three variants:

1. on the model core's figures (``ClosedLoop.metrics``: refined peaks, exact
   margins), one candidate per call as scipy does by default;
2. the same, vectorised over DE's population (one batched call per generation);
3. on the numpy path of the tuner's own grid formulas (the solver's frequency
   grid, Hurwitz tests of the gain- and phase-shifted loops), vectorised.

Every optimum is then measured by the model core (refined peaks, exact margins).

Targets (issue 4): nominal tuning <= 0.5 s including verification and >= 10x
faster than DE to the same optimum within 0.05 dB; robust tuning over 64
tubes <= 10 s.

Run: ``python benchmarks/bench_tuning.py [--repeats 5] [--de-repeats 2] [--skip-robust]``
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np
from scipy.optimize import differential_evolution

from pmbc import model
from pmbc import tuning
from pmbc.tuning import formulas as fm
from pmbc.tuning.nlp import PlantSet, _complex_roots
from pmbc.tuning.spec import solver_grid
from pmbc.tuning.verify import evaluate, verify

PENALTY = 100.0  # dB per unit of (log-ratio or Hurwitz) violation


def penalised(U: np.ndarray, plants: PlantSet, spec: tuning.TuningSpec, z: np.ndarray) -> np.ndarray:
    """-(worst damping on the grid, dB) + PENALTY * violations, for a population ``U (S, 3)``."""
    u = [U[:, i, None] for i in range(3)]
    NK, DK = fm.controller_polys(u, plants.nominal, spec.c_t)
    cols = [[M[:, j] for j in range(M.shape[1])] for M in (plants.D, plants.Nv, plants.Nd)]
    A, B, char_z, Td, KS = fm.loop_polys(NK, DK, *cols, spec.feedback_sign, plants.w0)
    S = U.shape[0]
    shape = (S, plants.n)
    with np.errstate(all="ignore"):
        lT, lS, _ = fm.frequency_terms(*[[np.asarray(c)[..., None] for c in q] for q in (char_z, A, Td, KS)], z)
        peak = np.max(lT - 2 * np.log(plants.open_peak)[None, :, None], axis=(1, 2))
        damping = -10 * peak / math.log(10)
        viol = np.maximum(np.max(lS, axis=(1, 2)) + 2 * math.log(spec.min_modulus_margin), 0.0)
        char = np.stack([np.broadcast_to(c, shape) for c in char_z], -1)
        poles = np.linalg.eigvals(_companion(char))
        viol += np.maximum(np.max(poles.real, axis=(1, 2)) * plants.w0 + spec.min_decay_rate, 0.0) / plants.w0
        gm = spec.min_gain_margin
        for k in (1 / gm, gm):
            fam = np.stack([np.broadcast_to(c, shape) for c in fm.gain_poly(A, B, k)], -1)
            viol += np.maximum(np.max(np.linalg.eigvals(_companion(fam)).real, axis=(1, 2)), 0.0)
        re, im = fm.phase_poly(A, B, math.radians(spec.min_phase_margin_deg))
        fam = np.stack([np.broadcast_to(c, shape) for c in re], -1) + 1j * np.stack(
            [np.broadcast_to(c, shape) for c in im], -1)
        viol += np.maximum(np.max(_complex_roots(fam).real, axis=(1, 2)), 0.0)
    f = -damping + PENALTY * viol
    return np.where(np.isfinite(f), f, 1e6)


def penalised_model(U: np.ndarray, plants: PlantSet, spec: tuning.TuningSpec) -> np.ndarray:
    """The same penalty on the model core's own figures (refined peaks, exact margins) for ``U (S, 3)``."""
    nom = plants.nominal
    K = model.controller_chain(nom.k, nom.k0, nom.m, nom.r, *np.exp(U.T), spec.c_t)["K"]
    m = model.ClosedLoop(plants.tubes.perturbed(gain_factor=np.ones(U.shape[0])), K, sign=spec.feedback_sign) \
        .metrics(extended=False)
    mg = m.margins
    with np.errstate(invalid="ignore"):
        viol = (np.maximum(spec.min_modulus_margin - mg.modulus_margin, 0) / spec.min_modulus_margin
                + np.maximum(spec.min_gain_margin_db - np.abs(mg.gain_margin_db), 0) / spec.min_gain_margin_db
                + np.maximum(spec.min_phase_margin_deg - np.abs(mg.phase_margin_deg), 0) / spec.min_phase_margin_deg
                + np.maximum(spec.min_decay_rate + m.max_real_pole, 0) / plants.w0)
        f = -m.damping_db + PENALTY * viol
    return np.where(m.stable & np.isfinite(f), f, 1e6)


def _companion(C: np.ndarray) -> np.ndarray:
    m = C.shape[-1] - 1
    comp = np.zeros(C.shape[:-1] + (m, m))
    comp[..., 0, :] = -C[..., 1:] / C[..., :1]
    i = np.arange(m - 1)
    comp[..., i + 1, i] = 1.0
    return comp


def run_de(plants, spec, seed, on_model=False, vectorized=True):
    lo, hi = spec.log_bounds
    z = solver_grid(spec)
    count = {"n": 0}

    def f(X):  # X: (3, S) with vectorized=True, (3,) otherwise
        X = np.asarray(X, float).reshape(3, -1)
        count["n"] += X.shape[1]
        out = penalised_model(X.T, plants, spec) if on_model else penalised(X.T, plants, spec, z)
        return out if vectorized else float(out[0])

    t0 = time.perf_counter()
    res = differential_evolution(f, list(zip(lo, hi)), seed=seed, vectorized=vectorized,
                                 updating="deferred" if vectorized else "immediate",
                                 popsize=15, maxiter=1000, tol=1e-10, atol=0.0, polish=False)
    seconds = time.perf_counter() - t0
    design = model.Design(*np.exp(res.x), c_t=spec.c_t)
    ev = evaluate([design], plants, spec)
    ver = verify(ev, 0, spec)
    return {"seconds": seconds, "nfev": count["n"], "design": design, "grid_damping_db": -res.fun,
            "damping_db": float(ev.damping_db[0, 0]), "meets_spec": all(c.satisfied for c in ver.checks),
            "nit": res.nit}


def median_time(fn, repeats):
    out, times = None, []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--de-repeats", type=int, default=2)
    ap.add_argument("--skip-robust", action="store_true")
    args = ap.parse_args(argv)
    spec = tuning.TuningSpec()
    tube = model.PAPER_TUBE
    plants = PlantSet.build(tube, tube.params)

    t0 = time.perf_counter()
    r = tuning.tune(tube, spec)
    cold = time.perf_counter() - t0
    warm, r = median_time(lambda: tuning.tune(tube, spec), args.repeats)
    print("nominal tuning (eq. 4 tube, default spec: modulus >= 0.5, GM >= 6 dB, PM >= 45 deg, decay >= 0.1/s)")
    print(f"  CasADi/IPOPT, {spec.n_starts} starts + verification + exchange: cold {cold:.3f} s (builds the NLP), "
          f"warm median {warm:.3f} s over {args.repeats}")
    print(f"    IPOPT iterations {sum(s.iterations for s in r.starts)}, constraint evaluations {r.solver.evaluations} "
          f"(each over {r.solver.grid_points} frequencies), exchange rounds {r.solver.exchange_rounds}")
    print(f"    optimum g = {r.design.g:.4g}, r_c/r = {r.design.r_c_over_r:.4g}, alpha = {r.design.alpha:.4g} rad/s: "
          f"{r.objective_value:.4f} dB verified (paper: 23.47 dB)")

    targets = []
    variants = (
        ("the model core's figures (ClosedLoop.metrics), one candidate per call (scipy's default)", True, False, 1),
        ("the model core's figures (ClosedLoop.metrics, refined peaks, exact margins), vectorised over the "
         "population", True, True, args.de_repeats),
        ("the solver's grid formulas (numpy path of tuning.formulas), vectorised over the population", False, True,
         args.de_repeats),
    )
    for label, on_model, vectorized, repeats in variants:
        de_runs = [run_de(plants, spec, seed, on_model, vectorized) for seed in range(repeats)]
        de_t = statistics.median(d["seconds"] for d in de_runs)
        print(f"  differential evolution (population 45), penalty on {label}: median {de_t:.3f} s "
              f"over {len(de_runs)} runs")
        for d in de_runs:
            gap = r.objective_value - d["damping_db"]
            print(f"    {d['seconds']:.3f} s, {d['nfev']} evaluations ({d['nit']} generations): "
                  f"g = {d['design'].g:.4g}, r_c/r = {d['design'].r_c_over_r:.4g}, alpha = {d['design'].alpha:.4g}; "
                  f"{d['damping_db']:.4f} dB by the model core, {gap:+.4f} dB below IPOPT's, "
                  f"constraints {'met' if d['meets_spec'] else 'VIOLATED'}")
        same = all(abs(r.objective_value - d["damping_db"]) <= 0.05 and d["meets_spec"] for d in de_runs)
        print(f"    ratio DE / IPOPT: {de_t / warm:.1f}x warm, {de_t / cold:.1f}x cold; "
              f"same optimum within 0.05 dB: {'yes' if same else 'no'}")
        targets.append(de_t / warm)
    print(f"  targets: <= 0.5 s {'met' if warm <= 0.5 else 'MISSED'} ({warm:.3f} s warm, {cold:.3f} s cold); "
          f">= 10x DE: {', '.join(('met' if t >= 10 else 'MISSED') + f' ({t:.1f}x)' for t in targets)}")

    if not args.skip_robust:
        sc = tuning.scenario_box(tube, points_per_axis=4)
        t0 = time.perf_counter()
        rr = tuning.tune_robust(sc, spec)
        t_rob = time.perf_counter() - t0
        print(f"robust tuning over {sc.size} tubes (resonance 0.95-1.05, gain 0.8-1.2, piston pole 1-100 rad/s): "
              f"{t_rob:.2f} s (cold, target <= 10 s {'met' if t_rob <= 10 else 'MISSED'})")
        print(f"    worst-case damping {rr.objective_value:.4f} dB at g = {rr.design.g:.4g}, "
              f"r_c/r = {rr.design.r_c_over_r:.4g}, alpha = {rr.design.alpha:.4g}; solver saw {rr.solver.tubes_seen} "
              f"tubes, {rr.solver.exchange_rounds} exchange rounds, build {rr.solver.build_seconds:.2f} s")


if __name__ == "__main__":
    main()
