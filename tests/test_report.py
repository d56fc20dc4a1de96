"""The report as a decision (issue 15): verdict.json from the sweep tables, rules per drift, colours, page.

Small studies (two given designs, no tuning, no worst-case search, a few
hundred tubes) are run once per module. The references are computed here
from the sweeps' Parquet chunks with pandas: each scheme's p95 / median
absolute rms error over all tubes with an unstable loop counted as +inf
(inverted-CDF quantiles, the documented definition), P(unstable) as a
count, the paired share as a count over the same sample ids. Figures are
stubbed for the verdict tests (their drawing is tested in test_figures.py and
in the slow tests below, which render the real page).
"""

from __future__ import annotations

import html
import json
import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pmbc import model
from pmbc.reports import figures
from pmbc.reports.config import DesignsConfig, PlantConfig, StudyConfig
from pmbc.reports.report import render_report
from pmbc.reports.sections.decision import build_verdict
from pmbc.reports.sections.run import Run
from pmbc.reports.study import run_study
from pmbc.reports.verdict import same
from pmbc.robustness.distributions import Uniform
from pmbc.robustness.uncertainty import Uncertainty

from . import browser

GIVEN = model.Design(g=5.5, r_c_over_r=270.0, alpha=6300.0)
DRIFT_WORDS = {"resonance_factor": "resonance drift", "gain_factor": "gain drift", "damping_factor": "damping drift",
               "piston_pole": "piston", "feedthrough_factor": "feedthrough"}


def _config(out: Path, samples: int = 240, uncertainty=None, plant=None, worst_case=False) -> StudyConfig:
    cfg = StudyConfig(name="decision", out=str(out), jobs=1).with_overrides(samples=samples)
    cfg = replace(cfg, designs=DesignsConfig(paper=True, nominal=False, robust=False, custom=(("given", GIVEN),)))
    sweep = replace(cfg.sweep, worst_case=worst_case, worst_case_budget=20)
    if hasattr(sweep, "sensitivity"):
        sweep = replace(sweep, sensitivity=False)
    cfg = replace(cfg, sweep=sweep)
    if uncertainty is not None:
        cfg = replace(cfg, uncertainty=uncertainty)
    if plant is not None:
        cfg = replace(cfg, plant=plant)
    return cfg


PROGRESS: list[str] = []


def _run(tmp_path_factory, name, stub=True, progress=None, **kw) -> Path:
    out = tmp_path_factory.mktemp(name) / "run"
    with pytest.MonkeyPatch.context() as mp:
        if stub:
            mp.setattr(figures, "_svg", lambda fig: (figures.plt.close(fig), "<svg></svg>")[1])
        return run_study(_config(out, **kw), progress=progress)


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    return _run(tmp_path_factory, "default", progress=PROGRESS.append, worst_case=True)


def test_progress_names_every_stage_the_worst_case_search_and_the_report(default_run):
    text = "\n".join(PROGRESS)
    for stage in ("plant", "reproduce", "tune", "sweep", "report"):
        assert f"[{stage}] ..." in text and f"[{stage}] done in" in text, stage
    assert "the worst-case search (20 evaluations per objective)" in text
    for part in ("ranking the schemes (verdict.json)", "loops and poles", "raster scans and start-up transient", "Monte-Carlo figures",
                 "writing the page"):
        assert f"report: {part}" in text, part


@pytest.fixture(scope="module")
def resonance_run(tmp_path_factory):
    return _run(tmp_path_factory, "resonance", uncertainty=Uncertainty.only(resonance_factor=Uniform(0.95, 1.05)))


@pytest.fixture(scope="module")
def other_tube_run(tmp_path_factory):
    e = model.PAPER_EMPIRICAL
    return _run(tmp_path_factory, "other", plant=PlantConfig(K=1.1 * e.K, a1=1.3 * e.a1, a2=0.9 * e.a2, d=e.d))


def _tables(run_dir: Path) -> dict[str, pd.DataFrame]:
    return {d.name: pd.concat([pd.read_parquet(p) for p in sorted((d / "chunks").glob("*.parquet"))])
            for d in sorted((run_dir / "sweeps").iterdir())}


