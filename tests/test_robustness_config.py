"""robustness.config: the [sweep] table, its validation and the config hash."""

from __future__ import annotations

from dataclasses import replace

import pytest

from pmbc import model
from pmbc import robustness as rb
from pmbc.model import ConfigError


def test_defaults_use_the_paper_design_and_the_stabilising_sign():
    cfg = rb.SweepConfig.from_dict({})
    assert cfg.design == model.PAPER_DESIGN
    assert cfg.tube == model.PAPER_TUBE
    assert cfg.scan == model.PAPER_SCAN
    assert cfg.feedback_sign == 1
    assert cfg.methods == rb.METHODS
    # +1 is the sign that stabilises the paper's design (model.ClosedLoop, independently)
    K = model.controller(model.PAPER_DESIGN, model.PAPER_PHYSICAL)
    assert model.ClosedLoop(model.PAPER_TUBE, K, cfg.feedback_sign).stable


def test_from_dict_reads_every_table():
    cfg = rb.SweepConfig.from_dict({
        "samples": 500, "seed": 3, "chunk_size": 128, "sampler": "sobol", "feedback_sign": -1,
        "methods": ["open_loop_raw", "shaping"], "worst_case": False, "worst_case_budget": 100,
        "design": {"g": 1.4, "r_c_over_r": 30},
        "scan": {"frequency_hz": 20.0},
        "tube": {"K": 2.4e6, "a1": 50.0, "a2": 2.9e7, "d": 0.03, "piston_pole": 20.0},
    })
    assert (cfg.samples, cfg.seed, cfg.chunk_size, cfg.sampler, cfg.feedback_sign) == (500, 3, 128, "sobol", -1)
    assert cfg.methods == ("shaping", "open_loop_raw")  # table order
    assert cfg.design == model.Design(g=1.4, r_c_over_r=30.0, alpha=10.0, c_t=10e-9)
    assert cfg.scan.frequency_hz == 20.0
    assert cfg.tube.piston_pole == 20.0
    assert cfg.n_chunks == 4


@pytest.mark.parametrize("table, fragment", [
    ({"samples": 0}, "samples = 0"),
    ({"samples": -5}, "samples = -5"),
    ({"samples": 10.5}, "samples must be an integer"),
    ({"chunk_size": 0}, "chunk_size = 0"),
    ({"sampels": 10}, "did you mean 'samples'"),
    ({"sampler": "sobel"}, "did you mean 'sobol'"),
    ({"feedback_sign": 0}, "feedback_sign"),
    ({"methods": ["shaping", "feedbak_raw"]}, "did you mean 'feedback_raw'"),
    ({"methods": []}, "at least one"),
    ({"methods": 3}, "list of method names"),
    ({"design": {"g": -1.6}}, "[sweep.design] g = -1.6"),
    ({"design": {"gain": 1.6}}, "sweep.design.gain"),
    ({"scan": {"frequency_hz": 0}}, "[sweep.scan] frequency_hz"),
    ({"scan": {"samples_per_period": 100}}, "power of two"),
    ({"tube": {"K": 1.0}}, "missing a1, a2, d"),
    ({"tube": {"K": 2.4e6, "a1": 50.0, "a2": 2.9e7, "d": 1.0}}, "k0 = K/a2 - d"),
    ({"worst_case_budget": 1}, "worst_case_budget"),
    ({"seed": "abc"}, "seed must be an integer"),
])
def test_bad_sweep_tables_give_one_clear_error(table, fragment):
    with pytest.raises(ConfigError) as err:
        rb.SweepConfig.from_dict(table)
    assert fragment in str(err.value)
    assert "\n" not in str(err.value)


def test_hash_covers_the_table_but_not_the_worst_case_settings():
    src = rb.sweep.source_dict(rb.DEFAULT_UNCERTAINTY)
    base = rb.SweepConfig(samples=100)
    h = rb.config_hash(base, src)
    assert h == rb.config_hash(rb.SweepConfig(samples=100), src)
    assert h == rb.config_hash(base.with_overrides(worst_case=False, worst_case_budget=50), src)
    for change in ({"seed": 1}, {"samples": 101}, {"chunk_size": 64}, {"feedback_sign": -1},
                   {"design": model.Design(g=1.5, r_c_over_r=40, alpha=10)}):
        assert rb.config_hash(base.with_overrides(**change), src) != h, change
    other = rb.sweep.source_dict(rb.Uncertainty(piston_pole=None))
    assert rb.config_hash(base, other) != h


def test_with_overrides_validates():
    with pytest.raises(ConfigError, match="samples = 0"):
        rb.SweepConfig().with_overrides(samples=0)
    assert rb.SweepConfig().with_overrides(samples=None) == rb.SweepConfig()


def _ff(scan=model.PAPER_SCAN, scale=1.0):
    return model.Feedforward(scan, scale * model.triangle_harmonics(scan).astype(complex) * 1e-6, "robust")


_TD = model.TrackingDesign(model.PAPER_DESIGN, model.OuterLoop("integral", k_i=800.0), 1)


def test_hash_covers_the_designed_signal_and_the_tracking_design():
    src = rb.sweep.source_dict(rb.DEFAULT_UNCERTAINTY)
    base = rb.SweepConfig(samples=100, methods=("robust_shaping", "tracking_loop"),
                          feedforward={"robust_shaping": _ff()}, tracking_design=_TD)
    h = rb.config_hash(base, src)
    assert h == rb.config_hash(replace(base, feedforward={"robust_shaping": _ff()}), src)
    assert rb.config_hash(replace(base, feedforward={"robust_shaping": _ff(scale=1 + 1e-9)}), src) != h
    td2 = model.TrackingDesign(model.PAPER_DESIGN, model.OuterLoop("integral", k_i=801.0), 1)
    assert rb.config_hash(replace(base, tracking_design=td2), src) != h
    # the signal reads back from the dict that enters the hash
    d = base.to_dict()["feedforward"]["robust_shaping"]
    assert model.Feedforward.from_dict(d) == _ff()


@pytest.mark.parametrize("kw, fragment", [
    ({"methods": ("robust_shaping",)}, "needs its designed signal"),
    ({"methods": ("feedback_robust_shaping",)}, "needs its designed signal"),
    ({"methods": ("tracking_loop",)}, "needs tracking_design"),
    ({"methods": ("robust_shaping",), "feedforward": {"robust_shaping": _ff(model.Scan(frequency_hz=20.0))}},
     "another scan"),
    ({"feedforward": {"shaping": _ff()}}, "feedforward"),
    ({"feedforward": {"robust_shaping": model.triangle_harmonics(model.PAPER_SCAN)}}, "model.Feedforward"),
    ({"methods": ("tracking_loop",), "tracking_design": _TD, "feedback_sign": -1}, "differs from feedback_sign"),
    ({"tracking_design": model.PAPER_DESIGN}, "TrackingDesign"),
])
def test_data_methods_need_their_data(kw, fragment):
    with pytest.raises(ValueError, match=fragment):
        rb.SweepConfig(**kw)


def test_data_fields_are_not_toml_keys():
    with pytest.raises(ConfigError):
        rb.SweepConfig.from_dict({"tracking_design": {"g": 1.0}})
