"""Writing the study's files atomically (the reports floor owns file output).

Every file goes through :func:`robustness.store.atomic_write` (temporary
file, fsync, rename), so an interrupted run never leaves half a file.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pmbc.model import json_safe
from pmbc.robustness.store import atomic_write

__all__ = ["write_json", "write_text", "read_json"]


def write_text(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically, creating the directory."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a directory; give a file path")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise NotADirectoryError(f"cannot create the output directory {path.parent}: a file is in the way") from None
    data = text.encode("utf-8")
    atomic_write(path, lambda fh: fh.write(data))
    return path


def write_json(path: Path, data: Any) -> Path:
    """Write JSON-safe ``data`` (NaN -> null, inf -> "inf") atomically."""
    return write_text(path, json.dumps(json_safe(data), indent=2, allow_nan=False) + "\n")


def read_json(path: Path) -> Any:
    """Read a JSON file written by :func:`write_json`, with a readable error."""
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not valid JSON ({exc.msg} at line {exc.lineno}); re-run the stage that wrote it") from None
