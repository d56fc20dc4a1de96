"""Work sharing between this process and joblib's loky workers: ``n_jobs`` streams, no idle caller.

With ``n_jobs = N >= 2`` on one machine a sweep used to start ``N`` loky
workers while this process only waited for their results and wrote them.
Each worker pays its start-up (a fresh interpreter importing numpy, scipy,
pyarrow and pmbc, and loading the compiled kernels from numba's cache:
about 1.5-4 s on a loaded 2-core machine) before its first chunk, and the
caller's core idled through it: measured on 1e5 samples, ``--jobs 2`` took
38.1 s against 37.2 s for ``--jobs 1`` (0.98x), its first chunk arriving
after 10.6 s.

Here the caller is one of the ``N`` streams: it computes chunks from the
first moment (its imports and kernels are already loaded), while ``N - 1``
loky workers start and join in. Both take chunks from one shared queue, one
at a time, so neither waits for the other and the tail is at most one chunk
per worker. Results reach the caller's consumer in completion order; chunk
``i``'s numbers depend on ``i`` alone (its seeded generator), so the table
is bit-identical to ``n_jobs = 1`` whichever stream computed which chunk.
Only the caller writes files.
"""

from __future__ import annotations

import collections
import concurrent.futures
import os
import queue
import signal
import threading
import time
from typing import Callable, Iterator

__all__ = ["Ahead", "ChunkQueue", "interrupt_workers", "shared_results", "warm_workers"]


class ChunkQueue:
    """Chunks left to compute, handed out one at a time under a lock (two threads take from it)."""

    def __init__(self, chunks):
        self._left = collections.deque(chunks)
        self._lock = threading.Lock()

    def take(self) -> int | None:
        """The next chunk, or None when none is left."""
        with self._lock:
            return self._left.popleft() if self._left else None

    def drain(self) -> None:
        """Hand out nothing more (on an error or an interrupt)."""
        with self._lock:
            self._left.clear()


def shared_results(todo: list, n_jobs: int, compute: Callable[[object], object]) -> Iterator:
    """Yield ``compute(chunk)`` for every chunk of ``todo``, computed by this process and ``n_jobs - 1`` loky workers.

    Parameters
    ----------
    todo : list
        Chunks to compute (any order; each is computed exactly once): chunk
        indices for a sweep, any picklable items for another caller (the
        report's figures, :mod:`pmbc.reports.drawing`).
    n_jobs : int
        Streams, this process included (``>= 2``; 1 is a plain loop).
    compute : callable
        ``compute(chunk)``, picklable (a module-level function or a
        ``functools.partial`` of one) for the workers.

    Yields
    ------
    object
        Each chunk's result, in completion order, in this (the calling) thread.
    """
    # joblib's Parallel runs n_jobs = 1 sequentially in the calling thread, so the
    # n_jobs - 1 workers come from the loky executor behind it, used directly
    from joblib.externals.loky import get_reusable_executor

    left = ChunkQueue(todo)
    done: queue.Queue = queue.Queue()
    stop = threading.Event()

    def from_workers():
        try:
            pool = get_reusable_executor(max_workers=n_jobs - 1)
            running = set()
            while True:
                # each worker holds one chunk at a time: the rest stay in the queue for the caller
                while len(running) < n_jobs - 1 and not stop.is_set() and (chunk := left.take()) is not None:
                    running.add(pool.submit(compute, chunk))
                if not running:
                    break
                finished, running = concurrent.futures.wait(running, return_when="FIRST_COMPLETED")
                for fut in finished:
                    done.put(("result", fut.result()))
        except BaseException as exc:  # handed to the caller's thread, raised there
            left.drain()
            done.put(("error", exc))
        finally:
            done.put(("end", None))

    thread = threading.Thread(target=from_workers, name="pmbc-sweep-workers", daemon=True)
    thread.start()
    workers_done = False

    def handed(block: bool):
        nonlocal workers_done
        while not workers_done:
            try:
                kind, item = done.get(timeout=0.5) if block else done.get_nowait()
            except queue.Empty:
                if block:
                    continue
                return
            if kind == "end":
                workers_done = True
            elif kind == "error":
                raise item
            else:
                yield item

    try:
        while (chunk := left.take()) is not None:
            yield compute(chunk)
            yield from handed(block=False)
        yield from handed(block=True)
    finally:
        # an error or interrupt here, or a consumer that stopped early: dispatch nothing more
        left.drain()
        stop.set()


def _warm_up() -> bool:
    """In a worker: import the sweep's modules and load the compiled kernels (one tiny evaluate)."""
    from .config import SweepConfig
    from .evaluate import Evaluator, evaluate
    from .uncertainty import DEFAULT_UNCERTAINTY

    cfg = SweepConfig(samples=4, chunk_size=4)
    evaluate(Evaluator(cfg), DEFAULT_UNCERTAINTY.sample_chunk(0, 4, 4, seed=0))
    _freeze_start_up_objects()
    return True


def _freeze_start_up_objects() -> None:
    """Leave the objects alive now (modules, compiled kernels) out of every later garbage collection.

    What this is for is the end of the process. Its final collections walk
    every object the imports made (about 120 000 with numba, llvmlite and
    pyarrow loaded), some 0.3 s, and whoever waits for the process pays it:
    the caller waits for its loky workers at its own exit. Frozen objects are
    still freed when their references go; a cycle among them is never
    collected, so the garbage of the moment is collected first.
    """
    import gc

    gc.collect()
    gc.freeze()


