"""``pmbc sweep``: Monte-Carlo sweep of drifting tubes, feedback against pure input shaping.

Reads the ``[uncertainty]`` and ``[sweep]`` tables of a TOML file (other
tables, e.g. of a study config, are ignored), runs
:func:`robustness.run_sweep` into a run directory (manifest and one Parquet
file per chunk, resumable), summarises it with
:func:`robustness.summarise_run` (Monte-Carlo statistics and the worst-case
search) into ``summary.json`` and prints the headline figures.
"""

from __future__ import annotations

import argparse
import difflib
import sys
from pathlib import Path

from pmbc.model import ConfigError

from pmbc import robustness as rb

from pmbc.robustness.store import run_lock
from pmbc.robustness.sweep import resolve_jobs

from .tomlfile import located, read_toml
from .cli import out_dir
from .verdict import box_verdict

HELP = "Monte-Carlo sweep of drifting tubes: feedback vs pure input shaping (resumable, parallel)"

_TABLES = ("sweep", "uncertainty")

EPILOG = """\
examples:
  pmbc sweep                                   # paper's design, default drift, 10^4 samples -> out/sweep/
  pmbc sweep --samples 100000 --jobs 2 --out out/big
  pmbc sweep --config sweep.toml --resume      # continue an interrupted run (same config)
  pmbc sweep --backend dask --jobs 4           # a local Dask cluster of 4 worker processes
  pmbc sweep --scheduler tcp://10.0.0.5:8786   # an existing dask.distributed cluster

config (TOML; every key optional):
  [sweep]
  samples = 10000
  seed = 0
  chunk_size = 2048            # samples per Parquet file / unit of work
  sampler = "random"           # or "lhs", "sobol"
  feedback_sign = 1            # q = r + sign*K*v2; +1 stabilises the paper's design
  [sweep.design]               # default: g = 1.6, r_c_over_r = 40, alpha = 10, c_t = 10e-9
  g = 1.6
  [uncertainty.gain_factor]
  distribution = "uniform"     # uniform, loguniform, normal, truncnormal, lognormal, fixed
  low = 0.8
  high = 1.2
  [uncertainty]
  piston_pole = "none"         # eq. (4) plant; default log-uniform 1-100 rad/s
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = EPILOG
    parser.add_argument("--config", metavar="FILE", help="TOML file with [sweep] and [uncertainty] tables")
    parser.add_argument("--samples", type=int, metavar="N", help="number of samples (overrides the config)")
    parser.add_argument("--seed", type=int, metavar="S", help="random seed (overrides the config)")
    parser.add_argument("--jobs", type=int, default=1, metavar="N",
                        help="worker processes (loky) or local Dask workers; -1 = all usable cores, N >= 1 = N workers, "
                             "capped at the usable cores (default 1)")
    parser.add_argument("--backend", choices=rb.BACKENDS, default="loky", help="parallel backend (default loky)")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="address of a running dask.distributed scheduler (implies --backend dask)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the sweep in --out: keep verified chunks, recompute missing/corrupt ones")
    parser.add_argument("--force", action="store_true", help="overwrite a sweep already in --out (or write into a directory that holds other files)")
    parser.add_argument("--out", type=out_dir, default="out/sweep", metavar="DIR", help="run directory (default out/sweep)")
    parser.add_argument("--no-worst-case", action="store_true", help="skip the worst-case search")
    parser.add_argument("--quiet", action="store_true", help="no progress bar, no summary table")


def load_config(path: str | None) -> tuple[rb.SweepConfig, rb.Uncertainty]:
    """The sweep config and uncertainty of a TOML file (defaults without one).

    Other tables (e.g. of a study config) are ignored, but a near-miss of
    ``[sweep]``/``[uncertainty]`` is an error; errors carry ``file:line``.
    """
    if not path:
        return rb.SweepConfig.from_dict(None), rb.Uncertainty.from_dict(None)
    p = Path(path)
    doc, lines = read_toml(p)
    try:
        for key in doc:
            if key not in _TABLES:
                close = difflib.get_close_matches(key, _TABLES, n=1, cutoff=0.75)
                if close:
                    raise ConfigError(f"unknown table [{key}]; did you mean [{close[0]}]?", key=key)
        return rb.SweepConfig.from_dict(doc.get("sweep")), rb.Uncertainty.from_dict(doc.get("uncertainty"))
    except ConfigError as exc:
        raise located(exc, p, lines) from None


def _fmt(v, spec: str = ".3g") -> str:
    if v is None:
        return "-"
    if isinstance(v, str):
        return v
    return format(v, spec)


def format_summary(summary: dict) -> str:
    """A short, readable text of a sweep summary."""
    lines = []
    run = summary.get("run", {})
    if run:
        lines.append(f"{summary['samples']} samples x {len(summary['methods'])} methods in {run['directory']} "
                     f"({run['computed_chunks']} chunks computed, {run['skipped_chunks']} reused, "
                     f"{_fmt(run['seconds'], '.1f')} s, {_fmt(run['samples_per_second'], '.0f')} samples/s)")
    if not summary.get("nominal", {}).get("feedback_shaping", {}).get("stable", True):
        lines.append("warning: the design does not stabilise its own nominal tube (check feedback_sign)")
    w = max([17] + [len(m) for m in summary["per_method"]])  # the method column fits its longest name
    head = f"{'method':<{w}} {'P(unstable) [95% CI]':<24} {'damping dB p05/med':<18} " \
           f"{'mod. margin p05':<16} {'rms error med/p95':<18} failed"
    lines.append(head)
    for m, e in summary["per_method"].items():
        p = e["p_unstable"]
        ci = p["wilson95"]
        q = e["quantiles"]
        damp = q.get("damping_db", {})
        mod = q.get("modulus_margin", {})
        rms = q.get("rms_error", {})
        lines.append(
            f"{m:<{w}} {_fmt(p['estimate'], '.4f')} [{_fmt(ci[0], '.4f')}, {_fmt(ci[1], '.4f')}]  "
            f"{_fmt(damp.get('p05'), '.1f'):>7}/{_fmt(damp.get('median'), '.1f'):<10} "
            f"{_fmt(mod.get('p05'), '.3f'):<16} {_fmt(rms.get('median'), '.3g'):>7}/{_fmt(rms.get('p95'), '.3g'):<10} "
            f"{e['n_failed']}")
    sm = summary.get("stability_margin")
    if sm:
        up = "none found" if sm.get("upper") is None else _fmt(sm["upper"], ".4g")
        lines.append(f"certified robust stability margin k*: lower {_fmt(sm['lower'], '.4g')}, upper {up} "
                     f"({sm['status']}; {box_verdict(sm.get('lower'), sm.get('upper'))})")
    vs = summary.get("feedback_vs_shaping")
    if vs:
        fb = vs["feedback_better"]
        lines.append(f"feedback+shaping tracks better than pure shaping in {100 * fb['estimate']:.1f} % "
                     f"[{100 * fb['wilson95'][0]:.1f}, {100 * fb['wilson95'][1]:.1f}] of samples "
                     f"(median rms ratio {_fmt(vs['rms_ratio_feedback_over_shaping'].get('median'))})")
    wc = summary.get("worst_case")
    if wc:
        lines.append("worst case in the box (differential evolution) vs Monte-Carlo extreme:")
        seen = set()
        for w in wc:
            key = (w["figure"], w["value"], w["status"]) if w["figure"] != "rms_error" else (w["method"],)
            if key in seen:
                continue
            seen.add(key)
            who = "feedback loop" if w["figure"] != "rms_error" else w["method"]
            val = "unstable" if w["status"] == "unstable" else _fmt(w["value"], ".4g")
            pt = ", ".join(f"{k}={_fmt(v, '.4g')}" for k, v in w["point"].items()
                           if v is not None and k != "feedthrough_factor")
            lines.append(f"  {w['sense']} {w['figure']:<15} {who:<17} {val:<10} (MC {_fmt(w['monte_carlo'], '.4g')}) "
                         f"at {pt}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    if args.resume and args.force:
        raise ValueError("--resume and --force contradict each other (keep or discard the old results?); "
                         "give one of them")
    if not str(args.out).strip():
        raise ValueError("--out is empty; give a directory such as out/sweep")
    config, uncertainty = load_config(args.config)
    config = config.with_overrides(samples=args.samples, seed=args.seed)
    if args.no_worst_case:
        config = config.with_overrides(worst_case=False)
    n_jobs = resolve_jobs(args.jobs, remote=bool(args.scheduler))
    with run_lock(args.out):  # one writer from the first chunk to summary.json
        result = rb.run_sweep(config, uncertainty, out=args.out, n_jobs=n_jobs, backend=args.backend,
                              scheduler=args.scheduler, resume=args.resume, force=args.force,
                              progress=False if args.quiet else None)
        # the summary's passes and searches run on this machine: its loky streams, not a Dask cluster's
        local_jobs = n_jobs if args.backend == "loky" and not args.scheduler else 1
        summary = rb.summarise_run(result, config, uncertainty, n_jobs=local_jobs)
        summary["run"] = result.run_info("dask" if args.scheduler else args.backend, n_jobs)
        # the guarantee beside the sample estimate: every tube of the box scaled by < lower is stable
        summary["stability_margin"] = rb.margin_summary(config.design, uncertainty, tube=config.tube,
                                                        sign=config.feedback_sign)
        path = result.store.write_json("summary.json", summary)
    if not args.quiet:
        print(format_summary(summary))
    print(f"wrote {path}", file=sys.stdout)
    return 0
