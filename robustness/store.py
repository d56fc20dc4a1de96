"""The sweep's result store: a run directory of atomically written Parquet chunks.

Layout of a run directory::

    manifest.json          config, its SHA-256, seed, package versions, times, status
    chunks/chunk_000000.parquet, chunk_000001.parquet, ...   one per finished chunk
    summary.json           written by the front end after the sweep (optional)

Every file is written to a temporary name in the same directory, flushed
and ``fsync``-ed, then moved into place with ``os.replace`` (and the
directory ``fsync``-ed), so a sweep killed at any instant leaves only whole
chunks behind: a chunk file either holds all its rows or does not exist.
Leftover temporary files are removed on the next open.

A chunk counts as finished only if it reads back completely: the Parquet
footer parses, every page passes its CRC, the row count is the expected one
and the file's key-value metadata names the same config hash and chunk
index. Anything else (truncated, corrupt, from another config) is
recomputed on ``resume``.

This is the only module below ``reports`` that writes files.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import shutil
import sys
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pmbc.model import json_safe

__all__ = ["FORMAT", "RunStore", "package_versions", "now_iso", "to_arrow", "arrow_to_columns", "atomic_write"]

FORMAT = "pmbc-sweep/1"
_MANIFEST = "manifest.json"
_CHUNKS = "chunks"
_TMP_MARK = ".tmp-"


def now_iso() -> str:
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


def atomic_write(path: Path, write) -> None:
    """Write ``path`` through ``write(fileobj)`` via temp file, fsync and os.replace.

    The one atomic writer of pmbc (the reports floor writes through it too).
    """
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


def to_arrow(columns: dict[str, np.ndarray], methods: tuple, metadata_: dict[str, str] | None = None) -> pa.Table:
    """Sample-table columns (``method`` as indices into ``methods``) as an Arrow table.

    ``method``, ``status`` and ``inverse`` are dictionary-encoded strings (pandas reads
    them as categoricals: a few bytes per row instead of a Python string).
    """
    arrays, names = [], []
    for name, v in columns.items():
        if name == "method":
            arr = pa.DictionaryArray.from_arrays(pa.array(v, pa.int8()), pa.array(list(methods), pa.string()))
        elif name in ("status", "inverse"):
            arr = pa.array(list(v), pa.string()).dictionary_encode()
        else:
            arr = pa.array(v)
        arrays.append(arr)
        names.append(name)
    table = pa.Table.from_arrays(arrays, names=names)
    if metadata_:
        table = table.replace_schema_metadata({k.encode(): str(v).encode() for k, v in metadata_.items()})
    return table


def arrow_to_columns(table: pa.Table) -> dict[str, np.ndarray]:
    """Arrow sample table -> dict of numpy arrays (``method``/``status`` as strings)."""
    out = {}
    for name in table.column_names:
        col = table.column(name)
        if pa.types.is_dictionary(col.type):
            out[name] = np.asarray(col.cast(pa.string()).to_numpy(zero_copy_only=False), dtype=object)
        else:
            out[name] = col.to_numpy()
    return out


@dataclass
class RunStore:
    """A run directory (see the module notes). Create it with :meth:`open`."""

    path: Path
    manifest: dict

    # --------------------------------------------------------------- opening
    @classmethod
    def open(cls, path: str | os.PathLike, *, config: dict, config_hash: str, n_chunks: int,
             resume: bool = False, force: bool = False) -> RunStore:
        """Create (or, with ``resume``, reopen) the run directory for this config.

        Raises
        ------
        ValueError
            If the directory already holds a sweep and neither ``resume`` nor
            ``force`` is given, or with ``resume`` its config hash differs.
        NotADirectoryError
            If ``path`` exists and is a file.
        """
        path = Path(path)
        if path.exists() and not path.is_dir():
            raise NotADirectoryError(f"the sweep output {str(path)!r} exists and is not a directory")
        mpath = path / _MANIFEST
        old = cls._read_manifest(mpath) if mpath.exists() else None
        if old is not None and not force:
            old_hash = old.get("config_hash")
            if not resume:
                raise ValueError(
                    f"{str(path)!r} already holds a sweep (config hash {str(old_hash)[:12]}, status "
                    f"{old.get('status')}); pass --resume to continue it, --force to overwrite it, "
                    "or --out to write elsewhere")
            if old_hash != config_hash:
                raise ValueError(
                    f"cannot resume {str(path)!r}: it holds a sweep of config hash {str(old_hash)[:12]} but this "
                    f"config hashes to {config_hash[:12]} (samples, seed, chunk size, uncertainty, design "
                    "or scan differ); rerun with the original config, use --out for a new directory, "
                    "or --force to discard the old results")
        if force and path.exists():
            cls._clear(path)
            old = None
        (path / _CHUNKS).mkdir(parents=True, exist_ok=True)
        store = cls(path, old or {})
        store._remove_temporaries()
        if old is None:
            store.manifest = {
                "format": FORMAT, "config_hash": config_hash, "config": json_safe(config),
                "n_chunks": n_chunks, "versions": package_versions(), "started": now_iso(),
                "finished": None, "status": "running", "runs": [],
            }
        else:
            if old.get("versions") != package_versions():
                store.manifest.setdefault("version_changes", []).append(
                    {"at": now_iso(), "versions": package_versions()})
            store.manifest["status"] = "running"
            store.manifest["finished"] = None
        store.write_manifest()
        return store

    @classmethod
    def read(cls, path: str | os.PathLike) -> RunStore:
        """Open an existing run directory for reading."""
        path = Path(path)
        mpath = path / _MANIFEST
        if not mpath.exists():
            raise FileNotFoundError(f"no sweep manifest in {str(path)!r}", )
        return cls(path, cls._read_manifest(mpath))

    @staticmethod
    def _read_manifest(mpath: Path) -> dict:
        try:
            m = json.loads(mpath.read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f"the sweep manifest {str(mpath)!r} is unreadable ({exc}); "
                             "use --force to start afresh or --out for another directory") from None
        if not isinstance(m, dict) or m.get("format") != FORMAT:
            raise ValueError(f"{str(mpath)!r} is not a pmbc sweep manifest (format {FORMAT!r} expected)")
        return m

    @staticmethod
    def _clear(path: Path) -> None:
        """Remove what a sweep wrote (and nothing else) from ``path``."""
        shutil.rmtree(path / _CHUNKS, ignore_errors=True)
        for name in (_MANIFEST, "summary.json"):
            (path / name).unlink(missing_ok=True)

    def _remove_temporaries(self) -> None:
        for d in (self.path, self.path / _CHUNKS):
            for p in d.glob(f"*{_TMP_MARK}*"):
                p.unlink(missing_ok=True)

    # ----------------------------------------------------------------- files
    @property
    def config_hash(self) -> str:
        return self.manifest["config_hash"]

    def chunk_path(self, chunk: int) -> Path:
        return self.path / _CHUNKS / f"chunk_{chunk:06d}.parquet"

    def write_manifest(self) -> None:
        blob = json.dumps(json_safe(self.manifest), indent=2, allow_nan=False).encode()
        atomic_write(self.path / _MANIFEST, lambda f: f.write(blob))

    def write_json(self, name: str, data: Any) -> Path:
        """Write ``name`` (e.g. ``summary.json``) atomically into the run directory."""
        if Path(name).name != name or name == _MANIFEST:
            raise ValueError(f"{name!r} is not a plain file name for the run directory")
        blob = json.dumps(json_safe(data), indent=2, allow_nan=False).encode()
        target = self.path / name
        atomic_write(target, lambda f: f.write(blob))
        return target

    def write_chunk(self, chunk: int, columns: dict[str, np.ndarray], methods: tuple) -> Path:
        """Write one finished chunk atomically, tagged with the config hash and index."""
        n_rows = len(columns["sample"])
        table = to_arrow(columns, methods, {"pmbc.config_hash": self.config_hash, "pmbc.chunk": chunk,
                                            "pmbc.rows": n_rows})
        target = self.chunk_path(chunk)
        atomic_write(target, lambda f: pq.write_table(table, f, compression="zstd",
                                                       write_page_checksum=True))
        return target

    def chunk_ok(self, chunk: int, expected_rows: int) -> bool:
        """Does the chunk file exist and read back whole, for this config?"""
        p = self.chunk_path(chunk)
        if not p.is_file():
            return False
        try:
            f = pq.ParquetFile(p, page_checksum_verification=True)
            meta = f.schema_arrow.metadata or {}
            if (meta.get(b"pmbc.config_hash", b"").decode() != self.config_hash
                    or meta.get(b"pmbc.chunk", b"").decode() != str(chunk)
                    or f.metadata.num_rows != expected_rows):
                return False
            t = f.read()
            return t.num_rows == expected_rows
        except (OSError, ValueError, pa.ArrowException):
            return False

    def finished_chunks(self, expected_rows: dict[int, int]) -> set[int]:
        """Chunks that exist and verify; a bad file is removed so it will be recomputed."""
        done = set()
        for chunk, rows in expected_rows.items():
            if self.chunk_ok(chunk, rows):
                done.add(chunk)
            else:
                self.chunk_path(chunk).unlink(missing_ok=True)
        return done

    def chunk_files(self) -> list[Path]:
        return [self.chunk_path(i) for i in range(int(self.manifest["n_chunks"]))
                if self.chunk_path(i).is_file()]

    # --------------------------------------------------------------- reading
    def read_arrow(self, columns: Iterable[str] | None = None) -> pa.Table:
        """All finished chunks, in chunk order, as one Arrow table."""
        cols = None if columns is None else list(columns)
        tables = [pq.read_table(p, columns=cols) for p in self.chunk_files()]
        if not tables:
            raise FileNotFoundError(f"the sweep in {str(self.path)!r} has no finished chunks")
        return pa.concat_tables([t.replace_schema_metadata(None) for t in tables])

    def load_table(self, columns: Iterable[str] | None = None):
        """The sample table as a pandas DataFrame (``method``/``status`` categorical)."""
        return self.read_arrow(columns).to_pandas()

    def read_columns(self, columns: Iterable[str]) -> dict[str, np.ndarray]:
        """Some columns as numpy arrays (memory: only these columns)."""
        return arrow_to_columns(self.read_arrow(columns))
