"""Both loops closed over a batch of tubes: poles, transfers, margins and metrics."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from .._checks import check_choice, json_safe
from ..loop import STABILITY_TOL, ClosedLoop
from ..margins import Margins, loop_margins, peak_gains
from ..params import Tube
from ..poly import Rational, pscale_s, roots_rows, stack
from ..scan import Scan
from .margin import multiloop_disk_margin
from .structure import OuterLoop, _cols, _jw, _pad_same, _rows, outer_polys, two_loop_polys


@dataclass(frozen=True)
class TwoLoopMetrics:
    """Figures of a two-loop structure (scalars or ``(n,)`` arrays).

    Attributes
    ----------
    stable : both loops closed: every pole of ``char`` strictly in the left half plane.
    max_real_pole : largest real part of those poles (rad/s).
    inner_stable : the damping loop alone (outer open) is stable.
    damping_db : the inner loop's tip-peak reduction (:class:`model.LoopMetrics`), NaN if
        the inner loop alone is unstable.
    inner, outer : :class:`model.Margins` of each loop broken with the other closed (NaN
        where ``stable`` is False).
    disk_margin_multiloop : symmetric multi-loop disk margin (module notes), NaN if unstable.
    disk_margin_multiloop_hz : where its ``mu`` peaks.
    peak_noise_gain : ``max |n_d -> q|`` (charge per unit tip-sensor noise), NaN if unstable.
    """

    stable: Any
    max_real_pole: Any
    inner_stable: Any
    damping_db: Any
    inner: Margins
    outer: Margins
    disk_margin_multiloop: Any
    disk_margin_multiloop_hz: Any
    peak_noise_gain: Any

    def to_dict(self) -> dict:
        """JSON-safe dict; the margins of each loop as nested dicts."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("inner", "outer")}
        for loop in ("inner", "outer"):
            m = getattr(self, loop)
            out[loop] = {f.name: getattr(m, f.name) for f in fields(m)}
        return json_safe(out)


#: Named transfer functions of :meth:`TwoLoop.transfer`.
TRANSFERS = ("u_d", "fd_d_c", "u_q", "fd_q_c", "noise_v_q", "noise_d_q", "L_outer", "L_inner")
_TRANSFER_KEYS = {"u_d": ("d_ff", "char"), "fd_d_c": ("d_c", "char"), "u_q": ("q_ff", "char"),
                  "fd_q_c": ("q_c", "char"), "noise_v_q": ("noise_v_q", "char"),
                  "noise_d_q": ("noise_d_q", "char"), "L_outer": ("L_outer", "L_outer_den"),
                  "L_inner": ("L_inner", "L_inner_den")}


