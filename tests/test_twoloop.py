"""model.twoloop: the two-loop tracking structure against python-control and against itself.

References: python-control's ``feedback`` applied twice (inner loop, then the
outer loop) for the transfer functions and loop gains; the definition of
the closed loop's poles (``1 + C T_inner = 0``, evaluated by python-control);
``control.stability_margins`` for the broken-loop margins; a brute-force
D-scaled singular value (numpy SVD over a grid of scalings) for the
multi-loop disk margin; Parseval written in the test for the rms error.
"""

from __future__ import annotations

import casadi as ca
import control
import numpy as np
import pytest

from pmbc import model
from pmbc.model.twoloop import OuterLoop, TrackingDesign, TwoLoop, outer_polys, tracking_samples, two_loop_polys

ROBUST = model.Design(g=4.7175881909, r_c_over_r=150.6916000368, alpha=3356.512022979)
NOM = model.PAPER_TUBE


def _random_loops(n=100, seed=1):
    rng = np.random.default_rng(seed)
    lam = rng.uniform(0.9, 1.1, n)
    gam = rng.uniform(0.7, 1.3, n)
    dam = np.exp(rng.uniform(np.log(0.5), np.log(2), n))
    pp = np.exp(rng.uniform(0, np.log(300), n))
    tubes = NOM.perturbed(resonance_factor=lam, gain_factor=gam, damping_factor=dam, piston_pole=pp)
    designs = [model.Design(g=float(np.exp(rng.uniform(np.log(1), np.log(6)))),
                            r_c_over_r=float(np.exp(rng.uniform(np.log(20), np.log(400)))),
                            alpha=float(np.exp(rng.uniform(np.log(10), np.log(5000))))) for _ in range(n)]
    outers = []
    for i in range(n):
        k_i = float(np.exp(rng.uniform(np.log(10), np.log(3000))))
        if i % 2:
            outers.append(OuterLoop("integral", k_i=k_i))
        else:
            k_p = float(np.exp(rng.uniform(np.log(1e-3), np.log(1))))
            outers.append(OuterLoop("pi", k_i=k_i, k_p=k_p, rolloff_rad_s=float(k_i / k_p * rng.uniform(2, 50))))
    signs = rng.choice([1, -1], n)
    return tubes, designs, outers, signs


def _tube(tubes, i):
    p = tubes.params
    return model.Tube(model.PhysicalParams(k=float(p.k[i]), k0=float(p.k0[i]), m=float(p.m[i]), r=float(p.r[i])),
                      piston_pole=float(tubes.piston_pole[i]), displacement_gain=float(tubes.displacement_gain[i]))


def _control_parts(tube, design, outer, sign):
    tf = model.tube_tf(tube)
    Gv = control.tf(np.array(tf.num_v, float), np.array(tf.den, float))
    Gd = control.tf(np.array(tf.num_d, float), np.array(tf.den, float))
    K = model.controller(design, NOM.params)
    Kc = control.tf(np.array(K.num, float), np.array(K.den, float))
    Cc = control.tf(np.array(outer.rational.num, float), np.array(outer.rational.den, float))
    Si = control.feedback(control.tf([1], [1]), Kc * Gv, sign=int(sign))  # u -> q, q = u + sign K v2
    Ti = Gd * Si  # u -> d
    return Gv, Gd, Kc, Cc, Si, Ti


def test_random_loops_agree_with_python_control():
    tubes, designs, outers, signs = _random_loops()
    w = np.geomspace(30.0, 3e4, 7)
    s = 1j * w
    for i in range(len(designs)):
        tube = _tube(tubes, i)
        loop = TwoLoop(tube, model.controller(designs[i], NOM.params), outers[i], int(signs[i]))
        Gv, Gd, Kc, Cc, Si, Ti = _control_parts(tube, designs[i], outers[i], signs[i])
        ref = {
            "u_d": control.feedback(Ti, Cc),                      # u -> d, outer closed
            "fd_d_c": control.feedback(Cc * Ti, control.tf([1], [1])),  # f_d -> d through C
            "u_q": control.feedback(Si, Cc * Gd),                  # u -> q
            "noise_d_q": -control.feedback(Cc * Si, Gd),           # tip-sensor noise -> q
            "L_outer": Cc * Ti,
        }
        # inner loop broken at v2 with the outer closed: -sign K Gv / (1 + C Gd)
        ref["L_inner"] = -int(signs[i]) * Kc * Gv * control.feedback(control.tf([1], [1]), Cc * Gd)
        for name, sys in ref.items():
            got = loop.transfer(name).at_jw(w)
            np.testing.assert_allclose(got, sys(s), rtol=1e-7, err_msg=f"loop {i}, {name}")
        # poles: 1 + C T_inner vanishes at every one (python-control evaluates the right side)
        P = loop.poles
        assert P.size == len(loop.polynomials("char")[0]) - 1
        # as a relative pole error (one Newton step): |1 + L(p)| / |p L'(p)|
        Lo = Cc * Ti
        h = 1e-6
        Lp = Lo(P)
        dL = (Lo(P * (1 + h)) - Lo(P * (1 - h))) / (2 * h)
        assert np.all(np.abs(1 + Lp) <= 1e-5 * np.abs(dL)), f"loop {i}"  # nearly cancelled slow poles: 1e-5


