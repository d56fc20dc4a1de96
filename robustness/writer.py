"""Chunk files written by one thread beside the computing caller.

Every chunk file is written atomically (temporary file, ``fsync``, rename,
directory ``fsync``: :func:`robustness.rundir.atomic_write`), which costs
about 8 ms of waiting on the disk per chunk here. The caller of a sweep is
also one of its computing streams (:mod:`robustness.pool`), so it would
stand idle through those waits, 4 s of a 10^6-sample sweep. A
:class:`ChunkWriter` thread does the writes (and the periodic manifest
rewrites) while the caller computes: ``fsync`` releases the GIL.

Nothing is lost or reordered: results are written in the order they were
handed over, through a queue of at most ``depth`` of them (bounded memory);
:meth:`ChunkWriter.close` writes what is still queued, also on an interrupt,
and re-raises the first write error in the caller's thread. Only this thread
touches the store until it is closed.
"""

from __future__ import annotations

import queue
import threading
import time

__all__ = ["ChunkWriter"]

_END = object()


class ChunkWriter:
    """Write encoded chunks to ``store`` in a thread; the manifest at most every ``manifest_seconds``.

    Parameters
    ----------
    store : RunStore
        The run directory (its :meth:`~robustness.store.RunStore.write_chunk_blob`).
    manifest_seconds : float
        Least time between two manifest rewrites (the last chunk's rewrite is
        the caller's, after :meth:`close`).
    depth : int
        Results that may wait in the queue; :meth:`put` blocks beyond it.
    """

    def __init__(self, store, manifest_seconds: float, depth: int = 4):
        self._store = store
        self._every = float(manifest_seconds)
        self._queue: queue.Queue = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None
        #: chunks on disk, in the order they were written
        self.written: list[int] = []
        self._thread = threading.Thread(target=self._loop, name="pmbc-chunk-writer", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        last = time.monotonic()
        while (res := self._queue.get()) is not _END:
            if self._error is not None:
                continue  # after a failed write: drain, write nothing more
            try:
                due = time.monotonic() - last >= self._every
                self._store.write_chunk_blob(res.chunk, res.blob, res.meta, manifest=due)
                if due:
                    last = time.monotonic()
                self.written.append(res.chunk)
            except BaseException as exc:  # raised in the caller's thread by put() or close()
                self._error = exc

    def put(self, res) -> None:
        """Hand over one :class:`~robustness.sweep.ChunkResult` (raises an earlier write's error)."""
        self._raise()
        self._queue.put(res)

    def close(self, *, raise_error: bool = True) -> None:
        """Write everything still queued and stop the thread (idempotent).

        With ``raise_error`` (the default) the first write error is raised
        here; a caller already unwinding from another exception passes False.
        """
        if self._thread.is_alive():
            self._queue.put(_END)
            self._thread.join()
        if raise_error:
            self._raise()

    def _raise(self) -> None:
        if self._error is not None:
            raise self._error
