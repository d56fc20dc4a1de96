"""Report figures of loops, time responses, sensitivity, Pareto fronts and certificates (inline SVG).

The same conventions as :mod:`pmbc.reports.figures` (styles, scheme ids,
legends outside, one width); every SVG leaves through ``figures._svg``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import matplotlib
import matplotlib.ticker
import numpy as np

from . import figures as F

__all__ = ["nyquist", "disk_region", "pole_map", "transient", "sensitivity_curves", "sobol_bars", "pareto",
           "certificate"]


def disk_region(alpha: float) -> tuple[float, float]:
    """Centre and radius of the region ``L`` must avoid for a balanced disk margin ``alpha``.

    The balanced disk (skew 0) of gain-phase variations ``f = (1 + d/2)/(1 - d/2)``,
    ``|d| <= alpha`` (Seiler, Packard & Gahinet 2020), destabilises the loop
    when ``L f = -1``: the critical points ``-1/f`` fill the disc through
    ``-(2 - alpha)/(2 + alpha)`` and ``-(2 + alpha)/(2 - alpha)`` on the real
    axis (a half plane for ``alpha >= 2``, returned as an infinite radius).
    """
    if not np.isfinite(alpha) or alpha <= 0:
        raise ValueError(f"alpha must be a positive finite disk margin, got {alpha!r}")
    if alpha >= 2:
        return (-np.inf, np.inf)
    a, b = (2 - alpha) / (2 + alpha), (2 + alpha) / (2 - alpha)
    return (-(a + b) / 2, (b - a) / 2)


def nyquist(loops: Mapping[str, np.ndarray], disks: Mapping[str, float], title: str,
            styles: Mapping | None = None) -> str:
    """Nyquist plot of each loop ``L(jw)`` (and its mirror) near -1, with its disk-margin disc.

    Parameters
    ----------
    loops : {label: L(jw) on a positive frequency grid}
    disks : {label: balanced disk margin alpha}; its disc is drawn in the loop's colour.
    """
    with matplotlib.rc_context(F._RC):
        fig, ax = F._figure(height=5.0)
        for i, (label, L) in enumerate(loops.items()):
            st = F._style(styles, label, i)
            L = np.asarray(L)
            (a,) = ax.plot(L.real, L.imag, st["ls"], color=st["color"], lw=1.4, label=label)
            F._gid(a, st)
            ax.plot(L.real, -L.imag, ":", color=st["color"], lw=1.0)
            alpha = disks.get(label)
            if alpha is not None and np.isfinite(alpha) and 0 < alpha < 2:
                c, r = disk_region(alpha)
                ax.add_patch(matplotlib.patches.Circle((c, 0), r, fill=True, alpha=0.12, color=st["color"],
                                                       label=f"{label}: disk margin {alpha:.3g}"))
        ax.plot([-1], [0], "k+", ms=12, mew=2, label="critical point −1")
        ax.add_patch(matplotlib.patches.Circle((0, 0), 1.0, fill=False, ls="--", lw=0.8, color="#7F7F7F"))
        ax.set_xlim(-3.0, 1.5)
        ax.set_ylim(-2.0, 2.0)
        ax.set_aspect("equal")
        ax.set_xlabel("Re L(jω)")
        ax.set_ylabel("Im L(jω)")
        ax.set_title(title)
        F._legend(ax)
        return F._svg(fig)


def _damping_lines(ax, radius: float, zetas=(0.005, 0.05, 0.2, 0.5, 0.9)) -> None:
    """Lines of constant damping ratio, each labelled at its own distance from the origin.

    The lightly damped lines all but meet near the imaginary axis: labels at one
    radius would print over each other there, so the label of the ``i``-th
    smallest ratio sits at ``0.92 - 0.14 i`` of the radius along its line.
    """
    for i, z in enumerate(sorted(zetas)):
        th = np.arccos(z)
        ax.plot([0, -radius * np.cos(th)], [0, radius * np.sin(th)], color="#BBBBBB", lw=0.7, zorder=0)
        ax.plot([0, -radius * np.cos(th)], [0, -radius * np.sin(th)], color="#BBBBBB", lw=0.7, zorder=0)
        at = max(0.92 - 0.14 * i, 0.2) * radius
        ax.annotate(f"ζ={z:g}", (-at * np.cos(th), at * np.sin(th)), fontsize=8, color="#777777",
                    ha="right", va="center")


def pole_map(poles: Mapping[str, np.ndarray], zeros: Mapping[str, np.ndarray] | None, title: str,
             slow_rad_s: float, styles: Mapping | None = None) -> str:
    """Poles (x) and zeros (o) in rad/s with constant-damping lines, and a zoom on the slow poles.

    The right panel shows ``|p| <= slow_rad_s``, where poles a few rad/s from
    the origin (start-up transients of seconds) are otherwise invisible.
    """
    with matplotlib.rc_context(F._RC):
        fig, (ax, az) = F._figure(1, 2, height=4.0)
        allp = np.concatenate([np.asarray(p, complex).ravel() for p in poles.values()] or [np.zeros(1)])
        radius = float(np.nanmax(np.abs(allp))) * 1.1 or 1.0
        for a_, r_ in ((ax, radius), (az, slow_rad_s)):
            _damping_lines(a_, r_)
            a_.axvline(0.0, color="k", lw=0.8)
            a_.axhline(0.0, color="k", lw=0.5)
        for i, (label, p) in enumerate(poles.items()):
            st = F._style(styles, label, i)
            p = np.asarray(p, complex)
            for a_ in (ax, az):
                (h,) = a_.plot(p.real, p.imag, "x", color=st["color"], ms=7, mew=1.6,
                               label=f"{label} poles" if a_ is ax else None)
                F._gid(h, st if a_ is ax else {"gid": st.get("gid") and st["gid"] + "-zoom"})
        for i, (label, z) in enumerate((zeros or {}).items()):
            st = F._style(styles, label, i)
            z = np.asarray(z, complex)
            for a_ in (ax, az):
                a_.plot(z.real, z.imag, "o", mfc="none", color=st["color"], ms=6,
                        label=f"{label} zeros" if a_ is ax else None)
        ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(5))  # five-digit rad/s labels: fewer ticks
        az.set_xlim(-slow_rad_s, 0.1 * slow_rad_s)
        az.set_ylim(-slow_rad_s, slow_rad_s)
        for a_, t in ((ax, title), (az, f"zoom: |s| ≤ {slow_rad_s:.3g} rad/s")):
            a_.set_xlabel("real part (rad/s)")
            a_.set_ylabel("imaginary part (rad/s)")
            a_.set_title(t)
        F._legend(az)
        handles, labels = ax.get_legend_handles_labels()
        if handles:
            az.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False)
        return F._svg(fig)


def transient(t_s: np.ndarray, deviations: Mapping[str, np.ndarray], settling: Mapping[str, float | None],
              band: float, title: str, styles: Mapping | None = None) -> str:
    """Start-up from rest: the departure from the periodic steady state, with the settling times marked.

    ``deviations[label]`` is ``(y(t) - y_pss(t)) / amplitude``; ``settling`` each
    curve's settling time in s (None: not settled in the window); ``band`` the
    settling band (fraction of the amplitude), drawn as dashed lines.
    """
    with matplotlib.rc_context(F._RC):
        fig, ax = F._figure(height=3.4)
        for i, (label, y) in enumerate(deviations.items()):
            st = F._style(styles, label, i)
            ts = settling.get(label)
            lab = f"{label}: settles in {ts:.3g} s" if ts is not None else f"{label}: not settled in the window"
            (a,) = ax.plot(t_s, 100 * np.asarray(y), st["ls"], color=st["color"], lw=1.0, label=lab)
            F._gid(a, st)
            if ts is not None:
                ax.axvline(ts, color=st["color"], ls="--", lw=1.3)
        for b in (-band, band):
            ax.axhline(100 * b, color="#7F7F7F", ls=":", lw=1.0)
        ax.set_xlabel("time from rest (s)")
        ax.set_ylabel("y − y_steady (% of amplitude)")
        ax.set_title(title)
        F._legend(ax)
        return F._svg(fig)


def sensitivity_curves(values: Mapping[str, np.ndarray], curves: Mapping[str, Mapping[str, np.ndarray]],
                       title: str, styles: Mapping | None = None) -> str:
    """One-at-a-time sweeps: error (percent, log) against each parameter alone, one panel per parameter.

    ``curves[parameter][label]`` is the error over ``values[parameter]`` (inf: unstable, not drawn).
    """
    params = list(values)
    ncols = min(len(params), 2)
    nrows = -(-len(params) // ncols)
    with matplotlib.rc_context(F._RC):
        fig, axes = F._figure(nrows, ncols, height=2.6 * nrows + 0.4, squeeze=False)
        flat = list(axes.ravel())
        for ax, p in zip(flat, params):
            for i, (label, y) in enumerate(curves[p].items()):
                st = F._style(styles, label, i)
                y = np.asarray(y, float) * 100
                y = np.where(np.isfinite(y), np.maximum(y, 1e-4), np.nan)  # floor: rounding noise of exact inverses
                (a,) = ax.plot(values[p], y, "o" + st["ls"], ms=2.5, color=st["color"], lw=1.2,
                               label=label if ax is flat[0] else None)
                F._gid(a, st)
            ax.set_yscale("log")
            ax.set_xlabel(p)
            ax.set_ylabel("rms error (%)")
        for ax in flat[len(params):]:
            ax.set_visible(False)
        flat[0].set_title(title, loc="left")
        handles, labels = flat[0].get_legend_handles_labels()
        if handles:
            flat[ncols - 1].legend(handles, labels, loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False)
        return F._svg(fig)


def sobol_bars(indices: Mapping[str, Mapping[str, dict]], title: str, styles: Mapping | None = None) -> str:
    """First-order (solid) and total (hatched) Sobol indices per parameter, grouped by scheme."""
    labels = list(indices)
    params = sorted({p for v in indices.values() for p in v})
    with matplotlib.rc_context(F._RC):
        fig, ax = F._figure(height=3.4)
        width = 0.8 / max(len(labels), 1)
        x = np.arange(len(params))
        for i, label in enumerate(labels):
            st = F._style(styles, label, i)
            first = [float(indices[label].get(p, {}).get("first") or 0.0) for p in params]
            total = [float(indices[label].get(p, {}).get("total") or 0.0) for p in params]
            bx = x - 0.4 + width * (i + 0.5)
            b1 = ax.bar(bx, total, width * 0.9, color="none", edgecolor=st["color"], hatch="//", lw=1.0)
            b2 = ax.bar(bx, first, width * 0.9, color=st["color"], alpha=0.85, label=label)
            for b in list(b1) + list(b2):
                F._gid(b, st)
        ax.set_xticks(x, params)
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("Sobol index (solid first, hatched total)")
        ax.set_title(title)
        F._legend(ax)
        return F._svg(fig)


def pareto(front: Sequence[dict], marked: Mapping[str, tuple[float, float]], title: str,
           styles: Mapping | None = None) -> str:
    """Pareto front damping (dB) against worst-case rms tracking error (%), evaluated designs marked."""
    with matplotlib.rc_context(F._RC):
        fig, ax = F._figure(height=3.6)
        by: dict[str, list] = {}
        for row in front:
            by.setdefault(str(row.get("structure", "front")), []).append(row)
        for i, (structure, rows) in enumerate(by.items()):
            rows = sorted(rows, key=lambda r: r["damping_db"])
            ax.plot([r["damping_db"] for r in rows], [100 * r["worst_rms_error"] for r in rows], "o-",
                    color=("#7F7F7F", "#404040", "#A0A0A0")[i % 3], ms=3, label=f"front: {structure}")
        for i, (label, (dmp, err)) in enumerate(marked.items()):
            st = F._style(styles, label, i)
            (a,) = ax.plot([dmp], [100 * err], "*", ms=13, color=st["color"], label=label)
            F._gid(a, st)
        ax.set_yscale("log")
        ax.set_xlabel("damping of the resonance (dB)")
        ax.set_ylabel("worst-case rms error (%)")
        ax.set_title(title)
        F._legend(ax)
        return F._svg(fig)


def certificate(box: Mapping[str, Sequence[float]], nominal: Mapping[str, float], lower: float,
                destabilising: Mapping[str, float] | None, title: str, colour: str = "#0072B2",
                log_params: frozenset = frozenset()) -> str:
    """The drift box scaled by the certified margin ``lower`` and the destabilising tube, per parameter pair.

    Each panel is one pair of box parameters in box-normalised coordinates
    (-1 = low end, +1 = high end, 0 = nominal); the certified box is the
    filled square ``[-k, k]^2`` (each side scaled about the nominal point, as
    in the certificate: on log x for the parameters in ``log_params``), the
    destabilising tube a red cross.
    """
    params = [p for p in box if p in nominal]
    pairs = [(params[i], params[j]) for i in range(len(params)) for j in range(i + 1, len(params))] or \
        [(params[0], params[0])] if params else []

    def norm(p, v):
        lo, hi = box[p]
        x0 = nominal[p]
        if p in log_params:
            lo, hi, x0, v = np.log(lo), np.log(hi), np.log(x0), np.log(v)
        return (v - x0) / (x0 - lo) if v < x0 else ((v - x0) / (hi - x0) if hi > x0 else 0.0)

    with matplotlib.rc_context(F._RC):
        # at most three panels a row: six pairs (four parameters) side by side left each too small to read
        nc = min(max(len(pairs), 1), 3)
        nr = -(-max(len(pairs), 1) // nc)
        fig, axes = F._figure(nr, nc, height=2.8 * nr, squeeze=False)
        for ax in axes.flat[len(pairs):]:
            ax.set_axis_off()
        for ax, (px, py) in zip(axes.flat, pairs):
            ax.add_patch(matplotlib.patches.Rectangle((-1, -1), 2, 2, fill=False, ls="--", color="#7F7F7F",
                                                      label="drift box"))
            k = min(float(lower), 1.0e3)
            ax.add_patch(matplotlib.patches.Rectangle((-k, -k), 2 * k, 2 * k, alpha=0.25, color=colour,
                                                      label=f"certified stable: box × {lower:.3g}"))
            ax.plot([0], [0], "ko", ms=4, label="nominal")
            if destabilising and destabilising.get(px) is not None and destabilising.get(py) is not None:
                ax.plot([norm(px, destabilising[px])], [norm(py, destabilising[py])], "x", color="#B2182B",
                        ms=10, mew=2, label="destabilising tube")
            lim = max(1.2, min(k, 3.0) * 1.1)
            ax.set_xlim(-lim, lim)
            ax.set_ylim(-lim, lim)
            ax.set_aspect("equal")
            ax.set_xlabel(px)
            ax.set_ylabel(py)
        axes[0, 0].set_title(title, loc="left")
        F._legend(axes[0, -1])
        return F._svg(fig)
