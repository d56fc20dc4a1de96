"""Sections "At a glance" (the verdict), "The plant" and "The paper reproduced"."""

from __future__ import annotations

import numpy as np

from pmbc import model

from .. import figures, paper
from ..drawing import later
from ..verdict import TIE_ABS, TIE_REL, Verdict
from .decision import ranking_table
from .fmt import interval, num, pct, table, verdict_word
from .run import Run

__all__ = ["glance", "plant", "reproduction"]


def _q(summary: dict | None, method: str, figure: str, q: str):
    try:
        return summary["per_method"][method]["quantiles"][figure][q]
    except (KeyError, TypeError):
        return None


def glance(run: Run, verdict: Verdict | None) -> dict:
    """The verdict's sentences and ranking, and one line and one row per design (nominal loop, drift)."""
    lines = list(verdict.sentences) if verdict else ["No Monte-Carlo sweep in this study: nothing to rank."]
    design_lines, rows = [], []
    for name in run.designs:
        t = run.tuning["designs"][name]
        s = run.summaries.get(name)
        p = s["per_method"]["feedback_shaping"]["p_unstable"] if s and "feedback_shaping" in s["per_method"] else None
        beats = (s.get("feedback_vs_shaping") or {}).get("feedback_better") if s else None
        rows.append([name, verdict_word(t["stable"]), num(t["damping_db"]), num(t["gain_margin_db"]),
                     num(t["phase_margin_deg"]), num(t["modulus_margin"]), num(t["disk_margin"]), interval(p),
                     pct(_q(s, "feedback_shaping", "rms_error", "median")) if s else "—", interval(beats)])
        if s and p:
            design_lines.append(
                f"{name}: damping {num(t['damping_db'])} dB and modulus margin {num(t['modulus_margin'])} on the "
                f"nominal tube ({verdict_word(t['stable']).lower()}); under drift the loop is unstable in "
                f"{interval(p)} of {s['samples']} tubes"
                + (f", and feedback + shaping tracks better than pure shaping in {interval(beats)} of them."
                   if beats else "."))
    spec = run.tuning.get("spec") or {}
    return {
        "verdict": lines, "design_lines": design_lines,
        "criterion": verdict.criterion if verdict else None,
        "tie": f"{pct(TIE_REL)} (relative) or {pct(TIE_ABS)} of the scan amplitude",
        "ranking": ranking_table(verdict, float(spec.get("hf_factor", 10.0))) if verdict else None,
        "table": table(["design", "nominal loop", "damping (dB)", "gain margin (dB)", "phase margin (deg)",
                        "modulus margin", "disk margin", "P(unstable) under drift [95 %]",
                        "median rms error, feedback + shaping", "P(feedback + shaping beats shaping)"], rows),
    }


def plant(run: Run) -> dict:
    """The nominal tube: fit, physical parameters, and the measured FRF with its fit when identified."""
    p, e, ph = run.plant, run.plant["empirical"], run.plant["physical"]
    errs = (run.identification or {}).get("std_errors", {})
    rows = [[k, num(e[k], 6), num(errs.get(k), 3) if errs else "—", u] for k, u in
            (("K", "V/C·rad²/s²"), ("a1", "rad/s"), ("a2", "rad²/s²"), ("d", "V/C"))]
    rows += [[k, num(ph[k], 6), "—", u] for k, u in (("k", "V/C"), ("k0", "V/C"), ("m", "(V/C)·s²"),
                                                     ("r", "(V/C)·s"))]
    rows += [["resonance", num(p["resonance_hz"], 5), "—", "Hz"], ["damping ratio", num(p["damping_ratio"], 4), "—", ""],
             ["true piston pole", num(p.get("piston_pole")) if p.get("piston_pole") is not None else
              "absent (eq. 4)", "—", "rad/s"]]
    fig, warnings = None, []
    if run.identification is not None:
        ident = run.identification
        warnings = list(ident.get("warnings", []))
        data = p.get("frf_data")
        if data:
            f = np.asarray(data["freq_hz"])
            meas = np.asarray(data["re"]) + 1j * np.asarray(data["im"])
            fitted = model.tube_tf(run.tube).g_vq.at_jw(2 * np.pi * f)
            fig = {"svg": later(figures.frf_fit, f, meas, fitted, "Measured FRF and the identified eq. (4) model"),
                   "caption": f"{len(f)} points; relative RMS residual {pct(ident.get('residual_rms'))}."}
    source = f"Nominal tube: {p['source']}" + (" — the paper's tube." if run.is_paper_tube else
                                               " — not the paper's tube (Table 1).")
    return {"source": source, "table": table(["parameter", "value", "std. error", "unit"], rows, (3,)),
            "warnings": warnings, "figure": fig}


