"""Identification of the tube from a measured frequency response (paper section 4).

The paper fits the empirical model of eq. (4),

    G_vq(s) = K / (s^2 + a1 s + a2) - d,

to a swept-sine FRF measured from 10 Hz to 2.5 kHz (Table 1), and derives the
physical parameters of Table 2 from it. This module does the same for any
measured FRF and says how well the data determine each number:

1. :class:`FRFData` holds a validated measurement (frequencies in Hz, the
   complex response ``v2/q``).
2. A linear start: eq. (4) multiplied through by its denominator is linear in
   the coefficients (Levy 1959); Sanathanan-Koerner (1963) iterations divide
   each equation by the previous denominator so that the linearised error
   tends to the true output error. The gain ``K`` and feedthrough ``d`` are
   then re-solved exactly (they enter eq. (4) linearly for fixed ``a1, a2``).
3. Nonlinear weighted least squares on the complex output error
   (``scipy.optimize.least_squares``, analytic Jacobian) in scaled
   parameters: ``log K, log a1, log a2`` (positive, and a unit step means the
   same relative change for each) and ``d / d_scale``. The default relative
   weights ``1/|G|`` are taken from the fitted model and iterated to a fixed
   point, so they neither follow the noise nor depend on the start. Robust
   losses (``soft_l1``, ``huber``, ...) bound the pull of outliers.
4. Standard errors and correlation from the Jacobian at the optimum,
   ``cov = s^2 (J^T J)^-1`` with ``s^2`` the residual variance (Huber's
   M-estimator form for robust losses); the fit residual, relative RMS and
   per decade; warnings where the data are usable but weak (resonance at or
   outside the band edge, few points near it, poor or systematic misfit,
   outliers, undetermined parameters, a sign or phase-convention slip).

:func:`fit_full` fits the corrected eq. (3), which adds the piston-mode term
``-k0 alpha / (s + alpha)`` (``k0 = K/a2 - d``). Its pole ``alpha`` only shows
below a few times ``alpha`` rad/s; the result says when the data do not reach
that low (the paper's data did not: section 5 picks ``alpha = 10`` by hand).

One place for the user: everything is importable from ``pmbc.model.identify``
(and the fit also as ``pmbc.model.fit_empirical`` / ``pmbc.model.fit_full``)::

    from pmbc.model.identify import FRFData, fit_empirical
    data = FRFData.from_control(control.frd(G, w))   # or FRFData.from_re_im / from_mag_phase
    result = fit_empirical(data)                        # also accepts the control.frd directly
    tube = result.tube()

Reading an analyser's CSV export is I/O and lives with the other readers in
:func:`pmbc.reports.frf_io.read_frf` (``model`` imports nothing of ours, so it
cannot forward to it); that function returns an :class:`FRFData`.

Layout of the subpackage: :mod:`.data` (the measurement), :mod:`.synthetic`
(simulated measurements), :mod:`.structures` (eq. 4 / eq. 3 and their
Jacobians), :mod:`.start` (linear and peak-picking starts), :mod:`.nls` (the
scaled least squares and the covariance), :mod:`.result`, :mod:`.diagnostics`
(the warnings) and :mod:`.fit` (the two fits).
"""

from .data import FRFData, FRFDataError
from .fit import LOSSES, fit_empirical, fit_full, tube_from_frd
from .result import DecadeResidual, IdentificationResult
from .start import linear_start, peak_start
from .structures import EMPIRICAL_NAMES, FULL_NAMES, eq3_response, eq4_response
from .synthetic import PAPER_BAND_HZ, frequency_grid, synthetic_frf

__all__ = [
    "FRFData",
    "FRFDataError",
    "DecadeResidual",
    "IdentificationResult",
    "PAPER_BAND_HZ",
    "LOSSES",
    "EMPIRICAL_NAMES",
    "FULL_NAMES",
    "frequency_grid",
    "synthetic_frf",
    "peak_start",
    "linear_start",
    "fit_empirical",
    "fit_full",
    "tube_from_frd",
    "eq4_response",
    "eq3_response",
]