def warm_workers(n_jobs: int, first: Callable[[], object] | None = None) -> None:
    """Start the ``n_jobs - 1`` loky workers of :func:`shared_results` now, without waiting for them.

    A caller that knows it will sweep later (the study, before its tuning
    stage) lets the workers start, import and load the compiled kernels on
    the cores its own single-threaded work leaves idle; the sweeps then find
    them ready (loky keeps idle workers for 300 s). Nothing is computed that
    any result depends on.

    Parameters
    ----------
    n_jobs : int
        Streams the later sweeps will use; below 2 there is nothing to start.
    first : callable, optional
        Picklable; run in each worker before the sweep's warm-up. On a first
        run (an empty numba cache) what it calls is compiled there and saved
        to the cache, so this process, which is busy with something else,
        loads it later instead of compiling it again (the study warms its
        reproduction's kernels this way while it tunes).
    """
    if n_jobs < 2:
        return
    from joblib.externals.loky import get_reusable_executor

    pool = get_reusable_executor(max_workers=n_jobs - 1)
    for _ in range(n_jobs - 1):
        if first is not None:
            pool.submit(first)
        pool.submit(_warm_up)


def interrupt_workers(n_jobs: int, timeout: float = 10.0, running: tuple = ()) -> None:
    """Stop the calls the ``n_jobs - 1`` loky workers are running, as Ctrl-C in a terminal does.

    Each worker gets SIGINT: the call it runs raises KeyboardInterrupt there
    (a sweep writes what it finished first) and loky keeps the worker. The
    ``running`` :class:`Ahead` calls are then waited for, ``timeout`` seconds
    in all; a worker still busy after that (stuck in a call that ignores the
    signal) is killed with the pool.
    """
    from joblib.externals.loky import get_reusable_executor

    pool = get_reusable_executor(max_workers=max(1, n_jobs - 1))
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        try:
            os.kill(proc.pid, signal.SIGINT)
        except (OSError, AttributeError):
            pass
    deadline = time.monotonic() + timeout
    for started in running:
        started.wait(timeout=max(0.0, deadline - time.monotonic()))
    if any(started.running() for started in running):
        pool.shutdown(wait=True, kill_workers=True)


def _guarded(call: Callable[[], object]) -> tuple[bool, object]:
    """In a worker: ``(True, call())``, or ``(False, None)`` when it raised (:class:`Ahead` makes it again)."""
    try:
        return True, call()
    except Exception:  # noqa: BLE001 - made again in the caller, where its error is raised as usual
        return False, None


class Ahead:
    """One call started now on a loky worker of :func:`shared_results`, its result taken later.

    For work that a caller will need later and that can start now on the
    core its own single-threaded work leaves idle: the study tunes on one
    core while the worker designs the robust shaped inputs of its next stage.
    The call must be deterministic (its result is the same whichever process
    makes it) and picklable (a ``functools.partial`` of a module-level
    function).

    :meth:`take` returns the worker's result if it is there, and never waits
    for it: a call the worker has not finished (on a first run it may still
    be compiling kernels), one that raised there, or one whose worker was
    lost is made here instead, so an error is always raised by the caller's
    own call, as it would be without :class:`Ahead`.

    Parameters
    ----------
    n_jobs : int
        The streams of the caller's later sweeps (``>= 2``): the worker pool is
        the one they use (:func:`warm_workers`), not a new one.
    call : callable
        The call, with no arguments.
    """

    def __init__(self, n_jobs: int, call: Callable[[], object]):
        from joblib.externals.loky import get_reusable_executor

        if n_jobs < 2:
            raise ValueError(f"n_jobs = {n_jobs} leaves no worker to start the call on; it must be >= 2")
        self._call = call
        self._future = get_reusable_executor(max_workers=n_jobs - 1).submit(_guarded, call)

    def take(self) -> object:
        """The call's result: the worker's if it has finished it, else made here (the worker's is dropped)."""
        if not self._future.done():
            self._future.cancel()  # if it has not started; one that has runs to its end, unread
            return self._call()
        try:
            ok, value = self._future.result()
        except Exception:  # noqa: BLE001 - the worker died or its result could not come back
            ok, value = False, None
        return value if ok else self._call()

    def cancel(self) -> bool:
        """Drop the call if the worker has not started it (one that has runs to its end, unread).

        Returns whether it was dropped: False once the worker has started it
        (or holds it next in its queue) or finished it.
        """
        return self._future.cancel()

    def running(self) -> bool:
        """Whether the worker holds the call and has not finished it."""
        return not self._future.done()

    def wait(self, timeout: float | None = None) -> tuple[bool, object]:
        """Wait for the worker: ``(True, result)``, or ``(False, None)`` if the call raised there or its worker was lost.

        For a call whose side effects the caller must not race (it writes
        files the caller reads next): :meth:`take` makes an unfinished call
        again instead, this waits for it (at most ``timeout`` seconds, then
        ``(False, None)`` with the call still running).
        """
        try:
            # the call's own exception (a KeyboardInterrupt there included) is not raised here
            failed = self._future.exception(timeout=timeout)
        except (concurrent.futures.TimeoutError, concurrent.futures.CancelledError):
            return False, None
        return (False, None) if failed is not None else self._future.result()
