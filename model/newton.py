"""Safeguarded Newton to a maximum inside a bracket, vectorised over rows (numpy references of the kernels).

Shared by the band peak of :mod:`model.damping` and the peak gains of
:mod:`model.margins.peaks`, whose compiled twins live in
:mod:`model.kernels_loop`.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

__all__ = ["bracketed_newton_max"]


def bracketed_newton_max(logderiv: Callable, x: np.ndarray, a: np.ndarray, b: np.ndarray, active: np.ndarray,
                         f_ref, steps: int, tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Newton on ``h = d ln F / dx = 0`` kept inside brackets ``[a, b]`` on which ``h`` falls through zero.

    Each point shrinks its bracket by the sign of ``h``; where a Newton step
    would leave the bracket, or ``ln F`` is not concave there, the step is a
    bisection, so the iteration can only end at a maximum inside the bracket.

    Parameters
    ----------
    logderiv : callable
        ``logderiv(x) -> (F, h, h')``: the function and the first two
        derivatives of its logarithm, elementwise.
    x, a, b : ndarray
        Starts and brackets (same shape).
    active : ndarray of bool
        Brackets to iterate (those where ``h(a) > 0 > h(b)``).
    f_ref : float or ndarray
        A value the result must reach besides the start's (``-inf``: the start's alone).
    steps : int
        Most Newton steps.
    tol : float
        Success: a step below ``tol`` relative to ``x``.

    Returns
    -------
    x, F, ok : ndarray
        The last point, its ``F``, and the success mask (converged, finite,
        and at least ``f_ref`` and the start's value).
    """
    a, b = np.array(a, dtype=float), np.array(b, dtype=float)
    active = np.array(active, dtype=bool)
    F, h, hp = logderiv(x)
    f_ref = np.maximum(f_ref, F)
    ok = np.zeros(np.shape(x), bool)
    for _ in range(steps):
        if not active.any():
            break
        a = np.where(active & (h > 0), x, a)
        b = np.where(active & (h < 0), x, b)
        x_new = x - h / hp
        x_new = np.where((hp < 0) & (x_new > a) & (x_new < b), x_new, 0.5 * (a + b))
        step = x_new - x
        x = np.where(active, x_new, x)
        F_new, h_new, hp_new = logderiv(x)
        F, h, hp = np.where(active, F_new, F), np.where(active, h_new, h), np.where(active, hp_new, hp)
        done = active & (np.abs(step) <= tol * x)
        ok |= done
        active &= ~done
    ok &= np.isfinite(F) & (F >= f_ref)
    return x, F, ok
