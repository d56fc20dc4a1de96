"""Lazy names (model/_lazy.py): a sweep worker's imports stay small, every public name still resolves.

The reference is the defining module itself: each lazy name of ``pmbc``,
``pmbc.model`` and ``pmbc.robustness`` must be the very object the module
that defines it holds, and appear in ``dir()``.
"""

from __future__ import annotations

import importlib
import json
import subprocess
import sys

import pytest

HEAVY = ("pandas", "scipy.optimize", "scipy.stats", "casadi", "cvxpy", "pmbc.tuning", "pmbc.model.identify",
         "pmbc.robustness.summary", "pmbc.robustness.certify")


def test_a_sweep_worker_imports_none_of_the_summary_or_tuning_stack():
    # what a loky worker does before its first chunk: unpickle compute_chunk and sample a default chunk
    code = ("import json, sys\n"
            "from pmbc.robustness.sweep import compute_chunk\n"
            "from pmbc.robustness.uncertainty import DEFAULT_UNCERTAINTY\n"
            "DEFAULT_UNCERTAINTY.sample_chunk(0, 8, 8, seed=0)\n"
            f"print(json.dumps([m for m in {list(HEAVY)!r} if m in sys.modules]))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


@pytest.mark.parametrize("package", ["pmbc", "pmbc.model", "pmbc.robustness"])
def test_every_public_name_resolves_to_its_defining_object(package):
    mod = importlib.import_module(package)
    listed = set(dir(mod))
    for name in mod.__all__:
        value = getattr(mod, name)
        assert name in listed, (package, name)
        home = getattr(value, "__module__", None)
        if isinstance(value, type(mod)):
            assert value is importlib.import_module(value.__name__)
        elif home and home.startswith("pmbc") and hasattr(importlib.import_module(home), name):
            assert getattr(importlib.import_module(home), name) is value, (package, name)


def test_an_unknown_name_is_an_attribute_error_naming_it():
    import pmbc.robustness as rb

    with pytest.raises(AttributeError, match="no attribute 'summarize'"):
        rb.summarize  # noqa: B018
