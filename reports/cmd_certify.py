"""``pmbc certify``: guaranteed robustness of one design over the uncertainty box.

Reads a study TOML file (the same as ``pmbc study``; every table optional):
``[plant]`` the nominal tube, ``[designs]`` the feedback sign, ``[tuning]`` the
spec of the nominal and robust optima, ``[uncertainty]`` the box (the
supports of its distributions). Computes
:func:`robustness.certify.certify` and writes ``DIR/certificate.json``::

    {design: {name, knobs, sign}, plant: {physical, empirical, piston_pole, displacement_gain},
     box: {param: [low, high]}, nominal: {param: value},
     stability_margin: {lower, upper, status, destabilising | null, poles_at_destabilising},
     worst_case: {modulus_margin: {lower, attained, at}, damping_db: {lower, attained, at}},
     method, seconds}

``--design`` is ``paper`` (section 5), ``nominal`` or ``robust`` (tuned here
with :func:`tuning.tune` / :func:`tuning.tune_robust`, as the study does),
``tracking`` (the damping and tracking loops co-tuned by
:func:`tuning.cotune` from the robust optimum, as the study does) or a
TOML/JSON design file with ``g``, ``r_c_over_r``, ``alpha`` and optionally
``c_t`` (at the top level or in a ``[design]`` table); an ``outer`` table
(``family``, ``k_i``, ``k_p``, ``rolloff_rad_s``) and ``sign`` make it a
tracking design. A tracking design is certified with both loops closed; its
``worst_case`` is empty (those figures are of the single damping loop).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from pmbc import model, tuning
from pmbc.model import ConfigError, check_keys
from pmbc.model._checks import config_call
from pmbc.robustness.certify import certify
from pmbc.tuning.cotune import cotune

from .config import load_config
from .cli import out_dir
from .store import check_writable_dir, write_json
from .study import build_plant
from .study_design import scenarios_for
from .tomlfile import located, read_toml
from .verdict import box_verdict

HELP = "certify a design over the uncertainty box: guaranteed stability margin k* and worst-case margins"

BUILTIN = ("paper", "nominal", "robust", "tracking")
_DESIGN_KEYS = ("g", "r_c_over_r", "alpha", "c_t", "outer", "sign")
_OUTER_KEYS = ("family", "k_i", "k_p", "rolloff_rad_s")

EPILOG = """\
examples:
  pmbc certify                                   # the paper's design over the default drift box
  pmbc certify --design robust --tol 0.005       # tune the robust optimum, then certify it
  pmbc certify --design tracking                 # co-tune the tracking loop, certify both loops closed
  pmbc certify --config study.toml --design mydesign.toml --out out/cert

mydesign.toml:
  g = 1.6
  r_c_over_r = 40.0
  alpha = 10.0
  # optional, for a tracking design: outer = { family = "integral", k_i = 1100.0 }

The stability margin k* is the largest scaling of the box about its nominal point
([x0 - k (x0 - lo), x0 + k (hi - x0)], on log x for log-uniform parameters) for which
every tube is stable: 'lower' is guaranteed, 'upper' is a tube verified unstable by its poles.
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = EPILOG
    parser.add_argument("--config", metavar="FILE",
                        help="study TOML file ([plant], [designs], [tuning], [uncertainty])")
    parser.add_argument("--design", default="paper", metavar="NAME|FILE",
                        help="paper, nominal, robust, tracking or a design file (default paper)")
    parser.add_argument("--tol", type=float, default=0.01, help="relative gap of the bounds (default 0.01)")
    parser.add_argument("--out", type=out_dir, default=Path("out/certify"), metavar="DIR",
                        help="output directory (default out/certify)")
    parser.add_argument("--quiet", action="store_true", help="print only the path of certificate.json")


def read_design(path: Path, c_t: float, sign: int = 1) -> model.Design | model.TrackingDesign:
    """A design file: TOML or JSON with g, r_c_over_r, alpha (and c_t), top level or in ``design``.

    An ``outer`` table (the tracking controller) makes it a tracking design,
    with ``sign`` (default: the study's feedback sign ``sign``).
    """
    if path.suffix.lower() == ".json":
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
        lines = None
    else:
        doc, lines = read_toml(path)
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: a design file holds a table with g, r_c_over_r and alpha")
    table = doc.get("design", doc)
    try:
        if not isinstance(table, dict):
            raise ConfigError("design must be a table with g, r_c_over_r and alpha", key="design")
        check_keys("design", table, _DESIGN_KEYS)
        missing = [k for k in ("g", "r_c_over_r", "alpha") if k not in table]
        if missing:
            raise ConfigError(f"the design needs g, r_c_over_r and alpha; missing {', '.join(missing)}", key="design")
        kw = {"c_t": c_t, **table}
        outer = kw.pop("outer", None)
        loop_sign = kw.pop("sign", None)
        if outer is None:
            if loop_sign is not None:
                raise ConfigError("sign belongs to a tracking design; add its outer table or leave sign out "
                                  "(the study's [designs] feedback_sign is used)", key="design.sign")
            return config_call("design", model.Design, **kw)
        if not isinstance(outer, dict):
            raise ConfigError("outer must be a table with family and k_i (and k_p, rolloff_rad_s for pi)",
                              key="design.outer")
        check_keys("design.outer", outer, _OUTER_KEYS)
        inner = config_call("design", model.Design, **kw)
        controller = config_call("design.outer", model.OuterLoop, **outer)
        return config_call("design", model.TrackingDesign, inner, controller, sign if loop_sign is None else loop_sign)
    except ConfigError as exc:
        raise (located(exc, path, lines) if lines is not None else ConfigError(f"{path}: {exc}")) from None