def _reference(run_dir: Path) -> dict[str, dict]:
    """Every scheme's figures from the Parquet chunks (the independent reference)."""
    tabs = _tables(run_dir)
    where: dict[str, list[str]] = {}
    for design, t in tabs.items():
        for m in t["method"].astype(str).unique():
            where.setdefault(m, []).append(design)
    out = {}
    for m, designs in where.items():
        loop = m.startswith("feedback")
        for design in (designs if loop else designs[:1]):
            t = tabs[design][tabs[design]["method"].astype(str) == m].sort_values("sample")
            st = t["status"].astype(str).to_numpy()
            err = np.where(st == "unstable", np.inf, t["rms_error"].to_numpy(float))
            err = err[(st == "ok") | (st == "unstable")]
            key = f"{m}:{design}" if loop and len(designs) > 1 else m
            out[key] = {"p95": float(np.quantile(err, 0.95, method="inverted_cdf")),
                        "median": float(np.quantile(err, 0.5, method="inverted_cdf")),
                        "p_unstable": float(np.mean(st == "unstable")), "sample": t["sample"].to_numpy(),
                        "rms": np.where(st == "unstable", np.inf, t["rms_error"].to_numpy(float))}
    return out


def _verdict(run_dir: Path) -> dict:
    return json.loads((run_dir / "verdict.json").read_text(encoding="utf-8"))


def _num(v):
    return math.inf if v == "inf" else v


def test_verdict_json_is_the_ranking_of_the_sweep_tables(default_run):
    v, ref = _verdict(default_run), _reference(default_run)
    assert v["criterion"] == "p95_rms_error"
    rows = v["ranking"]
    assert {r["scheme"] for r in rows} == set(ref)
    assert [r["rank"] for r in rows] == list(range(1, len(rows) + 1))
    for r in rows:
        x = ref[r["scheme"]]
        assert _num(r["p95_rms_error"]) == pytest.approx(x["p95"], rel=1e-12), r["scheme"]
        assert _num(r["median_rms_error"]) == pytest.approx(x["median"], rel=1e-12), r["scheme"]
        assert r["p_unstable"] == pytest.approx(x["p_unstable"], abs=1e-15), r["scheme"]
        assert r["p_unstable_ci"][0] <= r["p_unstable"] <= r["p_unstable_ci"][1]
    p95 = [ref[r["scheme"]]["p95"] for r in rows]
    for a, b in zip(p95, p95[1:]):  # sorted by the criterion, apart from ties
        assert a <= b or same(a, b)
    best = min(ref, key=lambda k: ref[k]["p95"])
    assert same(ref[rows[0]["scheme"]]["p95"], ref[best]["p95"])


def test_paired_share_is_counted_over_the_same_tubes(default_run):
    v, ref = _verdict(default_run), _reference(default_run)
    x = ref["shaping"]
    page = html.unescape((default_run / "report.html").read_text(encoding="utf-8"))
    caption = page[page.index("with the Wilson 95 % interval: "):].split("</figcaption>")[0]
    for key, r in ref.items():
        if not key.startswith("feedback_shaping"):
            continue
        assert np.array_equal(r["sample"], x["sample"])
        frac = float(np.mean(r["rms"] < x["rms"]))
        label = next(row["label"] for row in v["ranking"] if row["scheme"] == key)
        line = next(s for s in v["sentences"] if s.startswith("Paired over the same tubes, tracking better than"))
        named = re.search(rf"(?:: |; ){re.escape(label)} in ([\d.]+) %", line)
        if named:
            assert float(named[1]) / 100 == pytest.approx(frac, rel=5e-3, abs=1e-12), (key, line)
        else:  # beyond the two best, the sentence gives the others' range (the figure's caption each share)
            m = re.search(r"other schemes in ([\d.]+) %(?:–([\d.]+) %)?", line)
            lo, hi = float(m[1]) / 100, float(m[2] or m[1]) / 100
            assert lo * (1 - 5e-3) <= frac <= hi * (1 + 5e-3), (key, line)
        # every share, named in the sentence or not, in the paired figure's caption
        shown = re.search(rf"(?:: |; ){re.escape(label)}: ([\d.]+) % \[", caption)
        assert shown and float(shown[1]) / 100 == pytest.approx(frac, rel=5e-3, abs=1e-12), (key, caption)


