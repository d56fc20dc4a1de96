"""A curated mutation check: plant realistic bugs one at a time and see which default tests kill them.

Usage (from the repository root, in the project's environment)::

    python tests/mutation/run.py                 # every mutant
    python tests/mutation/run.py --only NAME     # one mutant (repeatable)
    python tests/mutation/run.py --list          # names, files, tests; nothing is run

Each mutant of :data:`MUTANTS` names a source file, an exact piece of its text, the
replacement and the test files that should catch it. Replacement is textual, so a
mutant survives refactors as long as its text does: if the original text is not
found exactly once the mutant is reported ``not applicable`` (never silently
passed) and the script exits non-zero, so the list is kept up to date.

For each mutant the script

1. checks that the listed test files pass on the unmutated tree (once per file set),
2. writes the mutated file in place, runs the default (non-slow) tests of those
   files (``pytest -x -m "not slow"``, compiled files kept out of ``__pycache__``
   so no stale bytecode is used), and
3. restores the original file (``finally``, and on SIGINT/SIGTERM).

Before a file is mutated its original text is saved in a journal
(``tests/mutation/.applied.json``, not tracked) that is removed once the file is
restored. If the machine stops mid-run (no ``finally`` runs then) the next start of
this script puts the original back from the journal before it does anything else, and
``tests/test_mutation_list.py`` fails a default test run while any mutant's original
text is missing, so a planted bug cannot be committed unnoticed.

It prints a table ``mutant -> killed/survived -> killing test`` and exits 1 if any
mutant survived or was not applicable. It is not part of the default test run
(pytest does not collect this folder; see ``conftest.py`` here): one full run takes
several minutes.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Mutant:
    """One planted bug: ``original`` (exact text, once in ``file``) becomes ``replacement``.

    ``tests`` are paths from the repository root; glob patterns (``tests/test_margins*.py``)
    take every matching file, so tests added later in new files are run too.
    """

    name: str
    file: str
    original: str
    replacement: str
    tests: tuple[str, ...]
    why: str


MUTANTS: tuple[Mutant, ...] = (
    # ------------------------------------------------------------------ issue 18's survivors
    Mutant("scan_drops_highest_harmonic", "model/scan.py",
           "np.arange(1, self.max_harmonic + 1, 2)", "np.arange(1, self.max_harmonic, 2)",
           ("tests/test_scan.py",), "the triangle loses its highest harmonic"),
    Mutant("summary_p95_is_p90", "robustness/order_stats.py",
           '"p95": 0.95,', '"p95": 0.90,',
           ("tests/test_summary_quantiles.py", "tests/test_robustness_summary.py"), "p95 computed as p90"),
    Mutant("resume_ignores_chunk_index", "robustness/store.py",
           '            if meta.get(b"pmbc.chunk", b"").decode() != str(chunk):\n'
           '                return "its embedded chunk index differs"\n', "",
           ("tests/test_run_directory.py", "tests/test_robustness_store.py"),
           "a chunk file written for another index is accepted on resume"),
    Mutant("report_glance_gain_phase_swapped", "reports/sections/paper.py",
           'num(t["gain_margin_db"]),\n                     num(t["phase_margin_deg"])',
           'num(t["phase_margin_deg"]),\n                     num(t["gain_margin_db"])',
           ("tests/test_report_tables.py",), "gain and phase columns swapped in the verdict table"),
    Mutant("disk_gain_margin_formula", "model/margins/disk.py",
           "(2 + a * (1 - sg)) / np.where(top != 0, top, 1.0)", "(1 + a * (1 - sg) / 2) / np.where(top != 0, top, 1.0)",
           ("tests/test_margins_disk.py",), "disk gain margin by a wrong formula"),
    # ------------------------------------------------------------------ caught only by slow/far tests before
    Mutant("margin_frequencies_swapped", "model/margins/batch.py",
           'gain_margin_hz=unstable_nan(x["gm_w"] / (2 * np.pi)),\n        phase_margin_deg=unstable_nan(np.degrees(x["pm"])),\n'
           '        phase_margin_hz=unstable_nan(x["pm_w"] / (2 * np.pi)),',
           'gain_margin_hz=unstable_nan(x["pm_w"] / (2 * np.pi)),\n        phase_margin_deg=unstable_nan(np.degrees(x["pm"])),\n'
           '        phase_margin_hz=unstable_nan(x["gm_w"] / (2 * np.pi)),',
           ("tests/test_margins.py", "tests/test_loop.py"), "gain- and phase-crossover frequencies swapped"),
    Mutant("feedback_raw_calibrated_open_loop", "robustness/evaluate.py",
           'nom = {False: nominal.transfer("open_d"), True: nominal.transfer("d")}',
           'nom = {False: nominal.transfer("open_d"), True: nominal.transfer("open_d")}',
           ("tests/test_raw_calibration.py", "tests/test_robustness_evaluate.py"),
           "the raw closed-loop scan calibrated on the open-loop model"),
    # ------------------------------------------------------------------ model
    Mutant("loop_sign_flipped", "model/loop.py",
           "B = pscale(pmul(Nv, NK), sign)", "B = pscale(pmul(Nv, NK), -sign)",
           ("tests/test_loop.py", "tests/test_loop_responses.py"), "the feedback sign ignored (eq. 11 as printed always)"),
    Mutant("loop_KS_uses_DK", "model/loop.py",
           "return pmul(self.NK, self.D), self.char", "return pmul(self.NK, self.DK), self.char",
           ("tests/test_loop.py",), "controller effort K S with the wrong factor"),
    Mutant("loop_v2_uses_Nd", "model/loop.py",
           "return pmul(self.Nv, self.DK), self.char", "return pmul(self.Nd, self.DK), self.char",
           ("tests/test_loop.py",), "the sensor-voltage output built from the displacement numerator"),
    Mutant("loop_damping_inverted", "model/damping.py",
           "damping = 20.0 * np.log10(pk_o / pk_c)", "damping = 20.0 * np.log10(pk_c / pk_o)",
           ("tests/test_damping.py", "tests/test_loop.py"), "damping figure with the ratio upside down"),
    Mutant("loop_disk_same_sign", "model/loop.py",
           "lp.DK, -float(self.sign)).char", "lp.DK, float(self.sign)).char",
           ("tests/test_loop.py", "tests/test_margins.py"), "the disk margin's 1 - L numerator with the loop's own sign"),
    Mutant("feedforward_rms_without_parseval_half", "model/feedforward.py",
           "np.sqrt(0.5 * np.sum(np.abs(self.coefficients) ** 2))", "np.sqrt(np.sum(np.abs(self.coefficients) ** 2))",
           ("tests/test_feedforward.py",), "rms of a sine series without Parseval's 1/2"),
    Mutant("twoloop_outer_feedback_sign", "model/twoloop/structure.py",
           "char = padd(pmul(Dc, char_i), pmul(Nc, NdDK))", "char = padd(pmul(Dc, char_i), pscale(pmul(Nc, NdDK), -1.0))",
           ("tests/test_twoloop.py",), "the outer tracking loop closed with positive feedback"),
    Mutant("poly_jw_sign", "model/poly.py",
           "re, im = a - w * im, w * re", "re, im = a + w * im, w * re",
           ("tests/test_poly.py", "tests/test_tuning_formulas.py"), "real part of p(jw) with the wrong sign"),
    Mutant("augment_drops_k0", "model/controller.py",
           "padd(pmul(sa, N.den), pscale(N.num, k0))", "padd(pmul(sa, N.den), N.num)",
           ("tests/test_controller.py",), "eq. (7) without the k0 factor"),
    Mutant("plant_piston_term_without_k0", "model/plant.py",
           "pscale(bend, -k0 * alpha)", "pscale(bend, -alpha)",
           ("tests/test_plant.py",), "eq. (3)'s third term as printed (no k0)"),
    Mutant("triangle_sign_pattern", "model/scan.py",
           "np.where((k - 1) // 2 % 2 == 0, 1.0, -1.0)", "np.where((k + 1) // 2 % 2 == 0, 1.0, -1.0)",
           ("tests/test_scan.py",), "alternating signs of the triangle series shifted"),
    Mutant("shaping_multiplies", "model/scan.py",
           "return triangle_harmonics(scan) / Hk", "return triangle_harmonics(scan) * Hk",
           ("tests/test_scan.py",), "eq. (5) multiplies by the model instead of inverting it"),
    Mutant("pair_pack_conjugate_sign", "model/kernels_crest.py",
           "D[r, L - 1 - m] = 0.5 * complex(u.imag - v.real, u.real + v.imag)",
           "D[r, L - 1 - m] = 0.5 * complex(u.imag + v.real, u.real + v.imag)",
           ("tests/test_kernels.py",), "two waveforms per FFT with the conjugate bins' sign wrong"),
    Mutant("crest_bound_without_curvature", "model/kernels_crest.py",
           "return m0, s + (u0 + u1) + (u2 + u3)", "return m0, s",
           ("tests/test_kernels.py",), "the pruning bound forgets the crest between samples"),
    Mutant("front_pair_partner_finiteness", "model/kernels_crest.py",
           "k2 = k + h if k + h < n and ok[0, k + h] else -1", "k2 = k + h if k + h < n and ok[0, k] else -1",
           ("tests/test_kernels.py",), "an error waveform paired into an FFT row by its partner's finiteness"),
    Mutant("crest_wraps_without_sign", "model/kernels_crest.py",
           "xm = x[i - 1] if i > 0 else -x[L - 1]", "xm = x[i - 1] if i > 0 else x[L - 1]",
           ("tests/test_kernels.py",), "the sample before t = 0 taken without anti-periodicity"),
    Mutant("crest_seed_scan_drops_a_chain", "model/kernels_crest.py",
           "top = max(max(t0, t1), max(t2, t3))", "top = max(max(t0, t1), t2)",
           ("tests/test_kernels.py",), "the seed search never looks at every fourth block of samples"),
    Mutant("simulate_kernel_drops_the_first_order_hold", "model/kernels.py",
           "nx[i] = s + G0[p, i] * uk + G1[p, i] * un", "nx[i] = s + (G0[p, i] + G1[p, i]) * uk",
           ("tests/test_kernels.py",), "the compiled start-up simulation holds each input sample (no ramp to the next)"),
    Mutant("simulate_kernel_restarts_late", "model/kernels.py",
           "        for i in range(d):\n            x[i] = 0.0\n", "",
           ("tests/test_kernels.py",), "each plant's simulation starts where the previous plant's ended, not at rest"),
    Mutant("transient_window_unbounded", "reports/sections/scans.py",
           "n_per = max(1, min(n_per, MAX_TRANSIENT_SAMPLES // scan.samples_per_period))", "n_per = max(1, n_per)",
           ("tests/test_report.py",), "a fast scan's start-up simulation asks for terabytes (a 1 GHz scan crashed the report)"),
    Mutant("wilson_ends_by_rounding", "robustness/order_stats.py",
           "return (0.0 if k <= 0 else max(0.0, centre - half), 1.0 if k >= n else min(1.0, centre + half))",
           "return (max(0.0, centre - half), min(1.0, centre + half))",
           ("tests/test_robustness_summary.py",), "0 unstable of 3 gets a lower bound of 5.6e-17, not 0"),
    Mutant("config_changes_whole_tables", "robustness/rundir.py",
           "        if isinstance(a, dict) and isinstance(b, dict):\n            for k in sorted",
           "        if False:\n            for k in sorted",
           ("tests/test_run_directory.py",), "a refused resume names a whole table, not the key that changed"),
    Mutant("early_sweep_taken_unchecked", "reports/study_sweep.py",
           "if key[2] != job or swept.run.store.config_hash != want:", "if False:",
           ("tests/test_study_early.py",), "the stage takes a sweep the worker made for another design"),
    Mutant("failed_early_sweep_not_discarded", "reports/study_sweep.py",
           "force=force or discard or (fresh and not resume),", "force=force or discard,",
           ("tests/test_study_early.py",), "a sweep that failed on the worker leaves a directory the stage refuses"),
    Mutant("early_sweep_without_its_inputs", "reports/study_sweep.py",
           "ff = {method: feedforward_from_document(inputs[doc]()[1]) for method, doc in job.signals}", "ff = {}",
           ("tests/test_study_early.py",), "the worker sweeps without the shaped inputs, so every sweep runs again here"),
    Mutant("interrupt_noted_but_not_raised", "tuning/interrupts.py",
           "    if caught:\n        raise KeyboardInterrupt", "    if False:\n        raise KeyboardInterrupt",
           ("tests/test_tuning_interrupts.py",), "a Ctrl-C during an IPOPT solve ends one start and the tuner goes on"),
    Mutant("abandon_leaves_the_worker_running", "robustness/pool.py",
           "            os.kill(proc.pid, signal.SIGINT)\n", "            pass\n",
           ("tests/test_robustness_pool.py",), "a failing study waits out the worker's sweep instead of stopping it"),
    Mutant("paired_share_without_interval", "reports/verdict.py",
           '+ (f" {bounds(*ci)}" if ci else "")', '+ ""',
           ("tests/test_verdict.py",), "the verdict names '100 %' of three tubes without its interval"),
    Mutant("band_newton_uphill", "model/kernels_loop.py",
           "        if h > 0:\n            a = nu\n", "        if h < 0:\n            a = nu\n",
           ("tests/test_kernels_loop.py",), "the band-peak Newton bracket moves its lower end the wrong way"),
    Mutant("grid_top_ties_to_later_index", "model/kernels_loop.py",
           "while c > 0 and v > top_v[c - 1]:", "while c > 0 and v >= top_v[c - 1]:",
           ("tests/test_kernels_loop.py",), "the one-pass top-k grid maxima break ties to the later index"),
    Mutant("calibration_gate_dropped", "robustness/evaluate.py",
           "ok = np.asarray(cal.stable) & np.all(", "ok = np.ones(len(p), bool) & np.all(",
           ("tests/test_calibration_gate.py", "tests/test_robustness_evaluate.py"),
           "a calibrated reference inverted from an unstable calibration loop"),
    Mutant("status_nan_check_ignores_verdict", "robustness/evaluate.py",
           "for c in expected], axis=1)) & ok[:, j, None]", "for c in expected], axis=1))",
           ("tests/test_calibration_gate.py", "tests/test_robustness_evaluate.py"),
           "rows without a verdict of ok (unstable, failed) re-labelled by their missing figures"),
    Mutant("status_names_last_missing_figure", "robustness/evaluate.py",
           "reasons[np.argmax(nan[bad], axis=1)]", "reasons[-1 - np.argmax(nan[bad][:, ::-1], axis=1)]",
           ("tests/test_calibration_gate.py",), "a failed row named by its last missing figure, not its first"),
    Mutant("multiloop_mu_entry_sign", "model/kernels_twoloop.py",
           "    a = 0.5 - eNv * u\n", "    a = 0.5 + eNv * u\n",
           ("tests/test_kernels_twoloop.py",), "the compiled mu(S - I/2) with S's first entry of the wrong sign"),
    Mutant("multiloop_poles_sorted_descending", "model/kernels_twoloop.py",
           "while j > 0 and v < out[j - 1]:", "while j > 0 and v > out[j - 1]:",
           ("tests/test_kernels_twoloop.py",), "the row's pole frequencies merged into the grid in descending order"),
    Mutant("aberth_term_dropped", "model/kernels_roots.py",
           "qr = 1.0 - (nr * sr - ni * si)  # 1 - N S\n            qi = -(nr * si + ni * sr)\n",
           "qr = 1.0\n            qi = 0.0\n",
           ("tests/test_kernels_roots.py",), "the Aberth step loses its repulsion term (plain Newton per root)"),
    Mutant("roots_radius_test_loosened", "model/kernels_roots.py",
           "r * r <= rtol * rtol * (zr[i]", "r * r <= rtol * (zr[i]",
           ("tests/test_kernels_roots.py",), "the verified-radius test compares with sqrt(rtol), accepting clusters"),
    # ------------------------------------------------------------------ tuning
    Mutant("nlp_modulus_backoff_loosens", "tuning/nlp_rows.py",
           "spec.min_modulus_margin * (1.0 + backoff)", "spec.min_modulus_margin * (1.0 - backoff)",
           ("tests/test_tuning_nlp.py",), "the modulus bound loosened instead of tightened"),
    Mutant("nlp_effort_sign", "tuning/nlp_rows.py",
           "ft[2] - 2.0 * math.log(spec.max_controller_effort", "ft[2] + 2.0 * math.log(spec.max_controller_effort",
           ("tests/test_tuning_nlp.py", "tests/test_tuning_optimise.py"), "effort bound with the wrong sign"),
    Mutant("gain_family_reciprocal", "tuning/formulas.py",
           "return psub(A, pscale(B, k))", "return psub(A, pscale(B, 1.0 / k))",
           ("tests/test_tuning_formulas.py",), "the gain family scales the loop by 1/k"),
    Mutant("decay_term_sign", "tuning/formulas.py",
           "c - sigma * b + sigma * sigma", "c - sigma * b - sigma * sigma",
           ("tests/test_tuning_formulas.py",), "decay-rate condition of a quadratic factor wrong"),
    Mutant("sector_factor", "tuning/formulas.py",
           "- 4.0 * s2 * y[2 * i + 1]", "- 2.0 * s2 * y[2 * i + 1]",
           ("tests/test_tuning_formulas.py",), "damping-ratio sector condition wrong"),
    Mutant("spec_gain_margin_ratio", "tuning/spec.py",
           "10.0 ** (self.min_gain_margin_db / 20.0)", "10.0 ** (self.min_gain_margin_db / 10.0)",
           ("tests/test_tuning_spec.py", "tests/test_tuning_nlp.py"), "dB to ratio as a power quantity"),
    Mutant("verify_slack_sign", "tuning/verify.py",
           "slack = float(filled[j] - bound)", "slack = float(bound - filled[j])",
           ("tests/test_tuning_verify.py",), "a lower bound's slack with the wrong sign"),
    Mutant("verify_dense_damping_inverted", "tuning/verify.py",
           "dense_db = 20 * np.log10(open_peak / np.max(Td, axis=1))",
           "dense_db = 20 * np.log10(np.max(Td, axis=1) / open_peak)",
           ("tests/test_tuning_verify.py",), "dense-grid damping upside down"),
    Mutant("shaping_cvar_divides_by_beta", "tuning/shaping.py",
           "0.0).sum(axis=1) / ((1.0 - beta) * e.size)", "0.0).sum(axis=1) / (beta * e.size)",
           ("tests/test_tuning_shaping.py",), "CVaR_beta averages the worst beta share instead of 1 - beta"),
    Mutant("cotune_decay_check_sign", "tuning/cotune.py",
           'elif worst["max_real_pole"] > -spec.min_decay_rate:', 'elif worst["max_real_pole"] > spec.min_decay_rate:',
           ("tests/test_tuning_cotune.py",), "verification accepts poles slower than the required decay rate"),
    # ------------------------------------------------------------------ robustness
    Mutant("certify_exclusion_drops_frequency_spread", "robustness/certify/multilinear.py",
           "np.min((V * rot).real - np.abs((dV * rot).real) - slack, axis=1)",
           "np.min((V * rot).real - slack, axis=1)",
           ("tests/test_robustness_certify.py",), "zero exclusion ignores how the value set moves across a frequency cell"),
    Mutant("uniform_ppf_offset", "robustness/distributions.py",
           "return self.low + np.asarray(u, float) * (self.high - self.low)",
           "return self.low + np.asarray(u, float) * (self.high - 2 * self.low)",
           ("tests/test_robustness_uncertainty.py",), "uniform samples outside their range"),
    Mutant("quantile_position_rounds_down", "robustness/order_stats.py",
           "np.where(v - lo == 0, lo, lo + 1)", "np.where(v - lo == 0, lo, lo)",
           ("tests/test_summary_quantiles.py",), "sorted-quantile position rounded down, not up"),
    Mutant("paired_median_is_its_lower_bound", "robustness/order_stats.py",
           "med, lo, hi = float(diff[mid]), float(diff[lo]), float(diff[hi])",
           "med, lo, hi = float(diff[lo]), float(diff[lo]), float(diff[hi])",
           ("tests/test_summary_quantiles.py", "tests/test_robustness_summary.py"), "paired median read at the wrong rank"),
    Mutant("summary_run_part_stops_after_its_first_file", "robustness/sample_columns.py",
           "int(table._starts[run[-1] + 1])", "int(table._starts[run[0] + 1])",
           ("tests/test_summary_quantiles.py",), "a merged run of chunk files read with the first file's statuses"),
    Mutant("wilson_centre", "robustness/order_stats.py",
           "centre = (p + z * z / (2 * n)) / den", "centre = (p + z * z / n) / den",
           ("tests/test_robustness_summary.py",), "Wilson interval centre wrong"),
    Mutant("versus_comparison_flipped", "robustness/summary.py",
           "fb_better = fb_ok & (~sh_ok | (r_fb < r_sh))", "fb_better = fb_ok & (~sh_ok | (r_fb > r_sh))",
           ("tests/test_robustness_summary.py",), "feedback 'better' when it tracks worse"),
    Mutant("summary_pass_jointly_flag_is_ok", "robustness/sample_columns.py",
           "self.joint[self.k:self.k + x.size] = part.jointly[keep]",
           "self.joint[self.k:self.k + x.size] = ok[keep]",
           ("tests/test_summary_quantiles.py",), "quantiles_stable over the method's own ok samples"),
    Mutant("summary_pass_paired_ties_flipped", "robustness/sample_columns.py",
           "np.inf: int(np.count_nonzero((sa == 1) & (sb == 0)))", "np.inf: int(np.count_nonzero((sa == 0) & (sb == 1)))",
           ("tests/test_summary_quantiles.py",), "paired 'all': b's unstable loop counted as a's"),
    Mutant("summary_pass_worst_position_per_part", "robustness/sample_columns.py",
           "self.best, self.pos = masked[j], part.start + j", "self.best, self.pos = masked[j], j",
           ("tests/test_summary_quantiles.py",), "worst sample's position within its chunk file, not the run"),
    # ------------------------------------------------------------------ reports
    Mutant("report_montecarlo_p95_is_p99", "reports/sections/montecarlo.py",
           'pct(_q(s, m, "rms_error", "p95"))', 'pct(_q(s, m, "rms_error", "p99"))',
           ("tests/test_report_tables.py",), "the Monte-Carlo table prints p99 under 'p95'"),
    Mutant("report_interval_bounds_swapped", "reports/sections/fmt.py",
           'return proportion(p["estimate"], *p["wilson95"])', 'return proportion(p["estimate"], *p["wilson95"][::-1])',
           ("tests/test_report_tables.py",), "Wilson interval printed upside down"),
    Mutant("report_tuning_knobs_swapped", "reports/sections/loops.py",
           'rows.append([name, num(t.get("g"), 4), num(t.get("r_c_over_r"), 4)',
           'rows.append([name, num(t.get("r_c_over_r"), 4), num(t.get("g"), 4)',
           ("tests/test_report_tables.py",), "g and r_c/r columns swapped in the tuning table"),
    Mutant("cdf_unstable_share_after_thinning", "reports/figures.py",
           "            n_inf = v.size - fin.size  # before the thinning below, which drops finite steps only\n",
           "            n_inf = v.size - min(fin.size, max_steps)\n",
           ("tests/test_figures.py",), "the CDF legend counts the steps the thinning dropped as unstable tubes"),
    Mutant("interval_bounds_two_digits_only", "reports/sections/fmt.py",
           "    return f\"{np.format_float_positional(x, precision=max(two, decimals, 0), unique=False, trim='-')} %\"\n",
           "    return pct(v, 2)\n",
           ("tests/test_report.py",), "interval bounds to two significant digits alone: 96.9 % [97 %, 97 %]"),
    Mutant("worst_case_sampled_from_stable_tubes", "reports/sections/montecarlo.py",
           '    mc = wc.get("monte_carlo")\n', "    mc = None\n",
           ("tests/test_report.py",), "the Monte-Carlo worst cell shows the stable tubes' extreme beside unstable samples"),
    Mutant("box_verdict_stable_below_one", "reports/verdict.py",
           "    if lower is not None and lower >= 1:\n", "    if lower is not None:\n",
           ("tests/test_cmd_sweep.py", "tests/test_cmd_certify.py"),
           "pmbc sweep and certify call the box stable for any certified lower bound, 0.83 included"),
    Mutant("uncertified_loop_sentence_dropped", "reports/verdict.py",
           "        else:  # stable on every sample, but the samples are all the evidence there is for the whole box\n",
           "        else:\n            continue\n",
           ("tests/test_verdict.py",), "a loop stable on every sample but never certified gets no stability sentence"),
    Mutant("loops_merged_on_the_sentence_head", "reports/verdict.py",
           "frozenset(members), verb, rest), [])", "frozenset(members), verb, rest.split(\" (\")[0]), [])",
           ("tests/test_verdict.py",), "two loops with other certified margins share one stability sentence"),
    Mutant("every_scheme_with_one_left_out", "reports/verdict.py",
           "    if not others:\n        return everyone\n", "    if len(others) <= 1:\n        return everyone\n",
           ("tests/test_verdict.py",), "a driver of 15 of 16 schemes is said to drive every scheme"),
    Mutant("paired_range_skips_the_third", "reports/verdict.py",
           "(parts[:2], parts[2:])", "(parts[:2], parts[3:])",
           ("tests/test_verdict.py",), "the paired sentence's range of the other schemes leaves out the third best"),
    Mutant("sweep_chunk_returns_its_heap", "robustness/evaluate.py",
           "    keep_heap()\n", "",
           ("tests/test_robustness_pool.py",), "each chunk faults in again the pages the last one freed"),
    Mutant("sweep_chunk_blas_threads_unlimited", "robustness/sweep.py",
           '    with _blas().limit(limits=1, user_api="blas"):\n', "    with contextlib.nullcontext():\n",
           ("tests/test_robustness_pool.py",), "a chunk's tiny matrix products run on every BLAS thread"),
    Mutant("sweep_blas_controller_never_found_again", "robustness/sweep.py",
           "    if _BLAS is None or _BLAS[0] != n:\n", "    if _BLAS is None:\n",
           ("tests/test_robustness_pool.py",), "a BLAS library loaded after the first chunk is never limited"),
    Mutant("check_complete_takes_any_written_file", "robustness/store.py",
           '                elif (digest := digests[self.chunk_path(c)]) is None or digest != rec.get("sha256"):\n',
           "                elif (digest := digests[self.chunk_path(c)]) is None:\n",
           ("tests/test_run_directory.py",), "the end of a sweep accepts a chunk file it wrote whatever its bytes now are"),
    Mutant("check_complete_missing_file_matches_missing_hash", "robustness/store.py",
           '                elif (digest := digests[self.chunk_path(c)]) is None or digest != rec.get("sha256"):\n',
           '                elif digests[self.chunk_path(c)] != rec.get("sha256"):\n',
           ("tests/test_run_directory.py",), "a deleted chunk whose record lost its hash counts as finished"),
    Mutant("run_writes_among_the_users_files", "robustness/rundir.py",
           "    if foreign:\n        more =", "    if False:\n        more =",
           ("tests/test_cmd_sweep.py", "tests/test_study_wiring.py"),
           "a sweep or a study scatters its files into a directory that is not a run's"),
    Mutant("sweep_takes_any_chunks_directory_for_its_own", "robustness/rundir.py",
           "p.is_dir() and not p.is_symlink() and not any(p.iterdir())", "p.is_dir()",
           ("tests/test_cmd_sweep.py",), "a chunks/ directory of the user's files is taken for a sweep's"),
    Mutant("cli_exit_collects_every_import", "reports/cli.py",
           "    gc.freeze()\n    return code\n", "    return code\n",
           ("tests/test_config.py",), "the console script's exit walks every object of the imports again"),
    Mutant("worker_warm_up_keeps_start_up_objects_collectable", "robustness/pool.py",
           "    _freeze_start_up_objects()\n    return True\n", "    return True\n",
           ("tests/test_robustness_pool.py",), "a worker's exit, which its caller waits for, walks every object of its imports"),
    Mutant("verdict_interval_digits_of_its_own", "reports/verdict.py",
           'of the drifted tubes {bounds(*s.p_unstable_ci)}"',
           'of the drifted tubes [{pct(s.p_unstable_ci[0])}, {pct(s.p_unstable_ci[1])}]"',
           ("tests/test_verdict.py",), "the verdict prints an interval to other digits than the bullets below it"),
    Mutant("certify_tracking_design_drops_outer_loop", "robustness/certify/margin.py",
           "design.sign, box, design.outer)\n", "design.sign, box, None)\n",
           ("tests/test_robustness_certify.py",),
           "a tracking design is certified as its damping loop alone (k* of the wrong loop)"),
    Mutant("study_certifies_tracking_inner_loop", "reports/study_sweep.py",
           "    return rb.margin_summary(tracking, config.uncertainty, tube=tube)\n",
           "    return rb.margin_summary(tracking.inner, config.uncertainty, tube=tube)\n",
           ("tests/test_study_wiring.py",), "the study certifies the tracking sweep's damping loop, not both loops closed"),
    Mutant("certify_design_file_drops_outer_table", "reports/cmd_certify.py",
           "        return config_call(\"design\", model.TrackingDesign, inner, controller, ",
           "        return inner or config_call(\"design\", model.TrackingDesign, inner, controller, ",
           ("tests/test_cmd_certify.py",), "a design file's outer table is read but its damping loop alone is certified"),
    Mutant("arrow_bool_bits_big_endian", "robustness/sample_table.py",
           "np.packbits(v, bitorder=\"little\")", "np.packbits(v, bitorder=\"big\")",
           ("tests/test_robustness_store.py",), "boolean columns written with their bits in the wrong order"),
    Mutant("certificate_of_other_knobs_ranked", "reports/sections/run.py",
           "        if not _same_box(doc, self._certification_box):\n",
           "        if False:\n",
           ("tests/test_report.py",), "a certificate over another box is ranked as the study's loop's k*"),
    Mutant("certificate_of_other_tube_ranked", "reports/sections/run.py",
           "        if not _same_plant(doc.get(\"plant\"), self.plant):\n",
           "        if False:\n",
           ("tests/test_report.py",), "a certificate made on another tube is ranked as the study's loop's k*"),
    Mutant("certificate_last_file_of_a_name_wins", "reports/sections/run.py",
           "        fits = [c for c in self.certificates if c.name == design and self.certificate_mismatch(c) is None]\n",
           "        fits = [c for c in [c for c in self.certificates if c.name == design][-1:]\n"
           "                if self.certificate_mismatch(c) is None]\n",
           ("tests/test_report.py",), "of two certificates of one design, the one later in file order hides the other, "
                                      "even when it certifies another tube"),
    Mutant("certificate_of_other_sign_ranked", "reports/sections/run.py",
           "    if not _close(cert.get(\"sign\"), tuned.get(\"sign\", sign)):\n",
           "    if False:\n",
           ("tests/test_report.py",), "a certificate of the loop of the other feedback sign is ranked as the study's"),
    Mutant("drawing_slots_in_completion_order", "reports/drawing.py",
           "    for i, svg in results:\n", "    for i, (_, svg) in enumerate(results):\n",
           ("tests/test_drawing.py",), "figures drawn on two streams land in the order they finish, not in their slots"),
    Mutant("kernel_rows_keeps_caller_types", "model/kernels_scan.py",
           "    return _writable_c(x, complex)\n",
           "    return np.ascontiguousarray(x, dtype=x.dtype if x.dtype in (np.float64, np.complex128) else complex)\n",
           ("tests/test_kernels.py",), "real or read-only harmonics reach the front kernel: one more compilation each"),
    Mutant("cli_builds_every_parser", "reports/cli.py",
           "    parser = build_parser(_named_command(argv))\n", "    parser = build_parser()\n",
           ("tests/test_lazy_imports.py",), "every command imports all nine commands' stacks (CasADi, matplotlib) to start"),
    Mutant("warm_workers_drops_first", "robustness/pool.py",
           "        if first is not None:\n            pool.submit(first)\n", "",
           ("tests/test_robustness_pool.py",), "the caller's warm-up (the study's reproduction kernels) never runs"),
    Mutant("wanted_figures_least_real_pole", "robustness/evaluate.py",
           "np.max(np.asarray(loop.poles).real, axis=1)", "np.min(np.asarray(loop.poles).real, axis=1)",
           ("tests/test_robustness_evaluate.py",),
           "the worst-case objectives' fast path ranks unstable tubes by the least real pole"),
    Mutant("wanted_figures_skip_the_tracking", "robustness/evaluate.py",
           "    want_tracking = figures is None or any(f in TRACKING_COLUMNS for f in figures)\n",
           "    want_tracking = figures is None\n",
           ("tests/test_robustness_evaluate.py",), "an rms_error objective gets no tracking figures (NaN: failed)"),
    Mutant("wanted_figures_two_loop_never_margins", "robustness/evaluate.py",
           "        margins = figures is None or any(f in LOOP_COLUMNS or f in MULTILOOP_COLUMNS for f in figures)\n",
           "        margins = figures is None\n",
           ("tests/test_robustness_evaluate.py",), "a two-loop margin objective gets NaN margins (every point failed)"),
    Mutant("sensitivity_wants_a_loop_figure", "robustness/sensitivity.py",
           "_FIGURES = _KEEP[:-1]\n", "_FIGURES = (\"damping_db\",)\n",
           ("tests/test_robustness_sensitivity.py",), "the Sobol and one-at-a-time evaluations skip the tracking figures"),
    Mutant("early_takes_the_first_started", "reports/study_design.py",
           "        started = self._calls.pop(key, None)\n",
           "        started = self._calls.pop(next(iter(self._calls), key), None)\n",
           ("tests/test_study_early.py",), "the shape stage takes an input designed early for another design"),
    Mutant("ahead_never_falls_back", "robustness/pool.py",
           "        return value if ok else self._call()\n", "        return value\n",
           ("tests/test_robustness_pool.py",), "a call that failed on the worker returns None instead of raising"),
    Mutant("sweep_starts_workers_for_one_chunk", "robustness/sweep.py",
           "    if backend == \"loky\" and n_jobs >= 2 and len(order) >= 2:\n",
           "    if backend == \"loky\" and n_jobs >= 2:\n",
           ("tests/test_robustness_sweep.py",), "a sweep of one chunk starts a worker it never uses"),
)


@dataclass
class Outcome:
    mutant: Mutant
    status: str  # killed, survived, not applicable, baseline fails
    detail: str
    seconds: float


def _pytest(tests: tuple[str, ...], cache_dir: str, timeout: float, numba_cache: str | None = None) -> tuple[int, str]:
    env = dict(os.environ, PYTHONPYCACHEPREFIX=cache_dir, PYTHONDONTWRITEBYTECODE="1")
    if numba_cache is not None:
        # numba's disk cache is keyed by the caller's own file: a kernel whose jitted callee
        # (in another file) was mutated would run stale compiled code from a shared cache
        env["NUMBA_CACHE_DIR"] = numba_cache
    cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", "-m", "not slow", "-rfE",
           "--no-header", *tests]
    try:
        p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return -1, "timeout"
    return p.returncode, p.stdout + p.stderr


def _killer(output: str) -> str:
    m = re.search(r"^(?:FAILED|ERROR) (\S+)", output, flags=re.M)
    if m:
        return m.group(1)
    lines = [ln for ln in output.splitlines() if ln.strip()]
    return lines[-1] if lines else "(no output)"


JOURNAL = ROOT / "tests" / "mutation" / ".applied.json"


def recover(out=sys.stderr) -> bool:
    """Put back a file left mutated by a run that was cut off; True if one was restored."""
    if not JOURNAL.is_file():
        return False
    saved = json.loads(JOURNAL.read_text(encoding="utf-8"))
    path = ROOT / saved["file"]
    path.write_text(saved["text"], encoding="utf-8")
    JOURNAL.unlink()
    print(f"restored {saved['file']} (mutant {saved['mutant']} was left applied by an interrupted run)",
          file=out)
    return True


class _Restore:
    """Put the original text back whatever happens (exception, Ctrl-C, SIGTERM)."""

    def __init__(self, path: Path, text: str, mutant: str = ""):
        self.path, self.text, self.mutant = path, text, mutant

    def __enter__(self):
        JOURNAL.write_text(json.dumps({"file": str(self.path.relative_to(ROOT)), "mutant": self.mutant,
                                       "text": self.text}), encoding="utf-8")
        self._old = {s: signal.signal(s, self._signal) for s in (signal.SIGINT, signal.SIGTERM)}
        return self

    def _signal(self, signum, frame):
        self.path.write_text(self.text, encoding="utf-8")
        raise KeyboardInterrupt

    def __exit__(self, *exc):
        self.path.write_text(self.text, encoding="utf-8")
        JOURNAL.unlink(missing_ok=True)
        for s, h in self._old.items():
            signal.signal(s, h)
        return False


def run(mutants, timeout: float = 900.0, out=sys.stdout) -> list[Outcome]:
    """Apply each mutant in turn, run its tests and restore the file; returns the outcomes."""
    results: list[Outcome] = []
    baseline: dict[tuple, tuple[int, str]] = {}
    with tempfile.TemporaryDirectory(prefix="pmbc-mutation-") as cache:
        for mu in mutants:
            path = ROOT / mu.file
            t0 = time.perf_counter()
            text = path.read_text(encoding="utf-8") if path.is_file() else ""
            count = text.count(mu.original)
            if count != 1:
                why = "file missing" if not path.is_file() else f"original text found {count} times"
                results.append(Outcome(mu, "not applicable", why, 0.0))
            else:
                found = {t: sorted(str(p.relative_to(ROOT)) for p in ROOT.glob(t) if p.is_file())
                         for t in mu.tests}
                missing = [t for t, hits in found.items() if not hits]
                tests = tuple(h for hits in found.values() for h in hits)
                if not tests:
                    results.append(Outcome(mu, "not applicable", f"no test file ({', '.join(missing)})", 0.0))
                else:
                    if tests not in baseline:
                        baseline[tests] = _pytest(tests, cache, timeout)
                    rc0, out0 = baseline[tests]
                    if rc0 != 0:
                        results.append(Outcome(mu, "baseline fails", _killer(out0), time.perf_counter() - t0))
                    else:
                        with _Restore(path, text, mu.name):
                            path.write_text(text.replace(mu.original, mu.replacement), encoding="utf-8")
                            fresh = tempfile.mkdtemp(prefix="numba-", dir=cache) \
                                if path.name.startswith("kernels") else None
                            rc, output = _pytest(tests, cache, timeout, fresh)
                        if rc == 0:
                            results.append(Outcome(mu, "survived", "", time.perf_counter() - t0))
                        elif rc == 5:
                            results.append(Outcome(mu, "survived", "no default test collected",
                                                   time.perf_counter() - t0))
                        else:
                            results.append(Outcome(mu, "killed", "timeout" if rc == -1 else _killer(output),
                                                   time.perf_counter() - t0))
            r = results[-1]
            print(f"  {r.mutant.name}: {r.status} ({r.seconds:.0f} s)", file=sys.stderr, flush=True)
    return results


def table(results: list[Outcome]) -> str:
    """The results as a plain-text table."""
    w = max(len(r.mutant.name) for r in results)
    lines = [f"{'mutant':<{w}}  {'file':<24}  {'result':<14}  killing test / reason", "-" * (w + 80)]
    for r in results:
        lines.append(f"{r.mutant.name:<{w}}  {r.mutant.file:<24}  {r.status:<14}  {r.detail}")
    n = {s: sum(r.status == s for r in results) for s in ("killed", "survived", "not applicable", "baseline fails")}
    lines.append("-" * (w + 80))
    lines.append(", ".join(f"{v} {k}" for k, v in n.items()) + f" of {len(results)} mutants")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", action="append", metavar="NAME", help="run only this mutant (repeatable)")
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per test run (default 900)")
    args = ap.parse_args(argv)
    recover()
    names = {m.name for m in MUTANTS}
    if len(names) != len(MUTANTS):
        print("error: duplicate mutant names", file=sys.stderr)
        return 2
    chosen = list(MUTANTS)
    if args.only:
        unknown = sorted(set(args.only) - names)
        if unknown:
            print(f"error: unknown mutant(s) {', '.join(unknown)}; see --list", file=sys.stderr)
            return 2
        chosen = [m for m in MUTANTS if m.name in args.only]
    if args.list:
        for m in chosen:
            print(f"{m.name}: {m.file} -> {' '.join(m.tests)}  ({m.why})")
        return 0
    results = run(chosen, timeout=args.timeout)
    print(table(results))
    return 0 if all(r.status == "killed" for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