def _design(choice: str, config, tube: model.Tube) -> tuple[str, model.Design | model.TrackingDesign]:
    spec = config.tuning
    if choice == "paper":
        p = model.PAPER_DESIGN
        return "paper", model.Design(p.g, p.r_c_over_r, p.alpha, spec.c_t)
    if choice == "nominal":
        return "nominal", tuning.tune(tube, spec).design
    if choice == "robust":
        return "robust", tuning.tune_robust(scenarios_for(config, tube), spec, nominal=tube).design
    if choice == "tracking":
        scen = scenarios_for(config, tube)
        robust = tuning.tune_robust(scen, spec, nominal=tube)
        co_spec = config.tracking.cotune_spec(config.designs.feedback_sign)
        return "tracking", cotune(scen, co_spec, scan=config.scan, start=robust.design).design
    path = Path(choice)
    if not path.is_file():
        raise ConfigError(f"--design {choice!r} is neither paper, nominal, robust, tracking nor an existing "
                          "design file")
    return path.stem or "design", read_design(path, spec.c_t, config.designs.feedback_sign)


def _fmt(v, spec: str = ".4g") -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and math.isinf(v):
        return "-inf" if v < 0 else "inf"
    return format(v, spec)


def format_certificate(doc: dict) -> str:
    """The bounds as a few readable lines."""
    s = doc["stability_margin"]
    lines = [f"design {doc['design']['name']}: robust stability margin k* in [{_fmt(s['lower'])}, "
             f"{_fmt(s['upper'])}] ({s['status']})"]
    lines.append(f"  {box_verdict(s['lower'], s['upper'])}")
    unstable_box = s["upper"] is not None and s["upper"] < 1
    if s["destabilising"]:
        pt = ", ".join(f"{k}={_fmt(v)}" for k, v in s["destabilising"].items() if v is not None)
        worst = max(s["poles_at_destabilising"], key=lambda p: p[0])
        lines.append(f"  destabilising tube: {pt}; pole at {worst[0]:.3g} {worst[1]:+.5g}j rad/s")
    if not doc["worst_case"]:
        lines.append("  worst-case margins: none for a tracking design (they are figures of the single "
                     "damping loop); k* is that of both loops closed")
    for key, label in (("modulus_margin", "worst modulus margin"), ("damping_db", "worst damping (dB)")):
        if key not in doc["worst_case"]:
            continue
        w = doc["worst_case"][key]
        lo = w["lower"] if not isinstance(w["lower"], str) else float(w["lower"])
        at = w["attained"] if not isinstance(w["attained"], str) else float(w["attained"])
        if unstable_box and at == (0.0 if key == "modulus_margin" else -math.inf):
            lines.append(f"  {label:<21} none: the unscaled box holds an unstable loop")
        else:
            lines.append(f"  {label:<21} in [{_fmt(lo)}, {_fmt(at)}] over the unscaled box")
    lines.append(f"  {doc['seconds']:.2f} s")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    if not (isinstance(args.tol, float) and 0 < args.tol <= 0.5):
        raise ConfigError(f"--tol = {args.tol!r} is not allowed; give a relative gap in (0, 0.5], e.g. 0.01")
    config = load_config(args.config)
    out = check_writable_dir(args.out)  # before the work, not after it
    tube = build_plant(config.plant)[0]
    try:
        name, design = _design(args.design, config, tube)
    except tuning.TuningError as exc:
        print(f"pmbc certify: error: {exc}", file=sys.stderr)
        return 2
    sign = None if isinstance(design, model.TrackingDesign) else config.designs.feedback_sign  # it has its own
    cert = certify(design, config.uncertainty, name=name, tube=tube, sign=sign, tol=args.tol)
    doc = cert.to_dict()
    path = write_json(out / "certificate.json", doc, root=out)
    if not args.quiet:
        print(format_certificate(doc))
    print(f"wrote {path}")
    return 0
