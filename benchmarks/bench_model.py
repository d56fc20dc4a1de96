"""Speed of the model core's batched loop evaluation against a plain python-control loop.

Per sample: closed-loop poles and stability, damping (tip-displacement peak
reduction), the five margins, and periodic-steady-state tracking of the 40 Hz
triangle for pure shaping and for feedback plus shaping. The baseline
computes the same quantities one tube at a time with python-control
(``feedback().poles()``, ``stability_margins``, frequency responses on a dense
grid for the peaks, and the harmonic sum for tracking).

Run: ``python benchmarks/bench_model.py [--samples 100000] [--baseline 200] [--repeats 3]``
Prints median times per sample, the ratio, and the agreement on the subset.

``--roots`` times ``model.poly.roots_rows`` on the polynomials of one sweep
chunk: the verified Aberth kernel against LAPACK ``eigvals`` plus the compiled
Newton polish (what it replaced), per polynomial and per sample of ``evaluate``.

``--metrics`` instead times ``ClosedLoop.metrics(extended=False)`` alone and the
whole ``robustness.evaluate`` on one sweep chunk (default ``SweepConfig``,
2048 samples), compiled kernels against the numpy reference path
(interleaved, one BLAS thread, median of ``--repeats``, at least 5).
"""

from __future__ import annotations

import argparse
import statistics
import time

import control as ct
import numpy as np
from threadpoolctl import threadpool_limits

from pmbc import model
from pmbc.model import ClosedLoop, PAPER_SCAN as SCAN, kernels

CHUNK = 2_000


def perturbed(n: int, seed: int = 0) -> model.Tube:
    rng = np.random.default_rng(seed)
    return model.PAPER_TUBE.perturbed(
        resonance_factor=rng.uniform(0.95, 1.05, n),
        gain_factor=rng.uniform(0.8, 1.2, n),
        damping_factor=np.exp(rng.uniform(np.log(0.5), np.log(2.0), n)),
        piston_pole=np.exp(rng.uniform(0.0, np.log(100.0), n)),
    )


def vectorised(tubes: model.Tube, K: model.Rational, nominal: ClosedLoop) -> dict:
    """All figures for a batch, in chunks of CHUNK samples (memory bounded by the chunk)."""
    G_nom, T_nom = nominal.transfer("open_d"), nominal.transfer("d")
    ref_shaping = model.shaped_reference(G_nom, SCAN)
    ref_feedback = model.shaped_reference(T_nom, SCAN)
    n = tubes.batch_size
    out: dict[str, list] = {k: [] for k in ("stable", "damping_db", "gm", "pm", "mm", "dm", "delay",
                                            "rms_shaping", "rms_feedback")}
    for start in range(0, n, CHUNK):
        idx = np.arange(start, min(start + CHUNK, n))
        chunk = _take(tubes, idx)
        loop = ClosedLoop(chunk, K, sign=1)
        m = loop.metrics(extended=False)
        h = loop.freqresps(("open_d", "d", "S"), SCAN.harmonic_rad_s)
        Gk, Tk, Sk = h["open_d"], h["d"], h["S"]
        sh = model.tracking_metrics(ref_shaping, Gk, None, SCAN)
        fb = model.tracking_metrics(ref_feedback, Tk, Sk, SCAN, valid=m.stable)
        for key, val in (("stable", m.stable), ("damping_db", m.damping_db), ("gm", m.margins.gain_margin),
                         ("pm", m.margins.phase_margin_deg), ("mm", m.margins.modulus_margin),
                         ("dm", m.margins.disk_margin), ("delay", m.margins.delay_margin_s),
                         ("rms_shaping", sh.rms_error), ("rms_feedback", fb.rms_error)):
            out[key].append(val)
    return {k: np.concatenate(v) for k, v in out.items()}


def _take(tubes: model.Tube, idx: np.ndarray) -> model.Tube:
    p = tubes.params
    return model.Tube(model.PhysicalParams(k=p.k[idx], k0=p.k0[idx], m=p.m[idx], r=p.r[idx]),
                      piston_pole=tubes.piston_pole[idx], displacement_gain=tubes.displacement_gain[idx])


