"""Every quantile of the sweep summary against ``numpy.quantile`` on the same table.

Reference: the summary promises quantiles "by the inverted empirical CDF" over the
samples whose status is ``ok`` (robustness/summary.py notes). Here the levels are
written out (not read from the module under test) and every reported quantile of
every figure and method, the paired feedback/shaping ratio and the binned p95/median
are recomputed with ``numpy.quantile(..., method="inverted_cdf")`` on the sample
table the summary was made from. Equality is exact: both sides pick a sample.
"""

from __future__ import annotations

import numpy as np
import pytest

from pmbc import robustness as rb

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
