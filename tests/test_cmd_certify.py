"""``pmbc certify``: certificate.json by the contract of issue 14, readable output, one-line errors (exit 2)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pmbc import model
from pmbc.reports.cli import main


def _strict_json(path):
    def reject(c):
        raise ValueError(f"non-standard JSON constant {c}")
    return json.loads(path.read_text(), parse_constant=reject)


def test_paper_design_certificate(tmp_path, capsys):
    out = tmp_path / "cert"
    assert main(["certify", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "robust stability margin k*" in text and "destabilising tube" in text and "certificate.json" in text
    # k* < 1 (asserted below from the document): the lines say so, and no worst margin of an unstable box
    assert "k* < 1: a tube of the box has an unstable loop" in text and "stable for every tube" not in text
    assert "worst modulus margin  none: the unscaled box holds an unstable loop" in text
    d = _strict_json(out / "certificate.json")
    assert set(d) == {"design", "plant", "box", "nominal", "stability_margin", "worst_case", "method", "seconds"}
    assert d["design"]["name"] == "paper" and d["design"]["g"] == 1.6 and d["design"]["sign"] == 1
    # the tube certified: Table 1 of the paper, no piston term
    assert d["plant"]["empirical"] == {"K": 2.3768e6, "a1": 46.211, "a2": 2.9157e7, "d": 0.029854}
    assert d["plant"]["piston_pole"] is None and d["plant"]["displacement_gain"] == 1.0
    s = d["stability_margin"]
    assert s["status"] == "converged" and s["lower"] <= s["upper"] <= s["lower"] / 0.99
    assert s["upper"] < 1  # the paper's design does not hold over the default box
    # the destabilising tube is unstable by the model's poles
    t = s["destabilising"]
    tube = model.PAPER_TUBE.perturbed(resonance_factor=t["resonance_factor"], gain_factor=t["gain_factor"],
                                      damping_factor=t["damping_factor"], piston_pole=t["piston_pole"])
    loop = model.ClosedLoop(tube, model.controller(model.PAPER_DESIGN, model.PAPER_PHYSICAL), 1)
    assert not loop.stable
    assert max(p[0] for p in s["poles_at_destabilising"]) == pytest.approx(np.max(loop.poles.real), rel=1e-6)
    assert d["worst_case"]["modulus_margin"] == {"lower": 0.0, "attained": 0.0, "at": t}
    assert d["worst_case"]["damping_db"]["lower"] == "-inf"


def test_design_file_and_study_config(tmp_path, capsys):
    design = tmp_path / "wide.toml"
    design.write_text("[design]\ng = 1.6\nr_c_over_r = 10.0\nalpha = 10.0\n")
    cfg = tmp_path / "study.toml"
    cfg.write_text("[uncertainty]\npiston_pole = \"none\"\n[uncertainty.gain_factor]\n"
                   "distribution = \"uniform\"\nlow = 0.9\nhigh = 1.1\n")
    out = tmp_path / "o"
    assert main(["certify", "--config", str(cfg), "--design", str(design), "--out", str(out), "--tol", "0.02"]) == 0
    d = _strict_json(out / "certificate.json")
    assert d["design"]["name"] == "wide" and d["design"]["r_c_over_r"] == 10.0
    assert set(d["box"]) == {"resonance_factor", "gain_factor", "damping_factor"}
    assert d["box"]["gain_factor"] == [0.9, 1.1] and d["nominal"]["piston_pole"] is None
    s = d["stability_margin"]
    assert s["lower"] > 1 and (s["upper"] is None or s["upper"] - s["lower"] <= 0.02 * s["upper"])
    for w in d["worst_case"].values():
        assert w["lower"] <= w["attained"]
    text = capsys.readouterr().out
    assert "k* >= 1: proven stable for every tube of the box" in text
    w = d["worst_case"]["modulus_margin"]
    assert f"worst modulus margin  in [{w['lower']:.4g}, {w['attained']:.4g}]" in text


def test_tracking_design_file_is_certified_with_both_loops_closed(tmp_path, capsys):
    from tests.test_robustness_certify import TRACKING, _closed_loop_poles, _two_loop_poles

    i, o = TRACKING.inner, TRACKING.outer
    design = tmp_path / "track.toml"
    design.write_text(f"g = {i.g!r}\nr_c_over_r = {i.r_c_over_r!r}\nalpha = {i.alpha!r}\n"
                      f"outer = {{ family = \"integral\", k_i = {o.k_i!r} }}\n")
    out = tmp_path / "o"
    assert main(["certify", "--design", str(design), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    d = _strict_json(out / "certificate.json")
    assert d["design"]["name"] == "track" and d["design"]["structure"] == "tracking"
    assert d["design"]["outer"]["params"] == {"k_i": o.k_i} and d["design"]["sign"] == 1
    s = d["stability_margin"]
    assert s["status"] == "converged" and 1 < s["lower"] <= s["upper"] <= s["lower"] / 0.99
    # the destabilising tube: unstable with both loops closed (python-control), stable by the damping loop alone
    assert np.max(_two_loop_poles(s["destabilising"]).real) > 0
    assert np.max(_closed_loop_poles(s["destabilising"], i).real) < 0
    assert d["worst_case"] == {}
    assert "k* >= 1: proven stable for every tube of the box" in text
    assert "worst-case margins: none for a tracking design" in text and "worst modulus margin" not in text


@pytest.mark.slow
def test_builtin_tracking_design_is_co_tuned_and_certified(tmp_path):
    out = tmp_path / "o"
    assert main(["certify", "--design", "tracking", "--out", str(out), "--quiet"]) == 0
    d = _strict_json(out / "certificate.json")
    assert d["design"]["name"] == "tracking" and d["design"]["structure"] == "tracking"
    assert d["stability_margin"]["lower"] > 0 and d["worst_case"] == {}


@pytest.mark.parametrize("args, word", [
    (["--design", "nope"], "neither paper, nominal, robust, tracking"),
    (["--tol", "0"], "--tol"),
    (["--tol", "abc"], "invalid float"),
])
def test_bad_arguments_are_one_line(args, word, tmp_path, capsys):
    try:
        code = main(["certify", "--out", str(tmp_path)] + args)
    except SystemExit as exc:  # argparse's own usage errors
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert word in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


@pytest.mark.parametrize("text, word", [
    ("g = 1.6\nr_c_over_r = 40.0\nalpha = 10.0\ncolour = 1\n", "colour"),
    ("g = 1.6\nalpha = 10.0\n", "missing r_c_over_r"),
    ("g = -1.6\nr_c_over_r = 40.0\nalpha = 10.0\n", "g"),
    ("g = 4.3\nr_c_over_r = 199.0\nalpha = 3748.0\nsign = -1\n", "sign belongs to a tracking design"),
    ("g = 4.3\nr_c_over_r = 199.0\nalpha = 3748.0\nouter = 3\n", "outer must be a table"),
    ("g = 4.3\nr_c_over_r = 199.0\nalpha = 3748.0\nouter = { family = \"integral\", ki = 3.0 }\n", "k_i"),
    ("g = 4.3\nr_c_over_r = 199.0\nalpha = 3748.0\nouter = { family = \"integral\", k_i = -3.0 }\n", "k_i"),
    ("g = 4.3\nr_c_over_r = 199.0\nalpha = 3748.0\nouter = { family = \"integral\", k_i = 3.0 }\nsign = 2\n",
     "sign"),
])
def test_bad_design_file_is_one_line(text, word, tmp_path, capsys):
    p = tmp_path / "d.toml"
    p.write_text(text)
    assert main(["certify", "--design", str(p), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert word in err and len(err.strip().splitlines()) == 1
