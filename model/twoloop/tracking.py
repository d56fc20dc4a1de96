"""Tracking designs and their batched tracking samples over many tubes."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from .._checks import check_choice, json_safe
from ..controller import Design, controller
from ..loop import ClosedLoop
from ..params import Tube
from ..scan import Scan, Tracking, harmonic_response, tracking_metrics, triangle_harmonics
from .closed import TwoLoop
from .structure import OuterLoop


@dataclass(frozen=True)
class TrackingDesign:
    """A two-loop tracking design: inner PMBC knobs, outer controller, sign and feedforward.

    The feedforward is always ``"nominal_inverse"``: ``F_k = 1/T_inner,nom(j w_k)``
    at the scan harmonics, built on the designer's nominal tube.
    """

    inner: Design
    outer: OuterLoop
    sign: int = 1
    feedforward: str = "nominal_inverse"

    def __post_init__(self):
        if not isinstance(self.inner, Design):
            raise ValueError(f"inner must be a model.Design, got {type(self.inner).__name__}")
        if not isinstance(self.outer, OuterLoop):
            raise ValueError(f"outer must be an OuterLoop, got {type(self.outer).__name__}")
        if isinstance(self.sign, (bool, np.bool_)):
            raise ValueError(f"sign must be +1 or -1, got the boolean {self.sign!r}")
        object.__setattr__(self, "sign", int(check_choice("sign", self.sign, (1, -1))))
        check_choice("feedforward", self.feedforward, ("nominal_inverse",))

    def loop(self, nominal: Tube, tubes: Tube) -> TwoLoop:
        """The structure acting on ``tubes`` with ``K`` built from ``nominal``."""
        return TwoLoop(tubes, controller(self.inner, nominal.params), self.outer, self.sign)

    def feedforward_harmonics(self, nominal: Tube, scan: Scan) -> np.ndarray:
        """``F_k = 1/T_inner,nom(j w_k)`` (complex, ``(n_h,)``)."""
        T_nom = ClosedLoop(nominal, controller(self.inner, nominal.params), self.sign).transfer("d")
        return 1.0 / harmonic_response(T_nom, scan)

    def to_dict(self) -> dict:
        """JSON-safe dict: ``structure: "tracking"``, the inner knobs, ``sign``, ``outer``, ``feedforward``."""
        return json_safe({"structure": "tracking", **self.inner.to_dict(), "sign": self.sign,
                          "outer": self.outer.to_dict(), "feedforward": self.feedforward})


def tracking_samples(design: TrackingDesign, nominal: Tube, tubes: Tube, scan: Scan,
                     margins: bool = True) -> dict[str, np.ndarray]:
    """Per-sample figures of the two-loop method on a batch of tubes (one numpy pass).

    The feedforward is the nominal inverse ``F_k = 1/T_inner,nom(j w_k)``
    built on ``nominal``; the tracking error of each tube is its exact
    periodic steady state (Parseval, :func:`model.tracking_metrics`).

    Parameters
    ----------
    design : TrackingDesign
        Inner PMBC knobs, outer controller and sign.
    nominal : Tube
        The designer's model (one tube): the inner controller's physical
        parameters and the feedforward come from it.
    tubes : Tube
        The actual tubes, a batch of ``n`` (or one).
    scan : Scan
        The triangular scan the tracking figures are computed for.
    margins : bool
        Also compute the inner/outer loop margins and the multi-loop disk
        margin (:meth:`TwoLoop.metrics`).

    Returns
    -------
    dict of ndarray (n,)
        ``stable`` and ``max_real_pole`` (rad/s, from the closed-loop poles),
        the :class:`model.Tracking` fields (NaN where unstable), and with
        ``margins`` also ``damping_db`` (inner loop), ``inner_<field>`` and
        ``outer_<field>`` of :class:`model.Margins` and ``disk_margin_multiloop``.

    Raises
    ------
    ValueError
        ``design`` is not a TrackingDesign or ``nominal`` is a batch.
    """
    if not isinstance(design, TrackingDesign):
        raise ValueError(f"design must be a TrackingDesign, got {type(design).__name__}")
    if not isinstance(nominal, Tube) or nominal.batch_size is not None:
        raise ValueError("nominal must be a single model.Tube (the designer's model)")
    loop = design.loop(nominal, tubes)
    F = design.feedforward_harmonics(nominal, scan)
    H_d, H_q = loop.reference_response(F[None, :], scan)
    stable = np.atleast_1d(loop._stable_rows())
    tr = tracking_metrics(triangle_harmonics(scan), H_d, H_q, scan, valid=stable)
    out = {"stable": stable, "max_real_pole": np.max(loop._poles_rows().real, axis=1)}
    out.update({f.name: np.atleast_1d(getattr(tr, f.name)) for f in fields(Tracking)})
    if margins:
        m = loop.metrics()
        out["damping_db"] = np.atleast_1d(m.damping_db)
        for name in ("inner", "outer"):
            mm = getattr(m, name)
            for f in fields(mm):
                out[f"{name}_{f.name}"] = np.atleast_1d(getattr(mm, f.name))
        out["disk_margin_multiloop"] = np.atleast_1d(m.disk_margin_multiloop)
    return out