def test_numpy_and_casadi_evaluate_the_same_formula():
    tubes, designs, outers, signs = _random_loops(8, seed=4)
    xs = ca.SX.sym("x", 6)
    chain = model.controller_chain(NOM.params.k, NOM.params.k0, NOM.params.m, NOM.params.r,
                                   xs[0], xs[1], xs[2], 10e-9)["K"]
    for fam in ("integral", "pi"):
        Nc, Dc = outer_polys(fam, xs[3], xs[4], xs[5])
        pt = ca.SX.sym("t", 6)
        tf = model.tube_tf(k=pt[0], k0=pt[1], m=pt[2], r=pt[3], piston_pole=pt[4], c_d=pt[5])
        polys = two_loop_polys(tf.den, tf.num_v, tf.num_d, chain.num, chain.den, Nc, Dc, 1)
        fn = ca.Function("f", [xs, pt], [ca.vertcat(*polys["char"]), ca.vertcat(*polys["L_inner_den"])])
        for i in range(8):
            if outers[i].family != fam:
                continue
            o = outers[i]
            d = designs[i]
            p = tubes.params
            ch, lid = fn([d.g, d.r_c_over_r, d.alpha, o.k_i, o.k_p, o.rolloff_rad_s],
                         [p.k[i], p.k0[i], p.m[i], p.r[i], tubes.piston_pole[i], tubes.displacement_gain[i]])
            loop = TwoLoop(_tube(tubes, i), model.controller(d, NOM.params), o, 1)
            np.testing.assert_allclose(np.asarray(ch).ravel(), loop.polynomials("char")[0], rtol=1e-12, atol=0)
            np.testing.assert_allclose(np.asarray(lid).ravel(), loop.polynomials("L_inner_den")[0],
                                       rtol=1e-12, atol=0)


def test_zero_outer_loop_is_exactly_the_closed_loop():
    tubes, designs, _, _ = _random_loops(20, seed=2)
    K = model.controller(designs[0], NOM.params)
    two = TwoLoop(tubes, K, OuterLoop("none"), 1)
    one = model.ClosedLoop(tubes, K, 1)
    assert np.array_equal(two.polynomials("char"), one._rows("d")[1])
    np.testing.assert_array_equal(two.poles, one.poles)
    np.testing.assert_array_equal(two.stable, one.stable)
    for a, b in zip(two.transfer("u_d").num, one.transfer("d").num):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(two.transfer("L_inner").num, one.transfer("L").num):
        np.testing.assert_array_equal(a, b)
    m2, m1 = two.metrics(), one.metrics(extended=False)
    for f in ("modulus_margin", "phase_margin_deg", "gain_margin_db", "disk_margin"):
        np.testing.assert_allclose(getattr(m2.inner, f), getattr(m1.margins, f), rtol=1e-12)


def test_broken_loop_margins_agree_with_python_control():
    tube = NOM.perturbed(resonance_factor=1.02, gain_factor=0.9, piston_pole=10.0)
    outer = OuterLoop("integral", k_i=900.0)
    loop = TwoLoop(tube, model.controller(ROBUST, NOM.params), outer, 1)
    m = loop.metrics()
    assert m.stable
    for name, mm in (("L_outer", m.outer), ("L_inner", m.inner)):
        L = loop.to_control(name)
        gm, pm, _, _, wpc, wgc = control.stability_margins(L, returnall=False)
        assert abs(abs(mm.phase_margin_deg) - abs(pm)) < 1e-3, name
        w = np.geomspace(1.0, 1e6, 200001)
        S = 1 / (1 + L(1j * w))
        assert mm.modulus_margin == pytest.approx(1 / np.max(np.abs(S)), rel=1e-4), name


