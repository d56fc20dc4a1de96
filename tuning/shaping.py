"""Robust input shaping: one feedforward signal designed for a whole family of tubes (cvxpy).

Eq. (5) inverts one nominal model harmonic by harmonic, ``c_k = a_k / H_nom(j w_k)``;
it is exact on that model and only as good as the model on a drifted tube.
Here the coefficients ``c_k`` of the input (:class:`model.Feedforward`, the
sine-series convention of :mod:`model.scan`) are chosen to minimise, over a
set of training tubes ``H_i`` (open loop ``G_dq``, or a given closed loop's
reference-to-tip ``T_d``), one statistic of the per-tube rms error

    worst:  max_i e_i        mean:  (1/n) sum_i e_i
    cvar:   CVaR_beta = min_tau  tau + sum_i max(e_i - tau, 0) / ((1 - beta) n)

(Rockafellar-Uryasev: the mean of the worst ``(1 - beta)`` share), where the
output of tube ``i`` has harmonics ``y_ik = c_k H_i(j w_k)`` and, by Parseval,

    absolute:  e_i = ||y_i - a|| / (sqrt 2 A)
    shape:     e_i = ||y_i - g_i a|| / (sqrt 2 A),  g_i = <y_i, a> / <a, a>   (linear in c).

Shape error, convex form. The defined metric (:func:`model.feedforward.shape_figures`)
is ``s_i = ||y_i / g_i - a|| / (sqrt 2 A) = e_i / g_i``: the residual after
projecting out the target direction (``g_i`` is the exact least-squares gain,
an extra variable tied to ``c`` by a linear equality), divided by the gain.
That ratio is not convex, but it is invariant to the scale of ``c``, so the
scale is fixed by the linear constraints ``g_i >= 1`` on every training tube:
then ``e_i >= s_i`` for every tube, the optimum has ``min_i g_i = 1``, and the
convex objective is an upper bound of the metric's statistic, tight on the
tube of least gain and loose at most by the ratio ``max g / min g`` of the
training gains (a few per cent under resonance drift, which hardly moves the
static gain). After the solve the coefficients are rescaled so that
``min_i g_i = 1`` exactly (the shape errors do not change, and the rescaled
input meets every amplitude constraint the solved one met, since the
rescaling only shrinks it); the reported objective is then recomputed
exactly from the rescaled coefficients, as the metric itself.

Constraints, all linear or second-order-cone in ``c``, on the tube charge of
the *nominal* model (``c`` itself in open loop, ``c S_nom`` in closed loop),
at the scan's metric samples (the first half period suffices: odd harmonics
make ``q(t + T/2) = -q(t)``):

- ``peak_charge``: ``|q(t_m)| <= max_charge`` (or ``max_voltage * c_t``);
- ``peak_slew``: ``|dq/dt(t_m)| <= max_slew``;
- ``hf_rms``: the rms of the harmonics above ``hf_cutoff_hz`` is at most ``max_hf_rms``.

The problem is built from stacked matrices (no Python loop over tubes) and
solved by CLARABEL by default. For the worst-case objective an optional
working set (``ShapingSpec.working_set``) solves on the worst tubes only and
adds every tube that violates the subset's bound until none does: the same
optimum, much faster for large training sets. A solve that does not end ``optimal`` raises
:class:`ShapingError` carrying the status; an infeasible problem names the
bounds. :func:`verify_shaping` re-evaluates the design and eq. (5) on fresh
tubes with the model's exact steady-state evaluation.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
import scipy.sparse as sp

from pmbc import model
from pmbc.model.feedforward import Feedforward, shape_figures

# the spec and result types live in shaping_types; their public names stay importable from here
from .shaping_types import (_TOLERANCE_OPTIONS, ACTIVE_TOL, ERRORS, OBJECTIVES, ConstraintReport, Distribution,
                            ShapingError, ShapingResult, ShapingSpec, ShapingVerification)

__all__ = ["OBJECTIVES", "ERRORS", "ShapingSpec", "ShapingError", "ConstraintReport", "ShapingResult",
           "Distribution", "ShapingVerification", "design_shaping", "verify_shaping", "loop_responses"]

_ZERO_K = model.Rational.of([0.0], [1.0])


def loop_responses(tubes: model.Tube, scan: model.Scan, controller: model.Rational | None = None,
                   sign: int = 1) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Reference -> tip (and -> charge) responses of a tube batch at the scan harmonics.

    Parameters
    ----------
    tubes : model.Tube
        One tube or a batch.
    scan : model.Scan
        Supplies the harmonic frequencies.
    controller : model.Rational, optional
        The feedback controller; None for open loop.
    sign : int
        Feedback sign of the loop (+1 or -1).

    Returns
    -------
    tuple
        ``(H_d, H_S, stable)``: ``(n, n_h)`` complex arrays (``H_S`` None
        in open loop) and the stability verdict of each loop from its poles (the
        tube's own poles in open loop).
    """
    if not isinstance(tubes, model.Tube):
        raise ValueError(f"tubes must be a model.Tube (batched or single), got {type(tubes).__name__}")
    w = scan.harmonic_rad_s
    if controller is None:
        loop = model.ClosedLoop(tubes, _ZERO_K, 1)
        H = loop.freqresps(("open_d",), w)
        return np.atleast_2d(H["open_d"]), None, np.atleast_1d(loop.stable)
    loop = model.ClosedLoop(tubes, controller, sign)
    H = loop.freqresps(("d", "S"), w)
    return np.atleast_2d(H["d"]), np.atleast_2d(H["S"]), np.atleast_1d(loop.stable)


