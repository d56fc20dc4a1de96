"""robustness.certify: the certified robust stability margin k* and worst-case margins over the box.

References are independent of the code under test:

- closed form: with only the gain factor uncertain and the plant of eq. (4),
  the paper's loop goes unstable through s = 0 exactly when gamma |L(0)| = 1
  (L = -K G_v, sign +1), so k* = (1/|L(0)| - 1)/0.2 with |L(0)| from
  python-control (1/|L(0)| = 1.146, issue 14);
- closed-loop poles of python-control's ``feedback`` on eq. (3) written here
  from Table 1 (the corrected third term, k0 alpha/(s + alpha));
- brute force: 10^5 Monte-Carlo tubes inside the certified box are stable by
  the model's poles, and differential evolution finds no unstable one;
- ``control.stability_margins`` for the modulus margin of the attained tube.
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from pmbc import model
from pmbc import robustness as rb
from pmbc.model.poly import stack
from pmbc.robustness import certify as C
from pmbc.robustness.certify.multilinear import _Cells, _evaluate_cells, _Loop, _Multilinear
from pmbc.robustness.certify.worst import _cell_bound

PAPER = model.PAPER_DESIGN
GAIN_ONLY = rb.Uncertainty(resonance_factor=rb.Fixed(1.0), damping_factor=rb.Fixed(1.0), piston_pole=None)
STABLE_BOX = rb.Uncertainty(resonance_factor=rb.Uniform(0.98, 1.02), gain_factor=rb.Uniform(0.9, 1.05),
                            damping_factor=rb.LogUniform(0.7, 1.4), piston_pole=None)
#: a design with a larger margin than the paper's (r_c = 10 r): certified over the whole default box
WIDE = model.Design(g=1.6, r_c_over_r=10.0, alpha=10.0)


def _g_v(tube_values: dict) -> control.TransferFunction:
    """Eq. (3) (corrected) or eq. (4) of the drifted Table 1 tube, written here from the factors' meaning."""
    e = model.PAPER_EMPIRICAL
    lam, gam, dam = tube_values["resonance_factor"], tube_values["gain_factor"], tube_values["damping_factor"]
    fdt, alpha = tube_values["feedthrough_factor"], tube_values["piston_pole"]
    K, a1, a2, d = gam * lam**2 * e.K, dam * lam * e.a1, lam**2 * e.a2, gam * fdt * e.d
    G = control.tf([K], [1, a1, a2]) - d
    if alpha is not None:
        k0 = K / a2 - d
        G = G - control.tf([k0 * alpha], [1, alpha])
    return G


def _controller_tf(design=PAPER):
    Kc = model.controller(design, model.PAPER_PHYSICAL)
    return control.tf([float(c) for c in Kc.num], [float(c) for c in Kc.den])


def _closed_loop_poles(tube_values: dict, design=PAPER) -> np.ndarray:
    """Poles of q = r + K v2 (sign +1) by python-control."""
    return control.feedback(_g_v(tube_values), _controller_tf(design), sign=+1).poles()


def _tubes_in_cube(k: float, n: int, seed: int):
    """``n`` tubes of the default box scaled by ``k``: half uniform in the cube, half on its faces
    (where a crossing is nearest). Returns the box, the parameter columns and the tubes."""
    box = C.CertificationBox.from_uncertainty(rb.Uncertainty())
    rng = np.random.default_rng(seed)
    d, h = len(box.parameters), n // 2
    U = rng.uniform(-k, k, (n, d))
    face = rng.integers(0, d, h)
    U[:h][np.arange(h), face] = k * np.sign(rng.uniform(-1, 1, h))
    cols = box.point(U)
    tubes = model.PAPER_TUBE.perturbed(resonance_factor=cols["resonance_factor"], gain_factor=cols["gain_factor"],
                                       damping_factor=cols["damping_factor"], piston_pole=cols["piston_pole"])
    return box, cols, tubes


@pytest.fixture(scope="module")
def paper_default():
    return C.stability_margin(PAPER, rb.Uncertainty(), tol=0.01)


# ---------------------------------------------------------------- the box


