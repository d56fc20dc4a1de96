"""Multi-loop disk margin of the two-loop structure (closed-form 2x2 ``mu``, see :mod:`pmbc.model.twoloop`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .. import kernels, kernels_twoloop
from ..poly import polyval_rows

if TYPE_CHECKING:
    from .closed import TwoLoop


_MU_GRID = np.geomspace(1e-5, 1e3, 481)
_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0


def _mu_sq(loop: TwoLoop, w: np.ndarray) -> np.ndarray:
    """``mu(S - I/2)^2`` at ``w (n, m)`` rad/s, closed form for 2x2 diagonal complex structure."""
    p = loop._p
    ev = {k: polyval_rows(p[k], 1j * w) for k in ("D", "Nv", "Nd", "NK", "DK", "Nc", "Dc")}
    sg = float(loop.sign)
    char = ev["Dc"] * (ev["D"] * ev["DK"] - sg * ev["Nv"] * ev["NK"]) + ev["Nc"] * ev["Nd"] * ev["DK"]
    with np.errstate(divide="ignore", invalid="ignore"):
        # p k^T / (1 + k^T p) with p = (G_v, G_d), k = (-sign K, C), over the common denominator char
        x11 = -sg * ev["Nv"] * ev["NK"] * ev["Dc"] / char
        x12 = ev["Nv"] * ev["Nc"] * ev["DK"] / char
        x21 = -sg * ev["Nd"] * ev["NK"] * ev["Dc"] / char
        x22 = ev["Nd"] * ev["Nc"] * ev["DK"] / char
    a, b, c, e = 0.5 - x11, -x12, -x21, 0.5 - x22
    det = a * e - b * c
    F = np.abs(a) ** 2 + np.abs(e) ** 2 + 2 * np.abs(b) * np.abs(c)
    v = 0.5 * (F + np.sqrt(np.maximum(F * F - 4 * np.abs(det) ** 2, 0.0)))
    return np.where(np.isfinite(v), v, np.inf)


def multiloop_disk_margin(loop: TwoLoop, poles: np.ndarray | None = None,
                          iterations: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric multi-loop disk margin ``1 / max_w mu(S - I/2)`` per row, and where ``mu`` peaks (rad/s).

    Seiler, Packard & Gahinet (2020), symmetric disk (``sigma = 0``), both
    sensor outputs perturbed at once; see the notes of :mod:`pmbc.model.twoloop`.
    Rows are not checked for stability here (:meth:`TwoLoop.metrics` masks
    unstable ones).

    Parameters
    ----------
    loop : TwoLoop
        The two-loop structure (one or a batch of ``n`` rows).
    poles : ndarray (n, p), optional
        Its closed-loop poles (rad/s), when already computed; their
        frequencies are added to the search grid.
    iterations : int
        Golden-section refinement steps around the grid maximum.

    Returns
    -------
    margin : ndarray (n,)
        ``1 / max_w mu(S - I/2)`` (errs high: the peak can only be missed).
    w_peak : ndarray (n,)
        Frequency (rad/s) where ``mu`` peaks (0 or inf at the ends of the range).
    """
    p = loop._p
    w_ref = p["w_ref"]
    P = loop._poles_rows() if poles is None else poles
    with np.errstate(invalid="ignore"):
        wp = np.abs(P.imag) / w_ref[:, None]
    wp = np.where(np.isfinite(wp) & (wp > 0), wp, 1.0)
    if kernels.ENABLED:
        return kernels_twoloop.multiloop_disk_margin(p, loop.sign, wp, _MU_GRID, iterations, _GOLDEN)
    nu = np.concatenate([np.broadcast_to(_MU_GRID, (p["n"], _MU_GRID.size)), wp], axis=1)
    nu.sort(axis=1)
    vals = _mu_sq(loop, nu * w_ref[:, None])
    rows = np.arange(p["n"])
    i = np.argmax(vals, axis=1)
    lo = nu[rows, np.maximum(i - 1, 0)]
    hi = nu[rows, np.minimum(i + 1, nu.shape[1] - 1)]
    best_v, best_nu = vals[rows, i], nu[rows, i]
    a, b = np.log(lo), np.log(hi)
    for _ in range(iterations):
        c = b - _GOLDEN * (b - a)
        d = a + _GOLDEN * (b - a)
        fc = _mu_sq(loop, (np.exp(c) * w_ref)[:, None])[:, 0]
        fd = _mu_sq(loop, (np.exp(d) * w_ref)[:, None])[:, 0]
        left = fc >= fd
        b = np.where(left, d, b)
        a = np.where(left, a, c)
        better_c, better_d = fc > best_v, fd > best_v
        best_nu = np.where(better_c, np.exp(c), best_nu)
        best_v = np.where(better_c, fc, best_v)
        best_nu = np.where(better_d & (fd > fc), np.exp(d), best_nu)
        best_v = np.maximum(best_v, fd)
    # DC and the high-frequency limit
    ends = _mu_sq(loop, np.stack([np.zeros(p["n"]), 1e6 * w_ref], axis=1))
    at_end = ends.max(axis=1) > best_v
    best_nu = np.where(at_end, np.where(ends[:, 0] >= ends[:, 1], 0.0, np.inf), best_nu)
    best_v = np.maximum(best_v, ends.max(axis=1))
    with np.errstate(divide="ignore"):
        return 1.0 / np.sqrt(best_v), best_nu * w_ref


