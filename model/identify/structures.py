"""The two model structures, eq. (4) and the corrected eq. (3): response and analytic Jacobian."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from ..plant import g_vq_empirical, g_vq_full

EMPIRICAL_NAMES = ("K", "a1", "a2", "d")
FULL_NAMES = EMPIRICAL_NAMES + ("piston_pole",)


def _physical(K, a2, a1, d):
    """Table 2 from Table 1 without validation (the solver may try any value)."""
    k = K / a2
    m = k / a2
    return k, k - d, m, m * a1


def eq4_response(theta: Sequence[float], w: np.ndarray) -> np.ndarray:
    """Eq. (4) at ``s = j w``: ``K / (a2 - w^2 + j a1 w) - d``; ``theta = (K, a1, a2, d)``.

    Evaluated through the model core's formula (:func:`model.plant.g_vq_empirical`).
    """
    K, a1, a2, d = theta[:4]
    return g_vq_empirical(*_physical(K, a2, a1, d)).at_jw(np.asarray(w, float))


def eq3_response(theta: Sequence[float], w: np.ndarray) -> np.ndarray:
    """Corrected eq. (3): eq. (4) ``- k0 alpha/(j w + alpha)``, ``k0 = K/a2 - d``.

    ``theta = (K, a1, a2, d, alpha)``; the model core's :func:`model.plant.g_vq_full`.
    """
    K, a1, a2, d, alpha = theta
    return g_vq_full(*_physical(K, a2, a1, d), alpha).at_jw(np.asarray(w, float))


def _eq4_jac(theta: np.ndarray, w: np.ndarray) -> np.ndarray:
    K, a1, a2, d = theta[:4]
    D = a2 - w * w + 1j * a1 * w
    return np.stack([1 / D, -K * 1j * w / D**2, -K / D**2, -np.ones_like(D)], axis=1)


def _eq3_jac(theta: np.ndarray, w: np.ndarray) -> np.ndarray:
    K, a1, a2, d, alpha = theta
    p = alpha / (1j * w + alpha)
    J4 = _eq4_jac(theta, w)
    return np.stack([
        J4[:, 0] - p / a2,
        J4[:, 1],
        J4[:, 2] + K / a2**2 * p,
        J4[:, 3] + p,
        -(K / a2 - d) * 1j * w / (1j * w + alpha) ** 2,
    ], axis=1)


@dataclass(frozen=True)
class _Structure:
    label: str            # "eq4" / "eq3"
    names: tuple
    response: Any
    jac: Any
    log_params: tuple     # indices fitted as log(theta) (positive parameters)


_EQ4 = _Structure("eq4", EMPIRICAL_NAMES, eq4_response, _eq4_jac, (0, 1, 2))
_EQ3 = _Structure("eq3", FULL_NAMES, eq3_response, _eq3_jac, (0, 1, 2, 4))
