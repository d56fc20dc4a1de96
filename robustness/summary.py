"""Statistics of a sample table: what a sweep says about feedback against pure shaping.

Everything returned is plain, JSON-safe data (``summary.json``); figures and
HTML belong to ``reports``. Per method:

- ``P(unstable)`` with the Wilson 95 % score interval (failed samples are
  counted apart, not as stable or unstable);
- quantiles of damping, margins and tracking figures over the samples whose
  status is ``ok`` (quantiles by the inverted empirical CDF, so an ``inf``
  margin is reported as such instead of poisoning an interpolation);
- the worst samples (largest tracking error, least damping, smallest
  modulus margin, most unstable);

and across methods the fraction of samples where ``feedback_shaping`` tracks
better than ``shaping`` (a loop that is unstable loses; shaping, open loop,
is never unstable for a physical tube), and the tracking error and
``P(unstable)`` binned against each perturbation parameter.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pmbc.model import json_safe

from .config import FEEDBACK_METHODS, SweepConfig
from .evaluate import LOOP_COLUMNS, STATUS_OK, STATUS_UNSTABLE, TRACKING_COLUMNS, Evaluator, evaluate
from .uncertainty import PARAMETERS, Perturbations, Uncertainty
from .worst_case import worst_case_search

__all__ = ["QUANTILES", "wilson_interval", "summarise", "summarise_run", "nominal_figures"]

#: Quantile levels reported for every figure.
QUANTILES = {"min": 0.0, "p01": 0.01, "p05": 0.05, "p25": 0.25, "median": 0.5, "p75": 0.75,
             "p95": 0.95, "p99": 0.99, "max": 1.0}
_Z95 = 1.959963984540054
#: Figures reported per method (loop figures only for feedback methods).
FIGURES = LOOP_COLUMNS + TRACKING_COLUMNS
# which extreme is "worst" for a figure
_WORST = {"damping_db": "min", "modulus_margin": "min", "disk_margin": "min", "rms_error": "max"}


def wilson_interval(k: int, n: int, z: float = _Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``k/n`` (NaN for ``n = 0``)."""
    if n <= 0:
        return (math.nan, math.nan)
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))


def _proportion(k: int, n: int) -> dict:
    lo, hi = wilson_interval(k, n)
    return {"k": int(k), "n": int(n), "estimate": (k / n if n else math.nan), "wilson95": [lo, hi]}


def _quantiles(v: np.ndarray) -> dict:
    v = v[~np.isnan(v)]
    out: dict[str, Any] = {"n": int(v.size)}
    if v.size == 0:
        out.update({k: None for k in QUANTILES})
        out["mean"] = None
        return out
    qs = np.quantile(v, list(QUANTILES.values()), method="inverted_cdf")
    out.update(dict(zip(QUANTILES, (float(q) for q in qs))))
    fin = v[np.isfinite(v)]
    out["mean"] = float(np.mean(fin)) if fin.size else None
    return out


#: Tables up to this many rows keep every column read in memory (else re-read).
_CACHE_ROWS = 1_000_000


class _Columns:
    """Column access over a DataFrame, a SweepRun or a RunStore (one column at a time).

    Small tables are cached whole; for a large stored run only the columns
    asked for with ``cache=True`` stay in memory, so the summary of 10^6
    samples never holds the full table.
    """

    def __init__(self, data):
        self._data = data
        self._cache: dict[str, Any] = {}
        self._cache_all = False
        self._cache_all = len(self.get("sample", cache=True)) <= _CACHE_ROWS

    def get(self, name: str, cache: bool = False):
        cache = cache or self._cache_all
        if name in self._cache:
            return self._cache[name]
        d = self._data
        if hasattr(d, "arrow"):  # SweepRun
            v = d.arrow([name]).column(name).to_pandas()
        elif hasattr(d, "read_arrow"):  # RunStore
            v = d.read_arrow([name]).column(name).to_pandas()
        else:  # pandas DataFrame
            v = d[name]
        v = v if name in ("method", "status") else v.to_numpy()
        if cache:
            self._cache[name] = v
        return v


def _fill_rows(cols: _Columns, pending: list[tuple[dict, str, int]]) -> None:
    """Put the full table row ``i`` into ``target[key]`` for every pending entry.

    Each column is read once for all pending rows (reading a column of a
    stored run touches every chunk file).
    """
    if not pending:
        return
    idx = np.array([i for _, _, i in pending])
    rows = [{} for _ in pending]
    for c in ("sample",) + PARAMETERS + ("stable", "max_real_pole") + FIGURES + ("status",):
        v = cols.get(c, cache=c in ("sample", "status", "stable"))
        vals = v.iloc[idx].astype(str).tolist() if c == "status" else v[idx].tolist()
        for r, x in zip(rows, vals):
            r[c] = x
    for (target, key, _), r in zip(pending, rows):
        target[key] = r


