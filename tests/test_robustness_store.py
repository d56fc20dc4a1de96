"""robustness.store: manifest, atomic Parquet chunks and their verification."""

from __future__ import annotations

import contextlib
import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from pmbc import robustness as rb
from pmbc.robustness.store import FORMAT, RunStore, run_lock

CFG = rb.SweepConfig(samples=40, chunk_size=20, seed=1, worst_case=False)


def _columns(n=20):
    tab = rb.evaluate(rb.Evaluator(CFG), rb.Uncertainty().sample(n, seed=0))
    return tab


_LOCKS = contextlib.ExitStack()


@pytest.fixture(autouse=True)
def _release_locks():
    yield
    _LOCKS.close()


def _open(path, **kw):
    if not path.is_file():
        _LOCKS.enter_context(run_lock(path))
    return RunStore.open(path, config={"a": 1}, config_hash="f" * 64, n_chunks=2, **kw)


def test_manifest_records_config_hash_versions_and_times(tmp_path):
    store = _open(tmp_path / "run")
    m = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert m["format"] == FORMAT and m["config_hash"] == "f" * 64 and m["config"] == {"a": 1}
    assert m["status"] == "running" and m["started"] and m["finished"] is None
    for pkg in ("python", "numpy", "scipy", "pyarrow", "joblib"):
        assert m["versions"][pkg]
    assert store.config_hash == "f" * 64


def test_chunk_round_trip_and_metadata(tmp_path):
    store = _open(tmp_path / "run")
    cols = _columns()
    path = store.write_chunk(1, cols, CFG.methods)
    assert path.name == "chunk_000001.parquet"
    meta = pq.ParquetFile(path).schema_arrow.metadata
    assert meta[b"pmbc.config_hash"] == b"f" * 64 and meta[b"pmbc.chunk"] == b"1"
    assert store.chunk_ok(1, len(cols["sample"]))
    back = store.read_columns(["sample", "method", "rms_error", "status"])
    np.testing.assert_array_equal(back["sample"], cols["sample"])
    np.testing.assert_array_equal(back["method"], np.array(CFG.methods, dtype=object)[cols["method"]])
    np.testing.assert_array_equal(back["rms_error"], cols["rms_error"])
    np.testing.assert_array_equal(back["status"], cols["status"])
    assert str(store.load_table()["method"].dtype) == "category"
    assert not list((tmp_path / "run").rglob("*.tmp-*"))


