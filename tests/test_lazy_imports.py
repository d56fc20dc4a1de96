"""Lazy names (model/_lazy.py): a sweep worker's imports stay small, every public name still resolves.

The reference is the defining module itself: each lazy name of ``pmbc``,
``pmbc.model`` and ``pmbc.robustness`` must be the very object the module
that defines it holds, and appear in ``dir()``.
"""

from __future__ import annotations

import importlib
import json
import subprocess
import sys

import pytest

HEAVY = ("pandas", "scipy.optimize", "scipy.stats", "scipy.fft", "casadi", "cvxpy", "pmbc.tuning",
         "pmbc.model.identify", "pmbc.robustness.summary", "pmbc.robustness.certify")


def _in_a_fresh_interpreter(code: str):
    """Run ``code`` in a new Python process; the JSON value its last output line prints."""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


#: a small stored sweep without the analyses (both summary tests run on one)
_SMALL = dict(samples=64, chunk_size=32, worst_case=False, sensitivity=False)


@pytest.fixture
def small_run(tmp_path):
    from pmbc import robustness as rb

    cfg = rb.SweepConfig(**_SMALL)
    return cfg, rb.run_sweep(cfg, out=tmp_path / "run")


def test_a_sweep_worker_imports_none_of_the_summary_or_tuning_stack():
    # what a loky worker does before its first chunk: unpickle compute_chunk and sample a default chunk
    code = ("import json, sys\n"
            "from pmbc.robustness.sweep import compute_chunk\n"
            "from pmbc.robustness.uncertainty import DEFAULT_UNCERTAINTY\n"
            "DEFAULT_UNCERTAINTY.sample_chunk(0, 8, 8, seed=0)\n"
            f"print(json.dumps([m for m in {list(HEAVY)!r} if m in sys.modules]))\n")
    assert _in_a_fresh_interpreter(code) == []


def test_a_summary_pass_in_a_worker_imports_none_of_the_search_stack(tmp_path, small_run):
    # what a loky worker does for one of summarise's passes over a stored run: unpickle the table and
    # summary._group_outcomes, then read the chunk files (scipy.stats and scipy.optimize once cost it 0.8 s)
    import pickle

    from pmbc.robustness.sample_columns import _Gather, _Table

    cfg, run = small_run
    tab = _Table(run, cfg.methods, ())
    job = tmp_path / "pass.pkl"
    job.write_bytes(pickle.dumps((tab, [_Gather(tab, "rms_error", "shaping")])))
    code = ("import json, pickle, sys\n"
            f"tab, group = pickle.loads(open({str(job)!r}, 'rb').read())\n"
            "from pmbc.robustness.summary import _group_outcomes\n"
            "i, out = _group_outcomes(tab, (0, group))\n"
            "assert out[0]['quantiles']['n'] > 0\n"
            "print(json.dumps([m for m in ('scipy.optimize', 'scipy.stats') if m in sys.modules]))\n")
    assert _in_a_fresh_interpreter(code) == []


def test_a_summary_without_the_sobol_analysis_does_not_import_scipy_stats(small_run):
    # summarise_run imports robustness.sensitivity (scipy.stats: 0.5 s in a fresh process) only to run
    # the analysis; the Monte-Carlo statistics themselves need none of it
    _, run = small_run
    code = ("import json, sys\n"
            "from pmbc import robustness as rb\n"
            f"cfg = rb.SweepConfig(**{_SMALL!r})\n"
            f"run = rb.run_sweep(cfg, out={str(run.store.path)!r}, resume=True)\n"
            "s = rb.summarise_run(run, cfg, rb.DEFAULT_UNCERTAINTY)\n"
            f"assert s['samples'] == {_SMALL['samples']} and 'sensitivity' not in s\n"
            "print(json.dumps('scipy.stats' in sys.modules))\n")
    assert _in_a_fresh_interpreter(code) is False


@pytest.mark.parametrize("package", ["pmbc", "pmbc.model", "pmbc.robustness"])
def test_every_public_name_resolves_to_its_defining_object(package):
    mod = importlib.import_module(package)
    listed = set(dir(mod))
    for name in mod.__all__:
        value = getattr(mod, name)
        assert name in listed, (package, name)
        home = getattr(value, "__module__", None)
        if isinstance(value, type(mod)):
            assert value is importlib.import_module(value.__name__)
        elif home and home.startswith("pmbc") and hasattr(importlib.import_module(home), name):
            assert getattr(importlib.import_module(home), name) is value, (package, name)


def test_an_unknown_name_is_an_attribute_error_naming_it():
    import pmbc.robustness as rb

    with pytest.raises(AttributeError, match="no attribute 'summarize'"):
        rb.summarize  # noqa: B018


def test_a_command_builds_only_its_own_parser():
    # `pmbc sweep` used to import all nine command modules to build its parser: the tuner, CasADi and
    # matplotlib included, 3.8 s against 0.9 s for the sweep's own module
    code = ("import contextlib, io, json, sys\n"
            "from pmbc.reports.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()) as help_text, contextlib.suppress(SystemExit):\n"
            "    main(['sweep', '--help'])\n"
            "assert '--samples' in help_text.getvalue()\n"
            "print(json.dumps([m for m in ('casadi', 'cvxpy', 'matplotlib', 'pmbc.tuning', 'pmbc.reports.cmd_study')\n"
            "                  if m in sys.modules]))\n")
    assert _in_a_fresh_interpreter(code) == []


@pytest.mark.parametrize("argv", [["--help"], ["-h", "sweep"]])
def test_the_top_level_help_still_lists_every_command(capsys, argv):
    from pmbc.reports.cli import COMMANDS, main

    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 0
    text = capsys.readouterr().out
    assert all(f"    {name}" in text for name in COMMANDS), text
