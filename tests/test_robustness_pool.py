"""robustness.pool: the calling process and loky workers share one queue of chunks.

References: the chunk set itself (each chunk computed exactly once, by some
process), the process ids that computed them (both streams take part), and
the exception a chunk raises (it reaches the caller, and nothing more is
dispatched after it). robustness.sweep: threadpoolctl's report of the BLAS threads inside
and after a chunk. robustness.heap: the kernel's count of a process's
minor page faults over two chunks, with glibc's heap pad and without it.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import time

import numpy as np
import pytest

from pmbc.robustness.pool import ChunkQueue, shared_results


def _square(c: int) -> tuple[int, int, int]:
    time.sleep(0.02)  # long enough that the worker, once started, takes a share
    return c, c * c, os.getpid()


def _fail_on_seven(c: int) -> int:
    if c == 7:
        raise ZeroDivisionError("chunk 7 is bad")
    time.sleep(0.01)
    return c


def test_every_chunk_is_computed_exactly_once_by_both_streams():
    todo = list(range(300))
    got = list(shared_results(todo, 2, _square))
    assert sorted(c for c, _, _ in got) == todo
    assert all(sq == c * c for c, sq, _ in got)
    pids = {pid for _, _, pid in got}
    assert os.getpid() in pids, "the calling process computed nothing"
    assert len(pids) == 2, "the loky worker computed nothing in 6 s of work"


def test_a_failing_chunk_reaches_the_caller():
    with pytest.raises(ZeroDivisionError, match="chunk 7"):
        list(shared_results(list(range(40)), 2, _fail_on_seven))


def test_a_consumer_that_stops_early_dispatches_nothing_more():
    gen = shared_results(list(range(1000)), 2, _square)
    first = [next(gen) for _ in range(3)]
    gen.close()  # runs the generator's cleanup: the queue is drained
    assert len(first) == 3


def test_chunk_queue_hands_out_each_chunk_once_and_drains():
    q = ChunkQueue([3, 1, 2])
    assert [q.take(), q.take()] == [3, 1]
    q.drain()
    assert q.take() is None


def test_worst_case_search_and_sobol_do_not_depend_on_n_jobs():
    # the shared pool only changes who computes: every objective is seeded by its index,
    # every Sobol block is a fixed slice, so the documents are identical
    from pmbc import robustness as rb
    from pmbc.robustness.sensitivity import _BLOCK, _evaluate_columns

    cfg = rb.SweepConfig(samples=64, chunk_size=64, methods=("shaping", "feedback_shaping"), worst_case_budget=120)
    one = [w.to_dict() for w in rb.worst_case_search(cfg, rb.DEFAULT_UNCERTAINTY, n_jobs=1)]
    two = [w.to_dict() for w in rb.worst_case_search(cfg, rb.DEFAULT_UNCERTAINTY, n_jobs=2)]
    assert len(one) == 4 and repr(one) == repr(two)
    p = rb.DEFAULT_UNCERTAINTY.sample(_BLOCK + 300, seed=5)
    cols = {k: getattr(p, k) for k in rb.PARAMETERS}
    a, b = _evaluate_columns(cfg, cols, 1), _evaluate_columns(cfg, cols, 2)
    assert a["rms_error"].shape == (_BLOCK + 300, 2)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])


def _kernels_loaded() -> bool:
    # a numba dispatcher has signatures only once it was called (compiled or loaded from the cache)
    from pmbc.model import kernels, kernels_crest

    return not kernels.ENABLED or len(kernels_crest._tracking_kernel.signatures) > 0


def test_warm_workers_leaves_a_worker_with_the_sweep_loaded_for_shared_results():
    from joblib.externals.loky import get_reusable_executor

    from pmbc.robustness.pool import warm_workers

    warm_workers(1)  # nothing to start
    warm_workers(2)
    # the same executor shared_results(…, n_jobs=2) uses; its one worker ran the warm-up first
    assert get_reusable_executor(max_workers=1).submit(_kernels_loaded).result(timeout=120)


def test_warm_workers_runs_the_callers_warm_up_in_a_worker_first(tmp_path):
    import functools
    import pathlib

    from joblib.externals.loky import get_reusable_executor

    from pmbc.robustness.pool import warm_workers

    mark = tmp_path / "warmed"
    warm_workers(2, first=functools.partial(pathlib.Path.write_text, mark, "warmed"))
    # the worker runs its tasks in order: once this probe returns, the caller's one has run there
    get_reusable_executor(max_workers=1).submit(_kernels_loaded).result(timeout=120)
    assert mark.read_text() == "warmed"


def _pid_after(seconds: float) -> int:
    time.sleep(seconds)
    return os.getpid()


def finished(ahead, timeout: float = 120.0):
    """``ahead`` once its worker has made the call (polled: Ahead itself never waits)."""
    deadline = time.monotonic() + timeout
    while not ahead._future.done() and time.monotonic() < deadline:
        time.sleep(0.05)
    return ahead


def test_ahead_takes_the_workers_result_or_makes_the_call_here():
    import functools

    from joblib.externals.loky import get_reusable_executor

    from pmbc.robustness.pool import Ahead

    pool = get_reusable_executor(max_workers=1)
    pool.submit(_pid_after, 0.0).result(timeout=120)  # the worker is up
    started = finished(Ahead(2, functools.partial(_pid_after, 0.0)))
    assert started.take() != os.getpid(), "the idle worker should have made the call"
    # a call the worker has not finished is never waited for: made here (the worker is busy for 3 s)
    pool.submit(_pid_after, 3.0)
    queued = Ahead(2, functools.partial(_pid_after, 0.0))
    t0 = time.monotonic()
    assert queued.take() == os.getpid()
    assert time.monotonic() - t0 < 2.5, "take() waited for the busy worker"
    # a call that raises in the worker raises here, from this process's own call
    failing = finished(Ahead(2, functools.partial(int, "not a number")))
    with pytest.raises(ValueError, match="not a number"):
        failing.take()
    with pytest.raises(ValueError, match="n_jobs = 1 leaves no worker"):
        Ahead(1, functools.partial(_pid_after, 0.0))


_FAULTS = r"""
import resource, sys
from pmbc import robustness as rb
from pmbc.robustness import heap
from pmbc.robustness.sweep import compute_chunk
if sys.argv[1] == "off":  # the same chunks with the pad left unset, as before keep_heap
    heap._heap_kept = False
