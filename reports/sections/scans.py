"""Section "Raster scan": periodic steady state (nominal and worst tube) and the start-up transient.

The steady-state waveforms are exact harmonic sums (:func:`pmbc.model.waveforms`);
the start-up is a time-domain simulation from rest (:func:`pmbc.model.simulate`)
of the same reference, so its departure from the steady state shows how
long the slow closed-loop poles take to die out.
"""

from __future__ import annotations

import numpy as np

from pmbc import model

from .. import figures, figures_loops
from ..drawing import later
from .fmt import num, pct, table
from .run import Run

__all__ = ["scans", "settling_time", "SETTLING_BAND", "MAX_TRANSIENT_SAMPLES"]

#: The settling band: the departure from the periodic steady state, as a fraction of the scan amplitude.
SETTLING_BAND = 0.02
_MAX_TRANSIENT_S = 4.0
#: At most this many simulated samples (whole periods, at least one): a fast scan or a fine
#: time grid shortens the window instead of asking for terabytes
MAX_TRANSIENT_SAMPLES = 2**20


def settling_time(t: np.ndarray, deviation: np.ndarray, band: float = SETTLING_BAND) -> float | None:
    """First time after which ``|deviation|`` stays within ``band`` (None if it never does in the window)."""
    out = np.flatnonzero(np.abs(deviation) > band)
    if out.size == 0:
        return 0.0
    if out[-1] >= t.size - 1:
        return None
    return float(t[out[-1] + 1])


def _key(run: Run, method: str, design: str) -> str | None:
    s = next((s for s in run.schemes if s.method == method and (not s.has_loop or s.design == design)), None)
    return s.key if s else None


def _cases(run: Run, tube: model.Tube, name: str) -> dict:
    """(reference harmonics, output response, charge response, transfer) per method, designed on the nominal tube."""
    scan = run.scan
    nominal, loop = run.loop(name), run.loop(name, tube)
    h = loop.freqresps(("open_d", "d", "S"), scan.harmonic_rad_s)
    G_nom, T_nom = nominal.transfer("open_d"), nominal.transfer("d")
    cases = {"open_loop_raw": (model.raw_reference(G_nom, scan), h["open_d"], None, loop.transfer("open_d")),
             "shaping": (model.shaped_reference(G_nom, scan), h["open_d"], None, loop.transfer("open_d"))}
    if loop.stable and nominal.stable:
        cases["feedback_raw"] = (model.raw_reference(T_nom, scan), h["d"], h["S"], loop.transfer("d"))
        cases["feedback_shaping"] = (model.shaped_reference(T_nom, scan), h["d"], h["S"], loop.transfer("d"))
    return cases


def _waves(run: Run, tube: model.Tube, name: str, methods=None) -> tuple[np.ndarray, dict]:
    scan = run.scan
    cases = _cases(run, tube, name)
    desired = model.waveforms(cases["shaping"][0], cases["shaping"][1], None, scan)["desired"]
    out = {}
    for m, (r, H, Hq, _) in cases.items():
        key = _key(run, m, name)
        if key is not None and (methods is None or m in methods):
            out[key] = model.waveforms(r, H, Hq, scan)["output"]
    return desired, out


