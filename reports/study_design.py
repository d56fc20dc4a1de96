"""The study's design stages: tuning (and the tracking loop) and robust shaping, with their early calls.

Split from :mod:`reports.study`, which runs them in order (``plant -> tune ->
reproduce -> shape -> sweep -> report``). The tune stage runs on one core; while it
does, the sweep worker tunes the nominal optimum and designs the shape stage's robust
inputs (:class:`_Early`), and the stages take those results.
"""

from __future__ import annotations

import functools
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pmbc import model
from pmbc import tuning
from pmbc.model import json_safe
from pmbc.robustness.pool import Ahead, interrupt_workers
from pmbc.tuning.cotune import cotune
from pmbc.tuning.shaping import ShapingError

from .config import StudyConfig
from .documents import StudyError
from .shaping import shaping_document
from .store import read_json, write_json
from .tuning_doc import tuning_document

__all__ = ["TRACKING", "scenarios_for", "tracking_design_from"]

#: Name of the two-loop design in tuning.json and of its sweep.
TRACKING = "tracking"


def _say(progress: Callable[[str], None] | None, msg: str) -> None:
    if progress:
        progress(msg)


def scenarios_for(config: StudyConfig, tube: model.Tube) -> tuning.ScenarioSet:
    """Robust tuning's scenario tubes: the corners (and midpoints) of the swept drift box.

    The box spans the resonance and gain factors and the true piston pole
    over the support of their ``[uncertainty]`` distributions (+-3 sigma for
    unbounded ones), so that the robust design is tuned for the drift the
    Monte-Carlo stage then samples; the damping and feedthrough factors are
    not part of tuning's scenario box (:func:`tuning.scenario_box`).
    """
    u = config.uncertainty

    def rng(dist):
        return None if dist is None else tuple(float(v) for v in dist.support)

    return tuning.scenario_box(tube, resonance_factor=rng(u.resonance_factor), gain_factor=rng(u.gain_factor),
                               piston_pole=rng(u.piston_pole), points_per_axis=3)


class _Early:
    """Calls of later stages started on the idle sweep worker while this process tunes, by key.

    The tune stage runs on one core. The worker
    (:func:`robustness.pool.warm_workers`) tunes the nominal optimum beside
    the robust one and designs the shape stage's robust inputs as soon as
    their designs are known; the stages then :meth:`take` them
    (:class:`robustness.pool.Ahead`: the worker's result if it is there, else
    the same call made here, never a wait). A key holds every argument that
    can differ (the design), so a stage takes only what it would have
    computed itself. With fewer than two streams nothing is started and
    every call is made where it is taken.
    """

    def __init__(self, n_jobs: int):
        self.n_jobs = n_jobs
        self._calls: dict = {}
        #: this study's mark on the results a worker keeps for its later calls (:func:`_kept`)
        self.token = uuid.uuid4().hex

    @property
    def on(self) -> bool:
        """Whether calls are started at all (a worker exists: two streams or more)."""
        return self.n_jobs >= 2

    def start(self, key: tuple, call: Callable[[], Any]) -> None:
        """Start ``call`` on the worker under ``key`` (nothing with one stream)."""
        if self.on and key not in self._calls:
            try:
                self._calls[key] = Ahead(self.n_jobs, call)
            except Exception:  # noqa: BLE001 - no worker to start it on (a pool shutting down): made when taken
                pass

    def take(self, key: tuple, call: Callable[[], Any]) -> Any:
        """The result of the call started under ``key``, else ``call()`` here."""
        started = self._calls.pop(key, None)
        return call() if started is None else started.take()

    def keys(self, kind: str) -> list:
        """The keys of the calls of ``kind`` (a key's first item) not yet taken, in the order started."""
        return [key for key in self._calls if key[0] == kind]

    def drop(self, key: tuple) -> bool:
        """Drop the call under ``key`` if the worker has not started it; whether it was dropped."""
        if self._calls[key].cancel():
            del self._calls[key]
            return True
        return False

    def busy(self) -> bool:
        """Whether the worker still holds a started call (a chunk handed to it now would wait behind it)."""
        return any(started.running() for started in self._calls.values())

    def wait(self, key: tuple) -> tuple[bool, Any]:
        """Wait for the started call under ``key``: ``(True, result)``, or ``(False, None)`` if it failed there."""
        return self._calls.pop(key).wait()

    def close(self, abandon: bool = False) -> None:
        """Cancel what no stage took (a reused shape stage), so that the sweeps find the worker free.

        ``abandon`` (the study is failing): a call the worker has started and
        not finished is interrupted and waited for
        (:func:`robustness.pool.interrupt_workers`), so that no sweep goes on
        writing into the run directory after the study has let go of it.
        """
        if abandon and self.busy():
            interrupt_workers(self.n_jobs, running=tuple(self._calls.values()))
        for started in self._calls.values():
            started.cancel()
        self._calls.clear()