def _stack_tubes(tubes, scan, controller, sign):
    batches = [tubes] if isinstance(tubes, model.Tube) else list(tubes)
    if not batches:
        raise ValueError("no training tubes given")
    parts = [loop_responses(t, scan, controller, sign) for t in batches]
    Hd = np.concatenate([p[0] for p in parts])
    stable = np.concatenate([p[2] for p in parts])
    return Hd, stable


def _statistic(e: np.ndarray, objective: str, beta: float) -> float:
    """Worst, mean or CVaR_beta of per-tube errors (the same formula the program minimises)."""
    if objective == "worst":
        return float(np.max(e))
    if objective == "mean":
        return float(np.mean(e))
    # Rockafellar-Uryasev at its minimiser tau = an order statistic: exact for the discrete set
    tau = np.sort(e)
    vals = tau + np.maximum(e[None, :] - tau[:, None], 0.0).sum(axis=1) / ((1.0 - beta) * e.size)
    return float(vals.min())


def _errors(y: np.ndarray, scan: model.Scan, error: str) -> np.ndarray:
    f = shape_figures(y, scan)
    return np.atleast_1d(f.rms_shape_error if error == "shape" else f.rms_error)


def _wave_rows(scan: model.Scan, derivative: bool) -> np.ndarray:
    """Rows mapping ``[Re c; Im c]`` to ``q(t_m)`` (or ``dq/dt``) on the first half period."""
    t = scan.time_s[: scan.samples_per_period // 2]
    w = scan.harmonic_rad_s
    ph = np.outer(t, w)
    if derivative:  # d/dt Im(c e^{jwt}) = w (Re c cos - Im c sin)
        return np.hstack([np.cos(ph) * w, -np.sin(ph) * w])
    return np.hstack([np.sin(ph), np.cos(ph)])


def _complex_map(h: np.ndarray) -> np.ndarray:
    """Real (2n_h, 2n_h) matrix of ``c -> h c`` on ``[Re c; Im c]``."""
    hr, hi = np.diag(h.real), np.diag(h.imag)
    return np.block([[hr, -hi], [hi, hr]])


#: Working set (worst-case objective): tubes added per round, and the least relative violation that
#: adds a tube (raised to 100 x the solver accuracy, so that a solver's own tolerance never adds one).
_WORK_CHUNK = 32
_WORK_TOL = 1e-6


def _convex_residuals(P: np.ndarray, an: np.ndarray, xv: np.ndarray, error: str):
    """The program's per-tube errors at ``x`` (numpy), and the least-squares gains (None for absolute)."""
    n_h = an.size
    Y = P * (xv[:n_h] + 1j * xv[n_h:])
    if error == "absolute":
        return np.sqrt(0.5 * np.sum(np.abs(Y - an) ** 2, axis=1)), None
    g = (Y.real @ an) / (an @ an)
    return np.sqrt(0.5 * np.sum(np.abs(Y - g[:, None] * an) ** 2, axis=1)), g


def _solve(cp, P: np.ndarray, an: np.ndarray, Q: np.ndarray, scan: model.Scan, spec: ShapingSpec,
           bounds: list, hf: np.ndarray):
    """Build the conic program over the tubes of ``P`` from stacked matrices and solve it.

    Returns ``(x, objective, status)``; raises :class:`ShapingError` unless optimal.
    """
    n, n_h = P.shape
    # stacked residual rows [Re y_i - a, Im y_i] (n, 2 n_h) = M x - b, M sparse (two entries per row)
    i_idx = np.arange(n)[:, None]
    k_idx = np.arange(n_h)[None, :]
    rows_re = (i_idx * 2 * n_h + k_idx).ravel()
    rows_im = (i_idx * 2 * n_h + n_h + k_idx).ravel()
    cols_r = np.broadcast_to(k_idx, (n, n_h)).ravel()
    cols_i = cols_r + n_h
    data = np.concatenate([P.real.ravel(), -P.imag.ravel(), P.imag.ravel(), P.real.ravel()])
    M = sp.csr_matrix((data, (np.concatenate([rows_re, rows_re, rows_im, rows_im]),
                              np.concatenate([cols_r, cols_i, cols_r, cols_i]))), shape=(n * 2 * n_h, 2 * n_h))
    a_row = np.concatenate([an, np.zeros(n_h)])
    x = cp.Variable(2 * n_h)
    Y = cp.reshape(M @ x, (n, 2 * n_h), order="C")
    cons = []
    if spec.error == "absolute":
        R = Y - np.ones((n, 1)) @ a_row[None, :]
    else:
        # exact least-squares gain of each tube, g = G x (linear), then the residual after projection
        G = np.hstack([P.real * an, -P.imag * an]) / (an @ an)
        g = cp.Variable(n)
        cons += [g == G @ x, g >= 1.0]
        R = Y - cp.reshape(g, (n, 1), order="C") @ a_row[None, :]
    e = cp.norm(R, 2, axis=1) / np.sqrt(2.0)
    if spec.objective == "worst":
        t = cp.Variable()
        cons.append(e <= t)
        objective = t
    elif spec.objective == "mean":
        objective = cp.sum(e) / n
    else:
        tau = cp.Variable()
        objective = tau + cp.sum(cp.pos(e - tau)) / ((1.0 - spec.beta) * n)
    # waveform constraints on the nominal tube charge, each scaled to a bound of 1 for the solver
    for name, bound in bounds:
        if name == "hf_rms":
            if hf.size:
                sel = np.concatenate([hf, hf + n_h])
                cons.append(cp.norm((Q[sel] / (np.sqrt(2.0) * bound)) @ x, 2) <= 1.0)
        else:
            W = _wave_rows(scan, name == "peak_slew") @ Q
            cons.append(cp.abs((W / bound) @ x) <= 1.0)
    prob = cp.Problem(cp.Minimize(objective), cons)
    try:
        opts = {k: spec.accuracy for k in _TOLERANCE_OPTIONS.get(spec.solver, ())}
        prob.solve(solver=spec.solver, **opts)
    except cp.error.SolverError as exc:
        raise ShapingError(f"solver {spec.solver} failed: {exc}", "solver_error", spec.solver) from None
    status = str(prob.status)
    if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        named = ", ".join(f"{k} <= {v:.4g}" for k, v in bounds) or "(no bound given)"
        raise ShapingError(f"the shaping problem is infeasible ({status}) with the bounds {named}: no input "
                           "meets them (with error = 'shape' it must also reach the full amplitude, g* >= 1, "
                           "on every training tube); relax the bounds", status, spec.solver)
    if status != cp.OPTIMAL or x.value is None:
        raise ShapingError(f"the shaping solve by {spec.solver} ended with status {status!r}, not 'optimal'; "
                           "the answer is not trusted (try another solver)", status, spec.solver)
    return np.asarray(x.value, float), float(prob.value), status


def design_shaping(tubes: model.Tube | Sequence[model.Tube], nominal: model.Tube, scan: model.Scan,
                   spec: ShapingSpec | None = None, *, controller: model.Rational | None = None,
                   sign: int = 1) -> ShapingResult:
    """Design the input that minimises a statistic of the tracking error over training tubes.

    Parameters
    ----------
    tubes : model.Tube or sequence of model.Tube
        Training tubes: a batched tube (scenario-box grid, Monte-Carlo draws)
        or several batches (e.g. with and without a piston term), concatenated.
    nominal : model.Tube
        The designer's model (single tube): eq. (5), the charge constraints
        and the nominal response are taken on it.
    scan : model.Scan
    spec : ShapingSpec, optional
    controller : model.Rational, optional
        ``K(s)`` of the loop the input drives (None: the open-loop tube).
    sign : {+1, -1}
        Feedback sign of that loop (see :class:`model.ClosedLoop`).

    Raises
    ------
    ShapingError
        The solve was not optimal (status carried); infeasible bounds are named.
    ValueError
        Bad input, or no training tube has a stable loop.
    """
    import cvxpy as cp  # here, not at the top: importing pmbc.tuning must not pay cvxpy's import time

    spec = ShapingSpec() if spec is None else spec
    if not isinstance(spec, ShapingSpec):
        raise ValueError(f"spec must be a ShapingSpec, got {type(spec).__name__}")
    if not isinstance(nominal, model.Tube) or nominal.batch_size is not None:
        raise ValueError("nominal must be a single model.Tube (not a batch)")
    if spec.solver not in cp.installed_solvers():
        raise ValueError(f"solver {spec.solver!r} is not installed; installed: {', '.join(cp.installed_solvers())}")
    t0 = time.perf_counter()
    H_all, stable = _stack_tubes(tubes, scan, controller, sign)
    H = H_all[stable]
    if H.shape[0] == 0:
        raise ValueError(f"none of the {stable.size} training tubes has a stable loop; the steady-state "
                         "design needs stable loops (shrink the drift or check the feedback sign)")
    Hn_d, Hn_S, nom_stable = loop_responses(nominal, scan, controller, sign)
    if not nom_stable[0]:
        raise ValueError("the nominal loop is unstable: eq. (5) and the design need its steady state "
                         "(check the feedback sign)")
    Hn_d = Hn_d[0]
    Hq_nom = np.ones_like(Hn_d) if Hn_S is None else Hn_S[0]
    a = model.triangle_harmonics(scan)
    A = scan.amplitude
    n, n_h = H.shape
    # variable x = [Re c; Im c] / s, with s the modulus of eq. (5)'s fundamental: x is O(1)
    s = abs(a[0] / Hn_d[0])
    P = H * (s / A)                      # output harmonics per unit x, in units of the amplitude
    an = a / A
    Q = _complex_map(Hq_nom) * s         # x -> nominal tube charge coefficients [Re; Im]
    bounds = [(name, b) for name, b in (("peak_charge", spec.charge_bound), ("peak_slew", spec.max_slew),
                                        ("hf_rms", spec.max_hf_rms)) if b is not None]
    hf = np.array([], int) if spec.hf_cutoff_hz is None else \
        np.flatnonzero(scan.frequency_hz * scan.orders > spec.hf_cutoff_hz)
    n_solves = 1
    if spec.objective == "worst" and spec.working_set:
        # the minimax optimum is fixed by few tubes: solve on a working set of the worst ones and add
        # every tube that violates the subset's bound, until none does (then the subset optimum,
        # a relaxation's optimum that is feasible for all tubes, is the full program's optimum)
        x0 = np.concatenate([(a / Hn_d).real, (a / Hn_d).imag]) / s
        e0, _ = _convex_residuals(P, an, x0, spec.error)
        work = np.sort(np.argsort(-e0, kind="stable")[:_WORK_CHUNK])
        tol = max(_WORK_TOL, 100.0 * spec.accuracy)
        while True:
            xv, t_obj, status = _solve(cp, P[work], an, Q, scan, spec, bounds, hf)
            e_all, g_all = _convex_residuals(P, an, xv, spec.error)
            viol = e_all > t_obj * (1.0 + tol) + 1e-12
            if spec.error == "shape":
                viol |= g_all < 1.0 - tol
            viol[work] = False
            if not viol.any():
                break
            cand = np.flatnonzero(viol)
            add = cand[np.argsort(-e_all[cand], kind="stable")[:_WORK_CHUNK]]
            work = np.sort(np.concatenate([work, add]))
            n_solves += 1
        n_work = int(work.size)
    else:
        xv, t_obj, status = _solve(cp, P, an, Q, scan, spec, bounds, hf)
        n_work = n
    c = s * (xv[:n_h] + 1j * xv[n_h:])
    if spec.error == "shape":
        # the metric is scale-free: fix the scale at min_i g_i = 1 (shrinks c, so every bound still holds)
        gmin = float(np.min(shape_figures(c * H, scan).static_gain))
        if gmin > 1.0:
            c = c / gmin
    signal = Feedforward(scan, c, "robust")
    eq5 = Feedforward(scan, a / Hn_d, "eq5")
    e_rob = _errors(c * H, scan, spec.error)
    e_eq5 = _errors(eq5.coefficients * H, scan, spec.error)
    charge = Feedforward(scan, c * Hq_nom)
    reports = []
    for name, bound in bounds:
        if name == "peak_charge":
            value = float(np.max(np.abs(charge.waveform())))
        elif name == "peak_slew":
            value = float(np.max(np.abs(charge.derivative().waveform())))
        else:
            value = float(np.sqrt(0.5 * np.sum(np.abs(charge.coefficients[hf]) ** 2))) if hf.size else 0.0
        reports.append(ConstraintReport(name, bound, value, bool(value >= bound * (1.0 - ACTIVE_TOL))))
    return ShapingResult(
        signal=signal, eq5=eq5, nominal_response=Hn_d, spec=spec, closed_loop=controller is not None,
        n_train=n, n_dropped_unstable=int(np.count_nonzero(~stable)), solver=spec.solver, status=status,
        seconds=time.perf_counter() - t0, n_solves=n_solves, n_working=n_work,
        objective_value=_statistic(e_rob, spec.objective, spec.beta),
        objective_eq5=_statistic(e_eq5, spec.objective, spec.beta), constraints=tuple(reports))


def verify_shaping(result: ShapingResult, tubes: model.Tube | Sequence[model.Tube], *,
                   controller: model.Rational | None = None, sign: int = 1) -> ShapingVerification:
    """Evaluate the design and eq. (5) on fresh tubes with :func:`model.tracking_metrics`.

    Parameters
    ----------
    result : ShapingResult
        The design to check.
    tubes : model.Tube or sequence of model.Tube
        Fresh tubes (not the training set), one batch or several.
    controller : model.Rational, optional
        The loop the design was made for (None for open loop).
    sign : int
        Feedback sign of that loop.

    Returns
    -------
    ShapingVerification
        The design's and eq. (5)'s figures on the fresh tubes, each with its stability verdict.

    Raises
    ------
    ValueError
        When the loop is not the one the design was made for.
    """
    if (controller is not None) != result.closed_loop:
        raise ValueError("the loop must be the one the design was made for: "
                         f"{'a controller' if result.closed_loop else 'open loop (controller=None)'}")
    t0 = time.perf_counter()
    scan = result.signal.scan
    batches = [tubes] if isinstance(tubes, model.Tube) else list(tubes)
    parts = [loop_responses(t, scan, controller, sign) for t in batches]
    Hd = np.concatenate([p[0] for p in parts])
    HS = None if controller is None else np.concatenate([p[1] for p in parts])
    stable = np.concatenate([p[2] for p in parts])
    figures = {}
    for ff in (result.eq5, result.signal):
        tr = ff.tracking(Hd, HS, valid=stable)
        sh = shape_figures(ff.response(Hd[stable]), scan)
        vals = {"rms_error": np.atleast_1d(sh.rms_error), "rms_shape_error": np.atleast_1d(sh.rms_shape_error),
                "peak_error": np.asarray(tr.peak_error)[stable], "peak_charge": np.asarray(tr.peak_charge)[stable]}
        figures[ff.label] = {k: Distribution.of(v) for k, v in vals.items()}
    key = "rms_shape_error" if result.spec.error == "shape" else "rms_error"
    return ShapingVerification(n=int(stable.size), n_stable=int(np.count_nonzero(stable)), error=result.spec.error,
                               eq5=figures["eq5"][key], robust=figures["robust"][key], figures=figures,
                               seconds=time.perf_counter() - t0)
