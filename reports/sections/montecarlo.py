"""Section "Monte Carlo": the drifted tubes, per scheme and per design, and what drives the errors.

Distributions come from the sweeps' Parquet tables (one column at a time);
tables of quantiles from the sweeps' ``summary.json``. Sensitivity figures
appear when the summaries hold a ``sensitivity`` entry.
"""

from __future__ import annotations

import numpy as np

from pmbc.robustness.summary import wilson_interval

from .. import figures, figures_loops
from ..drawing import later
from .decision import paired_fractions
from .fmt import interval, num, pct, proportion, table
from .run import Run, method_label

__all__ = ["montecarlo"]


def _q(summary: dict, method: str, figure: str, q: str):
    try:
        return summary["per_method"][method]["quantiles"][figure][q]
    except (KeyError, TypeError):
        return None


def _distributions(run: Run) -> dict:
    figs: dict = {}
    loops = [s for s in run.schemes if s.has_loop]
    if loops:
        counts = [run.status_counts(s) for s in loops]
        ci = [wilson_interval(k, n) for k, n in counts]
        figs["p_unstable"] = {"svg": later(figures.probability_bars,
            [s.label for s in loops], [k / n if n else 0.0 for k, n in counts], [c[0] for c in ci], [c[1] for c in ci],
            "P(closed loop unstable) under drift", styles=run.styles([s.key for s in loops])),
            "caption": "Share of the drifted tubes on which the closed loop has a pole in the right half plane, "
                       "with its Wilson 95 % interval. Open-loop schemes have no loop and cannot go unstable."}
    for column, fig, what in (("rms_error", "cdf_abs", "absolute rms error"),
                              ("rms_shape_error", "cdf_shape", "rms shape error")):
        data = {s.label: v for s in run.schemes if (v := run.errors(s, column)) is not None}
        if data:
            figs[fig] = {"svg": later(figures.cdf, data, f"{what} (% of the scan amplitude, log scale)",
                                      f"Distribution of the {what} over the drifted tubes",
                                      styles=run.styles([s.key for s in run.schemes])),
                         "caption": "Empirical CDF over all drifted tubes; an unstable loop counts as an infinite "
                                    "error, so its curve ends below 1 at one minus its P(unstable)."}
    ref = run.scheme("shaping")
    pairs = paired_fractions(run)
    if ref is not None and pairs:
        x = run.errors(ref)
        ys = {run.scheme(a).label: run.errors(run.scheme(a)) for a, _ in pairs}
        frac = "; ".join(f"{run.scheme(a).label}: {proportion(v['frac'], *v['ci'])}"
                         for (a, _), v in pairs.items())
        figs["paired"] = {"svg": later(figures.paired_scatter,
            x, ys, f"{ref.label}: rms error (%)", "feedback scheme: rms error (%)",
            f"Paired per tube: each feedback scheme against {ref.label}", styles=run.styles([a for a, _ in pairs])),
            "caption": "One point per drifted tube (the same tube for both schemes: one seed, one uncertainty). "
                       "Below the diagonal the feedback scheme tracks better. Share of tubes where it does, with "
                       f"the Wilson 95 % interval: {frac}."}
    return figs


def _sampled_worst(summary: dict, wc: dict, f) -> str:
    """The Monte-Carlo extreme the search is set against: "unstable" when any sampled loop is, as the summary has it.

    The stable tubes' extreme (the quantile table's) would hide that the sampled
    worst case is an unstable loop, which the search then also finds. The search
    has always recorded the field; None (no such quantile) reads "—".
    """
    mc = wc.get("monte_carlo")
    if mc == "unstable":
        pm = summary["per_method"].get(wc["method"], {})
        return f"unstable ({pm.get('n_unstable')} of {pm.get('n')} tubes)" if pm.get("n") else "unstable"
    return f(mc)


def _design_histograms(run: Run) -> dict:
    figs: dict = {}
    cols = ("damping_db", "modulus_margin", "gain_margin_db", "phase_margin_deg")
    data = {}
    for name in run.summaries:
        c = run.columns(name, "feedback_shaping", cols)
        if c is not None:
            data[name] = c
    if not data:
        return figs
    styles = run.design_styles()
    for key, fig, xl in (("damping_db", "hist_damping", "damping of the tip resonance (dB)"),
                         ("modulus_margin", "hist_modulus", "modulus margin 1/max|S|"),
                         ("gain_margin_db", "hist_gain", "gain margin (dB, signed)"),
                         ("phase_margin_deg", "hist_phase", "phase margin (deg)")):
        figs[fig] = {"svg": later(figures.histograms, {n: np.asarray(d[key], float) for n, d in data.items()}, xl,
                                  xl.split(" (")[0], styles=styles),
                     "caption": "Closed loop of each design on the drifted tubes, stable samples only; unstable "
                                "ones have no margin and are counted in the legend."}
    return figs


