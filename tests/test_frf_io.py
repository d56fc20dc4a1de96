"""Reading FRF CSV files (reports.frf_io): layouts, and errors that name the
file, the row (1-based line in the file, header counted), the column and the fix."""

from __future__ import annotations

import numpy as np
import pytest

from pmbc.model.identify import eq4_response
from pmbc.reports.frf_io import FRFLayout, parse_frf_text, read_frf

TABLE1 = np.array([2.3768e6, 46.211, 2.9157e7, 0.029854])
FREQ = np.array([10.0, 100.0, 500.0, 859.0, 1000.0, 2500.0])
G = eq4_response(TABLE1, 2 * np.pi * FREQ)


def num(x) -> str:
    return repr(float(x))


def write(tmp_path, text, name="frf.csv", mode="w"):
    p = tmp_path / name
    if mode == "wb":
        p.write_bytes(text)
    else:
        p.write_text(text)
    return p


def re_im_csv(sep=",", header=("freq_hz", "re", "im")):
    rows = [sep.join(header)] + [sep.join(num(x) for x in (f, g.real, g.imag)) for f, g in zip(FREQ, G)]
    return "\n".join(rows) + "\n"


# --------------------------------------------------------------------------
# layouts
# --------------------------------------------------------------------------


def test_default_layout_needs_no_flags(tmp_path):
    data = read_frf(write(tmp_path, re_im_csv()))
    np.testing.assert_array_equal(data.freq_hz, FREQ)
    np.testing.assert_allclose(data.response, G, rtol=1e-15)


@pytest.mark.parametrize("sep", [",", ";", "\t", " "])
def test_delimiters_are_recognised(tmp_path, sep):
    data = read_frf(write(tmp_path, re_im_csv(sep)))
    np.testing.assert_allclose(data.response, G, rtol=1e-15)


def test_explicit_delimiter(tmp_path):
    data = read_frf(write(tmp_path, re_im_csv(";")), FRFLayout(delimiter=";"))
    assert data.n_points == FREQ.size


def test_comments_blank_lines_bom_and_case(tmp_path):
    text = "# exported by analyser\n\n" + re_im_csv(header=("Freq_Hz", " RE", "Im ")) + "\n\n"
    p = write(tmp_path, ("\ufeff" + text).encode("utf-8"), mode="wb")
    np.testing.assert_allclose(read_frf(p).response, G, rtol=1e-15)


def test_extra_columns_are_ignored(tmp_path):
    rows = ["freq_hz,re,im,coherence"] + [f"{num(f)},{num(g.real)},{num(g.imag)},0.99" for f, g in zip(FREQ, G)]
    np.testing.assert_allclose(read_frf(write(tmp_path, "\n".join(rows))).response, G, rtol=1e-15)


def test_custom_column_names(tmp_path):
    text = re_im_csv(header=("Frequency (Hz)", "Real", "Imag"))
    data = read_frf(write(tmp_path, text), FRFLayout(freq_col="Frequency (Hz)", re_col="real", im_col="IMAG"))
    np.testing.assert_allclose(data.response, G, rtol=1e-15)


@pytest.mark.parametrize("mag_unit, phase_unit", [("linear", "deg"), ("db", "deg"), ("linear", "rad"), ("db", "rad")])
def test_magnitude_phase_layouts(tmp_path, mag_unit, phase_unit):
    mag = np.abs(G) if mag_unit == "linear" else 20 * np.log10(np.abs(G))
    ph = np.angle(G, deg=(phase_unit == "deg"))
    rows = ["f;Mag;Phase"] + [f"{num(f)};{num(m)};{num(p)}" for f, m, p in zip(FREQ, mag, ph)]
    layout = FRFLayout(freq_col="f", mag_col="mag", phase_col="phase", mag_unit=mag_unit, phase_unit=phase_unit)
    data = read_frf(write(tmp_path, "\n".join(rows)), layout)
    np.testing.assert_allclose(data.response, G, rtol=1e-12)


def test_latin1_header_is_text(tmp_path):
    rows = ["freq_hz,mag,phase (\u00b0)"] + [f"{num(f)},{num(abs(g))},{num(np.angle(g, deg=True))}"
                                            for f, g in zip(FREQ, G)]
    p = write(tmp_path, "\n".join(rows).encode("latin-1"), mode="wb")
    data = read_frf(p, FRFLayout(mag_col="mag", phase_col="phase (\u00b0)"))
    np.testing.assert_allclose(data.response, G, rtol=1e-12)


# --------------------------------------------------------------------------
# bad files: one clear ValueError each
# --------------------------------------------------------------------------

