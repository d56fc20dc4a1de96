"""Batched evaluation of a block of perturbed tubes: one numpy pass per method, no loop over samples.

For a block of ``n`` samples the evaluation builds the perturbed batch once
(:meth:`model.Tube.perturbed`), closes the loop once
(:class:`model.ClosedLoop`, all poles and margins vectorised), evaluates the
three frequency responses that the four methods need at the scan harmonics
(open-loop ``G_dq``, closed-loop ``T_d`` and the sensitivity ``S`` that maps
the reference to the tube charge), and the tracking figures of each method
with :func:`model.tracking_metrics`.

The references of the ``inverse = "model"`` and raw methods are designed
on the *nominal* model (:class:`Evaluator`): eq. (5) inverts the nominal
open loop (``shaping``) or the nominal closed loop (``feedback_shaping``);
``open_loop_raw`` uses the static calibration ``f_d / G_nom(0)`` and
``feedback_raw`` the closed loop's gain at the scan fundamental,
``f_d / |T_nom(j w0)|``. ``inverse = "calibrated"`` references
(``feedback_shaping_calibrated``) are per sample: eq. (5) inverts the closed
loop of the *calibration tube*, the nominal tube with the sample's fixed
properties (:data:`~robustness.config.CALIBRATED_PARAMETERS`: piston pole,
feedthrough) and nominal drift factors -- what an FRF measured at
installation contains. A calibration loop that is itself unstable has no
FRF to measure: those rows are ``failed: calibration loop unstable``.

Designed signals (``robust_shaping``, ``feedback_robust_shaping``) are
data of the config (:attr:`SweepConfig.feedforward`), applied as they are:
the open-loop one to ``G_dq`` of the perturbed tube (no charge column: the
input *is* the charge), the feedback one to the perturbed loop's ``T_d``
with its charge through ``S``, exactly as eq. (5) is evaluated.

``tracking_loop`` evaluates :func:`model.tracking_samples` of the config's
:class:`model.TrackingDesign` on the perturbed batch: ``stable`` and
``max_real_pole`` of both loops closed, the tracking figures of the
triangle through the two loops with the nominal-inverse feedforward,
``damping_db`` of the inner (damping) loop alone, and the headline margin
columns of the *outer* (tracking) loop broken with the inner one closed.
``damping_v2_db`` and ``peak_gain_change_db`` are NaN (not defined for the
two-loop structure). The columns of :data:`MULTILOOP_COLUMNS` (inner and
outer modulus and phase margins, multi-loop disk margin) exist for it
alone and are NaN for every other method. ``damping_db`` may be NaN for a
stable two-loop row (an inner loop that is unstable alone, stabilised by
the outer one), so the status check leaves it out for this method.

Column ``inverse``: ``model`` or ``calibrated`` for shaping methods (what
eq. (5) inverts), ``robust`` for designed signals, ``model`` for the
two-loop structure (its feedforward inverts the nominal inner loop),
``none`` for the raw ones.

Tracking figures per method and sample: absolute ``rms_error`` /
``peak_error`` against the commanded triangle, ``gain_error = g* - 1`` (the
static gain a recalibration would find) and ``rms_shape_error`` /
``peak_shape_error`` of ``y/g* - f_d`` (:class:`model.scan.Tracking`).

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

from .config import FEEDBACK_METHODS, METHOD_BY_NAME, SweepConfig
from .heap import keep_heap
from .uncertainty import PARAMETERS, Perturbations

__all__ = ["COLUMNS", "METRIC_COLUMNS", "MULTILOOP_COLUMNS", "STATUS_OK", "STATUS_UNSTABLE", "Evaluator", "evaluate"]

#: Figures of the loop (NaN for open-loop methods and unstable loops); the
#: first three come from model.LoopMetrics, the others from model.Margins.
LOOP_COLUMNS = ("damping_db", "damping_v2_db", "peak_gain_change_db", "gain_margin", "gain_margin_db",
                "phase_margin_deg", "modulus_margin", "disk_margin", "delay_margin_s")
#: Tracking figures (NaN for unstable loops).
TRACKING_COLUMNS = ("rms_error", "peak_error", "rms_error_central", "peak_error_central", "peak_charge",
                    "gain_error", "rms_shape_error", "peak_shape_error")
#: Figures of the two-loop structure only (NaN for the other methods).
MULTILOOP_COLUMNS = ("inner_modulus_margin", "outer_modulus_margin", "inner_phase_margin_deg",
                     "outer_phase_margin_deg", "disk_margin_multiloop")
METRIC_COLUMNS = ("max_real_pole",) + LOOP_COLUMNS + TRACKING_COLUMNS + MULTILOOP_COLUMNS
#: Columns of the sample table, in order (one row per sample and method).
COLUMNS = ("sample", "method") + PARAMETERS + ("stable",) + METRIC_COLUMNS + ("inverse", "status")

STATUS_OK = "ok"
STATUS_UNSTABLE = "unstable"
STATUS_CALIBRATION_UNSTABLE = "failed: calibration loop unstable (no closed-loop FRF to measure)"

_METRICS_FIELDS = LOOP_COLUMNS[:3]
_MARGIN_FIELDS = LOOP_COLUMNS[3:]
_ZERO_K = model.Rational.of([0.0], [1.0])


@dataclass(frozen=True)
class Evaluator:
    """The nominal design of a sweep: controller and nominal-model references.

    Cheap (one controller design and a few responses at the scan
    harmonics): :func:`robustness.sweep.compute_chunk` builds one per chunk,
    from the plain config it receives, so that workers never receive model
    objects; :func:`robustness.run_sweep` builds one first to validate the
    design before any worker starts.

    Parameters
    ----------
    config : SweepConfig
        Uses ``tube`` (nominal), ``design``, ``feedback_sign``, ``scan`` and ``methods``.

    Attributes
    ----------
    controller : model.Rational
        ``K(s)`` of eq. (10) designed on the nominal tube.
    references : dict
        Harmonics of the applied reference of each method (eq. 5 or raw);
        None for ``inverse = "calibrated"`` methods, whose references are
        made per sample (:func:`evaluate`).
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
        nom = {False: nominal.transfer("open_d"), True: nominal.transfer("d")}
        refs = {}
        for name in cfg.methods:
            spec = METHOD_BY_NAME[name]
            refs[name] = _REFERENCES[(spec.reference, spec.inverse)](spec, nom[spec.loop], cfg)
        object.__setattr__(self, "controller", K)
        object.__setattr__(self, "references", refs)
        object.__setattr__(self, "nominal_stable", bool(nominal.stable))

    def __call__(self, pert: Perturbations) -> dict[str, np.ndarray]:
        return evaluate(self, pert)