def _binned(run: Run) -> dict:
    figs: dict = {}
    if not run.first:
        return figs
    s0 = run.summaries[run.first]
    for factor, fig, xl in (("resonance_factor", "error_vs_resonance", "resonance factor λ"),
                            ("gain_factor", "error_vs_gain", "gain factor γ")):
        if factor not in run.varying or not (s0.get("binned") or {}).get(factor):
            continue
        b = s0["binned"][factor]
        edges = np.asarray(b["edges"], float)
        centres = np.sqrt(edges[1:] * edges[:-1]) if b.get("scale") == "log" else 0.5 * (edges[1:] + edges[:-1])
        y = {}
        keys = []
        for s in run.schemes:
            bb = ((run.summaries[s.design].get("binned") or {}).get(factor) or {}).get("methods", {}).get(s.method)
            if bb and bb.get("rms_error_median") is not None:
                y[s.label] = np.asarray([np.nan if v is None else v for v in bb["rms_error_median"]], float) * 100
                keys.append(s.key)
        if y:
            figs[fig] = {"svg": later(figures.binned, {k: centres for k in y}, y, xl, "median rms error (%)",
                                      f"Tracking error against the {xl}", log_y=True,
                                      styles=run.styles(keys)),
                         "caption": "Median over the samples in each bin (stable ones), the other perturbations random."}
    return figs


def _sensitivity(run: Run) -> dict:
    figs: dict = {}
    oat_curves: dict = {}
    values: dict = {}
    sobol: dict = {"rms_error": {}, "rms_shape_error": {}}
    keys = []
    for s in run.schemes:
        sens = (run.summaries.get(s.design) or {}).get("sensitivity") or {}
        for p, entry in (sens.get("one_at_a_time") or {}).items():
            m = (entry.get("methods") or {}).get(s.method)
            if p in run.varying and m and m.get("rms_error") is not None:
                values[p] = np.asarray(entry["values"], float)
                y = np.asarray([np.nan if v is None else v for v in m["rms_error"]], float)
                y[~np.asarray(m.get("stable", [True] * y.size), bool)] = np.inf
                oat_curves.setdefault(p, {})[s.label] = y
                keys.append(s.key)
        for f in sobol:
            ind = ((sens.get("sobol") or {}).get("methods") or {}).get(s.method, {}).get(f)
            if isinstance(ind, dict) and ind:
                sobol[f][s.label] = {p: v for p, v in ind.items() if p in run.varying}
                keys.append(s.key)
    styles = run.styles(list(dict.fromkeys(keys)))
    if values:
        figs["oat"] = {"svg": later(figures_loops.sensitivity_curves, values, oat_curves, "One parameter at a time",
                                    styles=styles),
                       "caption": "Each drifting parameter alone over its distribution, the others at their medians "
                                  "(an unstable loop is not drawn)."}
    for f, fig, what in (("rms_error", "sobol_abs", "absolute rms error"), ("rms_shape_error", "sobol_shape",
                                                                             "rms shape error")):
        if sobol[f]:
            figs[fig] = {"svg": later(figures_loops.sobol_bars, sobol[f], f"Sobol indices of the {what}",
                                      styles=styles),
                         "caption": "First-order index: the share of the error's variance explained by the "
                                    "parameter alone; total index: including its interactions (an unstable loop's "
                                    "error is set to the scan amplitude)."}
    return figs


def montecarlo(run: Run) -> dict:
    """The Monte-Carlo section: description, figures, the per-method table and the worst cases."""
    if not run.summaries:
        return {"description": "No Monte-Carlo sweep in this study.", "table": table([], []),
                "worst": table([], []), "figures": {}}
    s0 = run.summaries[run.first]
    figs = {**_distributions(run), **_design_histograms(run), **_binned(run), **_sensitivity(run)}
    rows = []
    for name, s in run.summaries.items():
        for m in s["methods"]:
            pm = s["per_method"][m]
            rows.append([name if m.startswith("feedback") else "—", method_label(m),
                         interval(pm["p_unstable"]), num(_q(s, m, "damping_db", "p05")),
                         num(_q(s, m, "damping_db", "median")), num(_q(s, m, "modulus_margin", "p05")),
                         pct(_q(s, m, "rms_error", "median")), pct(_q(s, m, "rms_error", "p95")),
                         pct(_q(s, m, "peak_error", "median")), str(pm["n_failed"])])
    worst_rows = []
    for name, s in run.summaries.items():
        for wc in s.get("worst_case") or []:
            pt = wc.get("point") or {}
            f = pct if "error" in wc["figure"] else num  # errors in percent of the amplitude, as everywhere
            worst_rows.append([name if wc["method"].startswith("feedback") else "—", method_label(wc["method"]),
                               wc["figure"], _sampled_worst(s, wc, f),
                               f(wc.get("value")) if wc.get("status") == "ok" else wc.get("status"),
                               ", ".join(f"{k.split('_')[0]} {num(v, 4)}" for k, v in pt.items() if v is not None)])
    u = run.cfg["uncertainty"]
    desc = (f"Each design is evaluated on the same {s0['samples']} drifted tubes (seed {run.cfg['study']['seed']}): "
            + "; ".join(f"{k} {v.get('distribution')} "
                        + ", ".join(f"{a}={num(b)}" for a, b in v.items() if a != "distribution")
                        if isinstance(v, dict) else f"{k} {v}" for k, v in u.items())
            + ". References are designed on the nominal tube, so shaping errors measure the model mismatch.")
    return {"description": desc, "figures": figs,
            "table": table(["design", "method", "P(unstable) [95 %]", "damping p05 (dB)", "damping median (dB)",
                            "modulus margin p05", "rms error median", "rms error p95", "peak error median",
                            "failed"], rows, (1,)),
            "worst": table(["design", "method", "figure", "Monte-Carlo worst", "searched worst", "at"], worst_rows,
                           (1, 2, 5))}
