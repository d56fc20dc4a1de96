"""pmbc -- tune and stress-test physical-model-based controllers for piezo tube scanners.

The everyday API, re-exported from the four packages:

>>> import pmbc
>>> K = pmbc.controller(pmbc.PAPER_DESIGN, pmbc.PAPER_PHYSICAL)       # eq. (10)
>>> loop = pmbc.ClosedLoop(pmbc.PAPER_TUBE, K, sign=+1)               # q = r + sign K v2
>>> loop.stable
True

python-control at the edges: ``pmbc.tube_from_tf(G)``, ``pmbc.tube_tf(tube).to_control()``,
``pmbc.Rational.from_tf(K)`` / ``K.to_control()``; ``ClosedLoop`` and ``tune`` take
``control.TransferFunction`` plants and controllers; ``fit_empirical`` takes a
``control.frd``. Results as DataFrames: ``loop.metrics().to_frame()``,
``run.to_frame()``, ``pmbc.summary_frame(run.summary())``.

Subpackages: :mod:`pmbc.model` (physics and signals), :mod:`pmbc.tuning`
(CasADi/cvxpy optimisers), :mod:`pmbc.robustness` (uncertainty, sweeps,
certificates), :mod:`pmbc.reports` (study pipeline, CLI, HTML).
"""

from importlib.metadata import PackageNotFoundError, version as _version

from .model._lazy import lazy_names

try:
    __version__ = _version("pmbc")
except PackageNotFoundError:  # pragma: no cover - running from an uninstalled tree
    __version__ = "0+unknown"

__all__ = [
    "model", "tuning", "robustness", "__version__",
    "PAPER_DESIGN", "PAPER_EMPIRICAL", "PAPER_PHYSICAL", "PAPER_SCAN", "PAPER_TUBE",
    "ClosedLoop", "Design", "EmpiricalFit", "PhysicalParams", "Rational", "Scan", "Tube",
    "controller", "tube_tf", "FRFData", "fit_empirical", "tube_from_tf", "tube_from_frd",
    "SweepConfig", "Uncertainty", "run_sweep", "summary_frame", "stability_frame",
    "TuningSpec", "scenario_box", "tune", "tune_robust",
]

# tuning and robustness load on first use (pmbc.model._lazy): `import pmbc` imports the model core only, and a sweep
# worker that unpickles a function of pmbc.robustness imports what computing a chunk needs, no more
_EXPORTS = {
    ".model": ("PAPER_DESIGN", "PAPER_EMPIRICAL", "PAPER_PHYSICAL", "PAPER_SCAN", "PAPER_TUBE", "ClosedLoop",
               "Design", "EmpiricalFit", "FRFData", "PhysicalParams", "Rational", "Scan", "Tube", "controller",
               "fit_empirical", "tube_from_frd", "tube_from_tf", "tube_tf"),
    ".robustness": ("SweepConfig", "Uncertainty", "run_sweep", "stability_frame", "summary_frame"),
    ".tuning": ("TuningSpec", "scenario_box", "tune", "tune_robust"),
}
_LAZY = {name: mod for mod, names in _EXPORTS.items() for name in names}
_LAZY.update({"model": ".model", "robustness": ".robustness", "tuning": ".tuning"})
__getattr__, __dir__ = lazy_names(globals(), _LAZY)
