"""Shared fixtures: random perturbed loops for cross-checks against python-control."""

import numpy as np
import pytest

from pmbc import model


def random_loops(n: int, seed: int, piston: bool = True):
    """A batch of ``n`` perturbed tubes, each with its own random design (sign +1)."""
    rng = np.random.default_rng(seed)
    tubes = model.PAPER_TUBE.perturbed(
        resonance_factor=rng.uniform(0.9, 1.1, n),
        gain_factor=rng.uniform(0.5, 1.5, n),
        damping_factor=np.exp(rng.uniform(np.log(0.3), np.log(3.0), n)),
        piston_pole=np.exp(rng.uniform(0.0, np.log(300.0), n)) if piston else None,
    )
    P = model.PAPER_PHYSICAL
    K = model.controller_chain(P.k, P.k0, P.m, P.r, rng.uniform(0.5, 3.0, n), rng.uniform(5.0, 100.0, n),
                               rng.uniform(1.0, 100.0, n), 1e-8)["K"]
    return model.ClosedLoop(tubes, K, sign=1)


@pytest.fixture(scope="session")
def paper_K():
    return model.controller(model.PAPER_DESIGN, model.PAPER_PHYSICAL)


@pytest.fixture(scope="session")
def paper_loop(paper_K):
    return model.ClosedLoop(model.PAPER_TUBE, paper_K, sign=1)