def _bin_edges(values: np.ndarray, dist, n_bins: int) -> tuple[np.ndarray, str]:
    lo, hi = dist.support
    fin = values[np.isfinite(values)]
    if fin.size:
        lo, hi = min(lo, float(fin.min())), max(hi, float(fin.max()))
    if dist.log_scale and lo > 0:
        return np.geomspace(lo, hi, n_bins + 1), "log"
    return np.linspace(lo, hi, n_bins + 1), "linear"


def nominal_figures(config: SweepConfig) -> dict:
    """Every figure of every method on the nominal tube itself (the design point)."""
    ev = Evaluator(config)
    pole = config.tube.piston_pole
    pert = Perturbations(resonance_factor=[1.0], gain_factor=[1.0], damping_factor=[1.0],
                         piston_pole=[np.nan if pole is None else pole])
    tab = evaluate(ev, pert)
    out = {}
    for j, m in enumerate(config.methods):
        out[m] = {c: (tab[c][j].item() if hasattr(tab[c][j], "item") else tab[c][j])
                  for c in ("stable", "max_real_pole") + FIGURES + ("status",)}
    return json_safe(out)


def summarise(data, config: SweepConfig, source: Uncertainty | Perturbations | None = None, *,
              n_bins: int = 10) -> dict:
    """The JSON-safe summary of a sample table.

    Parameters
    ----------
    data : SweepRun, RunStore or pandas.DataFrame
        The sample table (columns of :data:`robustness.evaluate.COLUMNS`).
    config : SweepConfig
        The sweep's config (methods, design).
    source : Uncertainty, optional
        Gives the bin ranges and scales; without it (explicit perturbations)
        bins span the sampled range, linearly.
    n_bins : int
        Bins per perturbation parameter.
    """
    cols = _Columns(data)
    method = cols.get("method", cache=True)
    status = cols.get("status", cache=True)
    sample = cols.get("sample", cache=True)
    st = status.astype(str).to_numpy() if hasattr(status, "astype") else np.asarray(status, str)
    is_ok = st == STATUS_OK
    is_unstable = st == STATUS_UNSTABLE
    is_failed = ~(is_ok | is_unstable)
    method = np.asarray(method.astype(str).to_numpy() if hasattr(method, "astype") else method, dtype=object)
    masks = {m: method == m for m in config.methods}
    n_samples = int(np.unique(sample).size)
    per_method: dict[str, Any] = {}
    pending: list[tuple[dict, str, int]] = []
    for m, mk in masks.items():
        figures = FIGURES if m in FEEDBACK_METHODS else TRACKING_COLUMNS
        n = int(mk.sum())
        n_fail = int((mk & is_failed).sum())
        reasons: dict[str, int] = {}
        if n_fail:
            r, c = np.unique(st[mk & is_failed], return_counts=True)
            reasons = {str(a): int(b) for a, b in zip(r, c)}
        entry = {
            "n": n, "n_ok": int((mk & is_ok).sum()), "n_unstable": int((mk & is_unstable).sum()),
            "n_failed": n_fail, "failures": reasons,
            "p_unstable": _proportion(int((mk & is_unstable).sum()), n - n_fail),
            "quantiles": {}, "worst_samples": {},
        }
        ok_idx = np.flatnonzero(mk & is_ok)
        for f in figures:
            v = cols.get(f)
            entry["quantiles"][f] = _quantiles(v[ok_idx])
            if f in _WORST and ok_idx.size:
                vals = v[ok_idx]
                if np.all(np.isnan(vals)):
                    continue
                i = ok_idx[np.nanargmin(vals) if _WORST[f] == "min" else np.nanargmax(vals)]
                pending.append((entry["worst_samples"], f, int(i)))
        uns = np.flatnonzero(mk & is_unstable)
        if uns.size:
            rp = cols.get("max_real_pole")[uns]
            pending.append((entry["worst_samples"], "most_unstable", int(uns[np.nanargmax(rp)])))
        per_method[m] = entry
    _fill_rows(cols, pending)
    out: dict[str, Any] = {
        "samples": n_samples, "rows": int(method.size), "methods": list(config.methods),
        "feedback_sign": config.feedback_sign, "design": config.design.to_dict(),
        "nominal": nominal_figures(config), "per_method": per_method,
    }
    if "shaping" in masks and "feedback_shaping" in masks:
        out["feedback_vs_shaping"] = _versus(cols, masks, st)
    out["binned"] = _binned(cols, masks, is_ok, is_unstable, is_failed, source, n_bins)
    return json_safe(out)


