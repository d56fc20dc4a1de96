"""robustness.summary: statistics of a sample table, and the paper's design under drift.

The paper's claim (section 4): shaping alone "suffers from lack of robustness
towards model uncertainties", feedback plus shaping does not. The second
half of this module sweeps the paper's tube (eq. 4) and design with +-20 %
gain and +-5 % resonance drift and checks what the table shows against
facts derived independently of pmbc: python-control's closed-loop poles for
every sample, and the DC Nyquist argument (for eq. 4 the loop gain at DC is
gamma * L_nom(0); once it passes -1 the characteristic polynomial changes
sign between s = 0 and s -> +inf, so a real closed-loop pole is in the right
half plane). No figure is typed in.
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
from scipy import stats

from pmbc import model
from pmbc import robustness as rb


@pytest.mark.parametrize("k, n", [(0, 10), (0, 3), (3, 10), (10, 10), (52, 3000), (1, 1), (0, 1)])
def test_wilson_interval_matches_scipy(k, n):
    ref = stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    np.testing.assert_allclose(rb.wilson_interval(k, n), (ref.low, ref.high), rtol=1e-9, atol=1e-12)
    lo, hi = rb.wilson_interval(k, n)
    assert (lo == 0.0) == (k == 0) and (hi == 1.0) == (k == n)  # the ends exact, as the page prints them


def test_wilson_interval_of_nothing_is_nan():
    assert all(math.isnan(v) for v in rb.wilson_interval(0, 0))


@pytest.fixture(scope="module")
def mixed():
    """A small table with stable, unstable and failed rows."""
    unc = rb.Uncertainty(gain_factor=rb.Uniform(0.8, 1.4))
    p = unc.sample(120, seed=5)
    gain = np.array(p.gain_factor)
    gain[:3] = -1.0  # impossible tubes: kept as failed samples
    p = rb.Perturbations(resonance_factor=p.resonance_factor, gain_factor=gain, damping_factor=p.damping_factor,
                         piston_pole=p.piston_pole)
    cfg = rb.SweepConfig(chunk_size=50, worst_case=False)
    run = rb.run_sweep(cfg, p)
    return cfg, unc, run.table(), rb.summarise(run, cfg, unc)


def test_counts_and_failures(mixed):
    cfg, _, t, s = mixed
    for m in cfg.methods:
        sub = t[t["method"] == m]
        e = s["per_method"][m]
        assert e["n"] == len(sub) == 120
        assert e["n_failed"] == 3 == sum(sub["status"].astype(str).str.startswith("failed"))
        assert e["n_unstable"] == int((sub["status"] == "unstable").sum())
        assert e["n_ok"] + e["n_unstable"] + e["n_failed"] == e["n"]
        assert e["p_unstable"]["n"] == 117
        assert sum(e["failures"].values()) == 3
    assert s["per_method"]["feedback_raw"]["n_unstable"] > 0


def test_quantiles_and_worst_samples_match_pandas(mixed):
    cfg, _, t, s = mixed
    for m in ("feedback_shaping", "shaping"):
        ok = t[(t["method"] == m) & (t["status"] == "ok")]
        q = s["per_method"][m]["quantiles"]["rms_error"]
        assert q["n"] == len(ok)
        assert q["max"] == ok["rms_error"].max() and q["min"] == ok["rms_error"].min()
        assert q["median"] == ok["rms_error"].quantile(0.5, interpolation="lower") or \
            q["median"] == ok["rms_error"].quantile(0.5, interpolation="higher")
        worst = s["per_method"][m]["worst_samples"]["rms_error"]
        assert worst["sample"] == int(ok.loc[ok["rms_error"].idxmax(), "sample"])
    uns = t[(t["method"] == "feedback_raw") & (t["status"] == "unstable")]
    most = s["per_method"]["feedback_raw"]["worst_samples"]["most_unstable"]
    assert most["sample"] == int(uns.loc[uns["max_real_pole"].idxmax(), "sample"])
    assert "damping_db" not in s["per_method"]["shaping"]["quantiles"]


def test_binned_counts_add_up(mixed):
    cfg, unc, t, s = mixed
    for p in unc.random_parameters:
        b = s["binned"][p]
        assert len(b["edges"]) == 11
        for m in cfg.methods:
            assert sum(b["methods"][m]["n"]) == 120
    assert s["binned"]["piston_pole"]["scale"] == "log"
    assert s["binned"]["gain_factor"]["scale"] == "linear"


def test_summary_is_strict_json(mixed):
    import json

    json.dumps(mixed[3], allow_nan=False)


# ----------------------------------------------------------------- the paper's design under drift

DRIFT = rb.Uncertainty(resonance_factor=rb.Uniform(0.95, 1.05), gain_factor=rb.Uniform(0.8, 1.2),
                       damping_factor=rb.Fixed(1.0), piston_pole=None)
PAPER_CFG = rb.SweepConfig(samples=300, chunk_size=100, seed=2, worst_case=False)


@pytest.fixture(scope="module")
def paper():
    run = rb.run_sweep(PAPER_CFG, DRIFT)
    t = run.table()
    K = model.controller(model.PAPER_DESIGN, model.PAPER_PHYSICAL)
    Kc = control.tf(np.asarray(K.num, float), np.asarray(K.den, float))
    e = model.PAPER_EMPIRICAL
    s = control.tf("s")
    fb = t[t["method"] == "feedback_shaping"].reset_index(drop=True)
    stable = []
    for lam, gam in zip(fb["resonance_factor"], fb["gain_factor"]):
        Gv = gam * lam**2 * e.K / (s**2 + lam * e.a1 * s + lam**2 * e.a2) - gam * e.d
        stable.append(bool(np.all(control.poles(control.feedback(Gv, Kc, sign=+1)).real < 0)))
    Gv0 = e.K / (s**2 + e.a1 * s + e.a2) - e.d
    L0 = control.dcgain(-Kc * Gv0)
    return t, np.array(stable), L0, rb.summarise(run, PAPER_CFG, DRIFT)


def test_paper_design_stability_flags_are_python_controls(paper):
    t, stable, _, _ = paper
    for m in (x for x in rb.FEEDBACK_METHODS if x in PAPER_CFG.methods):
        np.testing.assert_array_equal(t.loc[t["method"] == m, "stable"].to_numpy(), stable)


def test_paper_design_instability_region_is_where_the_dc_loop_gain_passes_minus_one(paper):
    t, stable, L0, s = paper
    gam = t.loc[t["method"] == "feedback_shaping", "gain_factor"].to_numpy()
    beyond = gam * L0 < -1
    if L0 < -1 / 1.2:  # the region intersects the box: it must show in the table
        assert beyond.any()
    assert not stable[beyond].any()
    p = s["per_method"]["feedback_shaping"]["p_unstable"]
    assert p["k"] == int((~stable).sum()) and p["n"] == len(stable)
    lo, hi = p["wilson95"]
    assert lo <= p["estimate"] <= hi
    bins = s["binned"]["gain_factor"]
    edges = np.array(bins["edges"])
    for i, pu in enumerate(bins["methods"]["feedback_shaping"]["p_unstable"]):
        if pu is not None and edges[i] * L0 < -1:  # the whole bin lies beyond the DC boundary
            assert pu == 1.0
    # open loop: a physical tube is never unstable
    assert s["per_method"]["shaping"]["n_unstable"] == 0


def test_paper_design_shaping_vs_feedback_comparison(paper):
    t, stable, _, s = paper
    wide = t.pivot(index="sample", columns="method", values="rms_error")
    st = t.pivot(index="sample", columns="method", values="status").astype(str)
    fb_ok = st["feedback_shaping"] == "ok"
    better = fb_ok & (wide["feedback_shaping"] < wide["shaping"])
    vs = s["feedback_vs_shaping"]
    assert vs["n_pairs"] == len(wide)
    assert vs["feedback_better"]["k"] == int(better.sum())
    assert vs["n_feedback_unstable"] == int((~stable).sum())
    # where the loop is unstable, pure shaping wins by construction
    assert vs["shaping_better"]["k"] >= int((~stable).sum())
    # the nominal point: eq. (5) on the exact model leaves only rounding error
    nominal = s["nominal"]
    assert nominal["shaping"]["rms_error"] < 1e-9
    assert nominal["feedback_shaping"]["stable"]
    assert nominal["feedback_shaping"]["rms_error"] < 1e-9


# ----------------------------------------------------------------- stated sample sets, paired statistics

def _hand_table(n=20, n_unstable=5, order="sample"):
    """shaping: rms 0.01 (i + 1), always ok; feedback_shaping: unstable on the first samples,
    else rms 0.005 (i + 1); shape error = rms / 2 for both."""
    import pandas as pd

    rows = []
    for i in range(n):
        for m in ("shaping", "feedback_shaping"):
            uns = m == "feedback_shaping" and i < n_unstable
            rms = math.nan if uns else (0.01 if m == "shaping" else 0.005) * (i + 1)
            row = {c: (math.nan if uns else 1.0) for c in rb.COLUMNS}
            row.update({"sample": i, "method": m, "resonance_factor": 1.0 + 0.001 * i, "gain_factor": 1.0,
                        "damping_factor": 1.0, "piston_pole": math.nan, "feedthrough_factor": 1.0,
                        "stable": not uns, "max_real_pole": 5.0 if uns else -1.0, "rms_error": rms,
                        "rms_shape_error": rms / 2, "inverse": "model",
                        "status": rb.STATUS_UNSTABLE if uns else rb.STATUS_OK})
            rows.append(row)
    df = pd.DataFrame(rows)
    if order == "blocked":  # methods one after the other, samples shuffled (as a study concatenates them)
        df = df.sort_values(["method", "sample"], ascending=[True, False]).reset_index(drop=True)
    return df


def _inverted_cdf(x, q):
    """The k-th order statistic, k = ceil(q n) (at least 1): numpy's 'inverted_cdf'."""
    x = np.sort(np.asarray(x, float))
    return x[max(math.ceil(q * x.size), 1) - 1]