def test_scaled_box_linear_and_log():
    g = C.BoxParameter("gain_factor", 0.8, 1.2, 1.0)
    assert g.scaled(0.5) == pytest.approx((0.9, 1.1), rel=1e-15)
    assert g.scaled(2.0) == pytest.approx((0.6, 1.4), rel=1e-15)
    p = C.BoxParameter("piston_pole", 1.0, 100.0, 10.0, log=True)
    assert p.scaled(0.5) == pytest.approx((10 / math.sqrt(10), 10 * math.sqrt(10)), rel=1e-14)
    assert p.scaled(1.0) == pytest.approx((1.0, 100.0), rel=1e-14)
    asym = C.BoxParameter("resonance_factor", 0.9, 1.3, 1.0)
    assert asym.scaled(0.5) == pytest.approx((0.95, 1.15), rel=1e-14)
    assert asym.coordinate(asym.value(np.array([-0.7, 0.3]))) == pytest.approx([-0.7, 0.3])


def test_box_from_default_uncertainty():
    box = C.CertificationBox.from_uncertainty(rb.Uncertainty())
    assert box.names == ("resonance_factor", "gain_factor", "damping_factor", "piston_pole")
    nom = box.nominal()
    assert nom["gain_factor"] == 1.0 and nom["piston_pole"] == pytest.approx(10.0)  # log centre of 1-100
    assert box.scaled(1.0)["damping_factor"] == pytest.approx([0.5, 2.0])
    assert box.max_scaling == pytest.approx(5.0)  # the gain factor 1 - 0.2 k reaches zero at k = 5


@pytest.mark.parametrize("kw, word", [
    (dict(name="colour", low=0.8, high=1.2, nominal=1.0), "colour"),
    (dict(name="gain_factor", low=1.2, high=0.8, nominal=1.0), "low"),
    (dict(name="gain_factor", low=0.8, high=1.2, nominal=1.5), "nominal"),
    (dict(name="gain_factor", low=0.8, high=1.2, nominal=0.8), "strictly inside"),
    (dict(name="gain_factor", low=-1.0, high=1.2, nominal=1.0), "low"),
    (dict(name="gain_factor", low=0.8, high=float("nan"), nominal=1.0), "high"),
])
def test_bad_box_parameter(kw, word):
    with pytest.raises(ValueError, match=word):
        C.BoxParameter(**kw)


@pytest.mark.parametrize("kw, word", [(dict(tol=0.0), "tol"), (dict(tol=0.9), "tol"),
                                      (dict(max_boxes=10), "max_boxes"), (dict(extent=-1.0), "extent")])
def test_bad_arguments(kw, word):
    with pytest.raises(ValueError, match=word):
        C.stability_margin(PAPER, GAIN_ONLY, **kw)


def test_bad_design_type():
    with pytest.raises(ValueError, match="design must be"):
        C.stability_margin("paper", GAIN_ONLY)


# ------------------------------------------------------- the stability margin


@pytest.mark.parametrize("tol", [0.01, 0.001])
def test_gain_only_brackets_the_closed_form(tol):
    L0 = control.dcgain(-_controller_tf() * _g_v({"resonance_factor": 1.0, "gain_factor": 1.0,
                                                   "damping_factor": 1.0, "feedthrough_factor": 1.0,
                                                   "piston_pole": None}))
    assert 1 / abs(L0) == pytest.approx(1.146, abs=1e-3)  # issue 14
    k_exact = (1 / abs(L0) - 1) / 0.2
    m = C.stability_margin(PAPER, GAIN_ONLY, tol=tol)
    assert m.status == "converged"
    assert m.lower <= k_exact <= m.upper
    assert m.upper - m.lower <= tol * m.upper
    assert m.destabilising["gain_factor"] > 1 / abs(L0)
    assert np.max(_closed_loop_poles(m.destabilising).real) > 0


