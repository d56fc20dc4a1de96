"""House rules of the installed package: small files, no import circles (issue 10)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGES = ("model", "tuning", "robustness", "reports")
MAX_LINES = 500


def _modules() -> dict[str, Path]:
    """Dotted name -> source file of every module of the four installed packages."""
    out = {}
    for pkg in PACKAGES:
        mod = __import__(f"pmbc.{pkg}", fromlist=["_"])
        root = Path(mod.__file__).parent
        for path in root.rglob("*.py"):
            rel = path.relative_to(root).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            out[".".join(["pmbc", pkg, *parts])] = path
    return out


def module_imports(name: str, path: Path, known: set[str]) -> set[str]:
    """Modules of ``known`` that ``name`` imports, at module level or deferred inside a
    function (a deferred import hides a circle, it does not remove it)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    found = set()

    def add(target: str):
        # "from pkg import mod" may name a submodule; otherwise the module itself
        while target and target not in known:
            target = target.rpartition(".")[0]
        if target and target != name:
            found.add(target)

    for node in tree.body:
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            continue
        for n in ast.walk(node):
            if isinstance(n, ast.Import):
                for a in n.names:
                    add(a.name)
            elif isinstance(n, ast.ImportFrom):
                mod = n.module or ""
                if n.level:
                    mod = ".".join(base[: len(base) - n.level + 1] + ([mod] if mod else []))
                for a in n.names:
                    sub = f"{mod}.{a.name}"
                    add(sub if sub in known else mod)
    return found


def import_graph() -> dict[str, set[str]]:
    mods = _modules()
    known = set(mods)
    return {name: module_imports(name, path, known) for name, path in mods.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of ``graph`` (a list of modules, first == last), or None."""
    WHITE, GREY, BLACK = 0, 1, 2
    colour = dict.fromkeys(graph, WHITE)
    stack: list[str] = []

    def visit(u):
        colour[u] = GREY
        stack.append(u)
        for v in sorted(graph.get(u, ())):
            # a package's __init__ importing its own submodules is not a circle
            if u.startswith(v + ".") or v.startswith(u + "."):
                continue
            if colour.get(v) == GREY:
                return stack[stack.index(v):] + [v]
            if colour.get(v) == WHITE:
                cyc = visit(v)
                if cyc:
                    return cyc
        stack.pop()
        colour[u] = BLACK
        return None

    for node in sorted(graph):
        if colour[node] == WHITE:
            cyc = visit(node)
            if cyc:
                return cyc
    return None


def test_no_file_of_the_four_packages_is_over_500_lines():
    long = {name: n for name, p in _modules().items() if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f"files over {MAX_LINES} lines: {long}"


def test_no_import_circle_between_modules():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import circle: " + " -> ".join(cycle)


def test_layering_floors():
    graph = import_graph()
    for mod, deps in graph.items():
        layer = mod.split(".")[1]
        used = {d.split(".")[1] for d in deps} - {layer}
        allowed = {"model": set(), "tuning": {"model"}, "robustness": {"model"},
                   "reports": {"model", "tuning", "robustness"}}[layer]
        assert used <= allowed, f"{mod} imports {sorted(used - allowed)}"


@pytest.mark.parametrize("graph, expected", [
    ({"a": {"b"}, "b": {"c"}, "c": {"a"}}, ["a", "b", "c", "a"]),
    ({"a": {"b"}, "b": {"c"}, "c": set()}, None),
    ({"p": {"p.x"}, "p.x": {"p"}}, None),
])
def test_the_cycle_finder(graph, expected):
    assert find_cycle(graph) == expected


def test_relative_imports_resolve(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("from .poly import Rational\nfrom . import plant\nimport numpy\n"
                 "def g():\n    from .loop import ClosedLoop\n")
    known = {"pmbc.model.poly", "pmbc.model.plant", "pmbc.model.loop", "pmbc.model"}
    assert module_imports("pmbc.model.m", f, known) == {"pmbc.model.poly", "pmbc.model.plant", "pmbc.model.loop"}


def test_every_subpackage_is_listed_for_installation():
    """pyproject's explicit package list must name every package folder, or a non-editable
    install silently leaves it out (``import pmbc.model.margins`` then fails)."""
    import tomllib

    root = Path(__file__).resolve().parents[1]
    cfg = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(cfg["packages"])
    found = {"pmbc"}
    for pkg in PACKAGES:
        for init in (root / pkg).rglob("__init__.py"):
            rel = init.parent.relative_to(root / pkg)
            found.add(".".join(["pmbc", pkg, *rel.parts]))
    assert found == listed, f"missing: {sorted(found - listed)}, stale: {sorted(listed - found)}"