def test_page_shows_verdict_json(default_run):
    page = html.unescape((default_run / "report.html").read_text(encoding="utf-8"))
    v = _verdict(default_run)
    for s in v["sentences"]:
        assert f"<li>{s}</li>" in page
    assert build_verdict(Run(default_run)).to_dict() == json.loads(json.dumps(v))  # recomputed identically


def test_page_states_the_tie_rule_the_ranking_applies(default_run):
    """The ranking note's tie tolerances are the ones ``same`` applies (a reader sees 23.1 % rank above 23 %)."""
    page = html.unescape((default_run / "report.html").read_text(encoding="utf-8"))
    m = re.search(r"Errors within ([\d.]+) % \(relative\) or ([\d.]+) % of the scan amplitude of the lowest", page)
    assert m, "the ranking note does not state when two errors tie"
    rel, ab = float(m[1]) / 100, float(m[2]) / 100
    assert same(0.5, 0.5 * (1 - 0.99 * rel)) and not same(0.5, 0.5 * (1 - 1.01 * rel))
    assert same(1e-4 * ab, 1e-4 * ab + 0.99 * ab) and not same(1e-4 * ab, 1e-4 * ab + 1.01 * ab)


def test_resonance_drift_only_a_feedback_scheme_beats_shaping_and_no_other_drift_is_named(resonance_run):
    v = _verdict(resonance_run)
    order = [r["scheme"] for r in v["ranking"]]
    ref = _reference(resonance_run)
    fb = [k for k in ref if k.startswith("feedback_shaping") and ref[k]["p95"] < ref["shaping"]["p95"]]
    assert fb, "the reference tables show no feedback scheme beating shaping"
    assert min(order.index(k) for k in fb) < order.index("shaping")
    text = " ".join(v["sentences"])
    for p, word in DRIFT_WORDS.items():
        if p != "resonance_factor":
            assert word not in text.lower(), word


@pytest.fixture(scope="module")
def gain_run(tmp_path_factory):
    return _run(tmp_path_factory, "gain", uncertainty=Uncertainty.only(gain_factor=Uniform(0.8, 1.2)))


def test_gain_drift_only_shaping_error_is_all_static_gain_and_no_other_drift_is_named(gain_run):
    v = _verdict(gain_run)
    rows = {r["scheme"]: r for r in v["ranking"]}
    tabs = _tables(gain_run)
    t = tabs["paper"][tabs["paper"]["method"].astype(str) == "shaping"]
    # a gain factor scales the open-loop output: y = gamma f_d exactly, so g* - 1 = gamma - 1, shape error 0
    assert np.allclose(t["gain_error"], t["gain_factor"] - 1, atol=1e-12)
    assert rows["shaping"]["p95_shape_error"] < 1e-12
    assert rows["shaping"]["median_abs_gain_error"] == pytest.approx(
        float(np.quantile(np.abs(t["gain_factor"] - 1), 0.5, method="inverted_cdf")), rel=1e-9)
    text = " ".join(v["sentences"])
    assert f"{rows['shaping']['label']}'s absolute error is mostly static gain".lower() in text.lower()
    for p, word in DRIFT_WORDS.items():
        if p != "gain_factor":
            assert word not in text.lower(), word


def test_a_non_paper_tube_never_gets_the_paper_tube_text(other_tube_run, default_run):
    text = " ".join(_verdict(other_tube_run)["sentences"])
    assert "341.4" not in text and "Table 1" not in text and "paper's tube" not in text
    assert "This is the paper's tube (Table 1)" in " ".join(_verdict(default_run)["sentences"])
    page = html.unescape((other_tube_run / "report.html").read_text(encoding="utf-8"))
    assert "not the paper's tube" in page


def _svg_colours(html: str) -> dict[str, set]:
    """Scheme or design id -> colours of its drawn elements (any ``-part`` suffix), over every figure.

    The colour is the first stroke or fill inside the id's group before it closes (an empty group,
    e.g. poles outside a zoom window, has none)."""
    out: dict[str, set] = {}
    for m in re.finditer(r'<g id="((?:scheme|design)-[^"-]+)(?:-\w+)?">((?:(?!</g>).){0,4000}?)(?:stroke|fill): (#[0-9a-fA-F]{6})',
                         html, re.S):
        out.setdefault(m[1], set()).add(m[3].lower())
    return out


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    run_dir = _run(tmp_path_factory, "rendered", stub=False, samples=120)
    return run_dir, (run_dir / "report.html").read_text(encoding="utf-8")


