"""``pmbc identify``: files written, summary printed, one-line errors with exit code 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pmbc import model
from pmbc.model.identify import synthetic_frf
from pmbc.reports.cli import main

try:
    import tomllib
except ImportError:  # pragma: no cover - python 3.10
    import tomli as tomllib

CONTRACT_KEYS = {"empirical", "std_errors", "physical", "resonance_hz", "damping_ratio", "residual_rms", "warnings"}


def save_re_im(path: Path, data, header="freq_hz,re,im", sep=",") -> Path:
    np.savetxt(path, np.c_[data.freq_hz, data.response.real, data.response.imag], delimiter=sep,
               header=header, comments="")
    return path


@pytest.fixture(scope="module")
def frf_csv(tmp_path_factory):
    return save_re_im(tmp_path_factory.mktemp("frf") / "sweep.csv", synthetic_frf(noise=0.01, seed=1))


def run_ok(argv, capsys):
    rc = main(["identify", *map(str, argv)])
    out = capsys.readouterr()
    assert rc == 0, out.err
    return out.out


def run_fail(argv, capsys) -> str:
    rc = main(["identify", *map(str, argv)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("pmbc identify: error: ") and err.count("\n") == 1, err
    return err


def test_writes_identified_json_and_plant_toml(frf_csv, tmp_path, capsys):
    out = run_ok([frf_csv, "--out", tmp_path / "id"], capsys)
    doc = json.loads((tmp_path / "id" / "identified.json").read_text())
    assert CONTRACT_KEYS <= set(doc)
    assert set(doc["empirical"]) == set(doc["std_errors"]) == {"K", "a1", "a2", "d"}
    assert set(doc["physical"]) == {"k", "k0", "m", "r"}
    assert doc["source"]["file"] == str(frf_csv) and len(doc["source"]["sha256"]) == 64
    # Table 1 within the reported errors (1 % noise)
    for name, ref in model.PAPER_EMPIRICAL.to_dict().items():
        assert abs(doc["empirical"][name] - ref) < 4 * doc["std_errors"][name], name
    plant = tomllib.loads((tmp_path / "id" / "plant.toml").read_text())
    assert set(plant) == {"plant"} and set(plant["plant"]) == {"K", "a1", "a2", "d"}
    assert plant["plant"] == doc["empirical"]  # full precision, same numbers
    text = (tmp_path / "id" / "plant.toml").read_text()
    assert str(frf_csv) in text and doc["created"][:10] in text
    # the summary: parameters with errors, resonance, damping, residual, warnings
    for piece in ("K  = ", "+-", "resonance 859.", "damping ratio", "residual", "warnings: none", "plant.toml"):
        assert piece in out, piece


def test_plant_toml_builds_the_tube(frf_csv, tmp_path, capsys):
    run_ok([frf_csv, "--out", tmp_path], capsys)
    p = tomllib.loads((tmp_path / "plant.toml").read_text())["plant"]
    tube = model.Tube.from_empirical(model.EmpiricalFit(**p))
    assert tube.empirical.resonance_hz == pytest.approx(859.4, abs=0.5)


def test_default_out_dir(frf_csv, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run_ok([frf_csv], capsys)
    assert (tmp_path / "out" / "identify" / "identified.json").is_file()
    assert (tmp_path / "out" / "identify" / "plant.toml").is_file()


def test_magnitude_phase_flags(tmp_path, capsys):
    d = synthetic_frf(noise=0.01, seed=2)
    path = tmp_path / "polar.csv"
    np.savetxt(path, np.c_[d.freq_hz, 20 * np.log10(np.abs(d.response)), np.angle(d.response, deg=True)],
               delimiter=";", header="Freq (Hz);Mag (dB);Phase (deg)", comments="")
    run_ok([path, "--out", tmp_path / "o", "--freq", "Freq (Hz)", "--mag", "Mag (dB)", "--mag-unit", "db",
            "--phase", "Phase (deg)"], capsys)
    doc = json.loads((tmp_path / "o" / "identified.json").read_text())
    assert doc["resonance_hz"] == pytest.approx(859.4, abs=0.1)


def test_full_fit_writes_the_piston_pole(tmp_path, capsys):
    tube = model.Tube(model.PAPER_PHYSICAL, piston_pole=10.0)
    path = save_re_im(tmp_path / "low.csv", synthetic_frf(tube, noise=0.01, seed=3))
    out = run_ok([path, "--out", tmp_path / "o", "--full"], capsys)
    doc = json.loads((tmp_path / "o" / "identified.json").read_text())
    assert doc["model"] == "eq3" and doc["piston_pole"]["identified"] is True
    plant = tomllib.loads((tmp_path / "o" / "plant.toml").read_text())["plant"]
    assert plant["piston_pole"] == pytest.approx(10.0, rel=0.1)
    assert "piston_pole" in out


def test_unidentified_piston_pole_is_left_out_of_the_plant(tmp_path, capsys):
    tube = model.Tube(model.PAPER_PHYSICAL, piston_pole=0.5)
    path = save_re_im(tmp_path / "band.csv", synthetic_frf(tube, noise=0.01, seed=3))
    run_ok([path, "--out", tmp_path / "o", "--full"], capsys)
    text = (tmp_path / "o" / "plant.toml").read_text()
    assert "# piston_pole = " in text and "NOT identified" in text
    assert "piston_pole" not in tomllib.loads(text)["plant"]


def test_robust_loss_and_band_flags(tmp_path, capsys):
    path = save_re_im(tmp_path / "dirty.csv", synthetic_frf(noise=0.01, seed=4, outliers=0.1))
    out = run_ok([path, "--out", tmp_path / "o", "--loss", "soft_l1", "--fmin", "100", "--fmax", "2000"], capsys)
    doc = json.loads((tmp_path / "o" / "identified.json").read_text())
    assert doc["loss"] == "soft_l1" and doc["band_hz"][0] >= 100 and doc["band_hz"][1] <= 2000
    assert doc["n_outliers"] > 0 and "outliers" in out


def test_warnings_are_printed_and_saved(tmp_path, capsys):
    path = save_re_im(tmp_path / "narrow.csv", synthetic_frf(freq_hz=np.linspace(10, 500, 200), noise=0.01))
    out = run_ok([path, "--out", tmp_path / "o"], capsys)
    doc = json.loads((tmp_path / "o" / "identified.json").read_text())
    assert any("above the measured band" in w for w in doc["warnings"])
    assert "above the measured band" in out
    assert "# warning: " in (tmp_path / "o" / "plant.toml").read_text()


@pytest.mark.parametrize("content, extra, match", [
    ("freq_hz,re,im\n10,1,2\n20,nan,2\n30,1,1\n40,1,1\n", [], r"bad\.csv: row 3, column 're': nan"),
    ("freq_hz,re,im\n10,1,2\n5,1,2\n30,1,1\n40,1,1\n", [], r"row 3, column 'freq_hz'.*sort the rows"),
    ("freq_hz,re,im\n10,1,2\n10,1,2\n30,1,1\n40,1,1\n", [], r"repeats"),
    ("freq_hz,re,im\n-10,1,2\n20,1,2\n30,1,1\n40,1,1\n", [], r"not positive"),
    ("f,a,b\n1,2,3\n", [], r"no column 'freq_hz' \(columns found: 'f', 'a', 'b'\)"),
    ("freq_hz,re,im\n10,1,2\n20,1,2\n30,1,1\n", [], r"3 data rows, fewer than the 4 parameters"),
    ("freq_hz,re,im\n10,1,2\n20,1,2\n30,1,1\n40,1,1\n", ["--full"], r"4 data rows, fewer than the 5 parameters"),
    ("freq_hz,re,im\n10,x,2\n", [], r"'x' is not a number"),
    ("", [], r"the file is empty"),
    ("freq_hz,re,im\n10,1,2\n", ["--mag", "m"], r"--mag is given but --phase is not"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, content, extra, match):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    err = run_fail([path, "--out", tmp_path / "o", *extra], capsys)
    assert __import__("re").search(match, err), err
    assert not (tmp_path / "o").exists()


def test_missing_file_and_binary_file(tmp_path, capsys):
    err = run_fail([tmp_path / "nope.csv", "--out", tmp_path / "o"], capsys)
    assert "nope.csv" in err
    (tmp_path / "x.bin").write_bytes(b"\x00\x01\x02" * 100)
    assert "not a text file" in run_fail([tmp_path / "x.bin"], capsys)


def test_out_is_a_file(frf_csv, tmp_path, capsys):
    (tmp_path / "f").write_text("")
    assert "is a file, not a directory" in run_fail([frf_csv, "--out", tmp_path / "f"], capsys)


def test_failed_fit_writes_json_but_no_plant(tmp_path, capsys):
    d = synthetic_frf(noise=0.01, seed=1)
    path = save_re_im(tmp_path / "flipped.csv", type(d)(d.freq_hz, -d.response))
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "plant.toml").write_text("[plant]\n")  # from an older run
    rc = main(["identify", str(path), "--out", str(tmp_path / "o")])
    cap = capsys.readouterr()
    assert rc == 2 and cap.err.count("\n") == 1
    assert "not physical" in cap.err or "does not fit the data" in cap.err
    assert "opposite sign" in cap.err and "opposite sign" in cap.out  # the diagnosis is the fix
    assert (tmp_path / "o" / "identified.json").is_file()
    assert not (tmp_path / "o" / "plant.toml").exists()


def test_help_has_examples(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["identify", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "examples:" in out and "--mag-unit" in out and "--full" in out


def _pmbc() -> list:
    exe = Path(sys.executable).with_name("pmbc")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "pmbc.reports.cli"]


def test_console_script_bad_file_exit_2_one_line_no_traceback(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("freq_hz,re,im\n10,1,2\n20,1,inf\n30,1,1\n40,1,1\n")
    proc = subprocess.run([*_pmbc(), "identify", str(bad), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert proc.stderr.startswith("pmbc identify: error: ") and "row 3, column 'im'" in proc.stderr
