"""The study configuration: one TOML file, every key optional.

An empty file (or none) is the paper's study: Table 1's tube, the paper's
design against the nominal and robust optima, the default drift of the tube in
service, a 40 Hz triangle scan. Tables:

``[study]``        name, output directory, seed, parallel jobs and backend
``[plant]``        the nominal tube (Table 1 by default) or ``[plant.frf]`` to identify
``[designs]``      which designs to compare, the feedback sign, ``[[designs.custom]]``
``[tuning]``       :class:`tuning.TuningSpec` (constraints, bounds, grids)
``[uncertainty]``  :class:`robustness.Uncertainty` (drift distributions)
``[sweep]``        Monte-Carlo settings of :class:`robustness.SweepConfig`
``[shaping]``      robust input shaping (issue 12): :class:`tuning.shaping.ShapingSpec` and its training
``[tracking]``     the two-loop tracking design (issue 13): co-tuning objective, Pareto points
``[scan]``         :class:`model.Scan` (the raster triangle)

Every error is one line naming the file, the line and the key.
"""

from __future__ import annotations

import dataclasses
import os
import textwrap
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from pmbc import model
from pmbc.model import PAPER_EMPIRICAL, ConfigError, Design, Scan, check_keys, json_safe
from pmbc.model._checks import check_bool, check_choice, check_int, check_name, check_real
from pmbc.robustness import DEFAULT_UNCERTAINTY, SweepConfig, Uncertainty
from pmbc.robustness.sweep import MAX_JOBS, resolve_jobs
from pmbc.tuning import TuningSpec
from pmbc.tuning.shaping import ShapingSpec

from .config_doc import _param_docs, _table, _toml_value
from .config_tables import ShapingConfig, TrackingConfig, _wrap
from .frf_io import FRFLayout
from .tomlfile import located, read_toml

__all__ = ["StudyConfig", "PlantConfig", "DesignsConfig", "ShapingConfig", "TrackingConfig", "load_config", "defaults_toml", "TABLES"]

TABLES = ("study", "plant", "designs", "tuning", "uncertainty", "sweep", "shaping", "tracking", "scan")
#: Where the shape stage's training tubes come from (reports.shaping.SOURCES).
BACKENDS = ("loky", "dask")
BUILTIN_DESIGNS = ("paper", "nominal", "robust")
#: Names the study gives its own outputs (the tracking design's sweep, the open loop's shaped input).
RESERVED_NAMES = ("tracking", "open")
#: Samples per design of the default study (issue 6: 3 designs x 20,000 in < 2 min).
DEFAULT_SAMPLES = 20_000
_SWEEP_OWNED = {  # keys of SweepConfig that the study sets from its own tables
    "seed": "set the seed in [study]",
    "feedback_sign": "set the feedback sign in [designs]",
    "design": "list designs in [designs]",
    "tube": "give the tube in [plant]",
    "scan": "give the scan in [scan]",
    "feedforward": "the study designs the shaped inputs from [shaping]",
    "tracking_design": "the study co-tunes the tracking design from [tracking]",
}


def _string(key: str, value: Any) -> str:
    if not isinstance(value, str):
        raise ConfigError(f"{key} must be a string (in quotes), got {value!r}", key=key)
    return value


