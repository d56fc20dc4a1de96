"""Render a study's run directory into one self-contained HTML page.

Everything comes from the files of the run directory (JSON and Parquet) plus
cheap, deterministic model evaluations of the saved designs (frequency
responses, poles, scan waveforms), so ``pmbc report RUN_DIR`` re-renders the
same page without recomputing a stage. The only line that differs between
two renderings is the generation timestamp.

All text that comes from the user (study name, design names, file names) is
HTML-escaped by Jinja2's autoescaping; figures are inline SVG, with no
scripts, no external fonts and no network access.
"""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import jinja2
import numpy as np

from pmbc import model
from pmbc.model import ClosedLoop
from pmbc.robustness.store import RunStore

from . import __version__, figures, paper
from .store import read_json, write_text

__all__ = ["render_report", "write_report", "TIMESTAMP_PREFIX"]

#: The generation line, the only part of the page that changes on re-rendering.
TIMESTAMP_PREFIX = "generated "
_FREQ_HZ = np.geomspace(10.0, 1e4, 700)
METHOD_LABELS = {
    "shaping": "pure input shaping (eq. 5, open loop)",
    "feedback_shaping": "feedback + shaping",
    "feedback_shaping_calibrated": "feedback + shaping (calibrated inverse)",
    "feedback_raw": "feedback, raw triangle",
    "open_loop_raw": "open loop, raw triangle",
    "robust_shaping": "robust input shaping (open loop)",
    "feedback_robust_shaping": "feedback + robust shaping",
    "tracking_loop": "tracking loop (two loops + feedforward)",
}


# ---------------------------------------------------------------------------
# formatting
# ---------------------------------------------------------------------------


def _f(v: Any, digits: int = 3, unit: str = "") -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, str):
        return {"inf": "∞", "-inf": "−∞"}.get(v, v)
    if isinstance(v, (int, np.integer)):
        return f"{v}{unit}"
    v = float(v)
    if not np.isfinite(v):
        return "∞" if v > 0 else ("−∞" if v < 0 else "—")
    if v != 0 and (abs(v) >= 1e5 or abs(v) < 1e-3):
        return f"{v:.{digits}e}{unit}"
    return f"{v:.{digits}g}{unit}"


