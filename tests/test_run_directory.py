"""Run directories that cannot be escaped, raced or silently damaged (issue 9).

- names are data: a design name that is a path, a dot, a newline or ``$...$``
  is refused at config load; nothing outside the run directory is ever
  written or deleted, with or without ``--force``;
- one writer per run directory (``fcntl.flock``): a second process exits 2
  naming the directory and the holder's PID, the first finishes bit-identical;
- every chunk is verified against the manifest (range, rows, SHA-256):
  deleting, truncating, rewriting a chunk, damaging its index or sample range
  or editing ``n_chunks`` is detected, and ``--resume`` recomputes exactly
  the damaged chunks and ends bit-identical to an undamaged run;
- every bad input of the issue is one line on stderr, exit 2, no traceback.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from dataclasses import replace
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pmbc import robustness as rb
from pmbc.reports.cli import main
from pmbc.robustness.store import IncompleteRun, RunStore, inside, run_lock
from pmbc.robustness.sweep import resolve_jobs, usable_cores

from .test_robustness_sweep import assert_identical

CFG = rb.SweepConfig(samples=60, chunk_size=20, seed=2, worst_case=False)  # 3 chunks
VICTIM = 1


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished sweep directory and its table computed in memory (the reference)."""
    out = tmp_path_factory.mktemp("ref") / "run"
    rb.run_sweep(CFG, out=out)
    return out, rb.run_sweep(CFG).table()


