"""``pmbc sweep``: run directory, summary.json, readable output and one-line errors (exit 2)."""

from __future__ import annotations

import json

import pytest

from pmbc.reports.cli import main

SMALL = """
[sweep]
samples = 48
chunk_size = 16
seed = 3
worst_case_budget = 45
"""


def _strict_json(path):
    def reject(c):
        raise ValueError(f"non-standard JSON constant {c}")
    return json.loads(path.read_text(), parse_constant=reject)


@pytest.fixture
def config(tmp_path):
    p = tmp_path / "sweep.toml"
    p.write_text(SMALL)
    return p


def test_sweep_writes_run_directory_and_summary(tmp_path, config, capsys):
    out = tmp_path / "run"
    assert main(["sweep", "--config", str(config), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    for word in ("shaping", "feedback_shaping", "P(unstable)", "worst case", "summary.json"):
        assert word in text
    s = _strict_json(out / "summary.json")
    assert s["samples"] == 48 and set(s["per_method"]) == {"shaping", "feedback_shaping", "feedback_raw",
                                                            "feedback_shaping_calibrated", "open_loop_raw"}
    assert s["run"]["computed_chunks"] == 3 and s["run"]["complete"]
    assert s["worst_case"]
    m = _strict_json(out / "manifest.json")
    assert m["status"] == "complete" and m["config_hash"] == s["run"]["config_hash"]
    assert len(list((out / "chunks").glob("*.parquet"))) == 3


def test_resume_reuses_every_chunk_and_overrides_apply(tmp_path, config, capsys):
    out = tmp_path / "run"
    args = ["sweep", "--config", str(config), "--out", str(out), "--quiet", "--no-worst-case", "--seed", "9"]
    assert main(args) == 0
    assert main(args + ["--resume"]) == 0
    s = _strict_json(out / "summary.json")
    assert s["run"]["computed_chunks"] == 0 and s["run"]["skipped_chunks"] == 3
    assert "worst_case" not in s
    assert _strict_json(out / "manifest.json")["config"]["sweep"]["seed"] == 9
    assert capsys.readouterr().out.strip().startswith("wrote")


def _error(capsys, argv):
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1, err
    assert err.startswith("pmbc sweep: error:")
    return err


@pytest.mark.parametrize("toml, fragment", [
    ('[uncertainty.gain_factr]\ndistribution = "uniform"\nlow = 0.8\nhigh = 1.2\n', "did you mean 'gain_factor'"),
    ('[uncertainty.gain_factor]\ndistribution = "uniform"\nlow = 1.2\nhigh = 0.8\n', "inverted"),
    ("[sweep]\nsamples = 0\n", "samples = 0"),
    ('[uncertainty.gain_factor]\ndistribution = "normal"\nmean = 1.0\nstd = -0.05\n', "std = -0.05"),
    ("[sweeep]\nsamples = 10\n", "did you mean [sweep]"),
    ("[sweep]\nsamples = \n", "not valid TOML"),
    ("[sweep]\nfeedback_sign = 2\n", "feedback_sign"),
])
def test_bad_configs_give_one_line_and_exit_2(tmp_path, capsys, toml, fragment):
    p = tmp_path / "bad.toml"
    p.write_text(toml)
    err = _error(capsys, ["sweep", "--config", str(p), "--out", str(tmp_path / "o"), "--quiet"])
    assert fragment in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("argv, fragment", [
    (["--samples", "0"], "samples = 0"),
    (["--jobs", "0"], "n_jobs = 0"),
    (["--config", "/nonexistent/sweep.toml"], "does not exist"),
])
def test_bad_flags(tmp_path, capsys, argv, fragment):
    err = _error(capsys, ["sweep", "--out", str(tmp_path / "o"), "--quiet"] + argv)
    assert fragment in err


def test_resume_with_another_config_is_refused_naming_what_changed(tmp_path, config, capsys):
    out = tmp_path / "run"
    assert main(["sweep", "--config", str(config), "--out", str(out), "--quiet", "--no-worst-case"]) == 0
    first = _strict_json(out / "manifest.json")["config_hash"]
    err = _error(capsys, ["sweep", "--config", str(config), "--out", str(out), "--quiet", "--resume",
                          "--seed", "4", "--no-worst-case"])
    seed = _strict_json(out / "manifest.json")["config"]["sweep"]["seed"]
    assert first and f"another config (sweep.seed {seed} -> 4)" in err and "--out" in err
    err = _error(capsys, ["sweep", "--config", str(config), "--out", str(out), "--quiet"])
    assert "--resume" in err


def test_a_directory_that_is_not_a_sweep_is_refused_untouched_unless_forced(tmp_path, config, capsys):
    # the same rule as `pmbc study`: --out ~ or --out . must not scatter a sweep among the user's files
    out = tmp_path / "mine"
    (out / "chunks").mkdir(parents=True)
    (out / "chunks" / "notes.txt").write_text("mine")
    (out / "summary.json").write_text('{"mine": 1}')
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    err = _error(capsys, ["sweep", "--config", str(config), "--out", str(out), "--quiet", "--no-worst-case"])
    assert "not a pmbc sweep directory" in err and "'chunks' and 1 more" in err and "--force" in err
    after = sorted(p.relative_to(out) for p in out.rglob("*") if p.name != ".pmbc-lock")
    assert after == before and (out / "summary.json").read_text() == '{"mine": 1}'
    assert main(["sweep", "--config", str(config), "--out", str(out), "--quiet", "--no-worst-case",
                 "--force"]) == 0
    assert (out / "chunks" / "notes.txt").read_text() == "mine"  # --force removes a sweep's files only
    assert _strict_json(out / "manifest.json")["status"] == "complete"
    empty = tmp_path / "empty"
    empty.mkdir()  # an empty directory made beforehand is a new run directory
    assert main(["sweep", "--config", str(config), "--out", str(empty), "--quiet", "--no-worst-case"]) == 0


def test_config_errors_name_the_line(tmp_path, capsys):
    f = tmp_path / "sweep.toml"
    f.write_text("[sweep]\nseed = 1\nsampels = 10\n")
    assert main(["sweep", "--config", str(f), "--out", str(tmp_path / "o")]) == 2
    assert "sweep.toml:3" in capsys.readouterr().err


@pytest.mark.parametrize("lower, upper, says", [
    (0.8328, 0.8412, "k* < 1: a tube of the box has an unstable loop (the destabilising tube)"),
    (2.0, None, "k* >= 1: proven stable for every tube of the box"),
    (1.0, 1.01, "k* >= 1: proven stable for every tube of the box"),
    (0.6, None, "not proven stable over the whole box, nor shown unstable in it"),
    (0.95, 1.2, "not proven stable over the whole box, nor shown unstable in it"),
])
def test_summary_states_what_the_margin_bounds_prove_about_the_box(lower, upper, says):
    """The box is k* = 1: lower >= 1 proves it stable, upper < 1 holds an unstable tube, else neither (the
    old line said "k* > 1: stable for every tube of the box" beside k* = 0.83)."""
    from pmbc.reports.cmd_sweep import format_summary

    text = format_summary({"samples": 1, "methods": [], "per_method": {},
                           "stability_margin": {"lower": lower, "upper": upper, "status": "converged"}})
    line = next(t for t in text.splitlines() if t.startswith("certified robust stability margin"))
    assert says in line, line
    assert ("stable for every tube" in line) == (lower >= 1), line