def _mu_bruteforce(M):
    best = np.inf
    for d in np.geomspace(1e-4, 1e4, 4001):
        Dm = np.diag([d, 1.0])
        best = min(best, np.linalg.svd(Dm @ M @ np.linalg.inv(Dm), compute_uv=False)[0])
    return best


def test_multiloop_disk_margin_matches_a_brute_force_mu():
    tube = NOM.perturbed(resonance_factor=0.97, gain_factor=1.1, piston_pole=3.0)
    outer = OuterLoop("pi", k_i=700.0, k_p=0.05, rolloff_rad_s=3e4)
    loop = TwoLoop(tube, model.controller(ROBUST, NOM.params), outer, 1)
    m = loop.metrics()
    Gv, Gd, Kc, Cc, _, _ = _control_parts(tube, ROBUST, outer, 1)
    w_peak = 2 * np.pi * m.disk_margin_multiloop_hz
    mus = []
    for w in w_peak * np.array([0.98, 0.99, 1.0, 1.01, 1.02]):
        s = 1j * w
        p = np.array([Gv(s), Gd(s)])
        k = np.array([-Kc(s), Cc(s)])
        L = np.outer(p, k)
        S = np.linalg.inv(np.eye(2) + L)
        mus.append(_mu_bruteforce(S - 0.5 * np.eye(2)))
    assert m.disk_margin_multiloop == pytest.approx(1 / max(mus), rel=2e-3)
    # perturbing one channel is a special case: never above either loop's own disk margin
    assert m.disk_margin_multiloop <= min(m.inner.disk_margin, m.outer.disk_margin) * (1 + 1e-9)


def test_nominal_tube_tracks_exactly_and_rms_is_parseval():
    scan = model.PAPER_SCAN
    d = TrackingDesign(ROBUST, OuterLoop("integral", k_i=800.0), 1)
    out = tracking_samples(d, NOM, NOM.perturbed(resonance_factor=np.array([1.0, 1.03])), scan, margins=False)
    assert out["rms_error"][0] < 1e-9
    # the drifted tube: e_k = a_k (T F - 1)/(1 + C T) with python-control's T and C
    tube = NOM.perturbed(resonance_factor=1.03)
    _, _, _, Cc, _, Ti = _control_parts(tube, ROBUST, d.outer, 1)
    _, _, _, _, _, Tn = _control_parts(NOM, ROBUST, d.outer, 1)
    s = 1j * scan.harmonic_rad_s
    e = model.triangle_harmonics(scan) * (Ti(s) / Tn(s) - 1) / (1 + Cc(s) * Ti(s))
    ref = np.sqrt(0.5 * np.sum(np.abs(e) ** 2)) / scan.amplitude
    assert out["rms_error"][1] == pytest.approx(ref, rel=1e-9)
    assert out["stable"].all()


@pytest.mark.parametrize("kwargs, match", [
    ({"family": "integral", "k_i": -1.0}, "k_i"),
    ({"family": "integral", "k_i": float("nan")}, "k_i"),
    ({"family": "pi", "k_i": 100.0, "k_p": 1.0, "rolloff_rad_s": 50.0}, "rolloff_rad_s"),
    ({"family": "pi", "k_i": 100.0, "k_p": -1.0, "rolloff_rad_s": 500.0}, "k_p"),
    ({"family": "lead", "k_i": 1.0}, "family"),
    ({"family": "none", "k_i": 3.0}, "k_i"),
    ({"family": "integral", "k_i": 3.0, "k_p": 1.0}, "k_p"),
])
def test_bad_outer_parameters_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        OuterLoop(**kwargs)


def test_unstable_structure_is_flagged_by_its_poles():
    loop = TwoLoop(NOM, model.controller(ROBUST, NOM.params), OuterLoop("integral", k_i=3e5), 1)
    assert not loop.stable
    m = loop.metrics()
    assert np.isnan(m.outer.modulus_margin) and np.isnan(m.disk_margin_multiloop)
    out = tracking_samples(TrackingDesign(ROBUST, OuterLoop("integral", k_i=3e5)), NOM,
                           NOM.perturbed(gain_factor=np.array([1.0])), model.PAPER_SCAN)
    assert not out["stable"][0] and np.isnan(out["rms_error"][0])
