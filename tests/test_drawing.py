"""reports.drawing: figures recorded by the sections, drawn at the end on one or more processes.

The reference of every slot is the figure function called directly, here;
the page-level check (the whole report the same with one or two streams) is
in tests/test_report.py.
"""

from __future__ import annotations

import pytest

from pmbc.reports import figures
from pmbc.reports.drawing import Drawing, draw_all, later


def _bars(title: str, p: float) -> tuple:
    return (["a", "b"], [p, 0.5 * p], [0.0, 0.0], [min(1.0, 2 * p), p], title)


def _tree():
    """A page-like context: figures in dicts, in a list, nested; plain values beside them."""
    args = {name: _bars(name, p) for name, p in (("first", 0.1), ("second", 0.2), ("third", 0.3), ("fourth", 0.4))}
    tree = {
        "title": "page",
        "figures": {"x": {"svg": later(figures.probability_bars, *args["first"]), "caption": "one"},
                    "y": None},
        "list": [later(figures.probability_bars, *args["second"]), 3,
                 {"deep": [{"svg": later(figures.probability_bars, *args["third"], styles=None)}]}],
        "last": later(figures.probability_bars, *args["fourth"]),
    }
    return tree, {name: figures.probability_bars(*a) for name, a in args.items()}


@pytest.mark.parametrize("n_jobs", [1, 2])
def test_every_slot_gets_the_figure_of_its_own_call(n_jobs):
    tree, ref = _tree()
    assert draw_all(tree, n_jobs) == 4
    assert tree["figures"]["x"]["svg"] == ref["first"]
    assert tree["list"][0] == ref["second"]
    assert tree["list"][2]["deep"][0]["svg"] == ref["third"]
    assert tree["last"] == ref["fourth"]
    # what was not a figure is left as it was
    assert (tree["title"], tree["figures"]["y"], tree["list"][1], tree["figures"]["x"]["caption"]) == \
        ("page", None, 3, "one")
    assert len({ref[k] for k in ref}) == 4  # four different figures: a swapped slot would show


def test_a_figure_in_a_tuple_is_refused_rather_than_left_undrawn():
    with pytest.raises(TypeError, match="tuple"):
        draw_all({"a": (later(figures.probability_bars, *_bars("t", 0.1)),)})


def test_a_tree_without_figures_is_left_alone():
    tree = {"a": [1, {"b": "c"}], "d": None}
    assert draw_all(tree, 2) == 0
    assert tree == {"a": [1, {"b": "c"}], "d": None}


@pytest.mark.parametrize("n_jobs", [1, 2])
def test_a_failing_figure_raises_its_own_error(n_jobs):
    tree = {"ok": later(figures.probability_bars, *_bars("fine", 0.1)),
            "bad": later(figures.probability_bars, ["a"], [0.1, 0.2], [0.0], [0.3], "lengths differ")}
    with pytest.raises(ValueError):
        draw_all(tree, n_jobs)


def test_later_records_the_call_without_making_it():
    calls = []
    d = later(calls.append, 1)
    assert isinstance(d, Drawing) and calls == []
    assert "append" in repr(d)
