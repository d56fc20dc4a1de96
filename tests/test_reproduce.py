"""``reports.reproduce``: the reproduction.json contract and the errata it finds.

References: Table 2; eq. (8) zeros; eq. (10) coefficients (3 significant
figures); section 5.3 "about 25 dB" (25 +- 1 dB for the sensor voltage).
"""

import json

import numpy as np
import pytest

from pmbc.reports.reproduce import reproduce, summary_lines


@pytest.fixture(scope="module")
def rep():
    return reproduce()


def test_contract_keys(rep):
    assert set(rep["empirical"]) == {"K", "a1", "a2", "d"}
    assert set(rep["physical"]) == {"k", "k0", "m", "r"}
    c = rep["controller"]
    for key in ("g", "r_c", "alpha", "c_t"):
        assert key in c
    for tf in ("N_a", "K"):
        assert c[tf]["den"][0] == 1.0 and len(c[tf]["num"]) >= 1
    assert {e["sign"] for e in rep["loops"]} == {1, -1}
    for e in rep["loops"]:
        for key in ("poles", "stable", "damping_db", "gain_margin", "gain_margin_db", "phase_margin_deg",
                    "modulus_margin", "disk_margin", "delay_margin_s"):
            assert key in e
    for case in ("open_loop_raw", "open_loop_shaped", "closed_loop_raw", "closed_loop_shaped"):
        assert set(rep["scan"][case]) >= {"rms_error", "peak_error", "rms_error_central", "peak_charge"}
    for e in rep["errata"]:
        assert set(e) == {"where", "printed", "computed", "note"}
    json.dumps(rep, allow_nan=False)


def test_numbers_against_the_paper(rep):
    c = rep["controller"]
    np.testing.assert_allclose(sorted(c["N_a_zeros"]), [-1848.0, -10.0], rtol=5e-3)  # eq. (8)
    np.testing.assert_allclose(c["K"]["num"], [2.087e7, 3.858e10], rtol=5e-3)  # eq. (10)
    np.testing.assert_allclose(c["K"]["den"], [1.0, 1858.0, 3.025e7, 2.285e9], rtol=5e-3)
    by_sign = {e["sign"]: e for e in rep["loops"]}
    assert by_sign[1]["stable"] and not by_sign[-1]["stable"]
    assert by_sign[-1]["damping_db"] is None and by_sign[-1]["modulus_margin"] is None
    assert by_sign[1]["damping_v2_db"] == pytest.approx(25.0, abs=1.0)
    assert rep["stabilising_sign"] == 1


def test_errata_found(rep):
    where = {e["where"] for e in rep["errata"]}
    for expected in ("eq. (3), third term", "eq. (6), shunt numerator", "eq. (8), leading coefficient",
                     "eq. (8), denominator", "eq. (11), feedback sign"):
        assert expected in where
    # eq. (10) is reproduced, so it must not be listed
    assert not any(w.startswith("eq. (10)") for w in where)


def test_scan_cases(rep):
    s = rep["scan"]
    assert s["open_loop_shaped"]["rms_error"] < 1e-12 < s["open_loop_raw"]["rms_error"]
    assert s["closed_loop_shaped"]["rms_error"] < 1e-12


def test_summary_mentions_both_signs(rep):
    text = "\n".join(summary_lines(rep))
    assert "UNSTABLE" in text and "stable" in text and "errata found" in text
