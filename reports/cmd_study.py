"""``pmbc study``: the main job -- reproduce, identify, tune, sweep and report."""

from __future__ import annotations

import argparse
import sys

from .config import load_config
from .study import run_study
from .cli import out_dir

HELP = "run a whole study (paper reproduction, tuning, Monte-Carlo sweeps) and write the HTML report"

EPILOG = """\
examples:
  pmbc study                                  # the paper's tube with built-in defaults -> out/study/report.html
  pmbc study --samples 2000 --out out/quick   # a quick look
  pmbc study --config mytube.toml --jobs 2    # your tube (see 'pmbc config --show-defaults')
  pmbc study --resume                         # continue an interrupted study (Ctrl-C keeps finished work)
  pmbc study --backend dask --scheduler tcp://10.0.0.5:8786
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = EPILOG
    parser.add_argument("--config", metavar="FILE", help="study TOML file (default: the paper's study)")
    parser.add_argument("--out", type=out_dir, metavar="DIR", help="run directory (default from the config: out/study)")
    parser.add_argument("--samples", type=int, metavar="N", help="Monte-Carlo samples per design")
    parser.add_argument("--jobs", type=int, metavar="N", help="parallel workers: -1 = all usable cores, N >= 1 = N workers (capped at the usable cores)")
    parser.add_argument("--backend", choices=("loky", "dask"), help="parallel backend of the sweeps")
    parser.add_argument("--scheduler", metavar="ADDRESS", help="dask.distributed scheduler (implies --backend dask)")
    parser.add_argument("--resume", action="store_true", help="reuse the finished stages of the same study")
    parser.add_argument("--force", action="store_true", help="replace a previous study in the run directory")
    parser.add_argument("--quiet", action="store_true", help="print only the path of the report")


def run(args: argparse.Namespace) -> int:
    if args.resume and args.force:
        raise ValueError("--resume and --force contradict each other (keep or discard the old study?); "
                         "give one of them")
    if args.out is not None and not args.out.strip():
        raise ValueError("--out is empty; give a directory such as out/study")
    config = load_config(args.config)
    backend = "dask" if args.scheduler else args.backend
    config = config.with_overrides(out=args.out, samples=args.samples, jobs=args.jobs, backend=backend,
                                   scheduler=args.scheduler)
    progress = None if args.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    run_dir = run_study(config, resume=args.resume, force=args.force, progress=progress)
    print(run_dir / "report.html")
    return 0
