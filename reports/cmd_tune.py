"""``pmbc tune``: pick g, r_c and alpha by optimisation, nominally and robustly, and compare with the paper.

Writes ``DIR/tuning.json`` (default ``out/tune/``), the document of
:func:`reports.tuning_doc.tuning_document` (the same the study writes), with
the contract of issue 4::

    designs: {paper, nominal, robust}, each
        {g, r_c_over_r, alpha, c_t, damping_db, stable, gain_margin_db,
         phase_margin_deg, modulus_margin, disk_margin, verified,
         solver: {status, iterations, seconds}, ...}
    evaluated on the nominal tube; ``robust`` also carries the scenario set
    and the worst case over it.

Configuration (TOML, every table optional)::

    [tuning]      # tuning.TuningSpec.from_dict: objective, margins, bounds, grids, starts, seed
    [plant]       # K, a1, a2, d (Table 1, eq. 4) and optionally piston_pole (rad/s)
    [scenarios]   # tuning.ScenarioBox.from_dict: resonance_factor, gain_factor, piston_pole, points_per_axis

A spec that no design can meet ends in one line ``pmbc tune: error: ...``
and exit code 2 (:class:`tuning.TuningError` is caught here), like any other
user error.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from pmbc import model
from pmbc.model import ConfigError, check_keys, json_safe
from pmbc.tuning import DEFAULT_BOX, ScenarioBox, TuningError, TuningSpec, pareto_front, tune, tune_robust
from pmbc.tuning.cotune import COTUNE_OBJECTIVES
from pmbc.tuning.cotune import CotuneSpec, cotune
from pmbc.tuning.pareto import STRUCTURES

from .config import PlantConfig
from .store import check_writable_dir, write_json
from .study import build_plant
from .tomlfile import located, read_toml
from .tuning_doc import tuning_document
from .cli import out_dir

HELP = "tune g, r_c and alpha for maximum damping under stability margins (nominal and robust) and compare"

TABLES = ("tuning", "plant", "scenarios")
EXIT_NO_DESIGN = 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, default=None,
                        help="TOML file with [tuning], [plant] and [scenarios] tables (default: built-in)")
    parser.add_argument("--out", type=out_dir, default=Path("out/tune"),
                        help="output directory for tuning.json (default: %(default)s)")
    parser.add_argument("--starts", type=int, default=None, help="number of seeded starts (overrides the config)")
    parser.add_argument("--seed", type=int, default=None, help="seed of the starts (overrides the config)")
    parser.add_argument("--structure", choices=STRUCTURES, default="pmbc",
                        help="pmbc: the damping loop alone (paper, nominal, robust); tracking: also co-tune a "
                             "tracking loop on the tip sensor with the damping loop (design 'tracking')")
    parser.add_argument("--objective", choices=COTUNE_OBJECTIVES, default="tracking",
                        help="co-tuning objective with --structure tracking: worst-case rms tracking error, "
                             "a weighted sum with damping, or damping under a tracking bound (default: %(default)s)")
    parser.add_argument("--pareto", type=int, default=0, metavar="N",
                        help="also trace the damping vs worst-case tracking front with N points per structure "
                             "into pareto.json (0: off)")
    parser.add_argument("--quiet", action="store_true", help="do not print the comparison table")
    parser.epilog = (
        "examples:\n"
        "  pmbc tune\n"
        "  pmbc tune --starts 8 --seed 3 --out runs/tune\n"
        "  pmbc tune --config tune.toml\n"
        "  pmbc tune --structure tracking --pareto 8\n\n"
        "tune.toml:\n"
        "  [tuning]\n"
        "  min_modulus_margin = 0.5\n"
        "  min_phase_margin_deg = 45\n"
        "  alpha_bounds = [1.0, 1e4]\n"
        "  [scenarios]\n"
        "  piston_pole = [1.0, 100.0]   # or false: the plant of eq. (4)\n"
        "  points_per_axis = 3"
    )


def load_config(path: Path | None) -> tuple[dict[str, Any], Any]:
    """Read and check the top level of a TOML config (unknown tables are errors).

    Returns the tables and a locator that puts ``file:line`` in front of a
    later ConfigError.
    """
    if path is None:
        return {}, lambda exc: exc
    path = Path(path)
    cfg, lines = read_toml(path)
    try:
        check_keys("", cfg, TABLES)
        for name, table in cfg.items():
            if not isinstance(table, dict):
                raise ConfigError(f"{name!r} must be a table [{name}], got a {type(table).__name__}", key=name)
    except ConfigError as exc:
        raise located(exc, path, lines) from None
    return cfg, lambda exc: located(exc, path, lines)


def plant_from_dict(table: dict[str, Any] | None, base_dir: Path = Path(".")) -> model.Tube:
    """The nominal tube from a ``[plant]`` table, as a study reads it (default: Table 1, eq. 4)."""
    if not table:
        return model.PAPER_TUBE
    return build_plant(PlantConfig.from_dict(table, base_dir))[0]


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float):
        if math.isinf(v):
            return "inf"
        return f"{v:.4g}" if abs(v) < 1e4 else f"{v:.3e}"
    return str(v)


def table_lines(designs: dict[str, dict], n_scenarios: int) -> list[str]:
    """The comparison table (one row per figure, one column per design)."""
    names = list(designs)
    rows = [
        ("g", "g"), ("r_c / r", "r_c_over_r"), ("alpha (rad/s)", "alpha"),
        ("damping (dB, tip)", "damping_db"), ("damping ratio", "damping_ratio"),
        ("stable", "stable"), ("gain margin (dB)", "gain_margin_db"),
        ("phase margin (deg)", "phase_margin_deg"), ("modulus margin", "modulus_margin"),
        ("disk margin", "disk_margin"), ("DC gain change (dB)", "dc_gain_change_db"),
        ("effort max|KS| (C/V)", "controller_effort"), ("|K| at hf (C/V)", "hf_gain"),
        ("meets spec", "meets_spec"), ("verified", "verified"),
    ]
    cells = [[label] + [_fmt(designs[n].get(key)) for n in names] for label, key in rows]
    worst = [("worst damping (dB)", "damping_db"), ("worst modulus margin", "modulus_margin"),
             # the worst case is of the sizes the spec bounds (|GM|, |PM|): a signed -62.7 deg is 62.7 from -1
             ("worst |gain margin| (dB)", "gain_margin_db"), ("worst |phase margin| (deg)", "phase_margin_deg"),
             ("unstable tubes", "n_unstable"), ("meets spec on all", "meets_spec")]
    cells += [[f"{label} [{n_scenarios}]"] + [_fmt((designs[n].get("worst_case") or {}).get(key)) for n in names]
              for label, key in worst]
    widths = [max(len(r[i]) for r in cells + [[""] + names]) for i in range(len(names) + 1)]
    head = "  ".join([" " * widths[0]] + [n.rjust(w) for n, w in zip(names, widths[1:])])
    lines = [head, "-" * len(head)]
    lines += ["  ".join([r[0].ljust(widths[0])] + [c.rjust(w) for c, w in zip(r[1:], widths[1:])]) for r in cells]
    return lines


def run(args: argparse.Namespace) -> int:
    cfg, locate = load_config(args.config)
    try:
        spec = TuningSpec.from_dict(cfg.get("tuning", {}))
        tube = plant_from_dict(cfg.get("plant"), Path(args.config).parent if args.config else Path("."))
        box = ScenarioBox.from_dict(cfg["scenarios"]) if "scenarios" in cfg else DEFAULT_BOX
    except ConfigError as exc:
        raise locate(exc) from None
    overrides = {k: v for k, v in (("n_starts", args.starts), ("seed", args.seed)) if v is not None}
    if overrides:
        spec = spec.replace(**overrides)
    scenarios = box.build(tube)
    if args.pareto < 0 or args.pareto == 1:
        raise ValueError(f"--pareto must be 0 (off) or at least 2 points, got {args.pareto}")
    out = check_writable_dir(args.out)  # before the solves, not after them
    co_spec = CotuneSpec(objective=args.objective, feedback_sign=spec.feedback_sign)
    tracking = pareto = None
    try:
        results = {"nominal": tune(tube, spec), "robust": tune_robust(scenarios, spec, nominal=tube)}
        if args.structure == "tracking":
            tracking = cotune(scenarios, co_spec, start=results["robust"].design)
        if args.pareto:
            pareto = [pt for s in STRUCTURES
                      for pt in pareto_front(scenarios, s, args.pareto, spec=co_spec, robust=results["robust"]).to_dict()]
    except TuningError as exc:
        print(f"pmbc tune: error: {exc}", file=sys.stderr)
        return EXIT_NO_DESIGN
    p = model.PAPER_DESIGN
    designs = {"paper": model.Design(p.g, p.r_c_over_r, p.alpha, spec.c_t),
               "nominal": results["nominal"].design, "robust": results["robust"].design}
    data = tuning_document(tube, spec, designs, results, scenarios)
    data["plant"] = json_safe(tube.to_dict())
    data["designs"]["robust"]["objective_worst_case"] = results["robust"].objective_value
    if tracking is not None:
        data["designs"]["tracking"] = tracking.design_entry()
    path = write_json(out / "tuning.json", data, root=out)
    if pareto is not None:
        print(f"wrote {write_json(out / 'pareto.json', pareto, root=out)}")
    if not args.quiet:
        print("\n".join(table_lines(data["designs"], scenarios.size)))
        print(f"wrote {path}")
    return 0
