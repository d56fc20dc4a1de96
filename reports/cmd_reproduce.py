"""``pmbc reproduce``: recompute the paper and list its errata."""

from __future__ import annotations

import argparse
from pathlib import Path

from .reproduce import reproduce, summary_lines
from .store import write_json
from .cli import out_dir

HELP = "reproduce the paper number by number (Table 2, eqs. 8-11, margins, scans) and list its errata"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=out_dir, default=Path("out/reproduction"),
                        help="output directory for reproduction.json (default: %(default)s)")
    parser.add_argument("--quiet", action="store_true", help="do not print the summary")
    parser.epilog = "examples:\n  pmbc reproduce\n  pmbc reproduce --out runs/paper"


def run(args: argparse.Namespace) -> int:
    rep = reproduce()
    path = write_json(Path(args.out) / "reproduction.json", rep, root=args.out)
    if not args.quiet:
        print("\n".join(summary_lines(rep)))
        print(f"wrote {path}")
    return 0
