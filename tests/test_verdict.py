"""reports.verdict: rankings and generated sentences from hand-built scheme tables.

The references are written here: which scheme must rank first follows from the
numbers of each table by the documented criterion (p95 absolute rms error with
unstable = inf, ties broken by P(unstable) then by the certified margin).
"""

import dataclasses
import math

import pytest

from pmbc.reports.verdict import SchemeFigures, decide, same


def S(scheme, p95, med=None, shape=0.001, gain=0.0, p_unst=0.0, loop=True, margin=None, n=1000):
    med = p95 / 2 if med is None else med
    return SchemeFigures(scheme=scheme, label=scheme.replace("_", " "), n=n, p95_rms_error=p95,
                         median_rms_error=med, p95_shape_error=shape, median_shape_error=shape / 2,
                         median_abs_gain_error=gain, p_unstable=p_unst, p_unstable_ci=(0.0, p_unst + 0.01),
                         has_loop=loop, stability_margin=margin)


def test_ranks_by_p95_with_unstable_as_infinite():
    # a loop unstable on 6 % of the tubes has p95 = inf and must rank below every stable scheme
    v = decide([S("shaping", 0.10, loop=False), S("feedback_shaping:paper", math.inf, med=0.06, p_unst=0.06),
                S("feedback_shaping:robust", 0.05)])
    assert [s.scheme for s in v.ranking] == ["feedback_shaping:robust", "shaping", "feedback_shaping:paper"]
    assert v.to_dict()["ranking"][2]["p95_rms_error"] == "inf"
    assert v.to_dict()["ranking"][0]["rank"] == 1


def test_ties_are_broken_by_p_unstable_then_margin():
    a = S("a", 0.0500, p_unst=0.002)
    b = S("b", 0.0502, p_unst=0.0, margin=1.3)   # within 1 % of a: a tie, and b never destabilises
    c = S("c", 0.0501, p_unst=0.0, margin=0.9)
    v = decide([a, b, c])
    assert [s.scheme for s in v.ranking] == ["b", "c", "a"]


def test_no_tie_across_a_real_gap():
    assert not same(0.05, 0.06) and same(0.05, 0.0504) and same(0.0, 5e-5)
    v = decide([S("a", 0.06, p_unst=0.0), S("b", 0.05, p_unst=0.001)])
    assert v.ranking[0].scheme == "b"


def test_sentences_name_only_varying_parameters_and_cite_the_index():
    sens = {"shaping": {"rms_error": {"gain_factor": {"first": 0.96, "total": 0.97},
                                      "resonance_factor": {"first": 0.01, "total": 0.02}},
                        "rms_shape_error": {"resonance_factor": {"first": 0.8, "total": 0.9},
                                            "piston_pole": {"first": 0.6, "total": 0.7}}}}
    v = decide([S("shaping", 0.1, gain=0.05, shape=0.002, loop=False)], sensitivity=sens,
               varying={"gain_factor", "resonance_factor"})
    text = " ".join(v.sentences)
    assert "Gain drift explains 97 % of the variance of shaping's absolute error (total Sobol index 0.97, Sobol figure)" in text
    assert "Resonance drift explains 90 %" in text
    assert "piston" not in text  # the config fixes the piston pole: never named


def test_gain_error_sentence_only_when_gain_drifts_and_dominates():
    s = S("shaping", 0.1, gain=0.05, shape=0.002, loop=False)
    assert any("mostly static gain" in x for x in decide([s], varying={"gain_factor"}).sentences)
    assert not any("mostly static gain" in x for x in decide([s], varying={"resonance_factor"}).sentences)
    small = S("shaping", 0.1, gain=0.001, shape=0.01, loop=False)
    assert not any("mostly static gain" in x for x in decide([small], varying={"gain_factor"}).sentences)


def test_a_stability_interval_reads_as_in_the_design_bullets():
    # the report's rule for an interval (reports/sections/fmt.py): each bound to two significant
    # digits, or to the first digit of the half-width if finer; the verdict once printed three
    # ("[1.41 %, 1.76 %]") where the per-design bullet below it printed "[1.4 %, 1.8 %]"
    loop = dataclasses.replace(S("feedback_shaping:paper", math.inf, p_unst=0.0157, margin=0.86),
                               p_unstable_ci=(0.014112, 0.017561))
    assert any("destabilises 1.57 % of the drifted tubes [1.4 %, 1.8 %]" in x for x in decide([loop]).sentences)
    narrow = dataclasses.replace(loop, p_unstable=0.969, p_unstable_ci=(0.9672, 0.9706))
    assert any("destabilises 96.9 % of the drifted tubes [96.7 %, 97.1 %]" in x
               for x in decide([narrow]).sentences)
    stable = dataclasses.replace(S("feedback_shaping:paper", 0.05, n=20000), p_unstable_ci=(0.0, 0.00019205))
    assert any("stable on all 20000 sampled tubes (P(unstable) in [0 %, 0.019 %], Wilson 95 %)" in x
               for x in decide([stable]).sentences)