@dataclass(frozen=True)
class PlantConfig:
    """The nominal tube: the designer's model.

    Parameters
    ----------
    K, a1, a2, d : float
        The eq. (4) fit (Table 1 by default).
    piston_pole : float or None
        True piston-mode pole of the nominal model in rad/s; None (default):
        eq. (4) without the piston term, as the paper's eq. (11).
    displacement_gain : float
        Tip displacement per coulomb of the capacitive sensor, m/C.
    frf : str or None
        A measured FRF (CSV) to identify the plant from instead of K, a1, a2, d.
    frf_layout : FRFLayout
        Columns and units of that file.
    loss : str
        Loss of the identification ("linear", or "soft_l1"/"huber" with outliers).
    fit_piston_pole : bool
        Identify the piston pole too (eq. 3), when the data reach low enough.
    """

    K: float = PAPER_EMPIRICAL.K
    a1: float = PAPER_EMPIRICAL.a1
    a2: float = PAPER_EMPIRICAL.a2
    d: float = PAPER_EMPIRICAL.d
    piston_pole: float | None = None
    displacement_gain: float = 1.0
    frf: str | None = None
    frf_layout: FRFLayout = FRFLayout()
    loss: str = "linear"
    fit_piston_pole: bool = False

    def __post_init__(self):
        model.EmpiricalFit(self.K, self.a1, self.a2, self.d)
        if self.piston_pole is not None:
            check_real("piston_pole", self.piston_pole, lo=0.0)
        check_real("displacement_gain", self.displacement_gain, lo=0.0)
        check_bool("fit_piston_pole", self.fit_piston_pole)
        from pmbc.model.identify import LOSSES

        check_choice("loss", self.loss, LOSSES)

    @property
    def fit(self) -> model.EmpiricalFit:
        return model.EmpiricalFit(self.K, self.a1, self.a2, self.d)

    def tube(self) -> model.Tube:
        """The nominal tube when no FRF is to be identified."""
        return model.Tube.from_empirical(self.fit, piston_pole=self.piston_pole,
                                         displacement_gain=self.displacement_gain)

    @classmethod
    def from_dict(cls, table: dict, base_dir: Path) -> PlantConfig:
        table = dict(table)
        check_keys("plant", table, [f.name for f in fields(cls) if f.name not in ("frf", "frf_layout")] + ["frf"])
        frf = table.pop("frf", None)
        kw: dict[str, Any] = {}
        if frf is not None:
            if isinstance(frf, str):
                frf = {"path": frf}
            if not isinstance(frf, dict):
                raise ConfigError("plant.frf must be a file name or a table [plant.frf] with path = ...",
                                  key="plant.frf")
            frf = dict(frf)
            given = [k for k in ("K", "a1", "a2", "d") if k in table]
            if given:
                raise ConfigError(f"[plant] gives both an FRF to identify and {', '.join(given)}; "
                                  "drop one of them", key=f"plant.{given[0]}")
            layout_keys = [f.name for f in fields(FRFLayout)]
            check_keys("plant.frf", frf, ["path", "loss", "fit_piston_pole", *layout_keys])
            if "path" not in frf:
                raise ConfigError("[plant.frf] needs path = \"measured.csv\"", key="plant.frf")
            path = Path(_string("plant.frf.path", frf.pop("path")))
            if not path.is_absolute():
                path = base_dir / path
            if not path.is_file():
                raise ConfigError(f"plant.frf.path: the FRF file {path} does not exist", key="plant.frf.path")
            kw["frf"] = str(path)
            for key in ("loss", "fit_piston_pole"):
                if key in frf:
                    kw[key] = frf.pop(key)
            kw["frf_layout"] = _wrap("plant.frf", FRFLayout, **frf)
        kw.update(table)
        return _wrap("plant", cls, **kw)

    def to_dict(self) -> dict:
        out = {k: getattr(self, k) for k in ("K", "a1", "a2", "d", "piston_pole", "displacement_gain")}
        if self.frf:
            out = {"frf": {"path": self.frf, "loss": self.loss, "fit_piston_pole": self.fit_piston_pole,
                           **dataclasses.asdict(self.frf_layout)}}
            out["piston_pole"], out["displacement_gain"] = self.piston_pole, self.displacement_gain
        return json_safe(out)


