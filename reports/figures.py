"""Figures of the report as inline SVG strings (matplotlib, no files, no network).

Every function takes plain data (arrays, dicts) computed elsewhere and returns
an ``<svg>`` string. Output is deterministic (fixed hash salt, no date), so
that re-rendering a run directory gives the same bytes.

Colours. A report assigns one colour per scheme once (:func:`palette`, from
the list of schemes in canonical order) and passes it to every figure as
``styles``: ``{label: {"color": .., "gid": .., "ls": ..}}``. The artists of a
scheme carry the SVG id :func:`scheme_gid` of the scheme, so a test can read
the colour of each scheme back from every figure. Legends sit outside the
axes (right of the data), in a 9 pt font on figures drawn 10 inches wide,
which the page scales to the column width.
"""

from __future__ import annotations

import io
import re
from collections.abc import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.text  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402

__all__ = [
    "PALETTE", "FIXED", "palette", "scheme_gid", "colour", "bode", "magnitudes", "scan_plot", "histograms",
    "binned", "probability_bars", "frf_fit", "cdf", "paired_scatter",
]

#: Colour-blind-safe palette, best first: Okabe & Ito (2008) without yellow, then Paul Tol's "muted"
#: scheme (2021), then a few of Tol's "dark" and "light" colours; the sets share no colour.
PALETTE = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9",
           "#332288", "#882255", "#44AA99", "#999933", "#AA4499", "#CC6677", "#88CCEE", "#DDCC77", "#000000",
           "#225555", "#663333", "#EE8866", "#44BB99", "#BBCC33", "#FFAABB")
#: Colours of lines that are not schemes (never in :data:`PALETTE`).
FIXED = {"open loop": "#7F7F7F", "desired": "#404040", "measured": "#404040", "fit": "#B2182B"}
WIDTH_IN = 10.0  # every figure is drawn this wide; the page scales it to the column (CSS)

_RC = {
    "svg.hashsalt": "pmbc",
    "svg.fonttype": "none",
    "font.family": "sans-serif",
    "font.size": 10,
    "legend.fontsize": 9,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "figure.dpi": 96,
}


def palette(schemes: Sequence[str]) -> dict[str, str]:
    """One distinct colour per scheme, in the given (canonical) order.

    Parameters
    ----------
    schemes : sequence of str
        Scheme names in the report's canonical order (duplicates are ignored).

    Raises
    ------
    ValueError
        With more schemes than :data:`PALETTE` has colours (no two may share one).
    """
    names = list(dict.fromkeys(schemes))
    if len(names) > len(PALETTE):
        raise ValueError(f"{len(names)} schemes but only {len(PALETTE)} distinguishable colours; "
                         "evaluate fewer methods or designs per study")
    return dict(zip(names, PALETTE))


def scheme_gid(scheme: str, kind: str = "scheme") -> str:
    """The SVG id of a scheme's (or, with ``kind="design"``, a design's) artists: injective, safe for any name.

    Every character but letters, digits and ``_`` is escaped, so a suffix such as ``-phase`` (a second
    artist of the same scheme) can never be confused with another scheme's id.
    """
    return f"{kind}-" + re.sub(r"[^A-Za-z0-9_]", lambda m: f".{ord(m.group()):x}.", scheme)


def colour(name: str, i: int = 0) -> str:
    """Colour of a line that has no style: the fixed ones, else a grey cycle (never a scheme colour)."""
    return FIXED.get(name, ("#7F7F7F", "#A0A0A0", "#5A5A5A")[i % 3])


def _style(styles: Mapping | None, label: str, i: int) -> dict:
    st = dict((styles or {}).get(label) or {})
    st.setdefault("color", colour(label, i))
    st.setdefault("ls", "-")
    return st


def _gid(artist, st: dict) -> None:
    if st.get("gid"):
        artist.set_gid(st["gid"])