@dataclass(frozen=True)
class TwoLoop:
    """A tube (or batch) with the damping loop ``K`` on v2 and the tracking loop ``C`` on d.

    Parameters
    ----------
    tube : Tube
        The plant (single or batched).
    controller : Rational
        Inner ``K(s)`` with numpy coefficients (:func:`model.controller`).
    outer : OuterLoop
        The tracking controller ``C(s)``.
    sign : {+1, -1}
        Inner feedback sign, ``q = u + sign K v2`` (as :class:`model.ClosedLoop`).
    """

    tube: Tube
    controller: Rational
    outer: OuterLoop
    sign: int
    _p: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        # the inner loop validates tube, controller and sign and gives the shared blocks
        inner = ClosedLoop(self.tube, self.controller, self.sign)
        if not isinstance(self.outer, OuterLoop):
            raise ValueError(f"outer must be an OuterLoop, got {type(self.outer).__name__}")
        object.__setattr__(self, "sign", inner.sign)
        ip = inner._p
        n = ip["n"]
        Nc, Dc = outer_polys(self.outer.family, self.outer.k_i, self.outer.k_p, self.outer.rolloff_rad_s)
        Nc, Dc = _rows(Nc, n), _rows(Dc, n)
        blocks = {k: ip[k] for k in ("D", "Nv", "Nd", "NK", "DK")}
        polys = two_loop_polys(*(_cols(blocks[k]) for k in ("D", "Nv", "Nd", "NK", "DK")),
                               _cols(Nc), _cols(Dc), self.sign)
        polys = {k: stack(v, n) for k, v in polys.items()}
        object.__setattr__(self, "_p", dict(n=n, batched=ip["batched"], inner=inner, Nc=Nc, Dc=Dc,
                                            w_ref=ip["w_ref"], polys=polys, **blocks))

    @property
    def batch_size(self) -> int | None:
        """Number of tubes of a batch, None for one tube."""
        return self._p["n"] if self._p["batched"] else None

    @property
    def inner(self) -> ClosedLoop:
        """The damping loop alone (outer loop open)."""
        return self._p["inner"]

    def _out(self, v):
        return v if self._p["batched"] else (v[0] if np.ndim(v) else v)

    def polynomials(self, name: str) -> np.ndarray:
        """Stacked coefficients ``(n, deg + 1)`` of one polynomial of :func:`two_loop_polys`."""
        return self._p["polys"][name]

    def transfer(self, name: str) -> Rational:
        """Named transfer function (:data:`TRANSFERS`); batched coefficients are ``(n,)`` arrays.

        ``u_d``/``u_q``: feedforward input ``u`` -> tip / charge; ``fd_d_c``/``fd_q_c``:
        reference -> tip / charge through ``C``; ``noise_v_q``/``noise_d_q``: sensor noise
        -> charge; ``L_outer``/``L_inner``: loop gains broken one at a time.
        """
        check_choice("name", name, TRANSFERS)
        nk, dk = _TRANSFER_KEYS[name]
        num, den = self._p["polys"][nk], self._p["polys"][dk]
        pick = _cols if self._p["batched"] else (lambda C: list(C[0]))
        return Rational.of(pick(num), pick(den))

    def to_control(self, name: str, index: int | None = None):
        """One transfer function as ``control.TransferFunction``."""
        from ..poly import to_tf

        H = self.transfer(name)
        return to_tf(H.num, H.den, index=index if self._p["batched"] else None)

    def blocks_jw(self, w_rad_s) -> dict[str, np.ndarray]:
        """The seven building blocks ``D, Nv, Nd, NK, DK, Nc, Dc`` at ``s = j w``, each ``(n, m)``."""
        w = np.asarray(w_rad_s, dtype=float)
        if w.ndim != 1 or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError("w_rad_s must be a 1-D array of finite, non-negative frequencies in rad/s")
        return {k: _jw(self._p[k], w) for k in ("D", "Nv", "Nd", "NK", "DK", "Nc", "Dc")}

    def reference_response(self, feedforward: np.ndarray, scan: Scan) -> tuple[np.ndarray, np.ndarray]:
        """``f_d -> d`` and ``f_d -> q`` at the scan harmonics for a harmonic feedforward ``F_k``.

        Returns ``(H_d, H_q)``, each ``(n, n_h)``.
        """
        b = self.blocks_jw(scan.harmonic_rad_s)
        char = b["Dc"] * (b["D"] * b["DK"] - self.sign * b["Nv"] * b["NK"]) + b["Nc"] * b["Nd"] * b["DK"]
        drive = b["Dc"] * feedforward + b["Nc"]
        with np.errstate(divide="ignore", invalid="ignore"):
            return b["Nd"] * b["DK"] * drive / char, b["D"] * b["DK"] * drive / char

    # ------------------------------------------------------------------ poles
    def _poles_rows(self) -> np.ndarray:
        p = self._p
        if "poles" not in p:
            w_ref = p["w_ref"]
            C = p["polys"]["char"]
            p["poles"] = roots_rows(stack(pscale_s(_cols(C), w_ref), p["n"])) * w_ref[:, None]
        return p["poles"]

    @property
    def poles(self) -> np.ndarray:
        """Poles of both loops closed (rad/s), ``(n, deg)`` or ``(deg,)``."""
        return self._out(self._poles_rows())

    def _stable_rows(self) -> np.ndarray:
        P = self._poles_rows()
        with np.errstate(invalid="ignore"):
            ok = np.all(P.real < -STABILITY_TOL * self._p["w_ref"][:, None], axis=1)
        return ok & np.all(np.isfinite(P), axis=1)

    @property
    def stable(self):
        """Stability verdict of both loops closed, from the poles."""
        return self._out(self._stable_rows())

    # ---------------------------------------------------------------- margins
    def _margins(self, num: np.ndarray, den: np.ndarray, stable: np.ndarray, P: np.ndarray) -> Margins:
        pn, pd = _pad_same(num, den)
        char = pn + pd  # == polys["char"] (module notes), as padded rows
        (pk_S, w_S), (pk_h, w_h) = peak_gains([pd, pd - pn], char, self._p["w_ref"], poles=P)
        # unpadded: a zero leading coefficient would make the crossover polynomials degenerate
        return loop_margins(num, den, self._p["w_ref"], stable, pk_S, pk_h, w_S, w_h)

    def metrics(self) -> TwoLoopMetrics:
        """Poles, stability, the margins of each loop and the multi-loop disk margin (batched)."""
        p = self._p
        P = self._poles_rows()
        stable = self._stable_rows()
        pl = p["polys"]
        inner_m = self._margins(pl["L_inner"], pl["L_inner_den"], stable, P)
        outer_m = self._margins(pl["L_outer"], pl["L_outer_den"], stable, P)
        im = self.inner.metrics(extended=False)
        (pk_n, _), = peak_gains([pl["noise_d_q"]], pl["char"], p["w_ref"], poles=P)
        dm, dm_w = multiloop_disk_margin(self, P)

        def nan_unstable(v):
            return self._out(np.where(stable, v, np.nan))

        def out_m(m):
            return Margins(**{f.name: self._out(getattr(m, f.name)) for f in fields(m)})

        return TwoLoopMetrics(
            stable=self._out(stable),
            max_real_pole=self._out(np.max(P.real, axis=1)),
            inner_stable=im.stable,
            damping_db=im.damping_db,
            inner=out_m(inner_m),
            outer=out_m(outer_m),
            disk_margin_multiloop=nan_unstable(dm),
            disk_margin_multiloop_hz=nan_unstable(dm_w / (2 * np.pi)),
            peak_noise_gain=nan_unstable(pk_n),
        )


