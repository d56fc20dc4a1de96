"""Sphinx configuration of the pmbc documentation.

Build with ``.ci/build-docs`` (warnings are errors). Two pages are generated
here at build time from the installed package, so they cannot go stale:
``_generated/cli.rst`` from the argparse parsers of ``pmbc``, and
``_generated/errata.rst`` from :func:`pmbc.reports.reproduce.reproduce`, and
the API reference ``_generated/api/`` from the packages' ``__all__`` (see
``apigen.py`` for why not ``autosummary :recursive:``).
"""

from __future__ import annotations

import argparse
import inspect
import os
import sys
from pathlib import Path

import pmbc

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import apigen  # noqa: E402

project = "pmbc"
author = "pmbc developers"
release = version = pmbc.__version__
extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
    "sphinx_gallery.gen_gallery",
]
# intersphinx is not enabled: it downloads the other projects' inventories at
# build time, and the build must work offline.
# the tables only link; every page and directive is written by apigen
autosummary_generate = False
autodoc_default_options: dict = {}
numpydoc_show_class_members = False
numpydoc_validation_checks: set = set()
exclude_patterns = ["_build", "auto_examples/*.ipynb", "auto_examples/*.py", "auto_examples/*.zip",
                    "auto_examples/*.json", "auto_examples/*.md5"]
html_theme = "alabaster"
# wide enough for the examples' 100-column code and printed tables
html_theme_options = {"page_width": "1180px", "sidebar_width": "230px"}
html_static_path: list = []
suppress_warnings = ["config.cache"]

sphinx_gallery_conf = {
    "examples_dirs": str(HERE.parent / "examples"),
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"/plot_",
    "download_all_examples": False,
    "remove_config_comments": True,
    "matplotlib_animations": False,
    "within_subsection_order": "FileNameSortKey",
}
os.environ.setdefault("PMBC_EXAMPLES_SMALL", "1")


def _cli_page() -> str:
    from pmbc.reports.cli import build_parser

    parser = build_parser()
    lines = ["Command line", "============", "",
             "Generated from the argparse parsers of ``pmbc`` at documentation build time.", ""]
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, p in sub.choices.items():
        title = f"pmbc {name}"
        lines += [title, "-" * len(title), "", p.description or "", "", ".. code-block:: text", ""]
        lines += ["   " + line for line in p.format_help().splitlines()]
        lines.append("")
    return "\n".join(lines)


def _errata_page() -> str:
    from pmbc.reports.reproduce import reproduce

    rep = reproduce()
    lines = ["Errata of the paper", "===================", "",
             "Every printed number of the paper recomputed from Table 1 and the design knobs by "
             "``pmbc reproduce`` (generated at documentation build time; nothing here is typed in).", ""]
    for e in rep["errata"]:
        lines += [f"**{e['where']}**", "", f"- printed: ``{e['printed']}``", f"- computed: ``{e['computed']}``",
                  f"- {e['note']}", ""]
    return "\n".join(lines)


def _generate(app) -> None:
    out = HERE / "_generated"
    out.mkdir(exist_ok=True)
    for name, text in (("cli.rst", _cli_page()), ("errata.rst", _errata_page())):
        path = out / name
        if not path.exists() or path.read_text() != text:
            path.write_text(text)
    apigen.write_pages(out / "api")


def _no_type_docstring(app, what, name, obj, options, lines) -> None:
    """Module data without a ``#:`` comment would show its type's docstring (``str``, ``tuple``...)."""
    if what in ("data", "attribute") and not inspect.isclass(obj) and not inspect.isroutine(obj):
        type_doc = inspect.getdoc(type(obj)) or ""
        if type_doc and " ".join(" ".join(lines).split()) == " ".join(type_doc.split()):
            lines.clear()


def setup(app):
    app.connect("builder-inited", _generate)
    app.connect("autodoc-process-docstring", _no_type_docstring, priority=100)  # before numpydoc