@pytest.mark.slow
def test_each_scheme_has_one_colour_in_every_figure_and_no_two_share_one(rendered):
    run_dir, html = rendered
    cols = _svg_colours(html)
    schemes = {k: v for k, v in cols.items() if k.startswith("scheme-")}
    assert len(schemes) >= 5
    for k, c in cols.items():
        assert len(c) == 1, (k, c)
    flat = [next(iter(c)) for c in schemes.values()]
    assert len(set(flat)) == len(flat), schemes
    for r in _verdict(run_dir)["ranking"]:
        gid = figures.scheme_gid(r["scheme"])
        assert gid in schemes, gid
        assert len(re.findall(f'<g id="{re.escape(gid)}', html)) >= 2  # drawn in several figures
    # a design is drawn in the colour of its feedback + shaping scheme
    for d in ("paper", "given"):
        assert cols[figures.scheme_gid(d, "design")] == schemes[figures.scheme_gid(f"feedback_shaping:{d}")]


@pytest.mark.slow
def test_page_loads_offline_in_headless_chromium_with_every_figure_drawn(rendered):
    if browser.chromium_path() is None:
        pytest.skip("chromium not installed")
    run_dir, html = rendered
    figs = re.findall(r"<figure>(.*?)</figure>", html, re.S)
    assert len(figs) >= 15
    for f in figs:
        assert "<svg" in f and f.count("<path") + f.count("<use") >= 3, f[:200]
    v = browser.visit((run_dir / "report.html").as_uri())
    assert v.errors == []
    assert v.requests == [(run_dir / "report.html").as_uri()]
    assert 0.05 < 1 - browser.blank_fraction(v.screenshot_png)
    # the same bytes on every rendering, whichever process drew which figure
    assert render_report(run_dir, generated_at="X", n_jobs=2) == render_report(run_dir, generated_at="X")


def test_a_certificate_in_the_run_directory_reaches_the_ranking_and_the_page(default_run, tmp_path):
    import shutil

    d = tmp_path / "run"
    shutil.copytree(default_run, d)
    paper = json.loads((d / "tuning.json").read_text(encoding="utf-8"))["designs"]["paper"]
    # the contract of pmbc certify (issue 14), over the study's default drift box, written here
    # the study's nominal tube: Table 1 of the paper, no piston term, unit displacement gain
    table1 = {"K": 2.3768e6, "a1": 46.211, "a2": 2.9157e7, "d": 0.029854}
    cert = {"design": {"name": "paper", **{k: paper[k] for k in ("g", "r_c_over_r", "alpha", "c_t")}, "sign": 1},
            "plant": {"empirical": table1, "piston_pole": None, "displacement_gain": 1.0},
            "box": {"resonance_factor": [0.95, 1.05], "gain_factor": [0.8, 1.2], "damping_factor": [0.5, 2.0],
                    "piston_pole": [1.0, 100.0]},
            "nominal": {"resonance_factor": 1.0, "gain_factor": 1.0, "damping_factor": 1.0, "piston_pole": 10.0,
                        "feedthrough_factor": 1.0},
            "stability_margin": {"lower": 0.86, "upper": 0.87, "status": "certified",
                                 "destabilising": {"resonance_factor": 0.97, "gain_factor": 1.17,
                                                   "damping_factor": 0.6, "piston_pole": 2.0,
                                                   "feedthrough_factor": 1.0},
                                 "poles_at_destabilising": []}}
    summ_paper = json.loads((d / "sweeps" / "paper" / "summary.json").read_text(encoding="utf-8"))
    # a certificate of other knobs, on another tube or over another box says nothing of this study's loop:
    # the sweep's k* stays, and the certificates table says why
    other_tube = {**cert["plant"], "empirical": {**table1, "K": 1.1 * table1["K"]}}
    for change, why in (({"design": {**cert["design"], "g": 1.7}}, "other knobs"),
                        ({"design": {**cert["design"], "sign": -1}}, "other knobs"),
                        ({"plant": other_tube}, "another tube"),
                        ({"plant": {**cert["plant"], "piston_pole": 30.0}}, "another tube"),
                        ({"plant": {**cert["plant"], "displacement_gain": 2.0}}, "another tube"),
                        ({"plant": None}, "does not record its tube"),
                        ({"box": {**cert["box"], "gain_factor": [0.7, 1.3]}}, "another box"),
                        ({"nominal": {**cert["nominal"], "piston_pole": 3.0}}, "another box")):
        (d / "certificate.json").write_text(json.dumps({**cert, **change}), encoding="utf-8")
        run = Run(d)
        rows = {r["scheme"]: r for r in build_verdict(run).to_dict()["ranking"]}
        assert rows["feedback_shaping:paper"]["stability_margin"] == summ_paper["stability_margin"]["lower"], change
        [c] = run.certificates
        assert c.source == "certificate.json" and why in run.certificate_use(c), (change, run.certificate_use(c))
    (d / "certificate.json").write_text(json.dumps(cert), encoding="utf-8")
    v = build_verdict(Run(d)).to_dict()
    rows = {r["scheme"]: r for r in v["ranking"]}
    assert rows["feedback_shaping:paper"]["stability_margin"] == 0.86
    summ = json.loads((d / "sweeps" / "given" / "summary.json").read_text(encoding="utf-8"))
    assert rows["feedback_shaping:given"]["stability_margin"] == summ["stability_margin"]["lower"]  # the sweep's
    assert rows["shaping"]["stability_margin"] is None
    if rows["feedback_shaping:paper"]["p_unstable"] > 0:
        assert any("scaled by 0.86" in s for s in v["sentences"])
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(figures, "_svg", lambda fig: (figures.plt.close(fig), "<svg></svg>")[1])
        page = html.unescape(render_report(d, generated_at="X"))
    assert "Certificates and the Pareto front" in page and "Certificates and the Pareto front" not in \
        html.unescape((default_run / "report.html").read_text(encoding="utf-8"))
    assert re.search(r"<td[^>]*>paper</td>.*?<td[^>]*>yes</td>", page, re.S)


