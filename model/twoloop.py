"""The two-loop tracking structure: PMBC damping loop on v2, tracking loop on the tip sensor.

Signals (one tube, two outputs ``v2 = G_v q`` and ``d = G_d q``)::

    q = u + sign K(s) v2                      inner (damping) loop, model.ClosedLoop's sign
    u = F f_d + C(s) (f_d - d)                outer (tracking) loop and feedforward

``C(s) = Nc/Dc`` is the outer controller (:class:`OuterLoop`, charge per unit
of tip error) and ``F`` the harmonic feedforward: ``F = 1/T_inner,nom(j w_k)``
at every scan harmonic, with ``T_inner,nom = Nd DK / char_i`` the nominal
inner closed loop from ``u`` to ``d`` (eq. 5 applied to the closed loop).

With ``G_v = Nv/D``, ``G_d = Nd/D``, ``K = NK/DK``::

    char_i = D DK - sign Nv NK                         inner loop alone (model.ClosedLoop)
    char   = Dc char_i + Nc Nd DK                      both loops closed
    u   -> d : Nd DK Dc / char        f_d -> d via C : Nd DK Nc / char
    u   -> q : D DK Dc / char         f_d -> q via C : D DK Nc / char
    n_v -> q : sign NK D Dc / char    (noise on the v2 sensor)
    n_d -> q : -D DK Nc / char        (noise on the tip sensor)

so ``f_d -> d = (Nd DK (Dc F + Nc)) / char`` at the harmonics, and the
tracking error is ``e_k = a_k (T_inner F - 1) / (1 + C T_inner)``: the
feedforward's model error times the outer loop's sensitivity. With
``C = 0`` (``Nc = 0``, ``Dc = 1``) every polynomial is that of
:class:`model.ClosedLoop`.

Loops broken one at a time (negative-feedback form ``L``, the other loop
closed); both have ``num_L + den_L == char`` exactly:

- outer, broken at the tip-error input of ``C``: ``L_o = C T_inner =
  Nc Nd DK / (Dc char_i)``;
- inner, broken at the v2 input of ``K``: ``L_i = -sign K G_v / (1 + C G_d)
  = -sign NK Nv Dc / (DK (D Dc + Nc Nd))``.

Multi-loop disk margin (Seiler, Packard & Gahinet 2020, symmetric disk,
``sigma = 0``): independent complex perturbations ``y_i -> (1 + delta_i) y_i``
at both sensor outputs (v2 and d) at once, with every ``delta_i`` in the
disk of size ``alpha``. The loop stays stable for all of them iff
``alpha < 1 / max_w mu(S - I/2)``, ``S = (I + L)^-1`` the 2x2 output
sensitivity, ``L = P Kn`` with ``P = [G_v; G_d]`` and ``Kn = [-sign K, C]``,
``mu`` for a diagonal complex structure. For a 2x2 matrix ``mu`` equals its
D-scaled upper bound (fewer than four complex blocks), in closed form:
``mu^2 = (F + sqrt(F^2 - 4|det M|^2))/2`` with ``F = |a|^2 + |e|^2 + 2|b||c|``.
It is maximised over a log grid of eight decades plus the closed-loop pole
frequencies, refined by golden section, so it errs high (on the safe side of
the reported peak it can only miss, never add).

Every polynomial formula (:func:`outer_polys`, :func:`two_loop_polys`) uses
only ``+ - *`` on coefficients: "any scalar" (float, numpy batch, CasADi).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from ._checks import check_choice, check_real, json_safe
from .controller import Design, controller
from .loop import STABILITY_TOL, ClosedLoop
from .margins import Margins, loop_margins, peak_gains
from .params import Tube
from .poly import Rational, padd, pmul, polyval_rows, pscale, pscale_s, roots_rows, stack
from .scan import Scan, Tracking, harmonic_response, tracking_metrics, triangle_harmonics

__all__ = ["FAMILIES", "OuterLoop", "outer_polys", "two_loop_polys", "TwoLoop", "TwoLoopMetrics",
           "TrackingDesign", "tracking_samples", "multiloop_disk_margin"]

#: Outer-controller families: ``none`` (C = 0), ``integral`` ``k_i/s`` and ``pi``
#: ``(k_p s + k_i) w_r / (s (s + w_r))`` (PI with a first-order roll-off at ``w_r`` rad/s).
FAMILIES = ("none", "integral", "pi")
#: Parameters of each family.
FAMILY_PARAMS = {"none": (), "integral": ("k_i",), "pi": ("k_i", "k_p", "rolloff_rad_s")}


def outer_polys(family: str, k_i: Any = 0.0, k_p: Any = 0.0, rolloff_rad_s: Any = 1.0) -> tuple[list, list]:
    """Numerator and denominator of ``C(s)`` for a family, over any scalar.

    ``none``: ``0/1``; ``integral``: ``k_i/s``; ``pi``:
    ``(k_p s + k_i) w_r / (s^2 + w_r s)``.
    """
    check_choice("family", family, FAMILIES)
    if family == "none":
        return [0.0], [1.0]
    if family == "integral":
        return [k_i], [1.0, 0.0]
    return [k_p * rolloff_rad_s, k_i * rolloff_rad_s], [1.0, rolloff_rad_s, 0.0]


@dataclass(frozen=True)
class OuterLoop:
    """The tracking controller ``C(s)`` on the tip error ``f_d - d``.

    Parameters
    ----------
    family : {"none", "integral", "pi"}
        See :data:`FAMILIES`.
    k_i : float
        Integral gain (charge per unit tip error per second), > 0 for
        ``integral`` and ``pi``.
    k_p : float
        Proportional gain (``pi`` only), >= 0.
    rolloff_rad_s : float
        Roll-off pole ``w_r`` (``pi`` only), > 0 and above the PI corner
        ``k_i / k_p`` (where the integrator hands over to the proportional
        part), else the "PI" is an integrator with a lag.
    """

    family: str = "integral"
    k_i: float = 0.0
    k_p: float = 0.0
    rolloff_rad_s: float = 1.0

    def __post_init__(self):
        check_choice("family", self.family, FAMILIES)
        s = object.__setattr__
        if self.family == "none":
            for name in ("k_i", "k_p"):
                if getattr(self, name) != 0.0:
                    raise ValueError(f"{name} = {getattr(self, name)!r} is not allowed for family 'none' (C = 0); "
                                     "use family 'integral' or 'pi'")
            return
        s(self, "k_i", check_real("k_i", self.k_i, lo=0.0))
        if self.family == "integral":
            if self.k_p != 0.0:
                raise ValueError(f"k_p = {self.k_p!r} is not allowed for family 'integral'; use family 'pi'")
            return
        s(self, "k_p", check_real("k_p", self.k_p, lo=0.0, lo_open=False))
        s(self, "rolloff_rad_s", check_real("rolloff_rad_s", self.rolloff_rad_s, lo=0.0))
        if self.k_p > 0 and self.rolloff_rad_s <= self.k_i / self.k_p:
            raise ValueError(
                f"rolloff_rad_s = {self.rolloff_rad_s!r} is not allowed; it must be above the PI corner "
                f"k_i/k_p = {self.k_i / self.k_p:.6g} rad/s (a roll-off below the integrator's corner)")

    @property
    def params(self) -> dict:
        """The family's parameters by name."""
        return {n: getattr(self, n) for n in FAMILY_PARAMS[self.family]}

    @property
    def rational(self) -> Rational:
        """``C(s)`` with float coefficients."""
        return Rational.of(*outer_polys(self.family, self.k_i, self.k_p, self.rolloff_rad_s))

    def to_dict(self) -> dict:
        """JSON-safe ``{family, params, num, den}`` (``C(s)`` coefficients, highest power first)."""
        C = self.rational
        return json_safe({"family": self.family, "params": self.params, "num": list(C.num), "den": list(C.den)})


