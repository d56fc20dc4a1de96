"""ChunkWriter (robustness/writer.py): chunk files written in a thread, in order, nothing lost, errors raised."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import pytest

from pmbc.robustness.writer import ChunkWriter


class _Store:
    """Records write_chunk_blob calls; slow enough that results queue up; fails on request."""

    def __init__(self, fail_at=None, delay=0.01):
        self.calls, self.fail_at, self.delay = [], fail_at, delay
        self.threads = set()

    def write_chunk_blob(self, chunk, blob, meta, *, manifest=True):
        self.threads.add(threading.current_thread().name)
        time.sleep(self.delay)
        if chunk == self.fail_at:
            raise OSError(28, "No space left on device")
        self.calls.append((chunk, blob, manifest))


def _res(k):
    return SimpleNamespace(chunk=k, blob=b"x%d" % k, meta={})


def test_every_result_is_written_in_order_off_the_calling_thread():
    store = _Store()
    w = ChunkWriter(store, manifest_seconds=1e9, depth=2)
    for k in (5, 1, 3, 0, 2):
        w.put(_res(k))
    w.close()
    assert [c for c, _, _ in store.calls] == [5, 1, 3, 0, 2] == w.written
    assert [b for _, b, _ in store.calls] == [b"x5", b"x1", b"x3", b"x0", b"x2"]
    assert store.threads == {"pmbc-chunk-writer"}
    assert not any(m for _, _, m in store.calls)  # no manifest rewrite inside a long period
    w.close()  # idempotent


def test_the_manifest_is_rewritten_once_the_period_has_passed():
    store = _Store(delay=0.02)
    w = ChunkWriter(store, manifest_seconds=0.05)
    for k in range(8):
        w.put(_res(k))
    w.close()
    flags = [m for _, _, m in store.calls]
    assert 1 <= sum(flags) < len(flags)


def test_a_write_error_reaches_the_caller_and_nothing_after_it_is_written():
    store = _Store(fail_at=2)
    w = ChunkWriter(store, manifest_seconds=1e9, depth=8)
    for k in range(6):
        w.put(_res(k))
    with pytest.raises(OSError, match="No space left"):
        w.close()
    assert w.written == [0, 1]
    with pytest.raises(OSError):
        w.put(_res(9))
    w.close(raise_error=False)  # a caller already unwinding does not get it again
