"""robustness.sweep: bit-identical tables for any n_jobs, chunk order and backend; kill and resume.

"Bit-identical" is checked on the raw bytes of every numeric column (so
NaN payloads and signed zeros count) and on the strings of the categorical
ones.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from pmbc import robustness as rb

CFG = rb.SweepConfig(samples=96, chunk_size=16, seed=11, worst_case=False)


def assert_identical(a, b):
    assert list(a.columns) == list(b.columns)
    assert len(a) == len(b)
    for c in a.columns:
        x, y = a[c], b[c]
        if str(x.dtype) == "category" or x.dtype == object:
            np.testing.assert_array_equal(x.astype(str).to_numpy(), y.astype(str).to_numpy(), err_msg=c)
        else:
            xa, ya = np.ascontiguousarray(x.to_numpy()), np.ascontiguousarray(y.to_numpy())
            assert xa.dtype == ya.dtype, c
            assert xa.tobytes() == ya.tobytes(), f"column {c} differs"


@pytest.fixture(scope="module")
def reference_table():
    return rb.run_sweep(CFG, n_jobs=1).table()


def test_in_memory_table_has_every_sample_once(reference_table):
    t = reference_table
    assert len(t) == CFG.samples * len(CFG.methods)
    counts = t.groupby("sample", observed=True).size()
    assert counts.index.tolist() == list(range(CFG.samples))
    assert set(counts) == {len(CFG.methods)}
    assert list(t.columns) == list(rb.COLUMNS)


def test_two_loky_workers_give_the_same_bits(reference_table, tmp_path):
    run = rb.run_sweep(CFG, out=tmp_path / "run", n_jobs=2)
    assert run.complete
    assert_identical(reference_table, run.table())


def test_shuffled_chunk_order_gives_the_same_bits(reference_table, tmp_path):
    order = np.random.default_rng(0).permutation(CFG.n_chunks).tolist()
    seen = []
    run = rb.run_sweep(CFG, out=tmp_path / "run", chunks=order, on_chunk=lambda r: seen.append(r.chunk))
    assert seen == order and seen != sorted(seen)
    assert_identical(reference_table, run.table())


def test_in_memory_shuffled_order(reference_table):
    order = list(reversed(range(CFG.n_chunks)))
    assert_identical(reference_table, rb.run_sweep(CFG, chunks=order).table())


@pytest.mark.slow
def test_dask_cluster_started_by_the_test_gives_the_same_bits(reference_table, tmp_path):
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        run = rb.run_sweep(CFG, out=tmp_path / "run", scheduler=cluster.scheduler_address)
    assert run.complete
    assert_identical(reference_table, run.table())
    m = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert m["runs"][-1]["backend"] == "dask"


@pytest.mark.slow
def test_dask_local_cluster_started_by_the_engine(reference_table):
    assert_identical(reference_table, rb.run_sweep(CFG, backend="dask", n_jobs=2).table())


def test_loky_workers_start_before_this_process_loads_its_kernels(monkeypatch):
    """With two streams the worker is started before the Evaluator, so that its start-up overlaps this one's."""
    from pmbc.robustness import sweep

    events = []
    real = sweep.Evaluator
    monkeypatch.setattr(sweep, "warm_workers", lambda n: events.append(("warm", n)))
    monkeypatch.setattr(sweep, "Evaluator", lambda cfg: events.append(("evaluator",)) or real(cfg))
    rb.run_sweep(CFG, n_jobs=2)
    assert events[:2] == [("warm", 2), ("evaluator",)]
    for kw in ({"n_jobs": 1}, {"n_jobs": 2, "chunks": [0]}):  # one stream, or one chunk: nothing to start
        events.clear()
        rb.run_sweep(CFG, **kw)
        assert events and ("warm", 2) not in events, kw


def test_explicit_perturbations_are_swept_as_given():
    p = rb.Uncertainty().sample(40, seed=4)
    run = rb.run_sweep(rb.SweepConfig(samples=1, chunk_size=16, worst_case=False), p)
    t = run.table()
    assert run.config.samples == 40
    np.testing.assert_array_equal(t["gain_factor"].to_numpy()[::len(rb.METHODS)], p.gain_factor)
    direct = rb.evaluate(rb.Evaluator(run.config), p)
    np.testing.assert_array_equal(t["rms_error"].to_numpy(), direct["rms_error"])


def test_resume_skips_finished_chunks(tmp_path):
    out = tmp_path / "run"
    first = rb.run_sweep(CFG, out=out, chunks=[0, 2, 4])
    assert not first.complete
    assert json.loads((out / "manifest.json").read_text())["status"] == "partial"
    second = rb.run_sweep(CFG, out=out, resume=True)
    assert sorted(second.skipped) == [0, 2, 4]
    assert sorted(second.computed) == [1, 3, 5]
    m = json.loads((out / "manifest.json").read_text())
    assert m["status"] == "complete" and m["finished"] is not None and len(m["runs"]) == 2


