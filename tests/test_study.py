"""``pmbc study`` end to end: the defaults with a small sample count, the report's
sections and figures, escaping, offline loading in a real headless Chromium,
re-rendering without recomputation, and resuming."""

import json
import os
import re
from dataclasses import replace

import pytest

from pmbc.reports.cli import main
from pmbc.reports.config import StudyConfig
from pmbc.reports.report import TIMESTAMP_PREFIX, render_report
from pmbc.reports.study import StudyError, run_study

from . import browser

NAME = "<script>alert(1)</script> & tube #7"
SECTIONS = ("glance", "plant", "reproduction", "bode", "scans", "tuning", "montecarlo", "provenance")
SAMPLES = 600

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study") / "run"
    cfg = StudyConfig(name=NAME, out=str(out), jobs=2)
    cfg = cfg.with_overrides(samples=SAMPLES)
    run_dir = run_study(cfg, progress=None)
    return cfg, run_dir, (run_dir / "report.html").read_text(encoding="utf-8")


def test_cli_study_runs_with_defaults_and_a_small_sample_count(tmp_path, capsys):
    assert main(["study", "--samples", "300", "--out", str(tmp_path / "cli"), "--quiet"]) == 0
    assert (tmp_path / "cli" / "report.html").exists()
    assert capsys.readouterr().out.strip().endswith("report.html")


def test_every_stage_wrote_its_output(study):
    _, run_dir, _ = study
    for name in ("study.json", "config.toml", "plant.json", "reproduction.json", "tuning.json", "report.html"):
        assert (run_dir / name).is_file(), name
    man = json.loads((run_dir / "study.json").read_text())
    assert man["status"] == "complete"
    assert set(man["stages"]) == {"plant", "reproduce", "tune", "shape", "sweep", "report"}
    tun = json.loads((run_dir / "tuning.json").read_text())
    for name in ("paper", "nominal", "robust"):
        row = tun["designs"][name]
        for key in ("g", "r_c_over_r", "alpha", "c_t", "damping_db", "stable", "gain_margin_db",
                    "phase_margin_deg", "modulus_margin", "disk_margin", "verified", "solver"):
            assert key in row, (name, key)
    assert "scenarios" in tun["designs"]["robust"] and "worst_case" in tun["designs"]["robust"]
    for name in ("paper", "nominal", "robust"):
        s = json.loads((run_dir / "sweeps" / name / "summary.json").read_text())
        assert s["samples"] == SAMPLES and "feedback_vs_shaping" in s


def test_the_nominal_optimum_tuned_on_the_worker_is_the_one_tuned_here(study):
    # with jobs = 2 the study tunes the nominal optimum on its idle worker, beside the robust one
    from pmbc import tuning
    from pmbc.reports.documents import designs_from, nominal_tube

    cfg, run_dir, _ = study
    tube = nominal_tube(json.loads((run_dir / "plant.json").read_text()))
    assert designs_from(json.loads((run_dir / "tuning.json").read_text()))["nominal"] == \
        tuning.tune(tube, cfg.tuning).design


def test_report_has_every_section_with_non_empty_figures(study):
    _, _, html = study
    for sec in SECTIONS:
        assert f'<section id="{sec}">' in html, sec
    figs = re.findall(r"<figure>(.*?)</figure>", html, re.S)
    assert len(figs) >= 12
    for f in figs:
        assert "<svg" in f and f.count("<path") >= 3, f[:200]
    for heading in ("Table 2 from Table 1", "Errata", "Eq. (11)", "P(closed loop unstable)", "Worst cases",
                    "Constraints of the nominal design", "Worst sampled tube"):
        assert heading in html, heading


def test_report_is_self_contained(study):
    _, _, html = study
    assert "<script" not in html  # no scripts at all, so none from a CDN
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", html)
    assert "@import" not in html and "url(http" not in html


def test_user_text_is_escaped(study):
    _, _, html = study
    assert "&lt;script&gt;alert(1)&lt;/script&gt; &amp; tube #7" in html
    assert "<script>alert(1)" not in html


