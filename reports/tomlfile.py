"""Reading TOML configuration files at the edge, with line numbers in every error.

``tomllib`` parses but forgets where keys were; :class:`KeyLines` scans the
text once more and maps every dotted key (``"uncertainty.gain_factor.low"``,
``"designs.custom.1.g"`` for arrays of tables) to its line, so that a
validation error deep inside a ``from_dict`` can still say
``study.toml:14: ...``.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from pmbc.model import ConfigError

try:  # Python >= 3.11
    import tomllib
except ImportError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["KeyLines", "read_toml", "located"]

_HEADER = re.compile(r"^\s*(\[\[?)\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(r"""^\s*("[^"]*"|'[^']*'|[A-Za-z0-9_\-\.]+)\s*=""")


def _split(dotted: str) -> list[str]:
    parts = re.findall(r'"[^"]*"|\'[^\']*\'|[^.]+', dotted)
    return [p.strip().strip("\"'") for p in parts]


class KeyLines:
    """Dotted key path -> 1-based line number of a TOML text."""

    def __init__(self, text: str):
        self.lines: dict[str, int] = {}
        table: list[str] = []
        counts: dict[str, int] = {}
        for no, line in enumerate(text.splitlines(), start=1):
            m = _HEADER.match(line)
            if m:
                name = ".".join(_split(m.group(2)))
                if m.group(1) == "[[":
                    counts[name] = counts.get(name, -1) + 1
                    table = name.split(".") + [str(counts[name])]
                else:
                    table = name.split(".")
                self.lines.setdefault(".".join(table), no)
                continue
            m = _KEY.match(line)
            if m:
                key = ".".join(table + _split(m.group(1)))
                self.lines.setdefault(key, no)

    def line(self, key: str | None) -> int | None:
        """Line of ``key`` or of its nearest enclosing table."""
        if not key:
            return None
        parts = key.split(".")
        while parts:
            k = ".".join(parts)
            if k in self.lines:
                return self.lines[k]
            parts.pop()
        return None


def read_toml(path: Path) -> tuple[dict[str, Any], KeyLines]:
    """Parse a TOML file; syntax errors become one-line ``ConfigError`` exceptions naming the line."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"config file {path} does not exist")
    if path.is_dir():
        raise ConfigError(f"{path} is a directory, not a TOML file")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{path} is not a UTF-8 text file; give a TOML file") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    return data, KeyLines(text)


def located(exc: ConfigError, path: Path, lines: KeyLines) -> ConfigError:
    """The same error with ``path:line:`` in front when the key's line is known."""
    line = lines.line(exc.key)
    where = f"{path}:{line}" if line else str(path)
    return ConfigError(f"{where}: {exc}", key=exc.key)