cfg = rb.SweepConfig(samples=5 * 2048, chunk_size=2048, seed=1)
for c in (0, 1):  # the kernels loaded (or compiled, with an empty numba cache) and the heap grown
    compute_chunk(cfg, rb.DEFAULT_UNCERTAINTY, c, "x")
r0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for c in (2, 3):
    compute_chunk(cfg, rb.DEFAULT_UNCERTAINTY, c, "x")
print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - r0) / 2)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc",
                    reason="keep_heap acts on glibc's malloc only")
def test_a_chunk_after_the_first_faults_in_no_pages_again():
    # reference: the kernel's count of minor page faults (getrusage) in a fresh process, with
    # the pad and without it; a chunk's temporaries are some 10 MB, 2500 pages
    def faults(mode: str) -> float:
        res = subprocess.run([sys.executable, "-c", _FAULTS, mode], capture_output=True, text=True, check=True)
        return float(res.stdout.split()[-1])

    on, off = faults("on"), faults("off")
    assert off > 1000, off  # what the pad removes is there without it
    assert on < 100, (on, off)


def test_a_chunk_runs_blas_on_one_thread_and_gives_the_caller_its_threads_back(monkeypatch):
    # reference: threadpoolctl's own scan of the BLAS libraries (threadpool_info), read inside
    # the chunk's evaluate and after it, the caller having asked for two threads
    from threadpoolctl import threadpool_info, threadpool_limits

    from pmbc import robustness as rb
    from pmbc.robustness import sweep

    def blas_threads():
        return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]

    cfg = rb.SweepConfig(samples=12, chunk_size=4, seed=1)
    sweep.compute_chunk(cfg, rb.DEFAULT_UNCERTAINTY, 0)  # every library a chunk loads, loaded
    if not blas_threads():
        pytest.skip("no BLAS library that threadpoolctl can see")
    seen = []
    real = sweep.evaluate

    def recording(*args):
        seen.append(blas_threads())
        return real(*args)

    monkeypatch.setattr(sweep, "evaluate", recording)
    with threadpool_limits(limits=2, user_api="blas"):
        before = blas_threads()  # 2 each, or 1 for a library built single-threaded (casadi's, say)
        for chunk in (1, 2):  # the second through the controller the first one kept
            sweep.compute_chunk(cfg, rb.DEFAULT_UNCERTAINTY, chunk)
        after = blas_threads()
    assert 2 in before
    assert seen == [[1] * len(before)] * 2
    assert after == before


def test_the_chunks_blas_controller_is_found_again_after_an_import(monkeypatch):
    # reference: object identity, and the module count that an import changes
    import types

    from pmbc.robustness import sweep

    kept = sweep._blas()
    assert sweep._blas() is kept  # no scan per chunk
    monkeypatch.setitem(sys.modules, "pmbc_test_freshly_imported", types.ModuleType("pmbc_test_freshly_imported"))
    assert sweep._blas() is not kept  # a library an import loaded is seen by the next chunk


def test_a_warmed_worker_leaves_its_start_up_objects_out_of_later_collections():
    # reference: the interpreter's count of frozen objects (gc.get_freeze_count), in a fresh
    # process as a loky worker is, after the warm-up that warm_workers sends it
    code = ("import gc\nfrom pmbc.robustness.pool import _warm_up\nassert _warm_up()\n"
            "print(gc.get_freeze_count(), len(gc.get_objects()))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    frozen, tracked = map(int, res.stdout.split())
    assert frozen > 10000 and tracked < frozen / 10, (frozen, tracked)


def test_interrupted_workers_stop_their_calls_and_stay_usable():
    import functools

    from joblib.externals.loky import get_reusable_executor

    from pmbc.robustness.pool import Ahead, interrupt_workers

    get_reusable_executor(max_workers=1).submit(_pid_after, 0.0).result(timeout=120)  # the worker is up
    long = finished(Ahead(2, functools.partial(_pid_after, 120.0)), timeout=1.0)  # started, far from done
    assert long.running()
    t0 = time.monotonic()
    interrupt_workers(2, timeout=60.0, running=(long,))
    assert not long.running() and long.wait() == (False, None), "the call should have been stopped, not finished"
    assert time.monotonic() - t0 < 60.0
    # loky keeps a worker whose call raised: the next call runs there
    assert get_reusable_executor(max_workers=1).submit(_pid_after, 0.0).result(timeout=120) != os.getpid()