def test_paper_default_box(paper_default):
    m = paper_default
    assert m.status == "converged"
    assert 0 < m.lower <= m.upper and m.gap <= 0.01
    assert m.lower < 1  # the paper's design is not robust over the default box (Monte-Carlo: 1.6 % unstable)
    poles = _closed_loop_poles(m.destabilising)
    assert np.max(poles.real) > 0
    # the reported poles are the python-control poles of that tube
    np.testing.assert_allclose(np.sort_complex(np.asarray(m.poles_at_destabilising)), np.sort_complex(poles),
                               rtol=1e-6, atol=1e-6)
    box = C.CertificationBox.from_uncertainty(rb.Uncertainty())
    assert box.scaling(m.destabilising) == pytest.approx(m.upper, rel=1e-9)
    # where the Monte-Carlo found the unstable tubes: high gain, slow piston pole
    assert m.destabilising["gain_factor"] > 1.15 and m.destabilising["piston_pole"] < 3.0


def test_no_monte_carlo_tube_inside_the_certified_box_is_unstable(paper_default):
    box, cols, tubes = _tubes_in_cube(paper_default.lower, 100_000, seed=1)
    loop = model.ClosedLoop(tubes, model.controller(PAPER, model.PAPER_PHYSICAL), 1)
    assert np.all(loop.stable)
    # and just beyond the upper bound, along the destabilising tube's ray, the loop is unstable
    u = np.array([box.parameters[i].coordinate(paper_default.destabilising[p.name])
                  for i, p in enumerate(box.parameters)])
    _, stable = _Loop(model.PAPER_TUBE, model.controller(PAPER, model.PAPER_PHYSICAL), 1, box).max_real_pole(
        u[None] * 1.001)
    assert not stable[0]


def test_differential_evolution_finds_nothing_inside_the_certified_box(paper_default):
    box = C.CertificationBox.from_uncertainty(rb.Uncertainty())
    s = box.scaled(paper_default.lower * (1 - 1e-9))
    unc = rb.Uncertainty(resonance_factor=rb.Uniform(*s["resonance_factor"]),
                         gain_factor=rb.Uniform(*s["gain_factor"]),
                         damping_factor=rb.LogUniform(*s["damping_factor"]),
                         piston_pole=rb.LogUniform(*s["piston_pole"]))
    cfg = rb.SweepConfig(samples=16, chunk_size=16, worst_case_budget=1200, methods=("feedback_shaping",))
    for w in rb.worst_case_search(cfg, unc):
        assert w.status != "unstable"


def test_tightening_the_tolerance_never_lowers_the_lower_bound():
    runs = [C.stability_margin(PAPER, rb.Uncertainty(), tol=t) for t in (0.05, 0.02, 0.01, 0.003)]
    lowers = [r.lower for r in runs]
    uppers = [r.upper for r in runs]
    assert lowers == sorted(lowers)
    assert uppers == sorted(uppers, reverse=True)
    assert max(lowers) <= min(uppers)
    assert runs[-1].gap <= 0.003


def test_wide_design_is_certified_over_the_whole_default_box():
    m = C.stability_margin(WIDE, rb.Uncertainty())
    assert m.status == "converged" and m.lower > 1
    assert np.max(_closed_loop_poles(m.destabilising, WIDE).real) > 0
    # brute force over the unscaled box
    p = rb.Uncertainty().sample(20_000, seed=3)
    tubes = model.PAPER_TUBE.perturbed(resonance_factor=p.resonance_factor, gain_factor=p.gain_factor,
                                       damping_factor=p.damping_factor, piston_pole=p.piston_pole)
    assert np.all(model.ClosedLoop(tubes, model.controller(WIDE, model.PAPER_PHYSICAL), 1).stable)


def test_nominal_unstable_is_reported():
    m = C.stability_margin(PAPER, GAIN_ONLY, sign=-1)  # eq. (11) as printed does not stabilise the design
    assert m.status == "nominal_unstable" and m.lower == 0.0 and m.upper == 0.0


def test_budget_status_keeps_valid_bounds():
    m = C.stability_margin(PAPER, rb.Uncertainty(), tol=1e-6, max_boxes=1000)
    assert m.status == "budget"
    assert m.lower <= 0.8412 and m.upper >= 0.8328  # brackets the converged run's bounds


def test_structure_check_rejects_a_loop_that_is_not_multilinear(monkeypatch):
    orig = _Loop.char_at_z

    def bent(self, Z, which="char"):
        Cz = orig(self, Z, which)
        return Cz * (Z[:, 3:4] ** 2)  # gain factor squared: not multilinear
    monkeypatch.setattr(_Loop, "char_at_z", bent)
    with pytest.raises(C.CertificationError, match="not multilinear"):
        C.stability_margin(PAPER, GAIN_ONLY)