@dataclass(frozen=True)
class DesignsConfig:
    """Which controller designs the study compares.

    Parameters
    ----------
    paper : bool
        The paper's hand-tuned design (g = 1.6, r_c = 40 r, alpha = 10).
    nominal : bool
        The CasADi optimum for the nominal tube.
    robust : bool
        The CasADi optimum over the scenario tubes (the corners of the drift box).
    feedback_sign : {1, -1}
        ``q = r + sign K v2`` for every design. +1 stabilises the paper's
        design; -1 is eq. (11) as printed.
    custom : tuple of (name, Design)
        Designs of your own, from ``[[designs.custom]]`` tables with name, g,
        r_c_over_r, alpha (and optionally c_t).
    """

    paper: bool = True
    nominal: bool = True
    robust: bool = True
    feedback_sign: int = 1
    custom: tuple = ()

    def __post_init__(self):
        for name in BUILTIN_DESIGNS:
            check_bool(name, getattr(self, name))
        check_choice("feedback_sign", self.feedback_sign, (1, -1))
        names = [n for n, _ in self.custom]
        for n in names:
            check_name("custom design name", n)
            if n in BUILTIN_DESIGNS + RESERVED_NAMES:
                raise ValueError(f"custom design name {n!r} is taken by a built-in design; choose another")
            if names.count(n) > 1:
                raise ValueError(f"custom design name {n!r} is used twice")
        if not (self.paper or self.nominal or self.robust or self.custom):
            raise ValueError("no design to study: enable paper, nominal or robust, or add [[designs.custom]]")

    @property
    def names(self) -> list[str]:
        return [n for n in BUILTIN_DESIGNS if getattr(self, n)] + [n for n, _ in self.custom]

    @classmethod
    def from_dict(cls, table: dict) -> DesignsConfig:
        table = dict(table)
        check_keys("designs", table, [f.name for f in fields(cls)])
        custom = table.pop("custom", [])
        if isinstance(custom, dict):
            custom = [custom]
        if not isinstance(custom, list):
            raise ConfigError("designs.custom must be an array of tables [[designs.custom]]", key="designs.custom")
        out = []
        for i, entry in enumerate(custom):
            key = f"designs.custom.{i}"
            if not isinstance(entry, dict):
                raise ConfigError(f"{key} must be a table with name, g, r_c_over_r and alpha", key=key)
            check_keys(key, entry, ["name", "g", "r_c_over_r", "alpha", "c_t"])
            missing = [k for k in ("name", "g", "r_c_over_r", "alpha") if k not in entry]
            if missing:
                raise ConfigError(f"{key} is missing {', '.join(missing)}", key=key)
            entry = dict(entry)
            name = _string(f"{key}.name", entry.pop("name"))
            try:
                check_name(f"{key}.name", name)  # it names the folder sweeps/<name>/
            except ValueError as exc:
                raise ConfigError(str(exc), key=f"{key}.name") from None
            out.append((name, _wrap(key, Design, **entry)))
        return _wrap("designs", cls, custom=tuple(out), **table)

    def to_dict(self) -> dict:
        return json_safe({"paper": self.paper, "nominal": self.nominal, "robust": self.robust,
                          "feedback_sign": self.feedback_sign,
                          "custom": [{"name": n, **{k: v for k, v in d.to_dict().items() if k != "integrator"}}
                                     for n, d in self.custom]})


