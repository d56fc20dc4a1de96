"""The study's sweep stage: one Monte-Carlo sweep per design on the same tubes, each summarised and certified.

Split from :mod:`reports.study`. A design's sweep needs nothing but the design
and the shape stage's inputs, so the sweeps of the designs known during the
tune stage start on the idle sweep worker then (:func:`start_sweeps`): the
paper's and the user's designs at its start, the tuned optima once the robust
one is known. Each is one call that sweeps on one stream, summarises and
certifies, writing its chunks itself as a ``--jobs 1`` sweep would. The stage
(:func:`stage_sweep`) then

1. drops the calls the worker has not started, and sweeps those designs (and
   the tracking loop) here: on one stream while the worker still holds a
   started call (a chunk handed to it would wait behind that call), on every
   stream once it is free;
2. waits for each started call (its chunks are being written) and takes its
   result, or sweeps the design again here when the call failed or swept
   another configuration than this stage would (the config hash says).

Chunk ``i``'s numbers depend on ``i`` alone, so a sweep is the same whichever
process ran it; ``summary.json`` is written here, and its ``run`` entry says
on how many streams and when the sweep ran.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pmbc import model
from pmbc import robustness as rb
from pmbc.robustness.config import config_hash as sweep_config_hash
from pmbc.robustness.store import file_sha256, inside
from pmbc.robustness.sweep import source_dict

from .config import StudyConfig
from .shaping import feedforward_from_document
from .store import write_json
from .study_design import TRACKING, _Early, _recall, _say, _shaping_box, _shaping_call

__all__ = ["SweepJob", "certified_margin", "start_sweeps", "stage_sweep", "sweep_jobs"]


@dataclass(frozen=True)
class SweepJob:
    """One sweep of the stage: a design, its methods and the shape stage's inputs they drive.

    ``signals`` pairs each method that drives a designed input with the name
    of its shape-stage document (``open`` or a design's name); ``tracking``
    is the two-loop design of the tracking sweep (``design`` its inner loop).
    """

    name: str
    design: model.Design
    methods: tuple
    signals: tuple = ()
    tracking: Any = None


def sweep_jobs(designs: dict[str, model.Design], shaped: Collection[str],
               tracking: model.TrackingDesign | None = None) -> list[SweepJob]:
    """The stage's sweeps, in order: one per design on the same samples, pure shaping with the first.

    Parameters
    ----------
    designs : dict name -> model.Design
        The feedback designs in the tuning stage's order.
    shaped : collection of str
        Names of the shape stage's documents: ``open`` is swept as
        ``robust_shaping`` with the first design (beside pure shaping), each
        design's own as its ``feedback_robust_shaping``.
    tracking : model.TrackingDesign, optional
        Adds the sweep ``tracking`` of ``tracking_loop`` beside pure shaping (so
        that it is paired with shaping on the same tubes).
    """
    jobs: list[SweepJob] = []
    for name, design in designs.items():
        signals = []
        if not jobs:
            methods = rb.METHODS
            if "open" in shaped:
                methods += ("robust_shaping",)
                signals.append(("robust_shaping", "open"))
        else:
            methods = tuple(m for m in rb.METHODS if m in rb.FEEDBACK_METHODS)
        if name in shaped:
            methods += ("feedback_robust_shaping",)
            signals.append(("feedback_robust_shaping", name))
        jobs.append(SweepJob(name, design, methods, tuple(signals)))
    if tracking is not None:
        jobs.append(SweepJob(TRACKING, tracking.inner, ("shaping", "tracking_loop"), (), tracking))
    return jobs


@dataclass
class Swept:
    """One design's sweep as computed: the run, its new summary (None: the recorded one is reused), its k*."""

    run: Any
    summary: dict | None
    margin: dict | None
    n_jobs: int
    early: bool = False


def _old_sha(prior: dict, name: str, resume: bool) -> str | None:
    """The SHA-256 of ``name``'s summary.json that the last sweep-stage record holds (only when resuming)."""
    return (prior.get("files") or {}).get(f"sweeps/{name}/summary.json") if resume else None


def _config_of(config: StudyConfig, tube: model.Tube, job: SweepJob, feedforward: dict):
    """The sweep config of ``job`` with the shaped inputs ``feedforward`` (by method)."""
    return config.sweep_config(job.design, tube, methods=job.methods, feedforward=feedforward,
                               tracking_design=job.tracking)


def _sweep_one(config: StudyConfig, run_dir: Path, tube: model.Tube, job: SweepJob, feedforward: dict, *,
               n_jobs: int, resume: bool, force: bool, old_sha: str | None, progress=None) -> Swept:
    """Sweep ``job`` into ``sweeps/<name>/``, then summarise and certify it unless its recorded summary holds."""
    cfg = _config_of(config, tube, job, feedforward)
    out = inside(run_dir, run_dir / "sweeps" / job.name)
    _say(progress, f"  sweeping {job.name}: {cfg.samples} samples, methods {', '.join(cfg.methods)}")
    run = rb.run_sweep(cfg, config.uncertainty, out, n_jobs=n_jobs, backend=config.backend,
                       scheduler=config.scheduler or None, resume=resume, force=force,
                       progress=None if progress else False)
    summary_path = out / "summary.json"
    if old_sha and not run.computed and summary_path.is_file() and file_sha256(summary_path) == old_sha:
        return Swept(run, None, None, n_jobs)
    extra = [f"the worst-case search ({cfg.worst_case_budget} evaluations per objective)"] if cfg.worst_case else []
    if getattr(cfg, "sensitivity", False):
        extra.append("the sensitivity analysis")
    _say(progress, f"  {job.name}: summarising" + (" with " + " and ".join(extra) if extra else "") + " ...")
    t_sum = time.perf_counter()
    summary = rb.summarise_run(run, cfg, config.uncertainty, n_jobs=n_jobs)
    _say(progress, f"  {job.name}: summary done in {time.perf_counter() - t_sum:.1f} s")
    _say(progress, f"  {job.name}: certifying the robust stability margin over the drift box"
         + (" (both loops closed)" if job.tracking is not None else ""))
    return Swept(run, summary, certified_margin(config, tube, job.design, job.tracking), n_jobs)


def _early_sweep(config: StudyConfig, run_dir: Path, tube: model.Tube, job: SweepJob, inputs: dict,
                 resume: bool, force: bool, old_sha: str | None) -> Swept:
    """In the worker: ``job``'s whole sweep on one stream, its inputs from the study's shaping calls."""
    ff = {method: feedforward_from_document(inputs[doc]()[1]) for method, doc in job.signals}
    swept = _sweep_one(config, run_dir, tube, job, ff, n_jobs=1, resume=resume, force=force, old_sha=old_sha)
    swept.early = True
    return swept


def start_sweeps(config: StudyConfig, run_dir: Path, tube: model.Tube, early: _Early,
                 designs: dict[str, model.Design], *, resume: bool, force: bool, prior: dict) -> None:
    """Start on the worker the sweeps of ``designs`` not started yet.

    ``designs`` holds every design the stage sweeps before them too, in its
    order (the first is swept with the open-loop methods); each call makes
    its shaped inputs with the shape stage's own calls (:func:`_recall`: the
    worker's results when it made them, else the same call again).
    """
    if not early.on:
        return
    shaped = ("open", *designs) if config.shaping.enabled else ()
    box = _shaping_box(config, tube) if shaped else None
    loops = {"open": None, **designs}
    for job in sweep_jobs(designs, shaped):
        inputs = {doc: functools.partial(_recall, early.token, ("shape", doc, loops[doc]),
                                         _shaping_call(config, tube, box, loops[doc]))
                  for _, doc in job.signals}
        early.start(("sweep", job.name, job), functools.partial(
            _early_sweep, config, run_dir, tube, job, inputs, resume, force, _old_sha(prior, job.name, resume)))


def _taken(early: _Early, key: tuple, job: SweepJob, want: str) -> tuple[Swept | None, dict]:
    """The worker's sweep under ``key`` if it is ``job``'s of the config hash ``want``; else how to sweep it again."""
    ok, swept = early.wait(key)
    if not ok:  # failed there: what it left is this run's (the study refuses a foreign directory)
        return None, {"fresh": True}
    if key[2] != job or swept.run.store.config_hash != want:
        return None, {"fresh": True, "discard": True}
    return swept, {}


def stage_sweep(config: StudyConfig, run_dir: Path, tube: model.Tube, designs: dict[str, model.Design],
                progress, resume: bool, force: bool, prior: dict, shaping: dict | None = None,
                tracking: model.TrackingDesign | None = None, early: _Early | None = None) -> tuple[dict, tuple, dict]:
    """One sweep per design on the same samples (:func:`sweep_jobs`), with those the worker started (``early``).

    ``shaping`` holds the shape stage's documents by name (``open`` and one
    per design). With ``resume`` every sweep is verified chunk by chunk and
    only missing or damaged chunks are recomputed; a design's summary is
    reused when no chunk was recomputed and ``summary.json`` matches the hash
    ``prior`` (the last sweep-stage record) holds, else recomputed from the
    chunks.
    """
    shaping = shaping or {}
    early = early or _Early(1)
    signals = {name: feedforward_from_document(doc) for name, doc in shaping.items()}
    jobs = sweep_jobs(designs, tuple(shaping), tracking)
    started: dict[str, tuple] = {}
    for key in early.keys("sweep"):
        if not early.drop(key):  # the worker has begun it (its chunks are being written): taken below
            if key[1] in started:  # a second call for one name: let the first end before anything else
                early.wait(started[key[1]])
            started[key[1]] = key
    swept: dict[str, Swept] = {}

    def inputs(job: SweepJob) -> dict:
        return {method: signals[doc] for method, doc in job.signals}

    def here(job: SweepJob, fresh: bool = False, discard: bool = False) -> Swept:
        # after a failed call (fresh), whatever it left is resumed or, in a new study, discarded
        return _sweep_one(config, run_dir, tube, job, inputs(job), n_jobs=1 if early.busy() else config.n_jobs,
                          resume=resume and not discard, force=force or discard or (fresh and not resume),
                          old_sha=_old_sha(prior, job.name, resume), progress=progress)

    for job in jobs:
        if job.name not in started:
            swept[job.name] = here(job)
    for job in jobs:
        if job.name in started:
            want = sweep_config_hash(_config_of(config, tube, job, inputs(job)), source_dict(config.uncertainty))
            got, again = _taken(early, started.pop(job.name), job, want)
            if got is not None:
                _say(progress, f"  {job.name}: swept, summarised and certified on the worker during the tune "
                               f"stage ({got.run.seconds:.1f} s for the sweep)")
            swept[job.name] = got if got is not None else here(job, **again)
    for key in started.values():  # a design this stage does not sweep: let its call end before going on
        early.wait(key)
    return _written(config, run_dir, jobs, swept, progress)


def _written(config: StudyConfig, run_dir: Path, jobs: list[SweepJob], swept: dict[str, Swept],
             progress) -> tuple[dict, tuple, dict]:
    """Write each new summary (with shaping's pairing from the first sweep's tubes); the stage's record."""
    summaries, records, files = {}, {}, []
    shaping_rows = None
    for i, job in enumerate(jobs):
        s = swept[job.name]
        run, summary = s.run, s.summary
        if i == 0:
            table = run.table()
            shaping_rows = table[table["method"].astype(str) == "shaping"]
        rel = f"sweeps/{job.name}/summary.json"
        if summary is None:
            _say(progress, f"  {job.name}: chunks and summary verified, reused")
        else:
            if "shaping" not in job.methods and "feedback_shaping" in job.methods:
                # the same seed and uncertainty give the same tubes, so sample i of every sweep is one tube
                table = run.table()
                both = _concat(table[table["method"].astype(str) == "feedback_shaping"], shaping_rows)
                pair_cfg = run.config.with_overrides(methods=("shaping", "feedback_shaping"), feedforward={})
                summary["feedback_vs_shaping"] = rb.summarise(both, pair_cfg)["feedback_vs_shaping"]
            summary["design_name"] = job.name
            # the stage it ran in: "tune" for a sweep the worker made while this process tuned
            summary["run"] = dict(run.run_info(config.backend, s.n_jobs), stage="tune" if s.early else "sweep")
            summary["stability_margin"] = s.margin
            write_json(run_dir / rel, summary, root=run_dir)
        files.append(rel)
        records[job.name] = {"config_hash": run.store.config_hash}
        summaries[job.name] = {"samples": run.config.samples, "methods": list(run.config.methods),
                               "seconds": run.seconds}
    return summaries, tuple(files), records


def certified_margin(config: StudyConfig, tube: model.Tube, design: model.Design,
                     tracking: model.TrackingDesign | None = None) -> dict:
    """The certified k* of one sweep's loop (:func:`robustness.margin_summary`) over the study's drift box.

    A damping loop is certified with the study's feedback sign; a tracking
    sweep with both of its loops closed, with the sign its design carries.
    """
    if tracking is None:
        return rb.margin_summary(design, config.uncertainty, tube=tube, sign=config.designs.feedback_sign)
    return rb.margin_summary(tracking, config.uncertainty, tube=tube)


def _concat(a, b):
    import pandas as pd

    return pd.concat([a, b], ignore_index=True)

