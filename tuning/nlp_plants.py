"""The tubes a design is tuned for, as numeric coefficients, and the outcome of one IPOPT run.

Part of the tuning NLP; :mod:`tuning.nlp` describes the whole problem.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pmbc import model
from pmbc.model.plant import g_dq_peak
from pmbc.model.poly import stack

__all__ = ["PlantSet", "SolveOutcome"]


@dataclass(frozen=True, eq=False)
class PlantSet:
    """The tube (or scenario tubes) a design is tuned for, as numeric coefficients.

    Attributes
    ----------
    tubes : model.Tube
        One tube or a batch (scenario set), the plants the loop acts on.
    nominal : model.PhysicalParams
        The designer's model from which the controller is built (scalar).
    D, Nv, Nd : ndarray (n, deg + 1)
        Common denominator, sensor-voltage and displacement numerators per tube
        (:func:`model.tube_tf`).
    open_peak : ndarray (n,)
        ``max |G_dq|`` per tube (closed form, :func:`model.plant.g_dq_peak`).
    w0 : float
        Frequency scale (rad/s): the nominal model's bending resonance.
    """

    tubes: model.Tube
    nominal: model.PhysicalParams
    D: np.ndarray
    Nv: np.ndarray
    Nd: np.ndarray
    open_peak: np.ndarray
    w0: float
    features: np.ndarray = field(repr=False)

    @classmethod
    def build(cls, tubes: model.Tube, nominal: model.PhysicalParams) -> PlantSet:
        """The coefficients, open-loop peaks and features of ``tubes``.

        Parameters
        ----------
        tubes : model.Tube
            One tube or a batch.
        nominal : model.PhysicalParams
            The designer's model (scalar parameters).

        Returns
        -------
        PlantSet

        Raises
        ------
        ValueError
            On wrong types, a batched ``nominal`` or a tube with an undamped resonance.
        """
        if not isinstance(tubes, model.Tube):
            raise ValueError(f"tubes must be a model.Tube (single or batched), got {type(tubes).__name__}")
        if not isinstance(nominal, model.PhysicalParams):
            raise ValueError(f"nominal must be model.PhysicalParams, got {type(nominal).__name__}")
        if any(np.ndim(getattr(nominal, f)) for f in ("k", "k0", "m", "r")):
            raise ValueError("nominal must be a single tube model (scalar parameters), not a batch")
        n = tubes.batch_size or 1
        tf = model.tube_tf(tubes)
        D, Nv, Nd = (np.atleast_2d(stack(p, n)) for p in (tf.den, tf.num_v, tf.num_d))
        # the model core's closed form, the same figure LoopMetrics.damping_db divides by
        peak = np.broadcast_to(np.asarray(g_dq_peak(tubes)[0], float), (n,)).copy()
        if not np.all(np.isfinite(peak)):
            raise ValueError("a tube of the set has an undamped resonance (infinite open-loop peak)")
        w0 = float(np.sqrt(nominal.k / nominal.m))
        p = tubes.params
        cols = [p.k, p.k0, p.m, p.r, tubes.displacement_gain]
        if tubes.piston_pole is not None:
            cols.append(tubes.piston_pole)
        features = np.log(np.stack([np.broadcast_to(np.asarray(c, float), (n,)) for c in cols], axis=1))
        return cls(tubes, nominal, D, Nv, Nd, peak, w0, features)

    @property
    def n(self) -> int:
        """Number of tubes in the set."""
        return self.D.shape[0]

    @property
    def sizes(self) -> tuple[int, int, int]:
        """Coefficient counts of ``(D, Nv, Nd)``: the tube structure the NLP is built for."""
        return self.D.shape[1], self.Nv.shape[1], self.Nd.shape[1]

    def spread_order(self) -> np.ndarray:
        """Tube indices in farthest-point order: the most central first, then ever farther ones.

        For a box of scenarios this lists the centre and then the vertices,
        the usual worst cases, before the interior points.
        """
        # whitened (Mahalanobis) coordinates: one gain factor moves five log-parameters
        # together and must not outweigh the resonance or the piston pole
        F = self.features - self.features.mean(axis=0)
        if F.shape[0] > 1:
            _, sv, Vt = np.linalg.svd(F, full_matrices=False)
            keep = sv > 1e-9 * max(sv[0], 1e-300)
            F = F @ Vt[keep].T / sv[keep] * np.sqrt(F.shape[0])
        order = [int(np.argmin(np.sum(F * F, axis=1)))]
        dist = np.sum((F - F[order[0]]) ** 2, axis=1)
        for _ in range(self.n - 1):
            j = int(np.argmax(dist))
            order.append(j)
            dist = np.minimum(dist, np.sum((F - F[j]) ** 2, axis=1))
            dist[order] = -1.0
        return np.array(order)


@dataclass(frozen=True)
class SolveOutcome:
    """One IPOPT run: final point, status and cost (``evaluations``: constraint-function calls)."""

    x: np.ndarray
    status: str
    success: bool
    iterations: int
    seconds: float
    objective: float
    evaluations: int = 0

    @property
    def u(self) -> np.ndarray:
        """The knobs ``(ln g, ln r_c/r, ln alpha)`` of the final point."""
        return self.x[:3]

    @property
    def t(self) -> float:
        """The epigraph variable (``damping_db``) or ``phi`` (``damping_ratio``) at the final point."""
        return float(self.x[3])
