"""The ``pmbc`` command line.

Each subcommand lives in its own module ``reports/cmd_<name>.py`` exposing

- ``HELP``: one line for ``pmbc --help``;
- ``add_arguments(parser)``: its flags (with examples in ``parser.epilog``);
- ``run(args) -> int``: the work, returning the exit code.

Errors a user can fix (bad input, bad config, missing file) surface as one
line on stderr and exit code 2, never a traceback. Ctrl-C exits with 130 and
leaves what was written (sweeps and studies are resumable).
"""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings

from pmbc.model import ConfigError

#: subcommand -> module; order is the order of ``pmbc --help``.
COMMANDS = {
    "reproduce": "pmbc.reports.cmd_reproduce",
    "identify": "pmbc.reports.cmd_identify",
    "tune": "pmbc.reports.cmd_tune",
    "shape": "pmbc.reports.cmd_shape",
    "sweep": "pmbc.reports.cmd_sweep",
    "certify": "pmbc.reports.cmd_certify",
    "study": "pmbc.reports.cmd_study",
    "report": "pmbc.reports.cmd_report",
    "config": "pmbc.reports.cmd_config",
}

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class UserError(Exception):
    """An error whose message is meant for the user as it stands (exit code 2)."""


def out_dir(text: str) -> str:
    """argparse ``type`` of every ``--out``: a non-empty directory name (``""`` is not ".")."""
    if not text.strip() or "\n" in text or "\x00" in text:
        raise argparse.ArgumentTypeError(f"--out {text!r} is not a directory name; give one such as out/run")
    return text


def _available(only: str | None = None) -> dict:
    """The subcommands' modules: only ``only``'s when it names one, else every one that imports."""
    mods = {}
    for name, path in COMMANDS.items() if only is None else [(only, COMMANDS[only])]:
        try:
            mods[name] = importlib.import_module(path)
        except ModuleNotFoundError as exc:
            if exc.name != path:
                raise
    return mods


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``pmbc sweep: error: ...``) and exit code 2."""

    def error(self, message: str):  # noqa: D401 - argparse API
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def _named_command(argv: list[str]) -> str | None:
    """The subcommand ``argv`` names: its first word that is not an option, if that is one of :data:`COMMANDS`.

    The top level has only flags (``--help``, ``--version``), so that word is the command;
    a top-level ``-h``/``--help`` before it asks for the list of every command (None).
    """
    for word in argv:
        if word in ("-h", "--help"):
            return None
        if not word.startswith("-"):
            return word if word in COMMANDS else None
    return None


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser of ``pmbc``; with ``only``, of that subcommand alone.

    ``main`` builds the parser of the command it was given only: each command's
    module imports its own stack (``pmbc study`` the tuner, CasADi and
    matplotlib), and importing all nine cost ``pmbc sweep`` 3.8 s before it
    started, against 0.9 s for its own module (measured on a loaded 2-core
    machine). ``pmbc --help`` and anything that names no command build the whole parser.
    """
    parser = _Parser(
        prog="pmbc",
        description="Tune and stress-test physical-model-based controllers of piezo tube scanners.",
        epilog="Run 'pmbc <command> --help' for the flags and examples of one command.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    from . import __version__

    parser.add_argument("--version", action="version", version=f"pmbc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="<command>", parser_class=_Parser)
    for name, mod in _available(only).items():
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_named_command(argv))
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return EXIT_USAGE
    # a warning for the user is one line too, not a source location
    old_format = warnings.formatwarning
    warnings.formatwarning = lambda message, *a, **k: f"pmbc {args.command}: warning: {message}\n"
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print(f"pmbc {args.command}: interrupted; finished work is kept and can be resumed", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (UserError, ConfigError, ValueError, OSError) as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in msg:
            msg = f"{msg}: {exc.filename}"
        print(f"pmbc {args.command}: error: {msg}", file=sys.stderr)
        return EXIT_USAGE
    finally:
        warnings.formatwarning = old_format


def entry() -> int:
    """The ``pmbc`` console script: :func:`main`, then a quick end of the process.

    The interpreter's final garbage collections walk every object the
    imports made (numba, llvmlite, pyarrow: 0.3 s after a sweep) for nothing
    that outlives the process; frozen, they are skipped (files are closed by
    the commands themselves, never left to a collector). :func:`main` itself
    is for callers that go on running, such as tests.
    """
    code = main()
    import gc

    gc.freeze()
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(entry())