def two_loop_polys(D, Nv, Nd, NK, DK, Nc, Dc, sign) -> dict[str, list]:
    """Every polynomial of the two-loop structure (module notes), over any scalar.

    Returns a dict of coefficient lists: ``char_i``, ``char``, ``d_ff``
    (``u -> d`` numerator), ``d_c`` (``f_d -> d`` through ``C``), ``q_ff``,
    ``q_c``, ``noise_v_q``, ``noise_d_q``, ``L_outer`` / ``L_outer_den`` and
    ``L_inner`` / ``L_inner_den``.
    """
    sg = float(sign)
    NdDK = pmul(Nd, DK)
    DDK = pmul(D, DK)
    char_i = padd(DDK, pscale(pmul(Nv, NK), -sg))
    char = padd(pmul(Dc, char_i), pmul(Nc, NdDK))
    return {
        "char_i": char_i,
        "char": char,
        "d_ff": pmul(NdDK, Dc),
        "d_c": pmul(NdDK, Nc),
        "q_ff": pmul(DDK, Dc),
        "q_c": pmul(DDK, Nc),
        "noise_v_q": pscale(pmul(pmul(NK, D), Dc), sg),
        "noise_d_q": pscale(pmul(DDK, Nc), -1.0),
        "L_outer": pmul(Nc, NdDK),
        "L_outer_den": pmul(Dc, char_i),
        "L_inner": pscale(pmul(pmul(NK, Nv), Dc), -sg),
        "L_inner_den": pmul(DK, padd(pmul(D, Dc), pmul(Nc, Nd))),
    }


def _cols(C: np.ndarray) -> list:
    return [C[:, j] for j in range(C.shape[1])]


def _rows(p, n: int) -> np.ndarray:
    return np.atleast_2d(stack(p, n))


def _jw(C: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Rows of ``C`` at ``s = j w``, ``(n, m)`` (powers table, two real products)."""
    d = C.shape[1] - 1
    V = (1j * w[None, :]) ** np.arange(d, -1, -1)[:, None]
    return C @ V.real + 1j * (C @ V.imag)


def _pad_same(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w = max(A.shape[1], B.shape[1])
    pa = np.zeros((A.shape[0], w))
    pb = np.zeros((B.shape[0], w))
    pa[:, w - A.shape[1]:] = A
    pb[:, w - B.shape[1]:] = B
    return pa, pb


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
        from .poly import to_tf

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

    See the module notes for the definition. Rows are not checked for
    stability here (:meth:`TwoLoop.metrics` masks unstable ones).
    """
    p = loop._p
    w_ref = p["w_ref"]
    P = loop._poles_rows() if poles is None else poles
    with np.errstate(invalid="ignore"):
        wp = np.abs(P.imag) / w_ref[:, None]
    wp = np.where(np.isfinite(wp) & (wp > 0), wp, 1.0)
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

    Returns ``(n,)`` arrays: ``stable``, ``max_real_pole``, ``damping_db`` (inner
    loop), the :class:`model.Tracking` fields (NaN where unstable), and with
    ``margins`` the inner/outer margins (``inner_<field>``, ``outer_<field>``)
    and ``disk_margin_multiloop``.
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

