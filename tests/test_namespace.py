"""A user's own model.py, tuning.py and reports.py do not shadow pmbc (issue 10)."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent("""
    import json
    import model, tuning, reports            # the user's own modules, next to the script
    import pmbc
    from pmbc.robustness import SweepConfig, Uncertainty, run_sweep
    assert model.MINE and tuning.MINE and reports.MINE
    spec = pmbc.TuningSpec(n_starts=1)
    res = pmbc.tune(pmbc.PAPER_TUBE, spec)
    cfg = SweepConfig(samples=16, chunk_size=8, seed=3)
    run = run_sweep(cfg, Uncertainty.only(resonance_factor=pmbc.robustness.Uniform(0.98, 1.02)),
                    out=None, n_jobs=1, progress=False)
    print(json.dumps({"file": pmbc.__file__, "model": pmbc.model.__name__, "verified": bool(res.verified),
                      "stable": bool(res.verification.stable), "n": int(len(run.table()))}))
""")


@pytest.mark.slow
def test_import_pmbc_next_to_a_users_model_tuning_and_reports(tmp_path):
    for name in ("model", "tuning", "reports"):
        (tmp_path / f"{name}.py").write_text("MINE = True\n")
    (tmp_path / "script.py").write_text(SCRIPT)
    proc = subprocess.run([sys.executable, "script.py"], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["model"] == "pmbc.model" and str(tmp_path) not in out["file"]
    assert out["stable"] and out["n"] > 0


def test_bare_names_are_not_importable_from_pmbc_users_directory(tmp_path):
    (tmp_path / "model.py").write_text("MINE = True\n")
    code = "import model, pmbc.model as pm; print(model.MINE, pm.__name__, pm.Tube.__module__)"
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split() == ["True", "pmbc.model", "pmbc.model.params"]


# --------------------------------------------------------------------------
# results that pandas and notebooks take as they are
# --------------------------------------------------------------------------

import math  # noqa: E402

import numpy as np  # noqa: E402

from pmbc import model  # noqa: E402


def _loop(factors=None):
    K = model.controller(model.PAPER_DESIGN, model.PAPER_PHYSICAL)
    tube = model.PAPER_TUBE if factors is None else model.PAPER_TUBE.perturbed(gain_factor=np.asarray(factors))
    return model.ClosedLoop(tube, K, sign=1)


def test_scalar_loop_gives_python_bool_and_float():
    loop = _loop()
    m = loop.metrics()
    assert type(loop.stable) is bool and type(m.stable) is bool
    assert type(m.damping_db) is float and type(m.max_real_pole) is float
    r = repr(m)
    assert len(r.splitlines()) <= 8 and "np." not in r and "stable=True" in r


def test_to_frame_dtypes_numbers_and_median():
    # one tube destabilised (twice the gain) so that NaN figures appear
    loop = _loop([0.9, 1.0, 2.0])
    m = loop.metrics()
    df = m.to_frame()
    assert len(df) == 3
    assert df["stable"].dtype == bool and df["sign"].dtype.kind == "i"
    assert all(df[c].dtype == np.float64 for c in df.columns
               if c not in ("stable", "sign", "n_gain_crossovers", "n_phase_crossovers"))
    # values equal the batched arrays (reference: the metrics object itself and the poles)
    np.testing.assert_array_equal(df["stable"].to_numpy(), np.all(np.asarray(loop.poles).real < 0, axis=1))
    np.testing.assert_array_equal(df["damping_db"].to_numpy(), np.asarray(m.damping_db, float))
    med = df.median(numeric_only=False)
    stable_rows = df[df["stable"]]
    assert med["max_real_pole"] == np.median(np.asarray(m.max_real_pole))
    assert math.isclose(stable_rows["damping_db"].median(), np.nanmedian(np.asarray(m.damping_db)))
    assert not df["stable"].all() and df.loc[~df["stable"], "damping_db"].isna().all()
    assert len(repr(m).splitlines()) <= 8


def test_sweep_to_frame_and_summary_frames_keep_numbers():
    from pmbc import robustness as rb

    cfg = rb.SweepConfig(samples=24, chunk_size=8, seed=5, methods=("shaping", "feedback_shaping"))
    # gain drift up to 2.2x destabilises some loops (paper tube: unstable above ~1.8x)
    u = rb.Uncertainty.only(gain_factor=rb.Uniform(0.8, 2.2))
    run = rb.run_sweep(cfg, u, out=None, n_jobs=1, progress=False)
    df = run.to_frame()
    assert len(df) == 24 * 2
    assert df["stable"].dtype == bool and df["method"].dtype.name == "category"
    assert df["max_real_pole"].dtype == np.float64
    df.select_dtypes("number").median()  # must not raise on any numeric column
    summary = run.summary(worst_case=False)
    assert summary == rb.summarise_run(run, cfg, u, worst_case=False)
    st = rb.stability_frame(summary)
    fb = df[df["method"] == "feedback_shaping"]
    n_unstable = int((fb["status"] == rb.STATUS_UNSTABLE).sum())
    assert 0 < n_unstable < 24 and st.loc["feedback_shaping", "n_unstable"] == n_unstable
    assert st.loc["feedback_shaping", "p_unstable"] == pytest.approx(n_unstable / 24, rel=1e-15)
    assert st.dtypes["p_unstable"] == np.float64
    q = rb.summary_frame(summary)
    ok = fb.loc[fb["status"] == rb.STATUS_OK, "damping_db"].to_numpy()
    assert q.loc[("feedback_shaping", "damping_db"), "n"] == ok.size
    assert all(q[c].dtype == np.float64 for c in q.columns if c != "n")
    assert q.loc[("feedback_shaping", "damping_db"), "mean"] == pytest.approx(ok.mean(), rel=1e-12)


@pytest.mark.slow
def test_dask_backend_from_a_script_without_main_guard(tmp_path):
    (tmp_path / "script.py").write_text(textwrap.dedent("""
        from pmbc import robustness as rb
        cfg = rb.SweepConfig(samples=16, chunk_size=8, seed=1)
        run = rb.run_sweep(cfg, rb.Uncertainty(), out=None, n_jobs=2, backend="dask", progress=False)
        print("rows", len(run.table()))
    """))
    proc = subprocess.run([sys.executable, "script.py"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    from pmbc import robustness as rb

    assert proc.stdout.split()[-2:] == ["rows", str(16 * len(rb.METHODS))]


def test_progress_bar_shows_in_a_notebook_and_not_in_a_log(monkeypatch):
    from pmbc.robustness import sweep

    class Shell:
        config = {"IPKernelApp": {"connection_file": "kernel.json"}}

    class FakeIPython:
        @staticmethod
        def get_ipython():
            return Shell()

    monkeypatch.setattr(sys.stderr, "isatty", lambda: False, raising=False)
    monkeypatch.delitem(sys.modules, "IPython", raising=False)
    assert sweep._progress(10, 0, None).disable  # a log: no bar
    monkeypatch.setitem(sys.modules, "IPython", FakeIPython)
    assert not sweep._progress(10, 0, None).disable  # a Jupyter kernel: a bar
    assert sweep._progress(10, 0, False).disable  # asked off


def test_summary_frame_turns_json_specials_back_into_numbers():
    from pmbc import robustness as rb

    q = {"n": 3, "mean": None, "median": "inf", "p05": "-inf", "p95": 2.5}
    summary = {"per_method": {"shaping": {
        "n": 4, "n_ok": 3, "n_unstable": 0, "n_failed": 1,
        "p_unstable": {"k": 0, "n": 3, "estimate": 0.0, "wilson95": [0.0, 0.5]},
        "quantiles": {"rms_error": q}}}}
    df = rb.summary_frame(summary)
    row = df.loc[("shaping", "rms_error")]
    assert row["median"] == math.inf and row["p05"] == -math.inf and math.isnan(row["mean"]) and row["p95"] == 2.5
    assert df["n"].dtype.kind == "i" and df["median"].dtype == np.float64
    st = rb.stability_frame(summary)
    assert st.loc["shaping", "p_unstable_hi"] == 0.5 and st["n_failed"].dtype.kind == "i"
    with pytest.raises(ValueError, match="per_method"):
        rb.summary_frame({"samples": 3})


def test_the_cli_and_the_reports_give_the_installed_version():
    # reports.__version__ was once typed in ("0.1.0"): 'pmbc --version' and every report footer would
    # have kept it through a release
    from importlib.metadata import version

    from pmbc import reports

    assert reports.__version__ == version("pmbc")