@pytest.mark.slow
def test_tuned_robust_design_is_certified_or_names_the_tube():
    from pmbc import tuning  # tests may use tuning; robustness never does

    scen = tuning.scenario_box(model.PAPER_TUBE, resonance_factor=(0.95, 1.05), gain_factor=(0.8, 1.2),
                               piston_pole=(1.0, 100.0), points_per_axis=2)
    design = tuning.tune_robust(scen, tuning.TuningSpec(n_starts=2, seed=0), nominal=model.PAPER_TUBE).design
    m = C.stability_margin(design, rb.Uncertainty())
    if m.lower > 1:
        assert m.status in ("converged", "certified_to_extent")
    else:
        assert m.upper is not None and m.upper <= 1
        assert np.max(_closed_loop_poles(m.destabilising, design).real) > 0


# ---------------------------------------------------------- worst-case margins


@pytest.fixture(scope="module")
def stable_worst():
    return C.worst_case_margins(PAPER, STABLE_BOX, tol=0.01)


def test_worst_case_bounds_bracket_the_sampled_worst(stable_worst):
    mm, dmp = stable_worst["modulus_margin"], stable_worst["damping_db"]
    for w in (mm, dmp):
        assert w.status == "converged"
        assert w.lower <= w.attained <= w.lower + 0.01 * abs(w.attained) + 1e-12
    p = STABLE_BOX.sample(4000, seed=5)
    tubes = model.PAPER_TUBE.perturbed(resonance_factor=p.resonance_factor, gain_factor=p.gain_factor,
                                       damping_factor=p.damping_factor)
    met = model.ClosedLoop(tubes, model.controller(PAPER, model.PAPER_PHYSICAL), 1).metrics(extended=False)
    assert np.all(met.stable)
    assert np.min(met.margins.modulus_margin) >= mm.lower
    assert np.min(met.damping_db) >= dmp.lower  # the resonance damping (band peak <= all-frequency peak)
    assert np.min(met.peak_gain_change_db) >= dmp.lower  # the quantity the cells bound
    assert np.min(met.margins.modulus_margin) >= mm.attained - 1e-9 or mm.attained < np.min(met.margins.modulus_margin)


def test_attained_modulus_margin_by_python_control(stable_worst):
    w = stable_worst["modulus_margin"]
    L = -_controller_tf() * _g_v(w.at)
    # min |1 + L| on a dense grid and at DC (control.stability_margins' sm looks at w > 0 only,
    # and this loop is closest to -1 at DC: 1 - gamma |L(0)|)
    grid = np.geomspace(1e-2, 1e6, 400_001)
    sm = min(abs(1 + control.dcgain(L)), float(np.min(np.abs(1 + L(1j * grid)))))
    assert w.attained == pytest.approx(sm, rel=1e-6)
    assert w.lower <= sm


def test_worst_case_of_a_box_with_unstable_tubes(paper_default):
    wc = C.worst_case_margins(PAPER, rb.Uncertainty(), stability=paper_default)
    assert wc["modulus_margin"].status == "unstable_in_box"
    assert wc["modulus_margin"].lower == 0.0 and wc["damping_db"].lower == -math.inf
    assert wc["damping_db"].at == paper_default.destabilising


# ------------------------------------------------------------- the certificate


