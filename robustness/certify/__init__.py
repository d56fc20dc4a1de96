"""Certified robust stability margin over the uncertainty box (zero exclusion, branch and bound).

Monte-Carlo and the differential-evolution search find unstable tubes; they
never prove that there are none. This module answers ``robstab``'s question
for pmbc's own uncertainty model, with bounds that are guarantees:

    "every tube in the box scaled by k < lower about its nominal point gives a
    stable loop; the tube ``destabilising`` (at scaling ``upper``) does not,
    by its closed-loop poles".

Scaled box
----------
Each uncertain parameter has an interval ``[lo, hi]`` (the support of its
distribution; the +-3 sigma quantiles of unbounded ones, as in
:mod:`~robustness.worst_case`) and a nominal value ``x0`` inside it (the
unperturbed tube: factor 1, the nominal tube's piston pole; the interval's
centre when that lies outside, the geometric centre for log-scale
parameters). The box scaled by ``k`` is ``[x0 - k (x0 - lo), x0 + k (hi - x0)]``,
and for a parameter with a log-type distribution (log-uniform, log-normal)
the same map acts on ``log x``: ``[x0 (lo/x0)^k, x0 (hi/x0)^k]``. In the
coordinates ``u_i`` with ``x_i = x0 + u_i (hi - x0)`` (``u_i >= 0``) or
``x0 + u_i (x0 - lo)`` (``u_i < 0``) (log-scale alike), the scaled box is
the cube ``max_i |u_i| <= k``, and the scaling of a tube is ``rho = max_i |u_i|``.
The robust stability margin is ``k* = inf { rho(p) : loop(p) unstable }``.

Method (lower bound)
--------------------
The closed-loop characteristic polynomial ``char(s; p) = D DK - sign Nv NK``
(:class:`model.ClosedLoop`; for a :class:`model.TrackingDesign`, that of both
loops closed, ``Dc char_i + Nc Nd DK`` of :class:`model.TwoLoop`, with the
same structure since both controllers are fixed) has coefficients that are
polynomials in the uncertain parameters. Written in ``z = (delta lambda, lambda^2, alpha_true,
gamma, f)`` (damping x resonance factor, squared resonance factor, true
piston pole, gain factor, feedthrough factor) they are *multilinear*:
``Tube.perturbed`` makes ``a1 = delta lambda a1_0``, ``a2 = lambda^2 a2_0``,
``K = gamma lambda^2 K_0``, ``d = gamma f d_0``, and eqs. (3)/(4) and the
loop are affine in each of them separately. This module does not rely on a
second copy of those formulas: it evaluates the model itself
(``Tube.perturbed`` and ``ClosedLoop``) at the ``2^m`` vertices of a
reference box in ``z`` (the image of the largest scaled box searched),
represents the coefficients by multilinear interpolation of those vertex
values, and *checks* the structure at random interior points (relative
agreement 1e-9, else :class:`CertificationError`).

A loop leaves stability only when a root crosses the imaginary axis
(continuity of the roots in ``p`` while the degree is constant): at ``s = 0``
or at ``s = j w``. Over a cell (a sub-box of the ``u`` cube times a frequency
interval ``[w_lo, w_hi]``) a crossing is excluded as follows:

1. at a fixed frequency ``char(j w; p)`` is multilinear in ``z``, so its value
   set over the cell's ``z`` box lies in the convex hull of its ``2^m``
   vertex values (the mapping theorem); the ``z`` box of a ``u`` cell is the
   exact product of the (monotone) images of its parameter intervals, a
   superset of the cell's image;
2. across the frequency interval, a second-order Taylor form about its centre
   ``w_c`` (half width ``h``) moves each vertex value by at most
   ``h |d/dw char(j w_c)| + h^2/2 max |d^2/dw^2 char|``; the second-derivative
   bound uses ``|coefficient|`` maxima over the vertices (attained there, by
   multilinearity);
3. 0 lies outside the value set if a direction ``theta`` exists with
   ``Re(e^{-j theta} v) > 0`` for every vertex value ``v`` minus those
   allowances. ``theta`` is a heuristic (the bisector of the vertex values'
   angular span), and any ``theta`` that passes is a proof.

The degree never drops: the leading coefficient (1 for pmbc's loops) keeps
one strict sign on every vertex, so over the whole box. Large frequencies are
excluded by the Fujiwara root bound ``|s| <= 2 max_k |a_{n-k}/a_n|^{1/k}``
(the last term with ``a_0/2``) with coefficient maxima over the vertices: no
root, hence no crossing, lies above it, so ``[0, w_max]`` is the whole axis.

Branch and bound, vectorised over cells: cells are split (along the
parameter or frequency direction that contributes most to the vertex spread
or the frequency allowance) in batches of the 4096 unresolved cells with the
smallest ``rho_min`` (the least scaling of any point of the cell), one numpy
pass per batch; excluded cells are dropped. Cells (or the parts of them)
beyond ``(1 - tol) upper`` need no proof and are set aside with their
``rho_min``. **lower** is the smallest ``rho_min`` of any cell not excluded
(or the searched extent). Every step only splits or removes cells, so
``lower`` never decreases from one pass to the next, and a tighter ``tol``
runs the same passes further: it never lowers the lower bound. Why it is a guarantee: suppose a tube ``p`` with
``rho(p) < lower`` were unstable. On the segment ``t u(p)``, ``t in [0, 1]``,
which stays inside the cube of half width ``rho(p)``, the roots move
continuously from the nominal loop (checked stable by its poles) to ``p``,
so some root crosses the axis at some ``t``, at a frequency ``|w| <= w_max``
(and at ``+|w|`` too: the coefficients are real). That point of the
``(u, w)`` domain has ``rho < lower``, so it lies in an excluded cell: a
contradiction.

Floating point: every vertex value is computed by the model in binary64;
interval ends are widened outward by a relative 1e-12 and every exclusion
test subtracts ``eps * sum_k |a_k| w^k`` with ``eps = max(1e-9, 100 x`` the
structure check's largest discrepancy``)`` (the rounding of the model's own
evaluation, of the interpolation with weights in [0, 1] and of the Horner
sums is far below that). The bounds are therefore sound up to that stated
relative accuracy of the model's arithmetic; they are not interval
arithmetic with directed rounding.

Method (upper bound)
--------------------
A concrete tube, verified unstable by the closed-loop poles of
:class:`model.ClosedLoop`: its verdict ``stable`` False *and* a pole at
``Re s > UNSTABLE_TOL w_ref`` (1e-6; the model's verdict alone also rejects
poles within 1e-10 w_ref left of the axis, which would put ``upper`` a hair
below the true ``k*``). Candidates: the vertices of a
ladder of scaled boxes and a scrambled Sobol set; then, during the branch and
bound, the far corner of each unresolved cell with the least ``rho_min``
(those cells close in on the crossing); each unstable candidate is pulled to
the stability boundary by bisection along its ray from the nominal point and
by a local search (:func:`scipy.optimize.minimize`, SLSQP: least ``rho``
subject to a non-negative largest real pole). ``upper`` is ``rho`` of the
best verified tube. The run stops when ``upper - lower <= tol * upper``
(status ``converged``), when no unstable tube exists up to the searched
extent (``certified_to_extent``: ``upper`` is None), or when the budget ends
(``budget``: both bounds still hold).

Assumptions: the nominal loop is stable (else status ``nominal_unstable``,
``lower = upper = 0``); the box keeps every tube physical (linear-scale
parameters stay positive and ``k0 > 0``; the searched extent is capped
accordingly); the loop's structure is the model's (a new parameter that
enters non-multilinearly fails the structure check loudly).

Stability here is strict (``Re s < 0``); the model's verdict asks
``Re s < -1e-10 w_ref``, a difference of no practical weight.
"""

from __future__ import annotations

from .box import STATUSES, UNSTABLE_TOL, BoxParameter, CertificationBox, CertificationError
from .document import METHOD, Certificate, certify, margin_summary
from .margin import StabilityMargin, stability_margin
from .worst import WORST_CASE_FIGURES, WorstCaseBound, worst_case_margins

__all__ = [
    "BoxParameter",
    "CertificationBox",
    "CertificationError",
    "StabilityMargin",
    "WorstCaseBound",
    "Certificate",
    "stability_margin",
    "worst_case_margins",
    "certify",
    "margin_summary",
    "STATUSES",
    "UNSTABLE_TOL",
    "WORST_CASE_FIGURES",
    "METHOD",
]
