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
