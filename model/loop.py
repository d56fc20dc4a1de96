"""The closed loop of eq. (11), with an explicit feedback sign, for one tube or a batch.

Feedback sign. The charge applied to the tube is

    q = r + sign * K(s) v2,

so ``sign = -1`` is eq. (11) as printed, ``G/(1 + K G)``, and ``sign = +1`` is
``G/(1 - K G)``. With K of eq. (10) and the tube of Table 1 only
``sign = +1`` gives a stable loop (see ``pmbc reproduce``); pmbc never
assumes either sign.

With ``G_v = Nv/D``, ``G_d = Nd/D`` (one system, two outputs) and
``K = NK/DK``, written once in :func:`loop_polys`::

    A    = D DK,  B = sign Nv NK
    char = A - B                                closed-loop characteristic polynomial
    T_v  = Nv DK / char                         r -> v2
    T_d  = Nd DK / char                         r -> d (tip displacement)
    S    = A / char = 1/(1 + L)                 r -> q, with L = -B/A = -sign K G_v
    KS   = NK D / char                          sensor noise -> q (controller effort)
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, NamedTuple

import numpy as np

from ._checks import check_choice
from .damping import resonance_damping
from .loop_metrics import LoopMetrics
from .margins import AllMargins, Margins, loop_margins, margins, peak_gains
from .margins.peaks import _powers
from .params import Tube
from .plant import g_dq_peak, tube_tf
from .plant import as_tube
from .poly import Rational, as_rational, pmul, pscale, psub, roots_rows, stack, to_tf

__all__ = ["ClosedLoop", "LoopMetrics", "LoopPolys", "loop_polys", "STABILITY_TOL", "OUTPUTS"]

#: A closed-loop pole counts as stable only if Re(p) < -STABILITY_TOL * w_ref
#: (w_ref: the tube's bending frequency). Poles on the axis, e.g. from a
#: cancelled integrator, are marginal, hence not stable.
STABILITY_TOL = 1e-10

#: Named transfer functions of the loop.
OUTPUTS = ("d", "v2", "S", "KS", "L", "open_d", "open_v2", "K")

#: Complex values per temporary of :meth:`ClosedLoop.freqresps` (rows x frequencies of a block):
#: 256 kB, a block of 256 rows at the 64 harmonics of a scan.
_BLOCK_VALUES = 16384


class LoopPolys(NamedTuple):
    """The loop's polynomials (any scalar), from :func:`loop_polys`.

    Attributes
    ----------
    A, B : list
        ``A = D DK`` and ``B = sign Nv NK``, so that ``L = -B/A``.
    char : list
        Closed-loop characteristic polynomial ``A - B``, eq. (11).
    D, Nv, Nd, NK, DK : list
        The building blocks the loop was made from.
    """

    A: list
    B: list
    char: list
    D: list
    Nv: list
    Nd: list
    NK: list
    DK: list

    def ratio(self, output: str) -> tuple[list, list]:
        """Numerator and denominator of the transfer function named ``output`` (see :data:`OUTPUTS`).

        ``"d"``/``"v2"``: r -> tip displacement / sensor voltage; ``"S"``: r ->
        q; ``"KS"``: sensor noise -> q; ``"L"``: loop gain ``-sign K G_v``;
        ``"open_d"``/``"open_v2"``: the tube alone; ``"K"``: the controller.
        """
        check_choice("output", output, OUTPUTS)
        if output == "d":
            return pmul(self.Nd, self.DK), self.char
        if output == "v2":
            return pmul(self.Nv, self.DK), self.char
        if output == "S":
            return self.A, self.char
        if output == "KS":
            return pmul(self.NK, self.D), self.char
        if output == "L":
            return pscale(self.B, -1.0), self.A
        if output == "open_d":
            return self.Nd, self.D
        if output == "open_v2":
            return self.Nv, self.D
        return self.NK, self.DK


def loop_polys(D, Nv, Nd, NK, DK, sign) -> LoopPolys:
    """The closed loop of eq. (11), ``q = r + sign K v2``, written once over any scalar.

    Parameters
    ----------
    D, Nv, Nd : sequence
        Tube denominator and numerators of ``v2`` and ``d`` (:func:`model.tube_tf`),
        highest power first.
    NK, DK : sequence
        Controller numerator and denominator.
    sign : scalar
        Feedback sign (+1 or -1). ``-sign`` gives ``A + B``, the numerator of
        ``1 - L`` that the disk margin needs.

    Returns
    -------
    LoopPolys
        ``A``, ``B``, the characteristic polynomial and every named transfer
        function (:meth:`LoopPolys.ratio`).

    Notes
    -----
    Coefficients may be floats, numpy arrays (a batch, or complex values of
    the blocks at ``s = j w`` given as degree-0 polynomials) or CasADi
    expressions: only ``+ - *`` are used (:mod:`model.poly`). The batch path,
    the frequency responses, the margins and the tuner all take the loop from here.
    """
    D, Nv, Nd, NK, DK = list(D), list(Nv), list(Nd), list(NK), list(DK)
    A = pmul(D, DK)
    B = pscale(pmul(Nv, NK), sign)
    return LoopPolys(A, B, psub(A, B), D, Nv, Nd, NK, DK)


def _as_rows(p, n: int) -> np.ndarray:
    return np.atleast_2d(stack(p, n))


def _cols(C: np.ndarray) -> list:
    return [C[:, j] for j in range(C.shape[1])]


@dataclass(frozen=True)
class ClosedLoop:
    """A tube (or batch of tubes) in feedback with a controller.

    Parameters
    ----------
    tube : Tube
        The plant the loop acts on (perturbed or nominal; possibly batched).
    controller : Rational
        ``K(s)`` with numpy coefficients, usually
        :func:`model.controller.controller` of the *nominal* tube.
    sign : {+1, -1}
        Feedback sign, ``q = r + sign K(s) v2``. Required: the paper prints
        -1 but only +1 stabilises its design.
    """

    tube: Tube
    controller: Rational
    sign: int
    _p: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        # python-control systems at the edge (pmbc.model.as_tube / as_rational)
        object.__setattr__(self, "tube", as_tube(self.tube))
        object.__setattr__(self, "controller", as_rational(self.controller))
        if not isinstance(self.tube, Tube):
            raise ValueError(f"tube must be a Tube, got {type(self.tube).__name__}")
        if not isinstance(self.controller, Rational):
            raise ValueError(
                f"controller must be a Rational (e.g. model.controller(design, nominal)), "
                f"got {type(self.controller).__name__}"
            )
        if isinstance(self.sign, (bool, np.bool_)):
            raise ValueError(f"sign must be +1 or -1, got the boolean {self.sign!r}")
        check_choice("sign", self.sign, (1, -1))
        object.__setattr__(self, "sign", int(self.sign))
        n_t = self.tube.batch_size
        try:
            NK0 = stack(self.controller.num)
            stack(self.controller.den)  # only to reject a non-numeric denominator here
        except ValueError as exc:
            raise ValueError(f"controller coefficients are not numeric: {exc}") from None
        n_k = NK0.shape[0] if NK0.ndim == 2 else None
        if n_t is not None and n_k is not None and n_t != n_k:
            raise ValueError(f"the tube batch has {n_t} samples but the controller batch has {n_k}")
        n = n_t or n_k or 1
        tf = tube_tf(self.tube)
        D, Nv, Nd = (_as_rows(tf.den, n), _as_rows(tf.num_v, n), _as_rows(tf.num_d, n))
        # one controller for the whole batch (the usual sweep) stays one row: its coefficients
        # enter the loop polynomials as scalars and its response is evaluated once
        m = n if n_k is not None else 1
        NK1, DK1 = _as_rows(self.controller.num, m), _as_rows(self.controller.den, m)
        ctrl = _cols if n_k is not None else (lambda C: list(C[0]))
        lp = loop_polys(_cols(D), _cols(Nv), _cols(Nd), ctrl(NK1), ctrl(DK1), float(self.sign))
        char = stack(lp.char, n)
        w_ref = np.broadcast_to(np.asarray(self.tube.resonance_rad_s, float), (n,)).copy()
        NK, DK = (np.repeat(C, n // C.shape[0], axis=0) for C in (NK1, DK1))  # per row, as the other blocks
        object.__setattr__(self, "_p", dict(
            n=n, batched=(n_t is not None or n_k is not None), D=D, Nv=Nv, Nd=Nd, NK=NK, DK=DK,
            NK1=NK1, DK1=DK1, lp=lp, char=char, w_ref=w_ref,
        ))

    # ------------------------------------------------------------------ shape
    @property
    def batch_size(self) -> int | None:
        """Number of loops in the batch, or None for a single (unbatched) loop.

        Returns
        -------
        int or None
            ``n`` when the tube or controller was given as a batch (every
            per-loop result is then an ``(n, ...)`` array), else None.
        """
        return self._p["n"] if self._p["batched"] else None

    def _out(self, v):
        if self._p["batched"]:
            return v
        x = v[0] if np.ndim(v) else v
        return x.item() if isinstance(x, np.generic) else x  # i10: plain bool/float for one loop

    # ------------------------------------------------------------ polynomials
    def _rows(self, output: str) -> tuple[np.ndarray, np.ndarray]:
        num, den = self._p["lp"].ratio(output)
        n = self._p["n"]
        return stack(num, n), (self._p["char"] if den is self._p["lp"].char else stack(den, n))

    def transfer(self, output: str) -> Rational:
        """Closed-loop (or open-loop) transfer function named by ``output``.

        ``"d"``/``"v2"``: r -> tip displacement / sensor voltage; ``"S"``: r ->
        q; ``"KS"``: sensor noise -> q; ``"L"``: loop gain ``-sign K G_v``;
        ``"open_d"``/``"open_v2"``: the tube alone; ``"K"``: the controller.
        Coefficients are ``(n,)`` arrays for a batch.
        """
        num, den = self._rows(output)
        pick = (lambda C: [C[:, j] for j in range(C.shape[1])]) if self._p["batched"] else (lambda C: list(C[0]))
        return Rational.of(pick(num), pick(den))

    def to_control(self, output: str = "d", index: int | None = None):
        """One transfer function as ``control.TransferFunction`` (pick ``index`` in a batch)."""
        H = self.transfer(output)
        return to_tf(H.num, H.den, index=index if self._p["batched"] else None)

    def freqresp(self, output: str, w_rad_s) -> np.ndarray:
        """Complex frequency response at ``w_rad_s`` (1-D), shape ``(n, m)`` or ``(m,)``."""
        return self.freqresps((output,), w_rad_s)[output]

    def freqresps(self, outputs, w_rad_s) -> dict[str, np.ndarray]:
        """Several frequency responses at once, from one evaluation of the five
        building blocks (tube numerators and denominator, controller) at ``s = j w``,
        combined by the same :func:`loop_polys` as the polynomials."""
        w = np.asarray(w_rad_s, dtype=float)
        if w.ndim != 1 or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError("w_rad_s must be a 1-D array of finite, non-negative frequencies in rad/s")
        for o in outputs:
            check_choice("output", o, OUTPUTS)
        p = self._p
        n, sign = p["n"], float(self.sign)
        out = {o: np.empty((n, w.size), dtype=complex) for o in outputs}
        # the powers (j w)^k once per degree, not once per block and building block: making the
        # tables was 40 % of this call (outputs d, S, open_d; 2048 loops, 64 harmonics: 5.4 -> 3.0 ms)
        powers: dict[int, np.ndarray] = {}
        jw = lambda C: _polyval_jw(C, w, powers)  # noqa: E731
        K = [jw(p[k]) for k in ("NK1", "DK1")]  # one row for a batch, or one per row
        # blocks of rows: the temporaries of a block stay in the cache and in memory the allocator
        # reuses, where whole-batch ones (2 MB each for 2048 x 64) cost a page fault per 4 kB
        # each time they are made, about as much as the arithmetic; every value is the same
        step = max(1, _BLOCK_VALUES // max(w.size, 1))
        for lo in range(0, n, step):
            rows = slice(lo, min(lo + step, n))
            Kb = [H if H.shape[0] == 1 else H[rows] for H in K]
            # the blocks' values at s = j w as degree-0 polynomials: the same loop formula
            lp = loop_polys(*([jw(p[k][rows])] for k in ("D", "Nv", "Nd")), *([H] for H in Kb), sign)
            with np.errstate(divide="ignore", invalid="ignore"):
                for o in outputs:
                    num, den = lp.ratio(o)
                    out[o][rows] = num[0] / den[0]  # the controller alone (one row) is broadcast
        return out if p["batched"] else {o: H[0] for o, H in out.items()}

    # ------------------------------------------------------------------ poles
    def _poles_rows(self) -> np.ndarray:
        p = self._p
        if "poles" not in p:
            w_ref = p["w_ref"]
            z = roots_rows(_scaled(p["char"], w_ref))
            p["poles"] = z * w_ref[:, None]
        return p["poles"]

    @property
    def poles(self) -> np.ndarray:
        """Closed-loop poles (rad/s): ``(n, deg)`` for a batch, ``(deg,)`` otherwise."""
        return self._out(self._poles_rows())

    @property
    def stable(self):
        """Stability verdict from the closed-loop poles (bool or bool array)."""
        return self._out(self._stable_rows())

    def _stable_rows(self) -> np.ndarray:
        P = self._poles_rows()
        with np.errstate(invalid="ignore"):
            ok = np.all(P.real < -STABILITY_TOL * self._p["w_ref"][:, None], axis=1)
        return ok & np.all(np.isfinite(P), axis=1)

    def margins(self, skew: float = 0.0, raw: bool = False) -> AllMargins:
        """Every crossover and margin of ``L = -sign K G_v``; see :func:`pmbc.model.margins.margins`.

        Uses the tube's bending frequency as the frequency scale, so the
        headline figures equal those of :meth:`metrics`.
        """
        return margins(self.transfer("L"), skew=skew, raw=raw, w_ref=self._p["w_ref"])

    # ---------------------------------------------------------------- metrics
    def metrics(self, extended: bool = True) -> LoopMetrics:
        """Poles, stability, damping and all five margins, vectorised over the batch.

        Parameters
        ----------
        extended : bool
            Also compute ``controller_effort`` (one more peak search). With
            False it is None: not computed, which is what the Monte-Carlo hot
            path wants. Both damping figures are always computed.
        """
        p = self._p
        n, w_ref = p["n"], p["w_ref"]
        P = self._poles_rows()
        stable = self._stable_rows()
        with np.errstate(invalid="ignore", divide="ignore"):
            zeta = np.min(np.where(np.abs(P) > 0, -P.real / np.abs(P), 1.0), axis=1)
        D = p["D"]
        pk_od = np.broadcast_to(g_dq_peak(self.tube)[0], (n,))  # all-frequency peak (closed form)
        num_d, char = self._rows("d")
        num_S = self._rows("S")[0]
        # 1 - L = (A + B)/A: the characteristic polynomial of the opposite sign
        lp = p["lp"]
        num_dm = stack(loop_polys(lp.D, lp.Nv, lp.Nd, lp.NK, lp.DK, -float(self.sign)).char, n)
        nums = [num_d, num_S, num_dm] + ([self._rows("KS")[0]] if extended else [])
        peaks = peak_gains(nums, char, w_ref, poles=P)
        (pk_cd, w_cd), (pk_S, w_S), (pk_dm, w_dm) = peaks[:3]
        e = self.tube.empirical
        res_d, res_v = resonance_damping([p["Nd"], p["Nv"]], D, [num_d, self._rows("v2")[0]], char, P,
                                         e.a1, e.a2, open_peaks=[g_dq_peak(self.tube), None])
        with np.errstate(divide="ignore", invalid="ignore"):
            peak_change = 20 * np.log10(pk_od / pk_cd)
            dc = 20 * np.log10(np.abs((num_d[:, -1] / char[:, -1]) / (p["Nd"][:, -1] / D[:, -1])))
        num_L, den_L = self._rows("L")
        m = loop_margins(num_L, den_L, w_ref, stable, pk_S, pk_dm, w_S, w_dm)

        def nan_unstable(v):
            return self._out(np.where(stable, v, np.nan))

        effort = nan_unstable(peaks[3][0]) if extended else None
        margins = Margins(**{f.name: self._out(getattr(m, f.name)) for f in fields(m)})
        return LoopMetrics(
            sign=self.sign,
            stable=self._out(stable),
            max_real_pole=self._out(np.max(P.real, axis=1)),
            damping_ratio=self._out(zeta),
            damping_db=nan_unstable(res_d.damping_db),
            damping_v2_db=nan_unstable(res_v.damping_db),
            peak_open_hz=self._out(res_d.open_w_rad_s / (2 * np.pi)),
            peak_closed_hz=nan_unstable(w_cd / (2 * np.pi)),
            dc_gain_change_db=nan_unstable(dc),
            peak_gain_change_db=nan_unstable(peak_change),
            controller_effort=effort,
            margins=margins,
        )


def _polyval_jw(C: np.ndarray, w: np.ndarray, powers: dict | None = None) -> np.ndarray:
    """Rows of ``C`` at ``s = j w``: one real matrix product with a table of powers.

    The table's real and imaginary parts are interleaved columns (the memory
    layout of a complex array), so the real product *is* the complex result
    (a view, no combining pass). ``powers``: tables already made for these
    ``w``, by degree (filled with this one's).
    """
    d = C.shape[1] - 1
    V = None if powers is None else powers.get(d)
    if V is None:
        V = (1j * w[None, :]) ** np.arange(d, -1, -1)[:, None]
        if powers is not None:
            powers[d] = V
    return (np.ascontiguousarray(C, dtype=float) @ V.view(float)).view(complex)


def _scaled(C: np.ndarray, w_ref: np.ndarray) -> np.ndarray:
    """Rows of ``p(w_ref z)`` in ``z`` (well-conditioned companion matrices)."""
    return C * _powers(w_ref, C.shape[1] - 1)