def _copy(src: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "run"
    shutil.copytree(src, dst)
    return dst


def _rewrite(path: Path, change) -> None:
    """Rewrite a chunk as a valid Parquet file, with ``change(table) -> table`` applied."""
    t = pq.read_table(path)
    pq.write_table(change(t), path, compression="zstd")


def _set(t: pa.Table, name: str, values) -> pa.Table:
    return t.set_column(t.schema.get_field_index(name), name, pa.array(values, t.schema.field(name).type))


def _manifest(d: Path) -> dict:
    return json.loads((d / "manifest.json").read_text())


def _edit_manifest(d: Path, edit) -> None:
    m = _manifest(d)
    edit(m)
    (d / "manifest.json").write_text(json.dumps(m))


def _drop_record(d: Path):
    _edit_manifest(d, lambda m: m["chunks"].pop(str(VICTIM)))


DAMAGE = {
    "deleted": (lambda d, p: p.unlink(), [VICTIM]),
    "truncated": (lambda d, p: p.write_bytes(p.read_bytes()[: p.stat().st_size // 2]), [VICTIM]),
    # a valid file with the same embedded metadata but other values: only the hash can tell
    "rewritten_other_values": (lambda d, p: _rewrite(p, lambda t: _set(
        t, "rms_error", t.column("rms_error").to_numpy() * 1.01)), [VICTIM]),
    "chunk_index": (lambda d, p: _rewrite(p, lambda t: t.replace_schema_metadata(
        {**t.schema.metadata, b"pmbc.chunk": b"2"})), [VICTIM]),
    "sample_range": (lambda d, p: _rewrite(p, lambda t: _set(t, "sample", t.column("sample").to_numpy() + 1)),
                     [VICTIM]),
    # without a manifest record the content checks alone catch a shifted range or another index
    "sample_range_no_record": (lambda d, p: (_rewrite(p, lambda t: _set(
        t, "sample", t.column("sample").to_numpy() + 1)), _drop_record(d)), [VICTIM]),
    "chunk_index_no_record": (lambda d, p: (_rewrite(p, lambda t: t.replace_schema_metadata(
        {**t.schema.metadata, b"pmbc.chunk": b"0"})), _drop_record(d)), [VICTIM]),
    "n_chunks_edited": (lambda d, p: _edit_manifest(d, lambda m: m.update(n_chunks=1)), []),
    "samples_edited": (lambda d, p: _edit_manifest(d, lambda m: m.update(samples=40)), []),
    "record_rows_edited": (lambda d, p: _edit_manifest(
        d, lambda m: m["chunks"][str(VICTIM)].update(rows=1)), [VICTIM]),
    # no file and no hash to compare it with: still not a finished chunk
    "deleted_and_hash_dropped": (lambda d, p: (p.unlink(), _edit_manifest(
        d, lambda m: m["chunks"][str(VICTIM)].pop("sha256"))), [VICTIM]),
}


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_damage_is_detected_and_resume_recomputes_exactly_it(finished, tmp_path, damage):
    ref_dir, ref_table = finished
    d = _copy(ref_dir, tmp_path)
    RunStore.read(d).check_complete()  # the copy verifies
    do, recomputed = DAMAGE[damage]
    do(d, d / "chunks" / f"chunk_{VICTIM:06d}.parquet")
    with pytest.raises(IncompleteRun, match="--resume"):
        RunStore.read(d).check_complete()
    again = rb.run_sweep(CFG, out=d, resume=True)
    assert sorted(again.computed) == recomputed
    assert again.complete and _manifest(d)["status"] == "complete"
    RunStore.read(d).check_complete()
    assert_identical(ref_table, again.table())


@pytest.mark.parametrize("damage", ["deleted", "truncated", "rewritten_other_values", "record_rows_edited",
                                    "deleted_and_hash_dropped"])
def test_chunks_written_in_this_run_are_verified_by_their_hash(finished, tmp_path, damage):
    # the end-of-run check skips re-decoding the chunks it wrote, never their SHA-256
    ref_dir, _ = finished
    d = _copy(ref_dir, tmp_path)
    RunStore.read(d).check_complete(written=[0, 1, 2])
    DAMAGE[damage][0](d, d / "chunks" / f"chunk_{VICTIM:06d}.parquet")
    with pytest.raises(IncompleteRun, match=f"chunk {VICTIM} "):
        RunStore.read(d).check_complete(written=[0, 1, 2])


@pytest.mark.parametrize("loss", ["deleted", "truncated", "not_json"])
def test_lost_manifest_is_rebuilt_from_the_chunks_without_recomputing(finished, tmp_path, loss):
    ref_dir, ref_table = finished
    d = _copy(ref_dir, tmp_path)
    m = d / "manifest.json"
    if loss == "deleted":
        m.unlink()
    elif loss == "truncated":
        m.write_bytes(m.read_bytes()[:40])
    else:
        m.write_text("{not json")
    again = rb.run_sweep(CFG, out=d, resume=True)
    assert again.computed == [] and sorted(again.skipped) == [0, 1, 2]
    RunStore.read(d).check_complete()
    assert_identical(ref_table, again.table())


def test_chunks_of_another_config_are_not_adopted_into_a_lost_manifest(finished, tmp_path):
    ref_dir, _ = finished
    d = _copy(ref_dir, tmp_path)
    (d / "manifest.json").unlink()
    other = CFG.with_overrides(seed=CFG.seed + 1)
    again = rb.run_sweep(other, out=d, resume=True)
    assert sorted(again.computed) == [0, 1, 2]
    assert_identical(rb.run_sweep(other).table(), again.table())


# ---------------------------------------------------------------------------
# names are not paths
# ---------------------------------------------------------------------------

BAD_NAMES = ["../x", "../../victim", "/abs/path", ".", "..", ".hidden", "a/b", "a\nb", "$x$", "$\\frac{$",
             "", " ", "-rf", "x" * 65, "tab\tname", "a\\b"]


def _custom_toml(name: str) -> str:
    return ("[designs]\nnominal = false\nrobust = false\n[[designs.custom]]\n"
            f"name = {json.dumps(name)}\ng = 1.6\nr_c_over_r = 40.0\nalpha = 10.0\n")


def _one_line_exit_2(capsys, argv) -> str:
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors (also one line, exit 2)
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    return err


@pytest.mark.parametrize("name", BAD_NAMES)
def test_bad_design_names_are_refused_at_load(tmp_path, capsys, name):
    f = tmp_path / "study.toml"
    f.write_text(_custom_toml(name))
    err = _one_line_exit_2(capsys, ["config", "--check", str(f)])
    assert "designs.custom.0.name" in err and f"{f}:" in err
    out = tmp_path / "run"
    err = _one_line_exit_2(capsys, ["study", "--config", str(f), "--out", str(out)])
    assert "designs.custom.0.name" in err and not out.exists()


@pytest.mark.parametrize("name", ["my_design", "v1.2-b", "A", "x" * 64, "0"])
def test_good_design_names_load(tmp_path, capsys, name):
    f = tmp_path / "study.toml"
    f.write_text(_custom_toml(name))
    assert main(["config", "--check", str(f)]) == 0
    assert f'name = "{name}"' in capsys.readouterr().out


def _snapshot(root: Path) -> dict:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture
def victim(tmp_path):
    """Files outside every run directory that look like what pmbc writes and cleans."""
    v = tmp_path / "victim"
    (v / "chunks").mkdir(parents=True)
    (v / "chunks" / "chunk_000000.parquet").write_bytes(b"precious")
    (v / "manifest.json").write_text("{}")
    (v / "summary.json").write_text("{}")
    (v / "x.tmp-12345").write_text("not yours")
    return v


SMALL_SWEEP = "[sweep]\nsamples = 20\nchunk_size = 10\nseed = 1\nworst_case = false\n"


@pytest.mark.parametrize("force", [False, True])
def test_no_command_touches_a_file_outside_the_run_directory(tmp_path, capsys, victim, force):
    before = _snapshot(victim)
    extra = ["--force"] if force else []
    for name in ("../victim", str(victim), "../../victim"):
        f = tmp_path / "bad.toml"
        f.write_text(_custom_toml(name))
        assert main(["config", "--check", str(f)]) == 2
        assert main(["study", "--config", str(f), "--out", str(tmp_path / "study"), *extra]) == 2
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(SMALL_SWEEP)
    run = tmp_path / "sweep"
    run.mkdir()
    # a run directory whose chunks/ and summary.json are links to the victim's
    os.symlink(victim / "chunks", run / "chunks")
    os.symlink(victim / "summary.json", run / "summary.json")
    code = main(["sweep", "--config", str(cfg), "--out", str(run), "--quiet", *extra])
    assert code == (0 if force else 2)  # --force replaces the links themselves and runs
    assert main(["identify", str(victim / "manifest.json"), "--out", str(tmp_path / "ident")]) == 2
    capsys.readouterr()
    assert _snapshot(victim) == before


def test_inside_refuses_paths_and_links_that_leave_the_run_directory(tmp_path):
    root = tmp_path / "run"
    root.mkdir()
    assert inside(root, root / "sweeps" / "paper") == root / "sweeps" / "paper"
    for bad in (root / ".." / "x", tmp_path / "elsewhere", Path("/etc/passwd"), root / "a" / ".." / ".." / "b"):
        with pytest.raises(ValueError, match="outside the run directory"):
            inside(root, bad)
    os.symlink(tmp_path, root / "link")
    with pytest.raises(ValueError, match="outside the run directory"):
        inside(root, root / "link" / "file.json")


def test_force_removes_a_chunks_link_not_what_it_points_to(tmp_path, victim):
    run = tmp_path / "run"
    run.mkdir()
    os.symlink(victim / "chunks", run / "chunks")
    before = _snapshot(victim)
    done = rb.run_sweep(CFG, out=run, force=True)
    assert done.complete and not (run / "chunks").is_symlink()
    assert _snapshot(victim) == before


# ---------------------------------------------------------------------------
# one writer per run directory
# ---------------------------------------------------------------------------

_HOLDER = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from pmbc import robustness as rb
    from pmbc.robustness.store import run_lock
    out, go = Path(sys.argv[1]), Path(sys.argv[2])
    cfg = rb.SweepConfig(samples=60, chunk_size=20, seed=2, worst_case=False)
    with run_lock(out):
        print("locked", flush=True)
        while not go.exists():
            time.sleep(0.05)
        rb.run_sweep(cfg, out=out)
""")


def test_a_second_process_on_a_locked_directory_exits_2_and_the_first_finishes_intact(finished, tmp_path):
    _, ref_table = finished
    out, go = tmp_path / "run", tmp_path / "go"
    first = subprocess.Popen([sys.executable, "-c", _HOLDER, str(out), str(go)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        assert first.stdout.readline().strip() == "locked"
        cfg = tmp_path / "other.toml"
        cfg.write_text(SMALL_SWEEP)
        second = subprocess.run([sys.executable, "-m", "pmbc.reports.cli", "sweep", "--config", str(cfg),
                                 "--out", str(out), "--force", "--quiet"], capture_output=True, text=True,
                                timeout=300)
        assert second.returncode == 2, second.stderr
        lines = second.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in second.stderr
        assert str(out) in lines[0] and f"PID {first.pid}" in lines[0]
    finally:
        go.touch()
        first.wait(timeout=300)
    assert first.returncode == 0, first.stderr.read()
    RunStore.read(out).check_complete()
    assert_identical(ref_table, RunStore.read(out).load_table())


def test_the_lock_is_reentrant_in_one_process_and_released_after(tmp_path):
    with run_lock(tmp_path / "d"):
        with run_lock(tmp_path / "d"):
            pass
        assert rb.run_sweep(CFG.with_overrides(samples=20), out=tmp_path / "d").complete
    from pmbc.robustness.store import holds_lock

    assert not holds_lock(tmp_path / "d")


def test_runstore_open_needs_the_lock(tmp_path):
    with pytest.raises(RuntimeError, match="run_lock"):
        RunStore.open(tmp_path / "d", config={}, config_hash="0" * 64, n_chunks=1)


# ---------------------------------------------------------------------------
# bounded resources and one meaning of --jobs
# ---------------------------------------------------------------------------


def test_jobs_means_the_same_everywhere():
    assert resolve_jobs(-1) == usable_cores()
    assert resolve_jobs(1) == 1
    with pytest.warns(UserWarning, match="usable cores"):
        assert resolve_jobs(usable_cores() + 1) == usable_cores()
    assert resolve_jobs(usable_cores() + 1, remote=True) == usable_cores() + 1
    for bad, word in ((0, "n_jobs = 0"), (-2, r"\[-1, 1024\]"), (5000, r"\[-1, 1024\]")):
        with pytest.raises(ValueError, match=word):
            resolve_jobs(bad)


def test_more_jobs_than_chunks_start_no_idle_workers(tmp_path):
    run = rb.run_sweep(CFG.with_overrides(samples=20), out=tmp_path / "d", n_jobs=-1)
    assert _manifest(tmp_path / "d")["runs"][-1]["n_jobs"] == 1 and run.complete


def _write(tmp_path: Path, name: str, text: str) -> str:
    p = tmp_path / name
    p.write_text(text)
    return str(p)


CLI_CASES = {
    "sweep_resume_and_force": (lambda t: ["sweep", "--out", str(t / "r"), "--resume", "--force"], "--resume and --force"),
    "sweep_out_empty": (lambda t: ["sweep", "--out", ""], "--out"),
    "sweep_jobs_0": (lambda t: ["sweep", "--out", str(t / "r"), "--jobs", "0"], "n_jobs = 0"),
    "sweep_jobs_negative": (lambda t: ["sweep", "--out", str(t / "r"), "--jobs", "-3"], "n_jobs"),
    "sweep_jobs_above_limit": (lambda t: ["sweep", "--out", str(t / "r"), "--jobs", "100000"], "1024"),
    "sweep_chunk_size_above_limit": (lambda t: ["sweep", "--out", str(t / "r"), "--config",
                                                _write(t, "s.toml", "[sweep]\nchunk_size = 1000000\n")],
                                     "chunk_size"),
    "sweep_out_is_a_file": (lambda t: ["sweep", "--out", _write(t, "f", "x")], "not a directory"),
    "study_resume_and_force": (lambda t: ["study", "--out", str(t / "r"), "--resume", "--force"],
                               "--resume and --force"),
    "study_out_empty": (lambda t: ["study", "--out", ""], "--out"),
    "study_jobs_0": (lambda t: ["study", "--out", str(t / "r"), "--jobs", "0"], "jobs = 0"),
    "study_grid_points_above_limit": (lambda t: ["study", "--out", str(t / "r"), "--config",
                                                 _write(t, "g.toml", "[tuning]\ngrid_points = 100000000\n")],
                                      "grid_points = 100000000"),
    "config_grid_points_above_limit": (lambda t: ["config", "--check",
                                                  _write(t, "g.toml", "[tuning]\ngrid_points = 100000000\n")],
                                       "10000"),
    "tune_out_empty": (lambda t: ["tune", "--out", ""], "--out"),
    "reproduce_out_empty": (lambda t: ["reproduce", "--out", ""], "--out"),
    "identify_dev_zero": (lambda t: ["identify", "/dev/zero", "--out", str(t / "i")], "not a regular file"),
    "identify_directory": (lambda t: ["identify", str(t), "--out", str(t / "i")], "directory"),
    "report_no_study": (lambda t: ["report", str(t)], "no study.json"),
}


@pytest.mark.parametrize("case", list(CLI_CASES))
def test_every_bad_input_is_one_line_exit_2(tmp_path, capsys, case):
    argv, needle = CLI_CASES[case]
    err = _one_line_exit_2(capsys, argv(tmp_path))
    assert needle in err


def test_a_fifo_is_refused_without_hanging(tmp_path, capsys):
    fifo = tmp_path / "frf.csv"
    os.mkfifo(fifo)
    assert "not a regular file" in _one_line_exit_2(capsys, ["identify", str(fifo), "--out", str(tmp_path / "i")])


def test_an_frf_above_the_size_limit_is_refused(tmp_path, capsys, monkeypatch):
    from pmbc.reports import frf_io

    monkeypatch.setattr(frf_io, "MAX_FRF_BYTES", 64)
    f = tmp_path / "big.csv"
    f.write_text("freq_hz,re,im\n" + "1.0,1.0,0.0\n" * 20)
    err = _one_line_exit_2(capsys, ["identify", str(f), "--out", str(tmp_path / "i")])
    assert "more than the limit of 64 bytes" in err


def test_tune_checks_its_out_before_computing(tmp_path, capsys, monkeypatch):
    from pmbc.reports import cmd_tune

    def never(*a, **k):
        raise AssertionError("tune ran before --out was checked")

    monkeypatch.setattr(cmd_tune, "tune", never)
    monkeypatch.setattr(cmd_tune, "tune_robust", never)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    err = _one_line_exit_2(capsys, ["tune", "--out", str(blocker / "sub")])
    assert "output directory" in err or "not a directory" in err
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if os.access(ro, os.W_OK):  # root ignores the mode bits
            return
        assert "writable" in _one_line_exit_2(capsys, ["tune", "--out", str(ro)])
    finally:
        ro.chmod(0o700)


def test_a_newline_in_a_string_is_written_as_valid_toml(tmp_path, capsys):
    try:
        import tomllib
    except ImportError:  # pragma: no cover
        import tomli as tomllib
    name = 'line one\nline "two" \\ $x$ \x7f'
    f = tmp_path / "s.toml"
    f.write_text(f"[study]\nname = {json.dumps(name)}\n")
    assert main(["config", "--check", str(f)]) == 0
    back = tomllib.loads(capsys.readouterr().out)
    assert back["study"]["name"] == name
    # and the check of the written file gives the same config again
    f2 = tmp_path / "s2.toml"
    assert main(["config", "--check", str(f)]) == 0
    f2.write_text(capsys.readouterr().out)
    assert main(["config", "--check", str(f2)]) == 0


# ---------------------------------------------------------------------------
# a finished study: verified by `pmbc report`, repaired stage by stage by --resume, status last
# ---------------------------------------------------------------------------


def _quick_study_config(out: Path):
    from pmbc import model
    from pmbc.reports.config import DesignsConfig, ShapingConfig, StudyConfig, TrackingConfig

    p = model.PAPER_DESIGN
    designs = DesignsConfig(nominal=False, robust=False,
                            custom=(("mine", model.Design(p.g * 0.8, p.r_c_over_r, p.alpha, p.c_t)),))
    cfg = StudyConfig(name="quick $\\frac{$ study", out=str(out), jobs=1, designs=designs)
    cfg = cfg.with_overrides(samples=120)
    # the run-directory rules are the subject here: no co-tuning, no robust shaping (they have their own tests)
    return replace(cfg, sweep=cfg.sweep.with_overrides(chunk_size=40, worst_case=False),
                   tracking=TrackingConfig(enabled=False), shaping=ShapingConfig(enabled=False))


@pytest.fixture(scope="module")
def study_dir(tmp_path_factory):
    from pmbc.reports.study import run_study

    out = tmp_path_factory.mktemp("study") / "run"
    run_study(_quick_study_config(out), progress=None)
    return out


def _strip_run(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k != "run"}


def _resume(d: Path) -> list[str]:
    from pmbc.reports.study import run_study

    lines: list[str] = []
    run_study(_quick_study_config(d), resume=True, progress=lines.append)
    return lines


def test_a_finished_study_is_complete_and_its_user_text_in_figures_is_plain(study_dir):
    man = json.loads((study_dir / "study.json").read_text())
    assert man["status"] == "complete" and set(man["stages"]) == {"plant", "reproduce", "tune", "shape", "sweep", "report"}
    assert set(man["stages"]["sweep"]["files"]) == {"sweeps/paper/summary.json", "sweeps/mine/summary.json"}


STUDY_DAMAGE = {
    # what to damage -> (damage, chunks recomputed per design, summaries recomputed)
    "chunk_deleted": (lambda d: (d / "sweeps/mine/chunks/chunk_000001.parquet").unlink(), {"mine": 1}, {"mine"}),
    "chunk_rewritten": (lambda d: _rewrite(d / "sweeps/paper/chunks/chunk_000002.parquet", lambda t: _set(
        t, "rms_error", t.column("rms_error").to_numpy() * 1.01)), {"paper": 1}, {"paper"}),
    "summary_deleted": (lambda d: (d / "sweeps/paper/summary.json").unlink(), {}, {"paper"}),
}


@pytest.mark.parametrize("damage", [pytest.param(k, marks=pytest.mark.slow) if k == "chunk_rewritten" else k
                                    for k in STUDY_DAMAGE])
def test_a_damaged_study_is_refused_by_report_and_repaired_by_resume(study_dir, tmp_path, capsys, damage):
    d = tmp_path / "run"
    shutil.copytree(study_dir, d)
    before = {n: json.loads((d / f"sweeps/{n}/summary.json").read_text()) for n in ("paper", "mine")}
    runs_before = {n: len(_manifest(d / "sweeps" / n)["runs"]) for n in ("paper", "mine")}
    do, recomputed, resummarised = STUDY_DAMAGE[damage]
    do(d)
    err = _one_line_exit_2(capsys, ["report", str(d)])
    assert "pmbc study --resume" in err
    lines = _resume(d)
    assert [line.split("]")[0] for line in lines if "] reused" in line] == ["[plant", "[tune", "[reproduce", "[shape"]
    for n in ("paper", "mine"):
        last = _manifest(d / "sweeps" / n)["runs"][-1]
        assert len(_manifest(d / "sweeps" / n)["runs"]) == runs_before[n] + 1
        assert last["computed"] == recomputed.get(n, 0), n
        after = json.loads((d / f"sweeps/{n}/summary.json").read_text())
        assert _strip_run(after) == _strip_run(before[n])
        if n not in resummarised:
            assert after == before[n], "an intact summary is reused as it was"
        RunStore.read(d / "sweeps" / n).check_complete()
    assert json.loads((d / "study.json").read_text())["status"] == "complete"
    assert main(["report", str(d)]) == 0


@pytest.mark.parametrize("name", ["plant.json", pytest.param("tuning.json", marks=pytest.mark.slow),
                                  pytest.param("reproduction.json", marks=pytest.mark.slow)])
def test_a_damaged_stage_file_is_recomputed_by_resume(study_dir, tmp_path, capsys, name):
    d = tmp_path / "run"
    shutil.copytree(study_dir, d)
    good = (d / name).read_text()
    (d / name).write_text(good.replace("1", "2", 1))
    assert "pmbc study --resume" in _one_line_exit_2(capsys, ["report", str(d)])
    lines = _resume(d)
    assert any("repairing" in line and name in line for line in lines)
    assert json.loads((d / name).read_text()) == json.loads(good)


def test_the_study_is_not_marked_complete_when_the_report_fails(study_dir, tmp_path, monkeypatch):
    from pmbc.reports import report

    d = tmp_path / "run"
    shutil.copytree(study_dir, d)

    def broken(run_dir, generated_at=None, progress=None, n_jobs=1):
        raise RuntimeError("renderer broke")

    monkeypatch.setattr(report, "write_report", broken)
    with pytest.raises(RuntimeError):
        _resume(d)
    man = json.loads((d / "study.json").read_text())
    assert man["status"] == "running" and "report" not in man["stages"]


def test_config_changes_names_what_differs_nested_and_stops_after_three():
    from pmbc.robustness.rundir import config_changes

    old = {"sweep": {"samples": 200, "seed": 0, "methods": ["a", "b"]}, "study": {"out": "x", "seed": 1}, "z": 1}
    new = {"sweep": {"samples": 300, "seed": 0, "methods": ["a"]}, "study": {"out": "y", "seed": 2}, "w": "t"}
    assert config_changes(old, old) == ""
    assert config_changes(old, new, ignore=("study.out",), limit=10) == (
        'study.seed 1 -> 2, sweep.methods ["a", "b"] -> ["a"], sweep.samples 200 -> 300, w (none) -> "t", '
        'z 1 -> (none)')
    assert config_changes(old, new) == (  # sorted keys, the first three, then how many more
        'study.out "x" -> "y", study.seed 1 -> 2, sweep.methods ["a", "b"] -> ["a"] and 3 more')
    assert config_changes({"k": "v" * 80}, {"k": 1}) == f'k "{"v" * 36}... -> 1'