@dataclass(frozen=True)
class StudyConfig:
    """A whole study (see the module docstring for the tables).

    Parameters
    ----------
    name : str
        Title of the study and its report.
    out : str
        Run directory (every stage's output and report.html).
    seed : int
        One seed for everything random: tuning starts, Monte-Carlo samples.
    jobs : int
        Parallel workers of the sweeps: -1 = all usable cores, N >= 1 = N workers (capped at the usable cores).
    backend : {"loky", "dask"}
        joblib's process pool on this machine, or a Dask cluster.
    scheduler : str
        Address of a dask.distributed scheduler; empty: start a local cluster.
    shaping : ShapingConfig
        The ``[shaping]`` table.
    tracking : TrackingConfig
        The ``[tracking]`` table.
    """

    name: str = "pmbc study of the paper's piezo tube"
    out: str = "out/study"
    seed: int = 0
    jobs: int = -1
    backend: str = "loky"
    scheduler: str = ""
    plant: PlantConfig = PlantConfig()
    designs: DesignsConfig = DesignsConfig()
    tuning: TuningSpec = field(default_factory=TuningSpec)
    uncertainty: Uncertainty = DEFAULT_UNCERTAINTY
    sweep: SweepConfig = field(default_factory=lambda: SweepConfig(samples=DEFAULT_SAMPLES))
    scan: Scan = model.PAPER_SCAN
    shaping: ShapingConfig = field(default_factory=ShapingConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)

    def __post_init__(self):
        for key in ("name", "out", "scheduler"):
            if not isinstance(getattr(self, key), str):
                raise ValueError(f"{key} must be a string (in quotes), got {getattr(self, key)!r}")
        if not self.name.strip() or len(self.name) > 300:
            raise ValueError(f"name must be 1-300 characters, got {len(self.name)}")
        if not self.out.strip() or "\n" in self.out or "\x00" in self.out:
            raise ValueError("out is empty; give a directory such as \"out/study\"")
        check_int("seed", self.seed, lo=0)
        check_int("jobs", self.jobs, lo=-1, hi=MAX_JOBS)
        if self.jobs == 0:
            raise ValueError("jobs = 0 is not allowed; use -1 (all usable cores) or N >= 1 workers")
        check_choice("backend", self.backend, BACKENDS)
        if self.scheduler and self.backend != "dask":
            raise ValueError("scheduler is set but backend is not \"dask\"; set backend = \"dask\"")
        if self.tuning.feedback_sign != self.designs.feedback_sign:
            raise ValueError("tuning.feedback_sign differs from designs.feedback_sign; set it once, in [designs]")

    @property
    def n_jobs(self) -> int:
        """Workers of the sweeps (:func:`robustness.sweep.resolve_jobs`: -1 -> usable cores, capped)."""
        return resolve_jobs(self.jobs, remote=bool(self.scheduler))

    def sweep_config(self, design: Design, tube: model.Tube, methods: tuple | None = None, *,
                     feedforward: dict | None = None, tracking_design: Any = None) -> SweepConfig:
        """The full sweep of one design on the nominal tube (with the designed signals and two-loop design
        its methods need)."""
        kw = dict(design=design, tube=tube, scan=self.scan, seed=self.seed,
                  feedback_sign=self.designs.feedback_sign, feedforward=feedforward or {},
                  tracking_design=tracking_design)
        if methods is not None:
            kw["methods"] = methods
        return self.sweep.with_overrides(**kw)

    def with_overrides(self, **kw: Any) -> StudyConfig:
        """Command-line overrides (None values are ignored): out, samples, jobs, backend, scheduler."""
        kw = {k: v for k, v in kw.items() if v is not None}
        samples = kw.pop("samples", None)
        cfg = replace(self, **kw) if kw else self
        if samples is not None:
            cfg = replace(cfg, sweep=_wrap("sweep", cfg.sweep.with_overrides, samples=samples))
        return cfg

    def to_dict(self) -> dict:
        sweep = {k: v for k, v in self.sweep.to_dict().items() if k not in _SWEEP_OWNED}
        return json_safe({
            "study": {k: getattr(self, k) for k in ("name", "out", "seed", "jobs", "backend", "scheduler")},
            "plant": self.plant.to_dict(),
            "designs": self.designs.to_dict(),
            "tuning": {k: v for k, v in self.tuning.to_dict().items() if k not in ("seed", "feedback_sign")},
            "uncertainty": self.uncertainty.to_dict(),
            "sweep": sweep,
            "shaping": self.shaping.to_dict(),
            "tracking": self.tracking.to_dict(),
            "scan": self.scan.to_dict(),
        })

    @classmethod
    def from_dict(cls, data: dict, base_dir: Path = Path(".")) -> StudyConfig:
        """Build and validate a study from parsed TOML (see :func:`load_config`)."""
        check_keys("", data, TABLES)
        for name, table in data.items():
            if not isinstance(table, dict):
                raise ConfigError(f"{name} must be a table [{name}], got a {type(table).__name__}", key=name)
        study = dict(data.get("study", {}))
        check_keys("study", study, ["name", "out", "seed", "jobs", "backend", "scheduler"])
        plant = PlantConfig.from_dict(data.get("plant", {}), base_dir)
        designs = DesignsConfig.from_dict(data.get("designs", {}))
        seed = study.get("seed", 0)
        tuning_table = dict(data.get("tuning", {}))
        for key, why in (("seed", "set the seed in [study]"), ("feedback_sign", "set the feedback sign in [designs]")):
            if key in tuning_table:
                raise ConfigError(f"tuning.{key} is not allowed in a study: {why}", key=f"tuning.{key}")
        tuning = TuningSpec.from_dict(tuning_table)
        tuning = _wrap("tuning", replace, tuning, seed=seed if isinstance(seed, int) and seed >= 0 else 0,
                       feedback_sign=designs.feedback_sign)
        uncertainty = Uncertainty.from_dict(data.get("uncertainty"))
        sweep_table = dict(data.get("sweep", {}))
        for key, why in _SWEEP_OWNED.items():
            if key in sweep_table:
                raise ConfigError(f"sweep.{key} is not allowed in a study: {why}", key=f"sweep.{key}")
        sweep_table.setdefault("samples", DEFAULT_SAMPLES)
        sweep = SweepConfig.from_dict(sweep_table)
        scan_table = dict(data.get("scan", {}))
        check_keys("scan", scan_table, [f.name for f in fields(Scan)])
        scan = _wrap("scan", Scan, **scan_table)
        shaping = ShapingConfig.from_dict(data.get("shaping", {}))
        tracking = TrackingConfig.from_dict(data.get("tracking", {}))
        return _wrap("study", cls, plant=plant, designs=designs, tuning=tuning, uncertainty=uncertainty,
                     sweep=sweep, scan=scan, shaping=shaping, tracking=tracking, **study)