def _shaped_on_model(spec, H_nominal, cfg):
    return model.shaped_reference(H_nominal, cfg.scan)


def _raw(spec, H_nominal, cfg):
    return model.raw_reference(H_nominal, cfg.scan, calibration=spec.calibration)


def _per_sample(spec, H_nominal, cfg):
    return None


def _designed(spec, H_nominal, cfg):
    return cfg.feedforward[spec.name].coefficients


def _two_loop(spec, H_nominal, cfg):
    # what the structure applies at the tube's input besides its loops: F_k = 1/T_inner,nom(j w_k)
    return cfg.tracking_design.feedforward_harmonics(cfg.tube, cfg.scan)


#: Reference builder per (reference kind, inverse) of a config.Method: nominal
#: references are made once; None marks a reference made per sample.
_REFERENCES = {
    ("shaped", "model"): _shaped_on_model,
    ("shaped", "calibrated"): _per_sample,
    ("raw", None): _raw,
    ("designed", "robust"): _designed,
    ("two_loop", "model"): _two_loop,
}


def _calibrated_reference(ev: Evaluator, p: Perturbations, piston_present: bool, loop: bool):
    """Eq. (5) on the loop measured at calibration, per sample, and whether it could be measured.

    The calibration tube is the nominal tube with the sample's fixed
    properties (piston pole, feedthrough) and nominal drift factors; its
    verdict is taken from its closed-loop poles, as every other one.
    """
    cfg = ev.config
    tube = cfg.tube.perturbed(feedthrough_factor=p.feedthrough_factor,
                              piston_pole=p.piston_pole if piston_present else None)
    K = ev.controller if loop else _ZERO_K
    cal = model.ClosedLoop(tube, K, cfg.feedback_sign)
    Hc = cal.freqresp("d" if loop else "open_d", cfg.scan.harmonic_rad_s)
    ok = np.asarray(cal.stable) & np.all(np.isfinite(Hc) & (Hc != 0), axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ref = model.triangle_harmonics(cfg.scan)[None, :] / Hc
    return np.where(ok[:, None], ref, np.nan), ok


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
    out["inverse"] = np.full((n, n_m), None, dtype=object)
    return out


def _tracking(ref, H_out, H_charge, scan, valid, out, rows, j):
    """:func:`model.tracking_metrics` of one method into column ``j`` (it blocks its FFTs itself)."""
    tr = model.tracking_metrics(ref, H_out, H_charge, scan, valid=valid)
    for c in TRACKING_COLUMNS:
        out[c][rows, j] = getattr(tr, c)


def _evaluate_group(ev: Evaluator, p: Perturbations, piston_present: bool, out: dict, rows: np.ndarray,
                    figures: tuple | None = None):
    """Evaluate samples that share the plant structure (piston term present or not).

    ``figures`` (:func:`evaluate`): the single-loop feedback methods' loop
    metrics are computed only when one of them is wanted (their verdict and
    ``max_real_pole`` come from the same poles either way), the tracking
    figures only when one of those is, and the status check covers only them.
    """
    cfg = ev.config
    want_loop = figures is None or any(f in LOOP_COLUMNS for f in figures)
    want_tracking = figures is None or any(f in TRACKING_COLUMNS for f in figures)
    methods = cfg.methods
    batch = cfg.tube.perturbed(
        resonance_factor=p.resonance_factor, gain_factor=p.gain_factor, damping_factor=p.damping_factor,
        feedthrough_factor=p.feedthrough_factor, piston_pole=p.piston_pole if piston_present else None)
    col = {m: j for j, m in enumerate(methods)}
    cal_failed = np.zeros((len(p), len(methods)), dtype=bool)
    two_loop = [m for m in methods if METHOD_BY_NAME[m].reference == "two_loop"]
    open_methods = [m for m in methods if m not in FEEDBACK_METHODS]
    fb_methods = [m for m in methods if m in FEEDBACK_METHODS and m not in two_loop]
    w = cfg.scan.harmonic_rad_s
    outputs = (("d", "S") if fb_methods else ()) + (("open_d",) if open_methods else ())
    loop = model.ClosedLoop(batch, ev.controller, cfg.feedback_sign) if fb_methods else None
    plant = model.ClosedLoop(batch, _ZERO_K, cfg.feedback_sign) if open_methods else None  # K = 0: the tube alone
    # every response from one evaluation of the building blocks (none for a sweep of two-loop methods alone)
    H = (loop or plant).freqresps(outputs, w) if outputs else {}
    if open_methods:
        ol_stable = np.asarray(plant.stable)
        ol_pole = np.max(np.asarray(plant.poles).real, axis=1)
        H_open = H["open_d"]
        for m in open_methods:
            j = col[m]
            out["stable"][rows, j] = ol_stable
            out["max_real_pole"][rows, j] = ol_pole
            ref, valid = ev.references[m], ol_stable
            if ref is None:
                ref, cal_ok = _calibrated_reference(ev, p, piston_present, loop=False)
                valid = valid & cal_ok
                cal_failed[:, j] = ~cal_ok
            if want_tracking:
                _tracking(ref, H_open, None, cfg.scan, valid, out, rows, j)
    if fb_methods:
        if want_loop:
            met = loop.metrics(extended=False)
            stable, max_real_pole = np.asarray(met.stable), met.max_real_pole
        else:  # the verdict and the spectral abscissa of the same poles, as LoopMetrics has them
            stable, max_real_pole = np.asarray(loop.stable), np.max(np.asarray(loop.poles).real, axis=1)
        for m in fb_methods:
            j = col[m]
            out["stable"][rows, j] = stable
            out["max_real_pole"][rows, j] = max_real_pole
            if want_loop:
                for c in _METRICS_FIELDS:
                    out[c][rows, j] = getattr(met, c)
                for c in _MARGIN_FIELDS:
                    out[c][rows, j] = getattr(met.margins, c)
            ref, valid = ev.references[m], stable
            if ref is None:
                ref, cal_ok = _calibrated_reference(ev, p, piston_present, loop=True)
                valid = valid & cal_ok
                cal_failed[:, j] = ~cal_ok
            if want_tracking:
                _tracking(ref, H["d"], H["S"], cfg.scan, valid, out, rows, j)
    if two_loop:
        margins = figures is None or any(f in LOOP_COLUMNS or f in MULTILOOP_COLUMNS for f in figures)
        tl = model.tracking_samples(cfg.tracking_design, cfg.tube, batch, cfg.scan, margins=margins)
        for m in two_loop:
            j = col[m]
            for c in ("stable", "max_real_pole") + TRACKING_COLUMNS + (("damping_db",) + MULTILOOP_COLUMNS
                                                                     if margins else ()):
                out[c][rows, j] = tl[c]
            for c in _MARGIN_FIELDS if margins else ():  # the headline margins: the tracking loop's, inner closed
                out[c][rows, j] = tl[f"outer_{c}"]
    # statuses: verdict from the poles, then any figure that should exist but does not
    stable, finite = out["stable"][rows], np.isfinite(out["max_real_pole"][rows])
    status = np.where(stable, STATUS_OK, STATUS_UNSTABLE).astype(object)
    status[~finite] = "failed: non-finite closed-loop poles"
    ok = stable & finite
    status[cal_failed & ok] = STATUS_CALIBRATION_UNSTABLE
    ok &= ~cal_failed
    for j, m in enumerate(methods):
        if m in two_loop:
            expected = TRACKING_COLUMNS + _MARGIN_FIELDS + MULTILOOP_COLUMNS
        else:
            expected = TRACKING_COLUMNS + (LOOP_COLUMNS if m in FEEDBACK_METHODS else ())
        if figures is not None:
            expected = tuple(c for c in expected if c in figures)
            if not expected:
                continue
        # boolean masks, not string compares per column: the first missing figure names the failure
        nan = np.isnan(np.stack([out[c][rows, j] for c in expected], axis=1)) & ok[:, j, None]
        bad = np.flatnonzero(nan.any(axis=1))
        if bad.size:
            reasons = np.array([f"failed: {c} is NaN for a stable loop" for c in expected], dtype=object)
            status[bad, j] = reasons[np.argmax(nan[bad], axis=1)]
    out["status"][rows] = status


def evaluate(ev: Evaluator, pert: Perturbations, *,
             figures: str | tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
    """All per-sample figures of every configured method for one block of samples.

    Parameters
    ----------
    ev : Evaluator
        The nominal design (controller and references).
    pert : Perturbations
        The block; may mix samples with and without the piston term.
    figures : str or tuple of str, optional
        Only these figures (of :data:`METRIC_COLUMNS`) are wanted, as by the
        objectives of the worst-case search: a single-loop feedback method's
        loop metrics (margins, peaks, damping) are skipped when none of them
        is wanted, its tracking figures when none of those is, the two-loop
        method's margins and damping when none of those (or of
        :data:`MULTILOOP_COLUMNS`) is, and what is skipped stays NaN.
        ``stable``, ``max_real_pole`` and ``status`` are always computed,
        from the same closed-loop poles, and the check for figures that
        should exist covers the wanted ones alone (a row that a full
        evaluation marks ``failed`` for a skipped figure missing is ``ok``
        here). Every wanted figure is the same float as without ``figures``.
        None (the default): every figure.

    Returns
    -------
    dict of ndarray
        The sample-table columns (:data:`COLUMNS`), ``n * len(methods)`` rows
        ordered by sample, then method; ``method`` holds indices into
        ``config.methods``.

    Notes
    -----
    The process keeps its freed heap from one call to the next
    (:func:`robustness.heap.keep_heap`), so that a block does not fault in
    again the pages of the temporaries the last one freed.
    """
    keep_heap()
    methods = ev.config.methods
    if figures is not None:
        figures = (figures,) if isinstance(figures, str) else tuple(figures)
        unknown = [f for f in figures if f not in METRIC_COLUMNS]
        if unknown:
            raise ValueError(f"figures {unknown} are not figures of the sample table; choose from "
                             f"{', '.join(METRIC_COLUMNS)}")
    n, n_m = len(pert), len(methods)
    out = _blank(n, n_m)
    # "none" for the raw methods (no inverse), never a null: the column is plain strings
    out["inverse"][:] = np.array([METHOD_BY_NAME[m].inverse or "none" for m in methods], dtype=object)[None, :]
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
                _evaluate_group(ev, pert.take(rows), has_pole, out, rows, figures)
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
    for c in ("stable",) + METRIC_COLUMNS + ("inverse", "status"):
        table[c] = out[c].reshape(-1)
    return table

