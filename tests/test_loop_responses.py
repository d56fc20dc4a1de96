"""The frequency responses of :class:`model.ClosedLoop` (one real matrix product per block) against python-control.

Reference: python-control's ``feedback`` (independent algebra) for every
named output of eq. (11), 1e-9 relative; a batch with one controller
against the same controller given per sample (the two ways the rows enter
the loop formula), 1e-13 relative.
"""

import control as ct
import numpy as np
import pytest

from pmbc import model
from pmbc.model import PAPER_TUBE, ClosedLoop

from .conftest import random_loops

W = np.geomspace(10.0, 1e5, 64)


@pytest.mark.parametrize("sign", [1, -1])
def test_batch_of_one_controller_matches_python_control_per_sample(paper_K, sign):
    """A batch of tubes with one nominal controller (the sweep's case), each row against python-control."""
    rng = np.random.default_rng(16)
    tubes = PAPER_TUBE.perturbed(resonance_factor=rng.uniform(0.9, 1.1, 3), gain_factor=rng.uniform(0.7, 1.3, 3),
                                 damping_factor=rng.uniform(0.5, 2.0, 3), piston_pole=rng.uniform(1.0, 100.0, 3))
    loop = ClosedLoop(tubes, paper_K, sign=sign)
    got = loop.freqresps(model.loop.OUTPUTS, W)
    K = ct.tf(list(paper_K.num), list(paper_K.den))
    t = model.tube_tf(tubes)
    num_v, num_d, den = (model.poly.stack(c, 3) for c in (t.num_v, t.num_d, t.den))
    for i in range(3):
        Gv, Gd = ct.tf(list(num_v[i]), list(den[i])), ct.tf(list(num_d[i]), list(den[i]))
        # q = r + sign K v2: python-control's feedback(G, K, sign) is G / (1 - sign K G)
        S = ct.feedback(ct.tf([1.0], [1.0]), K * Gv, sign=sign)
        ref = {"d": Gd * S, "v2": Gv * S, "S": S, "KS": K * S, "L": -sign * K * Gv, "open_d": Gd,
               "open_v2": Gv, "K": K}
        for name, H in ref.items():
            assert got[name].shape == (3, W.size)
            np.testing.assert_allclose(got[name][i], H(1j * W), rtol=1e-9, err_msg=f"{name} row {i}")


@pytest.mark.parametrize("piston", [True, False])
@pytest.mark.parametrize("sign", [1, -1])
def test_one_controller_for_the_batch_equals_it_given_per_sample(piston, sign):
    own = random_loops(70, seed=5, piston=piston)
    K = model.controller(model.PAPER_DESIGN, model.PAPER_PHYSICAL)
    per_sample = model.Rational.of([np.full(70, c) for c in K.num], [np.full(70, c) for c in K.den])
    a = ClosedLoop(own.tube, K, sign=sign).freqresps(model.loop.OUTPUTS, W)
    b = ClosedLoop(own.tube, per_sample, sign=sign).freqresps(model.loop.OUTPUTS, W)
    for name in model.loop.OUTPUTS:
        assert a[name].shape == b[name].shape == (70, W.size)
        np.testing.assert_allclose(a[name], b[name], rtol=1e-13, atol=0, err_msg=name)


def test_single_loop_gives_one_row(paper_loop):
    H = paper_loop.freqresps(("d", "K"), W)
    assert H["d"].shape == H["K"].shape == (W.size,)
    np.testing.assert_allclose(H["d"], paper_loop.to_control("d")(1j * W), rtol=1e-9)


def test_blocks_of_rows_give_the_whole_batch_response_bit_for_bit(paper_K, monkeypatch):
    """freqresps works through blocks of rows; the values do not depend on the block size."""
    rng = np.random.default_rng(21)
    n = 700
    tubes = PAPER_TUBE.perturbed(resonance_factor=rng.uniform(0.9, 1.1, n), gain_factor=rng.uniform(0.7, 1.3, n),
                                 damping_factor=rng.uniform(0.5, 2.0, n), piston_pole=rng.uniform(1.0, 100.0, n))
    loop = ClosedLoop(tubes, paper_K, sign=1)
    got = loop.freqresps(model.loop.OUTPUTS, W)  # 256 rows a block at 64 frequencies: three blocks
    monkeypatch.setattr(model.loop, "_BLOCK_VALUES", 10**9)  # one block
    whole = loop.freqresps(model.loop.OUTPUTS, W)
    monkeypatch.setattr(model.loop, "_BLOCK_VALUES", 1)  # a row a block
    single = loop.freqresps(model.loop.OUTPUTS, W)
    for o in model.loop.OUTPUTS:
        assert got[o].shape == (n, W.size)
        assert got[o].tobytes() == whole[o].tobytes() == single[o].tobytes(), o
