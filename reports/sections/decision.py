"""The verdict of a run: every scheme's figures from the sample tables, the ranking, ``verdict.json``.

The figures of each scheme are computed from the sweeps' Parquet tables one
column at a time (errors over *all* evaluated tubes, an unstable loop
counting as an infinite error, quantiles by the inverted CDF, so an
infinite error never turns into NaN by interpolation); P(unstable) is the
share of evaluated tubes with an unstable closed loop, with its Wilson
interval; the paired comparisons use that sample ``i`` of every sweep of a
study is the same drifted tube (one seed, one uncertainty). The result is a
pure function of the run directory: ``pmbc report`` recomputes it and gets
the same ``verdict.json`` as the study's report stage.
"""

from __future__ import annotations

import math

import numpy as np

from pmbc.robustness.summary import wilson_interval

from ..verdict import SchemeFigures, Verdict, decide
from .fmt import num, pct, proportion, table
from .run import Run, Scheme

__all__ = ["scheme_figures", "paired_fractions", "build_verdict", "ranking_table", "tube_note"]


def _q(v: np.ndarray | None, q: float) -> float | None:
    if v is None:
        return None
    v = v[~np.isnan(v)]
    return float(np.quantile(v, q, method="inverted_cdf")) if v.size else None


def _sensitivity(run: Run, s: Scheme) -> dict | None:
    summ = run.summaries.get(s.design) or {}
    sob = ((summ.get("sensitivity") or {}).get("sobol") or {}).get("methods", {}).get(s.method)
    if not isinstance(sob, dict):
        return None
    return {f: v for f, v in sob.items() if isinstance(v, dict)}


def _certified(run: Run, s: Scheme) -> float | None:
    """The certified robust stability margin k* (lower bound) of the scheme's loop: a certificate document
    of that design's knobs over the study's box in the run directory (``pmbc certify``, to its own
    tolerance), else the sweep summary's."""
    if not s.has_loop:
        return None
    sm = (run.certificate_of(s.design) or {}).get("stability_margin")
    if not isinstance(sm, dict):
        sm = (run.summaries.get(s.design) or {}).get("stability_margin") or {}
    lower = sm.get("lower")
    if lower is None:
        return None
    return math.inf if lower == "inf" else float(lower)


def _extras(run: Run, s: Scheme) -> dict:
    """Nominal-loop figures shown beside the ranking (tuning.json), for schemes that close a loop."""
    if not s.has_loop:
        return {"design": None}
    t = run.tuning["designs"].get(s.design) or {}
    wc = t.get("worst_case") or {}
    return {"design": s.design, "damping_db": t.get("damping_db"), "gain_margin_db": t.get("gain_margin_db"),
            "phase_margin_deg": t.get("phase_margin_deg"), "modulus_margin": t.get("modulus_margin"),
            "disk_margin": t.get("disk_margin"), "controller_effort": t.get("controller_effort"),
            "hf_gain": t.get("hf_gain"), "worst_modulus_margin": wc.get("modulus_margin")}


def scheme_figures(run: Run) -> list[SchemeFigures]:
    """The figures of every evaluated scheme, in canonical order."""
    out = []
    for s in run.schemes:
        rms = run.errors(s, "rms_error")
        if rms is None or not np.any(~np.isnan(rms)):
            continue
        shape = run.errors(s, "rms_shape_error")
        gain = run.errors(s, "gain_error")
        k, n = run.status_counts(s)
        lo, hi = wilson_interval(k, n)
        out.append(SchemeFigures(
            scheme=s.key, label=s.label, n=int(np.sum(~np.isnan(rms))),
            p95_rms_error=_q(rms, 0.95), median_rms_error=_q(rms, 0.5),
            p95_shape_error=_q(shape, 0.95), median_shape_error=_q(shape, 0.5),
            median_abs_gain_error=_q(np.abs(gain), 0.5) if gain is not None else None,
            p_unstable=k / n if n else 0.0, p_unstable_ci=(float(lo), float(hi)), has_loop=s.has_loop,
            stability_margin=_certified(run, s), extras=_extras(run, s)))
    return out


def paired_fractions(run: Run, reference: str = "shaping") -> dict[tuple[str, str], dict]:
    """Each loop scheme (but the raw-triangle baselines) against ``reference`` on the same tubes: share of tubes where it tracks better.

    Both errors over all tubes (unstable = inf; two unstable loops tie);
    tubes where either failed are left out.
    """
    ref = run.scheme(reference)
    if ref is None:
        return {}
    x = run.errors(ref)
    out = {}
    for s in run.schemes:
        if not s.has_loop or s.method.endswith("_raw"):  # the raw triangle is a baseline, not a candidate
            continue
        y = run.errors(s)
        if y is None or x is None or y.size != x.size:
            continue
        keep = ~np.isnan(x) & ~np.isnan(y)
        better = int(np.sum((y < x) & keep))
        n = int(keep.sum())
        if n:
            out[(s.key, ref.key)] = {"frac": better / n, "n": n, "ci": list(wilson_interval(better, n))}
    return out


def tube_note(run: Run) -> str | None:
    """The paper's sign erratum, as a sentence, only when the study's tube is the paper's."""
    if not run.is_paper_tube:
        return None
    loops = {e["sign"]: e for e in run.reproduction.get("loops", [])}
    printed, other = loops.get(-1), loops.get(1)
    if printed is None or printed.get("stable") or other is None or not other.get("stable"):
        return None
    worst = max(printed["poles"], key=lambda p: p[0])
    return (f"This is the paper's tube (Table 1). The feedback sign printed in eq. (11), G/(1 + KG), destabilises "
            f"the paper's controller (closed-loop poles at {worst[0]:.4g} ± {abs(worst[1]):.4g}j rad/s); with "
            f"q = r + K v₂ the loop is stable and damps the resonance by {num(other.get('damping_v2_db'))} dB on the "
            f"sensor voltage (the paper: “about 25 dB”) and {num(other.get('damping_db'))} dB on the tip.")


def build_verdict(run: Run) -> Verdict | None:
    """Rank the run's schemes (p95 absolute rms error, unstable = inf) and generate the sentences."""
    schemes = scheme_figures(run)
    if not schemes:
        return None
    sens = {s.key: v for s in run.schemes if (v := _sensitivity(run, s))}
    return decide(schemes, varying=run.varying, sensitivity=sens, paired=paired_fractions(run),
                  tube_note=tube_note(run))


def ranking_table(verdict: Verdict, hf_factor: float = 10.0) -> dict:
    """The ranking as a table: every figure side by side, errors in percent."""
    rows = []
    for rank, s in enumerate(verdict.ranking, start=1):
        e = s.extras
        rows.append([str(rank), s.label, pct(s.p95_rms_error), pct(s.median_rms_error), pct(s.p95_shape_error),
                     pct(s.median_abs_gain_error),
                     proportion(s.p_unstable, *s.p_unstable_ci) if s.has_loop else "no loop",
                     num(s.stability_margin), num(e.get("damping_db")), num(e.get("modulus_margin")),
                     num(e.get("gain_margin_db")), num(e.get("phase_margin_deg")), num(e.get("controller_effort")),
                     num(e.get("hf_gain"))])
    return table(["rank", "scheme", "p95 rms error", "median rms error", "p95 shape error", "median |gain error|",
                  "P(unstable) [95 %]", "certified k* (lower bound)", "damping (dB)", "modulus margin",
                  "gain margin (dB)", "phase margin (deg)", "effort max|KS| (C/V)", f"|K| at {hf_factor:g}× resonance (C/V)"],
                 rows, (1,), nowrap=(1, 2, 3, 4, 5, 6))
