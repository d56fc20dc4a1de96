"""The ``[sweep]`` configuration: what is swept, how, and against which controller.

A sweep evaluates, for every sample of the :class:`~robustness.uncertainty.Uncertainty`,
the methods of :data:`METHOD_TABLE` (section 4 of the paper and beyond):

``shaping``
    pure input shaping: eq. (5) designed on the *nominal* open-loop ``G_dq``,
    applied to the perturbed open-loop tube (no feedback);
``feedback_shaping``
    the given controller closes the loop on the perturbed tube, and eq. (5)
    is designed on the *nominal* closed loop ``G_dq^cl`` (``inverse =
    "model"``: the nominal eq. (4) model, no piston pole);
``feedback_shaping_calibrated``
    the same loop, eq. (5) designed on the closed loop *as measured at
    calibration* (``inverse = "calibrated"``, section 6 / Fig. 10: the paper
    shaped on the closed loop it measured);
``feedback_raw``
    the same loop driven by the triangle calibrated by the nominal closed
    loop's gain at the scan fundamental (not at DC, where eq. (4)'s
    positive-feedback loop has a static gain of 7.8);
``open_loop_raw``
    the statically calibrated triangle on the open-loop tube (Fig. 5);
``robust_shaping``
    a shaped input designed for the whole drifting family (issue 12,
    :func:`tuning.shaping.design_shaping`), applied to the open-loop tube;
``feedback_robust_shaping``
    a robust shaped input designed for the sweep's own loop (design,
    feedback sign, nominal tube), driving that loop;
``tracking_loop``
    the two-loop structure of issue 13 (:class:`model.twoloop.TrackingDesign`):
    the damping loop on v2, an outer tracking loop on the tip sensor and the
    nominal-inverse feedforward.

The last three take data a sweep cannot make (robustness never imports
tuning): the designed signals (:attr:`SweepConfig.feedforward`) and the
two-loop design (:attr:`SweepConfig.tracking_design`), passed in by the
caller as it passes the design. They are therefore not in the default
:data:`METHODS` of a bare config; :data:`ALL_METHODS` lists every method.

Calibration model. The uncertain parameters split into what a calibration
at installation captures and what drifts afterwards (:data:`DRIFT_PARAMETERS`
against :data:`CALIBRATED_PARAMETERS`). The piston pole (and the
feedthrough, both properties of the tube's electrodes fixed at
manufacture) are contained in a closed-loop FRF measured at installation;
resonance, gain and damping drift in service. ``inverse = "calibrated"``
inverts the loop of the sampled tube's fixed properties with nominal drift
factors. For the open-loop tip output both inverses coincide (``G_dq``
contains neither the piston pole nor the feedthrough, which enter ``G_vq``
only), so pure shaping has only its model variant.

Adding a method is one :class:`Method` entry in :data:`METHOD_TABLE` (name,
whether it closes the loop, reference kind, inverse/calibration); a new
reference kind also needs one builder in ``robustness.evaluate._REFERENCES``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, fields, replace
from typing import Any

from pmbc import model
from pmbc.model import ConfigError, check_keys, json_safe
from pmbc.model._checks import check_bool, check_choice, check_int, config_call

from .uncertainty import SAMPLERS

__all__ = ["METHODS", "ALL_METHODS", "FEEDFORWARD_METHODS", "TWO_LOOP_METHODS", "FEEDBACK_METHODS", "METHOD_TABLE", "Method", "DRIFT_PARAMETERS",
           "CALIBRATED_PARAMETERS", "SweepConfig", "config_hash"]

#: Most samples per chunk: a chunk is one unit of work held in a worker's memory (all methods, harmonics).
MAX_CHUNK_SIZE = 100_000


@dataclass(frozen=True)
class Method:
    """One way of scanning that a sweep evaluates (one row per sample).

    Parameters
    ----------
    name : str
        The method's name in tables and configs.
    loop : bool
        Whether the controller closes the loop (margins and damping exist).
    reference : {"shaped", "raw", "designed", "two_loop"}
        Eq. (5) (``shaped``), a calibrated triangle (``raw``), a designed
        feedforward signal given as data (``designed``), or the two-loop
        tracking structure with its own feedforward (``two_loop``).
    inverse : {"model", "calibrated", "robust"} or None
        For shaped references: what eq. (5) inverts (module notes);
        ``robust`` for designed signals; ``model`` for the two-loop
        structure (its feedforward inverts the nominal inner loop).
    calibration : {"dc", "fundamental"} or None
        For raw references: where the triangle's gain is calibrated
        (:func:`model.raw_reference`).
    label : str
        Human-readable name for reports.
    """

    name: str
    loop: bool
    reference: str
    inverse: str | None = None
    calibration: str | None = None
    label: str = ""

    def __post_init__(self):
        check_choice("reference", self.reference, ("shaped", "raw", "designed", "two_loop"))
        if self.reference == "shaped":
            check_choice("inverse", self.inverse, ("model", "calibrated"))
        elif self.reference == "designed":
            check_choice("inverse", self.inverse, ("robust",))
        elif self.reference == "two_loop":
            check_choice("inverse", self.inverse, ("model",))
            if not self.loop:
                raise ValueError("a two_loop method closes the loop; set loop=True")
        else:
            check_choice("calibration", self.calibration, ("dc", "fundamental"))


#: The methods a sweep can evaluate, in the order of the sample table.
METHOD_TABLE = (
    Method("shaping", loop=False, reference="shaped", inverse="model",
           label="input shaping (open loop)"),
    Method("feedback_shaping", loop=True, reference="shaped", inverse="model",
           label="feedback + shaping (model inverse)"),
    Method("feedback_shaping_calibrated", loop=True, reference="shaped", inverse="calibrated",
           label="feedback + shaping (calibrated inverse)"),
    Method("feedback_raw", loop=True, reference="raw", calibration="fundamental",
           label="feedback, raw triangle"),
    Method("open_loop_raw", loop=False, reference="raw", calibration="dc",
           label="open loop, raw triangle"),
    Method("robust_shaping", loop=False, reference="designed", inverse="robust",
           label="robust input shaping (open loop)"),
    Method("feedback_robust_shaping", loop=True, reference="designed", inverse="robust",
           label="feedback + robust shaping"),
    Method("tracking_loop", loop=True, reference="two_loop", inverse="model",
           label="tracking loop (two loops + feedforward)"),
)
METHOD_BY_NAME = {m.name: m for m in METHOD_TABLE}
#: Every method a sweep can evaluate, in the order of the sample table.
ALL_METHODS = tuple(m.name for m in METHOD_TABLE)
#: Methods that need a designed feedforward signal (:attr:`SweepConfig.feedforward`).
FEEDFORWARD_METHODS = tuple(m.name for m in METHOD_TABLE if m.reference == "designed")
#: Methods that need a two-loop design (:attr:`SweepConfig.tracking_design`).
TWO_LOOP_METHODS = tuple(m.name for m in METHOD_TABLE if m.reference == "two_loop")
#: The default methods of a sweep: those that need no data beyond the design.
METHODS = tuple(m for m in ALL_METHODS if m not in FEEDFORWARD_METHODS + TWO_LOOP_METHODS)
#: Methods that close the loop (their margins and damping exist).
FEEDBACK_METHODS = tuple(m.name for m in METHOD_TABLE if m.loop)
#: Uncertain parameters that drift in service (not seen by a calibration at installation).
DRIFT_PARAMETERS = ("resonance_factor", "gain_factor", "damping_factor")
#: Fixed properties of the tube, contained in the closed-loop FRF measured at installation.
CALIBRATED_PARAMETERS = ("piston_pole", "feedthrough_factor")

_DESIGN_KEYS = tuple(f.name for f in fields(model.Design))
_SCAN_KEYS = tuple(f.name for f in fields(model.Scan))
_TUBE_KEYS = ("K", "a1", "a2", "d", "piston_pole")
_NOT_HASHED = ("worst_case", "worst_case_budget", "sensitivity", "sensitivity_samples")


def _wrap(path: str, fn, *args, **kw):
    """Run a validating constructor; its errors become ConfigErrors naming ``path.field``."""
    return config_call(path, fn, *args, **kw)


def _tube_to_dict(tube: model.Tube) -> dict:
    e = tube.empirical
    return json_safe({"K": e.K, "a1": e.a1, "a2": e.a2, "d": e.d, "piston_pole": tube.piston_pole,
                      "displacement_gain": tube.displacement_gain})


@dataclass(frozen=True)
class SweepConfig:
    """Everything that determines the numbers of a sweep (not how it is run).

    Parameters
    ----------
    samples : int
        Number of Monte-Carlo samples, >= 1.
    seed : int
        Root of ``SeedSequence(seed).spawn``, >= 0.
    chunk_size : int
        Samples per chunk (the unit of parallelism, storage and resumption),
        >= 1. Memory per worker grows linearly with it.
    sampler : {"random", "lhs", "sobol"}
        How each chunk fills the unit cube.
    feedback_sign : {+1, -1}
        ``q = r + sign K v2``. +1 stabilises the paper's design; -1 is eq.
        (11) as printed.
    design : model.Design
        The controller knobs (default: the paper's, section 5). The controller
        is designed on the nominal ``tube``, never on the perturbed one.
    tube : model.Tube
        The nominal tube (the designer's model): default Table 1, eq. (4).
    scan : model.Scan
        The raster scan (default 40 Hz triangle, Figs. 5 and 10).
    methods : tuple of str
        Subset of :data:`ALL_METHODS`, evaluated in that table order (default :data:`METHODS`).
    worst_case : bool
        Run the bounded worst-case search after the Monte-Carlo sweep.
    worst_case_budget : int
        Model evaluations per worst-case objective (differential evolution).
    sensitivity : bool
        Add one-at-a-time sweeps and Sobol indices to the summary
        (:mod:`robustness.sensitivity`).
    sensitivity_samples : int
        Sobol base samples, a power of two >= 64 (``n (d + 2)`` evaluations).
    feedforward : dict of str -> model.Feedforward
        The designed signal of each :data:`FEEDFORWARD_METHODS` method listed
        in ``methods`` (required for those, on this ``scan``). The signal of
        ``feedback_robust_shaping`` must be designed for this config's
        design, feedback sign and nominal tube.
    tracking_design : model.twoloop.TrackingDesign or None
        The two-loop design of ``tracking_loop`` (required when listed; its
        sign must be ``feedback_sign``), built on the nominal ``tube``.
    """

    samples: int = 10_000
    seed: int = 0
    chunk_size: int = 2048
    sampler: str = "random"
    feedback_sign: int = 1
    design: model.Design = model.PAPER_DESIGN
    tube: model.Tube = model.PAPER_TUBE
    scan: model.Scan = model.PAPER_SCAN
    methods: tuple = METHODS
    worst_case: bool = True
    worst_case_budget: int = 1500
    sensitivity: bool = True
    sensitivity_samples: int = 512
    feedforward: dict = field(default_factory=dict)
    tracking_design: Any = None

    def __post_init__(self):
        check_int("samples", self.samples, lo=1, hi=10**10)
        check_int("seed", self.seed, lo=0)
        check_int("chunk_size", self.chunk_size, lo=1, hi=MAX_CHUNK_SIZE)
        check_choice("sampler", self.sampler, SAMPLERS)
        check_choice("feedback_sign", self.feedback_sign, (1, -1))
        object.__setattr__(self, "feedback_sign", int(self.feedback_sign))
        for name, cls in (("design", model.Design), ("tube", model.Tube), ("scan", model.Scan)):
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"{name} must be a model.{cls.__name__}, got {type(getattr(self, name)).__name__}")
        if self.tube.batch_size is not None:
            raise ValueError("tube must be a single nominal tube, not a batch")
        methods = (self.methods,) if isinstance(self.methods, str) else tuple(self.methods)
        if not methods:
            raise ValueError(f"methods must name at least one of {', '.join(ALL_METHODS)}")
        for m in methods:
            check_choice("methods", m, ALL_METHODS)
        if len(set(methods)) != len(methods):
            raise ValueError(f"methods lists a method twice: {list(methods)}")
        object.__setattr__(self, "methods", tuple(m for m in ALL_METHODS if m in methods))
        self._check_data()
        check_bool("worst_case", self.worst_case)
        check_int("worst_case_budget", self.worst_case_budget, lo=10, hi=10**7)
        check_bool("sensitivity", self.sensitivity)
        check_int("sensitivity_samples", self.sensitivity_samples, lo=64, hi=2**22)
        n = self.sensitivity_samples
        if n & (n - 1):
            raise ValueError(f"sensitivity_samples = {n} is not allowed; it must be a power of two (e.g. 1024)")

    def _check_data(self) -> None:
        """The designed signals and the two-loop design that the listed methods need."""
        if not isinstance(self.feedforward, dict):
            raise ValueError(f"feedforward must be a dict of method name -> model.Feedforward, "
                             f"got {type(self.feedforward).__name__}")
        for name, ff in self.feedforward.items():
            check_choice("feedforward", name, FEEDFORWARD_METHODS)
            if not isinstance(ff, model.Feedforward):
                raise ValueError(f"feedforward[{name!r}] must be a model.Feedforward, got {type(ff).__name__}")
            if ff.scan != self.scan:
                raise ValueError(f"feedforward[{name!r}] was designed for another scan ({ff.scan.to_dict()}); "
                                 f"design it for this sweep's scan ({self.scan.to_dict()})")
        for name in FEEDFORWARD_METHODS:
            if name in self.methods and name not in self.feedforward:
                raise ValueError(f"method {name} needs its designed signal: pass feedforward={{{name!r}: "
                                 "model.Feedforward(...)}} (e.g. from tuning.shaping.design_shaping)")
        object.__setattr__(self, "feedforward", {k: self.feedforward[k] for k in sorted(self.feedforward)})
        td = self.tracking_design
        if td is not None:
            if not isinstance(td, model.TrackingDesign):
                raise ValueError(f"tracking_design must be a model.TrackingDesign, got {type(td).__name__}")
            if td.sign != self.feedback_sign:
                raise ValueError(f"tracking_design.sign = {td.sign} differs from feedback_sign = "
                                 f"{self.feedback_sign}; design the tracking loop with the sweep's sign")
        for name in TWO_LOOP_METHODS:
            if name in self.methods and td is None:
                raise ValueError(f"method {name} needs tracking_design = model.TrackingDesign(...) "
                                 "(e.g. tuning.cotune(...).design)")

    @property
    def n_chunks(self) -> int:
        """Chunks the samples split into (the last may be partial)."""
        return -(-self.samples // self.chunk_size)

    def with_overrides(self, **kw: Any) -> SweepConfig:
        """A copy with some fields replaced (None values are ignored), validated."""
        kw = {k: v for k, v in kw.items() if v is not None}
        return _wrap("sweep", replace, self, **kw) if kw else self

    def to_dict(self) -> dict:
        """JSON-safe dict of every field (the input of the config hash and of the manifest)."""
        return json_safe({
            "samples": self.samples, "seed": self.seed, "chunk_size": self.chunk_size,
            "sampler": self.sampler, "feedback_sign": self.feedback_sign,
            "design": self.design.to_dict(), "tube": _tube_to_dict(self.tube),
            "scan": self.scan.to_dict(), "methods": list(self.methods),
            "worst_case": self.worst_case, "worst_case_budget": self.worst_case_budget,
            "sensitivity": self.sensitivity, "sensitivity_samples": self.sensitivity_samples,
            "feedforward": {k: v.to_dict() for k, v in self.feedforward.items()},
            "tracking_design": None if self.tracking_design is None else self.tracking_design.to_dict(),
        })

    @classmethod
    def from_dict(cls, table: dict | None) -> SweepConfig:
        """The ``[sweep]`` table of a TOML file (every key validated).

        Keys: ``samples``, ``seed``, ``chunk_size``, ``sampler``,
        ``feedback_sign``, ``methods``, ``worst_case``, ``worst_case_budget``,
        ``sensitivity``, ``sensitivity_samples``
        and the sub-tables ``[sweep.design]`` (g, r_c_over_r, alpha, c_t,
        integrator; default the paper's), ``[sweep.tube]`` (the nominal eq.
        (4) fit K, a1, a2, d and an optional piston_pole; default Table 1) and
        ``[sweep.scan]`` (model.Scan fields).

        Raises
        ------
        ConfigError
            For the first unknown key (with a did-you-mean hint) or bad value.
        """
        table = dict(table or {})
        # designed signals and two-loop designs are data made by tuning, never TOML keys
        allowed = [f.name for f in fields(cls) if f.name not in ("feedforward", "tracking_design")]
        check_keys("sweep", table, allowed)
        kw: dict[str, Any] = {}
        if "design" in table:
            d = table.pop("design")
            check_keys("sweep.design", d, _DESIGN_KEYS)
            base = model.PAPER_DESIGN.to_dict()
            base.update(d)
            kw["design"] = _wrap("sweep.design", model.Design, **base)
        if "scan" in table:
            s = table.pop("scan")
            check_keys("sweep.scan", s, _SCAN_KEYS)
            kw["scan"] = _wrap("sweep.scan", replace, model.PAPER_SCAN, **s)
        if "tube" in table:
            t = dict(table.pop("tube"))
            check_keys("sweep.tube", t, _TUBE_KEYS)
            missing = [k for k in ("K", "a1", "a2", "d") if k not in t]
            if missing:
                raise ConfigError(f"sweep.tube needs K, a1, a2 and d (eq. 4); missing {', '.join(missing)}",
                                  key="sweep.tube")
            pole = t.pop("piston_pole", None)
            fit = _wrap("sweep.tube", model.EmpiricalFit, **t)
            kw["tube"] = _wrap("sweep.tube", model.Tube.from_empirical, fit, piston_pole=pole)
        if "methods" in table:
            m = table.pop("methods")
            if isinstance(m, str):
                m = [m]
            if not isinstance(m, (list, tuple)):
                raise ConfigError(f"sweep.methods must be a list of method names, got {type(m).__name__}",
                                  key="sweep.methods")
            kw["methods"] = tuple(m)
        kw.update(table)
        return _wrap("sweep", cls, **kw)


def config_hash(config: SweepConfig, source_dict: dict) -> str:
    """SHA-256 of the canonical JSON of everything that determines the sample table.

    The worst-case settings are left out: they change the summary, not the
    table, so a sweep may be resumed with another worst-case budget.
    """
    table_fields = {k: v for k, v in config.to_dict().items() if k not in _NOT_HASHED}
    blob = json.dumps({"sweep": table_fields, "source": source_dict}, sort_keys=True,
                      separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(blob.encode()).hexdigest()
