"""The certificate of one design (``certificate.json``) and the small margin summary for tables."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

from pmbc import model
from pmbc.model import json_safe

from ..uncertainty import Uncertainty
from .box import CertificationBox
from .margin import StabilityMargin, _box_of, stability_margin
from .worst import WorstCaseBound, worst_case_margins


# --------------------------------------------------------------------------
# the certificate
# --------------------------------------------------------------------------

METHOD = ("zero exclusion (s = 0 and s = jw) over multilinear vertex hulls of the closed-loop characteristic "
          "polynomial, branch and bound over parameter boxes x frequency intervals with second-order Taylor "
          "allowances and a Fujiwara root bound; upper bounds verified by closed-loop poles "
          "(pmbc.robustness.certify)")


@dataclass(frozen=True)
class Certificate:
    """Guaranteed robustness of one design over one uncertainty box (``certificate.json``).

    Attributes
    ----------
    design : str
        The design's name (data, e.g. ``"paper"``).
    design_params : dict
        Its knobs (:meth:`model.Design.to_dict`), or None for a bare controller.
    box : CertificationBox
    stability_margin : StabilityMargin
    worst_case : dict of WorstCaseBound
        ``modulus_margin`` and ``damping_db`` over the unscaled box (empty
        for a tracking design).
    seconds : float
    sign : int
        The (inner) loop's feedback sign, ``q = r + sign K v2``: part of
        what was certified, so the document carries it with the knobs.
    plant : dict or None
        The nominal tube the box is about (:meth:`model.Tube.to_dict`): the
        same knobs and box on another tube are another loop, so a reader
        (the study's report) can tell which tube was certified.
    """

    design: str
    design_params: dict | None
    box: CertificationBox
    stability_margin: StabilityMargin
    worst_case: dict = field(default_factory=dict)
    seconds: float = 0.0
    sign: int = 1
    plant: dict | None = None

    def to_dict(self) -> dict:
        """The contract of issue 14 (``design`` carries the name and the knobs)."""
        nominal = self.box.nominal()
        return json_safe({
            "design": {"name": self.design, **(self.design_params or {}), "sign": self.sign},
            "plant": self.plant,
            "box": self.box.scaled(1.0),
            "nominal": nominal,
            "stability_margin": self.stability_margin.to_dict(),
            "worst_case": {k: v.to_dict() for k, v in self.worst_case.items()},
            "method": METHOD,
            "seconds": self.seconds,
        })


def certify(design, uncertainty: Uncertainty | CertificationBox = None, *, name: str = "design",
            tube: model.Tube = model.PAPER_TUBE, sign: int | None = None, tol: float = 0.01,
            max_seconds: float = 120.0, seed: int = 0) -> Certificate:
    """Stability margin and worst-case margins of one design: the whole certificate.

    Parameters
    ----------
    design : model.Design, model.TrackingDesign or model.Rational
        A tracking design is certified with both loops closed; its
        certificate has no worst-case margins (``worst_case`` is empty: the
        modulus margin and damping bounds are figures of the single damping loop).
    uncertainty : Uncertainty or CertificationBox
        Default: :data:`~robustness.uncertainty.DEFAULT_UNCERTAINTY`.
    name : str
        The design's name in the certificate.
    tube, sign, tol, max_seconds, seed : see :func:`stability_margin`.

    Returns
    -------
    Certificate
    """
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"name must be a non-empty string, got {name!r}")
    t0 = time.perf_counter()
    box = _box_of(Uncertainty() if uncertainty is None else uncertainty, tube)
    stab = stability_margin(design, box, tube=tube, sign=sign, tol=tol, max_seconds=max_seconds, seed=seed)
    if isinstance(design, model.TrackingDesign):
        wc = {}  # the worst-case figures are those of the single damping loop (worst.TWO_LOOP_WORST_CASE)
    elif stab.status == "nominal_unstable":
        at = stab.destabilising
        wc = {"modulus_margin": WorstCaseBound("modulus_margin", 0.0, 0.0, at, "unstable_in_box", 0),
              "damping_db": WorstCaseBound("damping_db", -math.inf, -math.inf, at, "unstable_in_box", 0)}
    elif stab.lower < 1.0 and (stab.upper is None or stab.upper > 1.0):
        # the budget ran out before the box was decided: only the trivial bounds hold
        wc = {"modulus_margin": WorstCaseBound("modulus_margin", 0.0, math.nan, None, "undecided", 0),
              "damping_db": WorstCaseBound("damping_db", -math.inf, math.nan, None, "undecided", 0)}
    else:
        wc = worst_case_margins(design, box, tube=tube, sign=sign, tol=tol, stability=stab,
                                max_seconds=max_seconds, seed=seed)
    params = design.to_dict() if isinstance(design, (model.Design, model.TrackingDesign)) else None
    loop_sign = design.sign if isinstance(design, model.TrackingDesign) else (1 if sign is None else int(sign))
    return Certificate(name, params, box, stab, wc, time.perf_counter() - t0, loop_sign, tube.to_dict())


def margin_summary(design, uncertainty: Uncertainty, *, tube: model.Tube = model.PAPER_TUBE,
                   sign: int | None = None, tol: float = 0.01, extent: float = 2.0) -> dict:
    """The certified stability margin as a small JSON-safe dict, for tables beside P(unstable).

    Parameters
    ----------
    design : model.Design, model.TrackingDesign or model.Rational
        The PMBC design (or a bare controller), or a two-loop tracking
        design (both loops closed).
    uncertainty : Uncertainty or CertificationBox
        The box the margin scales.
    tube : model.Tube
        The nominal tube.
    sign : int, optional
        Feedback sign of the loop (+1 or -1; default +1, a tracking design's own).
    tol : float
        Requested relative gap between the bounds.
    extent : float
        Largest scaling searched (default 2: "stable over twice the box" is
        all a table needs, and proving it is fast); the status is then
        ``certified_to_extent``.

    Returns
    -------
    dict
        ``{"lower", "upper", "status", "gap", "destabilising"}``: every tube
        in the box scaled by less than ``lower`` is stable; ``upper`` is the
        scaling of a tube verified unstable by its closed-loop poles (None if
        none up to the extent); the unscaled box is certified when ``lower > 1``.
    """
    m = stability_margin(design, uncertainty, tube=tube, sign=sign, tol=tol, extent=extent)
    return json_safe({"lower": m.lower, "upper": m.upper, "status": m.status, "gap": m.gap,
                      "destabilising": m.destabilising})
