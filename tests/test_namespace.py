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