#: In a worker: this study's results kept for its later calls (the shaped inputs its early sweeps drive), by key.
_KEPT: dict = {}


def _kept(token: str, key: tuple, call: Callable[[], Any]) -> Any:
    """``call()``, kept under ``key`` for the later calls of the study ``token`` in this process (one study's at a time)."""
    if _KEPT.get("token") != token:
        _KEPT.clear()
        _KEPT["token"] = token
    _KEPT[key] = value = call()
    return value


def _recall(token: str, key: tuple, call: Callable[[], Any]) -> Any:
    """The result :func:`_kept` kept under ``key`` for the study ``token``, else ``call()`` (the same call)."""
    if _KEPT.get("token") == token and key in _KEPT:
        return _KEPT[key]
    return call()


def _shaping_box(config: StudyConfig, tube: model.Tube) -> tuning.ScenarioSet | None:
    return scenarios_for(config, tube) if config.shaping.source != "draws" else None


def _shaping_call(config: StudyConfig, tube: model.Tube, box, design: model.Design | None) -> Callable[[], Any]:
    """The shape stage's robust input for one loop (``design``; None: the open loop), as a picklable call."""
    sc = config.shaping
    return functools.partial(shaping_document, tube, config.scan, sc.spec, design=design,
                             sign=config.designs.feedback_sign, uncertainty=config.uncertainty, box=box,
                             source=sc.source, n_train=sc.train, n_fresh=sc.fresh, seed=sc.seed)


def _start_shaping(config: StudyConfig, tube: model.Tube, early: _Early, named: list) -> None:
    """Start the shape stage's calls for ``named`` ``(name, design)`` loops on the worker."""
    if config.shaping.enabled and early.on:
        box = _shaping_box(config, tube)
        for name, design in named:
            key = ("shape", name, design)
            early.start(key, functools.partial(_kept, early.token, key, _shaping_call(config, tube, box, design)))