def test_tube_note_only_when_given_and_unstable_share_reported():
    v = decide([S("feedback_shaping:paper", math.inf, p_unst=0.0157, margin=0.86)])
    assert not any("eq. (11)" in x for x in v.sentences)
    assert any("destabilises 1.57 %" in x and "scaled by 0.86" in x for x in v.sentences)
    v2 = decide([S("x", 0.1)], tube_note="On the paper's tube, eq. (11) as printed is unstable.")
    assert v2.sentences[0].startswith("On the paper's tube")


def test_certified_whole_box_sentence():
    v = decide([S("feedback_shaping:robust", 0.05, margin=1.8)])
    assert any("certified stable over the whole drift box" in x for x in v.sentences)
    # the tracking loop's certificate is that of both loops closed, and its sentence says so
    v = decide([S("tracking_loop", 0.03, margin=2.0), S("shaping", 0.1, loop=False)])
    assert any(x.startswith("Tracking loop is certified stable with both loops closed over the whole drift box "
                            "(robust stability margin k* ≥ 2,") for x in v.sentences), v.sentences


@pytest.mark.parametrize("margin, says", [
    (None, "no certificate covers it: its stability over the whole drift box rests on the samples"),
    (0.7, "certified stable with both loops closed only for the box scaled by 0.7"),
])
def test_a_loop_stable_on_every_sample_but_not_certified_says_so(margin, says):
    """Every loop gets a stability sentence: 0 unstable samples is not a guarantee over the box (k* < 1 or none)."""
    v = decide([S("tracking_loop", 0.03, margin=margin, n=20000), S("shaping", 0.1, loop=False)])
    hits = [x for x in v.sentences if x.startswith("Tracking loop is stable on all 20000 sampled tubes")]
    assert len(hits) == 1 and says in hits[0], v.sentences
    assert "[0 %, 1 %], Wilson 95 %" in hits[0]  # S() gives the interval (0, p_unstable + 0.01)
    assert not any("k* ≥" in x for x in v.sentences)  # no whole-box certificate sentence


@pytest.mark.parametrize("kwargs, msg", [
    ({"criterion": "mean"}, "criterion must be one of"),
])
def test_bad_input(kwargs, msg):
    with pytest.raises(ValueError, match=msg):
        decide([S("a", 0.1)], **kwargs)


@pytest.mark.parametrize("field, value, msg", [
    ("p95_rms_error", float("nan"), "p95_rms_error must be >= 0"),
    ("p_unstable", 1.5, "p_unstable must lie in"),
    ("n", 0, "n must be >= 1"),
    ("scheme", "", "scheme must be a non-empty string"),
])
def test_scheme_validation(field, value, msg):
    d = S("a", 0.1).to_dict()
    d.pop("extras")
    d["p_unstable_ci"] = tuple(d["p_unstable_ci"])
    d[field] = value
    with pytest.raises(ValueError, match=msg):
        SchemeFigures(**d)


def test_empty_and_duplicate_schemes_are_errors():
    with pytest.raises(ValueError, match="no scheme"):
        decide([])
    with pytest.raises(ValueError, match="unique"):
        decide([S("a", 0.1), S("a", 0.2)])


def test_grouped_sentences_name_every_member_and_the_range():
    sens = {k: {"rms_error": {"gain_factor": {"first": t, "total": t}}} for k, t in (("a", 0.9), ("b", 0.97), ("c", 0.6))}
    schemes = [S("a", 0.1, gain=0.05, shape=0.002), S("b", 0.2, gain=0.08, shape=0.004), S("c", 0.3, loop=False)]
    v = decide(schemes, sensitivity=sens, varying={"gain_factor"}, paired={("a", "c"): 0.25, ("b", "c"): 0.5})
    text = " ".join(v.sentences)
    assert "Gain drift explains 60 %–97 % of the variance of the absolute error of every scheme" in text
    assert "(total Sobol index 0.60–0.97, Sobol figure)" in text
    assert "So is that of 1 more scheme (b): median |g* − 1| 8 % against shape errors of 0.2 %." in text
    assert "tracking better than c: b in 50 %; a in 25 % of them" in text
    assert all(x[0].isupper() for x in v.sentences)


