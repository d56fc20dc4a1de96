"""``pmbc identify``: fit the tube model to a measured FRF (paper section 4).

Writes ``DIR/identified.json`` (parameters, standard errors, fit quality,
warnings) and ``DIR/plant.toml``, a ``[plant]`` table with ``K, a1, a2, d``
(and ``piston_pole`` with ``--full``) that a study configuration can use as
its plant, and prints a short summary.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
from dataclasses import asdict
from pathlib import Path

from pmbc.model.identify import LOSSES, IdentificationResult, fit_empirical, fit_full
from pmbc.robustness.store import remove_inside

from . import __version__
from .cli import out_dir
from .frf_io import MAX_FRF_BYTES, FRFLayout, read_bounded, read_frf
from .store import write_text

HELP = "fit the tube model (eq. 4, or eq. 3 with --full) to a measured frequency response"

EPILOG = """\
examples:
  pmbc identify sweep.csv                          columns freq_hz,re,im; writes out/identify/
  pmbc identify sweep.csv --out run1/plant
  pmbc identify export.csv --freq "Freq (Hz)" --mag "Mag (dB)" --mag-unit db --phase "Phase (deg)"
  pmbc identify sweep.csv --loss soft_l1           robust to outliers (glitches of the analyser)
  pmbc identify sweep.csv --fmin 20 --fmax 2000    fit part of the band only
  pmbc identify lowfreq.csv --full                 also fit the piston pole alpha of eq. (3)

