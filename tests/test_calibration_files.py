"""Calibration TOML files: round trip, validation, applying them to a run."""

from __future__ import annotations

import pytest

from swarm_fg.calibration.files import (
    CalibrationFile,
    apply_calibration,
    load_calibration,
    load_calibration_file,
    range_law_for,
    save_calibration,
)
from swarm_fg.core.convert import magnitude_to_range_m
from swarm_fg.core.errors import ConfigError, InputError
from swarm_fg.core.events import RobotInfo, RunConfig


def _config() -> RunConfig:
    return RunConfig(robots=(RobotInfo(2, bin=0), RobotInfo(3, bin=1), RobotInfo(4, bin=2)))


def test_round_trip_and_apply(tmp_path):
    p = tmp_path / "c.toml"
    cal = CalibrationFile(
        meta={"method": "test", "source": "unit test"},
        robots={2: {"range_a": 0.11, "range_b": -1.9, "d_min_m": 0.3, "wheel_base_m": 0.105}},
        pairs={(2, 3): {"range_a": 0.09, "range_b": -1.95}},
        default={"range_a": 0.1, "range_b": -2.0},
        noise={"sigma_range_m": 0.072, "huber_k": 1.3},
    )
    save_calibration(p, cal)
    back = load_calibration_file(p)
    assert back.meta["method"] == "test" and "date" in back.meta
    assert back.robots[2]["d_min_m"] == 0.3
    assert back.pairs[(2, 3)] == {"range_a": 0.09, "range_b": -1.95}
    assert back.noise == {"sigma_range_m": 0.072, "huber_k": 1.3}
    assert load_calibration(p) == {2: {"range_a": 0.11, "range_b": -1.9, "wheel_base_m": 0.105}}

    cfg = apply_calibration(_config(), back)
    r2, r3 = cfg.robot(2), cfg.robot(3)
    assert (r2.range_a, r2.range_b, r2.wheel_base_m, r2.bin) == (0.11, -1.9, 0.105, 0)
    assert (r3.range_a, r3.range_b) == (0.1, -2.0)  # the default
    assert range_law_for(cfg, 2, 3) == (0.09, -1.95)  # the pair law
    assert range_law_for(cfg, 2, 4) == (0.11, -1.9)  # falls back to the receiver
    assert cfg.params["calibration"]["method"] == "test"
    # the law inverts consistently with convert
    a, b = range_law_for(cfg, 3)
    assert magnitude_to_range_m(a * 0.61**b, a, b) == pytest.approx(0.61)

    only_own = apply_calibration(_config(), back, use_default=False)
    assert only_own.robot(3).range_a == 0.0
    plain = apply_calibration(_config(), {4: {"range_a": 0.2, "range_b": -1.8, "not_a_field": 1}})
    assert plain.robot(4).range_a == 0.2 and plain.robot(2).range_a == 0.0
    with pytest.raises(ConfigError, match="no range calibration"):
        range_law_for(plain, 2)


def test_invalid_files(tmp_path):
    p = tmp_path / "bad.toml"
    with pytest.raises(InputError):
        load_calibration_file(p)
    p.write_text("[[robots]]\nid = 1\nrange_a = 0.1\nrange_b = 1.5\n")
    with pytest.raises(ConfigError, match="range_b < -0.1"):
        load_calibration_file(p)
    p.write_text("[[robots]]\nrange_a = 0.1\n")
    with pytest.raises(ConfigError, match="id"):
        load_calibration_file(p)
    p.write_text("format = 'other/9'\n")
    with pytest.raises(ConfigError, match="format"):
        load_calibration_file(p)
    p.write_text("this is = = not toml")
    with pytest.raises(ConfigError, match="TOML"):
        load_calibration_file(p)
