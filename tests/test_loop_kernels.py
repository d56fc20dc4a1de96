"""The compiled frequency responses of :class:`model.ClosedLoop` against the numpy path and python-control.

References: python-control's ``feedback`` (independent algebra) for the
named outputs of eq. (11) on both paths, 1e-9 relative; the numpy path
(``PMBC_KERNELS=0``, the reference implementation) for the kernel on
batches, 1e-12 relative (the kernel divides by a scaled reciprocal, numpy
by Smith's algorithm: a few ulp apart).
"""

import control as ct
import numpy as np
import pytest

from pmbc import model
from pmbc.model import PAPER_TUBE, ClosedLoop, kernels

from .conftest import random_loops

W = np.geomspace(10.0, 1e5, 64)


@pytest.fixture(params=[True, False], ids=["kernels", "numpy"])
def path(request):
    saved = kernels.ENABLED
    kernels.ENABLED = request.param
    yield request.param
    kernels.ENABLED = saved


def _responses(loop, outputs, flag):
    saved = kernels.ENABLED
    kernels.ENABLED = flag
    try:
        return loop.freqresps(outputs, W)
    finally:
        kernels.ENABLED = saved


@pytest.mark.parametrize("sign", [1, -1])
def test_batch_of_one_controller_matches_python_control_per_sample(paper_K, sign, path):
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
def test_kernel_equals_numpy_path_on_batches(piston, sign):
    """Per-sample controllers (a batched K) and one controller for the batch, every output, both signs."""
    own = random_loops(70, seed=5, piston=piston)  # 70 rows: more than two kernel blocks, one partial
    loops = [ClosedLoop(own.tube, own.controller, sign=sign),
             ClosedLoop(own.tube, model.controller(model.PAPER_DESIGN, model.PAPER_PHYSICAL), sign=sign)]
    for loop in loops:
        a = _responses(loop, model.loop.OUTPUTS, True)
        b = _responses(loop, model.loop.OUTPUTS, False)
        for name in model.loop.OUTPUTS:
            assert a[name].shape == b[name].shape == (70, W.size)
            np.testing.assert_allclose(a[name], b[name], rtol=1e-12, atol=0, err_msg=name)


def test_single_loop_gives_one_row(paper_loop, path):
    H = paper_loop.freqresps(("d", "K"), W)
    assert H["d"].shape == H["K"].shape == (W.size,)
    np.testing.assert_allclose(H["d"], paper_loop.to_control("d")(1j * W), rtol=1e-9)
