"""Check the built API reference: every public name of pmbc has an entry in ``objects.inv``.

Run by ``.ci/build-docs`` after the build. Public names are walked independently of
``apigen``: the ``__all__`` of every public module of the documented packages, and the
public methods and properties with a docstring of every public class (as
``tests/test_docstrings.py`` walks them; that test reports the ones without). An entry counts when its full name imports to the very same object.
Exits 1 with the list of missing names.
"""

from __future__ import annotations

import importlib
import inspect
import sys
import zlib
from pathlib import Path

from apigen import public_modules


def inventory(path: Path) -> dict[str, str]:
    """``{full name: domain:role}`` of a Sphinx ``objects.inv`` (format version 2)."""
    raw = path.read_bytes()
    body = raw.split(b"\n", 4)[4]  # four header lines, then zlib
    out = {}
    for line in zlib.decompress(body).decode().splitlines():
        name, role = line.split(" ", 2)[:2]
        out[name] = role
    return out


def _resolve(full: str):
    parts = full.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for attr in parts[i:]:
            obj = inspect.getattr_static(obj, attr) if inspect.isclass(obj) else getattr(obj, attr)
        return obj
    raise ImportError(full)


def missing(inv: dict[str, str]) -> list[str]:
    """Public names without an inventory entry that resolves to them."""
    by_last: dict[str, list[str]] = {}
    for full in inv:
        by_last.setdefault(full.rsplit(".", 1)[-1], []).append(full)

    def documented(name: str, obj) -> bool:
        for full in by_last.get(name, ()):
            try:
                if _resolve(full) is obj:
                    return True
            except (ImportError, AttributeError):
                continue
        return False

    out = []
    for mod in public_modules():
        if mod.__name__ not in inv:
            out.append(mod.__name__)
        for name in getattr(mod, "__all__", ()):
            obj = getattr(mod, name)
            if inspect.ismodule(obj):
                continue
            if not documented(name, obj):
                out.append(f"{mod.__name__}.{name}")
            if inspect.isclass(obj) and obj.__module__.startswith("pmbc"):
                for attr, member in vars(obj).items():
                    if attr.startswith("_"):
                        continue
                    if isinstance(member, (staticmethod, classmethod)):
                        member = member.__func__
                    # autodoc's :members: takes the members with a docstring of their own;
                    # the ones without are tests/test_docstrings.py's to report
                    if (isinstance(member, property) or inspect.isfunction(member)) and member.__doc__:
                        if not documented(attr, vars(obj)[attr]):
                            out.append(f"{mod.__name__}.{name}.{attr}")
    return sorted(set(out))


def main() -> int:
    inv = inventory(Path(sys.argv[1]))
    gaps = missing(inv)
    if gaps:
        print(f"API reference: {len(gaps)} public names not documented:\n  " + "\n  ".join(gaps), file=sys.stderr)
        return 1
    print(f"API reference: every public name documented ({len(inv)} inventory entries)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