def test_certificate_contract(paper_default):
    cert = C.certify(WIDE, rb.Uncertainty(), name="wide")
    d = cert.to_dict()
    assert set(d) == {"design", "plant", "box", "nominal", "stability_margin", "worst_case", "method", "seconds"}
    assert d["design"]["name"] == "wide" and d["design"]["r_c_over_r"] == 10.0
    assert d["plant"]["empirical"] == {"K": 2.3768e6, "a1": 46.211, "a2": 2.9157e7, "d": 0.029854}  # Table 1
    assert d["box"] == {"resonance_factor": [0.95, 1.05], "gain_factor": [0.8, 1.2],
                        "damping_factor": [0.5, 2.0], "piston_pole": pytest.approx([1.0, 100.0])}
    s = d["stability_margin"]
    assert set(s) == {"lower", "upper", "status", "destabilising", "poles_at_destabilising"}
    assert all(len(p) == 2 for p in s["poles_at_destabilising"])
    assert max(p[0] for p in s["poles_at_destabilising"]) > 0
    assert set(d["worst_case"]) == {"modulus_margin", "damping_db"}
    for w in d["worst_case"].values():
        assert set(w) == {"lower", "attained", "at"} and w["lower"] <= w["attained"]
    summary = C.margin_summary(WIDE, rb.Uncertainty())  # stops at twice the box
    assert summary == {"lower": 2.0, "upper": None, "status": "certified_to_extent", "gap": "inf",
                       "destabilising": None}
    assert C.margin_summary(WIDE, rb.Uncertainty(), extent=5.0)["lower"] == pytest.approx(s["lower"])


# ------------------------------------------- the exclusion primitive, directly
# At convergence the lower bound is the set-aside threshold, so a too-optimistic
# exclusion near the crossing would not move it; these tests hold the cell bound
# itself against the model at random points inside random cells.


@pytest.fixture(scope="module")
def engine():
    box = C.CertificationBox.from_uncertainty(rb.Uncertainty())
    loop = _Loop(model.PAPER_TUBE, model.controller(PAPER, model.PAPER_PHYSICAL), 1, box)
    d = len(box.parameters)
    zl, zh = loop.z_box(-np.ones((1, d)), np.ones((1, d)))
    return box, loop, _Multilinear(loop, zl[0], zh[0], 0)


def test_cell_bound_is_below_every_sampled_value(engine):
    box, loop, ml = engine
    rng = np.random.default_rng(7)
    N, d, per = 3000, len(box.parameters), 6
    centre = rng.uniform(-1, 1, (N, d))
    half = np.exp(rng.uniform(np.log(1e-3), np.log(0.3), (N, 1)))
    U_lo, U_hi = np.clip(centre - half, -1, 1), np.clip(centre + half, -1, 1)
    nu_c = np.exp(rng.uniform(np.log(1e-4), np.log(3.0), N))
    h = nu_c * np.exp(rng.uniform(np.log(1e-3), np.log(0.9), N))
    cells = _Cells(U_lo, U_hi, np.maximum(nu_c - h, 0.0), nu_c + h)
    value, _ = _evaluate_cells(ml, loop, cells)
    excluded = value > 0
    assert 0.2 < np.mean(excluded) < 0.95  # the test has teeth both ways
    # random points of every cell, the true |char(j nu)| from the model's own loop
    t = rng.random((N, per, d))
    U = (U_lo[:, None] + t * (U_hi - U_lo)[:, None]).reshape(-1, d)
    r = rng.random((N, per))
    r[:, :2] = [0.0, 1.0]  # the frequency ends of the cell too
    nu = (cells.nu_lo[:, None] + r * (cells.nu_hi - cells.nu_lo)[:, None]).reshape(-1)
    Cs = stack(loop.at_u(U).transfer("S").den, U.shape[0])
    n = Cs.shape[1] - 1
    Cn = Cs * loop.w_ref ** (n - np.arange(n + 1))
    val = np.abs(np.sum(Cn * (1j * nu[:, None]) ** (n - np.arange(n + 1)), axis=1)).reshape(N, per)
    assert np.all(val[excluded] >= value[excluded, None])


def test_root_bound_covers_every_closed_loop_pole(engine):
    box, loop, ml = engine
    U = np.random.default_rng(2).uniform(-1, 1, (20_000, len(box.parameters)))
    U[:16] = np.array(np.meshgrid(*([[-1.0, 1.0]] * 4), indexing="ij")).reshape(4, -1).T
    poles = np.atleast_2d(loop.at_u(U).poles)
    assert np.max(np.abs(poles)) / loop.w_ref < ml.nu_max