def test_a_certificate_of_pmbc_certify_is_ranked_on_its_own_tube_only(default_run, other_tube_run, tmp_path):
    import shutil

    from pmbc.robustness.certify import certify

    paper = json.loads((default_run / "tuning.json").read_text(encoding="utf-8"))["designs"]["paper"]
    design = model.Design(paper["g"], paper["r_c_over_r"], paper["alpha"], paper["c_t"])
    # what `pmbc certify` writes for the paper design on the paper's tube, over the default drift box
    doc = certify(design, name="paper", tube=model.PAPER_TUBE, sign=1, tol=0.05).to_dict()
    lower = doc["stability_margin"]["lower"]
    for run_dir, used in ((default_run, True), (other_tube_run, False)):
        d = tmp_path / run_dir.parent.name
        shutil.copytree(run_dir, d)
        (d / "certificate.json").write_text(json.dumps(doc), encoding="utf-8")
        run = Run(d)
        knobs = json.loads((d / "tuning.json").read_text(encoding="utf-8"))["designs"]["paper"]
        assert all(knobs[k] == paper[k] for k in ("g", "r_c_over_r", "alpha", "c_t"))  # the same design
        row = {r["scheme"]: r for r in build_verdict(run).to_dict()["ranking"]}["feedback_shaping:paper"]
        if used:  # the same knobs, tube and box: its k* is the ranking's
            assert run.certificate_use(run.certificates[0]) is None and row["stability_margin"] == lower
        else:  # the other tube's study (K, a1, a2 changed) keeps its sweep's own k*
            summ = json.loads((d / "sweeps" / "paper" / "summary.json").read_text(encoding="utf-8"))
            assert run.certificate_use(run.certificates[0]) == "another tube than the study's"
            assert row["stability_margin"] == summ["stability_margin"]["lower"] != lower


