"""The curated mutants of ``tests/mutation/run.py`` still fit the sources, and none is left applied.

The mutation script edits a source file in place. If the machine stops while a
mutant is applied, no ``finally`` runs and the planted bug stays in the working
tree; this default test then fails, because that mutant's original text is gone
from its file. It also keeps the list current: a refactor that removes a mutant's
text must update the mutant.
"""

from __future__ import annotations

import importlib.util
import io
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _mutation_module():
    spec = importlib.util.spec_from_file_location("pmbc_mutation_run", ROOT / "tests" / "mutation" / "run.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod      # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def test_every_mutant_original_is_in_its_file_exactly_once():
    mod = _mutation_module()
    assert len(mod.MUTANTS) > 0
    wrong = []
    for mu in mod.MUTANTS:
        text = (ROOT / mu.file).read_text(encoding="utf-8")
        if text.count(mu.original) != 1:
            wrong.append(f"{mu.name} ({mu.file}: original found {text.count(mu.original)} times)")
    assert not wrong, ("mutant text missing or repeated — a mutant may be left applied by an "
                       "interrupted `python tests/mutation/run.py` (run it again to restore), or "
                       "the source changed: " + "; ".join(wrong))


def test_an_interrupted_run_is_restored_from_its_journal(tmp_path, monkeypatch):
    mod = _mutation_module()
    src = tmp_path / "m.py"
    src.write_text("x = 1\n", encoding="utf-8")
    monkeypatch.setattr(mod, "ROOT", tmp_path)
    monkeypatch.setattr(mod, "JOURNAL", tmp_path / ".applied.json")
    restore = mod._Restore(src, "x = 1\n", "m")
    restore.__enter__()
    src.write_text("x = 2\n", encoding="utf-8")   # the mutant; the machine stops here (no __exit__)
    assert mod.JOURNAL.is_file()
    assert mod.recover(out=io.StringIO()) is True
    assert src.read_text(encoding="utf-8") == "x = 1\n"
    assert not mod.JOURNAL.is_file()
    assert mod.recover(out=io.StringIO()) is False
