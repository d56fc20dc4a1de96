"""Figures of the report as inline SVG strings (matplotlib, no files, no network).

Every function takes plain data (arrays, dicts) computed elsewhere and returns
an ``<svg>`` string. Output is deterministic (fixed hash salt, no date), so
that re-rendering a run directory gives the same bytes.

Colours are fixed per method and per design so that every figure of one
report uses the same legend.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.text  # noqa: E402
import numpy as np  # noqa: E402

__all__ = [
    "COLOURS", "colour", "bode", "pole_zero", "scan_plot", "histograms", "binned", "probability_bars",
    "frf_fit",
]

COLOURS = {
    # methods of the Monte-Carlo sweep
    "shaping": "#d95f02",
    "feedback_shaping": "#1b9e77",
    "feedback_raw": "#7570b3",
    "open_loop_raw": "#777777",
    # designs
    "open loop": "#777777",
    "paper": "#1f77b4",
    "nominal": "#2ca02c",
    "robust": "#9467bd",
    # data
    "measured": "#000000",
    "fit": "#d62728",
    "desired": "#000000",
}
_EXTRA = ["#8c564b", "#e377c2", "#bcbd22", "#17becf", "#ff7f0e"]

_RC = {
    "svg.hashsalt": "pmbc",
    "svg.fonttype": "none",
    "font.family": "sans-serif",
    "font.size": 9,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "figure.dpi": 96,
}


def colour(name: str, i: int = 0) -> str:
    """The fixed colour of a method or design; others cycle through a spare palette."""
    return COLOURS.get(name, _EXTRA[i % len(_EXTRA)])


def _svg(fig) -> str:
    # user text (design and study names, file names) is plain text: a "$" must
    # not start matplotlib's mathtext (which fails on "$x" and renders "$a$");
    # none of pmbc's own labels uses mathtext either
    for t in fig.findobj(matplotlib.text.Text):
        t.set_parse_math(False)
        t.set_usetex(False)
    buf = io.StringIO()
    fig.savefig(buf, format="svg", bbox_inches="tight", metadata={"Date": None, "Creator": "pmbc"})
    plt.close(fig)
    text = buf.getvalue()
    return text[text.index("<svg"):]  # drop the XML prolog and doctype: the SVG is inlined in HTML


def _figure(nrows: int = 1, ncols: int = 1, size=(6.4, 3.2), **kw):
    with matplotlib.rc_context(_RC):
        return plt.subplots(nrows, ncols, figsize=size, constrained_layout=True, **kw)


def bode(freq_hz: np.ndarray, responses: Mapping[str, np.ndarray], title: str,
         ylabel: str = "magnitude (dB)", styles: Mapping[str, str] | None = None) -> str:
    """Magnitude (dB) and phase (deg) of several complex responses on one frequency axis (Hz)."""
    with matplotlib.rc_context(_RC):
        fig, (ax_m, ax_p) = _figure(2, 1, size=(6.4, 4.4), sharex=True)
        for i, (label, H) in enumerate(responses.items()):
            H = np.asarray(H)
            ls = (styles or {}).get(label, "-")
            ax_m.semilogx(freq_hz, 20 * np.log10(np.abs(H)), ls, color=colour(label, i), label=label, lw=1.3)
            ax_p.semilogx(freq_hz, np.degrees(np.unwrap(np.angle(H))), ls, color=colour(label, i), lw=1.3)
        ax_m.set_ylabel(ylabel)
        ax_p.set_ylabel("phase (deg)")
        ax_p.set_xlabel("frequency (Hz)")
        ax_m.set_title(title)
        ax_m.legend(loc="best", fontsize=8)
        return _svg(fig)


def pole_zero(poles: Mapping[str, np.ndarray], zeros: Mapping[str, np.ndarray] | None = None,
              title: str = "closed-loop poles") -> str:
    """Pole-zero map in Hz (real part and imaginary part divided by 2 pi)."""
    with matplotlib.rc_context(_RC):
        fig, ax = _figure(size=(6.4, 3.6))
        for i, (label, p) in enumerate(poles.items()):
            p = np.asarray(p, complex) / (2 * np.pi)
            ax.plot(p.real, p.imag, "x", color=colour(label, i), ms=7, mew=1.6, label=f"{label} poles")
        for i, (label, z) in enumerate((zeros or {}).items()):
            z = np.asarray(z, complex) / (2 * np.pi)
            ax.plot(z.real, z.imag, "o", mfc="none", color=colour(label, i), ms=6, label=f"{label} zeros")
        ax.axvline(0.0, color="k", lw=0.8)
        ax.set_xlabel("real part (Hz)")
        ax.set_ylabel("imaginary part (Hz)")
        ax.set_title(title)
        ax.legend(loc="best", fontsize=8)
        return _svg(fig)


def scan_plot(time_s: np.ndarray, desired: np.ndarray, outputs: Mapping[str, np.ndarray], title: str,
              scale: float = 1.0, unit: str = "") -> str:
    """Two periods of the tip displacement for several methods against the desired triangle."""
    t = np.concatenate([time_s, time_s + time_s[-1] + (time_s[1] - time_s[0])]) * 1e3
    with matplotlib.rc_context(_RC):
        fig, ax = _figure(size=(6.4, 3.0))
        ax.plot(t, np.tile(desired, 2) / scale, "--", color=colour("desired"), lw=1.0, label="desired")
        for i, (label, y) in enumerate(outputs.items()):
            ax.plot(t, np.tile(np.asarray(y), 2) / scale, color=colour(label, i), lw=1.2, label=label)
        ax.set_xlabel("time (ms)")
        ax.set_ylabel(f"tip displacement{f' ({unit})' if unit else ''}")
        ax.set_title(title)
        ax.legend(loc="upper right", fontsize=8)
        return _svg(fig)


def histograms(data: Mapping[str, np.ndarray], xlabel: str, title: str, bins: int = 40,
               log_x: bool = False) -> str:
    """Overlaid histograms of one figure per method/design (NaNs are left out and counted)."""
    with matplotlib.rc_context(_RC):
        fig, ax = _figure(size=(6.4, 3.0))
        finite = [np.asarray(v, float)[np.isfinite(v)] for v in data.values()]
        allv = np.concatenate(finite) if any(f.size for f in finite) else np.array([0.0, 1.0])
        if log_x and np.all(allv > 0):
            edges = np.geomspace(allv.min(), allv.max() * 1.0001, bins + 1) if allv.min() < allv.max() else bins
            ax.set_xscale("log")
        else:
            edges = np.linspace(allv.min(), allv.max() + 1e-12, bins + 1) if allv.min() < allv.max() else bins
        for i, ((label, v), f) in enumerate(zip(data.items(), finite)):
            missing = np.asarray(v).size - f.size
            lab = f"{label} (n={f.size}" + (f", {missing} without a value)" if missing else ")")
            ax.hist(f, bins=edges, histtype="step", lw=1.4, color=colour(label, i), label=lab)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("samples")
        ax.set_title(title)
        ax.legend(loc="best", fontsize=8)
        return _svg(fig)


def binned(x_centres: Mapping[str, Sequence[float]], y: Mapping[str, Sequence[float]], xlabel: str,
           ylabel: str, title: str, log_y: bool = False) -> str:
    """Binned statistic (e.g. median tracking error) against a perturbation factor, per method."""
    with matplotlib.rc_context(_RC):
        fig, ax = _figure(size=(8.4, 3.2))
        for i, label in enumerate(y):
            key = label.split(" (")[0] if label.split(" (")[0] in COLOURS else label
            ax.plot(x_centres[label], y[label], "o-", ms=3, color=colour(key, i), label=label)
        if log_y:
            ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
        return _svg(fig)


def probability_bars(labels: Sequence[str], p: Sequence[float], lo: Sequence[float], hi: Sequence[float],
                     title: str) -> str:
    """P(unstable) per design with its Wilson 95 % interval."""
    with matplotlib.rc_context(_RC):
        fig, ax = _figure(size=(6.4, 2.6))
        x = np.arange(len(labels))
        p = np.asarray(p, float)
        err = np.clip(np.vstack([p - np.asarray(lo, float), np.asarray(hi, float) - p]), 0.0, None)
        ax.bar(x, p, color=[colour(name, i) for i, name in enumerate(labels)], alpha=0.8)
        ax.errorbar(x, p, yerr=err, fmt="none", ecolor="k", capsize=4, lw=1)
        ax.set_xticks(x, labels)
        ax.set_ylabel("P(unstable)")
        ax.set_ylim(0, max(0.05, float(np.max(hi)) * 1.2 if len(hi) else 1.0))
        ax.set_title(title)
        return _svg(fig)


def frf_fit(freq_hz: np.ndarray, measured: np.ndarray, fitted: np.ndarray, title: str) -> str:
    """Measured FRF and the identified model, magnitude and phase."""
    return bode(freq_hz, {"measured": measured, "fit": fitted}, title, ylabel="|v2/q| (dB re 1 V/C)",
                styles={"measured": ".", "fit": "-"})
