"""Reproduce the paper end to end, number by number, and list its errata.

Everything here is computed from Table 1 and the design knobs through the
model core; :mod:`reports.paper` only supplies what the paper *prints*, for
comparison. The result is a plain JSON-safe dict (the ``reproduction.json``
contract of issue 2).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pmbc import model
from pmbc.model import ClosedLoop, Design, Rational, Scan, Tube, json_safe
from pmbc.model.plant import g_vi, g_vq_full
from pmbc.model.poly import peval

from . import paper

__all__ = ["reproduce", "summary_lines"]


def _monic(H: Rational) -> dict:
    den = np.asarray(H.den, float)
    return {"num": (np.asarray(H.num, float) / den[0]).tolist(), "den": (den / den[0]).tolist()}


def _rel(a: float, b: float) -> float:
    return abs(a - b) / max(abs(b), 1e-300)


def _loop_entry(loop: ClosedLoop) -> dict:
    m = loop.metrics()
    d = m.to_dict()
    d["poles"] = [[float(p.real), float(p.imag)] for p in np.sort_complex(loop.poles)]
    return d


def _scan_cases(nominal: Tube, K: Rational, sign: int | None, scan: Scan) -> dict:
    """The four triangle scans of Figs. 5 and 10 on the nominal tube."""
    G = model.tube_tf(nominal).g_dq
    Gk = model.harmonic_response(G, scan)
    cases: dict[str, Any] = {
        "open_loop_raw": model.tracking_metrics(model.raw_reference(G, scan), Gk, None, scan).to_dict(),
        "open_loop_shaped": model.tracking_metrics(model.shaped_reference(G, scan), Gk, None, scan).to_dict(),
    }
    if sign is None:
        for case in ("closed_loop_raw", "closed_loop_shaped"):
            cases[case] = {"status": "no stabilising feedback sign"}
        return cases
    loop = ClosedLoop(nominal, K, sign=sign)
    T, S = loop.transfer("d"), loop.transfer("S")
    Tk, Sk = model.harmonic_response(T, scan), model.harmonic_response(S, scan)
    cases["closed_loop_raw"] = model.tracking_metrics(model.raw_reference(T, scan), Tk, Sk, scan).to_dict()
    cases["closed_loop_shaped"] = model.tracking_metrics(model.shaped_reference(T, scan), Tk, Sk, scan).to_dict()
    for case in ("closed_loop_raw", "closed_loop_shaped"):
        cases[case]["sign"] = sign
        cases[case]["stable"] = True
    return cases


def _errata(fit: model.EmpiricalFit, phys: model.PhysicalParams, design: Design,
            loops: list[dict], full_loops: list[dict]) -> list[dict]:
    """Compare every printed number with its recomputation; keep the mismatches."""
    out: list[dict] = []
    chain = model.controller_chain(phys.k, phys.k0, phys.m, phys.r, design.g, design.r_c_over_r,
                                   design.alpha, design.c_t)

    def add(where, printed, computed, note):
        out.append({"where": where, "printed": printed, "computed": computed, "note": note})

    # Table 2: flag every value that does not agree with its recomputation at the printed precision
    formulas = {"k": "k = K/a2", "k0": "k0 = K/a2 - d", "m": "m = k/a2", "r": "r = m a1"}
    for name, text in paper.TABLE2.items():
        printed = float(text)
        computed = float(getattr(phys, name))
        digits = len(text.lower().split("e")[0].replace(".", "").lstrip("0"))
        if float(f"{computed:.{digits}g}") != printed:
            add(f"Table 2, {name}", printed, computed,
                f"{formulas[name]} from Table 1 is {computed:.{digits}g} at the printed {digits} significant "
                f"figures (relative difference {_rel(printed, computed):.1e}): a rounding slip in the print")

    # eq. (3): third term needs k0
    s_test = np.array([3.0, 40.0, 700.0])
    alpha = design.alpha
    Gvi = g_vi(phys.k, phys.k0, phys.m, phys.r, alpha)
    sGvi = s_test * peval(Gvi.num, s_test) / peval(Gvi.den, s_test)
    Gvq = g_vq_full(phys.k, phys.k0, phys.m, phys.r, alpha)
    corrected = peval(Gvq.num, s_test) / peval(Gvq.den, s_test)
    as_printed = corrected + phys.k0 * alpha / (s_test + alpha) - alpha / (s_test + alpha)
    err_corr = float(np.max(np.abs(corrected - sGvi) / np.abs(sGvi)))
    err_print = float(np.max(np.abs(as_printed - sGvi) / np.abs(sGvi)))
    if err_print > 1e-6 > err_corr:
        add("eq. (3), third term", "-alpha/(s + alpha)", "-k0 alpha/(s + alpha)",
            f"s G_vi of eq. (2) equals eq. (3) only with the factor k0 (relative mismatch of the printed "
            f"form {err_print:.2g} at s = 3, 40, 700; corrected form {err_corr:.1e})")

    # eq. (6): which shunt form gives the zero of eq. (8)
    r_c = design.r_c_over_r * phys.r
    z_print = float(np.roots(np.asarray(model.shunt_as_printed(phys.k, phys.m, r_c, design.g).num, float))[0])
    z_corr = float(np.roots(np.asarray(chain["N"].num, float))[0])
    if _rel(z_print, paper.EQ8_ZEROS[1]) > 0.01:
        add("eq. (6), shunt numerator", "g^2 (k m s + r_c)", "g^2 k (m s + r_c)",
            f"the printed form puts the shunt zero at {z_print:.4g} rad/s, not at the {paper.EQ8_ZEROS[1]:g} of "
            f"eq. (8); the bending-mode impedance of eq. (1) with r -> r_c gives {z_corr:.6g} rad/s")

    # eq. (8): gain and denominator
    Na, Na_s = chain["N_a"], chain["N_a_scaled"]
    gain_unscaled = float(Na.num[0])
    gain_scaled = float(Na_s.num[0])
    if _rel(paper.EQ8_GAIN, gain_unscaled) > 0.01:
        add("eq. (8), leading coefficient", paper.EQ8_GAIN, gain_unscaled,
            f"g^2 k = {gain_unscaled:.4g} (or {gain_scaled:.4g} after the 1/c_t scaling); 0.287 matches "
            "neither (a dropped digit of 0.2087?)")
    den_unscaled = np.asarray(Na.den, float)
    den_scaled = np.asarray(Na_s.den, float)
    printed = np.asarray(paper.EQ8_DEN)
    if np.max(np.abs(den_unscaled - printed) / printed) > 0.01 and np.max(np.abs(den_scaled - printed) / printed) < 0.01:
        add("eq. (8), denominator", list(paper.EQ8_DEN), den_unscaled.tolist(),
            "eq. (7) applied to N(s) of eq. (6) gives this denominator; the printed one, "
            f"{np.array2string(den_scaled, precision=4)}, is eq. (7) applied to N(s)/c_t, i.e. the 1/c_t "
            "scaling of eq. (10) was applied before the augmentation, while the printed numerator is unscaled")

    # eq. (9): approximate zero vs eq. (10)
    K = chain["K"]
    z_K = float(np.roots(np.asarray(K.num, float))[0])
    if _rel(paper.EQ9_APPROX_ZERO, z_K) > 1e-3:
        add("eq. (9), approximation", f"0.287 (s + {-paper.EQ9_APPROX_ZERO:g})", f"(s + {-z_K:.6g}), as in eq. (10)",
            "(s + 10)(s + 1848)/s ~ s + 1858 is the large-s expansion, but eq. (10) drops (s + alpha)/s and keeps "
            f"s + {-z_K:.4g}; the two approximations disagree")

    # eq. (10): coefficients (should match)
    num10 = np.asarray(K.num, float)
    if np.max(np.abs(num10 - np.asarray(paper.EQ10_NUM)) / np.asarray(paper.EQ10_NUM)) > 1e-3:
        add("eq. (10), numerator", list(paper.EQ10_NUM), num10.tolist(), "recomputed from Table 1")

    # eq. (11): feedback sign
    by_sign = {entry["sign"]: entry for entry in loops}
    printed_loop = by_sign[paper.EQ11_SIGN]
    if not printed_loop["stable"]:
        other = by_sign[-paper.EQ11_SIGN]
        worst = max(printed_loop["poles"], key=lambda p: p[0])
        add("eq. (11), feedback sign", "G/(1 + K G)",
            "G/(1 - K G)" if other["stable"] else "neither sign is stable",
            f"with K of eq. (10) and G of eq. (4) the printed negative feedback has closed-loop poles at "
            f"{worst[0]:.4g} +- {abs(worst[1]):.4g}j (unstable); the frequency-response 'damping' of "
            "G/(1 + KG) is then meaningless. Positive feedback (q = r + K v2) is stable"
            + (f" and damps the sensor-voltage peak by {other['damping_v2_db']:.3g} dB, the tip displacement "
               f"by {other['damping_db']:.3g} dB" if other["stable"] else ""))

    # eq. (9), exact (with integrator): internal stability
    design_exact = Design(design.g, design.r_c_over_r, design.alpha, design.c_t, integrator=True)
    Kx = model.controller(design_exact, phys)
    full_tube = Tube(phys, piston_pole=design.alpha)
    for sign in (1, -1):
        if not any(e["sign"] == sign and e["stable"] for e in loops):
            continue
        lx = ClosedLoop(full_tube, Kx, sign=sign)
        if not lx.stable:
            p = lx.poles[np.argmax(lx.poles.real)]
            add("eq. (9), exact charge controller", "N_q = N_a/s (approximation 'has the advantage of not "
                "containing an integrator')", f"closed-loop pole at {p.real:.3g} rad/s",
                "with the physical plant of eq. (3) the controller's integrator cancels the plant's zero at "
                "s = 0: the loop is not internally stable, so dropping the integrator is a necessity, not a "
                "convenience")
    return out


def reproduce(scan: Scan | None = None, fit: model.EmpiricalFit | None = None,
              design: Design | None = None) -> dict:
    """Recompute the paper: Table 2, eqs. (8)-(10), both loops of eq. (11), margins, scans, errata.

    Parameters
    ----------
    scan : Scan, optional
        Triangle scan (default: 40 Hz as in Figs. 5 and 10).
    fit : EmpiricalFit, optional
        Table 1 (default: the paper's).
    design : Design, optional
        The knobs (default: the paper's g = 1.6, r_c = 40 r, alpha = 10, c_t = 10 nF).

    Returns
    -------
    dict
        JSON-safe; see the ``reproduction.json`` contract.
    """
    scan = scan or model.PAPER_SCAN
    fit = fit or model.PAPER_EMPIRICAL
    design = design or model.PAPER_DESIGN
    phys = fit.to_physical()
    tube = Tube(phys)
    chain = model.controller_chain(phys.k, phys.k0, phys.m, phys.r, design.g, design.r_c_over_r,
                                   design.alpha, design.c_t)
    K = model.controller(design, phys)
    loops = [_loop_entry(ClosedLoop(tube, K, sign=s)) for s in (1, -1)]
    full_tube = Tube(phys, piston_pole=design.alpha)
    full_loops = [_loop_entry(ClosedLoop(full_tube, K, sign=s)) for s in (1, -1)]
    for e in loops:
        e["plant"] = "eq. (4)"
    for e in full_loops:
        e["plant"] = f"eq. (3), true piston pole = {design.alpha:g} rad/s"
    # the scans use the printed sign if it is stable, otherwise the other one if that is
    stable_signs = [e["sign"] for e in loops if e["stable"]]
    sign = next((s for s in (paper.EQ11_SIGN, -paper.EQ11_SIGN) if s in stable_signs), None)
    zeros_Na = np.sort(np.roots(np.asarray(chain["N_a_scaled"].num, float)).real)
    out = {
        "empirical": fit.to_dict(),
        "physical": phys.to_dict(),
        "table2_printed": {k: float(v) for k, v in paper.TABLE2.items()},
        "resonance_hz": float(fit.resonance_hz),
        "open_loop_damping_ratio": float(fit.damping_ratio),
        "controller": {
            "g": design.g, "r_c": design.r_c_over_r * float(phys.r), "r_c_over_r": design.r_c_over_r,
            "alpha": design.alpha, "c_t": design.c_t,
            "N": _monic(chain["N"]),
            "N_a": _monic(chain["N_a_scaled"]),
            "N_a_unscaled": _monic(chain["N_a"]),
            "N_a_zeros": zeros_Na.tolist(),
            "N_a_gain_unscaled": float(chain["N_a"].num[0]),
            "K": _monic(K),
            "K_zeros": np.roots(np.asarray(K.num, float)).real.tolist(),
            "K_poles": [[float(p.real), float(p.imag)] for p in np.sort_complex(np.roots(np.asarray(K.den, float)))],
            "note": "N_a and K use the 1/c_t scaling before the augmentation, which is what reproduces the "
                    "denominators of eqs. (8)-(10); N_a_unscaled is eq. (7) applied to eq. (6) as written",
        },
        "stabilising_sign": sign,
        "loops": loops,
        "loops_full_model": full_loops,
        "scan": {"settings": scan.to_dict(), **_scan_cases(tube, K, sign, scan)},
    }
    out["errata"] = _errata(fit, phys, design, loops, full_loops)
    return json_safe(out)


def _fmt(v, spec=".4g", unit=""):
    if v is None:
        return "n/a"
    if isinstance(v, str):
        return v
    return f"{v:{spec}}{unit}"


def summary_lines(rep: dict) -> list[str]:
    """A short readable summary of :func:`reproduce`'s result."""
    p = rep["physical"]
    c = rep["controller"]
    lines = [
        f"Table 2 from Table 1: k = {p['k']:.6g}, k0 = {p['k0']:.6g}, m = {p['m']:.5g}, r = {p['r']:.5g}",
        f"resonance {rep['resonance_hz']:.2f} Hz, open-loop damping ratio {rep['open_loop_damping_ratio']:.4g}",
        "N_a zeros (eq. 8): " + ", ".join(f"{z:.5g}" for z in c["N_a_zeros"]),
        "K (eq. 10): num " + " ".join(f"{v:.4g}" for v in c["K"]["num"]) + " / den "
        + " ".join(f"{v:.4g}" for v in c["K"]["den"]),
    ]
    for e in rep["loops"]:
        worst = max(e["poles"], key=lambda q: q[0])
        verdict = "stable" if e["stable"] else "UNSTABLE"
        lines.append(
            f"sign {e['sign']:+d} ({'q = r + K v2' if e['sign'] > 0 else 'q = r - K v2, eq. 11 as printed'}): "
            f"{verdict}, rightmost pole {worst[0]:.4g}{worst[1]:+.4g}j"
            + (f"; damping {e['damping_db']:.2f} dB (tip), {e['damping_v2_db']:.2f} dB (v2); "
               f"GM {_fmt(e['gain_margin'])} ({_fmt(e['gain_margin_db'], '.3g')} dB), "
               f"PM {_fmt(e['phase_margin_deg'], '.3g')} deg, MM {_fmt(e['modulus_margin'], '.3g')}, "
               f"disk {_fmt(e['disk_margin'], '.3g')}, delay {_fmt(e['delay_margin_s'], '.3g')} s"
               if e["stable"] else "")
        )
    for case in ("open_loop_raw", "open_loop_shaped", "closed_loop_raw", "closed_loop_shaped"):
        t = rep["scan"][case]
        if "rms_error" in t:
            lines.append(f"scan {case:<19} rms {100 * t['rms_error']:.3g} %, peak {100 * t['peak_error']:.3g} %, "
                         f"central rms {100 * t['rms_error_central']:.3g} %, peak charge {t['peak_charge']:.3g} C")
        else:
            lines.append(f"scan {case:<19} {t.get('status')}")
    lines.append(f"errata found: {len(rep['errata'])}")
    for e in rep["errata"]:
        lines.append(f"  - {e['where']}: printed {e['printed']}, computed {e['computed']}")
    return lines