def test_a_run_of_zstd_chunks_of_an_older_release_resumes_and_reads_the_same(reference_table, tmp_path):
    """Chunk files are LZ4 since the summary's speed-up; runs written before hold zstd files (same columns).

    Their chunks rewritten as zstd (manifest hashes updated, as that release
    wrote them), half removed: resume keeps the zstd ones, computes the rest,
    and the table and the summary are those of a fresh in-memory run.
    """
    import hashlib

    import pyarrow.parquet as pq

    out = tmp_path / "run"
    run = rb.run_sweep(CFG, out=out)
    manifest = json.loads((out / "manifest.json").read_text())
    for c in range(CFG.n_chunks):
        path = run.store.chunk_path(c)
        if c % 2:
            path.unlink()
            continue
        pq.write_table(pq.read_table(path), path, compression="zstd", write_page_checksum=True)
        assert pq.ParquetFile(path).metadata.row_group(0).column(0).compression == "ZSTD"
        manifest["chunks"][str(c)]["sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    (out / "manifest.json").write_text(json.dumps(manifest))
    again = rb.run_sweep(CFG, out=out, resume=True)
    chunks = range(CFG.n_chunks)
    assert sorted(again.skipped) == list(chunks[::2]) and sorted(again.computed) == list(chunks[1::2])
    assert_identical(reference_table, again.table())
    fresh = rb.summarise(rb.run_sweep(CFG), CFG, rb.DEFAULT_UNCERTAINTY)
    assert rb.summarise(again, CFG, rb.DEFAULT_UNCERTAINTY) == fresh


def test_truncated_chunk_is_detected_and_recomputed(reference_table, tmp_path):
    out = tmp_path / "run"
    run = rb.run_sweep(CFG, out=out)
    victim = run.store.chunk_path(3)
    data = victim.read_bytes()
    victim.write_bytes(data[: len(data) // 2])
    again = rb.run_sweep(CFG, out=out, resume=True)
    assert again.computed == [3]
    assert_identical(reference_table, again.table())


def test_refuses_a_directory_of_another_config(tmp_path):
    out = tmp_path / "run"
    rb.run_sweep(CFG, out=out, chunks=[0])
    other = CFG.with_overrides(seed=12)
    with pytest.raises(ValueError) as err:
        rb.run_sweep(other, out=out, resume=True)
    msg = str(err.value)
    assert rb.config_hash(CFG, rb.sweep.source_dict(rb.DEFAULT_UNCERTAINTY)) != rb.config_hash(
        other, rb.sweep.source_dict(rb.DEFAULT_UNCERTAINTY))
    assert f"another config (sweep.seed {CFG.seed} -> 12)" in msg and "--out" in msg  # what changed, not two hashes
    with pytest.raises(ValueError, match="--resume"):
        rb.run_sweep(CFG, out=out)
    forced = rb.run_sweep(other, out=out, force=True)
    assert forced.complete


@pytest.mark.parametrize("kw, fragment", [
    ({"n_jobs": 0}, "n_jobs = 0"),
    ({"backend": "spark"}, "backend"),
    ({"chunks": [99]}, "chunk 99"),
    ({"chunks": [1, 1]}, "twice"),
])
def test_bad_run_arguments(kw, fragment):
    with pytest.raises(ValueError, match=fragment):
        rb.run_sweep(CFG, **kw)


_CHILD = """
import sys, robustness as rb
cfg = rb.SweepConfig(samples={samples}, chunk_size={chunk}, seed=5, worst_case=False)
rb.run_sweep(cfg, out=sys.argv[1], n_jobs=1)
"""


@pytest.mark.slow
def test_sigkill_then_resume_loses_and_duplicates_nothing(tmp_path):
    samples, chunk = 1200, 40
    cfg = rb.SweepConfig(samples=samples, chunk_size=chunk, seed=5, worst_case=False)
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-c", _CHILD.format(samples=samples, chunk=chunk), str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    chunks_dir = out / "chunks"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if chunks_dir.is_dir() and len(list(chunks_dir.glob("chunk_*.parquet"))) >= 3:
            break
        if proc.poll() is not None:
            pytest.fail(f"the sweep ended before it could be killed: {proc.stderr.read().decode()[-500:]}")
        time.sleep(0.002)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    written = len(list(chunks_dir.glob("chunk_*.parquet")))
    assert 3 <= written < cfg.n_chunks, "the kill must land part-way"
    assert json.loads((out / "manifest.json").read_text())["status"] == "running"
    resumed = rb.run_sweep(cfg, out=out, resume=True)
    assert len(resumed.skipped) >= 3 and resumed.complete
    assert not list(out.rglob("*.tmp-*"))
    table = resumed.table()
    assert table["sample"].value_counts().eq(len(cfg.methods)).all()
    assert sorted(table["sample"].unique()) == list(range(samples))
    assert_identical(rb.run_sweep(cfg).table(), table)
