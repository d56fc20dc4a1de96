"""Report figures: inline SVG, deterministic, escaped, with axes and data."""

import numpy as np
import pytest

from pmbc.reports import figures

F = np.geomspace(10, 1e4, 50)


def test_bode_svg_is_inline_deterministic_and_drawn():
    H = {"open loop": 1 / (1 + 1j * F / 800), "paper": 1 / (1 + 1j * F / 200)}
    a, b = figures.bode(F, H, "t"), figures.bode(F, H, "t")
    assert a == b  # fixed hash salt, no date: re-rendering gives the same bytes
    assert a.startswith("<svg") and "<?xml" not in a and "<path" in a
    assert "frequency (Hz)" in a and "phase (deg)" in a


def test_user_text_in_figures_is_escaped():
    svg = figures.histograms({"<script>alert(1)</script>": np.arange(10.0)}, "x", "t")
    assert "<script>" not in svg and "&lt;script&gt;" in svg


def test_histogram_counts_missing_values_and_survives_all_nan():
    svg = figures.histograms({"a": np.array([1.0, np.nan, 2.0]), "b": np.full(3, np.nan)}, "x", "t")
    assert "1 without a value" in svg and "3 without a value" in svg


def test_every_figure_kind_renders():
    t = np.linspace(0, 0.025, 64, endpoint=False)
    assert "<path" in figures.scan_plot(t, np.sin(t), {"shaping": np.cos(t)}, "s")
    assert "<path" in figures.pole_zero({"paper": np.array([-1 + 2j, -1 - 2j])}, {"open loop": np.array([3.0])})
    assert "<path" in figures.binned({"a": [1, 2, 3]}, {"a": [0.1, 0.2, 0.3]}, "x", "y", "t", log_y=True)
    assert "<path" in figures.probability_bars(["paper", "robust"], [0.1, 0.0], [0.05, 0.0], [0.2, 0.01], "p")


@pytest.mark.parametrize("text", ["$\\frac{$", "cost $5", "$x$ and $", "a_{b}^c \\alpha"])
def test_user_text_in_figures_is_plain_text_not_mathtext(text):
    """A "$" in a design or study name must not start mathtext (which raises on "$\\frac{$")."""
    f = np.logspace(1, 3, 20)
    svg = figures.bode(f, {text: 1 / (1j * f + 1)}, title=text)
    assert svg.startswith("<svg")
    svg = figures.probability_bars([text], [0.1], [0.05], [0.2], title=text)
    assert svg.startswith("<svg")
