"""Sections "Frequency responses, loops and poles" and "Tuning" (nominal tube, every design).

Each loop figure is drawn only for designs whose closed loop is stable on
the nominal tube (verdict from the closed-loop poles); the others are named
in the caption. Margins are those of ``L = -sign K G_v`` (negative-feedback
form, instability at ``L = -1``), from :func:`pmbc.model.margins`.
"""

from __future__ import annotations

import numpy as np

from pmbc import model

from .. import figures, figures_loops
from ..drawing import later
from .fmt import num, table, verdict_word
from .run import Run

__all__ = ["frequency_grid", "loops", "tuning"]


def frequency_grid(resonance_hz: float) -> np.ndarray:
    """0.1 Hz to 10 kHz, log-spaced, plus a dense band around the resonance (its peak is a few Hz wide)."""
    band = np.linspace(0.8 * resonance_hz, 1.25 * resonance_hz, 300)
    return np.unique(np.concatenate([np.geomspace(0.1, 1e4, 500), band]))


def _stable_loops(run: Run) -> tuple[dict, list]:
    good, bad = {}, []
    for name in run.designs:
        loop = run.loop(name)
        (good.__setitem__(name, loop) if loop.stable else bad.append(name))
    return good, bad


def loops(run: Run) -> dict:
    """Bode plots of the tube, the closed loops and K; ``|S|``, ``|T|``, ``|KS|`` with bounds; Nyquist; poles; crossovers."""
    f = frequency_grid(float(run.plant["resonance_hz"]))
    w = 2 * np.pi * f
    styles = {"open loop": {"color": figures.FIXED["open loop"]}, **run.design_styles()}
    good, bad = _stable_loops(run)
    note = f" Unstable on the nominal tube, not drawn: {', '.join(bad)}." if bad else ""
    plant = model.tube_tf(run.tube)
    vq, dq, K, S, T, KS, L = {"open loop": plant.g_vq.at_jw(w)}, {"open loop": plant.g_dq.at_jw(w)}, {}, {}, {}, {}, {}
    for name in run.designs:
        K[name] = run.loop(name).freqresp("K", w)
    for name, loop in good.items():
        r = loop.freqresps(("v2", "d", "S", "KS", "L"), w)
        vq[name], dq[name], S[name], KS[name], L[name] = r["v2"], r["d"], r["S"], r["KS"], r["L"]
        T[name] = 1.0 - r["S"]
    spec = run.tuning.get("spec") or {}
    out: dict = {}
    out["bode_vq"] = {"svg": later(figures.bode, f, vq, "Sensor voltage v₂/q: open and closed loop (Figs. 8, 9)",
                                   "|v₂/q| (dB re 1 V/C)", styles=styles),
                      "caption": f"G_vq of eq. (4) and the closed loops G_vq/(1 − sign·K G_vq), sign {run.sign:+d}, "
                                 "from 0.1 Hz: the low-frequency end shows the static gain change of each loop." + note}
    out["bode_dq"] = {"svg": later(figures.bode, f, dq, "Tip displacement d/q: open and closed loop (Fig. 4)",
                                   "|d/q| (dB re 1 m/C)", styles=styles),
                      "caption": "The displacement output shares the bending-mode poles; the loop acts on both." + note}
    out["bode_k"] = {"svg": later(figures.bode, f, K, "Controller K(s) of each design (eq. 10)", "|K| (dB re 1 C/V)",
                                  styles=styles),
                     "caption": "The charge fed back per volt of sensor signal; its high-frequency level is the "
                                "sensor-noise gain."}
    bounds = {"|S|": (1.0 / float(spec["min_modulus_margin"]),
                      f"bound 1/m = {num(1.0 / float(spec['min_modulus_margin']))} (modulus margin ≥ "
                      f"{num(spec['min_modulus_margin'])})")} if spec.get("min_modulus_margin") else {}
    if spec.get("max_controller_effort") is not None:
        bounds["|KS|"] = (float(spec["max_controller_effort"]),
                          f"effort bound {num(spec['max_controller_effort'])} C/V")
    if good:
        out["sens"] = {"svg": later(figures.magnitudes, f, {"|S|": S, "|T|": T, "|KS|": KS}, bounds, styles,
                                    "Sensitivity S = 1/(1 + L), T = 1 − S and effort KS"),
                       "caption": "Dashed red: the tuning constraints drawn as bounds. |KS| is the charge per volt "
                                  "of sensor noise (C/V)." + note}
        disks = {n: run.tuning["designs"][n].get("disk_margin") for n in good}
        wn = 2 * np.pi * np.geomspace(0.01, 1e5, 4000)
        Ln = {n: lp.freqresp("L", np.unique(np.concatenate([wn, w]))) for n, lp in good.items()}
        out["nyquist"] = {"svg": later(figures_loops.nyquist, Ln, {k: v for k, v in disks.items() if v is not None},
                                       "Nyquist plot of L = −sign·K·G_v near −1", styles),
                          "caption": "Solid: ω > 0, dotted: ω < 0. Shaded: the region L must avoid for the balanced "
                                     "disk margin α of the design (simultaneous gain and phase variations); the "
                                     "dashed unit circle marks the gain crossovers." + note}
    zeros = {"open loop": np.roots(np.asarray(plant.num_v, float))}
    poles = {"open loop": np.roots(np.asarray(plant.den, float))}
    for name in run.designs:
        poles[name] = np.asarray(run.loop(name).poles)
    cl = np.concatenate([np.abs(p) for n, p in poles.items() if n != "open loop"] or [np.abs(poles["open loop"])])
    slow = max(1.0, 5.0 * float(np.min(cl[cl > 0])) if np.any(cl > 0) else 1.0)
    out["pole_zero"] = {"svg": later(figures_loops.pole_map, poles, zeros, "Poles of the tube and of each closed loop",
                                     slow, styles),
                        "caption": "In rad/s, with lines of constant damping ratio ζ. Right: the slow poles, which "
                                   "set the start-up transient (a pole at −σ decays as e^(−σt))."}
    return {"figures": out, "crossovers": _crossovers(run, good)}


