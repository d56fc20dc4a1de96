"""Batched evaluation of a block of perturbed tubes: one numpy pass per method, no loop over samples.

For a block of ``n`` samples the evaluation builds the perturbed batch once
(:meth:`model.Tube.perturbed`), closes the loop once
(:class:`model.ClosedLoop`, all poles and margins vectorised), evaluates the
three frequency responses that the four methods need at the scan harmonics
(open-loop ``G_dq``, closed-loop ``T_d`` and the sensitivity ``S`` that maps
the reference to the tube charge), and the tracking figures of each method
with :func:`model.tracking_metrics`.

The references are designed once, on the *nominal* model
(:class:`Evaluator`): eq. (5) inverts the nominal open loop (``shaping``) or
the nominal closed loop (``feedback_shaping``); the raw scans use the static
calibration ``f_d / H_nom(0)``.

Open-loop methods have no loop: their ``stable`` is the stability of the
tube itself (poles of its denominator; always true for positive
parameters), ``max_real_pole`` its spectral abscissa, and ``damping_db`` and
every margin column are NaN by definition (there is no loop to have a
margin, and no damping *added*; NaN rather than 0 so that no statistic mixes
the two kinds of rows).

Status of every row:

``ok``
    evaluated, stable, every figure finite (margins may be ``inf`` when a
    crossover does not exist);
``unstable``
    closed-loop poles in the right half plane: stability figures are kept,
    damping, margins and tracking are NaN (no steady state exists);
``failed: <reason>``
    the sample could not be evaluated (impossible perturbation, numerical
    failure). The row is kept and counted, never dropped or zero-filled; its
    figures are NaN and ``stable`` is False (no verdict was reached), so
    statistics must go by ``status``, never by ``stable`` alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pmbc import model

from .config import FEEDBACK_METHODS, SweepConfig
from .uncertainty import PARAMETERS, Perturbations

__all__ = ["COLUMNS", "METRIC_COLUMNS", "STATUS_OK", "STATUS_UNSTABLE", "Evaluator", "evaluate"]

#: Figures of the loop (NaN for open-loop methods and unstable loops).
LOOP_COLUMNS = ("damping_db", "gain_margin", "gain_margin_db", "phase_margin_deg", "modulus_margin",
                "disk_margin", "delay_margin_s")
#: Tracking figures (NaN for unstable loops).
TRACKING_COLUMNS = ("rms_error", "peak_error", "rms_error_central", "peak_error_central", "peak_charge")
METRIC_COLUMNS = ("max_real_pole",) + LOOP_COLUMNS + TRACKING_COLUMNS
#: Columns of the sample table, in order (one row per sample and method).
COLUMNS = ("sample", "method") + PARAMETERS + ("stable",) + METRIC_COLUMNS + ("status",)

STATUS_OK = "ok"
STATUS_UNSTABLE = "unstable"

#: LOOP_COLUMNS that are fields of model.Margins (damping_db comes from LoopMetrics itself)
_MARGIN_FIELDS = LOOP_COLUMNS[1:]
_ZERO_K = model.Rational.of([0.0], [1.0])


@dataclass(frozen=True)
class Evaluator:
    """The nominal design of a sweep: controller and references, built once per worker.

    Parameters
    ----------
    config : SweepConfig
        Uses ``tube`` (nominal), ``design``, ``feedback_sign``, ``scan`` and ``methods``.

    Attributes
    ----------
    controller : model.Rational
        ``K(s)`` of eq. (10) designed on the nominal tube.
    references : dict
        Harmonics of the applied reference of each method (eq. 5 or raw).
    nominal_stable : bool
        Whether the design stabilises its own nominal model (a sweep of an
        unstable design is allowed; every sample will say so).
    """

    config: SweepConfig
    controller: Any = field(init=False, repr=False)
    references: dict = field(init=False, repr=False)
    nominal_stable: bool = field(init=False)

    def __post_init__(self):
        cfg = self.config
        K = model.controller(cfg.design, cfg.tube.params)
        nominal = model.ClosedLoop(cfg.tube, K, cfg.feedback_sign)
        G_nom, T_nom = nominal.transfer("open_d"), nominal.transfer("d")
        builders = {
            "shaping": (model.shaped_reference, G_nom),
            "open_loop_raw": (model.raw_reference, G_nom),
            "feedback_shaping": (model.shaped_reference, T_nom),
            "feedback_raw": (model.raw_reference, T_nom),
        }
        refs = {m: builders[m][0](builders[m][1], cfg.scan) for m in cfg.methods}
        object.__setattr__(self, "controller", K)
        object.__setattr__(self, "references", refs)
        object.__setattr__(self, "nominal_stable", bool(nominal.stable))

    def __call__(self, pert: Perturbations) -> dict[str, np.ndarray]:
        return evaluate(self, pert)


def _invalid_reason(p: Perturbations, tube: model.Tube) -> np.ndarray:
    """Per-sample reason why the perturbed tube cannot exist ('' when it can)."""
    n = len(p)
    reason = np.full(n, "", dtype=object)
    for name in ("resonance_factor", "gain_factor", "damping_factor", "feedthrough_factor"):
        bad = (getattr(p, name) <= 0) & (reason == "")
        reason[bad] = f"failed: invalid perturbation: {name} <= 0"
    bad = (p.piston_pole <= 0) & (reason == "")
    reason[bad] = "failed: invalid perturbation: piston_pole <= 0"
    e = tube.empirical
    # k0 = gamma (K/a2 - f d) must stay positive (Tube.perturbed keeps K/a2 at any lambda)
    bad = (p.feedthrough_factor * e.d >= e.K / e.a2) & (reason == "")
    reason[bad] = "failed: invalid perturbation: feedthrough_factor makes k0 = k - d <= 0"
    return reason


def _blank(n: int, n_m: int) -> dict[str, np.ndarray]:
    out = {c: np.full((n, n_m), np.nan) for c in METRIC_COLUMNS}
    out["stable"] = np.zeros((n, n_m), dtype=bool)
    out["status"] = np.full((n, n_m), "", dtype=object)
    return out


def _tracking(ref, H_out, H_charge, scan, valid, out, rows, j):
    """:func:`model.tracking_metrics` of one method into column ``j`` (it blocks its FFTs itself)."""
    tr = model.tracking_metrics(ref, H_out, H_charge, scan, valid=valid)
    for c in TRACKING_COLUMNS:
        out[c][rows, j] = getattr(tr, c)


def _evaluate_group(ev: Evaluator, p: Perturbations, piston_present: bool, out: dict, rows: np.ndarray):
    """Evaluate samples that share the plant structure (piston term present or not)."""
    cfg = ev.config
    methods = cfg.methods
    batch = cfg.tube.perturbed(
        resonance_factor=p.resonance_factor, gain_factor=p.gain_factor, damping_factor=p.damping_factor,
        feedthrough_factor=p.feedthrough_factor, piston_pole=p.piston_pole if piston_present else None)
    col = {m: j for j, m in enumerate(methods)}
    open_methods = [m for m in methods if m not in FEEDBACK_METHODS]
    fb_methods = [m for m in methods if m in FEEDBACK_METHODS]
    w = cfg.scan.harmonic_rad_s
    outputs = (("d", "S") if fb_methods else ()) + (("open_d",) if open_methods else ())
    loop = model.ClosedLoop(batch, ev.controller, cfg.feedback_sign) if fb_methods else None
    plant = model.ClosedLoop(batch, _ZERO_K, cfg.feedback_sign) if open_methods else None  # K = 0: the tube alone
    H = (loop or plant).freqresps(outputs, w)  # every response from one evaluation of the building blocks
    if open_methods:
        ol_stable = np.asarray(plant.stable)
        ol_pole = np.max(np.asarray(plant.poles).real, axis=1)
        H_open = H["open_d"]
        for m in open_methods:
            j = col[m]
            out["stable"][rows, j] = ol_stable
            out["max_real_pole"][rows, j] = ol_pole
            _tracking(ev.references[m], H_open, None, cfg.scan, ol_stable, out, rows, j)
    if fb_methods:
        met = loop.metrics(extended=False)
        stable = np.asarray(met.stable)
        for m in fb_methods:
            j = col[m]
            out["stable"][rows, j] = stable
            out["max_real_pole"][rows, j] = met.max_real_pole
            out["damping_db"][rows, j] = met.damping_db
            for c in _MARGIN_FIELDS:
                out[c][rows, j] = getattr(met.margins, c)
            _tracking(ev.references[m], H["d"], H["S"], cfg.scan, stable, out, rows, j)
    # statuses: verdict from the poles, then any figure that should exist but does not
    sub = {c: out[c][rows] for c in METRIC_COLUMNS + ("stable",)}
    status = np.where(sub["stable"], STATUS_OK, STATUS_UNSTABLE).astype(object)
    status[~np.isfinite(sub["max_real_pole"])] = "failed: non-finite closed-loop poles"
    for j, m in enumerate(methods):
        expected = TRACKING_COLUMNS + (LOOP_COLUMNS if m in FEEDBACK_METHODS else ())
        for c in expected:
            bad = sub["stable"][:, j] & np.isnan(sub[c][:, j]) & (status[:, j] == STATUS_OK)
            status[bad, j] = f"failed: {c} is NaN for a stable loop"
    out["status"][rows] = status


def evaluate(ev: Evaluator, pert: Perturbations) -> dict[str, np.ndarray]:
    """All per-sample figures of every configured method for one block of samples.

    Parameters
    ----------
    ev : Evaluator
        The nominal design (controller and references).
    pert : Perturbations
        The block; may mix samples with and without the piston term.

    Returns
    -------
    dict of ndarray
        The sample-table columns (:data:`COLUMNS`), ``n * len(methods)`` rows
        ordered by sample, then method; ``method`` holds indices into
        ``config.methods``.
    """
    methods = ev.config.methods
    n, n_m = len(pert), len(methods)
    out = _blank(n, n_m)
    reason = _invalid_reason(pert, ev.config.tube)
    out["status"][reason != ""] = reason[reason != ""][:, None]
    valid = reason == ""
    present = ~np.isnan(pert.piston_pole)
    for has_pole in (False, True):
        rows = np.flatnonzero(valid & (present == has_pole))
        if rows.size == 0:
            continue
        try:
            with np.errstate(all="ignore"):
                _evaluate_group(ev, pert.take(rows), has_pole, out, rows)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            msg = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            out["status"][rows] = f"failed: {type(exc).__name__}: {msg}"[:200]
            for c in METRIC_COLUMNS:
                out[c][rows] = np.nan
            out["stable"][rows] = False
    table = {"sample": np.repeat(pert.sample, n_m),
             "method": np.tile(np.arange(n_m, dtype=np.int8), n)}
    for name in PARAMETERS:
        table[name] = np.repeat(getattr(pert, name), n_m)
    for c in ("stable",) + METRIC_COLUMNS + ("status",):
        table[c] = out[c].reshape(-1)
    return table

