"""Harmonic feedforward signals: a scan input given by its odd-harmonic coefficients.

A feedforward signal on a :class:`~model.scan.Scan` is the list ``c_k`` of
complex amplitudes on the scan's odd harmonics ``w_k = k w0``, in the
sine-series convention of :mod:`model.scan`:

    q(t) = sum_k Im(c_k exp(j w_k t)).

Applied to any LTI system ``H`` (the open-loop tube ``G_dq``, or a closed
loop's reference-to-tip ``T_d``), its periodic steady state is the signal of
coefficients ``c_k H(j w_k)``: exact, one harmonic at a time. Eq. (5) of the
paper is one way of making such a signal (:meth:`Feedforward.inverse`, the
nominal inverse ``a_k / H_nom(j w_k)``); :mod:`pmbc.tuning.shaping` makes
another (robust shaping over a family of tubes).

Figures of a scan output (one definition each, DESIGN.md): the *static gain*
``g* = <y, f_d> / <f_d, f_d>`` over one period, the *gain error* ``g* - 1``
and the *shape error* ``y / g* - f_d``, all relative to the scan amplitude.
With ``<u, v>`` the period mean of ``u(t) v(t)`` and the sine series, the
period mean of ``Im(y e^{jwt}) Im(a e^{jwt})`` is ``Re(y conj(a)) / 2``, so
that for the (real) triangle coefficients ``a_k``::

    g* = sum_k a_k Re(y_k) / sum_k a_k^2,
    rms shape error = sqrt(sum_k |y_k / g* - a_k|^2 / 2) / A     (Parseval).

No solver here: this module only represents and evaluates signals.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from ._checks import json_safe
from .poly import Rational
from .scan import Scan, Tracking, harmonic_response, raw_reference, shaped_reference, tracking_metrics, \
    triangle_harmonics

__all__ = ["Feedforward", "ShapeFigures", "shape_figures", "evaluate_feedforward"]


def _responses(H: Any, scan: Scan) -> np.ndarray:
    """Harmonic responses from a Rational or an array already at the harmonics."""
    if isinstance(H, Rational):
        return np.asarray(harmonic_response(H, scan), dtype=complex)
    Hk = np.asarray(H, dtype=complex)
    n_h = scan.orders.size
    if Hk.ndim not in (1, 2) or Hk.shape[-1] != n_h:
        raise ValueError(f"harmonic responses must have shape ({n_h},) or (n, {n_h}) for this scan "
                         f"(one entry per odd harmonic up to {scan.max_harmonic}), got {Hk.shape}")
    return Hk


@dataclass(frozen=True, eq=False)
class Feedforward:
    """A periodic input given by its complex amplitudes on the scan's odd harmonics.

    Parameters
    ----------
    scan : Scan
        The scan whose odd harmonics ``1, 3, ..., max_harmonic`` carry the signal.
    coefficients : array_like of complex, shape (n_h,)
        ``c_k`` with ``q(t) = sum_k Im(c_k exp(j k w0 t))``; finite. Stored as
        a read-only complex array.
    label : str
        What made the signal (``"eq5"``, ``"robust"``, ...); data, never a path.
    """

    scan: Scan
    coefficients: Any
    label: str = ""

    def __post_init__(self):
        if not isinstance(self.scan, Scan):
            raise ValueError(f"scan must be a model.Scan, got {type(self.scan).__name__}")
        c = np.array(self.coefficients, dtype=complex)
        n_h = self.scan.orders.size
        if c.shape != (n_h,):
            raise ValueError(f"coefficients must have shape ({n_h},) (one per odd harmonic up to "
                             f"{self.scan.max_harmonic}), got {c.shape}")
        if not np.all(np.isfinite(c)):
            i = int(np.flatnonzero(~np.isfinite(c))[0])
            raise ValueError(f"coefficients[{i}] = {c[i]!r} is not allowed; every coefficient must be finite")
        if not isinstance(self.label, str):
            raise ValueError(f"label must be a string, got {type(self.label).__name__}")
        c.setflags(write=False)
        object.__setattr__(self, "coefficients", c)

    def __eq__(self, other):
        # value equality (the dataclass default would compare the arrays elementwise and fail)
        if not isinstance(other, Feedforward):
            return NotImplemented
        return (self.scan == other.scan and self.label == other.label
                and np.array_equal(self.coefficients, other.coefficients))

    def __hash__(self):
        return hash((self.scan, self.label, self.coefficients.tobytes()))

    # ------------------------------------------------------------ makers
    @classmethod
    def triangle(cls, scan: Scan) -> Feedforward:
        """The desired triangle ``f_d`` itself (coefficients ``a_k``)."""
        return cls(scan, triangle_harmonics(scan).astype(complex), "triangle")

    @classmethod
    def inverse(cls, H_nominal: Rational, scan: Scan) -> Feedforward:
        """Eq. (5): ``c_k = a_k / H_nom(j w_k)``, the nominal inverse of any transfer function."""
        return cls(scan, shaped_reference(H_nominal, scan), "eq5")

    @classmethod
    def raw(cls, H_nominal: Rational, scan: Scan) -> Feedforward:
        """The statically calibrated triangle ``f_d / H_nom(0)``."""
        return cls(scan, raw_reference(H_nominal, scan), "raw")

    # ------------------------------------------------------------ figures
    @property
    def orders(self) -> np.ndarray:
        """Odd harmonic orders carrying the coefficients."""
        return self.scan.orders

    @property
    def freq_hz(self) -> np.ndarray:
        """Frequency of each coefficient in Hz."""
        return self.scan.frequency_hz * self.scan.orders

    def waveform(self, time_s: Any = None) -> np.ndarray:
        """``q(t)`` at ``time_s`` (default: the scan's metric grid, one period)."""
        t = self.scan.time_s if time_s is None else np.asarray(time_s, float)
        return np.imag(np.exp(1j * np.multiply.outer(t, self.scan.harmonic_rad_s)) @ self.coefficients)

    def derivative(self) -> Feedforward:
        """The signal ``dq/dt`` (coefficients ``j w_k c_k``)."""
        return Feedforward(self.scan, 1j * self.scan.harmonic_rad_s * self.coefficients, self.label)

    @property
    def peak(self) -> float:
        """``max_t |q(t)|`` of the continuous waveform (refined between samples, see :func:`tracking_metrics`)."""
        n_h = self.orders.size
        return float(tracking_metrics(self.coefficients, np.ones(n_h), None, self.scan).peak_charge)

    @property
    def slew_rate(self) -> float:
        """``max_t |dq/dt|`` of the continuous waveform (units of q per second)."""
        return self.derivative().peak

    @property
    def rms(self) -> float:
        """Root-mean-square of ``q`` over a period (Parseval)."""
        return float(np.sqrt(0.5 * np.sum(np.abs(self.coefficients) ** 2)))

    def response(self, H: Any) -> np.ndarray:
        """Steady-state output coefficients ``c_k H(j w_k)`` through ``H``.

        ``H`` is a :class:`Rational` (possibly batched) or its responses at
        the scan harmonics, ``(n_h,)`` or ``(n, n_h)``.
        """
        return self.coefficients * _responses(H, self.scan)

    def tracking(self, H_out: Any, H_charge: Any = None, valid: Any = True) -> Tracking:
        """Tracking figures of this signal on a batch of systems (:func:`evaluate_feedforward`).

        Parameters
        ----------
        H_out : Rational or complex array (n_h,) / (n, n_h)
            Reference -> tip displacement of the actual systems (``G_dq`` for
            open loop, ``T_d`` of :class:`model.ClosedLoop` for a loop).
        H_charge : Rational, complex array or None
            Reference -> tube charge (the loop's ``S``); None for open loop.
        valid : bool or bool array (n,)
            Samples to evaluate (the stable loops); others get NaN.

        Returns
        -------
        Tracking
            The same figures as every other scan method (:func:`model.tracking_metrics`).
        """
        return evaluate_feedforward(self, H_out, H_charge, valid)

    def to_dict(self) -> dict:
        """Label, scan, orders and coefficients as ``[re, im]`` pairs (JSON-safe)."""
        c = self.coefficients
        return {"label": self.label, "scan": self.scan.to_dict(),
                "orders": json_safe(self.orders), "coefficients": json_safe(np.stack([c.real, c.imag], axis=1))}

    @classmethod
    def from_dict(cls, data: dict) -> Feedforward:
        """The inverse of :meth:`to_dict` (e.g. a signal passed to a sweep as data).

        Raises
        ------
        ValueError
            Missing keys, orders that are not the scan's, or bad coefficients.
        """
        if not isinstance(data, dict) or not {"scan", "coefficients"} <= set(data):
            raise ValueError("a feedforward signal needs 'scan' and 'coefficients' (as written by to_dict)")
        scan = Scan(**data["scan"])
        pairs = np.asarray(data["coefficients"], dtype=float)
        if pairs.ndim != 2 or pairs.shape[1] != 2:
            raise ValueError(f"coefficients must be [re, im] pairs, got an array of shape {pairs.shape}")
        if "orders" in data and list(data["orders"]) != scan.orders.tolist():
            raise ValueError("orders do not match the scan's odd harmonics 1, 3, ..., max_harmonic")
        return cls(scan, pairs[:, 0] + 1j * pairs[:, 1], str(data.get("label", "")))


def evaluate_feedforward(ff: Feedforward | Any, H_out: Any, H_charge: Any = None, valid: Any = True,
                         scan: Scan | None = None) -> Tracking:
    """Tracking figures of one feedforward signal on a batch of systems (exact steady state).

    The same figures as every other scan method (:func:`model.tracking_metrics`),
    so a sweep can evaluate a designed signal exactly as it evaluates eq. (5).

    Parameters
    ----------
    ff : Feedforward or complex array (n_h,)
        The applied reference (with ``scan`` when given as bare coefficients).
    H_out : Rational or complex array (n_h,) / (n, n_h)
        Reference -> tip displacement of the actual systems (``G_dq`` for open
        loop, ``T_d`` of :class:`model.ClosedLoop` for a loop).
    H_charge : Rational, complex array or None
        Reference -> tube charge (the loop's ``S``); None for open loop.
    valid : bool or bool array (n,)
        Samples to evaluate (the stable loops); others get NaN.
    scan : Scan, optional
        Needed only when ``ff`` is a bare coefficient array.
    """
    if isinstance(ff, Feedforward):
        if scan is not None and scan != ff.scan:
            raise ValueError("scan differs from the feedforward signal's own scan")
        scan, c = ff.scan, ff.coefficients
    else:
        if scan is None:
            raise ValueError("bare feedforward coefficients need the scan they live on (scan=...)")
        c = Feedforward(scan, ff).coefficients
    Ho = _responses(H_out, scan)
    Hq = None if H_charge is None else _responses(H_charge, scan)
    return tracking_metrics(c, Ho, Hq, scan, valid=valid)


@dataclass(frozen=True)
class ShapeFigures:
    """Static gain and shape error of scan outputs (scalars or ``(n,)`` arrays).

    Attributes
    ----------
    static_gain : ``g* = <y, f_d> / <f_d, f_d>`` over one period.
    gain_error : ``g* - 1``.
    rms_shape_error : rms of ``y / g* - f_d`` over one period, relative to the amplitude.
    rms_error : rms of ``y - f_d`` (absolute error), relative to the amplitude.
    """

    static_gain: Any
    gain_error: Any
    rms_shape_error: Any
    rms_error: Any

    def to_dict(self) -> dict:
        """The figures as JSON-safe values."""
        return {f.name: json_safe(getattr(self, f.name)) for f in fields(self)}


def shape_figures(output: np.ndarray, scan: Scan) -> ShapeFigures:
    """Gain and shape figures of outputs given by their harmonics (exact, by Parseval).

    Parameters
    ----------
    output : complex array (n_h,) or (n, n_h)
        Harmonics ``y_k`` of the tip displacement (e.g. :meth:`Feedforward.response`).
        Rows with NaN give NaN figures.
    scan : Scan
        The scan; ``f_d`` is its truncated triangle.
    """
    y = np.asarray(output, dtype=complex)
    a = triangle_harmonics(scan)
    A = scan.amplitude
    with np.errstate(divide="ignore", invalid="ignore"):
        g = (y.real @ a) / (a @ a)
        gs = g[..., None] if np.ndim(g) else g
        shape = np.sqrt(0.5 * np.sum(np.abs(y / gs - a) ** 2, axis=-1)) / A
    absolute = np.sqrt(0.5 * np.sum(np.abs(y - a) ** 2, axis=-1)) / A

    def out(v):
        return float(v) if np.ndim(v) == 0 else v

    return ShapeFigures(static_gain=out(g), gain_error=out(g - 1.0), rms_shape_error=out(shape),
                        rms_error=out(absolute))
