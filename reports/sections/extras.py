"""Sections "Certificates and Pareto front" (when those documents exist), "Definitions" and "Provenance"."""

from __future__ import annotations

import math

from .. import figures_loops
from ..drawing import later
from .fmt import num, table
from .run import Run

__all__ = ["certificates", "pareto", "definitions", "provenance"]

#: Every figure of merit on the page, with its formula (one definition each, as in DESIGN.md).
DEFINITIONS = (
    ("rms error (absolute)", "e_rms = sqrt(mean over one period of (y(t) − f_d(t))²) / A: the tip displacement y "
     "against the commanded triangle f_d of amplitude A, in periodic steady state, in percent of A."),
    ("peak error", "max |y(t) − f_d(t)| / A over one period, in percent of A."),
    ("gain error", "g* − 1 with g* = ⟨y, f_d⟩ / ⟨f_d, f_d⟩: the static gain that best maps the commanded "
     "triangle onto the output; a recalibration of the scan gain removes it."),
    ("shape error", "rms of y/g* − f_d over one period, divided by A: what is left after the gain recalibration."),
    ("p95, median", "95th percentile and median over all drifted tubes; an unstable loop counts as an infinite "
     "error (so P(unstable) > 5 % makes p95 infinite); quantiles by the inverted empirical CDF."),
    ("P(unstable)", "share of the drifted tubes with a closed-loop pole in the closed right half plane (verdict "
     "from the poles), with the Wilson score 95 % interval (p̂ + z²/2n ± z √(p̂(1 − p̂)/n + z²/4n²)) / (1 + z²/n), "
     "z = 1.96, of k unstable tubes out of n, p̂ = k/n."),
    ("paired comparison", "sample i of every sweep is the same drifted tube (one seed, one uncertainty): "
     "P(A beats B) is the share of tubes on which A's rms error is lower than B's."),
    ("damping", "20 log10(peak of |G_dq| / peak of |T_d|) over the band of the bending mode and the closed-loop "
     "modes it splits into, on the nominal tube, in dB."),
    ("gain and phase margins", "of L = −sign·K·G_v (negative-feedback form, instability at L = −1): at each phase "
     "crossover (∠L = 180°) the gain margin 1/|L|, at each gain crossover (|L| = 1) the phase margin ∠L + 180° "
     "and the delay margin PM / ω; the headline is the crossover nearest instability."),
    ("modulus margin", "m = 1 / max over ω of |S(jω)|, S = 1/(1 + L): the smallest distance of L to −1."),
    ("disk margin", "α = 1 / max over ω of |S − 1/2| (balanced, skew 0): L tolerates simultaneous gain and phase "
     "variations f = (1 + δ/2)/(1 − δ/2), |δ| < α."),
    ("controller effort", "max over ω of |K S| in C/V: the charge per volt of sensor noise."),
    ("|K| at n× resonance", "|K(j n ω_r)| with n the tuning's hf_factor: the high-frequency sensor-noise gain."),
    ("certified margin k*", "the largest scaling of the drift box about the nominal tube for which every tube in it "
     "is proven stable (k* ≥ 1: the whole box)."),
    ("settling time", "last time at which the start-up from rest departs from the periodic steady state by more "
     "than 2 % of the scan amplitude."),
)


def definitions() -> dict:
    """The definitions table."""
    return table(["figure", "definition"], [list(d) for d in DEFINITIONS], (1,))


def _log_params(run: Run) -> frozenset:
    u = run.cfg.get("uncertainty") or {}
    return frozenset(k for k, v in u.items() if isinstance(v, dict) and v.get("distribution") in ("loguniform",
                                                                                               "lognormal"))


