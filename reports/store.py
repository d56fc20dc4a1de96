"""Writing the study's files atomically (the reports floor owns file output).

Every file goes through :func:`robustness.store.atomic_write` (temporary
file, fsync, rename), so an interrupted run never leaves half a file, and
every path is checked to lie inside its run directory ``root`` first
(:func:`robustness.store.inside`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pmbc.model import json_safe
from pmbc.robustness.store import atomic_write, inside

__all__ = ["write_json", "write_text", "read_json", "inside", "check_writable_dir"]


def check_writable_dir(path: str | Path) -> Path:
    """Create the output directory ``path`` if needed and check a file can be written in it.

    Called before a long computation, so that an unwritable ``--out`` fails
    in a second, not after the work.
    """
    import tempfile

    path = Path(path)
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"--out {path} is a file, not a directory; give a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        raise PermissionError(f"cannot write into the output directory {path} ({exc.strerror or exc}); "
                              "give a writable --out") from None
    return path


def write_text(path: Path, text: str, *, root: str | Path) -> Path:
    """Write ``text`` to ``path`` atomically, creating the directory; ``path`` must lie inside ``root``."""
    path = Path(path)
    inside(root, path)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a directory; give a file path")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise NotADirectoryError(f"cannot create the output directory {path.parent}: a file is in the way") from None
    data = text.encode("utf-8")
    atomic_write(path, lambda fh: fh.write(data), root=root)
    return path


def write_json(path: Path, data: Any, *, root: str | Path) -> Path:
    """Write JSON-safe ``data`` (NaN -> null, inf -> "inf") atomically inside ``root``."""
    return write_text(path, json.dumps(json_safe(data), indent=2, allow_nan=False) + "\n", root=root)


def read_json(path: Path) -> Any:
    """Read a JSON file written by :func:`write_json`, with a readable error."""
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not valid JSON ({exc.msg} at line {exc.lineno}); re-run the stage that wrote it") from None