def _crossovers(run: Run, good: dict) -> dict:
    rows = []
    for name, loop in good.items():
        m = loop.margins()
        gc = "; ".join(f"{num(fh, 4)} Hz: PM {num(pm)} deg, delay {num(dm)} s" for fh, pm, dm in
                       zip(m.gain_crossovers_hz, m.phase_margins_deg, m.delay_margins_s)) or "none"
        pc = "; ".join(f"{num(fh, 4)} Hz: GM {num(gm)} dB" for fh, gm in
                       zip(m.phase_crossovers_hz, m.gain_margins_db)) or "none"
        rows.append([name, gc, pc, f"{num(m.modulus_margin)} at {num(m.modulus_margin_hz, 4)} Hz",
                     f"{num(m.disk_margin)} at {num(m.disk_margin_hz, 4)} Hz: gain [{num(m.disk_gain_min_db)}, "
                     f"{num(m.disk_gain_max_db)}] dB, phase ±{num(m.disk_phase_margin_deg)} deg"])
    return table(["design", "gain crossovers |L| = 1: phase and delay margins",
                  "phase crossovers ∠L = 180°: gain margins", "modulus margin 1/max|S|", "disk margin α"],
                 rows, (1, 2, 3, 4))


def tuning(run: Run) -> dict:
    """The tuning table, each design's constraints, and the facts ``pmbc tune`` prints."""
    rows, constraints, facts = [], [], []
    spec = run.tuning["spec"]
    hf = float(spec.get("hf_factor", 10.0))
    ref_hf = (run.tuning["designs"].get("paper") or {}).get("hf_gain")
    for name, t in run.tuning["designs"].items():
        wc = t.get("worst_case") or {}
        solver = t.get("solver") or {"status": "co-tuned (see the tracking loop)" if t.get("structure") else "—"}
        rows.append([name, num(t.get("g"), 4), num(t.get("r_c_over_r"), 4), num(t.get("alpha"), 4),
                     verdict_word(t.get("stable")) if t.get("stable") is not None else "—", num(t.get("damping_db")),
                     num(t.get("gain_margin_db")), num(t.get("phase_margin_deg")), num(t.get("modulus_margin")),
                     num(t.get("disk_margin")), num(t.get("dc_gain_change_db")), num(t.get("controller_effort")),
                     num(wc.get("damping_db")), num(wc.get("modulus_margin")), num(t.get("verified")),
                     f"{solver.get('status')}" + (f", {solver.get('iterations')} it, "
                                                  f"{num(solver.get('seconds'), 2)} s"
                                                  if solver.get("iterations") else "")
                     + (f" — {t['error']}" if t.get("error") else "")])
        if t.get("constraints"):
            constraints.append({"name": name, "table": table(
                ["constraint", "sense", "bound", "value", "slack", "satisfied"],
                [[c["name"], c["sense"], num(c["bound"]), num(c["value"]), num(c["slack"]), num(c["satisfied"])]
                 for c in t["constraints"]])})
        if name in run.designs:
            loop = run.loop(name)
            dm = loop.margins().delay_margin_s if loop.stable else None
            ratio = (t.get("hf_gain") / ref_hf) if ref_hf and t.get("hf_gain") is not None else None
            facts.append([name, f"{wc['n_unstable']} of {wc['n_tubes']}" if "n_unstable" in wc else "—",
                          num(wc.get("gain_margin_db")), num(wc.get("phase_margin_deg")), num(wc.get("delay_margin_s")),
                          num(dm), num(t.get("hf_gain")),
                          f"{num(ratio)}×" if ratio is not None and name != "paper" else "—"])
    n_scen = (run.tuning.get("scenarios") or {}).get("n_tubes")
    note = (f"Constraints: decay rate ≥ {num(spec['min_decay_rate'])} 1/s, modulus margin ≥ "
            f"{num(spec['min_modulus_margin'])}, |gain margin| ≥ {num(spec['min_gain_margin_db'])} dB, |phase margin| ≥ "
            f"{num(spec['min_phase_margin_deg'])} deg. Worst case over the robust scenario tubes"
            + (f" ({n_scen} tubes: the corners and midpoints of the drift box)" if n_scen else "")
            + ". ‘verified’ for a given design means it meets the spec.")
    return {"table": table(["design", "g", "r_c/r", "α (rad/s)", "nominal loop", "damping (dB)", "gain margin (dB)",
                            "phase margin (deg)", "modulus margin", "disk margin", "DC gain change (dB)",
                            "effort max|KS| (C/V)", "worst damping (dB)", "worst modulus margin", "verified",
                            "solver"], rows, (15,)),
            "facts": table(["design", "unstable scenario tubes", "worst |gain margin| (dB)", "worst |phase margin| (deg)",
                            "worst delay margin (s)", "nominal delay margin (s)", f"|K| at {hf:g}× resonance (C/V)",
                            "sensor-noise gain vs the paper's"], facts),
            "constraints": constraints, "note": note}
