"""The sweep engine: fixed-size chunks, computed in any order on any backend, identically.

Chunk ``i`` holds samples ``[i * chunk_size, (i + 1) * chunk_size)`` and draws
them with the generator ``SeedSequence(seed).spawn(n_chunks)[i]``; nothing
else enters its numbers. So the sample table is bit-identical whatever
``n_jobs``, the order in which chunks complete, and the backend:

``loky`` (default)
    this process and ``n_jobs - 1`` workers of joblib's process pool on this
    machine, taking chunks from one queue (:mod:`robustness.pool`: the
    caller computes while the workers start); ``n_jobs=1`` runs in this
    process alone.
``dask``
    joblib's Dask backend (``joblib.parallel_config(backend="dask")``) on a
    ``dask.distributed`` scheduler at ``scheduler`` (e.g.
    ``"tcp://10.0.0.5:8786"``), or on a local cluster of ``n_jobs`` worker
    processes started (and stopped) here.

Workers receive plain frozen dataclasses (:class:`~robustness.config.SweepConfig`,
:class:`~robustness.uncertainty.Uncertainty` or explicit
:class:`~robustness.uncertainty.Perturbations`) and a chunk index, and return
numpy arrays; only this process writes files (through
:class:`~robustness.store.RunStore`), so remote workers need no shared disk.
"""

from __future__ import annotations

import contextlib
import functools
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np
from threadpoolctl import ThreadpoolController
import pyarrow as pa

from pmbc.model._checks import check_choice, check_int

from .config import SweepConfig, config_hash
from .evaluate import Evaluator, evaluate
from .pool import shared_results, warm_workers
from .rundir import usable_cores
from .store import RunStore, arrow_to_columns, encode_chunk, now_iso, run_lock, to_arrow
from .uncertainty import DEFAULT_UNCERTAINTY, Perturbations, Uncertainty, chunk_bounds
from .writer import ChunkWriter

__all__ = ["BACKENDS", "MAX_JOBS", "ChunkResult", "SweepRun", "compute_chunk", "run_sweep", "source_dict",
           "resolve_jobs", "usable_cores"]

BACKENDS = ("loky", "dask")
#: Longest time between two manifest writes of a running sweep (chunks written
#: since the last one are found by a resume from their embedded metadata).
MANIFEST_SECONDS = 1.0
#: Hard upper limit of ``n_jobs`` (above it is a typo, not a machine).
MAX_JOBS = 1024


def resolve_jobs(n_jobs: int, *, remote: bool = False) -> int:
    """One meaning of ``--jobs`` everywhere: ``-1`` = all usable cores, ``N >= 1`` = N workers.

    ``0`` and values below ``-1`` are errors, as is anything above
    :data:`MAX_JOBS`; more workers than usable cores are capped with a
    warning (unless ``remote``: the workers of a Dask scheduler elsewhere).
    """
    check_int("n_jobs", n_jobs, lo=-1, hi=MAX_JOBS)
    if n_jobs == 0:
        raise ValueError("n_jobs = 0 is not allowed; use 1 (this process), N workers or -1 (all cores)")
    cores = usable_cores()
    if n_jobs == -1:
        return cores
    if n_jobs > cores and not remote:
        warnings.warn(f"n_jobs = {n_jobs} exceeds the {cores} usable cores; using {cores}", stacklevel=2)
        return cores
    return n_jobs


@dataclass(frozen=True)
class ChunkResult:
    """What a worker returns: the chunk's columns (``method`` as indices) and its cost.

    A worker that writes into a run directory returns the chunk already
    encoded (``blob``, ``meta`` of :func:`robustness.store.encode_chunk`) and
    no columns: the main process then only writes bytes, and the pickled
    result is the compressed file, not the raw arrays.
    """

    chunk: int
    columns: dict | None
    seconds: float
    blob: bytes | None = None
    meta: dict | None = None
    samples: int | None = None

    @property
    def n_samples(self) -> int:
        """Number of distinct tube samples in the chunk (each has one row per method)."""
        if self.samples is not None:
            return self.samples
        return int(np.unique(self.columns["sample"]).size)