The CSV needs a header row. identified.json holds empirical {K, a1, a2, d},
std_errors, physical {k, k0, m, r}, resonance_hz, damping_ratio, residual_rms
(relative) and warnings; plant.toml holds a [plant] table for a study config.
"""

#: A fit that misses the data by more than this (relative RMS) is no plant to hand on.
FAILED_FIT_RMS = 0.5

_DELIMITERS = {"comma": ",", "semicolon": ";", "tab": "\t", "whitespace": "whitespace"}


def add_arguments(parser) -> None:
    parser.epilog = EPILOG
    parser.add_argument("frf", metavar="FRF.csv", help="measured frequency response (CSV with a header row)")
    parser.add_argument("--out", type=out_dir, metavar="DIR", default="out/identify",
                        help="output directory (default: out/identify)")
    g = parser.add_argument_group("CSV layout (default: columns freq_hz, re, im)")
    g.add_argument("--freq", metavar="COL", default="freq_hz", help="frequency column, Hz (default: freq_hz)")
    g.add_argument("--re", metavar="COL", default="re", help="real-part column (default: re)")
    g.add_argument("--im", metavar="COL", default="im", help="imaginary-part column (default: im)")
    g.add_argument("--mag", metavar="COL", help="magnitude column (magnitude/phase data; needs --phase)")
    g.add_argument("--phase", metavar="COL", help="phase column (needs --mag)")
    g.add_argument("--mag-unit", choices=("linear", "db"), default="linear",
                   help="magnitude is |G| or 20 log10 |G| (default: linear)")
    g.add_argument("--phase-unit", choices=("deg", "rad"), default="deg", help="phase unit (default: deg)")
    g.add_argument("--delimiter", choices=tuple(_DELIMITERS),
                   help="column separator (default: from the header row)")
    f = parser.add_argument_group("fit")
    f.add_argument("--full", action="store_true",
                   help="fit eq. (3) with the piston pole alpha (needs data well below 10 Hz to identify it)")
    f.add_argument("--loss", choices=LOSSES, default="linear",
                   help="least-squares loss; soft_l1/huber/cauchy/arctan resist outliers (default: linear)")
    f.add_argument("--weights", choices=("relative", "uniform"), default="relative",
                   help="relative: every point by its relative error (default); uniform: absolute error")
    f.add_argument("--fmin", type=float, metavar="HZ", help="fit only frequencies >= HZ")
    f.add_argument("--fmax", type=float, metavar="HZ", help="fit only frequencies <= HZ")


def _layout(args) -> FRFLayout:
    delim = _DELIMITERS.get(args.delimiter)
    return FRFLayout(freq_col=args.freq, re_col=args.re, im_col=args.im, mag_col=args.mag,
                     phase_col=args.phase, mag_unit=args.mag_unit, phase_unit=args.phase_unit, delimiter=delim)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _toml_float(x: float) -> str:
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return repr(float(x))


def plant_toml(result: IdentificationResult, source: str, created: str) -> str:
    """The ``[plant]`` TOML snippet of an identified tube (values at full precision)."""
    p, e = result.params, result.std_errors
    lines = [
        f"# plant identified by `pmbc identify` (pmbc {__version__}) on {created}",
        f"# source: {_one_line(source)}, {result.n_points} points, "
        f"{result.band_hz[0]:g}-{result.band_hz[1]:g} Hz, loss {result.loss}, weights {result.weights}",
        "# model: " + ("eq. (4) G_vq = K/(s^2 + a1 s + a2) - d" if result.model == "eq4" else
                       "eq. (3) G_vq = K/(s^2 + a1 s + a2) - d - k0 alpha/(s + alpha), k0 = K/a2 - d"),
        f"# resonance {result.resonance_hz:.6g} Hz, damping ratio {result.damping_ratio:.4g}, "
        f"residual {100 * result.residual_rms:.3g} % RMS, status {result.status}",
        "# standard errors: " + ", ".join(f"{n} +- {e[n]:.3g}" for n in p),
    ]
    lines += [f"# warning: {_one_line(w)}" for w in result.warnings]
    lines += ["[plant]"] + [f"{n} = {_toml_float(p[n])}" for n in ("K", "a1", "a2", "d")]
    if "piston_pole" in p and result.piston_pole_identified:
        lines.append(f"piston_pole = {_toml_float(p['piston_pole'])}  # rad/s")
    elif "piston_pole" in p:
        lines.append(f"# piston_pole = {_toml_float(p['piston_pole'])}  # rad/s, NOT identified by the data "
                     "(see the warnings): left out, treat it as uncertain")
    return "\n".join(lines) + "\n"


def summary(result: IdentificationResult, source: str) -> str:
    """Readable summary: parameters with errors, resonance, damping, residual, warnings."""
    label = "eq. (4) fit" if result.model == "eq4" else "eq. (3) fit with the piston pole"
    out = [f"{source}: {result.n_points} points, {result.band_hz[0]:g}-{result.band_hz[1]:g} Hz; "
           f"{label} ({result.loss} loss, {result.weights} weights): {result.status}"]
    width = max(len(n) for n in result.params)
    for n, v in result.params.items():
        s = result.std_errors[n]
        rel = f" ({100 * s / abs(v):.2g} %)" if v and math.isfinite(s) else ""
        unit = " rad/s" if n == "piston_pole" else ""
        out.append(f"  {n:<{width}} = {v:.6g}{unit} +- {s:.2g}{rel}")
    out.append(f"  resonance {result.resonance_hz:.6g} +- {result.resonance_std_error_hz:.2g} Hz, "
               f"damping ratio {result.damping_ratio:.4g} +- {result.damping_ratio_std_error:.2g}")
    phys = result.physical
    if phys is not None:
        out.append("  physical (Table 2): " + ", ".join(f"{n} = {getattr(phys, n):.5g}" for n in ("k", "k0", "m", "r")))
    per = ", ".join(f"{d.f_lo_hz:g}-{d.f_hi_hz:g} Hz {100 * d.residual_rms:.2g} %" for d in result.residual_per_decade)
    out.append(f"  residual {100 * result.residual_rms:.3g} % RMS ({per})")
    if result.warnings:
        out.append("  warnings:")
        out += [f"  - {w}" for w in result.warnings]
    else:
        out.append("  warnings: none")
    return "\n".join(out)


def run(args) -> int:
    path = Path(args.frf)
    n_params = 5 if args.full else 4
    data = read_frf(path, _layout(args), min_points=n_params)
    if args.fmin is not None or args.fmax is not None:
        data = data.band(args.fmin, args.fmax)
    fit = fit_full if args.full else fit_empirical
    result = fit(data, loss=args.loss, weights=args.weights)
    created = _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a directory; give a directory")
    out.mkdir(parents=True, exist_ok=True)
    doc = result.to_dict()
    doc["source"] = {
        "file": str(path),
        "sha256": hashlib.sha256(read_bounded(path, MAX_FRF_BYTES, what="FRF file")).hexdigest(),
        "layout": asdict(_layout(args)),
        "fmin_hz": args.fmin,
        "fmax_hz": args.fmax,
    }
    doc["created"] = created
    doc["pmbc_version"] = __version__
    write_text(out / "identified.json", json.dumps(doc, indent=2, allow_nan=False) + "\n", root=out)
    print(summary(result, str(path)))
    plant = out / "plant.toml"
    if result.fit is None or result.residual_rms > FAILED_FIT_RMS:
        remove_inside(out, plant)  # never leave an older run's plant beside this run's identified.json
    if result.fit is None or result.residual_rms > FAILED_FIT_RMS:
        what = (f"the fitted model is not physical ({result.reason})" if result.fit is None else
                f"the model does not fit the data (residual {100 * result.residual_rms:.3g} % RMS)")
        # the sign/phase-convention diagnosis, when there is one, is the fix
        fix = [w for w in result.warnings if "opposite sign" in w]
        raise ValueError(f"{what}; {fix[0] if fix else 'see the warnings above'}; wrote "
                         f"{out / 'identified.json'} but no plant.toml")
    write_text(plant, plant_toml(result, str(path), created), root=out)
    print(f"wrote {out / 'identified.json'} and {plant}")
    return 0