def _transient(run: Run, name: str):
    """Start-up from rest of pure shaping and feedback + shaping (design ``name``) on the nominal tube."""
    scan = run.scan
    cases = _cases(run, run.tube, name)
    loop = run.loop(name)
    decay = [-float(np.max(np.real(loop.poles)))] if loop.stable else []
    decay.append(-float(np.max(np.real(np.roots(np.asarray(model.tube_tf(run.tube).den, float))))))
    period = 1.0 / scan.frequency_hz
    dur = min(_MAX_TRANSIENT_S, max(6.0 / max(min(decay), 1e-3), 4 * period))
    n_per = int(np.ceil(dur / period))
    n_per = max(1, min(n_per, MAX_TRANSIENT_SAMPLES // scan.samples_per_period))
    # the scan's own time grid: a coarser one aliases the shaped reference's upper harmonics (several %)
    dt = period / scan.samples_per_period
    t = np.arange(n_per * scan.samples_per_period) * dt
    devs, settle = {}, {}
    for m in ("shaping", "feedback_shaping"):
        key = _key(run, m, name)
        if m not in cases or key is None:
            continue
        r, H, _, transfer = cases[m]
        ones = np.ones_like(H)
        u = np.tile(model.waveforms(r, ones, None, scan)["output"], n_per)
        y_pss = np.tile(model.waveforms(r, H, None, scan)["output"], n_per)
        y = model.simulate(transfer, u, dt, hold="foh")
        dev = (y - y_pss) / scan.amplitude
        devs[key], settle[key] = dev, settling_time(t, dev)
    return t, devs, settle


def scans(run: Run) -> dict:
    """Reproduction table of the paper's scan, steady-state figures, the start-up transient."""
    rep = run.reproduction["scan"]
    rows = [[m, pct(rep[c].get("rms_error")), pct(rep[c].get("peak_error")), pct(rep[c].get("rms_error_central")),
             num(rep[c].get("peak_charge"), 4, " C")]
            for m, c in (("open loop, raw triangle", "open_loop_raw"), ("pure input shaping", "open_loop_shaped"),
                         ("feedback, raw triangle", "closed_loop_raw"), ("feedback + shaping", "closed_loop_shaped"))]
    scan = run.scan
    name = next(iter(run.designs), None)
    figs: dict = {}
    if name is not None and run.schemes:
        desired, w = _waves(run, run.tube, name)
        labels = {run.scheme(k).label: v for k, v in w.items()}
        figs["scan_nominal"] = {
            "svg": later(figures.scan_plot, scan.time_s, desired, labels,
                         f"Periodic steady state, nominal tube, {name} design (Figs. 5 and 10)",
                         scale=scan.amplitude, unit="× scan amplitude", styles=run.styles(list(w))),
            "caption": "Periodic steady state (every start-up transient has died out): the raw triangle (statically "
                       "calibrated) and eq. (5) shaping, open and closed loop. Shaping is exact on the model it "
                       "inverts, so on the nominal tube it coincides with the desired triangle."}
        t, devs, settle = _transient(run, name)
        if devs:
            figs["transient"] = {
                "svg": later(figures_loops.transient, t, {run.scheme(k).label: v for k, v in devs.items()},
                             {run.scheme(k).label: v for k, v in settle.items()}, SETTLING_BAND,
                             f"Start-up from rest, nominal tube, {name} design",
                             styles=run.styles(list(devs))),
                "caption": f"Time-domain simulation from rest (exact discretisation, first-order hold) of the same "
                           f"reference, minus the periodic steady state, over {t.size // scan.samples_per_period} "
                           f"scan periods ({num(t.size * (t[1] - t[0]), 3)} s). Settling time: the last time the "
                           f"departure exceeds {pct(SETTLING_BAND)} of the scan amplitude (dashed vertical lines)."}
    s = run.summaries.get(run.first) if run.first else None
    worst = (s or {}).get("per_method", {}).get("feedback_shaping", {}).get("worst_samples", {}).get("rms_error")
    if worst and name is not None:
        pole = worst.get("piston_pole")
        tube = run.tube.perturbed(resonance_factor=worst["resonance_factor"], gain_factor=worst["gain_factor"],
                                  damping_factor=worst["damping_factor"],
                                  feedthrough_factor=worst.get("feedthrough_factor", 1.0),
                                  piston_pole=pole if pole is not None else None)
        desired, w = _waves(run, tube, run.first, ("shaping", "feedback_shaping"))
        figs["scan_worst"] = {
            "svg": later(figures.scan_plot, scan.time_s, desired, {run.scheme(k).label: v for k, v in w.items()},
                         f"Worst sampled tube for feedback + shaping ({run.first}), periodic steady state",
                         scale=scan.amplitude, unit="× scan amplitude", styles=run.styles(list(w))),
            "caption": f"Sample {worst['sample']}: resonance ×{num(worst['resonance_factor'], 4)}, gain "
                       f"×{num(worst['gain_factor'], 4)}, damping ×{num(worst['damping_factor'], 3)}, piston pole "
                       f"{num(pole) + ' rad/s' if pole is not None else 'absent'}; references designed on the "
                       "nominal tube."}
    return {"frequency": f"{scan.frequency_hz:g} Hz",
            "table": table(["method (the paper's tube and design)", "rms error", "peak error",
                            "rms error, central 80 %", "peak charge"], rows), "figures": figs}