def test_one_sentence_per_loop_not_per_scheme_closing_it():
    a = S("feedback_shaping:paper", math.inf, p_unst=0.0157)
    b = S("feedback_raw:paper", math.inf, p_unst=0.0157)
    for s in (a, b):
        s.extras["design"] = "paper"
    v = decide([a, b, S("shaping", 0.1, loop=False)])
    hits = [x for x in v.sentences if "destabilises 1.57 %" in x]
    assert len(hits) == 1 and "The paper loop (" in hits[0]


def D(method, label, design, p95, **kw):
    """A loop scheme ``method:design`` labelled ``"<label> · <design>"``, as the report builds them."""
    s = S(f"{method}:{design}", p95, **kw)
    s = dataclasses.replace(s, label=f"{label} · {design}")
    s.extras["design"] = design
    return s


def _study_like():
    """Sixteen schemes as the README study has them: four loop methods on three designs, four without a design."""
    loops = [("feedback_shaping_calibrated", "feedback + shaping (calibrated inverse)"),
             ("feedback_shaping", "feedback + shaping"), ("feedback_raw", "feedback, raw triangle"),
             ("feedback_robust_shaping", "feedback + robust shaping")]
    out = [dataclasses.replace(S("tracking_loop", 0.03, margin=2.0), label="tracking loop · tracking"),
           dataclasses.replace(S("shaping", 0.11, loop=False), label="pure input shaping (eq. 5)"),
           dataclasses.replace(S("robust_shaping", 0.12, loop=False), label="robust input shaping"),
           dataclasses.replace(S("open_loop_raw", 0.5, loop=False), label="open loop, raw triangle")]
    out[0].extras["design"] = "tracking"
    for i, design in enumerate(("paper", "robust", "nominal")):
        for j, (m, label) in enumerate(loops):
            kw = {"p_unst": 0.0157, "margin": 0.833} if design == "paper" else {"margin": 2.0}
            out.append(D(m, label, design, 0.2 + 0.01 * (4 * i + j) if design != "paper" else math.inf, **kw))
    return out


def test_long_lists_of_schemes_are_named_by_what_they_leave_out_or_grouped_by_method():
    schemes = _study_like()
    sens = {s.scheme: {"rms_error": {"gain_factor": {"first": 0.9, "total": 0.9}}} for s in schemes
            if s.scheme != "open_loop_raw"}
    sens["open_loop_raw"] = {"rms_error": {"resonance_factor": {"first": 0.8, "total": 0.8}}}
    # the shape error: the piston pole drives the robust and nominal loops' four schemes
    for s in schemes:
        if s.scheme.endswith((":robust", ":nominal")):
            sens[s.scheme]["rms_shape_error"] = {"piston_pole": {"first": 0.7, "total": 0.7}}
    v = decide(schemes, sensitivity=sens, varying={"gain_factor", "resonance_factor", "piston_pole"})
    text = " ".join(v.sentences)
    # 15 of 16: named by the one left out (its label holds a comma, so lists are split by "; ")
    assert ("Gain drift explains 90 % of the variance of the absolute error of every scheme but open loop, "
            "raw triangle (total Sobol index 0.90, Sobol figure).") in text, v.sentences
    # of the schemes with a shape-error index, all: "every scheme"
    assert "the variance of the shape error of every scheme (total Sobol index 0.70" in text
    sens["tracking_loop"]["rms_shape_error"] = {"gain_factor": {"first": 0.6, "total": 0.6}}
    text = " ".join(decide(schemes, sensitivity=sens, varying={"gain_factor", "piston_pole"}).sentences)
    assert "the variance of the shape error of every scheme but tracking loop · tracking (total" in text
    # 8 of 16: their list, grouped by method, is shorter than the 8 others'
    for s in schemes:
        sens[s.scheme].setdefault("rms_shape_error", {"resonance_factor": {"first": 0.9, "total": 0.9}})
    text = " ".join(decide(schemes, sensitivity=sens, varying={"resonance_factor", "piston_pole"}).sentences)
    # 8 of 16, every scheme of two designs: said so
    assert ("The piston pole explains 70 % of the variance of the shape error of every scheme of the robust and "
            "nominal loops (total Sobol index 0.70") in text, text
    # 4 of 16, two methods on two designs: each method once, with its designs
    for s in schemes:
        if s.scheme.startswith(("feedback_raw:", "feedback_robust_shaping:")) and "piston_pole" in str(sens[s.scheme]):
            sens[s.scheme]["rms_shape_error"] = {"resonance_factor": {"first": 0.9, "total": 0.9}}
    text = " ".join(decide(schemes, sensitivity=sens, varying={"resonance_factor", "piston_pole"}).sentences)
    assert ("The piston pole explains 70 % of the variance of the shape error of feedback + shaping (calibrated "
            "inverse) · robust and nominal; feedback + shaping · robust and nominal (total Sobol index 0.70") in text