def _pct(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "—"
    v = float(v)
    return "0 %" if abs(v) < 1e-12 else f"{100 * v:.{digits}g} %"


def _interval(p: dict | None) -> str:
    if not p:
        return "—"
    lo, hi = p["wilson95"]
    return f"{_pct(p['estimate'])} [{_pct(lo, 2)}, {_pct(hi, 2)}]"


def _verdict(stable: Any) -> str:
    return "stable" if stable else "UNSTABLE"


def _table(header: list[str], rows: list[list[Any]], text_cols: tuple = ()) -> dict:
    return {"header": header, "rows": rows, "text_cols": list(text_cols)}


def _q(summary: dict, method: str, figure: str, q: str) -> Any:
    try:
        return summary["per_method"][method]["quantiles"][figure][q]
    except (KeyError, TypeError):
        return None


# ---------------------------------------------------------------------------
# reading the run directory
# ---------------------------------------------------------------------------


class _Run:
    def __init__(self, run_dir: Path):
        self.dir = Path(run_dir)
        from .study import verify_study

        self.manifest = verify_study(self.dir)  # every file checked against its hash, every sweep chunk too
        self.plant = read_json(self.dir / "plant.json")
        ident = self.dir / "identification.json"
        self.identification = read_json(ident) if ident.exists() else None
        self.reproduction = read_json(self.dir / "reproduction.json")
        self.tuning = read_json(self.dir / "tuning.json")
        self.config_text = (self.dir / "config.toml").read_text(encoding="utf-8")
        cfg = self.manifest["config"]
        self.sign = int(cfg["designs"]["feedback_sign"])
        self.scan = model.Scan(**cfg["scan"])
        from .study import designs_from, nominal_tube

        self.tube = nominal_tube(self.plant)
        self.designs = designs_from(self.tuning)
        self.summaries = {}
        self.stores = {}
        for name in self.designs:
            d = self.dir / "sweeps" / name
            if (d / "summary.json").exists():
                self.summaries[name] = read_json(d / "summary.json")
                self.stores[name] = RunStore.read(d)
        self.first = next(iter(self.summaries), None)

    def K(self, design: model.Design) -> model.Rational:
        return model.controller(design, self.tube.params)


# ---------------------------------------------------------------------------
# sections
# ---------------------------------------------------------------------------


def _glance(run: _Run) -> dict:
    rep = run.reproduction
    lines = []
    loops = {e["sign"]: e for e in rep["loops"]}
    printed = loops.get(-1)
    if printed is not None and not printed["stable"]:
        worst = max(printed["poles"], key=lambda p: p[0])
        lines.append(f"The feedback sign printed in eq. (11), G/(1 + KG), destabilises the paper's controller "
                     f"(closed-loop poles at {worst[0]:.4g} ± {abs(worst[1]):.4g}j rad/s). With q = r + K v₂ the loop "
                     f"is stable and damps the resonance by {_f(loops[1]['damping_v2_db'])} dB on the sensor "
                     f"voltage (the paper: “about 25 dB”) and {_f(loops[1]['damping_db'])} dB on the tip displacement.")
    rows = []
    for name, design in run.designs.items():
        t = run.tuning["designs"][name]
        s = run.summaries.get(name)
        p = s["per_method"]["feedback_shaping"]["p_unstable"] if s else None
        beats = s.get("feedback_vs_shaping", {}).get("feedback_better") if s else None
        rows.append([name, _verdict(t["stable"]), _f(t["damping_db"]), _f(t["gain_margin_db"]),
                     _f(t["phase_margin_deg"]), _f(t["modulus_margin"]), _f(t["disk_margin"]), _interval(p),
                     _pct(_q(s, "feedback_shaping", "rms_error", "median")) if s else "—",
                     _interval(beats)])
        if s:
            lines.append(
                f"{name}: damping {_f(t['damping_db'])} dB and modulus margin {_f(t['modulus_margin'])} on the "
                f"nominal tube ({_verdict(t['stable']).lower()}); under drift the loop is unstable in "
                f"{_interval(p)} of {s['samples']} tubes, and feedback + shaping tracks better than pure shaping "
                f"in {_interval(beats)} of them.")
    beats_all = {n: s["feedback_vs_shaping"]["feedback_better"]["estimate"] for n, s in run.summaries.items()
                 if s.get("feedback_vs_shaping")}
    if beats_all:
        best = max(beats_all, key=beats_all.get)
        claim = "holds" if beats_all[best] > 0.5 else "does not hold"
        lines.append(f"The paper's claim that feedback plus shaping is more robust to drift than shaping alone "
                     f"{claim} under this drift: at best ({best} design) feedback + shaping tracks better in "
                     f"{_pct(beats_all[best])} of the tubes.")
    amp = {n: 10 ** (run.tuning["designs"][n]["dc_gain_change_db"] / 20) for n in run.designs
           if run.tuning["designs"][n].get("dc_gain_change_db") is not None}
    if amp:
        lines.append("Why: at low frequency the loop amplifies the tube's own drift instead of rejecting it; a gain "
                     "drift of the tube moves the closed-loop static gain "
                     + ", ".join(f"{_f(v, 3)}× as much ({n})" for n, v in amp.items())
                     + " (|S(0)| = |T_d(0)/G_dq(0)|), and the loop also sees the piston mode that the model of eq. (4) "
                       "leaves out, which pure shaping of the displacement output never does.")
    if run.first:
        s = run.summaries[run.first]
        lines.append(f"Pure input shaping never destabilises (no loop), but its median tracking error under drift is "
                     f"{_pct(_q(s, 'shaping', 'rms_error', 'median'))} of the scan amplitude "
                     f"(95th percentile {_pct(_q(s, 'shaping', 'rms_error', 'p95'))}); the raw open loop's is "
                     f"{_pct(_q(s, 'open_loop_raw', 'rms_error', 'median'))}.")
    table = _table(["design", "nominal loop", "damping (dB)", "gain margin (dB)", "phase margin (deg)",
                    "modulus margin", "disk margin", "P(unstable) under drift [95 %]",
                    "median rms error, feedback + shaping", "P(feedback + shaping beats shaping)"], rows)
    return {"verdict": lines, "table": table,
            "note": "Damping is the reduction of the tip-displacement resonance peak, 20 log10(max|G_dq| / max|T_d|), "
                    "on the nominal tube; every figure of a loop is accompanied by the stability verdict of its "
                    "closed-loop poles, and figures of unstable loops are left out (—)."}


def _plant(run: _Run) -> dict:
    p, e, ph = run.plant, run.plant["empirical"], run.plant["physical"]
    errs = (run.identification or {}).get("std_errors", {})
    rows = [[k, _f(e[k], 6), _f(errs.get(k), 3) if errs else "—", u] for k, u in
            (("K", "V/C·rad²/s²"), ("a1", "rad/s"), ("a2", "rad²/s²"), ("d", "V/C"))]
    rows += [[k, _f(ph[k], 6), "—", u] for k, u in (("k", "V/C"), ("k0", "V/C"), ("m", "(V/C)·s²"), ("r", "(V/C)·s"))]
    rows += [["resonance", _f(p["resonance_hz"], 5), "—", "Hz"], ["damping ratio", _f(p["damping_ratio"], 4), "—", ""],
             ["true piston pole", _f(p.get("piston_pole")) if p.get("piston_pole") is not None else
              "absent (eq. 4)", "—", "rad/s"]]
    fig = None
    warnings = []
    if run.identification is not None:
        ident = run.identification
        warnings = list(ident.get("warnings", []))
        data = p.get("frf_data")
        if data:
            f = np.asarray(data["freq_hz"])
            meas = np.asarray(data["re"]) + 1j * np.asarray(data["im"])
            fitted = model.tube_tf(run.tube).g_vq.at_jw(2 * np.pi * f)
            fig = {"svg": figures.frf_fit(f, meas, fitted, "Measured FRF and the identified eq. (4) model"),
                   "caption": f"{len(f)} points; relative RMS residual {_pct(ident.get('residual_rms'))}."}
    return {"source": f"Nominal tube: {p['source']}.", "table": _table(["parameter", "value", "std. error", "unit"],
                                                                        rows, (3,)),
            "warnings": warnings, "figure": fig}


def _reproduction(run: _Run) -> dict:
    rep = run.reproduction
    c = rep["controller"]
    t2 = [[k, paper.TABLE2[k], _f(rep["physical"][k], 6),
           _f(abs(rep["physical"][k] - rep["table2_printed"][k]) / rep["table2_printed"][k], 2)]
          for k in ("k0", "k", "m", "r")]
    eq = [
        ["N_a zeros, eq. (8)", ", ".join(f"{z:g}" for z in paper.EQ8_ZEROS), ", ".join(_f(z, 5) for z in c["N_a_zeros"])],
        ["N_a leading coefficient, eq. (8)", _f(paper.EQ8_GAIN), f"{_f(c['N_a_gain_unscaled'], 4)} (g²k), "
                                                                 f"{_f(c['N_a']['num'][0], 4)} (g²k/c_t)"],
        ["N_a, K denominator, eqs. (8)-(10)", ", ".join(f"{v:g}" for v in paper.EQ10_DEN),
         ", ".join(_f(v, 5) for v in c["K"]["den"])],
        ["K numerator, eq. (10)", ", ".join(f"{v:g}" for v in paper.EQ10_NUM), ", ".join(_f(v, 5) for v in c["K"]["num"])],
    ]
    loops = []
    for e in rep["loops"] + rep["loops_full_model"]:
        worst = max(e["poles"], key=lambda p: p[0])
        loops.append([f"{e['sign']:+d}", e["plant"], _verdict(e["stable"]), f"{worst[0]:.4g} ± {abs(worst[1]):.4g}j",
                      _f(e["damping_db"]), _f(e["damping_v2_db"]), _f(e["gain_margin"]), _f(e["gain_margin_db"]),
                      _f(e["phase_margin_deg"]), _f(e["modulus_margin"]), _f(e["disk_margin"]), _f(e["delay_margin_s"])])
    def as_printed(v):
        return ", ".join(f"{x:g}" for x in v) if isinstance(v, list) else (f"{v:g}" if isinstance(v, float) else str(v))

    errata = [[e["where"], as_printed(e["printed"]),
               _f(e["computed"], 6) if not isinstance(e["computed"], list) else ", ".join(_f(v, 5) for v in e["computed"]),
               e["note"]] for e in rep["errata"]]
    return {
        "g": _f(c["g"]), "rc": _f(c["r_c_over_r"]), "alpha": _f(c["alpha"]), "ct": f"{c['c_t'] * 1e9:g} nF",
        "table2": _table(["parameter", "printed (Table 2)", "computed from Table 1", "relative difference"], t2),
        "equations": _table(["quantity", "printed", "computed"], eq, (1, 2)),
        "loops": _table(["sign", "plant", "verdict", "rightmost pole (rad/s)", "damping tip (dB)", "damping v₂ (dB)",
                         "gain margin", "gain margin (dB)", "phase margin (deg)", "modulus margin", "disk margin",
                         "delay margin (s)"], loops, (1,)),
        "errata": _table(["where", "printed", "computed", "note"], errata, (1, 2, 3)),
    }


def _bode_and_poles(run: _Run) -> dict:
    w = 2 * np.pi * _FREQ_HZ
    out: dict[str, Any] = {}
    vq, dq, poles = {}, {}, {}
    plant = model.tube_tf(run.tube)
    vq["open loop"] = plant.g_vq.at_jw(w)
    dq["open loop"] = plant.g_dq.at_jw(w)
    unstable = []
    for name, design in run.designs.items():
        loop = ClosedLoop(run.tube, run.K(design), sign=run.sign)
        poles[name] = loop.poles
        if not loop.stable:
            unstable.append(name)
            continue
        r = loop.freqresps(("v2", "d"), w)
        vq[name], dq[name] = r["v2"], r["d"]
    note = f" Unstable on the nominal tube, not drawn: {', '.join(unstable)}." if unstable else ""
    out["bode_vq"] = {"svg": figures.bode(_FREQ_HZ, vq, "Sensor voltage v₂/q: open and closed loop (Figs. 8, 9)",
                                          "|v₂/q| (dB re 1 V/C)"),
                      "caption": f"G_vq of eq. (4) and the closed loops G_vq/(1 − sign·K G_vq), sign {run.sign:+d}." + note}
    out["bode_dq"] = {"svg": figures.bode(_FREQ_HZ, dq, "Tip displacement d/q: open and closed loop (Fig. 4)",
                                          "|d/q| (dB re 1 m/C)"),
                      "caption": "The displacement output shares the bending-mode poles; the loop acts on both outputs." + note}
    zeros = {"open loop": np.roots(np.asarray(plant.num_v, float))}
    poles_all = {"open loop": np.roots(np.asarray(plant.den, float)), **poles}
    out["pole_zero"] = {"svg": figures.pole_zero(poles_all, zeros, "Poles of the tube and of each closed loop"),
                        "caption": "Open-loop poles and zeros of v₂/q (the piston term, when present, adds a zero in "
                                   "the right half plane) and the closed-loop poles of each design."}
    return out


def _scan_waves(run: _Run, tube: model.Tube, design: model.Design) -> dict[str, np.ndarray]:
    """One period of each method on ``tube`` with references designed on the nominal tube."""
    scan, K = run.scan, run.K(design)
    nominal = ClosedLoop(run.tube, K, sign=run.sign)
    loop = ClosedLoop(tube, K, sign=run.sign)
    h = loop.freqresps(("open_d", "d", "S"), scan.harmonic_rad_s)
    G_nom, T_nom = nominal.transfer("open_d"), nominal.transfer("d")
    waves = {"desired": model.waveforms(model.raw_reference(G_nom, scan), h["open_d"], None, scan)["desired"]}
    cases = {"open_loop_raw": (model.raw_reference(G_nom, scan), h["open_d"], None),
             "shaping": (model.shaped_reference(G_nom, scan), h["open_d"], None)}
    if loop.stable and nominal.stable:
        cases["feedback_raw"] = (model.raw_reference(T_nom, scan), h["d"], h["S"])
        cases["feedback_shaping"] = (model.shaped_reference(T_nom, scan), h["d"], h["S"])
    for m, (r, H, Hq) in cases.items():
        waves[m] = model.waveforms(r, H, Hq, scan)["output"]
    return waves


def _raw_note(run: _Run, name: str) -> str:
    """Why the raw triangle fails in closed loop: the loop's gain at the fundamental vs DC."""
    loop = ClosedLoop(run.tube, run.K(run.designs[name]), sign=run.sign)
    if not loop.stable:
        return ""
    w1 = 2 * np.pi * run.scan.frequency_hz
    T = loop.freqresp("d", np.array([0.0, w1]))
    G = loop.freqresp("open_d", np.array([0.0, w1]))
    return (f" In closed loop the tip gain at {run.scan.frequency_hz:g} Hz is {_f(abs(T[1] / T[0]), 3)} of its static "
            f"value (open loop: {_f(abs(G[1] / G[0]), 4)}), so the statically calibrated raw triangle is shrunk and "
            "only shaping restores it.")


def _scans(run: _Run) -> dict:
    rep = run.reproduction["scan"]
    rows = [[METHOD_LABELS[m], _pct(rep[c].get("rms_error")), _pct(rep[c].get("peak_error")),
             _pct(rep[c].get("rms_error_central")), _f(rep[c].get("peak_charge"), 4, " C")]
            for m, c in (("open_loop_raw", "open_loop_raw"), ("shaping", "open_loop_shaped"),
                         ("feedback_raw", "closed_loop_raw"), ("feedback_shaping", "closed_loop_shaped"))]
    scan = run.scan
    name = next(iter(run.designs), None)
    figs: dict[str, Any] = {}
    if name is not None:
        w = _scan_waves(run, run.tube, run.designs[name])
        desired = w.pop("desired")
        figs["scan_nominal"] = {
            "svg": figures.scan_plot(scan.time_s, desired, {METHOD_LABELS[m]: v for m, v in w.items()},
                                     f"Nominal tube, {name} design (Figs. 5 and 10)", scale=scan.amplitude,
                                     unit="× scan amplitude"),
            "caption": "Raw triangle (statically calibrated) and eq. (5) shaping, open and closed loop; shaping is "
                       "exact on the model it inverts, so it coincides with the desired triangle here." + _raw_note(run, name)}
    s = run.summaries.get(run.first) if run.first else None
    worst = (s or {}).get("per_method", {}).get("feedback_shaping", {}).get("worst_samples", {}).get("rms_error")
    if worst:
        pole = worst.get("piston_pole")
        tube = run.tube.perturbed(resonance_factor=worst["resonance_factor"], gain_factor=worst["gain_factor"],
                                  damping_factor=worst["damping_factor"],
                                  feedthrough_factor=worst.get("feedthrough_factor", 1.0),
                                  piston_pole=pole if pole is not None else None)
        w = _scan_waves(run, tube, run.designs[run.first])
        desired = w.pop("desired")
        w = {METHOD_LABELS[m]: w[m] for m in ("shaping", "feedback_shaping") if m in w}
        figs["scan_worst"] = {
            "svg": figures.scan_plot(scan.time_s, desired, w,
                                     f"Worst sampled tube for feedback + shaping ({run.first} design)",
                                     scale=scan.amplitude, unit="× scan amplitude"),
            "caption": f"Sample {worst['sample']}: resonance ×{_f(worst['resonance_factor'], 4)}, gain "
                       f"×{_f(worst['gain_factor'], 4)}, damping ×{_f(worst['damping_factor'], 3)}, piston pole "
                       f"{_f(pole) + ' rad/s' if pole is not None else 'absent'}; references designed on the nominal tube."}
    return {"frequency": f"{scan.frequency_hz:g} Hz",
            "table": _table(["method (nominal tube, paper's design)", "rms error", "peak error",
                             "rms error, central 80 %", "peak charge"], rows), "figures": figs}


def _tuning(run: _Run) -> dict:
    rows, constraints = [], []
    for name, t in run.tuning["designs"].items():
        wc = t.get("worst_case") or {}
        rows.append([name, _f(t.get("g"), 4), _f(t.get("r_c_over_r"), 4), _f(t.get("alpha"), 4),
                     _verdict(t.get("stable")) if t.get("stable") is not None else "—", _f(t.get("damping_db")),
                     _f(t.get("gain_margin_db")), _f(t.get("phase_margin_deg")), _f(t.get("modulus_margin")),
                     _f(t.get("disk_margin")), _f(t.get("dc_gain_change_db")), _f(t.get("controller_effort")),
                     _f(wc.get("damping_db")), _f(wc.get("modulus_margin")), _f(t.get("verified")),
                     f"{(t.get('solver') or {}).get('status')}" + (
                         f", {t['solver'].get('iterations')} it, {_f(t['solver'].get('seconds'), 2)} s"
                         if (t.get("solver") or {}).get("iterations") else "")
                     + (f" — {t['error']}" if t.get("error") else "")])
        if t.get("constraints"):
            constraints.append({"name": name, "table": _table(
                ["constraint", "sense", "bound", "value", "slack", "satisfied"],
                [[c["name"], c["sense"], _f(c["bound"]), _f(c["value"]), _f(c["slack"]), _f(c["satisfied"])]
                 for c in t["constraints"]])})
    spec = run.tuning["spec"]
    n_scen = (run.tuning.get("scenarios") or {}).get("n_tubes") or len((run.tuning.get("scenarios") or {}).get("tubes", []) or [])
    note = (f"Constraints: decay rate ≥ {_f(spec['min_decay_rate'])} 1/s, modulus margin ≥ "
            f"{_f(spec['min_modulus_margin'])}, |gain margin| ≥ {_f(spec['min_gain_margin_db'])} dB, |phase margin| ≥ "
            f"{_f(spec['min_phase_margin_deg'])} deg. Worst case over the robust scenario tubes"
            + (f" ({n_scen} tubes)" if n_scen else "") + ". ‘verified’ for a given design means it meets the spec.")
    return {"table": _table(["design", "g", "r_c/r", "α (rad/s)", "nominal loop", "damping (dB)", "gain margin (dB)",
                             "phase margin (deg)", "modulus margin", "disk margin", "DC gain change (dB)",
                             "effort max|KS| (C/V)", "worst damping (dB)", "worst modulus margin", "verified",
                             "solver"], rows, (15,)),
            "constraints": constraints, "note": note}


def _montecarlo(run: _Run) -> dict:
    figs: dict[str, Any] = {}
    if not run.summaries:
        return {"description": "No Monte-Carlo sweep in this study.", "table": _table([], []),
                "worst": _table([], []), "figures": figs}
    names = list(run.summaries)
    s0 = run.summaries[run.first]
    labels, p, lo, hi = [], [], [], []
    for name in names:
        pu = run.summaries[name]["per_method"]["feedback_shaping"]["p_unstable"]
        labels.append(name)
        p.append(pu["estimate"])
        lo.append(pu["wilson95"][0])
        hi.append(pu["wilson95"][1])
    figs["p_unstable"] = {"svg": figures.probability_bars(labels, p, lo, hi, "P(closed loop unstable) under drift"),
                          "caption": "Wilson 95 % intervals. Pure shaping has no loop and cannot go unstable."}
    cols = ("damping_db", "modulus_margin", "gain_margin_db", "phase_margin_deg")
    data = {}
    for name in names:
        c = run.stores[name].read_columns(("method",) + cols)
        m = np.asarray(c["method"]).astype(str) == "feedback_shaping"
        data[name] = {k: np.asarray(c[k], float)[m] for k in cols}
    for key, fig, xl in (("damping_db", "hist_damping", "damping of the tip resonance (dB)"),
                         ("modulus_margin", "hist_modulus", "modulus margin 1/max|S|"),
                         ("gain_margin_db", "hist_gain", "gain margin (dB, signed)"),
                         ("phase_margin_deg", "hist_phase", "phase margin (deg)")):
        figs[fig] = {"svg": figures.histograms({n: data[n][key] for n in names}, xl, xl.split(" (")[0]),
                     "caption": "Stable samples only; unstable ones have no margin and are counted in the legend."}
    for factor, fig, xl in (("resonance_factor", "error_vs_resonance", "resonance factor λ"),
                            ("gain_factor", "error_vs_gain", "gain factor γ")):
        b = s0["binned"].get(factor)
        if not b:
            continue
        edges = np.asarray(b["edges"], float)
        centres = np.sqrt(edges[1:] * edges[:-1]) if b.get("scale") == "log" else 0.5 * (edges[1:] + edges[:-1])
        y, x = {}, {}
        for m in ("shaping", "open_loop_raw", "feedback_raw", "feedback_shaping"):
            if m in b["methods"]:
                y[METHOD_LABELS[m] if m != "feedback_shaping" else f"{METHOD_LABELS[m]} ({run.first})"] = \
                    b["methods"][m]["rms_error_median"]
        for name in names[1:]:
            bb = run.summaries[name]["binned"].get(factor, {}).get("methods", {}).get("feedback_shaping")
            if bb:
                y[f"feedback + shaping ({name})"] = bb["rms_error_median"]
        for k in y:
            x[k] = centres
        figs[fig] = {"svg": figures.binned(x, {k: np.asarray(v, float) for k, v in y.items()}, xl,
                                           "median rms error / amplitude", f"Tracking error against the {xl}",
                                           log_y=True),
                     "caption": "Median over the samples in each bin, other perturbations random."}
    rows = []
    for name in names:
        s = run.summaries[name]
        for m in s["methods"]:
            pm = s["per_method"][m]
            rows.append([name if m.startswith("feedback") else "—", METHOD_LABELS.get(m, m),
                         _interval(pm["p_unstable"]), _f(_q(s, m, "damping_db", "p05")),
                         _f(_q(s, m, "damping_db", "median")), _f(_q(s, m, "modulus_margin", "p05")),
                         _pct(_q(s, m, "rms_error", "median")), _pct(_q(s, m, "rms_error", "p95")),
                         _pct(_q(s, m, "peak_error", "median")), str(pm["n_failed"])])
    worst_rows = []
    for name in names:
        for wc in run.summaries[name].get("worst_case") or []:
            mc = _q(run.summaries[name], wc["method"], wc["figure"], "min" if wc["sense"] == "min" else "max")
            pt = wc.get("point") or {}
            worst_rows.append([name if wc["method"].startswith("feedback") else "—", METHOD_LABELS[wc["method"]],
                               wc["figure"], _f(mc), _f(wc.get("value")) if wc.get("status") == "ok" else wc.get("status"),
                               ", ".join(f"{k.split('_')[0]} {_f(v, 4)}" for k, v in pt.items() if v is not None)])
    u = run.manifest["config"]["uncertainty"]
    desc = ("Each design is evaluated on the same " + f"{s0['samples']} drifted tubes (seed "
            f"{run.manifest['config']['study']['seed']}): " + "; ".join(
                f"{k} {v.get('distribution')} {', '.join(f'{a}={_f(b)}' for a, b in v.items() if a != 'distribution')}"
                if isinstance(v, dict) else f"{k} {v}" for k, v in u.items()) + ". References are designed on the "
            "nominal tube, so shaping errors measure the model mismatch.")
    return {"description": desc, "figures": figs,
            "table": _table(["design", "method", "P(unstable) [95 %]", "damping p05 (dB)", "damping median (dB)",
                             "modulus margin p05", "rms error median", "rms error p95", "peak error median",
                             "failed"], rows, (1,)),
            "worst": _table(["design", "method", "figure", "Monte-Carlo worst", "searched worst", "at"], worst_rows,
                            (1, 2, 5))}


def _provenance(run: _Run) -> dict:
    man = run.manifest
    rows = [["study directory", str(run.dir.name)], ["pmbc", man.get("pmbc")], ["config hash", man["config_hash"]],
            ["seed", str(man["config"]["study"]["seed"])], ["started", man.get("started")],
            # the last computing stage: the study itself is marked finished only after this report is written
            ["finished", (man["stages"].get("sweep") or {}).get("finished", "—")]]
    for stage in ("plant", "reproduce", "tune", "sweep"):
        rec = man["stages"].get(stage, {})
        rows.append([f"stage {stage}", f"{_f(rec.get('seconds'), 3)} s"])
    for name, s in run.summaries.items():
        r = s.get("run", {})
        rows.append([f"sweep {name}", f"{s['samples']} samples, {_f(r.get('samples_per_second'), 3)} samples/s, "
                                      f"{r.get('backend')}, {r.get('n_jobs')} jobs, {_f(r.get('seconds'), 3)} s"])
    rows += [[k, str(v)] for k, v in (man.get("versions") or {}).items()]
    return {"table": _table(["item", "value"], rows, (1,)), "config": run.config_text}


# ---------------------------------------------------------------------------


def _env() -> jinja2.Environment:
    return jinja2.Environment(loader=jinja2.PackageLoader("pmbc.reports", "templates"),
                              autoescape=jinja2.select_autoescape(["html"]), undefined=jinja2.StrictUndefined,
                              trim_blocks=False, lstrip_blocks=False)


def render_report(run_dir: str | Path, generated_at: str | None = None) -> str:
    """The report of a finished study as an HTML string."""
    run = _Run(Path(run_dir))
    scans = _scans(run)
    mc = _montecarlo(run)
    figs = {**_bode_and_poles(run), **scans.pop("figures"), **mc.pop("figures")}
    for key in ("scan_nominal", "scan_worst", "p_unstable", "hist_damping", "hist_modulus", "hist_gain",
                "hist_phase", "error_vs_resonance", "error_vs_gain"):
        figs.setdefault(key, None)
    ctx = {
        "version": __version__, "study_name": run.manifest.get("name") or run.manifest["config"]["study"]["name"],
        "generated_at": TIMESTAMP_PREFIX + (generated_at or datetime.now(timezone.utc).isoformat(timespec="seconds")),
        "glance": _glance(run), "plant": _plant(run), "reproduction": _reproduction(run), "figures": figs,
        "scans": scans, "tuning": _tuning(run), "montecarlo": mc, "provenance": _provenance(run),
    }
    return _env().get_template("report.html").render(**ctx)


def write_report(run_dir: str | Path, generated_at: str | None = None) -> Path:
    """Render and write ``RUN_DIR/report.html``."""
    path = Path(run_dir) / "report.html"
    return write_text(path, render_report(run_dir, generated_at), root=run_dir)
