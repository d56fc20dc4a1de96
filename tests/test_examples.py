"""The gallery scripts in examples/ and the README's Python snippets run as written.

Each example runs in a fresh interpreter with ``PMBC_EXAMPLES_SMALL=1`` (the small
sample counts the docs build uses) and the Agg backend, from a scratch directory so
that nothing it writes lands in the repository. A failing example fails here.
"""

from __future__ import annotations

import ast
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


def _private_imports(source: str) -> list[str]:
    """``pmbc`` names an example imports that are not public (a part starting with ``_``)."""
    tree = ast.parse(source)
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "pmbc":
            names += [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names += [a.name for a in node.names if a.name.split(".")[0] == "pmbc"]
        elif isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
            names.append(f"<attribute>.{node.attr}")
    return [n for n in names if any(part.startswith("_") for part in n.split("."))]


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_is_a_gallery_script_on_the_public_api(path):
    source = path.read_text()
    doc = ast.get_docstring(ast.parse(source))
    assert doc, f"{path.name}: sphinx-gallery needs a module docstring (title and text)"
    title, underline = doc.splitlines()[:2]
    assert title.strip() and set(underline.strip()) == {"="} and len(underline.strip()) >= len(title.strip())
    assert source.count("\n# %%") >= 2, f"{path.name}: split the script into '# %%' cells"
    assert not _private_imports(source), f"{path.name} uses private names: {_private_imports(source)}"
    if "PMBC_EXAMPLES_SMALL" in source:
        assert "PMBC_EXAMPLES_SMALL" in doc, f"{path.name}: say in the text what the small run changes"


def test_the_public_api_check_catches_private_names():
    bad = "from pmbc.model._checks import check_real\nimport pmbc\npmbc.model._checks\n"
    assert _private_imports(bad) == ["pmbc.model._checks.check_real", "<attribute>._checks"]
    assert not _private_imports("from pmbc.reports.frf_io import read_frf\nimport pmbc.model\n")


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