def _versus(cols: _Columns, masks: dict, st: np.ndarray) -> dict:
    """Per-sample comparison of feedback_shaping against shaping (tracking RMS)."""
    sample = cols.get("sample", cache=True)
    fb, sh = masks["feedback_shaping"], masks["shaping"]
    if not np.array_equal(sample[fb], sample[sh]):
        raise ValueError("the sample table does not hold both methods for the same samples")
    rms = cols.get("rms_error")
    r_fb, r_sh = rms[fb], rms[sh]
    s_fb, s_sh = st[fb], st[sh]
    evaluated = (s_fb == STATUS_OK) | (s_fb == STATUS_UNSTABLE)
    evaluated &= (s_sh == STATUS_OK) | (s_sh == STATUS_UNSTABLE)
    fb_ok, sh_ok = evaluated & (s_fb == STATUS_OK), evaluated & (s_sh == STATUS_OK)
    with np.errstate(invalid="ignore"):
        fb_better = fb_ok & (~sh_ok | (r_fb < r_sh))
        sh_better = sh_ok & (~fb_ok | (r_sh < r_fb))
        ratio = np.where(fb_ok & sh_ok, r_fb / r_sh, np.nan)
    n = int(evaluated.sum())
    return {
        "criterion": "rms_error over the whole period; an unstable loop loses",
        "n_pairs": n,
        "feedback_better": _proportion(int(fb_better.sum()), n),
        "shaping_better": _proportion(int(sh_better.sum()), n),
        "n_feedback_unstable": int((evaluated & (s_fb == STATUS_UNSTABLE)).sum()),
        "rms_ratio_feedback_over_shaping": _quantiles(ratio),
    }


def _binned(cols, masks, is_ok, is_unstable, is_failed, source, n_bins) -> dict:
    out = {}
    names = (source.random_parameters if isinstance(source, Uncertainty) else PARAMETERS)
    rms = None
    for p in names:
        values = cols.get(p)
        fin = values[np.isfinite(values)]
        if fin.size == 0 or fin.min() == fin.max():
            continue
        if rms is None:
            rms = cols.get("rms_error")
        if isinstance(source, Uncertainty):
            edges, scale = _bin_edges(values, getattr(source, p), n_bins)
        else:
            edges, scale = np.linspace(fin.min(), fin.max(), n_bins + 1), "linear"
        idx = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, n_bins - 1)
        idx = np.where(np.isfinite(values), idx, -1)
        entry = {"edges": edges.tolist(), "scale": scale, "methods": {}}
        for m, mk in masks.items():
            b_m, ok_m, r_m = idx[mk], is_ok[mk], rms[mk]
            keep = b_m >= 0
            n_all = np.bincount(b_m[keep], minlength=n_bins)
            n_eval = np.bincount(b_m[keep & ~is_failed[mk]], minlength=n_bins)
            n_uns = np.bincount(b_m[keep & is_unstable[mk]], minlength=n_bins)
            sel = keep & ok_m
            order = np.argsort(b_m[sel], kind="stable")
            groups = np.split(r_m[sel][order], np.cumsum(np.bincount(b_m[sel], minlength=n_bins))[:-1])
            entry["methods"][m] = {
                "n": n_all.tolist(),
                "p_unstable": [(int(k) / int(e) if e else None) for k, e in zip(n_uns, n_eval)],
                "rms_error_median": [float(np.median(g)) if g.size else None for g in groups],
                "rms_error_p95": [float(np.quantile(g, 0.95, method="inverted_cdf")) if g.size else None
                                  for g in groups],
            }
        out[p] = entry
    return out


def summarise_run(data, config: SweepConfig, source: Uncertainty | Perturbations | None = None, *,
                  worst_case: bool | None = None, n_bins: int = 10) -> dict:
    """:func:`summarise` plus the worst-case search, reported beside the Monte-Carlo figures.

    ``worst_case`` defaults to ``config.worst_case``; the search needs an
    :class:`Uncertainty` box (it is skipped for explicit perturbations).
    Each result lands in ``summary["worst_case"]`` and in
    ``summary["per_method"][method]["worst_case"][figure]``.
    """
    out = summarise(data, config, source, n_bins=n_bins)
    worst_case = config.worst_case if worst_case is None else worst_case
    if worst_case and isinstance(source, Uncertainty):
        results = [w.to_dict() for w in worst_case_search(config, source, monte_carlo=out["per_method"])]
        out["worst_case"] = results
        for r in results:
            out["per_method"][r["method"]].setdefault("worst_case", {})[r["figure"]] = r
    return out
