"""The gallery scripts in examples/ and the README's Python snippets run as written.

Each example runs in a fresh interpreter with ``PMBC_EXAMPLES_SMALL=1`` (the small
sample counts the docs build uses) and the Agg backend, from a scratch directory so
that nothing it writes lands in the repository. A failing example fails here.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("plot_*.py"))


def _run(code_or_path, cwd: Path, timeout: float = 240) -> subprocess.CompletedProcess:
    env = dict(os.environ, MPLBACKEND="Agg", PMBC_EXAMPLES_SMALL="1", PYTHONHASHSEED="0")
    args = [sys.executable, str(code_or_path)] if isinstance(code_or_path, Path) else [sys.executable, "-c", code_or_path]
    return subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def test_there_are_examples():
    assert len(EXAMPLES) >= 1


@pytest.mark.slow
@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_runs(path, tmp_path):
    proc = _run(path, tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]


def _readme_python_blocks() -> list[str]:
    text = (ROOT / "README.md").read_text()
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_readme_has_python_snippets():
    assert _readme_python_blocks()


@pytest.mark.slow
@pytest.mark.parametrize("i", range(len(_readme_python_blocks())))
def test_readme_snippet_runs(i, tmp_path):
    code = _readme_python_blocks()[i]
    proc = _run(code, tmp_path)
    assert proc.returncode == 0, f"README python block {i} failed:\n{proc.stderr[-3000:]}"