def test_worker_encoded_chunk_is_the_same_file_and_tampered_bytes_are_refused(tmp_path):
    from pmbc.robustness.store import encode_chunk

    store = _open(tmp_path / "run")
    cols = _columns()
    blob, meta = encode_chunk(0, cols, CFG.methods, "f" * 64)
    path = store.write_chunk_blob(0, blob, meta)
    assert path.read_bytes() == blob and store.chunk_ok(0, len(cols["sample"]))
    assert store.manifest["chunks"]["0"]["sha256"] == meta["sha256"]
    np.testing.assert_array_equal(store.read_columns(["rms_error"])["rms_error"], cols["rms_error"])
    bad = bytearray(blob)
    bad[len(bad) // 2] ^= 0xFF
    with pytest.raises(ValueError, match="SHA-256"):
        store.write_chunk_blob(1, bytes(bad), meta)
    assert not store.chunk_path(1).exists() and "1" not in store.manifest["chunks"]


@pytest.mark.parametrize("damage", ["truncate", "flip_middle", "wrong_rows", "wrong_hash", "missing"])
def test_damaged_chunks_do_not_count_as_finished(tmp_path, damage):
    store = _open(tmp_path / "run")
    cols = _columns()
    rows = len(cols["sample"])
    path = store.write_chunk(0, cols, CFG.methods)
    if damage == "truncate":
        path.write_bytes(path.read_bytes()[:-100])
    elif damage == "flip_middle":
        b = bytearray(path.read_bytes())
        for i in range(len(b) // 3, len(b) // 3 + 64):
            b[i] ^= 0xFF
        path.write_bytes(bytes(b))
    elif damage == "wrong_rows":
        rows += 4
    elif damage == "wrong_hash":
        other = RunStore(store.path, dict(store.manifest, config_hash="0" * 64))
        assert not other.chunk_ok(0, rows)
        return
    else:
        path.unlink()
    assert not store.chunk_ok(0, rows)
    assert store.finished_chunks({0: rows}) == set()
    assert not path.exists(), "a bad chunk is removed so that it is recomputed"


def test_reopen_rules(tmp_path):
    _open(tmp_path / "run")
    with pytest.raises(ValueError, match="already holds a sweep"):
        _open(tmp_path / "run")
    with pytest.raises(ValueError, match=r"another config \(a 1 -> 2, b \(none\) -> \[3, 4\]\)"):
        with run_lock(tmp_path / "run"):
            RunStore.open(tmp_path / "run", config={"a": 2, "b": [3, 4]}, config_hash="0" * 64, n_chunks=2,
                          resume=True)
    with pytest.raises(ValueError, match=r"another config \(the same keys, another hash\)"):
        with run_lock(tmp_path / "run"):
            RunStore.open(tmp_path / "run", config={"a": 1}, config_hash="0" * 64, n_chunks=2, resume=True)
    again = _open(tmp_path / "run", resume=True)
    assert again.manifest["status"] == "running"


def test_temporaries_of_a_killed_writer_are_removed(tmp_path):
    store = _open(tmp_path / "run")
    junk = store.chunk_path(0).with_name("chunk_000000.parquet.tmp-12345")
    junk.write_bytes(b"partial")
    _open(tmp_path / "run", resume=True)
    assert not junk.exists()


def test_unreadable_manifest_and_bad_paths(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "manifest.json").write_text("{not json")
    with pytest.raises(ValueError, match="unreadable.*--resume to rebuild"):
        _open(tmp_path / "run")
    rebuilt = _open(tmp_path / "run", resume=True)  # a lost manifest is rebuilt, not a reason for --force
    assert rebuilt.manifest["format"] == FORMAT and rebuilt.manifest["chunks"] == {}
    (tmp_path / "file").write_text("x")
    with pytest.raises(NotADirectoryError):
        _open(tmp_path / "file")
    store = _open(tmp_path / "ok")
    for bad in ("../x.json", "manifest.json", "a/b.json"):
        with pytest.raises(ValueError):
            store.write_json(bad, {})
    p = store.write_json("summary.json", {"x": float("nan"), "y": float("inf")})
    assert json.loads(p.read_text()) == {"x": None, "y": "inf"}
    with pytest.raises(FileNotFoundError):
        RunStore.read(tmp_path / "nothing")


def test_force_clears_only_sweep_files(tmp_path):
    store = _open(tmp_path / "run")
    store.write_chunk(0, _columns(), CFG.methods)
    (tmp_path / "run" / "notes.txt").write_text("mine")
    _open(tmp_path / "run", force=True)
    assert not store.chunk_path(0).exists()
    assert (tmp_path / "run" / "notes.txt").read_text() == "mine"


def _parquet_bytes(table) -> bytes:
    import io

    buf = io.BytesIO()
    pq.write_table(table, buf)
    return buf.getvalue()


def test_sample_table_arrow_is_pyarrow_array_s_without_pandas(tmp_path):
    """``to_arrow`` builds its columns from buffers: the same Parquet bytes as ``pyarrow.array``, and no pandas.

    Reference: the table built with ``pyarrow.array`` column by column (written
    here), for a real chunk and for edge cases (bools whose count is no
    multiple of 8, a strided slice, NaN, non-ASCII text, None as a null).
    """
    import subprocess
    import sys

    import pyarrow as pa

    from pmbc.robustness.sample_table import DICTIONARY_COLUMNS, to_arrow

    def reference(columns, methods):
        arrays = []
        for name, v in columns.items():
            if name == "method":
                arrays.append(pa.DictionaryArray.from_arrays(pa.array(v, pa.int8()), pa.array(list(methods), pa.string())))
            elif name in DICTIONARY_COLUMNS:
                arrays.append(pa.array(list(v), pa.string()).dictionary_encode())
            else:
                arrays.append(pa.array(v))
        return pa.Table.from_arrays(arrays, names=list(columns))

    cols = _columns()
    assert _parquet_bytes(to_arrow(cols, CFG.methods)) == _parquet_bytes(reference(cols, CFG.methods))
    x = np.linspace(0.0, 1.0, 27)
    x[[2, 5]] = np.nan
    edge = {"method": np.arange(13, dtype=np.int8) % 2, "flag": x[::2] > 0.4, "value": x[::2],
            "count": np.arange(13, dtype=np.int64) - 6,
            "status": np.array(["ok", "unstable", "é ±"] * 4 + ["ok"], dtype=object),
            "inverse": np.array(["calibrated", None] * 6 + ["none"], dtype=object)}
    many = np.array([f"w{i % 70}" for i in range(140)], dtype=object)  # more words than a short dictionary
    for name, v in [*edge.items(), ("status", many)]:
        got, want = to_arrow({name: v}, ("a", "b")), reference({name: v}, ("a", "b"))
        assert got.schema.equals(want.schema) and got.column(0).null_count == want.column(0).null_count, name
        assert _parquet_bytes(got) == _parquet_bytes(want), name
    script = ("import sys, numpy as np, pyarrow.parquet as pq, io\n"
              "from pmbc.robustness.sample_table import to_arrow\n"
              "t = to_arrow({'method': np.zeros(3, np.int8), 'rms_error': np.ones(3), 'stable': np.ones(3, bool),\n"
              "              'sample': np.arange(3), 'status': np.array(['ok'] * 3, dtype=object)}, ('shaping',))\n"
              "pq.write_table(t, io.BytesIO())\n"
              "print('pandas' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False", out
