"""The report's verdict and tables, parsed back from the HTML and compared with the JSON they came from.

A small study (two given designs, 40 drifted tubes, no tuning, no worst-case search)
writes its run directory; the page is rendered from it. Figures are replaced by an
empty SVG here (their drawing is tested in test_figures.py and takes most of the
render time). The HTML is read with ``html.parser``; every cell of the at-a-glance,
tuning and Monte-Carlo tables and the numbers of the per-design verdict lines are
turned back into numbers and compared with ``tuning.json`` and the sweeps'
``summary.json``. Cells print 3 significant digits (4 for the knobs), so a value
matches when it rounds to the printed text; a swapped column or a wrong quantile
is off by far more.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace
from html.parser import HTMLParser

import pytest

from pmbc import model
from pmbc.reports import figures
from pmbc.reports.config import DesignsConfig, ShapingConfig, StudyConfig, TrackingConfig
from pmbc.reports.study import run_study

GIVEN = model.Design(g=5.5, r_c_over_r=270.0, alpha=6300.0)


class _Tables(HTMLParser):
    """Every ``<table>``: header cells and row cells as text; and the verdict's list items."""

    def __init__(self):
        super().__init__()
        self.tables: list[dict] = []
        self.verdict: list[str] = []
        self._cell: list[str] | None = None
        self._row: list[str] | None = None
        self._in_verdict = 0
        self._li: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table":
            self.tables.append({"header": [], "rows": []})
        elif tag == "tr" and self.tables:
            self._row = []
        elif tag in ("td", "th") and self._row is not None:
            self._cell = []
        elif tag == "div" and "verdict" in (a.get("class") or "").split():
            self._in_verdict = 1
        elif tag == "div" and self._in_verdict:
            self._in_verdict += 1
        elif tag == "li" and self._in_verdict:
            self._li = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._row.append(("th" if tag == "th" else "td", "".join(self._cell).strip()))
            self._cell = None
        elif tag == "tr" and self._row is not None:
            t = self.tables[-1]
            if self._row and all(kind == "th" for kind, _ in self._row):
                t["header"] = [c for _, c in self._row]
            elif self._row:
                t["rows"].append([c for _, c in self._row])
            self._row = None
        elif tag == "li" and self._li is not None:
            self.verdict.append("".join(self._li).strip())
            self._li = None
        elif tag == "div" and self._in_verdict:
            self._in_verdict -= 1

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)
        if self._li is not None:
            self._li.append(data)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("tables") / "run"
    cfg = StudyConfig(name="tables", out=str(out), jobs=1).with_overrides(samples=40)
    cfg = replace(cfg, designs=DesignsConfig(paper=True, nominal=False, robust=False, custom=(("given", GIVEN),)))
    cfg = replace(cfg, sweep=replace(cfg.sweep, worst_case=False))
    cfg = replace(cfg, tracking=TrackingConfig(enabled=False), shaping=ShapingConfig(enabled=False))  # no tuning
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(figures, "_svg", lambda fig: (figures.plt.close(fig), "<svg></svg>")[1])
        run_dir = run_study(cfg, progress=None)
    parser = _Tables()
    parser.feed((run_dir / "report.html").read_text(encoding="utf-8"))
    tuning = json.loads((run_dir / "tuning.json").read_text(encoding="utf-8"))
    summaries = {name: json.loads((run_dir / "sweeps" / name / "summary.json").read_text(encoding="utf-8"))
                 for name in tuning["designs"]}
    return parser, tuning, summaries


def _table(parser: _Tables, last_header: str) -> dict:
    found = [t for t in parser.tables if t["header"] and t["header"][-1] == last_header]
    assert len(found) == 1, [t["header"] for t in parser.tables]
    return found[0]


def _num(text: str) -> float | None:
    """A printed number back to a float (``—`` is None, ``∞`` inf, the typographic minus a minus)."""
    text = text.replace("−", "-").strip()
    if text == "—":
        return None
    if text in ("∞", "-∞"):
        return math.copysign(math.inf, -1.0 if text.startswith("-") else 1.0)
    return float(text)


def _matches(text: str, value, digits: int = 3) -> bool:
    """Does ``text`` print ``value`` to ``digits`` significant digits (None prints as —)?"""
    got = _num(text)
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return got is None
    if got is None:
        return False
    value = float(value)
    if math.isinf(value) or math.isinf(got):
        return got == value
    if value == 0:
        return got == 0
    return abs(got - value) <= 0.5 * 10 ** (math.floor(math.log10(abs(value))) - digits + 1) * (1 + 1e-9)


def _pct_matches(text: str, value) -> bool:
    if value is None:
        return text.strip() == "—"
    if not text.endswith("%"):
        return False
    return abs(value) < 1e-12 and text.strip() == "0 %" or _matches(text[:-1], 100 * float(value))


