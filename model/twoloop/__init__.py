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

from .closed import TRANSFERS, TwoLoop, TwoLoopMetrics
from .margin import multiloop_disk_margin
from .structure import FAMILIES, FAMILY_PARAMS, OuterLoop, outer_polys, two_loop_polys
from .tracking import TrackingDesign, tracking_samples

__all__ = ["FAMILIES", "OuterLoop", "outer_polys", "two_loop_polys", "TwoLoop", "TwoLoopMetrics",
           "TrackingDesign", "tracking_samples", "multiloop_disk_margin",
           "FAMILY_PARAMS", "TRANSFERS"]