def _chunk_perturbations(config: SweepConfig, source, chunk: int) -> Perturbations:
    if isinstance(source, Perturbations):
        start, stop = chunk_bounds(chunk, len(source), config.chunk_size)
        return source.take(slice(start, stop))
    return source.sample_chunk(chunk, config.samples, config.chunk_size, config.seed, config.sampler)


#: ``(len(sys.modules), controller)`` of :func:`_blas`.
_BLAS: tuple[int, ThreadpoolController] | None = None


def _blas() -> ThreadpoolController:
    """This process's BLAS libraries (:func:`compute_chunk` limits their threads per chunk).

    ``threadpool_limits`` scans every loaded library on each call: 1.7 ms in a
    sweep process (with pyarrow, numba and llvmlite loaded), about 1.6 % of a
    default chunk, against 0.01 ms for ``limit`` on a kept controller. The
    controller is found again whenever modules were imported since it was
    (a library is loaded by an import: numba's first kernel imports
    ``scipy.linalg`` and its OpenBLAS), so a library loaded during one chunk
    is limited from the next one on, as a scan at each chunk's start had it.
    """
    global _BLAS
    n = len(sys.modules)
    if _BLAS is None or _BLAS[0] != n:
        _BLAS = (n, ThreadpoolController())
    return _BLAS[1]


def compute_chunk(config: SweepConfig, source: Uncertainty | Perturbations, chunk: int,
                  encode_hash: str | None = None) -> ChunkResult:
    """Evaluate one chunk (the unit of work sent to a worker).

    BLAS runs single-threaded here: the matrices are tiny (companion matrices,
    a few harmonics), so BLAS threads only spin, and the parallelism is over
    chunks (measured: 2.5x less CPU per sample for the tracking figures).

    Parameters
    ----------
    config : SweepConfig
        What to evaluate: design, scan, methods, sample count, chunk size,
        seed and sampler.
    source : Uncertainty or Perturbations
        Where the samples come from: drawn for this chunk from the
        distribution (seeded per chunk), or the chunk's slice of explicit
        perturbations.
    chunk : int
        Index of the chunk, ``0 <= chunk < config.n_chunks``.
    encode_hash : str, optional
        The run directory's config hash: encode the chunk as its Parquet file
        here, in the worker (:func:`robustness.store.encode_chunk`), and
        return the bytes instead of the columns.

    Returns
    -------
    ChunkResult
        The chunk's sample-table columns (or its encoded file) and the
        seconds it took.
    """
    t0 = time.perf_counter()
    with _blas().limit(limits=1, user_api="blas"):
        cols = evaluate(Evaluator(config), _chunk_perturbations(config, source, chunk))
    if encode_hash is None:
        return ChunkResult(chunk, cols, time.perf_counter() - t0)
    blob, meta = encode_chunk(chunk, cols, config.methods, encode_hash)
    return ChunkResult(chunk, None, time.perf_counter() - t0, blob=blob, meta=meta,
                       samples=int(np.unique(cols["sample"]).size))


def source_dict(source: Uncertainty | Perturbations) -> dict:
    """The sample source as hashed into the manifest."""
    if isinstance(source, Perturbations):
        return {"explicit": {"samples": len(source), "sha256": source.digest()}}
    return {"uncertainty": source.to_dict()}