HAND_CFG = rb.SweepConfig(methods=("shaping", "feedback_shaping"), worst_case=False)


@pytest.mark.parametrize("order", ["sample", "blocked"])
def test_quantiles_over_all_samples_count_unstable_as_infinite(order):
    s = rb.summarise(_hand_table(order=order), HAND_CFG)
    fb = s["per_method"]["feedback_shaping"]
    qa = fb["quantiles_all"]["rms_error"]
    errors = [math.inf] * 5 + [0.005 * (i + 1) for i in range(5, 20)]
    assert qa["n"] == 20 and qa["n_unstable"] == 5
    # 25 % unstable: every quantile above 0.75 is infinite, the others are order statistics
    for key, q in rb.QUANTILES.items():
        want = _inverted_cdf(errors, q)
        got = qa[key]
        assert (got == "inf") if math.isinf(want) else got == pytest.approx(want), key
    assert qa["p75"] != "inf" and qa["p95"] == "inf"
    # the stable set: samples where both methods are ok
    assert fb["n_stable"] == 15 == s["n_jointly_stable"]
    qs = fb["quantiles_stable"]["rms_error"]
    assert qs["n"] == 15 and qs["median"] == pytest.approx(_inverted_cdf(errors[5:], 0.5))
    sh = s["per_method"]["shaping"]["quantiles_stable"]["rms_error"]
    assert sh["median"] == pytest.approx(_inverted_cdf([0.01 * (i + 1) for i in range(5, 20)], 0.5))
    # shaping is never unstable: its all-sample quantiles are its own
    assert s["per_method"]["shaping"]["quantiles_all"]["rms_error"]["max"] == pytest.approx(0.2)