@pytest.mark.parametrize("figure", ["modulus_margin", "damping_db"])
def test_worst_case_cell_bound_is_below_every_sampled_value(figure):
    box = C.CertificationBox.from_uncertainty(STABLE_BOX)
    loop = _Loop(model.PAPER_TUBE, model.controller(PAPER, model.PAPER_PHYSICAL), 1, box)
    d = len(box.parameters)
    zl, zh = loop.z_box(-np.ones((1, d)), np.ones((1, d)))
    ml_c = _Multilinear(loop, zl[0], zh[0], 0, "char")
    ml_n = _Multilinear(loop, zl[0], zh[0], 0, "DDK" if figure == "modulus_margin" else "NdDK")
    rng = np.random.default_rng(11)
    N, per = 2000, 6
    centre = rng.uniform(-1, 1, (N, d))
    half = np.exp(rng.uniform(np.log(1e-3), np.log(0.2), (N, 1)))
    U_lo, U_hi = np.clip(centre - half, -1, 1), np.clip(centre + half, -1, 1)
    nu_c = np.exp(rng.uniform(np.log(0.3), np.log(2.0), N))  # around the resonance, where both figures are set
    h = nu_c * np.exp(rng.uniform(np.log(1e-4), np.log(0.05), N))
    cells = _Cells(U_lo, U_hi, nu_c - h, nu_c + h)
    bound, _ = _cell_bound(ml_c, ml_n, loop, cells, figure)
    t = rng.random((N, per, d))
    U = (U_lo[:, None] + t * (U_hi - U_lo)[:, None]).reshape(-1, d)
    r = rng.random((N, per))
    r[:, :2] = [0.0, 1.0]
    w = ((cells.nu_lo[:, None] + r * (cells.nu_hi - cells.nu_lo)[:, None]) * loop.w_ref).reshape(-1)
    lp = loop.at_u(U)
    # each point at its own frequency: python-control-free, straight from the loop's transfer functions
    H = lp.transfer("S" if figure == "modulus_margin" else "d")
    num = np.stack([np.broadcast_to(np.asarray(c, float), (U.shape[0],)) for c in H.num], axis=1)
    den = np.stack([np.broadcast_to(np.asarray(c, float), (U.shape[0],)) for c in H.den], axis=1)
    jw = 1j * w[:, None]
    ratio = np.abs(np.sum(num * jw ** np.arange(num.shape[1] - 1, -1, -1), axis=1)
                   / np.sum(den * jw ** np.arange(den.shape[1] - 1, -1, -1), axis=1))
    if figure == "modulus_margin":
        true = 1.0 / ratio  # |1 + L| = 1 / |S|
    else:
        e = model.PAPER_EMPIRICAL
        cols = box.point(U)
        zeta = cols["damping_factor"] * e.a1 / (2 * np.sqrt(e.a2))
        open_peak = cols["gain_factor"] / (2 * zeta * np.sqrt(1 - zeta**2))  # g_dq_peak written here
        true = 20 * np.log10(open_peak / ratio)
    true = true.reshape(N, per)
    finite = np.isfinite(bound)
    assert np.mean(finite & (bound > (0.0 if figure == "modulus_margin" else -100.0))) > 0.3  # teeth
    assert np.all(true[finite] >= bound[finite, None])


# ------------------------------------------------- the two-loop tracking design

#: the study's co-tuned tracking design (issue 13, tuning.json of the default study), written here
TRACKING = model.TrackingDesign(model.Design(g=4.339648697, r_c_over_r=199.3616184, alpha=3748.545752),
                                model.OuterLoop("integral", k_i=1147.450395), 1)