@dataclass
class SweepRun:
    """The outcome of :func:`run_sweep`.

    Attributes
    ----------
    config, source : what was swept.
    store : RunStore or None (in-memory run).
    computed, skipped : chunk indices computed now / found finished on disk.
    seconds : wall time of this call.
    nominal_stable : whether the design stabilises the nominal tube.
    """

    config: SweepConfig
    source: Any
    store: RunStore | None
    computed: list = field(default_factory=list)
    skipped: list = field(default_factory=list)
    seconds: float = 0.0
    nominal_stable: bool = True
    _memory: dict = field(default_factory=dict, repr=False)

    @property
    def complete(self) -> bool:
        """Every chunk of the config is finished (computed now or found on disk)."""
        done = set(self.computed) | set(self.skipped)
        return done == set(range(self.config.n_chunks))

    @property
    def samples_per_second(self) -> float:
        """Samples of the chunks computed in this call per second of wall time (NaN for zero time)."""
        n = sum(_chunk_len(self.config, c) for c in self.computed)
        return n / self.seconds if self.seconds > 0 else float("nan")

    def run_info(self, backend: str, n_jobs: int) -> dict:
        """How this call ran (for summary.json and reports): directory, speed, chunks, backend."""
        return {
            "directory": str(self.store.path) if self.store is not None else None,
            "config_hash": self.store.config_hash if self.store is not None else None,
            "seconds": self.seconds, "samples_per_second": self.samples_per_second,
            "computed_chunks": len(self.computed), "skipped_chunks": len(self.skipped),
            "complete": self.complete, "backend": backend, "n_jobs": n_jobs,
        }

    def arrow(self, columns: Iterable[str] | None = None):
        """The sample table (finished chunks in chunk order) as an Arrow table."""
        if self.store is not None:
            return self.store.read_arrow(columns)
        if not self._memory:
            raise ValueError("this sweep has no finished chunks")
        tables = [to_arrow(self._memory[c], self.config.methods) for c in sorted(self._memory)]
        t = pa.concat_tables(tables)
        return t if columns is None else t.select(list(columns))

    def table(self, columns: Iterable[str] | None = None):
        """The sample table as a pandas DataFrame (``method``/``status`` categorical)."""
        return self.arrow(columns).to_pandas()

    def columns(self, columns: Iterable[str]) -> dict:
        """Some columns as numpy arrays (``method``/``status`` as strings)."""
        return arrow_to_columns(self.arrow(columns))

    # i10: pandas-native results without repeating the run's inputs
    def to_frame(self, columns: Iterable[str] | None = None):
        """The sample table as a pandas DataFrame (:meth:`table`: floats with inf/NaN, categorical method/status)."""
        return self.table(columns)

    def summary(self, *, worst_case: bool | None = None, n_bins: int = 10) -> dict:
        """:func:`robustness.summarise_run` of this run with its own config and source (JSON-safe dict).

        Tables of it: :func:`robustness.summary_frame`, :func:`robustness.stability_frame`.
        """
        from .summary import summarise_run  # on first use: a worker computing chunks never needs it

        return summarise_run(self, self.config, self.source, worst_case=worst_case, n_bins=n_bins)


def _chunk_len(config: SweepConfig, chunk: int) -> int:
    start, stop = chunk_bounds(chunk, config.samples, config.chunk_size)
    return stop - start


@contextlib.contextmanager
def _dask_client(scheduler: str | None, n_jobs: int):
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as exc:  # pragma: no cover - dask[distributed] is a dependency
        raise ValueError(f"the dask backend needs dask.distributed ({exc})") from None
    cluster = None
    if scheduler:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise ValueError(f"cannot reach the Dask scheduler at {scheduler!r}: {exc}") from None
    else:
        import dask

        # i10: spawned nannies re-import the user's script, so one without an
        # ``if __name__ == "__main__":`` guard failed ("Nanny failed to start");
        # forked ones do not. Fork only on Linux (unsafe on macOS, absent on Windows).
        method = "fork" if sys.platform.startswith("linux") else \
            dask.config.get("distributed.worker.multiprocessing-method")
        with dask.config.set({"distributed.worker.multiprocessing-method": method}):
            cluster = LocalCluster(n_workers=max(n_jobs, 1), threads_per_worker=1, processes=True,
                                   dashboard_address=None, host="127.0.0.1")
        client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:  # ours to stop; a user's scheduler keeps running
            cluster.close()


def _results(config, source, todo: list[int], n_jobs: int, backend: str, scheduler: str | None,
             encode_hash: str | None = None):
    """Yield ChunkResults as they complete (any order); encoded in the workers if ``encode_hash``."""
    if backend == "loky" and n_jobs == 1:
        for c in todo:
            yield compute_chunk(config, source, c, encode_hash)
        return
    if backend == "loky":  # this process is one of the n_jobs streams (robustness.pool)
        yield from shared_results(todo, n_jobs, functools.partial(compute_chunk, config, source,
                                                                  encode_hash=encode_hash))
        return
    from joblib import Parallel, delayed, parallel_config

    tasks = (delayed(compute_chunk)(config, source, c, encode_hash) for c in todo)
    with _dask_client(scheduler, n_jobs), parallel_config(backend="dask"):
        yield from Parallel(return_as="generator_unordered")(tasks)


