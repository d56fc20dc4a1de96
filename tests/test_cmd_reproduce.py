"""``pmbc reproduce`` end to end, and the CLI's one-line errors."""

import json
import subprocess
import sys

from pmbc.reports.cli import main


def test_reproduce_writes_json(tmp_path, capsys):
    assert main(["reproduce", "--out", str(tmp_path / "r")]) == 0
    data = json.loads((tmp_path / "r" / "reproduction.json").read_text())
    assert data["stabilising_sign"] == 1
    assert "errata found" in capsys.readouterr().out


def test_output_path_that_is_a_file_is_one_line_exit_2(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    proc = subprocess.run([sys.executable, "-m", "pmbc.reports.cli", "reproduce", "--out", str(blocker / "sub")],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
    assert proc.stderr.startswith("pmbc reproduce: error:")


def test_unknown_flag_is_one_line_exit_2():
    proc = subprocess.run([sys.executable, "-m", "pmbc.reports.cli", "reproduce", "--bogus"],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
