"""The closed loop as a multilinear function of the box coordinates; vertex hulls and zero exclusion over cells."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pmbc import model
from pmbc.model.poly import stack

from ..uncertainty import PARAMETERS
from .box import _EPS_FLOOR, _WIDEN, UNSTABLE_TOL, CertificationBox, CertificationError


# --------------------------------------------------------------------------
# the loop as a function of the box coordinates
# --------------------------------------------------------------------------

def _z_of_params(lam_lo, lam_hi, dam_lo, dam_hi, pis_lo, pis_hi, gam_lo, gam_hi, fdt_lo, fdt_hi):
    """Exact per-variable ranges of ``z`` for parameter intervals (all positive, maps monotone)."""
    return (np.stack([dam_lo * lam_lo, lam_lo * lam_lo, pis_lo, gam_lo, fdt_lo], axis=-1),
            np.stack([dam_hi * lam_hi, lam_hi * lam_hi, pis_hi, gam_hi, fdt_hi], axis=-1))


class _Loop:
    """Closed loops of one design over the box, and the multilinear representation of ``char``.

    With ``outer`` (a :class:`model.OuterLoop`) the loops are the two-loop
    tracking structure (:class:`model.TwoLoop`: the damping loop ``K`` on v2
    and ``outer`` on the tip sensor), and ``char`` is that of both loops
    closed, ``Dc char_i + Nc Nd DK``: multilinear in ``z`` as well, since the
    controllers are fixed (the structure check verifies it all the same).
    """

    def __init__(self, tube: model.Tube, controller: model.Rational, sign: int, box: CertificationBox,
                 outer: model.OuterLoop | None = None):
        self.tube, self.K, self.sign, self.box, self.outer = tube, controller, int(sign), box, outer
        self.w_ref = float(tube.resonance_rad_s)
        self.evaluations = 0

    def loops(self, cols: dict[str, Any]) -> model.ClosedLoop | model.TwoLoop:
        self.evaluations += int(np.size(cols["gain_factor"]))
        batch = self.tube.perturbed(resonance_factor=cols["resonance_factor"], gain_factor=cols["gain_factor"],
                                    damping_factor=cols["damping_factor"],
                                    feedthrough_factor=cols["feedthrough_factor"],
                                    piston_pole=cols["piston_pole"])
        if self.outer is not None:
            return model.TwoLoop(batch, self.K, self.outer, self.sign)
        return model.ClosedLoop(batch, self.K, self.sign)

    def at_u(self, u: np.ndarray) -> model.ClosedLoop:
        return self.loops(self.box.point(u))

    def max_real_pole(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Largest real part of the closed-loop poles (normalised by w_ref) and "not verified unstable".

        A tube counts as destabilising only with a pole at ``Re s > UNSTABLE_TOL w_ref``
        *and* the model's verdict unstable: the model calls poles within
        ``1e-10 w_ref`` of the axis unstable, which would put an upper bound
        a hair below the true ``k*``.
        """
        loop = self.at_u(u)
        P = np.atleast_2d(loop.poles)
        sa = np.max(P.real, axis=1) / self.w_ref
        unstable = (sa > UNSTABLE_TOL) & ~np.atleast_1d(loop.stable)
        return sa, ~unstable

    def char_at_z(self, Z: np.ndarray, which: str = "char") -> np.ndarray:
        """Coefficients (highest power first) in ``nu = w / w_ref`` at points ``Z (n, 5)``.

        ``which``: ``"char"`` the characteristic polynomial ``D DK - sign Nv NK``
        (with an outer loop, that of both loops closed), ``"DDK"`` the
        numerator ``D DK`` of ``S = 1/(1 + L)``, ``"NdDK"`` the numerator of
        ``T_d`` (r -> tip displacement); all from :class:`model.ClosedLoop`
        (:class:`model.TwoLoop`).
        """
        if self.outer is not None and which != "char":
            raise CertificationError(f"{which!r} is a figure of the single damping loop; the two-loop "
                                     "structure is certified for stability only")
        lam = np.sqrt(Z[:, 1])
        cols = {"resonance_factor": lam, "damping_factor": Z[:, 0] / lam, "gain_factor": Z[:, 3],
                "feedthrough_factor": Z[:, 4],
                "piston_pole": Z[:, 2] if self.box.piston_present else None}
        loop = self.loops(cols)
        if self.outer is not None:
            C = loop.polynomials("char")
        else:
            H = loop.transfer("d" if which == "NdDK" else "S")
            C = stack(H.den if which == "char" else H.num, Z.shape[0])
        n = C.shape[1] - 1
        return C * self.w_ref ** (n - np.arange(n + 1))

    def z_box(self, U_lo: np.ndarray, U_hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ranges of ``z`` over ``u`` cells ``(N, d)``, widened outward."""
        N = U_lo.shape[0]
        lo, hi = {}, {}
        for i, p in enumerate(self.box.parameters):
            a, b = p.value(U_lo[:, i]), p.value(U_hi[:, i])
            lo[p.name], hi[p.name] = a, b
        for name, v in self.box.fixed:
            lo[name] = hi[name] = np.full(N, 1.0 if v is None else float(v))
        for name in PARAMETERS:
            lo.setdefault(name, np.ones(N))
            hi.setdefault(name, np.ones(N))
        zl, zh = _z_of_params(lo["resonance_factor"], hi["resonance_factor"], lo["damping_factor"],
                              hi["damping_factor"], lo["piston_pole"], hi["piston_pole"], lo["gain_factor"],
                              hi["gain_factor"], lo["feedthrough_factor"], hi["feedthrough_factor"])
        return zl * (1 - _WIDEN), zh * (1 + _WIDEN)


class _Multilinear:
    """``char`` coefficients as the multilinear interpolant of their values at a reference box's vertices."""

    def __init__(self, loop: _Loop, z_lo: np.ndarray, z_hi: np.ndarray, seed: int = 0, which: str = "char"):
        self.active = np.flatnonzero(z_hi > z_lo * (1 + 1e-9))
        z_lo, z_hi = z_lo.copy(), z_hi.copy()
        z_lo[self.active] *= 1 - 1e-6
        z_hi[self.active] *= 1 + 1e-6
        self.z_lo, self.z_hi = z_lo, z_hi
        m = self.active.size
        corners = np.array(np.meshgrid(*([[0, 1]] * m), indexing="ij")).reshape(m, -1).T if m else np.zeros((1, 0))
        Z = np.tile(0.5 * (z_lo + z_hi), (corners.shape[0], 1))
        Z[:, self.active] = np.where(corners == 1, z_hi[self.active], z_lo[self.active])
        C = loop.char_at_z(Z, which)
        self.n = C.shape[1] - 1
        self.m = m
        self.C = C.reshape((2,) * m + (self.n + 1,))
        scale = np.max(np.abs(C), axis=0)
        self.scale = np.maximum(scale, 1e-300 + 1e-12 * np.max(scale))
        # the structure check: interior points must agree with the model
        rng = np.random.default_rng(seed)
        t = rng.random((64, m))
        Zc = np.tile(0.5 * (z_lo + z_hi), (64, 1))
        Zc[:, self.active] = z_lo[self.active] + t * (z_hi[self.active] - z_lo[self.active])
        err = np.max(np.abs(self.vertices(t[:, None, :].repeat(2, 1))[:, 0] - loop.char_at_z(Zc, which)) / self.scale)
        if not err <= 1e-9:
            raise CertificationError(
                f"the closed loop is not multilinear in (damping x resonance, resonance^2, piston pole, gain, "
                f"feedthrough) (interpolation error {err:.2e}); the certificate's bounds would not hold")
        self.eps = max(_EPS_FLOOR, 100 * err)
        lead = C[:, 0]
        if which == "char" and not (np.all(lead > 0) or np.all(lead < 0)):
            raise CertificationError("the leading coefficient of the characteristic polynomial changes sign "
                                     "over the box (the degree may drop); no certificate")
        amax = np.max(np.abs(C), axis=0)
        n = self.n
        if which != "char":
            self.nu_max = math.nan
            return
        ratios = [(amax[k] / (np.min(np.abs(lead)) * (2.0 if k == n else 1.0))) ** (1.0 / k) for k in range(1, n + 1)]
        self.nu_max = 2.0 * max(ratios) if ratios else 1.0

    def t_of(self, z: np.ndarray) -> np.ndarray:
        a = self.active
        return np.clip((z[..., a] - self.z_lo[a]) / (self.z_hi[a] - self.z_lo[a]), 0.0, 1.0)

    def vertices(self, T: np.ndarray) -> np.ndarray:
        """Coefficients at the cells' vertices: ``T (N, 2, m)`` holds each cell's lo/hi in [0, 1].

        Returns ``(N, 2^m, n + 1)``.
        """
        N = T.shape[0]
        A = self.C[None]
        for j in range(self.m):
            ax = 1 + j
            A0, A1 = np.take(A, 0, axis=ax), np.take(A, 1, axis=ax)
            shape = (N,) + (1,) * (self.m - 1) + (1,)
            tl = T[:, 0, j].reshape(shape)
            th = T[:, 1, j].reshape(shape)
            A = np.stack([A0 + tl * (A1 - A0), A0 + th * (A1 - A0)], axis=ax)
        return A.reshape(N, -1, self.n + 1)


def _exclusion(V: np.ndarray, dV: np.ndarray, slack: np.ndarray) -> np.ndarray:
    """Lower bound of ``min_i Re(e^{-j theta} (v_i + change))`` over the best of a few directions.

    ``V, dV (N, M)`` vertex values and frequency derivatives at the centre,
    ``slack (N, M)`` what the Taylor remainder and rounding may add; ``dV``
    already carries the half width.
    """
    ang = np.sort(np.angle(V), axis=1)
    gaps = np.diff(np.concatenate([ang, ang[:, :1] + 2 * np.pi], axis=1), axis=1)
    g = np.argmax(gaps, axis=1)
    rows = np.arange(V.shape[0])
    mid_gap = ang[rows, g] + 0.5 * gaps[rows, g]
    thetas = [mid_gap + np.pi, np.angle(np.mean(V, axis=1))]
    best = np.full(V.shape[0], -np.inf)
    for th in thetas:
        rot = np.exp(-1j * th)[:, None]
        val = np.min((V * rot).real - np.abs((dV * rot).real) - slack, axis=1)
        best = np.maximum(best, val)
    return best


class _Cells:
    """The branch-and-bound state: ``u`` cells times frequency intervals (all arrays)."""

    def __init__(self, U_lo, U_hi, nu_lo, nu_hi):
        self.U_lo, self.U_hi, self.nu_lo, self.nu_hi = U_lo, U_hi, nu_lo, nu_hi

    def __len__(self):
        return self.nu_lo.size

    @property
    def rho_min(self):
        dist = np.where(self.U_lo > 0, self.U_lo, np.where(self.U_hi < 0, -self.U_hi, 0.0))
        return np.max(dist, axis=1, initial=0.0)

    def take(self, idx):
        return _Cells(self.U_lo[idx], self.U_hi[idx], self.nu_lo[idx], self.nu_hi[idx])

    @staticmethod
    def concat(parts):
        return _Cells(np.concatenate([p.U_lo for p in parts]), np.concatenate([p.U_hi for p in parts]),
                      np.concatenate([p.nu_lo for p in parts]), np.concatenate([p.nu_hi for p in parts]))


def _hull(ml: _Multilinear, loop: _Loop, cells: _Cells):
    """Vertex values of one polynomial over cells: centre values, Taylor steps and allowances.

    Returns ``V, dV, slack`` (each ``(N, 2^m)``): the vertex values at the
    cell's centre frequency, the first-order change across the half width,
    and what the remainder and rounding may add (notes of :mod:`pmbc.robustness.certify`, steps 1-2).
    """
    zl, zh = loop.z_box(cells.U_lo, cells.U_hi)
    T = np.stack([ml.t_of(zl), ml.t_of(zh)], axis=1)
    A = ml.vertices(T)                                     # (N, M, n+1)
    n = ml.n
    pw = n - np.arange(n + 1)                              # powers, highest first
    nu_c = 0.5 * (cells.nu_lo + cells.nu_hi)
    h = 0.5 * (cells.nu_hi - cells.nu_lo)
    jn = 1j * nu_c[:, None]
    P = jn ** pw                                           # (N, n+1)
    dP = np.where(pw > 0, 1j * pw * jn ** np.maximum(pw - 1, 0), 0.0)
    V = np.einsum("nmk,nk->nm", A, P)
    dV = np.einsum("nmk,nk->nm", A, dP) * h[:, None]
    absA = np.abs(A)
    amax = np.max(absA, axis=1)                            # (N, n+1)
    top = cells.nu_hi[:, None]
    M2 = np.sum(amax * (pw * (pw - 1) * top ** np.maximum(pw - 2, 0)), axis=1)
    size = np.einsum("nmk,nk->nm", absA, top ** pw)
    dsize = np.einsum("nmk,nk->nm", absA, pw * top ** np.maximum(pw - 1, 0)) * h[:, None]
    slack = 0.5 * h[:, None] ** 2 * M2[:, None] + ml.eps * (size + dsize)
    return V, dV, slack


def _split_direction(ml: _Multilinear, loop: _Loop, cells: _Cells, V: np.ndarray, dV: np.ndarray,
                     slack: np.ndarray, scores: bool = False):
    """Box coordinate whose vertex spread is largest, or -1 where the frequency allowance dominates.

    With ``scores``, the spreads per box coordinate ``(N, d)`` and the
    frequency allowance ``(N,)`` instead.
    """
    N = V.shape[0]
    freq = np.max(np.abs(dV) + slack, axis=1)
    Vr = V.reshape((N,) + (2,) * ml.m)
    spread_z = np.zeros((N, 5))
    for j, zj in enumerate(ml.active):
        diff = np.abs(np.take(Vr, 1, axis=1 + j) - np.take(Vr, 0, axis=1 + j)).reshape(N, -1)
        spread_z[:, zj] = np.max(diff, axis=1)
    # z0 = damping x resonance is shared: give each factor its share of z0's log width
    logw = {}
    for i, p in enumerate(loop.box.parameters):
        logw[p.name] = np.log(p.value(cells.U_hi[:, i]) / p.value(cells.U_lo[:, i]))
    wl, wd = logw.get("resonance_factor", np.zeros(N)), logw.get("damping_factor", np.zeros(N))
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.nan_to_num(wl / (wl + wd), nan=0.5) * np.ones(N)
    spread_u = np.zeros((N, len(loop.box.parameters)))
    for i, p in enumerate(loop.box.parameters):
        if p.name == "resonance_factor":
            spread_u[:, i] = share * spread_z[:, 0] + spread_z[:, 1]
        elif p.name == "damping_factor":
            spread_u[:, i] = (1 - share) * spread_z[:, 0]
        else:
            spread_u[:, i] = spread_z[:, _Z_OF[p.name][0]]
    if scores:
        return spread_u, freq
    split = np.argmax(spread_u, axis=1)
    return np.where(freq > np.max(spread_u, axis=1), -1, split)


#: which z variables each box parameter moves
_Z_OF = {"resonance_factor": (0, 1), "damping_factor": (0,), "piston_pole": (2,), "gain_factor": (3,),
         "feedthrough_factor": (4,)}


def _evaluate_cells(ml: _Multilinear, loop: _Loop, cells: _Cells):
    """Exclusion value (> 0: no crossing in the cell) and the direction to split (-1: frequency)."""
    V, dV, slack = _hull(ml, loop, cells)
    return _exclusion(V, dV, slack), _split_direction(ml, loop, cells, V, dV, slack)


def _split(cells: _Cells, split: np.ndarray) -> _Cells:
    """Bisect each cell along its direction (``-1``: frequency, geometric midpoint on wide log ranges)."""
    N, d = cells.U_lo.shape
    rows = np.arange(N)
    Ul, Uh = cells.U_lo.copy(), cells.U_hi.copy()
    nl, nh = cells.nu_lo.copy(), cells.nu_hi.copy()
    f = split < 0
    wide = (nl > 0) & (nh > 4 * nl)
    nmid = np.where(wide, np.sqrt(nl * nh), 0.5 * (nl + nh))
    j = np.where(f, 0, split)
    umid = 0.5 * (Ul[rows, j] + Uh[rows, j])
    A_lo, A_hi, B_lo, B_hi = Ul.copy(), Uh.copy(), Ul.copy(), Uh.copy()
    A_hi[rows[~f], j[~f]] = umid[~f]
    B_lo[rows[~f], j[~f]] = umid[~f]
    a_nl, a_nh = nl.copy(), np.where(f, nmid, nh)
    b_nl, b_nh = np.where(f, nmid, nl), nh.copy()
    return _Cells(np.concatenate([A_lo, B_lo]), np.concatenate([A_hi, B_hi]),
                  np.concatenate([a_nl, b_nl]), np.concatenate([a_nh, b_nh]))


