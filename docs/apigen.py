"""The API reference pages, generated from the ``__all__`` lists of the installed package.

Why not ``autosummary :recursive:``: several packages re-export a function
under the name of the submodule that defines it (``pmbc.model.controller``
is both a module and a function, likewise ``pmbc.model.margins`` and
``pmbc.robustness.evaluate``), and documenting the re-exports on the package
page gives two objects of the same full name. Here every public object is
documented exactly once, at its home: the public module that defines it (its
``__module__``; for data, the module whose source assigns it), or, when that
module is private, the shallowest public module that exports it. Every other
module that exports the name lists it in its table, linked to the home.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

#: The documented packages, in the order of the reference.
ROOTS = ("pmbc", "pmbc.model", "pmbc.tuning", "pmbc.robustness", "pmbc.reports")


@dataclass(frozen=True)
class Entry:
    """One public object: where it is documented and with which directive."""

    name: str
    home: str
    directive: str

    @property
    def target(self) -> str:
        return f"{self.home}.{self.name}"


def _is_public_module(name: str) -> bool:
    return not any(part.startswith("_") for part in name.split("."))


def public_modules() -> list[ModuleType]:
    """Every public module of the documented packages (packages first, then their modules)."""
    seen: dict[str, ModuleType] = {}
    for root in ROOTS:
        pkg = importlib.import_module(root)
        seen.setdefault(root, pkg)
        if root == "pmbc":
            continue  # its subpackages live in other folders (setuptools package-dir) and are roots here
        for info in pkgutil.walk_packages(pkg.__path__, root + "."):
            if _is_public_module(info.name):
                seen.setdefault(info.name, importlib.import_module(info.name))
    return list(seen.values())


def _directive(obj) -> str | None:
    if inspect.ismodule(obj):
        return None
    if inspect.isclass(obj):
        return "autoexception" if issubclass(obj, BaseException) else "autoclass"
    if inspect.isfunction(obj) or inspect.isbuiltin(obj):
        return "autofunction"
    return "autodata"


def _assigns(module: ModuleType, name: str) -> bool:
    try:
        source = inspect.getsource(module)
    except (OSError, TypeError):
        return False
    return re.search(rf"^{re.escape(name)}\s*(:[^=\n]*)?=", source, flags=re.M) is not None


def collect() -> tuple[list[ModuleType], dict[tuple[str, str], Entry]]:
    """The modules and ``{(exporting module, name): Entry}`` of every name in an ``__all__``."""
    modules = public_modules()
    names = {m.__name__ for m in modules}
    by_depth = sorted(modules, key=lambda m: (m.__name__.count("."), m.__name__))
    homes: dict[int, str] = {}
    exports: dict[tuple[str, str], Entry] = {}
    for mod in by_depth:
        for name in getattr(mod, "__all__", ()):
            obj = getattr(mod, name)
            kind = _directive(obj)
            if kind is None:
                exports[(mod.__name__, name)] = Entry(name, obj.__name__, "module")
                continue
            if kind == "autodata":
                home = next((m.__name__ for m in modules if name in getattr(m, "__all__", ())
                             and getattr(m, name) is obj and _assigns(m, name)), mod.__name__)
                exports[(mod.__name__, name)] = Entry(name, home, kind)
                continue
            qual = obj.__qualname__
            home = obj.__module__ if obj.__module__ in names else homes.setdefault(id(obj), mod.__name__)
            exports[(mod.__name__, name)] = Entry(qual if home == obj.__module__ else name, home, kind)
    return modules, exports


def _summary(module: ModuleType) -> str:
    doc = inspect.getdoc(module) or ""
    return doc.split("\n\n", 1)[0].replace("\n", " ").strip()


def _title(text: str, char: str = "=") -> list[str]:
    return [text, char * len(text), ""]


def _page(mod: ModuleType, modules: list[ModuleType], exports: dict[tuple[str, str], Entry]) -> str:
    name = mod.__name__
    lines = _title(name)
    lines += [f".. automodule:: {name}", "   :no-members:", ""]
    listed = [e for (where, _), e in exports.items() if where == name and e.directive != "module"]
    if listed:
        lines += [".. rubric:: Public names", "", ".. autosummary::", ""]
        # relative to the current module (autosummary's rule), the short name shown
        lines += [f"   ~{e.target.removeprefix(name + '.')}" for e in listed]
        lines.append("")
    children = sorted(m.__name__ for m in modules
                      if m.__name__.rsplit(".", 1)[0] == name and m.__name__ != name)
    if name == "pmbc":
        children = [r for r in ROOTS if r != "pmbc"]
    if children:
        # a plain list: in an autosummary table ``evaluate`` would resolve to the function
        # pmbc.robustness.evaluate rather than to the module of the same name
        lines += [".. rubric:: Modules", ""]
        lines += [f"- :mod:`{c}`: {_summary(importlib.import_module(c))}" for c in children]
        lines.append("")
        if name != "pmbc":  # api.rst's toctree holds the roots
            lines += [".. toctree::", "   :hidden:", ""] + [f"   {c}" for c in children] + [""]
    own = {e.target: e for e in exports.values() if e.home == name and e.directive != "module"}
    for target, e in sorted(own.items()):
        lines.append(f".. {e.directive}:: {target}")
        if e.directive in ("autoclass", "autoexception"):
            lines.append("   :members:")
        lines.append("")
    return "\n".join(lines)


def write_pages(out: Path) -> list[str]:
    """Write one page per public module into ``out``; return the page names written or kept."""
    modules, exports = collect()
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for mod in modules:
        path = out / f"{mod.__name__}.rst"
        text = _page(mod, modules, exports)
        if not path.exists() or path.read_text() != text:
            path.write_text(text)
        written.append(mod.__name__)
    for stale in out.glob("*.rst"):
        if stale.stem not in written:
            stale.unlink()
    return written
