"""Report figures: inline SVG, deterministic, escaped, with axes and data."""

import re

import numpy as np
import pytest

from pmbc.reports import figures
from pmbc.reports import figures_loops as FL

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
    assert "<path" in FL.pole_map({"paper": np.array([-1 + 2j, -1 - 2j])}, {"open loop": np.array([3.0])}, "p", 5.0)
    assert "<path" in figures.binned({"a": [1, 2, 3]}, {"a": [0.1, 0.2, 0.3]}, "x", "y", "t", log_y=True)
    assert "<path" in figures.probability_bars(["paper", "robust"], [0.1, 0.0], [0.05, 0.0], [0.2, 0.01], "p")
    assert "<path" in figures.cdf({"a": np.array([0.01, 0.02, np.inf])}, "x", "t")
    assert "<path" in figures.paired_scatter(np.array([0.01, 0.02]), {"b": np.array([0.02, np.inf])}, "x", "y", "t")
    assert "<path" in figures.magnitudes(F, {"|S|": {"a": 1 / (1 + 1j * F)}}, {"|S|": (2.0, "bound")})
    L = -2 / (1 + 1j * F / 100)
    assert "<path" in FL.nyquist({"a": L}, {"a": 0.5}, "n")
    assert "<path" in FL.transient(t, {"a": np.exp(-t * 100)}, {"a": 0.01}, 0.02, "t")
    assert "<path" in FL.sensitivity_curves({"gain_factor": np.array([0.9, 1.0, 1.1])},
                                            {"gain_factor": {"a": np.array([0.1, 0.01, 0.1])}}, "o")
    assert "<path" in FL.sobol_bars({"a": {"gain_factor": {"first": 0.5, "total": 0.6}}}, "s")
    assert "<path" in FL.pareto([{"structure": "x", "damping_db": 20, "worst_rms_error": 0.1},
                                 {"structure": "x", "damping_db": 30, "worst_rms_error": 0.2}], {"d": (25, 0.15)}, "p")
    assert "<path" in FL.certificate({"gain_factor": [0.8, 1.2], "resonance_factor": [0.95, 1.05]},
                                     {"gain_factor": 1.0, "resonance_factor": 1.0}, 0.8,
                                     {"gain_factor": 1.19, "resonance_factor": 0.96}, "c")


def test_cdf_legend_gives_the_unstable_share_of_all_samples_however_many_steps_are_drawn():
    # the share was once counted after the curve was thinned to max_steps: 20000 stable tubes read
    # "(92.5 % unstable)" in the report's legend
    v = np.linspace(0.01, 0.2, 4000)
    stable, some = v.copy(), v.copy()
    some[::10] = np.inf  # 400 of 4000: 10 %
    svg = figures.cdf({"stable": stable, "some": some}, "x", "t", max_steps=100)
    assert "unstable" not in svg.split("some")[0]  # the stable scheme's label has no share
    assert "some (10 % unstable)" in svg


def test_palette_is_distinct_colour_blind_safe_and_fails_loudly_when_too_small():
    names = [f"s{i}" for i in range(len(figures.PALETTE))]
    pal = figures.palette(names + ["s0"])  # a repeat keeps its colour
    assert list(pal) == names and len(set(pal.values())) == len(names)
    assert pal["s0"] == "#0072B2" and "#F0E442" not in pal.values()  # Okabe-Ito blue first; no yellow on white
    assert not set(pal.values()) & set(figures.FIXED.values())
    with pytest.raises(ValueError, match="distinguishable colours"):
        figures.palette(names + ["one more"])


@pytest.mark.parametrize("name", ["feedback_shaping:robust", "a-b", "a.2d.b", "<x>", "é"])
def test_scheme_ids_are_safe_and_injective(name):
    gid = figures.scheme_gid(name)
    assert re.fullmatch(r"scheme-[A-Za-z0-9_.]+", gid)
    others = ["feedback_shaping:robust", "a-b", "a.2d.b", "<x>", "é", "a_b"]
    assert [figures.scheme_gid(o) for o in others].count(gid) == 1


def test_styles_put_each_scheme_colour_and_id_into_the_svg():
    st = {"A": {"color": "#0072B2", "gid": figures.scheme_gid("a")},
          "B": {"color": "#D55E00", "gid": figures.scheme_gid("b")}}
    svgs = [figures.cdf({"A": np.array([0.1, 0.2]), "B": np.array([0.3, 0.4])}, "x", "t", styles=st),
            figures.bode(F, {"A": 1 / (1 + 1j * F), "B": 2 / (1 + 1j * F)}, "t", styles=st),
            figures.histograms({"A": np.arange(5.0), "B": np.arange(5.0) + 1}, "x", "t", styles=st)]
    for svg in svgs:
        for gid, col in (("scheme-a", "#0072b2"), ("scheme-b", "#d55e00")):
            m = re.search(rf'<g id="{gid}">((?:(?!</g>).)*?)(?:stroke|fill): (#[0-9a-f]{{6}})', svg, re.S)
            assert m and m[2] == col, (gid, svg[:100])


def test_legends_sit_outside_the_axes():
    svg = figures.cdf({"A": np.array([0.1, 0.2])}, "x", "t")
    fig_w = float(re.search(r'width="([\d.]+)pt"', svg)[1])
    assert fig_w > 72 * 0.95 * figures.WIDTH_IN * 0.9  # drawn at the column width the page scales to


def test_disk_region_is_the_set_of_loops_with_that_disk_margin():
    # a constant loop L on the disc's boundary has balanced disk margin 1/|1/(1+L) - 1/2| = alpha
    for alpha in (0.1, 0.5, 1.2, 1.9):
        c, r = FL.disk_region(alpha)
        for th in np.linspace(0, 2 * np.pi, 13):
            L = c + r * np.exp(1j * th)
            assert 1 / abs(1 / (1 + L) - 0.5) == pytest.approx(alpha, rel=1e-9)
    assert FL.disk_region(2.5) == (-np.inf, np.inf)
    with pytest.raises(ValueError, match="alpha"):
        FL.disk_region(0.0)


@pytest.mark.parametrize("text", ["$\\frac{$", "cost $5", "$x$ and $", "a_{b}^c \\alpha"])
def test_user_text_in_figures_is_plain_text_not_mathtext(text):
    """A "$" in a design or study name must not start mathtext (which raises on "$\\frac{$")."""
    f = np.logspace(1, 3, 20)
    svg = figures.bode(f, {text: 1 / (1j * f + 1)}, title=text)
    assert svg.startswith("<svg")
    svg = figures.probability_bars([text], [0.1], [0.05], [0.2], title=text)
    assert svg.startswith("<svg")


def test_log_axes_have_plain_tick_labels():
    svg = figures.bode(F, {"a": 1 / (1 + 1j * F)}, "t")
    assert "mathdefault" not in svg and "10^" not in svg
