"""pmbc.model -- physics and signals of the charge-driven piezo tube (no I/O, no solver).

The paper: "Physical-Model-Based Control of a Piezoelectric Tube Scanner".
Start with :data:`PAPER_TUBE` (Table 1, eq. 4), :data:`PAPER_DESIGN`
(g = 1.6, r_c = 40 r, alpha = 10, c_t = 10 nF) and :class:`ClosedLoop`::

    from pmbc import model
    K = model.controller(model.PAPER_DESIGN, model.PAPER_PHYSICAL)      # eq. (10)
    loop = model.ClosedLoop(model.PAPER_TUBE, K, sign=+1)
    loop.stable, loop.metrics().damping_db
"""

from ._checks import ConfigError, check_keys, json_safe
from ._lazy import lazy_names
from .controller import PAPER_DESIGN, Design, augment, controller, controller_chain, shunt, shunt_as_printed
from .loop import OUTPUTS, STABILITY_TOL, ClosedLoop, LoopMetrics
from .feedforward import Feedforward, ShapeFigures, evaluate_feedforward, shape_figures
from .margins import AllMargins, Margins, margins, peak_gain, peak_gains
from .params import PAPER_EMPIRICAL, PAPER_PHYSICAL, PAPER_TUBE, EmpiricalFit, PhysicalParams, Tube
from .plant import TubeTF, bending_impedance, g_dq, g_vi, g_vq_empirical, g_vq_full, as_tube, tube_from_tf, tube_tf
from .poly import Rational, as_rational, routh_column, to_tf
from .twoloop import OuterLoop, TrackingDesign, TwoLoop, TwoLoopMetrics, tracking_samples
from .scan import (
    PAPER_SCAN,
    Scan,
    Tracking,
    harmonic_response,
    raw_reference,
    shaped_reference,
    simulate,
    tracking_metrics,
    triangle_harmonics,
    waveforms,
)

__all__ = [
    "ConfigError", "check_keys", "json_safe",
    "Design", "PAPER_DESIGN", "augment", "controller", "controller_chain", "shunt", "shunt_as_printed",
    "identify", "FRFData", "IdentificationResult", "fit_empirical", "fit_full", "tube_from_frd",
    "ClosedLoop", "LoopMetrics", "OUTPUTS", "STABILITY_TOL",
    "Feedforward", "ShapeFigures", "evaluate_feedforward", "shape_figures",
    "Margins", "peak_gain", "peak_gains", "AllMargins", "margins",
    "EmpiricalFit", "PhysicalParams", "Tube", "PAPER_EMPIRICAL", "PAPER_PHYSICAL", "PAPER_TUBE",
    "TubeTF", "bending_impedance", "g_dq", "g_vi", "g_vq_empirical", "g_vq_full", "as_tube", "tube_from_tf", "tube_tf",
    "Rational", "as_rational", "routh_column", "to_tf",
    "Scan", "PAPER_SCAN", "Tracking", "harmonic_response", "raw_reference", "shaped_reference",
    "simulate", "tracking_metrics", "triangle_harmonics", "waveforms",
    "OuterLoop", "TrackingDesign", "TwoLoop", "TwoLoopMetrics", "tracking_samples",
]

# the identification (scipy.optimize) loads on first use: a sweep worker never needs it
__getattr__, __dir__ = lazy_names(globals(), {
    name: ".identify" for name in ("identify", "FRFData", "IdentificationResult", "fit_empirical", "fit_full",
                                   "tube_from_frd")})
