"""The study configuration: defaults, round trip, and one clear line per malformed file."""

import subprocess
import sys

import pytest

from pmbc.model import ConfigError
from pmbc.reports.cli import main
from pmbc.reports.config import StudyConfig, defaults_toml, load_config

try:
    import tomllib
except ImportError:  # pragma: no cover
    import tomli as tomllib


def test_no_file_and_an_empty_file_are_the_paper_study(tmp_path):
    empty = tmp_path / "empty.toml"
    empty.write_text("")
    assert load_config(None).to_dict() == load_config(empty).to_dict() == StudyConfig().to_dict()
    cfg = load_config(None)
    assert cfg.designs.names == ["paper", "nominal", "robust"]
    assert cfg.sweep.samples == 20_000 and cfg.designs.feedback_sign == 1


def test_show_defaults_round_trips(capsys):
    assert main(["config", "--show-defaults"]) == 0
    text = capsys.readouterr().out
    assert text == defaults_toml()
    assert StudyConfig.from_dict(tomllib.loads(text)).to_dict() == StudyConfig().to_dict()
    assert "# " in text and "[uncertainty]" in text  # commented


def test_show_defaults_shows_a_custom_design_that_loads_once_uncommented():
    text = defaults_toml()
    lines = text.splitlines()
    start = lines.index("# [[designs.custom]]")
    example = [ln[2:] for ln in lines[start:start + 5]]
    assert example[0] == "[[designs.custom]]" and all(ln.startswith("# ") for ln in lines[start:start + 5])
    cfg = StudyConfig.from_dict(tomllib.loads(text.replace("\n".join(lines[start:start + 5]), "\n".join(example))))
    (name, design), = cfg.designs.custom
    assert name == "mine" and (design.g, design.r_c_over_r, design.alpha) == (1.6, 40.0, 10.0)  # Table 2's knobs
    assert lines.index("[tuning]") > start  # inside the [designs] part of the file


def test_a_changed_value_and_a_custom_design(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('[study]\nname = "mine"\nseed = 3\n[sweep]\nsamples = 500\n'
                 '[[designs.custom]]\nname = "stiff"\ng = 2.0\nr_c_over_r = 30\nalpha = 10\n')
    cfg = load_config(f)
    assert cfg.name == "mine" and cfg.seed == 3 and cfg.sweep.samples == 500 and cfg.tuning.seed == 3
    assert cfg.designs.names[-1] == "stiff"
    again = StudyConfig.from_dict(tomllib.loads(defaults_toml(cfg)))
    assert again.to_dict() == cfg.to_dict()


BAD = [
    ("[studdy]\nname = 'x'\n", 1, "did you mean 'study'"),
    ("[study]\nnmae = 'x'\n", 2, "did you mean 'name'"),
    ("[study]\nseed = 'zero'\n", 2, "seed"),
    ("[study]\njobs = 0\n", 2, "jobs = 0"),
    ("[study]\njobs = -2\n", 2, "jobs"),
    ("\n[tuning]\ng_bounds = [5.0, 1.0]\n", 3, "g_bounds"),
    ("[plant]\nfrf = 'missing.csv'\n", 2, "does not exist"),
    ("[plant]\nK = 2e6\n[plant.frf]\npath = 'x.csv'\n", 2, "both an FRF"),
    ("[uncertainty.gain_factor]\ndistribution = 'normal'\nmean = 1.0\nstd = -0.1\n", 1, "std"),
    ("[sweep]\nsamples = 0\n", 2, "samples"),
    ("[scan]\nfrequency_hz = -40.0\n", 2, "frequency_hz"),
    ("[uncertainty.resonance_factor]\ndistribution = 'uniformm'\nlow = 0.9\nhigh = 1.1\n", 2, "uniform"),
    ("[study]\nname = 'x\n", None, "not valid TOML"),
    ("[[designs.custom]]\nname = 'a'\nr_c_over_r = 3\nalpha = 1\n", 1, "missing g"),
    ("[sweep]\nseed = 4\n", 2, "set the seed in [study]"),
    ("[study]\nbackend = 'spark'\n", 2, "backend"),
    ("[study]\nname = 5\n", 2, "name must be a string"),
    ("[uncertainty.gain_factor]\ndistribution = 'uniform'\nlow = 1.2\nhigh = 0.8\n", 1, "gain_factor"),
    ("[designs]\npaper = false\nnominal = false\nrobust = false\n", 1, "no design"),
]


@pytest.mark.parametrize("text,line,needle", BAD)
def test_malformed_config_is_one_line_exit_2(tmp_path, capsys, text, line, needle):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    assert main(["study", "--config", str(f), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("pmbc study: error:")
    assert needle in err
    if line is not None:
        assert f"bad.toml:{line}" in err, err
    assert not (tmp_path / "run").exists()  # nothing was started


def test_load_config_raises_configerror_with_the_key(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[scan]\nmax_harmonic = 0\n")
    with pytest.raises(ConfigError) as exc:
        load_config(f)
    assert exc.value.key.startswith("scan")


def test_config_check_and_subprocess_error(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[study]\nseed = 7\n")
    proc = subprocess.run([sys.executable, "-m", "pmbc.reports.cli", "config", "--check", str(f)],
                          capture_output=True, text=True)
    assert proc.returncode == 0 and "seed = 7" in proc.stdout
    f.write_text("[study]\nseeed = 7\n")
    proc = subprocess.run([sys.executable, "-m", "pmbc.reports.cli", "config", "--check", str(f)],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "did you mean 'seed'" in proc.stderr


def test_missing_config_file_is_one_line(capsys, tmp_path):
    assert main(["study", "--config", str(tmp_path / "nope.toml")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "does not exist" in err


def test_the_console_script_runs_the_command_then_freezes_what_is_left_for_the_exit(monkeypatch, capsys):
    # reference: the interpreter's own count of frozen objects (gc.get_freeze_count) and the
    # command's output, through the entry point installed for `pmbc`
    import gc
    from importlib.metadata import entry_points

    (script,) = entry_points(group="console_scripts", name="pmbc")
    entry = script.load()
    try:
        for argv, code in ((["config", "--show-defaults"], 0), (["config", "--check", "missing.toml"], 2)):
            gc.unfreeze()
            monkeypatch.setattr(sys, "argv", ["pmbc"] + argv)
            assert entry() == code
            assert gc.get_freeze_count() > 1000  # every object of the imports, skipped at the exit
        out = capsys.readouterr()
        assert out.out.startswith(defaults_toml()) and "pmbc config: error:" in out.err
    finally:
        gc.unfreeze()  # this test process goes on, its garbage collected as before