def certificates(run: Run) -> dict:
    """One figure and one row per certificate document in the run directory, with the file it came from."""
    figs, rows = {}, []
    names = [c.name for c in run.certificates]
    for cert in run.certificates:
        name, sm = cert.name, cert.doc["stability_margin"]
        box = {k: list(v) for k, v in (cert.doc.get("box") or {}).items()}
        nominal = cert.doc.get("nominal") or {}
        why = run.certificate_use(cert)
        used = "yes" if why is None else f"no: {why}"
        rows.append([name, cert.source, num(sm.get("lower")), num(sm.get("upper")), str(sm.get("status", "—")),
                     ", ".join(f"{k} {num(v, 4)}" for k, v in (sm.get("destabilising") or {}).items()) or "—", used])
        lower = sm.get("lower")
        if box and nominal and lower is not None and lower != "inf":
            colour = run.design_colour(name) if name in run.designs else "#0072B2"
            title = f"Certificate of the {name} design" + (f" ({cert.source})" if names.count(name) > 1 else "")
            figs[f"certificate_{len(figs)}"] = {
                "svg": later(figures_loops.certificate, box, nominal, float(lower), sm.get("destabilising"),
                             title, colour=colour, log_params=_log_params(run)),
                "caption": "Each parameter pair of the drift box, normalised (−1 low end, +1 high end, 0 the nominal "
                           "tube). Shaded: the box scaled by the certified margin; cross: the tube found unstable "
                           "(its poles verified)."}
    return {"figures": list(figs.values()),
            "table": table(["design", "file", "certified k* (lower)", "upper bound", "status", "destabilising tube",
                            "in the ranking"], rows, (1, 4, 5, 6)) if rows else None}


def pareto(run: Run) -> dict:
    """The Pareto front damping vs worst-case tracking, with the evaluated designs marked."""
    front = run.pareto if isinstance(run.pareto, list) else (run.pareto or {}).get("front")
    if not front:
        return {"figure": None}
    rows = [r for r in front if isinstance(r, dict) and r.get("damping_db") is not None
            and r.get("worst_rms_error") is not None]
    if not rows:
        return {"figure": None}
    marked = {}
    knobs = ("g", "r_c_over_r", "alpha")
    for name, d in run.designs.items():  # a study design that is a point of the front, at that point
        for r in rows:
            pd = r.get("design") or {}
            if all(isinstance(pd.get(k), (int, float)) and math.isclose(pd[k], getattr(d, k), rel_tol=1e-6)
                   for k in knobs):
                marked[name] = (float(r["damping_db"]), float(r["worst_rms_error"]))
    return {"figure": {"svg": later(figures_loops.pareto, rows, marked, "Damping against worst-case tracking error",
                                    styles=run.design_styles()),
                       "caption": "Front (pareto.json): designs that no other beats on both worst-case damping and "
                                  "worst-case rms error over the scenario tubes, per structure. Stars: the study's "
                                  "designs that lie on the front."}}


def provenance(run: Run) -> dict:
    """Versions, hashes, seeds and stage times."""
    man = run.manifest
    rows = [["study directory", str(run.dir.name)], ["pmbc", man.get("pmbc")], ["config hash", man["config_hash"]],
            ["seed", str(man["config"]["study"]["seed"])], ["started", man.get("started")],
            # the last computing stage: the study itself is marked finished only after this report is written
            ["finished", (man["stages"].get("sweep") or {}).get("finished", "—")]]
    for stage in ("plant", "reproduce", "tune", "sweep"):
        rec = man["stages"].get(stage, {})
        rows.append([f"stage {stage}", f"{num(rec.get('seconds'), 3)} s"])
    for name, s in run.summaries.items():
        r = s.get("run", {})
        rows.append([f"sweep {name}", f"{s['samples']} samples, {num(r.get('samples_per_second'), 3)} samples/s, "
                                      f"{r.get('backend')}, {r.get('n_jobs')} jobs, {num(r.get('seconds'), 3)} s"
                                      + (", on the worker during the tune stage" if r.get("stage") == "tune" else "")])
    # the versions of the stack; pmbc's own is the row above unless they differ
    rows += [[k, str(v)] for k, v in (man.get("versions") or {}).items() if not (k == "pmbc" and v == man.get("pmbc"))]
    return {"table": table(["item", "value"], rows, (1,)), "config": run.config_text}
