"""What the paper prints, quoted verbatim, for the errata check.

These are *quotations*, not results: pmbc never reports them as its own
numbers. :mod:`reports.reproduce` recomputes every one of them from Table 1
and the design knobs and lists each mismatch as an erratum.
"""

from __future__ import annotations

#: Table 2, "Physical parameters", as printed (strings keep the printed precision).
TABLE2 = {"k0": "0.051666", "k": "0.081520", "m": "2.7959e-9", "r": "1.292e-7"}

#: Eq. (8): N_a(s) = 0.287 (s + 10)(s + 1848) / (s^3 + 1858 s^2 + 3.025e7 s + 2.285e9)
EQ8_GAIN = 0.287
EQ8_ZEROS = (-10.0, -1848.0)
EQ8_DEN = (1.0, 1858.0, 3.025e7, 2.285e9)

#: Eq. (9), right-hand side: N_q(s) ~ 0.287 (s + 1858) / (s^3 + 1858 s^2 + 3.025e7 s + 2.285e9)
EQ9_APPROX_ZERO = -1858.0

#: Eq. (10): K(s) = (2.087e7 s + 3.858e10) / (s^3 + 1858 s^2 + 3.025e7 s + 2.285e9)
EQ10_NUM = (2.087e7, 3.858e10)
EQ10_DEN = (1.0, 1858.0, 3.025e7, 2.285e9)

#: Eq. (11): G_cl = G / (1 + K G), i.e. negative feedback, q = r - K v2.
EQ11_SIGN = -1

#: Sections 5.3 and 6: "a damping of about 25dB"; section 4: the resonance "859 Hz"
#: is quoted in the design notes from the FRF (sqrt(a2) / 2 pi).
DAMPING_DB = 25.0
RESONANCE_HZ = 859.0

#: Section 5.1: the chosen knobs; section 5.2: alpha.
DESIGN = {"g": 1.6, "r_c_over_r": 40.0, "alpha": 10.0, "c_t": 10e-9}