def _in_notebook() -> bool:
    """Running in a Jupyter kernel (stderr is not a TTY there, yet tqdm.auto draws a widget)."""
    ipython = sys.modules.get("IPython")
    shell = ipython.get_ipython() if ipython is not None and hasattr(ipython, "get_ipython") else None
    return shell is not None and "IPKernelApp" in getattr(shell, "config", {})


def _progress(total: int, initial: int, enabled: bool | None):
    from tqdm.auto import tqdm

    if enabled is None:
        enabled = sys.stderr.isatty() or _in_notebook()
    return tqdm(total=total, initial=initial, unit="sample", unit_scale=True, desc="sweep",
                file=sys.stderr, disable=not enabled, smoothing=0.1, dynamic_ncols=True)


def run_sweep(config: SweepConfig, source: Uncertainty | Perturbations = DEFAULT_UNCERTAINTY,
              out: str | Path | None = None, *, n_jobs: int = 1, backend: str = "loky",
              scheduler: str | None = None, resume: bool = False, force: bool = False,
              progress: bool | None = None, chunks: Iterable[int] | None = None,
              on_chunk: Callable[[ChunkResult], None] | None = None) -> SweepRun:
    """Run (or resume) a Monte-Carlo sweep.

    Parameters
    ----------
    config : SweepConfig
        What to sweep. With explicit ``Perturbations`` its ``samples`` is
        replaced by their number.
    source : Uncertainty or Perturbations
        Distributions to sample, or the explicit perturbed tubes.
    out : path or None
        Run directory (manifest and Parquet chunks); None keeps the table in
        memory (nothing is written).
    n_jobs : int
        Worker processes (loky) or local Dask workers; ``-1``: all usable
        cores (:func:`resolve_jobs`: capped at the usable cores with a
        warning, never more than the chunks to compute).
    backend : {"loky", "dask"}
        ``"dask"`` without ``scheduler`` starts a local cluster of
        ``n_jobs`` worker processes; on Linux they are forked, so a script
        needs no ``if __name__ == "__main__":`` guard (elsewhere they are
        spawned and re-import the script: guard it, or pass ``scheduler``).
    scheduler : str, optional
        Address of a running ``dask.distributed`` scheduler (implies dask).
    resume : bool
        Reuse the finished chunks of ``out`` (verified against the manifest's
        SHA-256, range and row count); recompute exactly the missing or
        damaged ones; rebuild a lost manifest from the chunks that verify.
        Refuses a directory of a different config.
    force : bool
        Discard whatever sweep ``out`` holds (not together with ``resume``).

    The run holds the directory's lock (:func:`~robustness.store.run_lock`)
    throughout; a second run on it raises ``DirectoryLocked``.
    progress : bool or None
        tqdm bar on stderr (samples/s and ETA); None: only on a terminal or
        in a Jupyter notebook (a widget), never in a non-interactive log.
    chunks : iterable of int, optional
        Compute only these chunks, in this order (default: all, ascending).
    on_chunk : callable, optional
        Called in this process with each ChunkResult after it is stored.

    Returns
    -------
    SweepRun
    """
    if not isinstance(config, SweepConfig):
        raise ValueError(f"config must be a SweepConfig, got {type(config).__name__}")
    if isinstance(source, Perturbations):
        config = config.with_overrides(samples=len(source))
    elif not isinstance(source, Uncertainty):
        raise ValueError(f"source must be an Uncertainty or Perturbations, got {type(source).__name__}")
    check_choice("backend", backend, BACKENDS)
    if scheduler:
        backend = "dask"
    n_jobs = resolve_jobs(n_jobs, remote=bool(scheduler))
    if resume and force:
        raise ValueError("resume and force contradict each other (keep or discard the old results?); "
                         "give one of them")
    if out is not None and not str(out).strip():
        raise ValueError("the output directory is empty; give a directory such as out/sweep")
    n_chunks = config.n_chunks
    order = list(range(n_chunks)) if chunks is None else [int(c) for c in chunks]
    for c in order:
        chunk_bounds(c, config.samples, config.chunk_size)  # validates the index
    if len(set(order)) != len(order):
        raise ValueError("chunks lists a chunk twice")
    t0 = time.perf_counter()
    if backend == "loky" and n_jobs >= 2 and len(order) >= 2:
        # the workers start (interpreter, imports, compiled kernels: 1.5-4 s) while this
        # process loads its own kernels below, instead of after it
        warm_workers(n_jobs)
    src = source_dict(source)
    chash = config_hash(config, src)
    ev = Evaluator(config)  # validates the design once, before any chunk is computed
    with contextlib.ExitStack() as held:
        if out is not None:
            held.enter_context(run_lock(out))
        return _run(config, source, out, n_jobs, backend, scheduler, resume, force, progress, order, on_chunk,
                    t0, src, chash, ev)