@pytest.mark.parametrize("other_first", [True, False])
def test_two_certificates_of_one_design_the_one_of_the_study_s_loop_is_ranked(default_run, tmp_path, other_first):
    """Two files name the paper design: one made on the study's tube, one on another. Neither hides the other.

    Whatever the file order, the ranking takes the k* of the one that
    certifies the study's loop, and the certificates table lists both, each
    with its file and why it is or is not used. Of two that both certify the
    loop, the higher certified lower bound is used (each is a proof).
    """
    import shutil

    from pmbc.robustness.certify import certify

    d = tmp_path / "run"
    shutil.copytree(default_run, d)
    paper = json.loads((d / "tuning.json").read_text(encoding="utf-8"))["designs"]["paper"]
    design = model.Design(paper["g"], paper["r_c_over_r"], paper["alpha"], paper["c_t"])
    own = certify(design, name="paper", tube=model.PAPER_TUBE, sign=1, tol=0.05).to_dict()
    e = model.PAPER_EMPIRICAL
    moved = model.Tube.from_empirical(model.EmpiricalFit(K=e.K, a1=e.a1, a2=1.03 * e.a2, d=e.d))
    other = certify(design, name="paper", tube=moved, sign=1, tol=0.05).to_dict()
    assert other["stability_margin"]["lower"] != own["stability_margin"]["lower"]
    (d / "certificates").mkdir()
    names = ("a.json", "b.json") if other_first else ("b.json", "a.json")
    (d / "certificates" / names[0]).write_text(json.dumps(other), encoding="utf-8")
    (d / "certificates" / names[1]).write_text(json.dumps(own), encoding="utf-8")
    run = Run(d)
    assert sorted(c.source for c in run.certificates) == ["certificates/a.json", "certificates/b.json"]
    rows = {r["scheme"]: r for r in build_verdict(run).to_dict()["ranking"]}
    assert rows["feedback_shaping:paper"]["stability_margin"] == own["stability_margin"]["lower"]
    use = {c.source: run.certificate_use(c) for c in run.certificates}
    assert use == {f"certificates/{names[1]}": None, f"certificates/{names[0]}": "another tube than the study's"}
    # a second certificate of the study's own loop with a lower bound below the first's: the higher one ranks
    weaker = {**own, "stability_margin": {**own["stability_margin"], "lower": 0.5 * own["stability_margin"]["lower"]}}
    (d / "certificates" / names[0]).write_text(json.dumps(weaker), encoding="utf-8")
    run = Run(d)
    rows = {r["scheme"]: r for r in build_verdict(run).to_dict()["ranking"]}
    assert rows["feedback_shaping:paper"]["stability_margin"] == own["stability_margin"]["lower"]
    use = {c.source: run.certificate_use(c) for c in run.certificates}
    assert use[f"certificates/{names[1]}"] is None
    assert use[f"certificates/{names[0]}"].startswith(f"certificates/{names[1]} certifies this loop")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(figures, "_svg", lambda fig: (figures.plt.close(fig), "<svg></svg>")[1])
        page = html.unescape(render_report(d, generated_at="X"))
    for name in names:
        assert f"certificates/{name}" in page


@pytest.mark.parametrize("value, text", [(1.0, "100 %"), (0.0576, "5.76 %"), (0.0, "0 %"), (1.234e-5, "0.00123 %"), (4.4e-16, "0 %"), (4.4e-9, "< 0.0001 %"),
                                         ("inf", "∞"), (None, "—"), (float("nan"), "—")])
def test_percent_never_in_scientific_notation(value, text):
    from pmbc.reports.sections.fmt import pct

    assert pct(value) == text


def test_interval_bounds_in_the_same_unit_and_no_exponent():
    from pmbc.reports.sections.fmt import interval

    assert interval({"estimate": 1.0, "wilson95": [0.9981, 1.0]}) == "100 % [99.81 %, 100 %]"
    assert interval({"estimate": 0.0157, "wilson95": [0.0141, 0.0176]}) == "1.57 % [1.4 %, 1.8 %]"
    assert interval({"estimate": 0.0, "wilson95": [0.0, 0.000192]}) == "0 % [0 %, 0.019 %]"
    assert interval(None) == "—"


@pytest.mark.parametrize("k, n", [(19380, 20000), (5040, 20000), (20000, 20000), (315, 20000), (2, 20000),
                                  (1, 3), (999_000, 1_000_000)])
