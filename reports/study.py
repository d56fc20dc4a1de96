"""The study pipeline: plant -> tuning -> reproduction -> shaping -> sweeps -> report.

The reproduction comes after the tuning only for speed: on a first run (an empty numba
cache) a sweep worker compiles the reproduction's kernels while this process tunes
(:func:`_warm_reproduction`), and the stage then loads them. The two stages read
nothing of each other, so their order changes no result. For the same reason the
worker, idle while this process tunes on one core, tunes the nominal optimum beside
the robust one, designs the shape stage's robust inputs and sweeps each PMBC design
(sweep, summary, certificate: :func:`reports.study_sweep.start_sweeps`) as soon as
their designs are known (:class:`_Early`); the stages take those results, the same
calls' (the documents and chunks are identical with ``jobs = 1``, where every call is
made here). Only the tracking loop's sweep, which needs the co-tuning's result, is
left wholly to the sweep stage.

Each stage writes its output into the run directory and records itself in
``study.json`` -- last, after its files are written and read back, with the
SHA-256 of each file. ``resume`` reuses every finished stage of the same
configuration whose files still match their hashes, repairs the others
stage by stage (a damaged sweep chunk is recomputed alone, a lost
``summary.json`` is recomputed from the chunks), and continues an
interrupted sweep, so a study stopped with Ctrl-C continues where it
stopped. The study is marked complete only after ``report.html`` is
written. The report is rendered from the run directory alone
(:func:`reports.report.write_report`), after :func:`verify_study` has
checked every file it reads.

One writer per run directory: the study holds the directory's lock
(:func:`robustness.store.run_lock`) from start to finish.

Run directory::

    study.json          manifest: config, its hash, versions, stage records
    config.toml         the configuration, all defaults written out
    plant.json          the nominal tube (and identification.json when identified)
    reproduction.json   the paper, number by number (pmbc reproduce)
    tuning.json         paper vs nominal vs robust optimum and the tracking design (pmbc tune)
    pareto.json         damping vs worst-case tracking front ([tracking] pareto_points >= 2)
    shaping/open.json   robust shaped input for the open loop (pmbc shape), and
    shaping/<design>.json  one for each feedback design's loop
    sweeps/<design>/    Monte-Carlo run of each design (pmbc sweep), summary.json;
                        sweeps/tracking/ the two-loop tracking design
    report.html         the self-contained report
"""

from __future__ import annotations

import functools
import hashlib
import json
import time
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from pmbc import model
from pmbc.robustness.pool import warm_workers
from pmbc.robustness.rundir import config_changes, refuse_foreign
from pmbc.robustness.store import file_sha256, package_versions, run_lock
from pmbc.robustness.sweep import usable_cores

from .config import PlantConfig, StudyConfig, defaults_toml
from .documents import MANIFEST, STAGES, StudyError, designs_from, nominal_tube, verify_study
from .documents import stage_problem as _stage_problem
from . import report as _report
from .reproduce import reproduce
from .store import read_json, write_json, write_text
from .study_design import _Early, _say, _shaping_docs, _stage_shape, _stage_tune, tracking_design_from
from .study_sweep import certified_margin, stage_sweep, start_sweeps

__all__ = ["run_study", "build_plant", "STAGES", "StudyError", "config_hash", "versions", "verify_study",
           "designs_from", "tracking_design_from", "certified_margin"]



#: The keys of the configuration that do not determine the numbers (where or how fast they run).
_UNHASHED = tuple(f"study.{k}" for k in ("out", "jobs", "backend", "scheduler", "name"))


def config_hash(config: StudyConfig) -> str:
    """Hash of everything that determines the numbers (not where or how fast they run)."""
    d = config.to_dict()
    for key in _UNHASHED:
        d["study"].pop(key.split(".", 1)[1], None)
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def versions() -> dict:
    return package_versions(extra=("casadi", "cvxpy", "matplotlib", "jinja2"))


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


