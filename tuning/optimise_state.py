"""The exchange state of tuning and the small helpers of the driver.

:class:`_State` holds what the solver currently sees (base grids, exchange
points, active tubes) and fetches the cached NLP that fits it; :func:`_starts`
draws the seeded starting points. The driver is :mod:`tuning.optimise`.
"""

from __future__ import annotations

import math
import time

import numpy as np

from pmbc import model

from .nlp import K_SLOTS, THETA_SLOTS, Z_SLOTS, PlantSet, Problem, SolveOutcome, gain_grid, get_problem, phase_grid
from .spec import TuningSpec, solver_grid
from .verify import Verification

#: Exchange points closer than this (relative) to a known point are the same point.
CLOSE = 1e-7
#: Tubes the solver starts from (farthest-point order), the tube slots of the first NLP and
#: the most tubes one exchange round adds (robust tuning).
INITIAL_TUBES, TUBE_SLOTS, MAX_NEW_TUBES = 8, 8, 8
#: Random points per start; the least-violating, then best, of each chunk is the start.
CHUNK = 16


class _State:
    """What the solver currently sees: grids, exchange points and the active tubes."""

    def __init__(self, spec: TuningSpec, plants: PlantSet):
        self.base = {"z": solver_grid(spec), "k": gain_grid(spec), "theta": phase_grid(spec)}
        self.extra: dict[str, list[float]] = {"z": [], "k": [], "theta": []}
        self.slots = {"z": Z_SLOTS, "k": K_SLOTS, "theta": THETA_SLOTS}
        order = plants.spread_order()
        self.active: list[int] = [int(j) for j in order[:min(plants.n, INITIAL_TUBES)]]
        self.n_slots = min(plants.n, TUBE_SLOTS)
        self.build_seconds = 0.0
        self.rounds = 0
        self.exchanged_z: list[float] = []  # every frequency ever exchanged (verification re-checks them)

    def add(self, exchange: dict) -> bool:
        """Add new points and tubes; False when every proposal is already there."""
        added = False
        new_tubes = [j for j in exchange.get("tubes", []) if j not in self.active][:MAX_NEW_TUBES]
        if new_tubes:
            self.active += new_tubes
            added = True
        for kind in ("z", "k", "theta"):
            known = np.r_[self.base[kind], self.extra[kind]]
            for v in exchange.get(kind, []):
                if known.size and np.min(np.abs(known - v)) <= CLOSE * max(abs(v), 1e-12):
                    continue
                self.extra[kind].append(float(v))
                if kind == "z":
                    self.exchanged_z.append(float(v))
                known = np.r_[known, v]
                added = True
        return added

    def problem(self, plants: PlantSet, spec: TuningSpec) -> tuple[Problem, np.ndarray, tuple]:
        for kind in ("z", "k", "theta"):
            if len(self.extra[kind]) > self.slots[kind]:
                # slots exhausted: fold the exchange points into the base grid (one rebuild)
                self.base[kind] = np.unique(np.r_[self.base[kind], self.extra[kind]])
                self.extra[kind] = []
        if len(self.active) > self.n_slots:
            self.n_slots = min(plants.n, max(self.n_slots + TUBE_SLOTS, len(self.active)))
        t0 = time.perf_counter()
        prob = get_problem(plants, spec, self.base["z"], self.base["k"], self.base["theta"], self.n_slots)
        self.build_seconds += time.perf_counter() - t0
        p, used = prob.params(plants, self.active, self.extra["z"], self.extra["k"] if prob.n_ks else [],
                              self.extra["theta"] if prob.n_ts else [])
        return prob, p, used

    def sizes(self) -> tuple[int, int, int]:
        return tuple(len(self.base[k]) + len(self.extra[k]) for k in ("z", "k", "theta"))


def _design(u: np.ndarray, spec: TuningSpec) -> model.Design:
    g, rcr, alpha = np.exp(np.asarray(u, float)[:3])
    return model.Design(g=float(g), r_c_over_r=float(rcr), alpha=float(alpha), c_t=spec.c_t)


def _solver_objective(sol: SolveOutcome, spec: TuningSpec) -> float:
    if spec.objective == "damping_db":
        return -10.0 * sol.t / math.log(10.0)
    return math.sin(sol.t)


def _starts(prob: Problem, plants: PlantSet, state: _State, spec: TuningSpec) -> np.ndarray:
    """``n_starts`` seeded starting points, one per independent random chunk of the box.

    Each chunk (its own ``SeedSequence`` child) holds :data:`CHUNK` uniform
    points of ``(ln g, ln r_c/r, ln alpha)``; its start is the point with the
    smallest constraint violation in the numpy model, ties broken by the
    objective. The starts stay as spread out as the chunks are, but none is
    wasted on a loop the Routh conditions already reject.
    """
    lo, hi = spec.log_bounds
    children = np.random.SeedSequence(spec.seed).spawn(spec.n_starts)
    pool = np.concatenate([lo + (hi - lo) * np.random.default_rng(c).random((CHUNK, 3)) for c in children])
    T = prob.initial_t(pool, plants, state.active)
    viol = prob.screen(pool, plants, state.active)
    merit = T if spec.objective == "damping_db" else -T
    key = np.lexsort((merit, viol))  # violation first, then objective
    rank = np.empty(key.size, int)
    rank[key] = np.arange(key.size)
    best = [int(np.argmin(rank[i * CHUNK:(i + 1) * CHUNK])) + i * CHUNK for i in range(spec.n_starts)]
    return pool[best]


def _knob_dict(u) -> dict:
    g, rcr, alpha = np.exp(np.asarray(u, float)[:3])
    return {"g": float(g), "r_c_over_r": float(rcr), "alpha": float(alpha)}


def _active_bounds(u: np.ndarray, spec: TuningSpec) -> tuple:
    lo, hi = spec.log_bounds
    names = ("g", "r_c_over_r", "alpha")
    out = []
    for j, name in enumerate(names):
        if abs(u[j] - lo[j]) < 1e-6:
            out.append(f"{name}_min")
        elif abs(u[j] - hi[j]) < 1e-6:
            out.append(f"{name}_max")
    return tuple(out)


def _score(ver: Verification) -> float:
    return ver.objective if math.isfinite(ver.objective) else -math.inf