@pytest.mark.parametrize("order", ["sample", "blocked"])
def test_paired_differences_over_both_sample_sets(order):
    s = rb.summarise(_hand_table(order=order), HAND_CFG)
    by = {(p["figure"], p["sample_set"]): p for p in s["paired"] if p["a"] == "feedback_shaping"}
    assert set(by) == {("rms_error", "all"), ("rms_error", "stable"), ("rms_shape_error", "all"),
                       ("rms_shape_error", "stable")}
    diff_all = [math.inf] * 5 + [(0.005 - 0.01) * (i + 1) for i in range(5, 20)]
    p = by[("rms_error", "all")]
    assert p["b"] == "shaping" and p["n"] == 20
    assert p["frac_a_better"] == pytest.approx(15 / 20)
    assert p["ci"] == pytest.approx(list(rb.wilson_interval(15, 20)))
    assert p["median_diff"] == pytest.approx(_inverted_cdf(diff_all, 0.5))
    lo, hi = map(float, p["median_diff_ci"])
    assert lo <= p["median_diff"] <= hi
    q = by[("rms_error", "stable")]
    assert q["n"] == 15 and q["frac_a_better"] == 1.0
    assert q["median_diff"] == pytest.approx(_inverted_cdf(diff_all[5:], 0.5))
    assert by[("rms_shape_error", "stable")]["median_diff"] == pytest.approx(q["median_diff"] / 2)


