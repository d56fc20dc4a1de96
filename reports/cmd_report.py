"""``pmbc report RUN_DIR``: re-render the HTML report of a finished study, computing nothing again."""

from __future__ import annotations

import argparse
from pathlib import Path

from pmbc.robustness.store import run_lock

from .report import write_report

HELP = "re-render RUN_DIR/report.html from a study's saved results (no stage is recomputed)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="RUN_DIR", help="a study run directory (holds study.json)")
    parser.add_argument("--jobs", type=int, default=-1, metavar="N",
                        help="draw the figures on N processes: -1 = all usable cores (default, as pmbc study), "
                             "1 = this process only; the page is the same either way")
    parser.epilog = "examples:\n  pmbc report out/study\n  pmbc report out/study --jobs 1\n"


def run(args: argparse.Namespace) -> int:
    run_dir = Path(args.run_dir)
    if not (run_dir / "study.json").is_file():
        raise ValueError(f"{run_dir} is not a pmbc study run directory (no study.json); "
                         "run 'pmbc study --out DIR' first")
    # the report is drawn only from files that verify (every chunk against the manifest), and not while
    # a study is still writing them
    with run_lock(run_dir):
        print(write_report(run_dir, n_jobs=args.jobs))
    return 0