def test_loops_with_the_same_schemes_and_figures_share_one_stability_sentence():
    v = decide(_study_like())
    loops = [x for x in v.sentences if " loop" in x and ("certified" in x or "destabilis" in x)]
    methods = ("feedback + shaping (calibrated inverse); feedback + shaping; feedback, raw triangle; "
               "feedback + robust shaping")
    assert (f"The paper loop (shared by {methods}) destabilises 1.57 % of the drifted tubes [0 %, 2.6 %]; "
            "it is certified stable only for the box scaled by 0.833.") in loops, loops
    assert (f"The robust and nominal loops (each shared by {methods}) are certified stable over the whole drift "
            "box (robust stability margin k* ≥ 2, a certified lower bound), not only on the sampled tubes.") in loops
    assert any(x.startswith("Tracking loop · tracking is certified stable with both loops closed") for x in loops)
    assert len(loops) == 3
    # the nominal loop's schemes ranked in the reverse order: still the same schemes, one sentence
    schemes = [dataclasses.replace(s, p95_rms_error=1 - s.p95_rms_error) if s.scheme.endswith(":nominal") else s
               for s in _study_like()]
    assert sum("The robust and nominal loops (each shared by" in x for x in decide(schemes).sentences) == 1
    # another margin is another sentence
    schemes = [dataclasses.replace(s, stability_margin=1.5) if s.scheme.endswith(":nominal") else s
               for s in _study_like()]
    text = " ".join(decide(schemes).sentences)
    assert f"The robust loop (shared by {methods}) is certified stable over the whole drift box (robust " \
           "stability margin k* ≥ 2," in text
    assert f"The nominal loop (shared by {methods}) is certified stable over the whole drift box (robust " \
           "stability margin k* ≥ 1.5," in text
    # one scheme per loop, the same figures: grouped by method, the plural verb and "each"
    v = decide([D("feedback_shaping", "feedback + shaping", d, 0.05, p_unst=0.01, margin=0.9)
                for d in ("robust", "nominal")])
    assert ("Feedback + shaping · robust and nominal destabilise 1 % of the drifted tubes [0 %, 2 %]; each is "
            "certified stable only for the box scaled by 0.9.") in v.sentences


def test_a_long_paired_comparison_names_the_two_best_and_gives_the_others_range():
    labels = {f"s{i}": f"s{i}" for i in range(5)}
    paired = {(f"s{i}", "shaping"): f for i, f in enumerate((0.1, 0.969, 0.0016, 0.252, 0.05))}
    v = decide([S(k, 0.1) for k in labels] + [S("shaping", 0.11, loop=False)], paired=paired)
    assert ("Paired over the same tubes, tracking better than shaping: s1 in 96.9 %; s3 in 25.2 %; the 3 other "
            "schemes in 0.16 %–10 % of them (an unstable loop counts as worse; every share in the paired scatter "
            "figure).") in v.sentences, v.sentences


def test_a_paired_share_of_few_tubes_is_named_with_its_interval_and_the_tube_count():
    from scipy import stats

    # 3 of 3 tubes: "100 %" alone would read as a certainty; its Wilson interval (scipy's) says how sure
    ci = stats.binomtest(3, 3).proportion_ci(confidence_level=0.95, method="wilson")
    ci0 = stats.binomtest(0, 3).proportion_ci(confidence_level=0.95, method="wilson")
    paired = {("a", "shaping"): {"frac": 1.0, "n": 3, "ci": [ci.low, ci.high]},
              ("b", "shaping"): {"frac": 0.0, "n": 3, "ci": [ci0.low, ci0.high]}}
    v = decide([S("a", 0.1, n=3), S("b", 0.2, n=3), S("shaping", 0.11, loop=False, n=3)], paired=paired)
    (line,) = [s for s in v.sentences if s.startswith("Paired")]
    lo, hi = round(100 * ci.low), round(100 * ci0.high)  # 44 %, 56 %
    assert f"a in 100 % [{lo} %, 100 %]; b in 0 % [0 %, {hi} %] of the 3 tubes" in line, line
