"""Time to a certified 1 % gap on the robust stability margin k* (issue 14).

pmbc: :func:`robustness.certify.stability_margin` for the paper's design over
the default 4-parameter box (resonance, gain, damping, piston pole), tol 0.01:
a certified lower bound and a pole-verified destabilising tube.

Baseline (named, same run): the Monte-Carlo answer to the weaker question
"is any of 10^5 random tubes of the box unstable?" -- one batched
:class:`model.ClosedLoop` over 10^5 tubes and its pole verdict. It proves
nothing about the tubes it did not draw; the ratio says what the guarantee
costs against it.

Run::

    python benchmarks/bench_certify.py            # median of 5 runs
    python benchmarks/bench_certify.py --runs 3

Target (issue 14): <= 10 s to the 1 % gap on this machine.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from threadpoolctl import threadpool_limits

from pmbc import model
from pmbc import robustness as rb
from pmbc.robustness.certify import stability_margin


def _monte_carlo(n: int) -> int:
    p = rb.Uncertainty().sample(n, seed=0)
    tubes = model.PAPER_TUBE.perturbed(resonance_factor=p.resonance_factor, gain_factor=p.gain_factor,
                                       damping_factor=p.damping_factor, piston_pole=p.piston_pole)
    loop = model.ClosedLoop(tubes, model.controller(model.PAPER_DESIGN, model.PAPER_PHYSICAL), 1)
    return int(np.sum(~loop.stable))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--samples", type=int, default=100_000, help="Monte-Carlo baseline samples")
    args = ap.parse_args()
    cert, mc = [], []
    with threadpool_limits(1):  # tiny matrices: BLAS threads only spin
        for _ in range(args.runs):
            t = time.perf_counter()
            m = stability_margin(model.PAPER_DESIGN, rb.Uncertainty(), tol=0.01)
            cert.append(time.perf_counter() - t)
            t = time.perf_counter()
            n_unstable = _monte_carlo(args.samples)
            mc.append(time.perf_counter() - t)
    tc, tm = statistics.median(cert), statistics.median(mc)
    print(f"paper design, default 4-parameter box, tol 0.01 (median of {args.runs} runs, one BLAS thread)")
    print(f"  certified k* in [{m.lower:.5f}, {m.upper:.5f}]  gap {100 * m.gap:.2f} %  status {m.status}")
    print(f"  boxes processed {m.boxes}  branch-and-bound passes {m.passes}  closed loops built {m.evaluations}")
    print(f"  pmbc certify: {tc:.3f} s  (target <= 10 s: {'met' if tc <= 10 else 'MISSED'})")
    print(f"  baseline Monte-Carlo, {args.samples} tubes, pole verdict only: {tm:.3f} s "
          f"({n_unstable} unstable, no guarantee)")
    print(f"  ratio certify / Monte-Carlo: {tc / tm:.2f}")


if __name__ == "__main__":
    main()
