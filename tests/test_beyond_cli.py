"""``swarm-fg batch --self-calibrate ... --write-calibration``: the updated calibration file."""

from __future__ import annotations

import math

import pytest

from swarm_fg.calibration.files import load_calibration_file
from swarm_fg.cli.main import main
from swarm_fg.core.events import RobotInfo, RunConfig
from swarm_fg.graph.selfcal import updated_calibration


def test_updated_calibration_folds_scales_into_the_law() -> None:
    cfg = RunConfig(robots=(RobotInfo(2, range_a=0.1, range_b=-2.0, wheel_base_m=0.11), RobotInfo(3)))
    cal = updated_calibration(cfg, {"range_scale": {2: (1.05, 0.01)}, "odometry_scale": {3: (1.02, 0.01, 0.98, 0.01)}})
    e2 = cal.robots[2]
    # a magnitude m read as d_host = (m / A)^(1/B) = 1.05 d; the new law gives d itself
    d, m = 0.5, 0.1 * 0.5 ** -2.0 * 1.05 ** -2.0  # magnitude that the old law reads as 1.05 * 0.5
    assert (m / 0.1) ** (1 / -2.0) == pytest.approx(1.05 * d)
    assert (m / e2["range_a"]) ** (1 / e2["range_b"]) == pytest.approx(d)
    assert cal.robots[3]["wheel_base_m"] == pytest.approx(0.11 / 0.98)
    assert cal.robots[3]["odometry_forward_scale"] == 1.02


def test_batch_cli_writes_calibration(tmp_path, capsys) -> None:
    from swarm_fg.io.log import write_log
    from swarm_fg.sim import SimSettings, simulate

    sim = simulate(SimSettings("waypoints", 3, 12.0, seed=2, range_scale_error=0.05))
    path = tmp_path / "run.mcap"
    write_log(path, sim.config, sim.events)
    cal_path = tmp_path / "cal.toml"
    assert main(["batch", str(path), "--out", str(tmp_path / "est.mcap"), "--self-calibrate", "range",
                 "--write-calibration", str(cal_path), "--no-progress", "--no-covariance"]) == 0
    out = capsys.readouterr().out
    assert "range_scale:" in out and "calibration" in out
    cal = load_calibration_file(cal_path)
    assert set(cal.robots) == set(sim.config.robot_ids)
    for rid, e in cal.robots.items():
        assert math.isfinite(e["range_scale_estimated"]) and abs(e["range_scale_estimated"] - 1) < 0.1


def test_write_calibration_needs_self_calibrate(tmp_path, capsys) -> None:
    from swarm_fg.io.log import write_log
    from swarm_fg.sim import SimSettings, simulate

    sim = simulate(SimSettings("static", 2, 3.0, seed=2))
    path = tmp_path / "run.mcap"
    write_log(path, sim.config, sim.events)
    args = ["batch", str(path), "--out", str(tmp_path / "e.mcap"), "--write-calibration", str(tmp_path / "c.toml")]
    assert main([*args, "--no-learn-sigmas"]) != 0
    assert "--self-calibrate" in capsys.readouterr().err
    assert main(args) != 0  # too short to learn the sigmas: nothing to write
    assert "nothing to write" in capsys.readouterr().err and not (tmp_path / "c.toml").exists()
