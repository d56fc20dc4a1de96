"""Every crossover and margin of a proper rational loop: :func:`margins` and :class:`AllMargins`."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from .._checks import json_safe
from ..poly import roots_rows, stack
from .crossovers import _crossover_figures, _right_align, infinite_gain_crossover
from .disk import disk_gain_phase
from .peaks import _normalise, peak_gains

__all__ = ["AllMargins", "margins"]


#: Closed-loop poles count as stable only if Re(p) < -_STABILITY_TOL * w_ref;
#: the same rule as ``pmbc.model.loop.STABILITY_TOL`` (a test holds them equal).
_STABILITY_TOL = 1e-10


@dataclass(frozen=True)
class AllMargins:
    """Every margin of a rational loop ``L`` (negative-feedback form, ``1 + L = 0``).

    Returned by :func:`margins`. For one loop the scalar fields are floats
    and the crossover lists 1-D arrays (ascending in frequency); for a batch
    of ``n`` loops the scalar fields are ``(n,)`` arrays and the lists
    ``(n, k)`` arrays, NaN-padded.

    Attributes
    ----------
    stable : closed-loop verdict from the roots of ``num + den`` (all in the
        open left half plane; a closed loop that loses a pole, ``L(inf) = -1``,
        is not stable).
    max_real_pole : largest real part of the closed-loop poles (rad/s).
    raw : False: every figure of an unstable loop is NaN. True (asked for):
        the figures of unstable loops are kept as raw crossover values, which
        are not margins; ``stable`` says which rows they are.
    gain_margin, gain_margin_db, gain_margin_hz : the phase crossover whose
        gain factor ``1/|L|`` is nearest 1 in log scale (``< 1``: a decrease
        destabilises); ``inf`` when there is none.
    phase_margin_deg, phase_margin_hz : the gain crossover of smallest
        ``|PM|``, signed (``angle(L) + 180`` in ``[-180, 180)``, as in
        python-control); ``inf`` when there is none.
    delay_margin_s : smallest destabilising pure delay over the gain crossovers.
    modulus_margin, modulus_margin_hz : ``1 / max |S|``, ``S = 1/(1 + L)``,
        over all frequencies including DC (0 Hz) and infinity (``inf``).
    disk_skew : the skew ``sigma`` asked for.
    disk_margin, disk_margin_hz : ``alpha = 1 / max |S + (sigma - 1)/2|``
        (Seiler, Packard & Gahinet 2020) and where it is set.
    disk_gain_min, disk_gain_max, disk_gain_min_db, disk_gain_max_db : the
        gain interval the disk guarantees (ratio and dB).
    disk_phase_margin_deg : the phase the disk guarantees, ``+-`` this.
    gain_crossovers_hz, phase_margins_deg, delay_margins_s : every finite
        gain crossover (``|L| = 1``) with its signed phase margin and delay
        margin.
    gain_crossover_at_infinity : ``|L(jw)| -> 1`` as ``w -> inf``; reported
        here, not as a crossover (no phase or delay margin exists there).
    phase_crossovers_hz, gain_margins, gain_margins_db : every phase crossover
        (``L`` real and negative; 0 for DC, ``inf`` for the high-frequency
        limit) with its gain margin ``1/|L|``.
    """

    stable: Any
    max_real_pole: Any
    raw: bool
    gain_margin: Any
    gain_margin_db: Any
    gain_margin_hz: Any
    phase_margin_deg: Any
    phase_margin_hz: Any
    delay_margin_s: Any
    modulus_margin: Any
    modulus_margin_hz: Any
    disk_skew: float
    disk_margin: Any
    disk_margin_hz: Any
    disk_gain_min: Any
    disk_gain_max: Any
    disk_gain_min_db: Any
    disk_gain_max_db: Any
    disk_phase_margin_deg: Any
    gain_crossovers_hz: Any
    phase_margins_deg: Any
    delay_margins_s: Any
    gain_crossover_at_infinity: Any
    phase_crossovers_hz: Any
    gain_margins: Any
    gain_margins_db: Any

    def __post_init__(self):
        if not np.isfinite(self.disk_skew):
            raise ValueError(f"disk_skew must be a finite real number, got {self.disk_skew!r}")

    @property
    def batch_size(self) -> int | None:
        """Number of loops, or None for a single loop."""
        return None if np.ndim(self.stable) == 0 else int(np.size(self.stable))

    def to_dict(self) -> dict:
        """All fields as JSON-safe values (NaN -> None, inf -> "inf")."""
        return json_safe({f.name: getattr(self, f.name) for f in fields(self)})

    def __repr__(self) -> str:
        if self.batch_size is not None:
            return (f"AllMargins(batch of {self.batch_size} loops, {int(np.sum(self.stable))} stable, "
                    f"disk skew {self.disk_skew:g}; fields are arrays)")

        def lst(v):
            return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"

        flag = "" if self.stable else (" (raw: unstable loop, not margins)" if self.raw else "")
        return (
            f"AllMargins(stable={bool(self.stable)}{flag}, "
            f"gain {self.gain_margin:.4g} ({self.gain_margin_db:.3g} dB) at {self.gain_margin_hz:.4g} Hz, "
            f"phase {self.phase_margin_deg:.4g} deg at {self.phase_margin_hz:.4g} Hz, "
            f"delay {self.delay_margin_s:.4g} s, modulus {self.modulus_margin:.4g} at {self.modulus_margin_hz:.4g} Hz, "
            f"disk {self.disk_margin:.4g} (skew {self.disk_skew:g}): gain [{self.disk_gain_min:.4g}, "
            f"{self.disk_gain_max:.4g}], phase +-{self.disk_phase_margin_deg:.4g} deg; "
            f"gain crossovers {lst(self.gain_crossovers_hz)} Hz with PM {lst(self.phase_margins_deg)} deg, "
            f"phase crossovers {lst(self.phase_crossovers_hz)} Hz with GM {lst(self.gain_margins)})"
        )


def _loop_coefficients(L) -> tuple[np.ndarray, np.ndarray, bool]:
    """``(num, den)`` rows ``(n, deg + 1)`` of a transfer function or Rational, and whether batched."""
    from ..poly import Rational

    if isinstance(L, Rational):
        try:
            num, den = stack(L.num), stack(L.den)
        except ValueError as exc:
            raise ValueError(f"L's coefficients are not numeric: {exc}") from None
        batched = num.ndim == 2 or den.ndim == 2
        n = num.shape[0] if num.ndim == 2 else (den.shape[0] if den.ndim == 2 else 1)
        num, den = stack(list(L.num), n), stack(list(L.den), n)
    else:
        try:
            import control
        except ImportError:  # pragma: no cover - python-control is a dependency
            control = None
        if control is not None and isinstance(L, control.StateSpace):
            L = control.tf(L)
        if control is None or not isinstance(L, control.TransferFunction):
            raise ValueError(
                f"L must be a control.TransferFunction (or StateSpace) or a pmbc.model.Rational, "
                f"got {type(L).__name__}")
        if L.ninputs != 1 or L.noutputs != 1:
            raise ValueError(f"L must be SISO, got {L.noutputs} outputs x {L.ninputs} inputs")
        if not L.isctime():
            raise ValueError(f"L must be continuous-time, got a discrete system with dt = {L.dt}")
        num = np.atleast_2d(np.asarray(L.num[0][0], dtype=float))
        den = np.atleast_2d(np.asarray(L.den[0][0], dtype=float))
        batched = False
    if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))):
        raise ValueError("L has NaN or infinite coefficients; give finite numbers")
    return num, den, batched


def _degree(C: np.ndarray) -> np.ndarray:
    nz = C != 0
    return np.where(nz.any(axis=1), C.shape[1] - 1 - np.argmax(nz, axis=1), -1)


def _default_w_ref(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """Geometric mean of the magnitudes of the nonzero poles and zeros (Vieta), else 1.

    It centres the peak-search grid and keeps the companion matrices
    balanced without an eigenvalue call.
    """
    logs = np.zeros(num.shape[0])
    count = np.zeros(num.shape[0])
    for C in (num, den):
        nz = C != 0
        has = nz.any(axis=1)
        first = np.argmax(nz, axis=1)
        last = C.shape[1] - 1 - np.argmax(nz[:, ::-1], axis=1)
        rows = np.arange(C.shape[0])
        k = np.where(has, last - first, 0)  # number of nonzero roots
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.abs(C[rows, last] / C[rows, first])
        ok = k > 0
        logs += np.where(ok, np.log(np.where(ok, ratio, 1.0)), 0.0)
        count += k
    return np.where(count > 0, np.exp(logs / np.maximum(count, 1)), 1.0)


def margins(L, *, skew: float = 0.0, raw: bool = False, w_ref=None) -> AllMargins:
    """Every gain and phase crossover and every margin of a proper rational loop.

    MATLAB's ``allmargin`` for one loop or a batch: all gain crossovers with
    their phase and delay margins, all phase crossovers with their gain
    margins, the headline gain, phase, delay and modulus margins, the disk
    margin of any skew with the gain interval and phase it implies, and the
    closed-loop stability verdict from the roots of ``1 + L``. Crossovers are
    roots of polynomials in ``w^2`` (exact up to rounding, any number of
    them, far outside any grid); peaks of ``|S|`` and of the disk function
    are found by :func:`peak_gains`.

    Parameters
    ----------
    L : control.TransferFunction, control.StateSpace or Rational
        The loop gain in negative-feedback form (instability at ``L = -1``);
        for a :class:`~pmbc.model.ClosedLoop` that is ``loop.transfer("L")``
        (``-sign K G_v``). A Rational may have ``(n,)`` coefficient arrays (a
        batch). Proper: ``deg num <= deg den``; continuous time, SISO.
    skew : float
        Disk-margin skew ``sigma`` (0 balanced, 1 the sensitivity, -1 the
        complementary sensitivity).
    raw : bool
        Keep the crossover figures of loops that are unstable in closed loop
        (flagged by ``stable`` and ``raw``); by default they are NaN.
    w_ref : float or ndarray (n,), optional
        Frequency scale (rad/s) that normalises the polynomials and centres
        the peak search; default the geometric mean of the loop's nonzero
        poles' and zeros' magnitudes.

    Returns
    -------
    AllMargins
        Frequencies in Hz, angles in degrees, delays in seconds.

    Raises
    ------
    ValueError
        For an improper, MIMO, discrete-time or non-numeric loop, or a
        non-finite skew or ``w_ref``.
    """
    from .._checks import check_real

    skew = check_real("skew", skew)
    if not isinstance(raw, (bool, np.bool_)):
        raise ValueError(f"raw must be True or False, got {raw!r}")
    num, den, batched = _loop_coefficients(L)
    n = den.shape[0]
    dn, dd = _degree(num), _degree(den)
    if np.any(dd < 0):
        i = int(np.flatnonzero(dd < 0)[0])
        raise ValueError(f"L's denominator is zero (row {i}); give a nonzero denominator")
    if np.any(dn > dd):
        i = int(np.flatnonzero(dn > dd)[0])
        raise ValueError(f"L is improper (row {i}: numerator degree {dn[i]} > denominator degree {dd[i]}); "
                         "margins need a proper loop")
    num, den = _right_align(n, num, den)
    if w_ref is None:
        w_ref = _default_w_ref(num, den)
    else:
        w_ref = np.broadcast_to(check_real("w_ref", w_ref, lo=0.0, allow_array=True), (n,)).copy()
    char = num + den
    poles = roots_rows(_normalise(char, w_ref)) * w_ref[:, None]
    n_poles = np.sum(~np.isnan(poles), axis=1)
    with np.errstate(invalid="ignore"):
        stable = (n_poles == dd) & np.all(np.isnan(poles) | (poles.real < -_STABILITY_TOL * w_ref[:, None]), axis=1)
        max_re = np.nanmax(np.where(np.isnan(poles), -np.inf, poles.real), axis=1) if poles.shape[1] else \
            np.full(n, -np.inf)
    disk_num = (1.0 + skew) * den + (skew - 1.0) * num
    (pk_S, w_S), (pk_D, w_D) = peak_gains([den, disk_num], char, w_ref, poles=poles)
    x = _crossover_figures(num, den, w_ref)
    with np.errstate(divide="ignore"):
        alpha = 2.0 / pk_D
        g_min, g_max, phi = disk_gain_phase(alpha, skew)
        db = {k: 20 * np.log10(v) for k, v in (("gm", x["gm"]), ("g_min", g_min), ("g_max", g_max),
                                                ("gm_list", x["gm_list"]))}
    at_inf = infinite_gain_crossover(num, den, w_ref)
    keep = np.ones(n, bool) if raw else stable

    def out(v, as_list=False):
        v = np.where(keep[:, None] if np.ndim(v) == 2 else keep, v, np.nan)
        if batched:
            return v
        v = v[0]
        return v[~np.isnan(v)] if as_list else float(v)

    hz = 1 / (2 * np.pi)
    return AllMargins(
        stable=stable if batched else bool(stable[0]),
        max_real_pole=max_re if batched else float(max_re[0]),
        raw=bool(raw),
        gain_margin=out(x["gm"]), gain_margin_db=out(db["gm"]), gain_margin_hz=out(x["gm_w"] * hz),
        phase_margin_deg=out(np.degrees(x["pm"])), phase_margin_hz=out(x["pm_w"] * hz),
        delay_margin_s=out(x["dm"]),
        modulus_margin=out(1.0 / pk_S), modulus_margin_hz=out(w_S * hz),
        disk_skew=skew, disk_margin=out(alpha), disk_margin_hz=out(w_D * hz),
        disk_gain_min=out(g_min), disk_gain_max=out(g_max),
        disk_gain_min_db=out(db["g_min"]), disk_gain_max_db=out(db["g_max"]),
        disk_phase_margin_deg=out(np.degrees(phi)),
        gain_crossovers_hz=out(x["w_gc"] * hz, True), phase_margins_deg=out(np.degrees(x["pm_list"]), True),
        delay_margins_s=out(x["tau_list"], True),
        gain_crossover_at_infinity=at_inf if batched else bool(at_inf[0]),
        phase_crossovers_hz=out(x["w_pc"] * hz, True), gain_margins=out(x["gm_list"], True),
        gain_margins_db=out(db["gm_list"], True),
    )
