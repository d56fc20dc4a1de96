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

from .certify import Certificate, StabilityMargin, WorstCaseBound, margin_summary, stability_margin, worst_case_margins
from .config import FEEDBACK_METHODS, METHODS, SweepConfig, config_hash
from .frames import stability_frame, summary_frame
from .evaluate import COLUMNS, STATUS_OK, STATUS_UNSTABLE, Evaluator, evaluate
from .store import RunStore
from .summary import QUANTILES, nominal_figures, summarise, summarise_run, wilson_interval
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
from .worst_case import WorstCase, worst_case_search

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