def _run(config, source, out, n_jobs, backend, scheduler, resume, force, progress, order, on_chunk,
         t0, src, chash, ev) -> SweepRun:
    n_chunks = config.n_chunks
    n_methods = len(config.methods)
    store = None
    skipped: list[int] = []
    if out is not None:
        store = RunStore.open(out, config={"sweep": config.to_dict(), "source": src}, config_hash=chash,
                              n_chunks=n_chunks, resume=resume, force=force)
        store.manifest.update(seed=config.seed, samples=config.samples, chunk_size=config.chunk_size,
                              methods=list(config.methods), nominal_stable=ev.nominal_stable)
        expected = {c: (*chunk_bounds(c, config.samples, config.chunk_size), _chunk_len(config, c) * n_methods)
                    for c in order}
        done = store.finished_chunks(expected) if resume else set()
        skipped = [c for c in order if c in done]
    todo = [c for c in order if c not in set(skipped)]
    n_jobs = max(1, min(n_jobs, len(todo))) if not scheduler else n_jobs
    run = SweepRun(config, source, store, skipped=skipped, nominal_stable=ev.nominal_stable)
    record = {"started": now_iso(), "finished": None, "backend": backend, "n_jobs": n_jobs,
              "scheduler": scheduler, "computed": 0, "skipped": len(skipped), "status": "running"}
    if store is not None:
        store.manifest["runs"].append(record)
        store.write_manifest()
    bar = _progress(sum(_chunk_len(config, c) for c in order),
                    sum(_chunk_len(config, c) for c in skipped), progress)
    status = "failed"
    # chunk files are written in a thread while this one computes; the manifest at most every
    # MANIFEST_SECONDS there (and at the end, below)
    writer = ChunkWriter(store, MANIFEST_SECONDS) if store is not None else None
    try:
        encode_hash = None if store is None else store.config_hash
        for res in _results(config, source, todo, n_jobs, backend, scheduler, encode_hash):
            if writer is not None:
                writer.put(res)
            else:
                run._memory[res.chunk] = res.columns
                run.computed.append(res.chunk)
            bar.update(_chunk_len(config, res.chunk))
            if on_chunk is not None:
                on_chunk(res)
        if writer is not None:
            writer.close()  # every chunk on disk (or its write error raised) before the check
            run.computed[:] = writer.written
        if run.complete and store is not None:
            store.check_complete(run.computed)  # status last: complete only once every chunk verifies
        status = "complete" if run.complete else "partial"
    except KeyboardInterrupt:
        status = "interrupted"
        raise
    finally:
        if writer is not None:  # what was computed is written, also on an interrupt or an error
            writer.close(raise_error=False)
            run.computed[:] = writer.written
        bar.close()
        run.seconds = time.perf_counter() - t0
        if store is not None:
            record.update(finished=now_iso(), computed=len(run.computed), status=status,
                          seconds=round(run.seconds, 3))
            store.manifest["status"] = status
            if status == "complete":
                store.manifest["finished"] = record["finished"]
            store.write_manifest()
    return run
