"""Writing the study configuration as commented TOML: values, and comments from numpydoc docstrings."""

from __future__ import annotations

import inspect
import json
import re
import textwrap
from typing import Any

__all__: list = []


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if v == v and v not in (float("inf"), float("-inf")) else ("inf" if v > 0 else "-inf" if v < 0 else "nan")
    if isinstance(v, str):
        # a TOML basic string: JSON's escapes (\\, \", \n, \uXXXX for control characters) are TOML's,
        # except that TOML wants DEL escaped too
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _param_docs(cls) -> dict[str, str]:
    """First sentence of each parameter's description in a numpydoc docstring."""
    doc = inspect.getdoc(cls) or ""
    m = re.search(r"Parameters\n-+\n(.*?)(\n\n[A-Z][a-z]+\n-+|\Z)", doc, re.S)
    out: dict[str, str] = {}
    if not m:
        return out
    current: list[str] = []
    for line in m.group(1).splitlines():
        head = re.match(r"^([\w, ]+?)\s*:\s*(.*)$", line)
        if head and not line.startswith(" "):
            current = [n.strip() for n in head.group(1).split(",")]
            continue
        text = line.strip()
        if text and current:
            for n in current:
                if n not in out:
                    out[n] = text
                elif not out[n].endswith("."):
                    out[n] += " " + text
    return {k: _first_sentence(v) for k, v in out.items()}


_ABBREV = re.compile(r"(\b(?:eqs?|Figs?|e\.g|i\.e|approx|vs))\.$", re.I)


def _first_sentence(text: str) -> str:
    text = text.replace("``", "").replace(":data:", "").replace(":class:", "")
    parts = re.split(r"(?<=\.)\s+(?=[A-Z(])", text)
    out = parts[0]
    for p in parts[1:]:
        if not _ABBREV.search(out):
            break
        out = f"{out} {p}"
    return out if out.endswith(".") else out + "."


def _table(lines: list[str], header: str, values: dict, docs: dict[str, str]) -> None:
    lines.append(f"\n[{header}]")
    subtables = []
    for key, v in values.items():
        if isinstance(v, dict):
            subtables.append((key, v))
            continue
        if key in docs:
            lines.extend(f"# {line}" for line in textwrap.wrap(docs[key], 86))
        if v is None:
            lines.append(f"# {key} = (not set)")
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            subtables.append((key, v))
        else:
            lines.append(f"{key} = {_toml_value(v)}")
    for key, v in subtables:
        if isinstance(v, list):
            for entry in v:
                lines.append(f"\n[[{header}.{key}]]")
                lines.extend(f"{k} = {_toml_value(x)}" for k, x in entry.items() if x is not None)
        else:
            lines.append(f"\n[{header}.{key}]")
            lines.extend(f"{k} = {_toml_value(x)}" for k, x in v.items() if x is not None)
