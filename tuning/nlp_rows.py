"""The constraint rows of the tuning NLP over any scalar type, and the margin-family grids.

:func:`bounded_terms` writes the grid-bound rows once for CasADi (the NLP), for
numpy (:meth:`tuning.nlp.Problem.groups_numpy`) and for the start-point screen;
the helpers below put coefficient arrays on a parameter axis and factor
polynomials for starting points. :mod:`tuning.nlp` describes the whole problem.
"""

from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np

from . import formulas as fm
from .spec import TuningSpec

__all__ = ["BACKOFF", "PHI_MAX", "gain_grid", "phase_grid", "bounded_terms"]

#: Relative tightening of every bound inside the NLP.
BACKOFF = 1e-5
#: Upper bound of phi (damping-ratio objective): damping ratio 0.999.
PHI_MAX = math.asin(0.999)


def gain_grid(spec: TuningSpec) -> np.ndarray:
    """Initial gain factors of the gain-margin family: ``1/GM`` and ``GM`` (tightened)."""
    if spec.min_gain_margin_db <= 0:
        return np.zeros(0)
    gm = spec.min_gain_margin * (1.0 + BACKOFF)
    return np.array([1.0 / gm, gm])


def phase_grid(spec: TuningSpec) -> np.ndarray:
    """Initial phase shift (rad) of the phase-margin family: ``PM`` (tightened).

    A crossover with a smaller phase margin makes ``A - e^{j PM} B`` unstable
    unless a second crossover in between undoes it; verification catches
    that case and adds its phase (exchange).
    """
    if spec.min_phase_margin_deg <= 0:
        return np.zeros(0)
    return np.array([math.radians(spec.min_phase_margin_deg) * (1.0 + BACKOFF)])


def bounded_terms(spec: TuningSpec, ft, hf, lnP2, t, backoff: float) -> OrderedDict:
    """The grid-bound constraint rows, each ``<= 0``, over any scalar (numpy or CasADi).

    One formula for the NLP (``backoff = BACKOFF``, bounds tightened), the
    numpy mirror :meth:`Problem.groups_numpy` and the start-point screen
    (``backoff = 0``, the bounds verification checks).

    Parameters
    ----------
    spec : TuningSpec
    ft : tuple
        ``(ln|T_d|^2, ln|S|^2, ln|K S|^2)`` from :func:`tuning.formulas.frequency_terms`.
    hf : scalar or callable
        ``ln|K(j w_hf)|^2`` (:func:`tuning.formulas.hf_gain_term`); a callable is
        called only when the roll-off bound is set.
    lnP2, t : scalar or None
        ``ln`` of the squared open-loop peak and the epigraph variable; None
        leaves out the ``peak`` row (the screen has no objective).
    backoff : float
        Relative tightening of every bound.

    Returns
    -------
    OrderedDict
        ``{group: rows}`` for the groups the spec switches on, in NLP order.
    """
    out: OrderedDict = OrderedDict()
    if spec.objective == "damping_db" and lnP2 is not None:
        out["peak"] = ft[0] - lnP2 - t
    if spec.min_modulus_margin > 0:  # |S| <= 1/m
        out["modulus"] = ft[1] + 2.0 * math.log(spec.min_modulus_margin * (1.0 + backoff))
    if spec.max_controller_effort is not None:
        out["effort"] = ft[2] - 2.0 * math.log(spec.max_controller_effort * (1.0 - backoff))
    if spec.max_hf_gain is not None:
        out["hf_gain"] = (hf() if callable(hf) else hf) - 2.0 * math.log(spec.max_hf_gain * (1.0 - backoff))
    return out


def _over(polys, par):
    """Coefficients ``(n_x, n_tube)`` times a parameter axis ``(n_par,)`` -> ``(n_x, n_tube, n_par)``."""
    out = [[np.asarray(c)[..., None] * np.ones_like(par) for c in q] for q in polys]
    return (fm.ZLoop(*out) if isinstance(polys, fm.ZLoop) else out), par


def _stack_last(coeffs, shape) -> np.ndarray:
    return np.stack([np.broadcast_to(c, shape) for c in coeffs], axis=-1)


def _complex_roots(C: np.ndarray) -> np.ndarray:
    """Roots of monic complex polynomials ``C (..., m + 1)`` (companion eigenvalues), ``(..., m)``."""
    C = np.asarray(C, complex)
    m = C.shape[-1] - 1
    flat = C.reshape(-1, m + 1)
    comp = np.zeros((flat.shape[0], m, m), complex)
    comp[:, 0, :] = -flat[:, 1:] / flat[:, :1]
    if m > 1:
        i = np.arange(m - 1)
        comp[:, i + 1, i] = 1.0
    with np.errstate(all="ignore"):
        r = np.linalg.eigvals(comp)
    return r.reshape(C.shape[:-1] + (m,))


def _factors(roots: np.ndarray, n: int) -> np.ndarray:
    """Factor coefficients ``(b_1, c_1, ..., [r])`` of the monic polynomial with these roots."""
    roots = np.asarray(roots, complex)
    # a set order: the root finders return a row's roots in different orders (LAPACK,
    # model.kernels_roots), and the factor order is the solver's starting point
    roots = roots[np.lexsort((roots.imag, roots.real))]
    tol = 1e-9 * np.maximum(np.abs(roots), 1e-12)
    upper = roots[roots.imag > tol]
    real = np.sort(roots[np.abs(roots.imag) <= tol].real)[::-1]
    y = []
    for r in upper:
        y += [-2.0 * r.real, abs(r) ** 2]
    for i in range(0, len(real) - 1, 2):
        y += [-(real[i] + real[i + 1]), real[i] * real[i + 1]]
    if len(real) % 2:
        y.append(-real[-1])
    y = np.asarray(y, float)
    if y.size != n or not np.all(np.isfinite(y)):  # degenerate polynomial: a harmless factorisation
        y = np.ones(n)
    return np.maximum(y, 0.0)
