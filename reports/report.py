"""Render a study's run directory into ``verdict.json`` and one self-contained HTML page.

Everything comes from the files of the run directory (JSON and Parquet) plus
cheap, deterministic model evaluations of the saved designs (frequency
responses, poles, scan waveforms, a start-up simulation), so ``pmbc report
RUN_DIR`` re-renders the same page without recomputing a stage. The only
line that differs between two renderings is the generation timestamp.

The verdict (:mod:`pmbc.reports.sections.decision`) is a pure function of the
run directory: :func:`write_report` recomputes it, writes ``verdict.json``
and then the page, so the study's report stage and ``pmbc report`` give
byte-identical verdicts and the page shows exactly what the JSON says.

All text that comes from the user (study name, design names, file names) is
HTML-escaped by Jinja2's autoescaping; figures are inline SVG, with no
scripts, no external fonts and no network access. The sections only record
their figures; :func:`reports.drawing.draw_all` draws them all at the end,
with ``n_jobs`` streams (the page's bytes do not depend on it).
"""

from __future__ import annotations

from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path

import jinja2

from pmbc.model import json_safe
from pmbc.robustness.sweep import resolve_jobs

from . import __version__
from .drawing import draw_all
from .sections import extras, loops, montecarlo, paper, scans
from .sections.decision import build_verdict
from .sections.run import Run
from .store import write_json, write_text

__all__ = ["render_report", "write_report", "TIMESTAMP_PREFIX", "VERDICT", "REPORT"]

#: The generation line, the only part of the page that changes on re-rendering.
TIMESTAMP_PREFIX = "generated "
VERDICT = "verdict.json"
REPORT = "report.html"

_FIGURE_KEYS = ("bode_vq", "bode_dq", "bode_k", "sens", "nyquist", "pole_zero", "scan_nominal", "transient",
                "scan_worst", "p_unstable", "cdf_abs", "cdf_shape", "paired", "hist_damping", "hist_modulus",
                "hist_gain", "hist_phase", "error_vs_resonance", "error_vs_gain", "oat", "sobol_abs", "sobol_shape")


def _env() -> jinja2.Environment:
    return jinja2.Environment(loader=jinja2.PackageLoader("pmbc.reports", "templates"),
                              autoescape=jinja2.select_autoescape(["html"]), undefined=jinja2.StrictUndefined,
                              trim_blocks=False, lstrip_blocks=False)


def _render(run: Run, verdict, generated_at: str | None, progress: Callable[[str], None] | None,
            n_jobs: int = 1) -> str:
    def say(msg: str) -> None:
        if progress:
            progress(f"  report: {msg}")

    say("loops and poles")
    lp = loops.loops(run)
    say("raster scans and start-up transient")
    sc = scans.scans(run)
    say("Monte-Carlo figures")
    mc = montecarlo.montecarlo(run)
    figs = {**lp.pop("figures"), **sc.pop("figures"), **mc.pop("figures")}
    for key in _FIGURE_KEYS:
        figs.setdefault(key, None)
    ctx = {
        "version": __version__, "study_name": run.manifest.get("name") or run.cfg["study"]["name"],
        "generated_at": TIMESTAMP_PREFIX + (generated_at or datetime.now(timezone.utc).isoformat(timespec="seconds")),
        "glance": paper.glance(run, verdict), "plant": paper.plant(run), "reproduction": paper.reproduction(run),
        "figures": figs, "crossovers": lp["crossovers"], "scans": sc, "tuning": loops.tuning(run), "montecarlo": mc,
        "certificates": extras.certificates(run), "pareto": extras.pareto(run), "definitions": extras.definitions(),
        "provenance": extras.provenance(run),
    }
    say(f"drawing the figures ({n_jobs} stream{'s' if n_jobs > 1 else ''})")
    draw_all(ctx, n_jobs)
    say("writing the page")
    return _env().get_template("report.html").render(**ctx)


def render_report(run_dir: str | Path, generated_at: str | None = None,
                  progress: Callable[[str], None] | None = None, n_jobs: int = 1) -> str:
    """The report of a finished study as an HTML string.

    Parameters
    ----------
    run_dir : str or Path
        A study run directory whose stages verify (:func:`pmbc.reports.documents.verify_study`).
    generated_at : str, optional
        The timestamp printed on the page (default: now, UTC).
    progress : callable, optional
        Receives one line per part of the page as it is drawn.
    n_jobs : int
        Figures are drawn by this process and ``n_jobs - 1`` loky workers
        (``-1``: every usable core); the page is the same either way.
    """
    run = Run(Path(run_dir))
    return _render(run, build_verdict(run), generated_at, progress, resolve_jobs(n_jobs))


def write_report(run_dir: str | Path, generated_at: str | None = None,
                 progress: Callable[[str], None] | None = None, n_jobs: int = 1) -> Path:
    """Write ``RUN_DIR/verdict.json`` (when the run swept any scheme), then ``RUN_DIR/report.html``.

    The arguments are those of :func:`render_report`.

    Returns
    -------
    Path
        The page.
    """
    run_dir = Path(run_dir)
    run = Run(run_dir)
    if progress:
        progress("  report: ranking the schemes (verdict.json)")
    verdict = build_verdict(run)
    if verdict is not None:
        write_json(run_dir / VERDICT, json_safe(verdict.to_dict()), root=run_dir)
    else:  # nothing swept: no verdict, and none left over from an earlier rendering
        (run_dir / VERDICT).unlink(missing_ok=True)
    page = _render(run, verdict, generated_at, progress, resolve_jobs(n_jobs))
    return write_text(run_dir / REPORT, page, root=run_dir)
