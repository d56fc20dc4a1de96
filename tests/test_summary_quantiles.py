"""Every quantile of the sweep summary against ``numpy.quantile`` on the same table.

Reference: the summary promises quantiles "by the inverted empirical CDF" over the
samples whose status is ``ok`` (robustness/summary.py notes). Here the levels are
written out (not read from the module under test) and every reported quantile of
every figure and method, the paired feedback/shaping ratio and the binned p95/median
are recomputed with ``numpy.quantile(..., method="inverted_cdf")`` on the sample
table the summary was made from. Equality is exact: both sides pick a sample.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from pmbc import robustness as rb
from pmbc.robustness import sample_columns

#: The levels the summary names, written here.
LEVELS = {"min": 0.0, "p01": 0.01, "p05": 0.05, "p25": 0.25, "median": 0.5, "p75": 0.75,
          "p95": 0.95, "p99": 0.99, "max": 1.0}


@pytest.fixture(scope="module")
def swept():
    unc = rb.Uncertainty(gain_factor=rb.Uniform(0.8, 1.3), resonance_factor=rb.Uniform(0.97, 1.03))
    cfg = rb.SweepConfig(chunk_size=100, worst_case=False)
    run = rb.run_sweep(cfg, unc.sample(200, seed=18))
    return cfg, unc, run.table(), rb.summarise(run, cfg, unc)


def _ref(values: np.ndarray) -> dict:
    v = np.asarray(values, float)
    v = v[~np.isnan(v)]
    return {name: float(np.quantile(v, q, method="inverted_cdf")) for name, q in LEVELS.items()}


def _same(got, ref) -> bool:
    return got == ref or (np.isinf(ref) and got is not None and float(got) == ref)


def test_every_quantile_of_every_figure_is_numpys(swept):
    cfg, _, t, s = swept
    checked = 0
    for m in cfg.methods:
        ok = t[(t["method"] == m) & (t["status"] == "ok")]
        assert len(ok) > 100  # enough samples for p95 and p90 to be different samples
        for fig, q in s["per_method"][m]["quantiles"].items():
            col = ok[fig].to_numpy(float)
            assert q["n"] == int(np.sum(~np.isnan(col))), (m, fig)
            if q["n"] == 0:
                continue
            ref = _ref(col)
            for name in LEVELS:
                assert _same(q[name], ref[name]), (m, fig, name, q[name], ref[name])
                checked += 1
            fin = col[np.isfinite(col)]
            if fin.size:
                assert q["mean"] == pytest.approx(float(np.mean(fin)), rel=1e-12), (m, fig)
    assert checked >= 9 * 6  # every level of several figures and methods was compared


def test_the_p95_differs_from_the_p90_on_this_table(swept):
    """The table is rich enough that a p95 computed at another level would be caught."""
    _, _, t, s = swept
    ok = t[(t["method"] == "feedback_shaping") & (t["status"] == "ok")]["rms_error"].to_numpy(float)
    p95, p90 = (float(np.quantile(ok, q, method="inverted_cdf")) for q in (0.95, 0.90))
    assert p95 != p90
    assert s["per_method"]["feedback_shaping"]["quantiles"]["rms_error"]["p95"] == p95


def test_paired_ratio_quantiles_are_numpys(swept):
    _, _, t, s = swept
    fb = t[t["method"] == "feedback_shaping"].sort_values("sample")
    sh = t[t["method"] == "shaping"].sort_values("sample")
    both = (fb["status"].to_numpy() == "ok") & (sh["status"].to_numpy() == "ok")
    ratio = fb["rms_error"].to_numpy(float)[both] / sh["rms_error"].to_numpy(float)[both]
    q = s["feedback_vs_shaping"]["rms_ratio_feedback_over_shaping"]
    ref = _ref(ratio)
    assert q["n"] == ratio.size
    for name in LEVELS:
        assert _same(q[name], ref[name]), name


def test_binned_median_and_p95_are_numpys(swept):
    cfg, unc, t, s = swept
    for p, entry in s["binned"].items():
        edges = np.asarray(entry["edges"])
        for m in cfg.methods:
            sub = t[t["method"] == m]
            vals = sub[p].to_numpy(float)
            b = np.clip(np.searchsorted(edges, vals, side="right") - 1, 0, len(edges) - 2)
            ok = sub["status"].to_numpy() == "ok"
            rms = sub["rms_error"].to_numpy(float)
            for i in range(len(edges) - 1):
                g = rms[ok & (b == i)]
                med, p95 = entry["methods"][m]["rms_error_median"][i], entry["methods"][m]["rms_error_p95"][i]
                if g.size == 0:
                    assert med is None and p95 is None
                    continue
                assert p95 == float(np.quantile(g, 0.95, method="inverted_cdf")), (p, m, i)
                assert med == pytest.approx(float(np.median(g)), rel=1e-15), (p, m, i)


# --------------------------------------------------------------------------- a stored run, read in passes
# The summary reads a stored table chunk file by chunk file, in passes that each hold a budget of gathered
# values. The references below are numpy on the whole table, with the sample sets written out here
# (robustness/summary.py notes): "stable" = every method ok, "all" = not failed, an unstable loop's error +inf.

ERRORS = ("rms_error", "peak_error", "rms_error_central", "peak_error_central", "rms_shape_error",
          "peak_shape_error")


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    """12 chunk files, about half of the feedback loops unstable; summarised with the default pass budget
    and with one collector per pass."""
    unc = rb.Uncertainty(gain_factor=rb.Uniform(0.5, 2.5), resonance_factor=rb.Uniform(0.95, 1.05))
    cfg = rb.SweepConfig(samples=360, chunk_size=30, seed=4, worst_case=False, sensitivity=False)
    run = rb.run_sweep(cfg, unc, out=tmp_path_factory.mktemp("stored"))
    assert len(run.store.chunk_files()) == 12
    s = rb.summarise(run, cfg, unc)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(rb.summary, "_BUDGET", 1)
        one = rb.summarise(run, cfg, unc)
        # one pass per collector, the passes shared with a loky worker (robustness.pool)
        two = rb.summarise(run, cfg, unc, n_jobs=2)
    with pytest.MonkeyPatch.context() as mp:
        # consecutive chunk files are read as one part of up to _RUN_SAMPLES samples (360 here: all 12 at
        # once); with 1, each file is a part of its own, with 100, runs of three files
        mp.setattr(sample_columns, "_RUN_SAMPLES", 1)
        per_file = rb.summarise(run, cfg, unc)
        mp.setattr(sample_columns, "_RUN_SAMPLES", 100)
        by_three = rb.summarise(run, cfg, unc)
    return cfg, unc, run.table(), s, one, two, (per_file, by_three)


def _by_method(t, m, column):
    sub = t[t["method"].astype(str) == m].sort_values("sample")
    return sub[column].to_numpy(float), sub["status"].astype(str).to_numpy()


def test_the_summary_does_not_depend_on_how_the_table_is_read(stored):
    cfg, unc, t, s, one, two, runs = stored
    assert json.dumps(one) == json.dumps(s)  # one pass per collector: identical, order included
    for merged in runs:  # chunk files read one by one or in runs of three: identical
        assert json.dumps(merged) == json.dumps(s)
    assert json.dumps(two) == json.dumps(s)  # passes computed in two processes, applied in order
    shuffled = t.sample(frac=1.0, random_state=1).reset_index(drop=True)  # one part, rows in any order
    assert json.dumps(rb.summarise(shuffled, cfg, unc)) == json.dumps(s)


def test_stable_and_all_sample_quantiles_are_numpys(stored):
    cfg, _, t, s, _, _, _ = stored
    status = {m: _by_method(t, m, "rms_error")[1] for m in cfg.methods}
    jointly = np.logical_and.reduce([status[m] == "ok" for m in cfg.methods])
    assert 0 < jointly.sum() < 300 and any((status[m] == "unstable").sum() > 100 for m in cfg.methods)
    checked = 0
    for m in cfg.methods:
        e = s["per_method"][m]
        for fig, q in e["quantiles_stable"].items():
            v = _by_method(t, m, fig)[0][jointly]
            v = v[~np.isnan(v)]
            assert q["n"] == v.size, (m, fig)
            if v.size:
                ref = _ref(v)
                assert all(_same(q[k], ref[k]) for k in LEVELS), (m, fig)
                fin = v[np.isfinite(v)]
                assert q["mean"] == pytest.approx(float(np.mean(fin)), rel=1e-12), (m, fig)
                checked += 1
        for fig in ERRORS:
            v, st = _by_method(t, m, fig)
            x = np.where(st == "unstable", np.inf, v)[(st == "unstable") | ((st == "ok") & ~np.isnan(v))]
            q = e["quantiles_all"][fig]
            assert (q["n"], q["n_unstable"]) == (x.size, int((st == "unstable").sum())), (m, fig)
            ref = _ref(x)
            assert all(_same(q[k], ref[k]) for k in LEVELS), (m, fig, q, ref)
            checked += 1
    assert checked >= 60


def test_paired_statistics_are_numpys(stored):
    cfg, _, t, s, _, _, _ = stored
    seen = set()
    for p in s["paired"]:
        va, sa = _by_method(t, p["a"], p["figure"])
        vb, sb = _by_method(t, p["b"], p["figure"])
        with np.errstate(invalid="ignore"):
            d = va - vb
        if p["sample_set"] == "all":
            d = np.where((sa == "unstable") & (sb == "unstable"), 0.0,
                         np.where(sa == "unstable", np.inf, np.where(sb == "unstable", -np.inf, d)))
            keep = (sa != "failed") & (sb != "failed")
        else:
            keep = (sa == "ok") & (sb == "ok")
        d = d[keep & ~np.isnan(d)]
        assert p["n"] == d.size
        assert p["frac_a_better"] == pytest.approx(np.mean(d < 0), abs=1e-15)
        assert _same(p["median_diff"], float(np.quantile(d, 0.5, method="inverted_cdf")))
        seen.add((p["a"], p["b"], p["figure"], p["sample_set"]))
    assert ("feedback_shaping", "shaping", "rms_shape_error", "all") in seen and len(seen) == len(s["paired"])


def test_worst_samples_are_the_extremes(stored):
    cfg, _, t, s, _, _, _ = stored
    for m in cfg.methods:
        w = s["per_method"][m]["worst_samples"]
        v, st = _by_method(t, m, "rms_error")
        samples = np.sort(t[t["method"].astype(str) == m]["sample"].to_numpy())
        assert w["rms_error"]["sample"] == samples[np.argmax(np.where((st == "ok") & ~np.isnan(v), v, -np.inf))]
        pole = _by_method(t, m, "max_real_pole")[0]
        if (st == "unstable").any():
            assert w["most_unstable"]["sample"] == samples[np.nanargmax(np.where(st == "unstable", pole, np.nan))]
        else:
            assert "most_unstable" not in w


def test_sorted_positions_are_numpys_inverted_cdf_at_every_count():
    # the summary sorts once and reads positions; numpy.quantile picks the same sample for every count
    # and level, including levels where n q is an integer up to rounding (0.01 * 300 = 3.0000000000000004)
    from pmbc.robustness.order_stats import _cdf_index

    levels = np.concatenate([list(LEVELS.values()), np.linspace(0, 1, 101), [0.07, 0.13, 0.29, 0.57, 0.999]])
    for n in range(1, 402):
        x = np.arange(n, dtype=float)  # the value is its own position
        ref = np.quantile(x, levels, method="inverted_cdf").astype(int)
        assert np.array_equal(_cdf_index(n, levels), ref), n


@pytest.mark.parametrize("values", [[3.0], [2.0, 1.0], [5.0, -1.0, 2.0, 7.0], [1.0, np.inf], [-np.inf, 0.0, 1.0, np.inf],
                                    list(np.random.default_rng(3).standard_normal(1000))])
def test_sorted_median_is_numpys(values):
    from pmbc.robustness.order_stats import _sorted_median

    x = np.sort(np.asarray(values))
    ref = float(np.median(values))
    got = _sorted_median(x)
    assert got == ref or (np.isnan(got) and np.isnan(ref))