def reproduction(run: Run) -> dict:
    """Tables 1-2 and eqs. (8)-(11) recomputed, and every erratum found."""
    rep = run.reproduction
    c = rep["controller"]
    t2 = [[k, paper.TABLE2[k], num(rep["physical"][k], 6),
           pct(abs(rep["physical"][k] - rep["table2_printed"][k]) / rep["table2_printed"][k], 2)]
          for k in ("k0", "k", "m", "r")]
    eq = [
        ["N_a zeros, eq. (8)", ", ".join(f"{z:g}" for z in paper.EQ8_ZEROS), ", ".join(num(z, 5) for z in c["N_a_zeros"])],
        ["N_a leading coefficient, eq. (8)", num(paper.EQ8_GAIN), f"{num(c['N_a_gain_unscaled'], 4)} (g²k), "
                                                                f"{num(c['N_a']['num'][0], 4)} (g²k/c_t)"],
        ["N_a, K denominator, eqs. (8)-(10)", ", ".join(f"{v:g}" for v in paper.EQ10_DEN),
         ", ".join(num(v, 5) for v in c["K"]["den"])],
        ["K numerator, eq. (10)", ", ".join(f"{v:g}" for v in paper.EQ10_NUM), ", ".join(num(v, 5) for v in c["K"]["num"])],
    ]
    loops = []
    for e in rep["loops"] + rep["loops_full_model"]:
        worst = max(e["poles"], key=lambda p: p[0])
        loops.append([f"{e['sign']:+d}", e["plant"], verdict_word(e["stable"]), f"{worst[0]:.4g} ± {abs(worst[1]):.4g}j",
                      num(e["damping_db"]), num(e["damping_v2_db"]), num(e["gain_margin"]), num(e["gain_margin_db"]),
                      num(e["phase_margin_deg"]), num(e["modulus_margin"]), num(e["disk_margin"]),
                      num(e["delay_margin_s"])])

    def as_printed(v):
        return ", ".join(f"{x:g}" for x in v) if isinstance(v, list) else (f"{v:g}" if isinstance(v, float) else str(v))

    errata = [[e["where"], as_printed(e["printed"]),
               num(e["computed"], 6) if not isinstance(e["computed"], list) else ", ".join(num(v, 5) for v in e["computed"]),
               e["note"]] for e in rep["errata"]]
    return {
        "g": num(c["g"]), "rc": num(c["r_c_over_r"]), "alpha": num(c["alpha"]), "ct": f"{c['c_t'] * 1e9:g} nF",
        "table2": table(["parameter", "printed (Table 2)", "computed from Table 1", "relative difference"], t2),
        "equations": table(["quantity", "printed", "computed"], eq, (1, 2)),
        "loops": table(["sign", "plant", "verdict", "rightmost pole (rad/s)", "damping tip (dB)", "damping v₂ (dB)",
                        "gain margin", "gain margin (dB)", "phase margin (deg)", "modulus margin", "disk margin",
                        "delay margin (s)"], loops, (1,)),
        "errata": table(["where", "printed", "computed", "note"], errata, (1, 2, 3)),
    }