def _svg(fig) -> str:
    # user text (design and study names, file names) is plain text: a "$" must
    # not start matplotlib's mathtext (which fails on "$x" and renders "$a$");
    # none of pmbc's own labels uses mathtext either
    for t in fig.findobj(matplotlib.text.Text):
        t.set_parse_math(False)
        t.set_usetex(False)
    # log-axis tick labels are mathtext ("10^{3}") by default: plain numbers instead
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            if axis.get_scale() == "log":
                axis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
                axis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    buf = io.StringIO()
    fig.savefig(buf, format="svg", bbox_inches="tight", metadata={"Date": None, "Creator": "pmbc"})
    plt.close(fig)
    text = buf.getvalue()
    return text[text.index("<svg"):]  # drop the XML prolog and doctype: the SVG is inlined in HTML


def _figure(nrows: int = 1, ncols: int = 1, height: float = 3.4, **kw):
    with matplotlib.rc_context(_RC):
        return plt.subplots(nrows, ncols, figsize=(WIDTH_IN, height), constrained_layout=True, **kw)


def _legend(ax, **kw) -> None:
    """Legend right of the axes, outside the data."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False, borderaxespad=0.0, **kw)


def bode(freq_hz: np.ndarray, responses: Mapping[str, np.ndarray], title: str,
         ylabel: str = "magnitude (dB)", styles: Mapping | None = None, markers: Mapping | None = None) -> str:
    """Magnitude (dB) and phase (deg) of several complex responses on one log frequency axis (Hz).

    ``markers`` gives ``{label: "."}`` for measured points drawn without a line.
    """
    with matplotlib.rc_context(_RC):
        fig, (ax_m, ax_p) = _figure(2, 1, height=5.0, sharex=True)
        for i, (label, H) in enumerate(responses.items()):
            H = np.asarray(H)
            st = _style(styles, label, i)
            fmt = (markers or {}).get(label, st["ls"])
            (a,) = ax_m.semilogx(freq_hz, 20 * np.log10(np.abs(H)), fmt, color=st["color"], label=label, lw=1.4)
            (b,) = ax_p.semilogx(freq_hz, np.degrees(np.unwrap(np.angle(H))), fmt, color=st["color"], lw=1.4)
            _gid(a, st)
            _gid(b, {"gid": st.get("gid") and st["gid"] + "-phase"})
        ax_m.set_ylabel(ylabel)
        ax_p.set_ylabel("phase (deg)")
        ax_p.set_xlabel("frequency (Hz)")
        ax_m.set_title(title)
        _legend(ax_m)
        return _svg(fig)


def frf_fit(freq_hz: np.ndarray, measured: np.ndarray, fitted: np.ndarray, title: str) -> str:
    """Measured FRF and the identified model, magnitude and phase."""
    return bode(freq_hz, {"measured": measured, "fit": fitted}, title, ylabel="|v2/q| (dB re 1 V/C)",
                markers={"measured": "."})


def magnitudes(freq_hz: np.ndarray, panels: Mapping[str, Mapping[str, np.ndarray]],
               bounds: Mapping[str, tuple[float, str]] | None = None, styles: Mapping | None = None,
               title: str = "") -> str:
    """Stacked magnitude plots (dB), one panel per transfer (e.g. ``|S|``, ``|T|``, ``|KS|``), with bounds.

    Parameters
    ----------
    panels : {panel title: {label: complex response}}
    bounds : {panel title: (bound as a magnitude ratio, its label)}
        Drawn as a dashed horizontal line: the tuning constraint on that transfer.
    """
    with matplotlib.rc_context(_RC):
        fig, axes = _figure(len(panels), 1, height=2.3 * len(panels) + 0.6, sharex=True, squeeze=False)
        for ax, (name, curves) in zip(axes[:, 0], panels.items()):
            for i, (label, H) in enumerate(curves.items()):
                st = _style(styles, label, i)
                (a,) = ax.semilogx(freq_hz, 20 * np.log10(np.abs(np.asarray(H))), st["ls"], color=st["color"],
                                   lw=1.4, label=label)
                _gid(a, st)
            if bounds and name in bounds:
                value, text = bounds[name]
                ax.axhline(20 * np.log10(value), color="#B2182B", ls="--", lw=1.2, label=text)
            ax.set_ylabel(f"{name} (dB)")
            _legend(ax)
        axes[-1, 0].set_xlabel("frequency (Hz)")
        if title:
            axes[0, 0].set_title(title)
        return _svg(fig)


def scan_plot(time_s: np.ndarray, desired: np.ndarray, outputs: Mapping[str, np.ndarray], title: str,
              scale: float = 1.0, unit: str = "", styles: Mapping | None = None) -> str:
    """Two periods of the tip displacement in periodic steady state against the desired triangle."""
    t = np.concatenate([time_s, time_s + time_s[-1] + (time_s[1] - time_s[0])]) * 1e3
    with matplotlib.rc_context(_RC):
        fig, ax = _figure(height=3.2)
        ax.plot(t, np.tile(desired, 2) / scale, "--", color=colour("desired"), lw=1.0, label="desired")
        for i, (label, y) in enumerate(outputs.items()):
            st = _style(styles, label, i)
            (a,) = ax.plot(t, np.tile(np.asarray(y), 2) / scale, st["ls"], color=st["color"], lw=1.3, label=label)
            _gid(a, st)
        ax.set_xlabel("time in periodic steady state (ms)")
        ax.set_ylabel(f"tip displacement{f' ({unit})' if unit else ''}")
        ax.set_title(title)
        _legend(ax)
        return _svg(fig)


def histograms(data: Mapping[str, np.ndarray], xlabel: str, title: str, bins: int = 40,
               log_x: bool = False, styles: Mapping | None = None) -> str:
    """Overlaid histograms of one figure per scheme or design (NaNs are left out and counted)."""
    with matplotlib.rc_context(_RC):
        fig, ax = _figure(height=3.0)
        finite = [np.asarray(v, float)[np.isfinite(v)] for v in data.values()]
        allv = np.concatenate(finite) if any(f.size for f in finite) else np.array([0.0, 1.0])
        if log_x and np.all(allv > 0):
            edges = np.geomspace(allv.min(), allv.max() * 1.0001, bins + 1) if allv.min() < allv.max() else bins
            ax.set_xscale("log")
        else:
            edges = np.linspace(allv.min(), allv.max() + 1e-12, bins + 1) if allv.min() < allv.max() else bins
        for i, ((label, v), f) in enumerate(zip(data.items(), finite)):
            st = _style(styles, label, i)
            missing = np.asarray(v).size - f.size
            lab = f"{label} (n={f.size}" + (f", {missing} without a value)" if missing else ")")
            *_, patches = ax.hist(f, bins=edges, histtype="step", lw=1.5, color=st["color"], label=lab)
            for p in patches:
                _gid(p, st)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("samples")
        ax.set_title(title)
        _legend(ax)
        return _svg(fig)


def binned(x_centres: Mapping[str, Sequence[float]], y: Mapping[str, Sequence[float]], xlabel: str,
           ylabel: str, title: str, log_y: bool = False, styles: Mapping | None = None) -> str:
    """Binned statistic (e.g. median tracking error) against a perturbation factor, per scheme."""
    with matplotlib.rc_context(_RC):
        fig, ax = _figure(height=3.2)
        for i, label in enumerate(y):
            st = _style(styles, label, i)
            (a,) = ax.plot(x_centres[label], y[label], "o" + st["ls"], ms=3, color=st["color"], label=label)
            _gid(a, st)
        if log_y:
            ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        _legend(ax)
        return _svg(fig)


def probability_bars(labels: Sequence[str], p: Sequence[float], lo: Sequence[float], hi: Sequence[float],
                     title: str, styles: Mapping | None = None) -> str:
    """P(unstable) per scheme with its Wilson 95 % interval, in percent."""
    with matplotlib.rc_context(_RC):
        fig, ax = _figure(height=max(1.6, 0.35 * len(labels) + 0.9))
        y = np.arange(len(labels))
        p = 100 * np.asarray(p, float)
        lo_, hi_ = 100 * np.asarray(lo, float), 100 * np.asarray(hi, float)
        err = np.clip(np.vstack([p - lo_, hi_ - p]), 0.0, None)
        bars = ax.barh(y, p, color=[_style(styles, n, i)["color"] for i, n in enumerate(labels)], alpha=0.85)
        for i, (bar, n) in enumerate(zip(bars, labels)):
            _gid(bar, _style(styles, n, i))
        ax.errorbar(p, y, xerr=err, fmt="none", ecolor="k", capsize=4, lw=1)
        ax.set_yticks(y, labels)
        ax.invert_yaxis()
        ax.set_xlabel("P(unstable) (%)")
        ax.set_xlim(0, max(1.0, float(np.max(hi_)) * 1.15 if len(hi_) else 100.0))
        ax.set_title(title)
        return _svg(fig)


def cdf(data: Mapping[str, np.ndarray], xlabel: str, title: str, styles: Mapping | None = None,
        log_x: bool = True, max_steps: int = 1500) -> str:
    """Empirical CDFs of an error (one curve per scheme), errors in percent.

    Infinite values (an unstable loop's error) count in ``n`` but are never
    reached: the curve of a scheme that destabilises a share ``p`` of the
    tubes ends at ``1 - p``. NaNs (failed samples) are left out. At most
    ``max_steps`` steps per curve are drawn (evenly spaced in rank).
    """
    with matplotlib.rc_context(_RC):
        fig, ax = _figure(height=3.4)
        for i, (label, v) in enumerate(data.items()):
            v = np.asarray(v, float)
            v = v[~np.isnan(v)]
            if v.size == 0:
                continue
            st = _style(styles, label, i)
            fin = np.sort(v[np.isfinite(v)]) * 100
            if log_x:
                fin = np.maximum(fin, 1e-6)
            p = np.arange(1, fin.size + 1) / v.size
            n_inf = v.size - fin.size  # before the thinning below, which drops finite steps only
            if fin.size > max_steps:  # every k-th step, the last kept: the same curve to the eye, a smaller page
                keep = np.unique(np.r_[np.linspace(0, fin.size - 1, max_steps).astype(int), fin.size - 1])
                fin, p = fin[keep], p[keep]
            lab = label + (f" ({100 * n_inf / v.size:.3g} % unstable)" if n_inf else "")
            (a,) = ax.step(fin, p, st["ls"], where="post", color=st["color"], lw=1.5, label=lab)
            _gid(a, st)
        if log_x:
            ax.set_xscale("log")
        ax.set_ylim(0, 1.02)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("fraction of drifted tubes")
        ax.set_title(title)
        _legend(ax)
        return _svg(fig)


def paired_scatter(x: np.ndarray, ys: Mapping[str, np.ndarray], xlabel: str, ylabel: str, title: str,
                   styles: Mapping | None = None, max_points: int = 1000) -> str:
    """Per-tube error of each scheme (y) against a reference scheme (x), log-log, with the diagonal.

    Points below the diagonal are tubes where the scheme beats the reference.
    An unstable loop (infinite error) is drawn as a triangle on the top edge.
    At most ``max_points`` tubes are drawn (evenly spaced, deterministic).
    """
    with matplotlib.rc_context(_RC):
        fig, ax = _figure(height=4.2)
        x = np.asarray(x, float) * 100
        idx = np.unique(np.linspace(0, x.size - 1, min(max_points, x.size)).astype(int)) if x.size else []
        fin = [x[np.isfinite(x) & (x > 0)]] + [np.asarray(v, float)[np.isfinite(v) & (np.asarray(v) > 0)] * 100
                                               for v in ys.values()]
        allv = np.concatenate(fin) if any(f.size for f in fin) else np.array([1e-3, 1.0])
        lo, hi = float(allv.min()) / 1.5, float(allv.max()) * 1.5
        for i, (label, y) in enumerate(ys.items()):
            st = _style(styles, label, i)
            y = np.asarray(y, float)[idx] * 100
            xs = x[idx]
            ok = np.isfinite(y)
            (a,) = ax.plot(xs[ok], y[ok], ".", ms=3, alpha=0.5, color=st["color"], label=label)
            _gid(a, st)
            if np.any(~ok & ~np.isnan(y)):
                (b,) = ax.plot(xs[np.isinf(y)], np.full(int(np.isinf(y).sum()), hi), "^", ms=4,
                               color=st["color"], label=f"{label}: unstable")
                _gid(b, {"gid": st.get("gid") and st["gid"] + "-unstable"})
        ax.plot([lo, hi], [lo, hi], "k-", lw=1.0, label="equal error")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlim(lo, hi * 1.05)
        ax.set_ylim(lo, hi * 1.2)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        _legend(ax, markerscale=2)
        return _svg(fig)
