"""pmbc shape: the shaping.json contract, the comparison with eq. (5), one-line errors (exit 2)."""

import json

import numpy as np
import pytest

from pmbc import model
from pmbc.reports.cli import main

SMALL = ["--train", "40", "--fresh", "300", "--quiet"]


def _write(tmp_path, text):
    p = tmp_path / "shape.toml"
    p.write_text(text)
    return p


def test_contract_and_eq5_relation(tmp_path):
    cfg = _write(tmp_path, "[uncertainty]\ngain_factor = 1.0\n[shaping]\nseed = 2\n")
    assert main(["shape", "--config", str(cfg), "--out", str(tmp_path), *SMALL]) == 0
    d = json.loads((tmp_path / "shaping.json").read_text())
    assert d["loop"] == "open" and d["objective"] == "worst" and d["error"] == "shape"
    assert d["train"] == {"n": 40, "n_used": 40, "n_dropped_unstable": 0, "source": "draws", "seed": 2}
    assert d["scan"] == {"frequency_hz": 40.0, "amplitude": 5.5e-6, "max_harmonic": 127}
    h = d["harmonics"]
    assert [x["order"] for x in h] == list(range(1, 128, 2))
    c = lambda key: np.array([complex(*x[key]) for x in h])  # noqa: E731
    np.testing.assert_allclose(c("target"), model.triangle_harmonics(model.PAPER_SCAN), rtol=1e-15)
    np.testing.assert_allclose(c("nominal_inverse"), c("target") / c("nominal_response"), rtol=1e-12)
    # the nominal response is the paper tube's G_dq (independent: python-control)
    G = model.ClosedLoop(model.PAPER_TUBE, model.Rational.of([0.0], [1.0]), 1).to_control("open_d")
    w = 2 * np.pi * 40.0 * np.arange(1, 128, 2)
    np.testing.assert_allclose(c("nominal_response"), G(1j * w), rtol=1e-9)
    f = d["fresh"]
    assert f["n"] == 300 and f["robust"]["max"] < f["eq5"]["max"] / 3
    assert d["solver"]["name"] == "CLARABEL" and d["solver"]["status"] == "optimal"


def test_paper_loop_and_flags(tmp_path, capsys):
    assert main(["shape", "--loop", "paper", "--objective", "cvar", "--error", "absolute", "--train", "30",
                 "--fresh", "100", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "closed loop" in out and "eq. (5)" in out and "robust" in out
    d = json.loads((tmp_path / "shaping.json").read_text())
    assert d["loop"]["g"] == 1.6 and d["loop"]["feedback_sign"] == 1
    assert d["objective"] == "cvar" and d["error"] == "absolute"


def test_design_file_and_bound(tmp_path):
    design = tmp_path / "design.json"
    design.write_text(json.dumps({"design": {"g": 1.6, "r_c_over_r": 40.0, "alpha": 10.0}}))
    cfg = _write(tmp_path, "[shaping]\nmax_charge = 5e-6\nerror = \"absolute\"\n")
    assert main(["shape", "--loop", str(design), "--config", str(cfg), "--out", str(tmp_path), *SMALL]) == 0
    d = json.loads((tmp_path / "shaping.json").read_text())
    (c,) = d["constraints"]
    assert c["name"] == "peak_charge" and c["bound"] == 5e-6 and c["value"] <= 5e-6 * (1 + 1e-7)


@pytest.mark.parametrize("toml, args, match", [
    ("[shaping]\nobjective = \"best\"\n", [], "objective"),
    ("[shaping]\nsource = \"grid\"\n", [], "source"),
    ("[shapeing]\n", [], "shapeing"),
    ("[shaping]\nmax_charge = 1e-12\n", [], "infeasible.*peak_charge"),
    # a name that is neither open, paper nor a file says so (not a bare "No such file")
    ("", ["--loop", "nosuch.json"], "--loop = 'nosuch.json' is neither open, paper nor an existing design file"),
    ("", ["--loop", "."], "--loop = '.' is neither open, paper nor an existing design file"),
    ("[shaping]\nloop = \"nothere.json\"\n", [], r":2: shaping.loop = 'nothere.json' is neither open, paper"),
    # a count names where it came from: the flag, or the config's line
    ("", ["--train", "0"], r"error: --train = 0 is not allowed"),
    ("[shaping]\nfresh = -5\n", ["--fresh", "0"], r"error: --fresh = 0 is not allowed"),  # the flag wins
    ("[shaping]\nseed = -1\n", [], r":2: \[shaping\] seed = -1 is not allowed"),
])
def test_errors_are_one_line_exit_2(tmp_path, capsys, toml, args, match):
    cfg = _write(tmp_path, toml)
    assert main(["shape", "--config", str(cfg), "--out", str(tmp_path), "--train", "10", "--fresh", "10",
                 *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("pmbc shape: error:")
    import re
    assert re.search(match, err)
    assert not (tmp_path / "shaping.json").exists()


def test_box_and_draws_with_a_design_file_named_in_the_config(tmp_path):
    (tmp_path / "d.json").write_text(json.dumps({"g": 1.6, "r_c_over_r": 40.0, "alpha": 10.0}))
    cfg = _write(tmp_path, "[shaping]\nsource = \"both\"\nloop = \"d.json\"\n"
                           "[scenarios]\npoints_per_axis = 2\ngain_factor = [0.9, 1.1]\n")
    assert main(["shape", "--config", str(cfg), "--out", str(tmp_path), "--train", "10", "--fresh", "50",
                 "--quiet"]) == 0
    d = json.loads((tmp_path / "shaping.json").read_text())
    assert d["train"]["n"] == 10 + 8 and d["train"]["source"] == "both"
    assert d["loop"]["alpha"] == 10.0