def _stage_tune(config: StudyConfig, run_dir: Path, tube: model.Tube, progress, early: _Early | None = None,
                shape_early: bool = False, sweeps_early: Callable[[dict], None] | None = None) -> dict:
    """Tune the designs (and the tracking loop); ``early`` starts the next stages' calls on the worker.

    ``shape_early``: the shape stage will run, so its robust inputs are
    started as soon as each design is known. ``sweeps_early(designs)``
    starts the sweeps of ``designs`` (every design before them included, in
    the sweep stage's order) on the worker: the paper's and the user's
    designs at once, the tuned optima once they are known
    (:func:`reports.study_sweep.start_sweeps`).
    """
    early = early or _Early(1)
    d = config.designs
    designs: dict[str, model.Design] = {}
    results: dict[str, Any] = {}
    spec = config.tuning
    if d.paper:
        designs["paper"] = model.Design(model.PAPER_DESIGN.g, model.PAPER_DESIGN.r_c_over_r,
                                        model.PAPER_DESIGN.alpha, spec.c_t)
    if shape_early:
        _start_shaping(config, tube, early, [("open", None), *designs.items(), *d.custom])
    if sweeps_early is not None and d.paper:  # the paper's loop comes first whatever the tuning gives
        sweeps_early({**designs, **dict(d.custom)})
    tr = config.tracking
    scen = scenarios_for(config, tube) if (d.robust or d.nominal or tr.enabled or tr.pareto_points) else None
    calls = {"nominal": functools.partial(tuning.tune, tube, spec),
             "robust": functools.partial(tuning.tune_robust, scen, spec, nominal=tube)}
    wanted = [name for name in calls if getattr(d, name)]
    order = wanted
    if wanted == ["nominal", "robust"] and early.on:
        early.start(("tune", "nominal"), calls["nominal"])  # tuned by the worker beside the robust optimum
        order = ["robust", "nominal"]
    for name in order:
        _say(progress, f"  tuning the {name} optimum ...")
        try:
            results[name] = early.take(("tune", name), calls[name])
        except tuning.TuningError as exc:
            results[name] = exc
    results = {name: results[name] for name in wanted}
    for name in wanted:
        if isinstance(results[name], tuning.TuningResult):
            designs[name] = results[name].design
    for name, design in d.custom:
        designs[name] = design
    if shape_early:  # designed by the worker while this process co-tunes
        _start_shaping(config, tube, early, [(name, designs[name]) for name in wanted if name in designs])
    if sweeps_early is not None:  # and their sweeps after them
        sweeps_early(designs)
    doc = tuning_document(tube, spec, designs, results, scen)
    robust = results.get("robust") if isinstance(results.get("robust"), tuning.TuningResult) else None
    co_spec = tr.cotune_spec(d.feedback_sign)
    if tr.enabled:
        _say(progress, "  co-tuning the tracking loop with the damping loop ...")
        try:
            res = cotune(scen, co_spec, scan=config.scan, start=robust.design if robust else None)
            doc["designs"][TRACKING] = res.design_entry()
        except tuning.TuningError as exc:  # failure is data: the row says why, no tracking sweep
            doc["designs"][TRACKING] = {"structure": TRACKING, "g": None, "verified": False, "error": str(exc)}
    files = ("tuning.json",)
    if tr.pareto_points:
        _say(progress, f"  tracing the damping vs tracking front ({tr.pareto_points} points per structure) ...")
        try:
            front = [pt for structure in ("pmbc", TRACKING)
                     for pt in tuning.pareto_front(scen, structure, tr.pareto_points, spec=co_spec,
                                                   scan=config.scan, robust=robust).to_dict()]
        except tuning.TuningError as exc:
            raise StudyError(f"the Pareto front could not be traced ({exc}); set [tracking] pareto_points = 0 "
                             "or relax the constraints") from None
        write_json(run_dir / "pareto.json", front, root=run_dir)
        files += ("pareto.json",)
    write_json(run_dir / "tuning.json", json_safe(doc), root=run_dir)
    return doc, files


def tracking_design_from(tuning_doc: dict) -> model.TrackingDesign | None:
    """The two-loop tracking design of the tuning stage (None when not tuned or not found)."""
    row = tuning_doc["designs"].get(TRACKING)
    if not row or row.get("structure") != TRACKING or row.get("g") is None:
        return None
    inner = model.Design(**{f: row[f] for f in ("g", "r_c_over_r", "alpha", "c_t", "integrator") if f in row})
    outer = model.OuterLoop(row["outer"]["family"], **row["outer"]["params"])
    return model.TrackingDesign(inner, outer, int(row["sign"]), row.get("feedforward", "nominal_inverse"))


def _stage_shape(config: StudyConfig, run_dir: Path, tube: model.Tube, designs: dict[str, model.Design],
                 progress, early: _Early | None = None) -> tuple[dict, tuple]:
    """One robust shaped input for the open loop (``shaping/open.json``) and one per feedback design.

    Each feedback design's input is designed for that design's own loop on
    the nominal tube with the study's feedback sign: the loop its sweep's
    ``feedback_robust_shaping`` method drives. ``early`` holds the inputs the
    worker designed during the tune stage (the same calls, :class:`_Early`).
    """
    sc = config.shaping
    if not sc.enabled:
        return {}, ()
    early = early or _Early(1)
    box = _shaping_box(config, tube)
    docs, files = {}, []
    for name, design in (("open", None), *designs.items()):
        _say(progress, f"  robust shaping for {'the open loop' if design is None else f'the {name} loop'} ...")
        try:
            _, doc = early.take(("shape", name, design), _shaping_call(config, tube, box, design))
        except ShapingError as exc:
            raise StudyError(f"robust shaping for {name} failed: {exc} (status {exc.status}); relax the [shaping] "
                             "bounds or set [shaping] enabled = false") from None
        rel = f"shaping/{name}.json"
        write_json(run_dir / rel, doc, root=run_dir)
        docs[name] = doc
        files.append(rel)
    return docs, tuple(files)


def _shaping_docs(run_dir: Path, record: dict) -> dict:
    """The shape stage's documents by name, read back from the files its record lists."""
    return {Path(f).stem: read_json(run_dir / f) for f in (record or {}).get("files", {})}
