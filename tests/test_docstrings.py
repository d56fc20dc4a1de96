"""Every public name of pmbc.model, pmbc.tuning and pmbc.robustness has a numpydoc docstring.

In the style of python-control's ``control/tests/docstrings_test.py``: walk
the public API (``__all__`` of each package and of each of its modules, then
the public methods and properties of every class), and fail on anything
without a docstring of its own. A function or method with three or more
parameters (besides ``self``/``cls``) needs a numpydoc ``Parameters``
section unless its text names every parameter. No allow-list: fill the
docstring instead.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import pkgutil

import pytest

PACKAGES = ("pmbc.model", "pmbc.tuning", "pmbc.robustness")
MIN_PARAMS_FOR_SECTION = 3


def _own_doc(obj) -> str | None:
    doc = obj.__doc__ if isinstance(obj, property) else inspect.getdoc(obj)
    return doc.strip() if doc and doc.strip() else None


def _params(func) -> list[str]:
    try:
        sig = inspect.signature(func)
    except (TypeError, ValueError):
        return []
    return [n for n, p in sig.parameters.items() if n not in ("self", "cls")
            and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]


def problems_of(name: str, obj) -> list[str]:
    """What is wrong with the docstring of one public object (empty list: fine)."""
    out = []
    if isinstance(obj, property):
        if not _own_doc(obj):
            out.append(f"{name}: property without a docstring")
        return out
    if inspect.isclass(obj):
        doc = obj.__dict__.get("__doc__")
        if not doc or (dataclasses.is_dataclass(obj) and doc.startswith(obj.__name__ + "(")):
            out.append(f"{name}: class without a docstring")
        for attr, member in vars(obj).items():
            if attr.startswith("_"):
                continue
            if isinstance(member, (staticmethod, classmethod)):
                member = member.__func__
            if isinstance(member, property) or inspect.isfunction(member):
                out += problems_of(f"{name}.{attr}", member)
        return out
    if inspect.isfunction(obj):
        doc = _own_doc(obj)
        if not doc:
            return [f"{name}: function without a docstring"]
        params = _params(obj)
        if len(params) >= MIN_PARAMS_FOR_SECTION and "Parameters\n----------" not in doc:
            undocumented = [p for p in params if p not in doc]
            if undocumented:
                out.append(f"{name}: {len(params)} parameters and no numpydoc 'Parameters' section "
                           f"({', '.join(undocumented)} not mentioned)")
    return out


def public_objects():
    """``(qualified name, object)`` of every public function and class of the three packages."""
    seen = set()
    for pkg_name in PACKAGES:
        pkg = importlib.import_module(pkg_name)
        modules = [pkg] + [importlib.import_module(m.name)
                           for m in pkgutil.walk_packages(pkg.__path__, pkg_name + ".")
                           if not m.name.rsplit(".", 1)[-1].startswith("_")]
        for mod in modules:
            for attr in getattr(mod, "__all__", ()):
                obj = getattr(mod, attr)
                if not (inspect.isclass(obj) or inspect.isfunction(obj)):
                    continue
                home = getattr(obj, "__module__", "")
                if not home.startswith("pmbc.") or id(obj) in seen:
                    continue
                seen.add(id(obj))
                yield f"{home}.{obj.__qualname__}", obj


def test_every_public_name_has_a_numpydoc_docstring():
    problems = [p for name, obj in public_objects() for p in problems_of(name, obj)]
    assert not problems, f"{len(problems)} public names lack docstrings:\n" + "\n".join(sorted(problems))


def _undocumented(a, b, c):
    return a + b + c


class _Bad:
    """A class whose members are not documented."""

    def method(self):
        return 1

    @property
    def value(self):
        return 2


@dataclasses.dataclass
class _BareDataclass:
    x: int


@pytest.mark.parametrize("obj, fragment", [
    (_undocumented, "function without a docstring"),
    (_Bad, "_Bad.method: function without a docstring"),
    (_Bad, "_Bad.value: property without a docstring"),
    (_BareDataclass, "class without a docstring"),
])
def test_the_checker_fails_on_a_bad_object(obj, fragment):
    assert any(fragment in p for p in problems_of(obj.__qualname__, obj))


def test_the_checker_wants_a_parameters_section_for_three_parameters():
    def f(alpha, beta, gamma):
        """Sum three numbers."""
        return alpha + beta + gamma

    def g(alpha, beta, gamma):
        """Sum.

        Parameters
        ----------
        alpha, beta, gamma : float
        """
        return alpha + beta + gamma

    assert problems_of("f", f) and not problems_of("g", g)