HEADER = "freq_hz,re,im\n"


@pytest.mark.parametrize("text, match", [
    (HEADER + "10,1,2\n20,nan,2\n", r"row 3, column 're': nan is not a finite number; remove the row"),
    (HEADER + "10,1,2\n20,1,inf\n", r"row 3, column 'im': inf is not a finite number"),
    ("# c\n" + HEADER + "10,1,2\n30,1,2\n20,1,2\n", r"row 5, column 'freq_hz': frequency 20 Hz is below the previous"
                                                     r" row's 30 Hz; sort the rows"),
    (HEADER + "10,1,2\n10,1,2\n", r"row 3, column 'freq_hz': frequency 10 Hz repeats .*remove or average"),
    (HEADER + "-10,1,2\n20,1,2\n", r"row 2, column 'freq_hz': frequency -10 Hz is not positive; drop DC"),
    (HEADER + "0,1,2\n20,1,2\n", r"row 2, column 'freq_hz': frequency 0 Hz is not positive"),
    ("f,x,y\n1,2,3\n", r"no column 'freq_hz' \(columns found: 'f', 'x', 'y'\); name the columns .*--freq"),
    ("freq_hz,re\n1,2\n", r"no column 'im' \(columns found: 'freq_hz', 're'\)"),
    (HEADER + "10,1,abc\n", r"row 2, column 'im': 'abc' is not a number"),
    (HEADER + "10,1,\n", r"row 2, column 'im' is empty"),
    ("freq_hz;re;im\n10;1,5;2\n", r"row 2, column 're': '1,5' is not a number; export with a decimal point"),
    (HEADER + "10,1\n", r"row 2 has 2 cells but the header \(row 1\) has 3 columns"),
    (HEADER + "10,1,2,7\n", r"row 2 has 4 cells"),
    (HEADER, r"followed by no data rows"),
    ("# only a comment\n\n", r"no header row and no data"),
    ("10,1,2\n20,1,2\n", r"row 1 looks like data, not a header; add a header row"),
    ("freq_hz,re,RE,im\n1,2,3,4\n", r"names column 'RE' twice"),
])
def test_bad_text_names_file_row_column_and_fix(tmp_path, text, match):
    p = write(tmp_path, text, name="sweep.csv")
    with pytest.raises(ValueError, match=match) as exc:
        read_frf(p)
    assert str(exc.value).startswith(str(p))
    assert "\n" not in str(exc.value)


def test_negative_linear_magnitude(tmp_path):
    p = write(tmp_path, "freq_hz,mag,phase\n10,1,0\n20,-2,0\n")
    with pytest.raises(ValueError, match=r"row 3, column 'mag': linear magnitude -2 is negative.*--mag-unit db"):
        read_frf(p, FRFLayout(mag_col="mag", phase_col="phase"))


def test_fewer_rows_than_parameters(tmp_path):
    p = write(tmp_path, HEADER + "10,1,2\n20,1,2\n30,1,2\n")
    with pytest.raises(ValueError, match=r"3 data rows, fewer than the 4 parameters"):
        read_frf(p, min_points=4)
    assert read_frf(p, min_points=3).n_points == 3


@pytest.mark.parametrize("raw, match", [
    (b"", "the file is empty"),
    (b"  \n\n", "the file is empty"),
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", r"not a text file \(NUL byte at offset 8\)"),
    (bytes(range(1, 32)) * 20, "not a text file"),
])
def test_empty_and_binary_files(tmp_path, raw, match):
    with pytest.raises(ValueError, match=match):
        read_frf(write(tmp_path, raw, mode="wb"))


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_frf(tmp_path / "nope.csv")
    with pytest.raises(IsADirectoryError):
        read_frf(tmp_path)


@pytest.mark.parametrize("kwargs, match", [
    ({"mag_col": "mag"}, "--mag is given but --phase is not"),
    ({"phase_col": "p"}, "--phase is given but --mag is not"),
    ({"mag_col": "m", "phase_col": "p", "mag_unit": "decibel"}, "mag_unit"),
    ({"phase_unit": "grad"}, "phase_unit"),
    ({"delimiter": "|"}, "delimiter"),
])
def test_bad_layouts(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FRFLayout(**kwargs)


def test_units_are_case_insensitive():
    layout = FRFLayout(mag_col="m", phase_col="p", mag_unit="dB", phase_unit="Deg")
    assert (layout.mag_unit, layout.phase_unit) == ("db", "deg")


def test_parse_text_labels_errors_with_the_name():
    with pytest.raises(ValueError, match=r"^clip: row 2"):
        parse_frf_text(HEADER + "-1,1,1\n", name="clip")