def _interval_matches(text: str, p: dict | None) -> bool:
    if not p:
        return text.strip() == "—"
    m = re.fullmatch(r"(.+ %|0 %) \[(.+ %), (.+ %)\]", text.strip())
    assert m, text
    est, lo, hi = m.groups()
    return (_pct_matches(est, p["estimate"]) and _pct_matches_digits(lo, p["wilson95"][0], 2)
            and _pct_matches_digits(hi, p["wilson95"][1], 2))


def _pct_matches_digits(text: str, value, digits: int) -> bool:
    if abs(value) < 1e-12:
        return text.strip() == "0 %"
    return _matches(text[:-1], 100 * float(value), digits)


def _verdict_word(stable) -> str:
    return "stable" if stable else "UNSTABLE"


def test_glance_table_is_the_json(study):
    parser, tuning, summaries = study
    t = _table(parser, "P(feedback + shaping beats shaping)")
    assert [r[0] for r in t["rows"]] == list(tuning["designs"])
    for row in t["rows"]:
        d, s = tuning["designs"][row[0]], summaries[row[0]]
        fs = s["per_method"]["feedback_shaping"]
        assert row[1] == _verdict_word(d["stable"])
        for cell, key in zip(row[2:7], ("damping_db", "gain_margin_db", "phase_margin_deg", "modulus_margin",
                                        "disk_margin")):
            assert _matches(cell, d[key]), (row[0], key, cell, d[key])
        assert _interval_matches(row[7], fs["p_unstable"]), row[7]
        assert _pct_matches(row[8], fs["quantiles"]["rms_error"]["median"]), row[8]
        assert _interval_matches(row[9], s["feedback_vs_shaping"]["feedback_better"]), row[9]


def test_glance_verdict_lines_carry_the_json_numbers(study):
    parser, tuning, summaries = study
    for name, d in tuning["designs"].items():
        line = next(v for v in parser.verdict if v.startswith(f"{name}: damping"))
        m = re.match(rf"{re.escape(name)}: damping (\S+) dB and modulus margin (\S+) on the nominal tube "
                     r"\((stable|unstable)\); under drift the loop is unstable in (.+\]) of (\d+) tubes", line)
        assert m, line
        assert _matches(m[1], d["damping_db"]) and _matches(m[2], d["modulus_margin"])
        assert m[3] == _verdict_word(d["stable"]).lower()
        assert _interval_matches(m[4], summaries[name]["per_method"]["feedback_shaping"]["p_unstable"])
        assert int(m[5]) == summaries[name]["samples"]


def test_tuning_table_is_the_json(study):
    parser, tuning, _ = study
    t = _table(parser, "solver")
    assert [r[0] for r in t["rows"]] == list(tuning["designs"])
    for row in t["rows"]:
        d = tuning["designs"][row[0]]
        for cell, key in zip(row[1:4], ("g", "r_c_over_r", "alpha")):
            assert _matches(cell, d[key], digits=4), (key, cell)
        assert row[4] == _verdict_word(d["stable"])
        keys = ("damping_db", "gain_margin_db", "phase_margin_deg", "modulus_margin", "disk_margin",
                "dc_gain_change_db", "controller_effort")
        for cell, key in zip(row[5:12], keys):
            assert _matches(cell, d[key]), (row[0], key, cell, d[key])
        wc = d.get("worst_case") or {}
        assert _matches(row[12], wc.get("damping_db")) and _matches(row[13], wc.get("modulus_margin"))
        assert row[14] == ("yes" if d["verified"] else "no")
        assert row[15].startswith(d["solver"]["status"])


def test_montecarlo_table_is_the_summaries(study):
    parser, tuning, summaries = study
    t = _table(parser, "failed")
    assert t["header"][:2] == ["design", "method"]
    rows = iter(t["rows"])
    n = 0
    for name, s in summaries.items():
        for m in s["methods"]:
            row = next(rows)
            pm = s["per_method"][m]
            q = pm["quantiles"]

            def qv(fig, level, q=q):
                return (q.get(fig) or {}).get(level)

            assert row[0] == (name if m.startswith("feedback") else "—")
            assert _interval_matches(row[2], pm["p_unstable"]), (name, m, row[2])
            assert _matches(row[3], qv("damping_db", "p05")), (name, m, row[3])
            assert _matches(row[4], qv("damping_db", "median")), (name, m, row[4])
            assert _matches(row[5], qv("modulus_margin", "p05")), (name, m, row[5])
            assert _pct_matches(row[6], qv("rms_error", "median")), (name, m, row[6])
            assert _pct_matches(row[7], qv("rms_error", "p95")), (name, m, row[7])
            assert _pct_matches(row[8], qv("peak_error", "median")), (name, m, row[8])
            assert int(row[9]) == pm["n_failed"]
            n += 1
    assert n == len(t["rows"]) > 4
