"""The CasADi NLP of a tuning problem: built once, solved many times.

Decision vector ``x = (ln g, ln r_c/r, ln alpha, t, y...)``:

- ``objective = "damping_db"``: ``t`` is the epigraph variable
  ``ln max |T_d / G_dq,peak|^2`` over the grid and the active tubes,
  minimised (the worst-case damping is ``-10 t / ln 10`` dB);
- ``objective = "damping_ratio"``: ``t = phi`` with every closed-loop pole
  of every active tube in the sector of damping ratio ``sin(phi)``, maximised.

``x`` also holds the factor variables of :mod:`tuning.formulas` (see
:class:`Problem`).

Constraint groups (:attr:`Problem.groups` names the rows), all built from
:mod:`tuning.formulas`, rows ordered tube-major:

``peak``      ``ln|T_d|^2 - ln P^2 - t <= 0`` on the frequency grid (epigraph)
``modulus``   ``ln|S|^2 + ln m^2 <= 0``                on the grid (``|S| <= 1/m``)
``effort``    ``ln|K S|^2 - ln E^2 <= 0``               on the grid
``hf_gain``   ``ln|K(j w_hf)|^2 - ln K_max^2 <= 0``
``char``      ``char = prod(factors(y_char))``           (real quadratic factors per tube)
``decay``     every factor of ``char`` has its roots left of ``-sigma``
``sector``    ``b_i^2 - 4 sin(phi)^2 c_i >= 0``           (damping-ratio objective)
``gain``      Routh column of ``A - k B > 0``            on the gain grid
``phase``     ``A - e^{j theta} B = prod(z - r_k)``, Re r_k <= 0, on the phase grid

Parameters, so that the solver is built once per (tube structure, nominal
model, spec, base grids) and reused by every start and every exchange round:

- the tubes' coefficients sit in ``Problem.n_slots`` *tube slots*
  (scenario exchange: robust tuning starts from a few tubes and adds the
  violating ones);
- exchange frequencies, gains and phases sit in a few *grid slots*;
- unused slots get infinite bounds.

Every bound is tightened by :data:`BACKOFF` (relative), so that a solution
accepted within IPOPT's tolerances still meets the untightened bound that
verification checks. The grid-bound rows (``peak``, ``modulus``, ``effort``,
``hf_gain``) are written once, :func:`bounded_terms`, and evaluated over
CasADi (the NLP), over numpy (:meth:`Problem.groups_numpy`, held to the NLP
to 1e-12 by the tests) and over numpy without the backoff
(:meth:`Problem.screen`).

Construction: small SX functions (one tube's polynomials, one frequency
point, one Routh column or factorisation) are mapped over slots inside an
MX graph, which keeps building fast for many tubes and lets CasADi
differentiate each piece exactly; problems with few tube slots are then
expanded into one SX graph, faster per iteration. CasADi objects never leave this process: workers that tune in
parallel must rebuild (the cache is per process; DESIGN.md, "CasADi in
parallel code").
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import fields

import numpy as np

# the NLP is split along its seams; these names are its public (and tested) surface
from .nlp_numpy import ProblemNumpy
from .nlp_plants import PlantSet, SolveOutcome
from .nlp_problem import (EXPAND_MAX_SLOTS, K_SLOTS, SUCCESS_STATUSES, THETA_SLOTS, WARM_MU_INIT, Z_SLOTS,
                          Problem)
from .nlp_rows import BACKOFF, PHI_MAX, _complex_roots, _factors, bounded_terms, gain_grid, phase_grid
from .spec import TuningSpec

__all__ = ["PlantSet", "Problem", "SolveOutcome", "get_problem", "gain_grid", "phase_grid",
           "BACKOFF", "SUCCESS_STATUSES", "bounded_terms", "ProblemNumpy", "PHI_MAX",
           "Z_SLOTS", "K_SLOTS", "THETA_SLOTS", "WARM_MU_INIT", "EXPAND_MAX_SLOTS",
           "_complex_roots", "_factors"]

_CACHE_SIZE = 16
_cache: OrderedDict = OrderedDict()


#: Spec fields a cached :class:`Problem` never reads: they are passed to each
#: :meth:`Problem.solve` (the knob box) or used only by the driver in
#: :mod:`tuning.optimise` (starts, exchange rounds, verification grids).
PER_SOLVE_FIELDS = frozenset({
    "g_bounds", "r_c_over_r_bounds", "alpha_bounds", "n_starts", "seed", "max_exchange_rounds",
    "objective_tol_db", "grid_min", "grid_max", "grid_points", "band_points", "dense_factor",
})


def _nlp_key(spec: TuningSpec) -> tuple:
    """Cache key: every spec field except :data:`PER_SOLVE_FIELDS`.

    Listing what is *left out* (rather than what is put in) means a field
    added to :class:`TuningSpec` later is part of the key until someone
    shows the cached problem does not read it.
    """
    return tuple((f.name, getattr(spec, f.name)) for f in fields(spec) if f.name not in PER_SOLVE_FIELDS)


def get_problem(plants: PlantSet, spec: TuningSpec, z: np.ndarray, k: np.ndarray,
                theta: np.ndarray, n_tube_slots: int = 1) -> Problem:
    """The cached :class:`Problem` for this tube structure, nominal model, spec and grids.

    Parameters
    ----------
    plants : PlantSet
        Supplies the polynomial sizes, the nominal model and ``w0``.
    spec : TuningSpec
        Objective and constraints (fields in :data:`PER_SOLVE_FIELDS` are not part of the key).
    z : ndarray
        Normalised base frequency grid (``w / w0``).
    k, theta : ndarray
        Base gain factors and phase shifts (rad) of the margin families.
    n_tube_slots : int
        How many tubes the NLP holds at once.

    Returns
    -------
    Problem
        Built on first use, then reused (least recently used of :data:`_CACHE_SIZE` dropped).
    """
    nom = plants.nominal
    key = (plants.sizes, (nom.k, nom.k0, nom.m, nom.r), _nlp_key(spec), int(n_tube_slots),
           tuple(np.asarray(z, float)), tuple(np.asarray(k, float)), tuple(np.asarray(theta, float)))
    prob = _cache.get(key)
    if prob is None:
        prob = Problem(plants, spec, z, k, theta, n_tube_slots)
        _cache[key] = prob
        while len(_cache) > _CACHE_SIZE:
            _cache.popitem(last=False)
    else:
        _cache.move_to_end(key)
    return prob