def test_report_rerenders_byte_identical_apart_from_the_timestamp(study, tmp_path):
    _, run_dir, html = study
    assert main(["report", str(run_dir)]) == 0
    again = (run_dir / "report.html").read_text(encoding="utf-8")

    def strip(text):
        return re.sub(re.escape(TIMESTAMP_PREFIX) + r"\S+", TIMESTAMP_PREFIX, text)

    assert strip(again) == strip(html)
    assert render_report(run_dir, generated_at="X") == render_report(run_dir, generated_at="X")


def test_resume_reuses_every_stage_and_refuses_without_it(study):
    cfg, run_dir, html = study
    with pytest.raises(StudyError, match="--resume"):
        run_study(cfg, progress=None)
    lines = []
    run_study(cfg, resume=True, progress=lines.append)
    assert sum("reused" in line for line in lines) == 5
    with pytest.raises(StudyError, match=rf"another configuration \([^)]*study\.seed {cfg.seed} -> {cfg.seed + 1}"):
        run_study(replace(cfg, seed=cfg.seed + 1), resume=True, progress=None)


def test_report_of_an_unfinished_directory_is_one_line(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert "no study.json" in capsys.readouterr().err


def test_report_opens_offline_in_headless_chromium(study):
    """Debian's chromium (installed by .ci/run): no console errors, no network, a real page."""
    if browser.chromium_path() is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is missing; .ci/run installs it")
        pytest.skip("chromium not installed")
    _, run_dir, _ = study
    v = browser.visit((run_dir / "report.html").as_uri())
    assert v.errors == []
    assert v.requests == [(run_dir / "report.html").as_uri()]
    assert NAME in v.title
    assert 0.05 < 1 - browser.blank_fraction(v.screenshot_png)
    (run_dir / "screenshot.png").write_bytes(v.screenshot_png)


def test_browser_check_can_fail(tmp_path):
    """The checks above are meaningful: a page with an error and a request is caught."""
    if browser.chromium_path() is None:
        pytest.skip("chromium not installed")
    page = tmp_path / "bad.html"
    page.write_text("<html><body><script>console.error('boom'); fetch('http://example.invalid/x')</script></body></html>")
    v = browser.visit(page.as_uri())
    assert "boom" in " ".join(v.errors)
    assert any(r.startswith("http://example.invalid") for r in v.requests)
    assert browser.blank_fraction(v.screenshot_png) > 0.99


def test_study_of_a_measured_frf_shows_the_fit(tmp_path):
    """[plant.frf]: the study identifies the tube first and the report shows data and fit."""
    import numpy as np

    from pmbc import model
    from pmbc.model.identify import synthetic_frf
    from pmbc.reports.config import load_config

    true = model.PAPER_TUBE.perturbed(resonance_factor=1.02, gain_factor=0.9)
    data = synthetic_frf(true, noise=0.01, seed=3)
    csv = tmp_path / "tube.csv"
    rows = "\n".join(f"{float(f)!r},{float(z.real)!r},{float(z.imag)!r}" for f, z in zip(data.freq_hz, data.response))
    csv.write_text("freq_hz,re,im\n" + rows + "\n")
    cfg_file = tmp_path / "study.toml"
    cfg_file.write_text('[study]\nname = "measured tube"\n[plant.frf]\npath = "tube.csv"\n'
                        "[designs]\nnominal = false\nrobust = false\n[sweep]\nsamples = 200\nworst_case = false\n"
                        "[tracking]\nenabled = false\n")
    cfg = load_config(cfg_file).with_overrides(out=str(tmp_path / "run"))
    run_dir = run_study(cfg, progress=None)
    plant = json.loads((run_dir / "plant.json").read_text())
    ident = json.loads((run_dir / "identification.json").read_text())
    assert plant["identified"] and plant["resonance_hz"] == pytest.approx(1.02 * 859.39, rel=2e-3)
    assert ident["empirical"]["a2"] == pytest.approx(true.empirical.a2, rel=3 * ident["std_errors"]["a2"] / true.empirical.a2 + 1e-9)
    html = (run_dir / "report.html").read_text()
    assert "Measured FRF and the identified eq. (4) model" in html
    assert "identified from tube.csv" in html
    assert np.isfinite(ident["std_errors"]["K"])


def test_small_study_tunes_shapes_and_sweeps_the_new_methods_and_resumes_without_work(tmp_path, monkeypatch):
    """Issues 12 and 13 wired in: the tracking design in tuning.json, shaping/*.json, their sweeps."""
    from pmbc import model
    from pmbc import robustness as rb
    from pmbc.reports.config import load_config
    from pmbc.reports.study_design import tracking_design_from

    certified = []  # what the study certifies: every design, the tracking one with both loops closed
    real_summary = rb.margin_summary

    def spy(design, *args, **kw):
        certified.append(design)
        return real_summary(design, *args, **kw)
    monkeypatch.setattr(rb, "margin_summary", spy)

    cfg_file = tmp_path / "study.toml"
    cfg_file.write_text("[designs]\nnominal = false\n[sweep]\nsamples = 64\nchunk_size = 32\nworst_case = false\n"
                        "sensitivity = false\n[shaping]\ntrain = 30\nfresh = 50\n[tracking]\npareto_points = 0\n")
    # one stream: the spy sees only this process's calls, and with two the worker certifies the PMBC sweeps
    cfg = load_config(cfg_file).with_overrides(out=str(tmp_path / "run"), jobs=1)
    run_dir = run_study(cfg, progress=None)
    man = json.loads((run_dir / "study.json").read_text())
    tun = json.loads((run_dir / "tuning.json").read_text())
    tr = tun["designs"]["tracking"]
    assert tr["structure"] == "tracking" and tr["outer"]["family"] == "integral" and tr["loops"]["outer"]["stable"]
    assert set(man["stages"]["shape"]["files"]) == {"shaping/open.json", "shaping/paper.json", "shaping/robust.json"}
    sweeps = man["stages"]["sweep"]["files"]
    assert "sweeps/tracking/summary.json" in sweeps
    for name, methods in (("paper", {"shaping", "robust_shaping", "feedback_robust_shaping"}),
                          ("robust", {"feedback_robust_shaping"}), ("tracking", {"shaping", "tracking_loop"})):
        s = json.loads((run_dir / "sweeps" / name / "summary.json").read_text())
        assert methods <= set(s["methods"]), name
    # the sweep applies exactly the signal of shaping/<design>.json, on the design's own loop
    doc = json.loads((run_dir / "shaping" / "robust.json").read_text())
    swept = json.loads((run_dir / "sweeps" / "robust" / "manifest.json").read_text())["config"]["sweep"]
    ff = swept["feedforward"]["feedback_robust_shaping"]
    assert [complex(*c) for c in ff["coefficients"]] == [complex(*h["robust"]) for h in doc["harmonics"]]
    td = json.loads((run_dir / "sweeps" / "tracking" / "manifest.json").read_text())["config"]["sweep"]
    assert td["tracking_design"]["outer"] == tr["outer"] and td["design"]["g"] == tr["g"]
    assert tracking_design_from(tun) in certified and len(certified) == 3  # paper, robust, tracking
    sm = json.loads((run_dir / "sweeps" / "tracking" / "summary.json").read_text())["stability_margin"]
    assert sm["lower"] >= 1 and sm["status"] == "certified_to_extent"
    assert doc["loop"]["g"] == tun["designs"]["robust"]["g"]
    assert model.Scan(**doc["scan"]) == cfg.scan
    rewritten = {"report.html", "verdict.json", "study.json", "config.toml", ".pmbc-lock"}  # by every run, by design
    mtimes = {p: p.stat().st_mtime_ns for p in run_dir.rglob("*") if p.is_file() and p.name not in rewritten}
    lines = []
    run_study(cfg, resume=True, progress=lines.append)
    assert sum("reused" in line for line in lines) == 5
    assert not any("sweeping" in line or "tuning" in line or "shaping for" in line for line in lines)
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes
