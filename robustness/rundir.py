"""Run-directory primitives: one writer per directory, no path outside it, atomic files.

One writer per run directory: :func:`run_lock` takes an advisory
``fcntl.flock`` on ``.pmbc-lock`` in the directory for the whole run (the
client process holds it in a Dask run); a second run on the same directory
fails at once with :class:`DirectoryLocked`, naming the PID that holds it.

Every path written or deleted is first checked to lie inside the run
directory (:func:`inside`), so no name, symlink or ``--force`` reaches
outside it.

Every file is written to a temporary name in the same directory, flushed
and ``fsync``-ed, then moved into place with ``os.replace`` (and the
directory ``fsync``-ed) by :func:`atomic_write`, so a process killed at any
instant leaves either the whole old file or the whole new one.

:mod:`pmbc.robustness.store` builds the sweep's result store on these and
re-exports them.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import fcntl
import hashlib
import json
import os
import platform
import sys
from importlib import metadata
from pathlib import Path

__all__ = ["usable_cores", "LOCK_NAME", "DirectoryLocked", "run_lock", "holds_lock", "inside", "remove_inside",
           "refuse_foreign", "config_changes", "atomic_write", "file_sha256", "package_versions", "now_iso"]

#: The advisory lock file of a run directory (never deleted: deleting a lock file races).
LOCK_NAME = ".pmbc-lock"
_TMP_MARK = ".tmp-"


class DirectoryLocked(ValueError):
    """Another process is writing into this run directory."""


def inside(root: str | os.PathLike, target: str | os.PathLike) -> Path:
    """``target`` if it lies inside the directory ``root`` (symlinks resolved), else ValueError.

    The one guard of pmbc's file output: every write and delete goes through it.
    """
    root_r = Path(root).resolve()
    t = Path(target)
    t_r = t.resolve()
    if t_r != root_r and root_r not in t_r.parents:
        raise ValueError(f"refusing to write or delete {str(t)!r}: it lies outside the run directory "
                         f"{str(root)!r}")
    return t


def remove_inside(root: str | os.PathLike, target: str | os.PathLike) -> None:
    """Delete the file ``target`` (if there) after checking it lies inside ``root``."""
    t = Path(target)
    if t.is_symlink():  # remove the link itself, never what it points to
        inside(root, t.parent)
        t.unlink()
        return
    inside(root, t).unlink(missing_ok=True)


def refuse_foreign(path: Path, kind: str, manifest: str, *, empty_dirs: tuple = (), error=ValueError) -> None:
    """Raise ``error`` if the directory ``path`` holds files of someone else's, so that ``--out .``
    cannot scatter a run among them.

    A run's lock, its temporaries and the (empty, real) directories ``empty_dirs`` are a new
    run's own; anything else is named in the message, which offers a new or empty ``--out`` or
    ``--force``. The caller has found no ``manifest`` of a ``kind`` run in ``path``.
    """
    def ours(p: Path) -> bool:
        if p.name == LOCK_NAME or _TMP_MARK in p.name:
            return True
        return p.name in empty_dirs and p.is_dir() and not p.is_symlink() and not any(p.iterdir())

    foreign = sorted(p.name for p in path.iterdir() if not ours(p)) if path.is_dir() else []
    if foreign:
        more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
        raise error(f"{str(path)!r} exists and is not a pmbc {kind} directory (it holds {foreign[0]!r}{more} "
                    f"and no {manifest}); choose a new or empty --out, or --force to write the {kind} into it")


#: resolved directory -> [file descriptor, depth]: the locks this process holds (re-entrant).
_HELD: dict[str, list] = {}


def config_changes(old, new, *, ignore: tuple = (), limit: int = 3) -> str:
    """What differs between two JSON configurations: ``"sweep.samples 200 -> 300, ..."``.

    Parameters
    ----------
    old, new : dict
        The configurations (JSON values); nested tables are compared key by
        key, anything else as a whole.
    ignore : tuple of str
        Dotted keys that do not count (e.g. ``"study.out"``).
    limit : int
        At most this many changes are named, then how many more.

    Returns
    -------
    str
        The changes in sorted key order; empty when nothing differs.
    """
    found: list[str] = []

    def short(v) -> str:
        text = "(none)" if v is None else json.dumps(v, sort_keys=True, default=str)
        return text if len(text) <= 40 else text[:37] + "..."

    def walk(a, b, key: str) -> None:
        if key in ignore:
            return
        if isinstance(a, dict) and isinstance(b, dict):
            for k in sorted(set(a) | set(b), key=str):
                walk(a.get(k), b.get(k), f"{key}.{k}" if key else str(k))
        elif a != b:
            found.append(f"{key} {short(a)} -> {short(b)}")

    walk(old, new, "")
    more = f" and {len(found) - limit} more" if len(found) > limit else ""
    return ", ".join(found[:limit]) + more


def holds_lock(path: str | os.PathLike) -> bool:
    """Does this process hold the run lock of ``path``?"""
    return str(Path(path).resolve()) in _HELD


@contextlib.contextmanager
def run_lock(path: str | os.PathLike):
    """Hold the advisory lock of the run directory ``path`` (created if missing) for the block.

    Re-entrant within one process. The lock file records the holder's PID
    for the message a second run gets.

    Raises
    ------
    DirectoryLocked
        If another process holds it.
    NotADirectoryError
        If ``path`` exists and is not a directory.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"the run directory {str(path)!r} exists and is not a directory")
    path.mkdir(parents=True, exist_ok=True)
    key = str(path.resolve())
    if key in _HELD:
        _HELD[key][1] += 1
        try:
            yield path
        finally:
            _HELD[key][1] -= 1
        return
    lock = path / LOCK_NAME
    inside(path, lock)
    fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        try:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
        finally:
            os.close(fd)
        raise DirectoryLocked(f"{str(path)!r} is in use by another pmbc run (PID {holder}); wait for it "
                              "to finish or choose another --out") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    _HELD[key] = [fd, 1]
    try:
        yield path
    finally:
        del _HELD[key]
        os.close(fd)  # releases the flock


def file_sha256(path: str | os.PathLike) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity where the OS tells it)."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except (AttributeError, OSError):  # pragma: no cover - no affinity API (macOS, Windows)
        return os.cpu_count() or 1


def now_iso() -> str:
    """The current UTC time as ISO 8601 to the second (``2026-01-31T12:00:00+00:00``)."""
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def package_versions(extra: tuple = ()) -> dict:
    """Versions of Python and of every package whose numbers enter a sweep (plus ``extra``)."""
    out = {"python": platform.python_version()}
    for dist in ("pmbc", "numpy", "scipy", "pyarrow", "pandas", "joblib", "control", "dask", "distributed", *extra):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


def _fsync_dir(path: Path) -> None:
    if sys.platform.startswith("win"):  # pragma: no cover - no directory fds on Windows
        return
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: Path, write, *, root: str | os.PathLike) -> None:
    """Write ``path`` through ``write(fileobj)`` via temp file, fsync and os.replace.

    The one atomic writer of pmbc (the reports floor writes through it too);
    ``path`` must lie inside the directory ``root`` (:func:`inside`).
    """
    path = Path(path)
    if path.is_symlink():  # os.replace swaps the link for the file, but refuse to look as if we follow it
        raise ValueError(f"refusing to write {str(path)!r}: it is a symbolic link")
    inside(root, path.parent)
    tmp = path.with_name(f"{path.name}{_TMP_MARK}{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)