def test_interval_bounds_stay_apart_and_around_their_estimate(k, n):
    """A narrow interval must not print as "96.9 % [97 %, 97 %]" (the bounds rounded onto each other, past the estimate).

    Reference: the Wilson score interval written here; each printed bound is the
    true one to the digits it shows (half a unit of its last digit).
    """
    from pmbc.reports.sections.fmt import proportion

    z, p = 1.959963984540054, k / n
    mid, half = (p + z * z / (2 * n)) / (1 + z * z / n), z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    lo, hi = max(mid - half, 0.0), min(mid + half, 1.0)
    text = proportion(p, lo, hi)
    est_t, lo_t, hi_t = re.fullmatch(r"(\S+) % \[(\S+) %, (\S+) %\]", text).groups()
    for shown, true in ((lo_t, lo), (hi_t, hi)):
        unit = 10.0 ** -(len(shown.split(".")[1]) if "." in shown else 0)
        assert abs(float(shown) - 100 * true) <= unit / 2 + 1e-9, text
    assert float(lo_t) < float(hi_t), text
    assert float(lo_t) <= float(est_t) <= float(hi_t), text


def test_settling_time_is_the_last_exit_from_the_band():
    from pmbc.reports.sections.scans import settling_time

    t = np.linspace(0.0, 1.0, 1001)
    dev = np.exp(-10 * t)  # leaves the 2 % band for good at t = ln(50)/10
    assert settling_time(t, dev, 0.02) == pytest.approx(np.log(50) / 10, abs=1.5e-3)
    assert settling_time(t, 0.5 * np.sin(50 * t), 0.02) is None  # never settles in the window
    assert settling_time(t, np.zeros_like(t), 0.02) == 0.0


def test_provenance_lists_each_item_once_with_the_installed_versions(default_run):
    import importlib.metadata

    from pmbc.reports.sections.extras import provenance

    rows = provenance(Run(default_run))["table"]["rows"]
    items = [r[0] for r in rows]
    assert len(items) == len(set(items)), f"provenance repeats {[i for i in items if items.count(i) > 1]}"
    got = dict(rows)
    for dist in ("pmbc", "numpy", "scipy", "casadi"):
        assert got[dist] == importlib.metadata.version(dist), dist


def test_worst_case_table_says_unstable_when_a_sampled_loop_is(default_run):
    """The "Monte-Carlo worst" cell is the sampled extreme over every tube, so "unstable (k of n tubes)" when any is.

    Reference: the status and figure columns of the sweep's Parquet chunks, counted here.
    """
    from pmbc.reports.sections.montecarlo import montecarlo
    from pmbc.reports.sections.run import method_label

    tabs = _tables(default_run)
    rows = montecarlo(Run(default_run))["worst"]["rows"]
    assert rows, "the default run searched no worst case"
    seen = set()
    for design, method_text, figure, cell, *_ in rows:
        for name, t in tabs.items():
            t = t[t["method"].astype(str).map(method_label) == method_text]
            if design not in ("—", name) or t.empty:
                continue
            st = t["status"].astype(str)
            k = int((st == "unstable").sum())
            if k:
                assert cell == f"unstable ({k} of {len(t)} tubes)", (design, method_text, figure, cell)
                seen.add("unstable")
            else:
                v = t.loc[st == "ok", figure].to_numpy(float)
                x = v.min() if figure in ("damping_db", "modulus_margin") else v.max()
                shown = float(cell.rstrip(" %")) / (100 if cell.endswith("%") else 1)
                assert shown == pytest.approx(x, rel=5e-3), (design, method_text, figure, cell)
                seen.add("number")
            break
    assert seen == {"unstable", "number"}, seen


def test_start_up_window_is_cut_to_whole_periods_within_the_sample_bound(default_run, monkeypatch):
    """A fast scan or a fine grid shortens the simulated start-up; it never asks for more memory than the bound."""
    from pmbc.reports.sections import scans

    run = Run(default_run)
    name = next(iter(run.designs))
    spp = run.scan.samples_per_period
    t, devs, _ = scans._transient(run, name)
    assert t.size > 3 * spp and t.size % spp == 0  # the default window: several whole periods
    monkeypatch.setattr(scans, "MAX_TRANSIENT_SAMPLES", 3 * spp + spp // 2)
    t3, devs3, _ = scans._transient(run, name)
    assert t3.size == 3 * spp and set(devs3) == set(devs)
    for k, dev in devs3.items():  # the same simulation from rest, stopped earlier
        np.testing.assert_allclose(dev, devs[k][:t3.size], rtol=1e-9, atol=1e-12)
    monkeypatch.setattr(scans, "MAX_TRANSIENT_SAMPLES", 1)
    assert scans._transient(run, name)[0].size == spp  # at least one period