def test_median_interval_covers_the_median_at_the_stated_rate():
    rng = np.random.default_rng(0)
    hits = 0
    for _ in range(400):
        lo, hi = rb.summary.median_interval(rng.standard_normal(101))
        hits += lo <= 0.0 <= hi
    # nominal 95 %: the binomial spread over 400 trials is about +-2.2 %
    assert 0.9 <= hits / 400 <= 0.99


# ---------------------------------------------------------------------------
# the data methods (robust shaping, tracking loop) in the summary
# ---------------------------------------------------------------------------
# Reference: the paired fraction and the quantiles recomputed here with numpy
# from the sample table (inverted empirical CDF, strict a < b over the jointly
# "ok" samples).

_TD = model.TrackingDesign(model.PAPER_DESIGN, model.OuterLoop("integral", k_i=800.0), 1)


@pytest.fixture(scope="module")
def data_methods():
    scan = model.PAPER_SCAN
    K = model.controller(model.PAPER_DESIGN, model.PAPER_TUBE.params)
    cl = model.ClosedLoop(model.PAPER_TUBE, K, 1)
    # eq. (5) scaled by 1.01: a designed signal that differs from eq. (5) but not by much
    ff_open = model.Feedforward(scan, 1.01 * model.shaped_reference(cl.transfer("open_d"), scan), "robust")
    ff_fb = model.Feedforward(scan, 0.99 * model.shaped_reference(cl.transfer("d"), scan), "robust")
    cfg = rb.SweepConfig(samples=200, chunk_size=100, seed=5, worst_case=False, sensitivity=False,
                         methods=("shaping", "feedback_shaping", "robust_shaping", "feedback_robust_shaping",
                                  "tracking_loop"),
                         feedforward={"robust_shaping": ff_open, "feedback_robust_shaping": ff_fb},
                         tracking_design=_TD)
    run = rb.run_sweep(cfg, DRIFT)
    return cfg, run.table(), rb.summarise(run, cfg, DRIFT)


def _col(t, m, c):
    return t.loc[t["method"].astype(str) == m].sort_values("sample")[c].to_numpy()


@pytest.mark.parametrize("a, b", [("robust_shaping", "shaping"), ("feedback_robust_shaping", "shaping"),
                                  ("tracking_loop", "shaping"), ("feedback_robust_shaping", "feedback_shaping")])
def test_data_methods_are_paired_with_shaping_and_with_eq5(data_methods, a, b):
    cfg, t, s = data_methods
    entry = next(q for q in s["paired"] if q["a"] == a and q["b"] == b and q["figure"] == "rms_error"
                 and q["sample_set"] == "stable")
    ok = (_col(t, a, "status") == "ok") & (_col(t, b, "status") == "ok")
    diff = _col(t, a, "rms_error")[ok] - _col(t, b, "rms_error")[ok]
    assert entry["n"] == ok.sum()
    assert entry["frac_a_better"] == pytest.approx(np.mean(diff < 0), abs=1e-12)
    assert entry["median_diff"] == pytest.approx(np.quantile(diff, 0.5, method="inverted_cdf"), rel=1e-12)


def test_data_methods_have_their_own_statistics(data_methods):
    cfg, t, s = data_methods
    pm = s["per_method"]
    for m in ("robust_shaping", "feedback_robust_shaping", "tracking_loop"):
        ok = _col(t, m, "status") == "ok"
        v = _col(t, m, "rms_error")[ok]
        assert pm[m]["quantiles"]["rms_error"]["p95"] == pytest.approx(
            np.quantile(v, 0.95, method="inverted_cdf"), rel=1e-12)
        assert pm[m]["n_unstable"] == int((_col(t, m, "status") == "unstable").sum())
    tl = pm["tracking_loop"]["quantiles"]
    ok = _col(t, "tracking_loop", "status") == "ok"
    assert tl["disk_margin_multiloop"]["median"] == pytest.approx(
        np.quantile(_col(t, "tracking_loop", "disk_margin_multiloop")[ok], 0.5, method="inverted_cdf"), rel=1e-12)
    assert "disk_margin_multiloop" not in pm["feedback_robust_shaping"]["quantiles"]
    assert "damping_db" not in pm["robust_shaping"]["quantiles"]
    assert "damping_v2_db" not in tl
