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


def test_chunk_files_keep_dictionary_pages_for_the_string_columns_only(tmp_path):
    """The encoding choice of robustness.store.encode_chunk: strings dictionary-coded, figures plain, values exact."""
    import numpy as np
    import pyarrow.parquet as pq

    from pmbc import robustness as rb
    from pmbc.robustness.sample_table import DICTIONARY_COLUMNS
    from pmbc.robustness.store import encode_chunk

    cfg = rb.SweepConfig(samples=64, chunk_size=64, seed=2)
    cols = rb.evaluate(rb.Evaluator(cfg), rb.DEFAULT_UNCERTAINTY.sample_chunk(0, 64, 64, seed=2))
    blob, _ = encode_chunk(0, cols, cfg.methods, "hash")
    path = tmp_path / "c.parquet"
    path.write_bytes(blob)
    md = pq.ParquetFile(path).metadata.row_group(0)
    coded = {md.column(i).path_in_schema: "RLE_DICTIONARY" in md.column(i).encodings for i in range(md.num_columns)}
    assert {c for c, d in coded.items() if d} == set(DICTIONARY_COLUMNS)
    back = pq.read_table(path)
    for c in ("rms_error", "peak_error", "max_real_pole", "gain_margin"):
        np.testing.assert_array_equal(back.column(c).to_numpy(), cols[c])
    assert back.column("status").to_pylist() == list(cols["status"])
