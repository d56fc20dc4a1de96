"""model.kernels_twoloop: the compiled multi-loop disk margin against the numpy reference path.

References: :func:`model.twoloop.margin.multiloop_disk_margin` with the
kernels switched off (the whole-batch numpy grid and golden search), and,
independently, ``1 / max mu`` by a brute-force D-scaled singular value of
``S - I/2`` (``S`` from numpy's matrix inverse of ``I + p k^T``) around the
kernel's own peak frequency (the test in ``test_twoloop.py`` checks the
default path once; this one checks the kernel over a random batch).
"""

from __future__ import annotations

import numpy as np
import pytest

from pmbc import model
from pmbc.model import kernels
from pmbc.model.twoloop import TwoLoop
from pmbc.model.twoloop.margin import multiloop_disk_margin

from .test_twoloop import _control_parts, _mu_bruteforce, _random_loops, _tube

pytestmark = pytest.mark.skipif(kernels.numba is None, reason="numba not installed")


def _loops(n=60):
    tubes, designs, outers, signs = _random_loops(n, seed=7)
    out = []
    for i in range(n):
        loop = TwoLoop(_tube(tubes, i), model.controller(designs[i], model.PAPER_TUBE.params), outers[i],
                       int(signs[i]))
        out.append((loop, tubes, designs[i], outers[i], int(signs[i]), i))
    return out


@pytest.fixture(scope="module")
def loops():
    return _loops()


def _both(loop):
    saved = kernels.ENABLED
    try:
        kernels.ENABLED = True
        got = multiloop_disk_margin(loop)
        kernels.ENABLED = False
        ref = multiloop_disk_margin(loop)
    finally:
        kernels.ENABLED = saved
    return got, ref


def test_kernel_margin_matches_the_numpy_path(loops):
    for loop, *_ in loops:
        (m_k, w_k), (m_n, w_n) = _both(loop)
        # same grid, bracket and steps: the margin to rounding; the peak frequency to the
        # golden bracket's final width (ties between the two interior points may break the other way)
        np.testing.assert_allclose(m_k, m_n, rtol=1e-9)
        np.testing.assert_allclose(w_k, w_n, rtol=1e-5)


def test_kernel_margin_is_one_over_the_brute_force_mu(loops):
    checked = 0
    for loop, tubes, design, outer, sign, i in loops[:20]:
        (m_k, w_k), _ = _both(loop)
        if not (np.isfinite(w_k[0]) and w_k[0] > 0):
            continue
        Gv, Gd, Kc, Cc, _, _ = _control_parts(_tube(tubes, i), design, outer, sign)
        mus = []
        for w in w_k[0] * np.array([0.99, 1.0, 1.01]):
            s = 1j * w
            p = np.array([Gv(s), Gd(s)])
            k = np.array([-sign * Kc(s), Cc(s)])
            S = np.linalg.inv(np.eye(2) + np.outer(p, k))
            mus.append(_mu_bruteforce(S - 0.5 * np.eye(2)))
        assert m_k[0] == pytest.approx(1 / max(mus), rel=2e-3)
        checked += 1
    assert checked >= 10
