"""``pmbc report RUN_DIR``: re-render the HTML report of a finished study, computing nothing again."""

from __future__ import annotations

import argparse

from .report import write_report

HELP = "re-render RUN_DIR/report.html from a study's saved results (no stage is recomputed)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="RUN_DIR", help="a study run directory (holds study.json)")
    parser.epilog = "examples:\n  pmbc report out/study\n"


def run(args: argparse.Namespace) -> int:
    print(write_report(args.run_dir))
    return 0