def python_control(tubes: model.Tube, K: model.Rational, nominal: ClosedLoop, count: int) -> dict:
    """The same figures one tube at a time with python-control (the baseline)."""
    Kc = ct.tf(np.asarray(K.num, float), np.asarray(K.den, float))
    w = np.concatenate([[0.0], np.geomspace(1.0, 1e6, 20_000)])
    wk = SCAN.harmonic_rad_s
    a = model.triangle_harmonics(SCAN)
    t = SCAN.time_s
    E = np.exp(1j * np.outer(wk, t))
    Gv_nom, Gd_nom = nominal.to_control("open_v2"), nominal.to_control("open_d")
    T_nom = Gd_nom / (1 - Kc * Gv_nom)
    r_sh = a / Gd_nom(1j * wk)
    r_fb = a / T_nom(1j * wk)
    out: dict[str, list] = {k: [] for k in ("stable", "damping_db", "gm", "pm", "mm", "dm", "delay",
                                            "rms_shaping", "rms_feedback")}
    for i in range(count):
        tube = tubes.sample(i)
        tf = model.tube_tf(tube)
        Gv = ct.tf(np.asarray(tf.num_v, float), np.asarray(tf.den, float))
        Gd = ct.tf(np.asarray(tf.num_d, float), np.asarray(tf.den, float))
        cl = ct.feedback(Gv, Kc, sign=1)
        stable = bool(np.all(cl.poles().real < 0))
        L = -Kc * Gv
        gm, pm, sm, wpc, wgc, wms = ct.stability_margins(L, returnall=True)
        Lw = L(1j * w)
        S = 1 / (1 + Lw)
        Td = Gd / (1 - Kc * Gv)
        damping = 20 * np.log10(np.max(np.abs(Gd(1j * w))) / np.max(np.abs(Td(1j * w))))
        e_sh = np.imag((r_sh * Gd(1j * wk) - a) @ E) / SCAN.amplitude
        e_fb = np.imag((r_fb * Td(1j * wk) - a) @ E) / SCAN.amplitude
        vals = dict(
            stable=stable,
            damping_db=damping if stable else np.nan,
            gm=(gm[np.argmin(np.abs(np.log(gm)))] if len(gm) else np.inf) if stable else np.nan,
            pm=(pm[np.argmin(np.abs(pm))] if len(pm) else np.inf) if stable else np.nan,
            mm=1 / np.max(np.abs(S)) if stable else np.nan,
            dm=2 / np.max(np.abs(2 * S - 1)) if stable else np.nan,
            delay=(np.min(np.radians(np.remainder(pm, 360)) / wgc) if len(pm) else np.inf) if stable else np.nan,
            rms_shaping=np.sqrt(np.mean(e_sh**2)),
            rms_feedback=np.sqrt(np.mean(e_fb**2)) if stable else np.nan,
        )
        for k, v in vals.items():
            out[k].append(v)
    return {k: np.array(v) for k, v in out.items()}


def metrics_section(chunk: int, repeats: int) -> None:
    """Median time per sample of ``metrics(extended=False)`` and of ``evaluate`` on one sweep chunk."""
    from pmbc import robustness as rb

    ev = rb.Evaluator(rb.SweepConfig(chunk_size=chunk))
    pert = rb.DEFAULT_UNCERTAINTY.sample_chunk(0, chunk, chunk, seed=1)
    # the loop evaluate() builds for the samples with a piston term (the larger group)
    p = pert.take(np.flatnonzero(~np.isnan(pert.piston_pole)))
    batch = ev.config.tube.perturbed(resonance_factor=p.resonance_factor, gain_factor=p.gain_factor,
                                     damping_factor=p.damping_factor, feedthrough_factor=p.feedthrough_factor,
                                     piston_pole=p.piston_pole)
    n = len(p)
    times: dict[tuple[str, bool], list] = {}
    saved = kernels.ENABLED
    with threadpool_limits(limits=1, user_api="blas"):
        try:
            for _ in range(max(repeats, 5)):
                for flag in (True, False):
                    kernels.ENABLED = flag
                    t0 = time.perf_counter()
                    ClosedLoop(batch, ev.controller, ev.config.feedback_sign).metrics(extended=False)
                    times.setdefault(("metrics", flag), []).append((time.perf_counter() - t0) / n)
                    t0 = time.perf_counter()
                    rb.evaluate(ev, pert)
                    times.setdefault(("evaluate", flag), []).append((time.perf_counter() - t0) / chunk)
        finally:
            kernels.ENABLED = saved
    print(f"one sweep chunk ({chunk} samples, {n} in the loop timed alone), one BLAS thread, "
          f"median of {max(repeats, 5)}, us/sample:")
    for what in ("metrics", "evaluate"):
        on, off = (statistics.median(times[(what, f)]) * 1e6 for f in (True, False))
        label = "ClosedLoop.metrics(extended=False)" if what == "metrics" else "robustness.evaluate"
        print(f"  {label:<36} kernels {on:8.1f}   numpy reference {off:8.1f}   ({off / on:.2f}x)")


