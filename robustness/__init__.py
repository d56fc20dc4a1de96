"""pmbc.robustness -- uncertainty, batched Monte-Carlo evaluation and parallel sweeps (imports model only).

Measures the paper's claim (section 4) that pure input shaping, eq. (5), is
fragile when the tube drifts while feedback plus shaping is robust::

    from pmbc import robustness as rb
    config = rb.SweepConfig(samples=10_000, seed=1)        # the paper's design, feedback_sign=+1
    run = rb.run_sweep(config, rb.Uncertainty(), out="out/sweep", n_jobs=2)
    df = run.to_frame()                                   # one row per (sample, method)
    summary = run.summary()                               # JSON-safe, as summary.json
    rb.stability_frame(summary)                           # p_unstable per method, floats
    rb.summary_frame(summary)                             # quantiles per (method, figure)

Modules: :mod:`~robustness.uncertainty` (samplers) and
:mod:`~robustness.distributions` (distributions, ``scipy.stats`` conversion),
:mod:`~robustness.config` (the ``[sweep]`` table), :mod:`~robustness.evaluate`
(batched per-sample figures), :mod:`~robustness.sweep` (chunks, joblib/Dask),
:mod:`~robustness.store` (manifest and Parquet chunks),
:mod:`~robustness.summary`, :mod:`~robustness.frames` (summaries as
DataFrames) and :mod:`~robustness.worst_case`.
"""

from pmbc.model._lazy import lazy_names

from .config import FEEDBACK_METHODS, METHODS, SweepConfig, config_hash
from .evaluate import COLUMNS, STATUS_OK, STATUS_UNSTABLE, Evaluator, evaluate
from .store import RunStore
from .sweep import BACKENDS, ChunkResult, SweepRun, compute_chunk, run_sweep
from .uncertainty import (
    DEFAULT_UNCERTAINTY,
    PARAMETERS,
    SAMPLERS,
    Distribution,
    Fixed,
    LogNormal,
    LogUniform,
    Normal,
    Perturbations,
    TruncatedNormal,
    Uncertainty,
    Uniform,
    chunk_seed,
)

__all__ = [
    "SweepConfig", "METHODS", "FEEDBACK_METHODS", "config_hash",
    "Evaluator", "evaluate", "COLUMNS", "STATUS_OK", "STATUS_UNSTABLE",
    "RunStore",
    "summary_frame", "stability_frame",
    "summarise", "summarise_run", "nominal_figures", "wilson_interval", "QUANTILES",
    "run_sweep", "compute_chunk", "SweepRun", "ChunkResult", "BACKENDS",
    "Uncertainty", "DEFAULT_UNCERTAINTY", "Perturbations", "PARAMETERS", "SAMPLERS", "chunk_seed",
    "Distribution", "Fixed", "Uniform", "LogUniform", "Normal", "TruncatedNormal", "LogNormal",
    "WorstCase", "worst_case_search",
    "stability_margin", "worst_case_margins", "margin_summary", "Certificate", "StabilityMargin", "WorstCaseBound",
]

# what only the summary and the certificate need (pandas, scipy.optimize, the branch and bound) loads on
# first use: a sweep worker imports this package to compute chunks and never needs it
_LAZY = {".certify": ("Certificate", "StabilityMargin", "WorstCaseBound", "margin_summary", "stability_margin",
                      "worst_case_margins"),
         ".frames": ("stability_frame", "summary_frame"),
         ".summary": ("QUANTILES", "nominal_figures", "summarise", "summarise_run", "wilson_interval"),
         ".worst_case": ("WorstCase", "worst_case_search")}
_MODULES = {name: "." + name for name in ("certify", "frames", "summary", "worst_case", "sensitivity")}
__getattr__, __dir__ = lazy_names(globals(), {**_MODULES, **{name: mod for mod, names in _LAZY.items() for name in names}})
