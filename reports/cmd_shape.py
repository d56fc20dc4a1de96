"""``pmbc shape``: a shaped input designed for the whole drifting family, compared with eq. (5).

Designs the input coefficients by :func:`tuning.shaping.design_shaping` over
training tubes, evaluates the design and eq. (5) on fresh tubes (never the
training ones) with the model's exact steady-state evaluation, prints the
comparison and writes ``DIR/shaping.json`` (default ``out/shape/``)::

    {scan: {frequency_hz, amplitude, max_harmonic}, loop: "open" | design dict,
     objective, error, train: {n, source}, solver: {name, status, seconds},
     harmonics: [{order, freq_hz, target: [re, im], nominal_inverse: [re, im],
                  robust: [re, im], nominal_response: [re, im]}],
     constraints: [{name, bound, value, active}],
     fresh: {n, eq5: {median, p95, max}, robust: {median, p95, max}}}

The waveform of a coefficient list ``c`` is ``q(t) = sum_k Im(c_k e^{j w_k t})``;
``nominal_inverse = target / nominal_response`` is eq. (5).

Training tubes (``source``): ``draws`` from the ``[uncertainty]`` distribution
(Monte-Carlo, chunk 0 of ``seed``), ``box`` the ``[scenarios]`` grid with its
vertices, or ``both``. Fresh tubes are chunk 1 of the same seed (independent
of the training draws, :func:`robustness.uncertainty.chunk_seed`).

Configuration (TOML, every table optional)::

    [shaping]      # tuning.ShapingSpec keys (objective, error, beta, max_charge, max_voltage,
                   # c_t, max_slew, hf_cutoff_hz, max_hf_rms, solver, accuracy) and
                   # loop ("open" | "paper"), feedback_sign, train, fresh, source, seed
    [plant]        # the nominal tube, as in pmbc tune
    [uncertainty]  # robustness.Uncertainty.from_dict
    [scenarios]    # tuning.ScenarioBox.from_dict
    [scan]         # model.Scan fields
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import fields
from pathlib import Path
from typing import Any

from pmbc import model
from pmbc.model import ConfigError, check_keys
from pmbc.model._checks import check_choice, check_int, config_call
from pmbc.robustness import DEFAULT_UNCERTAINTY, Uncertainty
from pmbc.tuning import DEFAULT_BOX, ScenarioBox
from pmbc.tuning.shaping import ShapingError, ShapingSpec

from .cmd_tune import plant_from_dict
from .cli import out_dir
from .shaping import SOURCES, shaping_document
from .store import check_writable_dir, read_json, write_json
from .tomlfile import located, read_toml

HELP = "design a robust shaped input over a drifting tube family (cvxpy) and compare it with eq. (5)"

TABLES = ("shaping", "plant", "uncertainty", "scenarios", "scan")
#: [shaping] keys that are not ShapingSpec fields
RUN_KEYS = ("loop", "feedback_sign", "train", "fresh", "source", "seed")
EXIT_NO_DESIGN = 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, default=None,
                        help="TOML file with [shaping], [plant], [uncertainty], [scenarios], [scan] "
                             "(default: built-in)")
    parser.add_argument("--objective", choices=("worst", "mean", "cvar"), default=None,
                        help="statistic of the per-tube error to minimise (default: worst)")
    parser.add_argument("--error", choices=("absolute", "shape"), default=None,
                        help="absolute error, or shape error after the static gain recalibration (default: shape)")
    parser.add_argument("--loop", default=None,
                        help="open (pure shaping, default), paper (the paper's controller), or a JSON file "
                             "with a design {g, r_c_over_r, alpha[, c_t]} (e.g. one entry of tuning.json)")
    parser.add_argument("--train", type=int, default=None, help="Monte-Carlo training tubes (default 200)")
    parser.add_argument("--fresh", type=int, default=None, help="fresh verification tubes (default 2000)")
    parser.add_argument("--seed", type=int, default=None, help="seed of the draws (default 0)")
    parser.add_argument("--out", type=out_dir, default=Path("out/shape"),
                        help="output directory for shaping.json (default: %(default)s)")
    parser.add_argument("--quiet", action="store_true", help="do not print the comparison")
    parser.epilog = (
        "examples:\n"
        "  pmbc shape\n"
        "  pmbc shape --objective cvar --error absolute --train 500 --seed 3\n"
        "  pmbc shape --loop paper --out runs/shape\n\n"
        "shape.toml:\n"
        "  [shaping]\n"
        "  source = \"both\"          # draws, box or both\n"
        "  max_charge = 6e-6         # C, on the nominal tube charge\n"
        "  [uncertainty]\n"
        "  gain_factor = 1.0         # resonance, damping and piston drift only"
    )


def _load(path: Path | None):
    if path is None:
        return {}, lambda exc: exc
    cfg, lines = read_toml(Path(path))
    try:
        check_keys("", cfg, TABLES)
        for name, table in cfg.items():
            if not isinstance(table, dict):
                raise ConfigError(f"{name!r} must be a table [{name}], got a {type(table).__name__}", key=name)
    except ConfigError as exc:
        raise located(exc, Path(path), lines) from None
    return cfg, lambda exc: located(exc, Path(path), lines)


def _design_from_file(path: Path) -> model.Design:
    data = read_json(path)
    if isinstance(data, dict) and isinstance(data.get("design"), dict):
        data = data["design"]
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a JSON object with g, r_c_over_r and alpha")
    names = [f.name for f in fields(model.Design)]
    missing = [k for k in ("g", "r_c_over_r", "alpha") if k not in data]
    if missing:
        raise ConfigError(f"{path}: the design needs {', '.join(missing)} (a design of tuning.json's 'designs')")
    return config_call(str(path), model.Design, **{k: data[k] for k in names if k in data})


def _count(args: argparse.Namespace, run_cfg: dict, name: str, default: int, lo: int, hi: int | None) -> int:
    """``--name`` if given, else ``[shaping] name`` or ``default``, checked; the error names where it came from."""
    flag = getattr(args, name)
    if flag is not None:
        return check_int(f"--{name}", flag, lo=lo, hi=hi)
    return config_call("shaping", check_int, name, run_cfg.get(name, default), lo=lo, hi=hi)


def run(args: argparse.Namespace) -> int:
    cfg, locate = _load(args.config)
    out = check_writable_dir(args.out)  # before the solves, not after them
    table = dict(cfg.get("shaping", {}))
    try:
        check_keys("shaping", table, [f.name for f in fields(ShapingSpec)] + list(RUN_KEYS))
        run_cfg = {k: table.pop(k) for k in RUN_KEYS if k in table}
        for key, flag in (("objective", args.objective), ("error", args.error)):
            if flag is not None:
                table[key] = flag
        spec = ShapingSpec.from_dict(table)
        base = Path(args.config).parent if args.config else Path(".")
        tube = plant_from_dict(cfg.get("plant"), base)
        unc = Uncertainty.from_dict(cfg["uncertainty"]) if "uncertainty" in cfg else DEFAULT_UNCERTAINTY
        box = ScenarioBox.from_dict(cfg["scenarios"]) if "scenarios" in cfg else DEFAULT_BOX
        scan = config_call("scan", model.Scan, **cfg.get("scan", {}))
        source = config_call("shaping.source", check_choice, "source", run_cfg.get("source", "draws"), SOURCES)
        sign = config_call("shaping.feedback_sign", check_choice, "feedback_sign",
                           run_cfg.get("feedback_sign", 1), (1, -1))
        n_train, n_fresh, seed = (_count(args, run_cfg, name, default, lo, hi) for name, default, lo, hi in
                                  (("train", 200, 1, 10**6), ("fresh", 2000, 1, 10**7), ("seed", 0, 0, None)))
        loop = args.loop if args.loop is not None else run_cfg.get("loop", "open")
        if not isinstance(loop, str):
            raise ConfigError(f"shaping.loop must be \"open\", \"paper\" or a design file, got {loop!r}",
                              key="shaping.loop")
        if loop not in ("open", "paper"):
            named = loop
            if args.loop is None:
                loop = str(base / loop)  # a file named in the config is relative to the config
            if not Path(loop).is_file():
                where = "--loop" if args.loop is not None else "shaping.loop"
                raise ConfigError(f"{where} = {named!r} is neither open, paper nor an existing design file "
                                  f"(a JSON file with g, r_c_over_r and alpha; looked for {loop})", key="shaping.loop")
    except ConfigError as exc:
        raise locate(exc) from None
    if loop == "open":
        design = None
    elif loop == "paper":
        design = model.PAPER_DESIGN
    else:
        design = _design_from_file(Path(loop))
    try:
        _, data = shaping_document(tube, scan, spec, design=design, sign=sign, uncertainty=unc, box=box,
                                   source=source, n_train=n_train, n_fresh=n_fresh, seed=seed)
    except ShapingError as exc:
        print(f"pmbc shape: error: {exc} (status {exc.status})", file=sys.stderr)
        return EXIT_NO_DESIGN
    path = write_json(out / "shaping.json", data, root=out)
    if not args.quiet:
        for line in _lines(data):
            print(line)
        print(f"wrote {path}")
    return 0


def _lines(data: dict[str, Any]) -> list[str]:
    f = data["fresh"]
    err = "shape" if data["error"] == "shape" else "absolute"
    loop = "open loop" if data["loop"] == "open" else "closed loop"
    out = [f"robust shaping ({data['objective']} {err} error, {loop}): {data['train']['n_used']} training tubes, "
           f"{data['solver']['name']} {data['solver']['status']} in {data['solver']['seconds']:.2f} s",
           f"fresh tubes: {f['n_stable']} stable of {f['n']}; rms {err} error (% of amplitude)",
           f"{'':10}{'median':>10}{'p95':>10}{'max':>10}{'peak charge (C)':>18}"]
    for name in ("eq5", "robust"):
        d = f[name]
        q = f["figures"][name]["peak_charge"]["max"]
        out.append(f"{'eq. (5)' if name == 'eq5' else 'robust':10}" + "".join(f"{100 * d[k]:10.4f}"
                                                                            for k in ("median", "p95", "max"))
                   + f"{q:18.4g}")
    for c in data["constraints"]:
        out.append(f"constraint {c['name']}: {c['value']:.4g} of {c['bound']:.4g}{' (active)' if c['active'] else ''}")
    return out