def _two_loop_poles(tube_values: dict, td: model.TrackingDesign = TRACKING) -> np.ndarray:
    """Poles with both loops closed, by python-control's ``interconnect`` of the block diagram.

    ``q = u + sign K v2`` and ``u = C (f_d - d)``; the tube's two outputs come
    from one realisation (one input q, outputs v2 and d) of eq. (3)/(4) and
    ``G_d = c_d a2 / (s^2 + a1 s + a2)`` with ``c_d -> gamma c_d`` (Table 1,
    written here), so it holds no pole twice.
    """
    from scipy import signal

    e = model.PAPER_EMPIRICAL
    lam, gam, dam = tube_values["resonance_factor"], tube_values["gain_factor"], tube_values["damping_factor"]
    a1, a2 = dam * lam * e.a1, lam**2 * e.a2
    Gv = _g_v(tube_values)
    num_v, den = np.asarray(Gv.num[0][0], float), np.asarray(Gv.den[0][0], float)
    num_d = gam * model.PAPER_TUBE.displacement_gain * a2 * np.ones(1)
    if tube_values["piston_pole"] is not None:
        num_d = np.polymul(num_d, [1.0, tube_values["piston_pole"]])  # den carries (s + alpha) too
    np.testing.assert_allclose(np.polydiv(den, [1.0, a1, a2])[1], 0.0, atol=1e-6 * np.max(np.abs(den)))
    nums = np.zeros((2, den.size))
    nums[0, den.size - num_v.size:] = num_v
    nums[1, den.size - num_d.size:] = num_d
    P = control.ss(*signal.tf2ss(nums, den), inputs="q", outputs=["v2", "d"])
    Kss = control.ss(_controller_tf(td.inner), inputs="v2", outputs="uk")
    Css = control.ss(control.tf(np.array(td.outer.rational.num, float), np.array(td.outer.rational.den, float)),
                     inputs="e", outputs="uc")
    sq = control.summing_junction(inputs=["uc", "uk" if td.sign > 0 else "-uk"], output="q")
    se = control.summing_junction(inputs=["fd", "-d"], output="e")
    return control.interconnect([P, Kss, Css, sq, se], inplist=["fd"], outlist=["d"]).poles()


@pytest.fixture(scope="module")
def tracking_default():
    return C.stability_margin(TRACKING, rb.Uncertainty(), tol=0.01)


def test_tracking_design_margin_is_set_by_both_loops(tracking_default):
    m = tracking_default
    assert m.status == "converged" and 0 < m.lower <= m.upper and m.gap <= 0.01
    assert m.lower > 1  # the study's tracking design holds over the default box
    # the destabilising tube is unstable with both loops closed, by python-control ...
    poles = _two_loop_poles(m.destabilising)
    assert np.max(poles.real) > 0
    np.testing.assert_allclose(np.sort_complex(np.asarray(m.poles_at_destabilising)), np.sort_complex(poles),
                               rtol=1e-6, atol=1e-6 * abs(model.PAPER_TUBE.resonance_rad_s))
    # ... but not by the damping loop alone: the margin is not the inner loop's
    assert np.max(_closed_loop_poles(m.destabilising, TRACKING.inner).real) < 0
    inner = C.stability_margin(TRACKING.inner, rb.Uncertainty(), tol=0.01, extent=m.upper * 1.1)
    assert inner.lower > m.upper


def test_no_tube_inside_the_tracking_certificate_is_unstable(tracking_default):
    box, cols, tubes = _tubes_in_cube(tracking_default.lower, 20_000, seed=2)
    assert np.all(TRACKING.loop(model.PAPER_TUBE, tubes).stable)
    # a few of the face tubes by python-control as well
    for i in range(0, 10_000, 500):
        assert np.max(_two_loop_poles({n: (None if v is None else float(v[i])) for n, v in cols.items()}).real) < 0
    # just beyond the upper bound, along the destabilising tube's ray, both loops closed are unstable
    u = np.array([p.coordinate(tracking_default.destabilising[p.name]) for p in box.parameters])
    far = box.point(u[None] * 1.001)
    assert np.max(_two_loop_poles({n: (None if v is None else float(np.asarray(v)[0])) for n, v in far.items()})
                  .real) > 0


def test_tracking_design_sign_and_unsupported_figures_are_named():
    with pytest.raises(ValueError, match="contradicts the tracking design's own sign"):
        C.stability_margin(TRACKING, rb.Uncertainty(), sign=-1)
    with pytest.raises(ValueError, match="sign must be"):
        C.stability_margin(PAPER, rb.Uncertainty(), sign=2)
    with pytest.raises(ValueError, match="single damping loop"):
        C.worst_case_margins(TRACKING, rb.Uncertainty())
    cert = C.certify(TRACKING, rb.Uncertainty(), name="tracking")
    assert cert.worst_case == {} and cert.to_dict()["design"]["outer"]["family"] == "integral"
    s = C.margin_summary(TRACKING, rb.Uncertainty())
    assert s["status"] == "certified_to_extent" and s["lower"] == 2.0 and s["upper"] is None