def load_config(path: str | os.PathLike | None) -> StudyConfig:
    """Read a study TOML file (None: the defaults); errors carry ``file:line``."""
    if path is None:
        return StudyConfig()
    path = Path(path)
    data, lines = read_toml(path)
    try:
        return StudyConfig.from_dict(data, base_dir=path.parent)
    except ConfigError as exc:
        raise located(exc, path, lines) from None


# ---------------------------------------------------------------------------
# pmbc config --show-defaults
# ---------------------------------------------------------------------------


def defaults_toml(config: StudyConfig | None = None) -> str:
    """The full configuration as a commented TOML file (defaults unless ``config`` is given).

    Values come from the dataclasses' defaults, comments from their docstrings,
    so the file cannot drift from the code.
    """
    cfg = config or StudyConfig()
    d = cfg.to_dict()
    lines = ["# pmbc study configuration: every key is optional; this file lists the defaults.",
             "# An empty file is the paper's study. Edit what you need and run: pmbc study --config FILE"]
    docs = {
        "study": _param_docs(StudyConfig), "plant": _param_docs(PlantConfig),
        "designs": _param_docs(DesignsConfig), "tuning": _param_docs(TuningSpec),
        "uncertainty": {}, "sweep": _param_docs(SweepConfig), "scan": _param_docs(Scan),
        "shaping": {**_param_docs(ShapingSpec), **_param_docs(ShapingConfig)},
        "tracking": _param_docs(TrackingConfig),
    }
    for name in TABLES:
        values = d[name]
        if name == "designs" and not values.get("custom"):
            values = {k: v for k, v in values.items() if k != "custom"}
        if name == "uncertainty":
            lines.append("\n# The drift of the tube in service: one table per uncertain parameter")
            lines.append("# (distribution = uniform | loguniform | normal | truncnormal | lognormal | fixed).")
            lines.append("[uncertainty]")
            for key, v in values.items():
                if v is None:
                    lines.append(f'{key} = "none"')
                elif isinstance(v, dict):
                    inner = ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items())
                    lines.append(f"{key} = {{ {inner} }}")
                else:
                    lines.append(f"{key} = {_toml_value(v)}")
            continue
        _table(lines, name, values, docs[name])
        if name == "designs" and not d[name].get("custom"):
            # none by default, so no table to print: show how to add one (the paper's knobs as the example)
            lines.extend(f"# {line}" for line in textwrap.wrap(docs[name]["custom"] + " For example:", 86))
            pd = model.PAPER_DESIGN
            lines.extend(["# [[designs.custom]]", '# name = "mine"', f"# g = {_toml_value(float(pd.g))}",
                          f"# r_c_over_r = {_toml_value(float(pd.r_c_over_r))}",
                          f"# alpha = {_toml_value(float(pd.alpha))}"])
    return "\n".join(lines) + "\n"
