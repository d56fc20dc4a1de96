"""The sweep's result store: a run directory of atomically written Parquet chunks.

Layout of a run directory::

    manifest.json          config, its SHA-256, seed, package versions, times, status
    chunks/chunk_000000.parquet, chunk_000001.parquet, ...   one per finished chunk
    summary.json           written by the front end after the sweep (optional)

Every file goes through :func:`.rundir.atomic_write`, so a sweep killed at
any instant leaves only whole chunks behind: a chunk file either holds all
its rows or does not exist. Leftover temporary files are removed on the next
open, by the lock holder only. One writer per run directory
(:func:`.rundir.run_lock`), no path written or deleted outside it
(:func:`.rundir.inside`); :mod:`.rundir` and :mod:`.sample_table` (Arrow
conversion) are re-exported here.

A chunk counts as finished only if its manifest record (sample range, row
count, SHA-256 of the file) matches the file and the config, and the file
reads back completely: the Parquet footer parses, every page passes its CRC,
the key-value metadata names the same config hash, chunk index and sample
range, and the ``sample`` column holds exactly that range. A chunk on disk
without a record (a lost manifest, or a kill between the chunk and the
manifest update) is adopted when all of this but the hash holds, and its
hash is recorded then. Anything else (missing, truncated, rewritten, from
another config) is recomputed on ``resume``; :meth:`RunStore.check_complete`
refuses to hand out an incomplete or damaged table. This module and
:mod:`.rundir` are the only ones below ``reports`` that write files.
"""

from __future__ import annotations

import concurrent.futures
import hashlib
import io
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pmbc.model import json_safe

from .rundir import (_TMP_MARK, LOCK_NAME, DirectoryLocked, atomic_write, config_changes, file_sha256, holds_lock,
                     inside, now_iso, package_versions, refuse_foreign, remove_inside, run_lock, usable_cores)
from .sample_table import DICTIONARY_COLUMNS, arrow_to_columns, to_arrow

__all__ = ["FORMAT", "LOCK_NAME", "RunStore", "DirectoryLocked", "IncompleteRun", "run_lock", "holds_lock",
           "inside", "remove_inside", "package_versions", "now_iso", "to_arrow", "arrow_to_columns",
           "atomic_write", "file_sha256", "encode_chunk"]

FORMAT = "pmbc-sweep/1"
_MANIFEST = "manifest.json"
_CHUNKS = "chunks"


class IncompleteRun(ValueError):
    """A run directory whose chunks are missing or do not match the manifest."""


def encode_chunk(chunk: int, columns: dict[str, np.ndarray], methods: tuple, config_hash: str) -> tuple[bytes, dict]:
    """One chunk's Parquet bytes, tagged with the config hash, index and sample range, and their record.

    Pure (no file touched), so that sweep workers encode their own chunks
    and the main process only writes bytes (:meth:`RunStore.write_chunk_blob`).

    Parameters
    ----------
    chunk : int
        The chunk's index.
    columns : dict of str to ndarray
        Its sample-table columns (``method`` as indices into ``methods``).
    methods : tuple of str
        The method names.
    config_hash : str
        The run's configuration hash.

    Returns
    -------
    (blob, meta)
        The file's bytes and ``start``, ``stop``, ``rows``, ``sha256``.
    """
    n_rows = len(columns["sample"])
    sample = np.asarray(columns["sample"])
    start, stop = (int(sample.min()), int(sample.max()) + 1) if n_rows else (0, 0)
    table = to_arrow(columns, methods, {"pmbc.config_hash": config_hash, "pmbc.chunk": chunk,
                                        "pmbc.rows": n_rows, "pmbc.start": start, "pmbc.stop": stop})
    buf = io.BytesIO()
    # dictionary pages only for the string columns: on the float figures Parquet's dictionary attempt
    # only costs (measured on a default chunk: 13.5 -> 6.6 ms per encode, 1.11 -> 0.83 MB per file).
    # LZ4, not zstd: the tracking figures are noise-like floats that no codec shrinks much (zstd 77 kB,
    # LZ4 82 kB of 82 kB raw per column), and the summary reads every figure column of every file
    # in its passes; on a default chunk zstd -> LZ4 took the encode from 6.0 to 4.3 ms and the read
    # of one figure column from 0.36 to 0.18 ms, and a 1e6-sample summary from 11.4 to 8.2 s of CPU,
    # for 25 % more disk (835 -> 1046 kB a file). Readers take either, so older runs read and resume.
    pq.write_table(table, buf, compression="lz4", write_page_checksum=True, use_dictionary=list(DICTIONARY_COLUMNS))
    blob = buf.getvalue()
    return blob, {"start": start, "stop": stop, "rows": n_rows, "sha256": hashlib.sha256(blob).hexdigest()}


