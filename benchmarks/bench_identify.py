"""Benchmark: fitting eq. (4) to a 2,000-point FRF.

Measured in the same run, medians over repeats:

- pmbc: :func:`model.identify.fit_empirical` with its defaults (Levy /
  Sanathanan-Koerner linear start, log-scaled parameters, analytic Jacobian,
  relative weights reweighted to a fixed point, then standard errors and
  diagnostics). Its time includes all of that.
- baseline: a plain ``scipy.optimize.least_squares`` on the weighted complex
  residual ``[Re r, Im r]``, ``r = v (G(theta) - G_data)``, in the raw
  parameters (no scaling, finite-difference Jacobian, default tolerances) from
  the naive default start below. It is given pmbc's final weights
  ``v = 1/|G_fit|`` for free, so that both minimise the same objective and
  "the same optimum" is well defined.

The naive default start (what one writes without a linear start): the
resonance at the magnitude peak, ``a2 = w_peak^2``; a textbook damping ratio
of 5 %, ``a1 = 0.1 w_peak``; the gain that matches the peak height,
``K = |G|_max a1 w_peak``; no feedthrough, ``d = 0``.

Two more rows separate the two ingredients: the plain solver from the linear
start (what scaling buys), and pmbc's scaled solver from the naive start
(what the linear start buys).

Run: ``python benchmarks/bench_identify.py [--repeats N]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.optimize import least_squares

from pmbc.model.identify import eq4_response, fit_empirical, frequency_grid, linear_start, synthetic_frf

N_POINTS = 2000


def naive_start(data) -> np.ndarray:
    """The baseline's start, documented in the module docstring."""
    mag = np.abs(data.response)
    i = int(np.argmax(mag))
    wp = data.w_rad_s[i]
    a1 = 2 * 0.05 * wp
    return np.array([mag[i] * a1 * wp, a1, wp * wp, 0.0])


def plain_fit(data, v, x0):
    w, g = data.w_rad_s, data.response

    def fun(theta):
        r = v * (eq4_response(theta, w) - g)
        return np.concatenate([r.real, r.imag])

    res = least_squares(fun, x0)
    return res.x, res


def timed(fn, repeats):
    fn()  # warm-up (imports, caches)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def cost(data, v, theta):
    r = v * (eq4_response(theta, data.w_rad_s) - data.response)
    return 0.5 * float(np.sum(np.abs(r) ** 2))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=21)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--realisations", type=int, default=20)
    args = ap.parse_args(argv)

    data = synthetic_frf(freq_hz=frequency_grid(n_points=N_POINTS), noise=0.01, seed=args.seed)
    t_ours, ours = timed(lambda: fit_empirical(data), args.repeats)
    theta_ours = np.array([ours.params[n] for n in ("K", "a1", "a2", "d")])
    mag = np.abs(eq4_response(theta_ours, data.w_rad_s))
    v = 1.0 / np.maximum(mag, 1e-6 * mag.max())
    c_ours = cost(data, v, theta_ours)

    x_naive = naive_start(data)
    x_linear = linear_start(data, 1.0 / np.abs(data.response))[0]
    rows = [("pmbc fit_empirical (linear start + scaling)", t_ours, theta_ours, ours.converged, ours.iterations)]
    t_base, (theta_b, res_b) = timed(lambda: plain_fit(data, v, x_naive), args.repeats)
    rows.append(("baseline: plain least_squares, naive start", t_base, theta_b, res_b.status > 0, res_b.nfev))
    t, (th, res) = timed(lambda: plain_fit(data, v, x_linear), args.repeats)
    rows.append(("plain least_squares, linear start", t, th, res.status > 0, res.nfev))
    t, r = timed(lambda: fit_empirical(data, start=x_naive), args.repeats)
    rows.append(("pmbc scaled solver, naive start", t, np.array([r.params[n] for n in ("K", "a1", "a2", "d")]),
                 r.converged, r.iterations))

    print(f"fit of eq. (4) to a {N_POINTS}-point FRF (1 % noise, seed {args.seed}), "
          f"median of {args.repeats} runs")
    print(f"naive start: K={x_naive[0]:.4g} a1={x_naive[1]:.4g} a2={x_naive[2]:.4g} d={x_naive[3]:.4g}")
    print(f"{'method':<46} {'time ms':>9} {'nfev':>5} {'converged':>9} {'same optimum':>12} {'cost/pmbc':>10}")
    for name, t, th, conv, nfev in rows:
        same = bool(np.all(np.abs(th / theta_ours - 1) < 1e-6))
        print(f"{name:<46} {1e3 * t:9.2f} {nfev:5d} {str(bool(conv)):>9} {str(same):>12} "
              f"{cost(data, v, th) / c_ours:10.4g}")
    same_b = bool(np.all(np.abs(theta_b / theta_ours - 1) < 1e-6))
    print(f"\npmbc {1e3 * t_ours:.2f} ms vs baseline {1e3 * t_base:.2f} ms: ratio baseline/pmbc = "
          f"{t_base / t_ours:.3g} (pmbc {'faster' if t_ours < t_base else 'slower'}); baseline converged: "
          f"{res_b.status > 0} ({res_b.message}); same optimum as pmbc: {same_b}")
    if not same_b:
        rel = theta_b / theta_ours - 1
        print("baseline minus pmbc (relative): " + ", ".join(
            f"{n} {x:+.3g}" for n, x in zip(("K", "a1", "a2", "d"), rel)))

    # How often does each reach the optimum? Other noise realisations, same grid.
    hits_b = hits_ours = 0
    for seed in range(args.seed + 1, args.seed + 1 + args.realisations):
        d = synthetic_frf(freq_hz=data.freq_hz, noise=0.01, seed=seed)
        r = fit_empirical(d)
        th = np.array([r.params[n] for n in ("K", "a1", "a2", "d")])
        m = np.abs(eq4_response(th, d.w_rad_s))
        vb = 1.0 / np.maximum(m, 1e-6 * m.max())
        tb = plain_fit(d, vb, naive_start(d))[0]
        # the reference minimum: the plain solver polishing pmbc's answer
        best = min(cost(d, vb, th), cost(d, vb, plain_fit(d, vb, th)[0]))
        hits_ours += cost(d, vb, th) <= best * (1 + 1e-9)
        hits_b += cost(d, vb, tb) <= best * (1 + 1e-9)
    print(f"over {args.realisations} more noise realisations the minimum was reached by pmbc in {hits_ours}, "
          f"by the baseline in {hits_b}")


if __name__ == "__main__":
    main()