class _Manifest:
    def __init__(self, run_dir: Path, config: StudyConfig, resume: bool, force: bool):
        self.path = run_dir / MANIFEST
        h = config_hash(config)
        old = read_json(self.path) if self.path.exists() else None
        if old is not None and not force:
            if not resume:
                raise StudyError(f"{run_dir} already holds a study; add --resume to continue it or "
                                 "--force to start again, or choose another --out")
            if old.get("config_hash") != h:
                what = config_changes(old.get("config"), config.to_dict(), ignore=_UNHASHED) or f"hash {h}"
                raise StudyError(f"{run_dir} holds a study of another configuration ({what}); use --force to "
                                 "replace it or choose another --out")
        elif old is None and not force:
            refuse_foreign(run_dir, "study", MANIFEST, error=StudyError)
        self.data = old if (old is not None and not force) else {
            "pmbc": versions()["pmbc"], "config": config.to_dict(), "config_hash": h, "started": _now(),
            "stages": {}, "status": "running",
        }
        self.data["versions"] = versions()
        self.data["name"] = config.name
        self.data["status"] = "running"
        self.data["finished"] = None
        self.data["stages"].pop("report", None)  # every run renders the report again, and records it last
        self.save()

    def done(self, stage: str) -> bool:
        """Is ``stage`` recorded as done, with every file it wrote still matching its hash?"""
        return _stage_problem(self.path.parent, self.data, stage) is None

    def record(self, stage: str, seconds: float, files: tuple = (), **extra: Any) -> None:
        """Mark ``stage`` done (call it last: after its files are written), with their SHA-256."""
        run_dir = self.path.parent
        hashes = {f: file_sha256(run_dir / f) for f in files}
        self.data["stages"][stage] = {"status": "done", "seconds": round(seconds, 3), "finished": _now(),
                                      "files": hashes, **extra}
        self.save()

    def finish(self) -> None:
        self.data["status"] = "complete"
        self.data["finished"] = _now()
        self.save()

    def save(self) -> None:
        write_json(self.path, self.data, root=self.path.parent)


def build_plant(p: PlantConfig) -> tuple[model.Tube, dict, Any]:
    """The nominal tube of a ``[plant]`` table: Table 1 / the given fit, or identified from an FRF.

    Returns the tube, a JSON-safe description (``plant.json``) and the
    identification result (None without an FRF).
    """
    result = None
    if p.frf:
        from pmbc.model.identify import fit_empirical, fit_full

        from .frf_io import read_frf

        data = read_frf(p.frf, p.frf_layout, min_points=5 if p.fit_piston_pole else 4)
        result = (fit_full if p.fit_piston_pole else fit_empirical)(data, loss=p.loss)
        if result.physical is None:
            raise StudyError(f"the FRF {p.frf} does not give a physical eq. (4) fit; run "
                             f"'pmbc identify {p.frf}' for the diagnosis")
        ident = result.to_dict()
        fit = result.fit
        pole = ident.get("piston_pole") if p.fit_piston_pole and ident.get("piston_pole_identified") \
            else p.piston_pole
        source = f"identified from {Path(p.frf).name}"
    else:
        fit, pole = p.fit, p.piston_pole
        source = "Table 1 of the paper" if fit == model.PAPER_EMPIRICAL else "the [plant] table of the configuration"
    tube = model.Tube.from_empirical(fit, piston_pole=pole, displacement_gain=p.displacement_gain)
    doc = {"source": source, "identified": bool(p.frf), **tube.to_dict(),
           "resonance_hz": float(fit.resonance_hz), "damping_ratio": float(fit.damping_ratio)}
    if p.frf:
        doc["frf_data"] = {"file": p.frf, "freq_hz": data.freq_hz.tolist(), "re": data.response.real.tolist(),
                           "im": data.response.imag.tolist()}
    return tube, doc, result


def _stage_plant(config: StudyConfig, run_dir: Path) -> tuple[dict, tuple]:
    _, doc, result = build_plant(config.plant)
    files = ("plant.json",)
    if result is not None:
        write_json(run_dir / "identification.json", result.to_dict(), root=run_dir)
        files += ("identification.json",)
    write_json(run_dir / "plant.json", doc, root=run_dir)
    return doc, files


def run_study(config: StudyConfig, *, resume: bool = False, force: bool = False,
              progress: Callable[[str], None] | None = print) -> Path:
    """Run (or resume) a whole study and write its report.

    Parameters
    ----------
    config : StudyConfig
        What to study (:func:`reports.config.load_config`).
    resume : bool
        Reuse the finished stages of the same configuration in ``config.out``.
    force : bool
        Discard a previous study in ``config.out``.
    progress : callable or None
        Receives one line per stage (and the sweeps show a progress bar on a
        terminal); None is silent.

    Returns
    -------
    Path
        The run directory (``report.html`` inside).
    """
    if resume and force:
        raise StudyError("--resume and --force contradict each other (keep or discard the old study?); "
                         "give one of them")
    if not str(config.out).strip():
        raise StudyError("--out is empty; give a directory such as out/study")
    run_dir = Path(config.out)
    if run_dir.exists() and not run_dir.is_dir():
        raise StudyError(f"--out {run_dir} is a file; give a directory")
    with run_lock(run_dir):
        return _run_study(config, run_dir, resume, force, progress)