def _lapack_only(B: np.ndarray, polish: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Stand-in for ``kernels_roots.aberth_rows`` that verifies no row: ``roots_rows`` as before the kernel."""
    return np.zeros((B.shape[0], B.shape[1] - 1), complex), np.zeros(B.shape[0], bool)


def roots_section(chunk: int, repeats: int) -> None:
    """Per-polynomial time of ``roots_rows``: Aberth kernel against LAPACK ``eigvals`` + compiled polish.

    The polynomials are those one default sweep chunk hands to ``roots_rows`` (recorded
    from ``robustness.evaluate``); both variants run on the compiled path, interleaved.
    """
    from pmbc import robustness as rb
    from pmbc.model import kernels_roots, poly

    ev = rb.Evaluator(rb.SweepConfig(chunk_size=chunk))
    pert = rb.DEFAULT_UNCERTAINTY.sample_chunk(0, chunk, chunk, seed=1)
    calls: list[np.ndarray] = []
    aberth = kernels_roots.aberth_rows

    def record(B, polish=2):
        calls.append(np.array(B))
        return aberth(B, polish)

    saved = kernels.ENABLED
    kernels.ENABLED = True
    times: dict[str, list] = {"aberth": [], "lapack": [], "eval_aberth": [], "eval_lapack": []}
    try:
        kernels_roots.aberth_rows = record
        rb.evaluate(ev, pert)
        kernels_roots.aberth_rows = aberth
        rows = sum(B.shape[0] for B in calls)
        verified = sum(int(aberth(B)[1].sum()) for B in calls)
        with threadpool_limits(limits=1, user_api="blas"):
            for _ in range(max(repeats, 5)):
                for name, fn in (("aberth", aberth), ("lapack", _lapack_only)):
                    kernels_roots.aberth_rows = fn
                    t0 = time.perf_counter()
                    out = [poly.roots_rows(B) for B in calls]
                    times[name].append(time.perf_counter() - t0)
                    t0 = time.perf_counter()
                    rb.evaluate(ev, pert)
                    times["eval_" + name].append(time.perf_counter() - t0)
                    if name == "aberth":
                        got = out
                    else:
                        ref = out
    finally:
        kernels_roots.aberth_rows = aberth
        kernels.ENABLED = saved
    # per LAPACK root, the nearest kernel root (the two paths order a row's roots differently)
    dev = max(float(np.nanmax(np.min(np.abs(r[:, :, None] - g[:, None, :]), axis=2) / np.abs(r)))
              for g, r in zip(got, ref))
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"roots_rows on one sweep chunk's polynomials ({len(calls)} calls, {rows} rows, degrees "
          f"{sorted({B.shape[1] - 1 for B in calls})}), one BLAS thread, median of {max(repeats, 5)}:")
    print(f"  verified by the kernel: {verified} of {rows} rows (the rest take the LAPACK path)")
    print(f"  Aberth kernel       : {med['aberth'] / rows * 1e6:7.2f} us/row   {med['aberth'] * 1e3:7.2f} ms/chunk")
    print(f"  eigvals + polish    : {med['lapack'] / rows * 1e6:7.2f} us/row   {med['lapack'] * 1e3:7.2f} ms/chunk"
          f"   ({med['lapack'] / med['aberth']:.2f}x)")
    print(f"  robustness.evaluate : {med['eval_aberth'] / chunk * 1e6:7.1f} us/sample with the kernel, "
          f"{med['eval_lapack'] / chunk * 1e6:.1f} without ({med['eval_lapack'] / med['eval_aberth']:.2f}x)")
    print(f"  largest relative distance of a LAPACK root to the nearest kernel root: {dev:.2e}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--baseline", type=int, default=200, help="subset size for the python-control loop")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--metrics", action="store_true",
                    help="time ClosedLoop.metrics and robustness.evaluate on one sweep chunk instead")
    ap.add_argument("--roots", action="store_true",
                    help="time roots_rows on one sweep chunk's polynomials, Aberth kernel against eigvals")
    ap.add_argument("--chunk", type=int, default=2048, help="chunk size for --metrics and --roots")
    args = ap.parse_args()
    if args.roots:
        roots_section(args.chunk, args.repeats)
        return
    if args.metrics:
        metrics_section(args.chunk, args.repeats)
        return

    K = model.controller(model.PAPER_DESIGN, model.PAPER_PHYSICAL)
    nominal = ClosedLoop(model.PAPER_TUBE.perturbed(piston_pole=10.0), K, sign=1)
    tubes = perturbed(args.samples)

    # one core, one BLAS thread for both (the baseline's matrices are as small as ours)
    # compiled kernels and the numpy reference path interleaved (same machine load for both)
    t_vec, t_np = [], []
    saved = kernels.ENABLED
    with threadpool_limits(limits=1, user_api="blas"):
        vectorised(_take(tubes, np.arange(min(64, args.samples))), K, nominal)  # compile / load the cache
        try:
            for _ in range(args.repeats):
                for flag, times in ((True, t_vec), (False, t_np)):
                    kernels.ENABLED = flag
                    t0 = time.perf_counter()
                    res = vectorised(tubes, K, nominal)
                    times.append((time.perf_counter() - t0) / args.samples)
        finally:
            kernels.ENABLED = saved
    t_base = []
    with threadpool_limits(limits=1, user_api="blas"):
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            base = python_control(tubes, K, nominal, args.baseline)
            t_base.append((time.perf_counter() - t0) / args.baseline)

    sub = {k: v[: args.baseline] for k, v in res.items()}
    agree_stable = bool(np.array_equal(sub["stable"], base["stable"]))
    ok = base["stable"]

    def rel(k):
        a, b = sub[k][ok], base[k][ok]
        fin = np.isfinite(a) & np.isfinite(b)
        return float(np.max(np.abs(a[fin] - b[fin]) / np.maximum(np.abs(b[fin]), 1e-12))) if fin.any() else 0.0

    med_v, med_b = statistics.median(t_vec), statistics.median(t_base)
    print(f"samples: {args.samples} vectorised, {args.baseline} python-control; repeats {args.repeats}")
    print(f"vectorised model core : {med_v * 1e6:9.1f} us/sample (median, compiled kernels)")
    print(f"  numpy reference path: {statistics.median(t_np) * 1e6:9.1f} us/sample "
          f"(kernels {statistics.median(t_np) / med_v:.2f}x faster)")
    print(f"python-control loop   : {med_b * 1e6:9.1f} us/sample (median)")
    print(f"speed-up              : {med_b / med_v:9.0f} x")
    print(f"stability verdicts agree on the subset: {agree_stable} ({int(ok.sum())} stable of {args.baseline})")
    print("max relative difference on the subset (baseline peaks use a 20k-point grid, ours are refined):")
    for k in ("damping_db", "gm", "pm", "mm", "dm", "delay", "rms_shaping", "rms_feedback"):
        print(f"  {k:<13} {rel(k):.2e}")
    print(f"P(unstable) over {args.samples} samples: {1 - res['stable'].mean():.4f}")


if __name__ == "__main__":
    main()