def _digests(paths: list[Path]) -> dict[Path, str | None]:
    """SHA-256 of each regular file of ``paths`` (None for a missing file or a link), in threads.

    The end of a sweep checks every file it wrote (0.5 s at 10^6 samples on
    one core, both cores otherwise idle then); reading and hashing release
    the GIL, so one thread per usable core takes a share of it.
    """
    def one(p: Path) -> str | None:
        return file_sha256(p) if p.is_file() and not p.is_symlink() else None

    with concurrent.futures.ThreadPoolExecutor(max_workers=usable_cores(), thread_name_prefix="pmbc-verify") as pool:
        return dict(zip(paths, pool.map(one, paths)))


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

        The caller must hold :func:`run_lock` on ``path``. With ``resume``
        an unreadable or lost manifest is rebuilt (its chunks are then
        verified against their embedded metadata by :meth:`finished_chunks`).

        Parameters
        ----------
        path : str or os.PathLike
            The run directory (created if missing).
        config : dict
            The sweep's config, stored JSON-safe in the manifest.
        config_hash : str
            SHA-256 (hex) of the config; a resumed directory must hold the same.
        n_chunks : int
            Number of chunks the config implies.
        resume, force : bool
            Reopen a directory that holds a sweep of the same config; or
            discard what a sweep wrote there and start afresh.

        Returns
        -------
        RunStore
            With its manifest written (status ``running``).

        Raises
        ------
        ValueError
            If the directory already holds a sweep and neither ``resume`` nor
            ``force`` is given, or with ``resume`` its config hash differs,
            or both are given, or it holds other files and no manifest (with
            ``resume``, a damaged or lost manifest is rebuilt instead).
        NotADirectoryError
            If ``path`` exists and is a file.
        RuntimeError
            If this process does not hold the directory's lock.
        """
        path = Path(path)
        if resume and force:
            raise ValueError("--resume and --force contradict each other (keep or discard the old results?); "
                             "give one of them")
        if path.exists() and not path.is_dir():
            raise NotADirectoryError(f"the sweep output {str(path)!r} exists and is not a directory")
        if not holds_lock(path):
            raise RuntimeError(f"RunStore.open({str(path)!r}) needs run_lock on the directory")
        mpath = path / _MANIFEST
        old = None
        if mpath.exists() and not force:
            try:
                old = cls._read_manifest(mpath)
            except ValueError:
                if not resume:
                    raise
                old = None  # rebuilt below from the chunks that verify
        if old is not None and not force:
            old_hash = old.get("config_hash")
            if not resume:
                raise ValueError(
                    f"{str(path)!r} already holds a sweep (config hash {str(old_hash)[:12]}, status "
                    f"{old.get('status')}); pass --resume to continue it, --force to overwrite it, "
                    "or --out to write elsewhere")
            if old_hash != config_hash:
                what = config_changes(old.get("config"), json_safe(config)) or "the same keys, another hash"
                raise ValueError(
                    f"cannot resume {str(path)!r}: it holds a sweep of another config ({what}); rerun with the "
                    "original config, use --out for a new directory, or --force to discard the old results")
        if old is None and not force and not (resume and (mpath.exists() or (path / _CHUNKS).is_dir())):
            refuse_foreign(path, "sweep", _MANIFEST, empty_dirs=(_CHUNKS,))
        if force and path.exists():
            cls._clear(path)
            old = None
        inside(path, path / _CHUNKS).mkdir(parents=True, exist_ok=True)
        store = cls(path, old or {})
        store._remove_temporaries()
        if old is None:
            store.manifest = {
                "format": FORMAT, "config_hash": config_hash, "config": json_safe(config),
                "n_chunks": n_chunks, "versions": package_versions(), "started": now_iso(),
                "finished": None, "status": "running", "runs": [], "chunks": {},
            }
        else:
            if old.get("versions") != package_versions():
                store.manifest.setdefault("version_changes", []).append(
                    {"at": now_iso(), "versions": package_versions()})
            store.manifest["n_chunks"] = n_chunks  # from the config, never from an edited file
            store.manifest["status"] = "running"
            store.manifest["finished"] = None
            if not isinstance(store.manifest.get("chunks"), dict):
                store.manifest["chunks"] = {}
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
                             "use --resume to rebuild it from the finished chunks, or --out for another "
                             "directory") from None
        if not isinstance(m, dict) or m.get("format") != FORMAT:
            raise ValueError(f"{str(mpath)!r} is not a pmbc sweep manifest (format {FORMAT!r} expected)")
        return m

    @staticmethod
    def _clear(path: Path) -> None:
        """Remove what a sweep wrote (and nothing else) from ``path`` (the lock holder only)."""
        chunks = path / _CHUNKS
        if chunks.is_symlink():  # the link goes, never what it points to
            remove_inside(path, chunks)
        elif inside(path, chunks).is_dir():
            for p in chunks.iterdir():
                if p.name.startswith("chunk_") and ".parquet" in p.name:
                    remove_inside(path, p)
        for name in (_MANIFEST, "summary.json"):
            remove_inside(path, path / name)

    def _remove_temporaries(self) -> None:
        if not holds_lock(self.path):
            raise RuntimeError("only the lock holder may remove temporary files")
        for d in (self.path, self.path / _CHUNKS):
            for p in d.glob(f"*{_TMP_MARK}*"):
                remove_inside(self.path, p)

    # ----------------------------------------------------------------- files
    @property
    def config_hash(self) -> str:
        """SHA-256 (hex) of the config this run directory belongs to."""
        return self.manifest["config_hash"]

    def chunk_path(self, chunk: int) -> Path:
        """Path of chunk ``chunk``'s Parquet file (whether or not it exists)."""
        return self.path / _CHUNKS / f"chunk_{chunk:06d}.parquet"

    def write_manifest(self) -> None:
        """Write the manifest atomically (NaN as null, inf as "inf")."""
        blob = json.dumps(json_safe(self.manifest), indent=2, allow_nan=False).encode()
        atomic_write(self.path / _MANIFEST, lambda f: f.write(blob), root=self.path)

    def write_json(self, name: str, data: Any) -> Path:
        """Write ``name`` (e.g. ``summary.json``) atomically into the run directory."""
        if Path(name).name != name or name in (_MANIFEST, LOCK_NAME, "", ".", ".."):
            raise ValueError(f"{name!r} is not a plain file name for the run directory")
        blob = json.dumps(json_safe(data), indent=2, allow_nan=False).encode()
        target = self.path / name
        atomic_write(target, lambda f: f.write(blob), root=self.path)
        return target

    def write_chunk(self, chunk: int, columns: dict[str, np.ndarray], methods: tuple) -> Path:
        """Write one finished chunk atomically, tagged with the config hash, index and sample range,
        and record its range, rows and SHA-256 in the manifest.

        Parameters
        ----------
        chunk : int
            The chunk's index.
        columns : dict of str to ndarray
            Its sample-table columns (``method`` as indices into ``methods``).
        methods : tuple of str
            The method names.

        Returns
        -------
        Path
            The chunk file written.
        """
        blob, meta = encode_chunk(chunk, columns, methods, self.config_hash)
        return self.write_chunk_blob(chunk, blob, meta)

    def write_chunk_blob(self, chunk: int, blob: bytes, meta: dict, *, manifest: bool = True) -> Path:
        """Write a chunk already encoded by :func:`encode_chunk` (in a sweep worker) and record it.

        Parameters
        ----------
        chunk : int
            The chunk's index.
        blob : bytes
            The Parquet file's bytes.
        meta : dict
            ``start``, ``stop``, ``rows`` and ``sha256`` of ``blob``, as :func:`encode_chunk` gives.
        manifest : bool
            Rewrite the manifest now (default). A sweep passes False between
            its periodic manifest writes: rewriting and syncing a manifest
            that lists every chunk after each one is quadratic in the chunk
            count. A chunk on disk that the manifest does not list yet is
            still found by a resume, verified from its embedded metadata
            (:meth:`finished_chunks`).

        Returns
        -------
        Path
            The chunk file written.
        """
        if hashlib.sha256(blob).hexdigest() != meta["sha256"]:
            raise ValueError(f"chunk {chunk}: the bytes do not match their recorded SHA-256")
        target = self.chunk_path(chunk)
        atomic_write(target, lambda f: f.write(blob), root=self.path)
        self.manifest.setdefault("chunks", {})[str(chunk)] = {k: meta[k] for k in ("start", "stop", "rows", "sha256")}
        if manifest:
            self.write_manifest()
        return target

    @staticmethod
    def _expected(spec) -> tuple[int, int | None, int | None]:
        """``rows`` or ``(start, stop, rows)`` -> (rows, start, stop)."""
        if isinstance(spec, (tuple, list)):
            start, stop, rows = (int(v) for v in spec)
            return rows, start, stop
        return int(spec), None, None

    def chunk_problem(self, chunk: int, expected) -> str | None:
        """Why the chunk does not count as finished (None if it does).

        ``expected`` is its row count or ``(start, stop, rows)``: the sample
        range ``[start, stop)`` and the row count the config implies.
        """
        rows, start, stop = self._expected(expected)
        p = self.chunk_path(chunk)
        if not p.is_file() or p.is_symlink():
            return "missing"
        record = (self.manifest.get("chunks") or {}).get(str(chunk))
        if record is not None:
            if record.get("rows") != rows or (start is not None and (record.get("start"), record.get("stop"))
                                              != (start, stop)):
                return "its manifest record does not match the config"
            if file_sha256(p) != record.get("sha256"):
                return "its content differs from the SHA-256 in the manifest"
        try:
            f = pq.ParquetFile(p, page_checksum_verification=True)
            meta = f.schema_arrow.metadata or {}
            if meta.get(b"pmbc.config_hash", b"").decode() != self.config_hash:
                return "it belongs to another config"
            if meta.get(b"pmbc.chunk", b"").decode() != str(chunk):
                return "its embedded chunk index differs"
            if f.metadata.num_rows != rows:
                return f"it holds {f.metadata.num_rows} rows, {rows} expected"
            if start is not None and (meta.get(b"pmbc.start", b"").decode(), meta.get(b"pmbc.stop", b"").decode()) \
                    != (str(start), str(stop)):
                return "its embedded sample range differs"
            t = f.read()
            if t.num_rows != rows:
                return f"it reads back {t.num_rows} rows, {rows} expected"
            if start is not None:
                s = t.column("sample").to_numpy()
                n_per = rows // max(stop - start, 1)
                if (s.size != (stop - start) * n_per
                        or not np.array_equal(np.sort(s), np.repeat(np.arange(start, stop), n_per))):
                    return f"its samples are not exactly {start}..{stop - 1}"
        except (OSError, ValueError, KeyError, pa.ArrowException):
            return "it does not read back whole"
        return None

    def chunk_ok(self, chunk: int, expected) -> bool:
        """Does the chunk file exist, match its manifest record and read back whole, for this config?"""
        return self.chunk_problem(chunk, expected) is None

    def finished_chunks(self, expected: dict) -> set[int]:
        """Chunks that exist and verify; a bad file is removed so it will be recomputed.

        ``expected`` maps chunk -> rows or ``(start, stop, rows)``. A verified
        chunk without a manifest record (lost manifest) is recorded now.
        """
        done = set()
        records = self.manifest.setdefault("chunks", {})
        for chunk, spec in expected.items():
            if self.chunk_ok(chunk, spec):
                done.add(chunk)
                if str(chunk) not in records:
                    rows, start, stop = self._expected(spec)
                    records[str(chunk)] = {"start": start, "stop": stop, "rows": rows,
                                           "sha256": file_sha256(self.chunk_path(chunk))}
            else:
                records.pop(str(chunk), None)
                remove_inside(self.path, self.chunk_path(chunk))
        self.write_manifest()
        return done

    def expected_chunks(self) -> dict[int, tuple[int, int, int]]:
        """chunk -> (start, stop, rows) implied by the manifest's sample count, chunk size and methods."""
        m = self.manifest
        try:
            samples, size, n_methods = int(m["samples"]), int(m["chunk_size"]), len(m["methods"])
            cfg = m["config"]["sweep"]
        except (KeyError, TypeError, ValueError):
            raise IncompleteRun(f"the sweep manifest in {str(self.path)!r} lacks samples, chunk_size or "
                                "methods; run the sweep again with --resume") from None
        if samples < 1 or size < 1 or cfg.get("samples") != samples or cfg.get("chunk_size") != size:
            raise IncompleteRun(f"the sweep manifest in {str(self.path)!r} contradicts its own config "
                                "(samples or chunk_size edited); run the sweep again with --resume")
        n = math.ceil(samples / size)
        return {c: (c * size, min((c + 1) * size, samples), (min((c + 1) * size, samples) - c * size) * n_methods)
                for c in range(n)}

    def check_complete(self, written: Iterable[int] = ()) -> None:
        """Verify every chunk against the manifest (range, rows, SHA-256, config hash).

        Chunks in ``written`` were encoded and written by this process in
        this run (:meth:`write_chunk_blob` checked their bytes against their
        SHA-256 before writing): their file's SHA-256 is checked against the
        record, without decoding the Parquet file again. Every other chunk
        is decoded and checked whole (:meth:`chunk_problem`).

        Raises
        ------
        IncompleteRun
            Naming the first bad chunks and telling to run ``--resume``.
        """
        expected = self.expected_chunks()
        if self.manifest.get("n_chunks") != len(expected):
            raise IncompleteRun(f"the sweep in {str(self.path)!r} has n_chunks = {self.manifest.get('n_chunks')} "
                                f"in its manifest but its config needs {len(expected)} chunks; "
                                "run it again with --resume")
        records = self.manifest.get("chunks") or {}
        written = set(written)
        digests = _digests([self.chunk_path(c) for c in expected if c in written and str(c) in records])
        bad = {}
        for c, spec in expected.items():
            if str(c) not in records:
                why = "it has no manifest record"
            elif c in written:
                rows, start, stop = self._expected(spec)
                rec = records[str(c)]
                if rec.get("rows") != rows or (start is not None and (rec.get("start"), rec.get("stop"))
                                               != (start, stop)):
                    why = "its manifest record does not match the config"
                elif (digest := digests[self.chunk_path(c)]) is None or digest != rec.get("sha256"):
                    why = "its file differs from the bytes written"
                else:
                    why = None
            else:
                why = self.chunk_problem(c, spec)
            if why:
                bad[c] = why
        if bad:
            first = ", ".join(f"chunk {c} ({why})" for c, why in list(bad.items())[:3])
            raise IncompleteRun(f"the sweep in {str(self.path)!r} is incomplete or damaged: {len(bad)} of "
                                f"{len(expected)} chunks fail verification, e.g. {first}; run it again with "
                                "--resume to recompute exactly those")

    def chunk_files(self) -> list[Path]:
        """Paths of the chunk files that exist, in chunk order (not verified; see :meth:`check_complete`)."""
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
