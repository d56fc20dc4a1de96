"""``pmbc config``: show the default study configuration, or check a file."""

from __future__ import annotations

import argparse

from .config import defaults_toml, load_config

HELP = "print the full default configuration (--show-defaults) or validate a study config (--check FILE)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_mutually_exclusive_group(required=True)
    g.add_argument("--show-defaults", action="store_true", help="print every key with its default and meaning")
    g.add_argument("--check", metavar="FILE", help="validate FILE and print it with all defaults filled in")
    parser.epilog = ("examples:\n  pmbc config --show-defaults > study.toml\n"
                     "  pmbc config --check study.toml\n")


def run(args: argparse.Namespace) -> int:
    if args.show_defaults:
        print(defaults_toml(), end="")
    else:
        print(defaults_toml(load_config(args.check)), end="")
    return 0
