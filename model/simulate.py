"""Time-domain simulation of a rational transfer function (ZOH/FOH), for transients from rest.

The periodic steady state of a scan is exact in the frequency domain
(:mod:`pmbc.model.scan`); the start-up transient, the slow poles settling,
needs a simulation in time. ``H`` is realised in controllable canonical form
in normalised time ``tau = w_ref t`` (well-conditioned for the 5 kHz bending
mode and the 10 rad/s augmentation pole alike) and discretised exactly with a
zero- or first-order hold (:func:`scipy.linalg.expm` of the augmented matrix).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ._checks import check_choice, check_real
from .poly import Rational, stack

__all__ = ["simulate"]




def _realise(H: Rational, w_ref: np.ndarray):
    """Controllable canonical realisation of ``H(w_ref z)`` in normalised time."""
    num = np.atleast_2d(stack(H.num))
    den = np.atleast_2d(stack(H.den))
    n = max(num.shape[0], den.shape[0], w_ref.size)
    num = np.broadcast_to(num, (n, num.shape[1]))
    den = np.broadcast_to(den, (n, den.shape[1]))
    d = den.shape[1] - 1
    if num.shape[1] > den.shape[1]:
        raise ValueError("simulate needs a proper transfer function (numerator degree <= denominator degree)")
    if d < 1:
        raise ValueError("simulate needs a dynamic transfer function (denominator degree >= 1)")
    pw_d = w_ref[:, None] ** np.arange(d, -1, -1)[None, :]
    den_z = den * pw_d
    num_z = np.zeros((n, d + 1))
    num_z[:, d + 1 - num.shape[1]:] = num
    num_z = num_z * pw_d
    lead = den_z[:, :1]
    if np.any(lead == 0):
        raise ValueError("simulate: the denominator's leading coefficient vanishes")
    den_z = den_z / lead
    num_z = num_z / lead
    Dff = num_z[:, 0]
    b = num_z[:, 1:] - Dff[:, None] * den_z[:, 1:]  # strictly proper remainder
    A = np.zeros((n, d, d))
    A[:, 0, :] = -den_z[:, 1:]
    if d > 1:
        i = np.arange(d - 1)
        A[:, i + 1, i] = 1.0
    B = np.zeros((n, d))
    B[:, 0] = 1.0
    C = b
    return A, B, C, Dff


def _recursion_numpy(Phi, G0, G1, C, Dff, U) -> np.ndarray:
    """The reference of :func:`model.kernels.lti_run`: the time recursion, one numpy step per sample."""
    n, m = U.shape
    y = np.empty((n, m))
    x = np.zeros(G0.shape)
    for k in range(m):
        y[:, k] = np.einsum("ij,ij->i", C, x) + Dff * U[:, k]
        nxt = U[:, k + 1] if k + 1 < m else U[:, k]
        x = np.einsum("nij,nj->ni", Phi, x) + G0 * U[:, k:k + 1] + G1 * nxt[:, None]
    return y


def _check_input(u: Any, n: int) -> np.ndarray:
    """``u`` as a float array ``(m,)`` or ``(1 or n, m)`` of finite samples, else a ``ValueError`` saying what is wrong."""
    try:
        u = np.asarray(u, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"u must be real input samples (an array of numbers), got {type(u).__name__}") from None
    if u.ndim not in (1, 2) or u.shape[-1] < 1:
        raise ValueError(f"u must hold at least one sample, as (m,) or one row per plant (n, m); got shape {u.shape}")
    if u.ndim == 2 and u.shape[0] not in (1, n):
        raise ValueError(f"u has {u.shape[0]} rows but H has {n} plants; give one row per plant or one input for all")
    bad = np.flatnonzero(~np.isfinite(u.reshape(-1)))
    if bad.size:
        raise ValueError(f"u has {bad.size} non-finite samples (the first at flat index {bad[0]}); "
                         "the response from rest needs finite input")
    return u


def simulate(H: Rational, u: np.ndarray, dt: float, *, w_ref: Any = None, hold: str = "zoh") -> np.ndarray:
    """Time response from rest of ``H`` (batched over plants) to sampled input ``u``.

    State-space realisation, exact discretisation by the matrix exponential
    with a zero-order (``"zoh"``) or first-order (``"foh"``, exact for
    piecewise-linear input) hold, then the recursion over time steps: one
    compiled loop (:func:`model.kernels.lti_run`), or with the kernels off
    its numpy reference, one step per sample vectorised over plants.

    Parameters
    ----------
    H : Rational
        Proper transfer function, coefficients scalars or ``(n,)`` arrays.
    u : ndarray (m,) or (n, m)
        Input samples at ``t = 0, dt, 2 dt, ...``.
    dt : float
        Sample time in s, > 0.
    w_ref : float or array, optional
        Frequency scale (rad/s) for conditioning; defaults to the
        denominator's root-mean magnitude.
    hold : {"zoh", "foh"}

    Returns
    -------
    ndarray (n, m) or (m,)
    """
    dt = check_real("dt", dt, lo=0.0)
    check_choice("hold", hold, ("zoh", "foh"))
    den = np.atleast_2d(stack(H.den))
    if w_ref is None:
        d = den.shape[1] - 1
        w_ref = np.abs(den[:, -1] / den[:, 0]) ** (1.0 / max(d, 1))
        w_ref = np.where(w_ref > 0, w_ref, 1.0)
    w_ref = np.atleast_1d(np.asarray(w_ref, float))
    # here, not at import: `import pmbc` does not load scipy.linalg (0.2 s on a loaded 2-core machine) for
    # the simulation it may never run; numba loads it anyway with the first compiled kernel
    import scipy.linalg

    A, B, C, Dff = _realise(H, w_ref)
    n, d = B.shape
    w_ref = np.broadcast_to(w_ref, (n,))
    u = _check_input(u, n)
    batched_u = u.ndim == 2
    U = np.broadcast_to(np.atleast_2d(u), (n, u.shape[-1]))
    h = (dt * w_ref)[:, None, None]
    if hold == "zoh":
        M = np.zeros((n, d + 1, d + 1))
        M[:, :d, :d] = A
        M[:, :d, d] = B
        E = scipy.linalg.expm(M * h)
        Phi, G0, G1 = E[:, :d, :d], E[:, :d, d], np.zeros((n, d))
    else:
        M = np.zeros((n, d + 2, d + 2))
        M[:, :d, :d] = A
        M[:, :d, d] = B
        M[:, d, d + 1] = 1.0
        E = scipy.linalg.expm(M * h)
        Phi, F1, F2 = E[:, :d, :d], E[:, :d, d], E[:, :d, d + 1] / h[:, :, 0]
        G0, G1 = F1 - F2, F2
    from . import kernels  # here, not at import: numba loads with the first compiled kernel

    if kernels.ENABLED:
        y = kernels.lti_run(Phi, G0, G1, C, Dff, U)
    else:
        y = _recursion_numpy(Phi, G0, G1, C, Dff, U)
    batched = batched_u or max(np.ndim(np.asarray(c)) for c in list(H.num) + list(H.den)) == 1
    return y if batched else y[0]