def _warm_reproduction(scan: model.Scan) -> None:
    """In a sweep worker, while the study tunes: the kernels of the reproduction, the tracking ones first.

    They are most of a first run's compilation. Compiled here (and saved to numba's
    cache) beside the tuning, which needs other kernels, they are loaded by the
    reproduce stage instead of compiled a second time. With a warm cache this only
    loads them. Nothing that any result depends on is kept.
    """
    a = model.triangle_harmonics(scan)
    model.tracking_metrics(a, np.ones((2, a.size), complex), None, scan)
    reproduce(scan=scan)
    model.simulate(model.Rational.of([1.0], [1.0, 1.0]), np.ones(4), 0.1, hold="foh")  # the report's start-up


def _run_study(config: StudyConfig, run_dir: Path, resume: bool, force: bool, progress) -> Path:
    man = _Manifest(run_dir, config, resume, force)
    write_text(run_dir / "config.toml", defaults_toml(config), root=run_dir)
    if config.backend == "loky" and not config.scheduler:
        # they start (and on a first run compile the kernels) while this process tunes
        warm_workers(config.n_jobs, first=functools.partial(_warm_reproduction, config.scan))

    def stage(name: str, fn: Callable[[], Any], reuse: Callable[[], Any]) -> Any:
        if resume and man.done(name):
            _say(progress, f"[{name}] reused from {run_dir}")
            return reuse()
        if resume and name in man.data["stages"]:
            _say(progress, f"[{name}] repairing: {_stage_problem(run_dir, man.data, name)}")
        _say(progress, f"[{name}] ...")
        t0 = time.perf_counter()
        out, files, *extra = fn()
        man.record(name, time.perf_counter() - t0, files=files, **(extra[0] if extra else {}))
        _say(progress, f"[{name}] done in {time.perf_counter() - t0:.1f} s")
        return out

    plant_doc = stage("plant", lambda: _stage_plant(config, run_dir), lambda: read_json(run_dir / "plant.json"))
    tube = nominal_tube(plant_doc)

    def _reproduce():
        write_json(run_dir / "reproduction.json", reproduce(scan=config.scan), root=run_dir)
        return None, ("reproduction.json",)

    # calls of the later stages that the idle worker makes while this process tunes
    early = _Early(config.n_jobs if config.backend == "loky" and not config.scheduler else 1)
    prior = dict(man.data["stages"].get("sweep") or {})
    shape_early = not (resume and man.done("shape"))
    sweeps_early = None
    if early.on and not (resume and man.done("sweep")) and (shape_early or not config.shaping.enabled):
        # a reused shape stage's inputs are its files: the sweeps that drive them wait for the sweep stage
        sweeps_early = functools.partial(start_sweeps, config, run_dir, tube, early, resume=resume, force=force,
                                         prior=prior)
    try:
        tuning_doc = stage("tune", lambda: _stage_tune(config, run_dir, tube, progress, early,
                                                       shape_early=shape_early, sweeps_early=sweeps_early),
                           lambda: read_json(run_dir / "tuning.json"))
        stage("reproduce", _reproduce, lambda: None)
        designs = designs_from(tuning_doc)
        tracking = tracking_design_from(tuning_doc) if config.tracking.enabled else None
        shaping = stage("shape", lambda: _stage_shape(config, run_dir, tube, designs, progress, early),
                        lambda: _shaping_docs(run_dir, man.data["stages"].get("shape")))
        for key in early.keys("shape"):  # inputs no stage took: the worker is the sweeps' now
            early.drop(key)

        def _sweep():
            summaries, files, records = stage_sweep(config, run_dir, tube, designs, progress, resume, force, prior,
                                                    shaping=shaping, tracking=tracking, early=early)
            return summaries, files, {"designs": records}

        stage("sweep", _sweep, lambda: None)
    except BaseException:
        early.close(abandon=True)  # no sweep of the worker's goes on writing after the study fails
        raise
    finally:
        early.close()
    _say(progress, "[report] ...")
    t0 = time.perf_counter()
    # verifies every stage's files before drawing anything; writes verdict.json, then report.html
    # the figures on the sweeps' streams (their loky workers are warm), drawn on this machine's cores
    path = _report.write_report(run_dir, progress=progress, n_jobs=min(config.n_jobs, usable_cores()))
    files = tuple(f for f in ("verdict.json", path.name) if (run_dir / f).is_file())
    man.record("report", time.perf_counter() - t0, files=files)
    man.finish()  # status last: after the report is written
    _say(progress, f"[report] done in {time.perf_counter() - t0:.1f} s")
    _say(progress, f"report: {path}")
    return run_dir
