"""The study's early calls: the shape stage's robust inputs designed on the idle worker during the tune stage.

Reference: the same stage with nothing started early (every input designed
in this process), and the design each input is for: an input started for
one design is never taken for another.
"""

from __future__ import annotations

import json
from dataclasses import replace

from pmbc import model
from pmbc.reports.config import StudyConfig
from pmbc.reports.config_tables import ShapingConfig
from pmbc.reports.study_design import _Early, _stage_shape, _start_shaping

from .test_robustness_pool import finished

PAPER = model.Design(model.PAPER_DESIGN.g, model.PAPER_DESIGN.r_c_over_r, model.PAPER_DESIGN.alpha,
                     model.PAPER_DESIGN.c_t)
OTHER = replace(PAPER, g=0.8 * PAPER.g)


def _config(tmp_path) -> StudyConfig:
    return replace(StudyConfig(out=str(tmp_path / "run"), jobs=2), shaping=ShapingConfig(train=20, fresh=40))


def _untimed(doc):
    """The document without its ``seconds`` (the solver's and the check's wall times)."""
    if isinstance(doc, dict):
        return {k: _untimed(v) for k, v in doc.items() if k != "seconds"}
    return [_untimed(v) for v in doc] if isinstance(doc, list) else doc


def _docs(config, out, designs, early=None):
    out.mkdir(parents=True, exist_ok=True)
    docs, files = _stage_shape(config, out, model.PAPER_TUBE, designs, None, early)
    return _untimed(json.loads(json.dumps(docs))), files


def test_inputs_designed_early_are_the_inputs_designed_here(tmp_path):
    cfg = _config(tmp_path)
    here, files = _docs(cfg, tmp_path / "here", {"paper": PAPER})
    early = _Early(2)
    # "paper" is started for another design than the stage asks for: it must be designed again here
    _start_shaping(cfg, model.PAPER_TUBE, early, [("open", None), ("paper", OTHER)])
    for started in early._calls.values():  # made by the worker before the stage takes them
        finished(started)
    got, files_early = _docs(cfg, tmp_path / "early", {"paper": PAPER}, early)
    assert files_early == files == ("shaping/open.json", "shaping/paper.json")
    assert got == here
    other, _ = _docs(cfg, tmp_path / "other", {"paper": OTHER})
    assert other["paper"] != here["paper"], "the two designs must have different inputs for this check"
    assert list(early._calls) == [("shape", "paper", OTHER)], "open taken; the other design's input left"
    early.close()
    assert not early._calls


def test_one_stream_starts_nothing(tmp_path):
    early = _Early(1)
    _start_shaping(_config(tmp_path), model.PAPER_TUBE, early, [("open", None)])
    assert early.take(("shape", "open", None), lambda: "made here") == "made here"


# ---------------------------------------------------------------- sweeps started on the worker

def _sweep_config(tmp_path) -> StudyConfig:
    cfg = _config(tmp_path)
    return replace(cfg, sweep=cfg.sweep.with_overrides(samples=96, chunk_size=32, worst_case_budget=40,
                                                       sensitivity=False))


def _swept(cfg, out, designs, early=None):
    """The sweep stage's summaries (untimed, without their ``run`` entry), the ``run`` entries, and chunk hashes."""
    from pmbc.reports.study_sweep import stage_sweep

    out.mkdir(parents=True, exist_ok=True)
    docs, _ = _stage_shape(cfg, out, model.PAPER_TUBE, designs, None)
    stage_sweep(cfg, out, model.PAPER_TUBE, designs, None, False, False, {}, shaping=docs, early=early)
    summaries, runs, chunks = {}, {}, {}
    for name in designs:
        s = json.loads((out / "sweeps" / name / "summary.json").read_text())
        runs[name] = s.pop("run")
        summaries[name] = _untimed(s)
        chunks[name] = sorted((p.name, p.read_bytes()) for p in (out / "sweeps" / name).rglob("*.parquet"))
    return summaries, runs, chunks


def test_sweeps_made_on_the_worker_are_the_sweeps_made_here(tmp_path):
    from pmbc.reports.study_sweep import start_sweeps

    cfg = _sweep_config(tmp_path)
    designs = {"paper": PAPER, "other": OTHER}
    here, runs_here, chunks_here = _swept(cfg, tmp_path / "here", designs)
    assert {r["stage"] for r in runs_here.values()} == {"sweep"}
    assert here["paper"] != here["other"], "the two designs must sweep differently for this check"

    out = tmp_path / "early"
    early = _Early(2)
    _start_shaping(cfg, model.PAPER_TUBE, early, [("open", None), *designs.items()])
    start_sweeps(cfg, out, model.PAPER_TUBE, early, designs, resume=False, force=False, prior={})
    assert early.keys("sweep")[0][1] == "paper" and len(early.keys("sweep")) == 2
    for key in early.keys("sweep"):
        finished(early._calls[key], timeout=300)
    got, runs, chunks = _swept(cfg, out, designs, early)
    assert got == here and chunks == chunks_here
    assert all(r["stage"] == "tune" and r["n_jobs"] == 1 for r in runs.values()), runs
    assert not early.keys("sweep")
    early.close()


def test_a_sweep_started_for_another_design_is_swept_again_here(tmp_path):
    from pmbc.reports.study_sweep import start_sweeps

    cfg = _sweep_config(tmp_path)
    here, _, chunks_here = _swept(cfg, tmp_path / "here", {"paper": PAPER})
    out = tmp_path / "early"
    early = _Early(2)
    # the worker sweeps "paper" for another design (its chunks land in sweeps/paper/)
    start_sweeps(cfg, out, model.PAPER_TUBE, early, {"paper": OTHER}, resume=False, force=False, prior={})
    finished(early._calls[early.keys("sweep")[0]], timeout=300)
    got, runs, chunks = _swept(cfg, out, {"paper": PAPER}, early)
    assert got == here and chunks == chunks_here
    assert runs["paper"]["stage"] == "sweep"
    early.close()


def _half_swept_then_failed(cfg, out, job):
    """In the worker: the first chunk of ``job``'s sweep written, then a failure (a lost worker's leftovers)."""
    import pmbc.robustness as rb

    rb.run_sweep(cfg.sweep_config(job.design, model.PAPER_TUBE, methods=job.methods), cfg.uncertainty,
                 out / "sweeps" / job.name, chunks=[0], progress=False)
    raise RuntimeError("the worker failed half way")


def test_a_sweep_that_failed_on_the_worker_is_swept_again_here(tmp_path):
    import functools

    from pmbc.reports.config_tables import ShapingConfig
    from pmbc.reports.study_sweep import sweep_jobs
    from pmbc.robustness.pool import Ahead

    cfg = replace(_sweep_config(tmp_path), shaping=ShapingConfig(enabled=False))
    here, _, chunks_here = _swept(cfg, tmp_path / "here", {"paper": PAPER})
    out = tmp_path / "early"
    (job,) = sweep_jobs({"paper": PAPER}, ())
    early = _Early(2)
    early._calls[("sweep", "paper", job)] = finished(Ahead(2, functools.partial(_half_swept_then_failed, cfg, out,
                                                                                  job)), timeout=300)
    assert (out / "sweeps" / "paper").is_dir(), "the failed call should have left its first chunk"
    got, runs, chunks = _swept(cfg, out, {"paper": PAPER}, early)
    assert got == here and chunks == chunks_here and runs["paper"]["stage"] == "sweep"
