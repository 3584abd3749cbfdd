"""Units, frames and layering conventions of the core."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from swarm_fg.core import convert
from swarm_fg.core.errors import ConfigError
from swarm_fg.core.events import Landmark, Odometry, RobotInfo, RunConfig, merge_events
from swarm_fg.models import diffdrive, sensor


def test_wrap_angle_range():
    a = np.linspace(-10, 10, 1001)
    w = convert.wrap_angle(a)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    assert np.allclose(np.sin(w), np.sin(a)) and np.allclose(np.cos(w), np.cos(a))
    assert convert.wrap_angle(-math.pi) == pytest.approx(math.pi)


def test_firmware_directions_are_clockwise_degrees():
    # 90 degrees clockwise = to the right = -pi/2 counter-clockwise
    assert convert.firmware_direction_to_bearing(90) == pytest.approx(-math.pi / 2)
    assert convert.firmware_direction_to_bearing(270) == pytest.approx(math.pi / 2)
    assert convert.bearing_to_firmware_direction(math.pi / 2) == 270
    for d in range(0, 360, 2):
        assert convert.bearing_to_firmware_direction(convert.firmware_direction_to_bearing(d)) == d


def test_stepper_speed_quantisation_matches_the_firmware():
    # s = 100..102 -> period 10 -> ceil(102.4) = 103 toggles per 1024 ticks; s = 110 -> period 9 -> 114;
    # |s| > 1024 stops
    assert convert.effective_speed_units(100) == pytest.approx(103)
    assert convert.effective_speed_units(102) == pytest.approx(103)
    assert convert.effective_speed_units(110) == pytest.approx(114)
    assert convert.effective_speed_units(-120) == pytest.approx(-1024 / 8)  # period 8 divides 1024
    assert convert.effective_speed_units(1025) == 0.0
    assert convert.effective_speed_units(0) == 0.0
    # 100 units -> 167.6 steps/s (hardware reference §1.16) x 0.24576 mm/step = 4.12 cm/s (the 2018
    # controller's model, 1024 / 10 units, said 4.10)
    assert convert.speed_units_to_wheel_mps(100) == pytest.approx(0.0412)
    assert convert.speed_units_to_wheel_mps(100) / convert.WHEEL_M_PER_STEP == pytest.approx(167.6, abs=0.05)


def test_power_law_units():
    a_cm, b = 583.9, -1.877
    a_m = convert.power_law_cm_to_m(a_cm, b)
    d_m = 0.5
    assert a_m * d_m**b == pytest.approx(a_cm * (100 * d_m) ** b)
    assert convert.magnitude_to_range_m(convert.range_to_magnitude(d_m, a_m, b), a_m, b) == pytest.approx(d_m)
    assert math.isnan(convert.magnitude_to_range_m(0.0, a_m, b))


def test_wheel_odometry_twist():
    o = Odometry.from_wheels(0.0, 1, 0.02, 0.04, 0.11)
    assert o.v_mps == pytest.approx(0.03)
    assert o.omega_radps == pytest.approx(0.02 / 0.11)  # right faster -> CCW (left turn)


def test_arc_integration_is_exact_on_a_circle():
    v, w = 0.03, math.radians(20)
    pose = np.zeros(3)
    for _ in range(180):
        pose = diffdrive.integrate_twist(pose, v, w, 0.1)
    once = diffdrive.integrate_twist(np.zeros(3), v, w, 18.0)
    assert np.allclose(pose, once, atol=1e-12)
    r = v / w
    assert np.allclose(pose[:2], [r * math.sin(w * 18), r * (1 - math.cos(w * 18))])
    # straight-line limit is continuous
    assert np.allclose(diffdrive.arc_delta(0.1, 1e-12, 2.0), [0.2, 0.0, 2e-12])
    # both branches agree where they meet (|omega| = 1e-9)
    assert np.allclose(diffdrive.arc_delta(0.1, 1.001e-9, 2.0), diffdrive.arc_delta(0.1, 0.999e-9, 2.0), atol=1e-11)


def test_between_inverts_compose():
    rng = np.random.default_rng(0)
    for _ in range(50):
        a = rng.normal(size=3)
        d = rng.normal(size=3)
        d[2] = convert.wrap_angle(d[2])
        assert np.allclose(diffdrive.between(a, diffdrive.compose(a, d)), d)


def test_range_bearing_jacobians_match_numerical_derivatives():
    rng = np.random.default_rng(1)
    pose, target = rng.normal(size=3), rng.normal(size=2) + 2.0
    jo, jt = sensor.range_bearing_jacobian(pose, target)
    eps = 1e-6
    for k in range(3):
        dp = np.zeros(3)
        dp[k] = eps
        hp = np.array(sensor.predict_range_bearing(pose + dp, target))
        hm = np.array(sensor.predict_range_bearing(pose - dp, target))
        assert np.allclose((hp - hm) / (2 * eps), jo[:, k], atol=1e-6)
    for k in range(2):
        dp = np.zeros(2)
        dp[k] = eps
        hp = np.array(sensor.predict_range_bearing(pose, target + dp))
        hm = np.array(sensor.predict_range_bearing(pose, target - dp))
        assert np.allclose((hp - hm) / (2 * eps), jt[:, k], atol=1e-6)


def test_bearing_is_ccw_from_forward():
    # a robot at the origin facing +y sees a point at (-1, 0) on its left: +pi/2
    r, b = sensor.predict_range_bearing(np.array([0.0, 0.0, math.pi / 2]), np.array([-1.0, 0.0]))
    assert r == pytest.approx(1.0) and b == pytest.approx(math.pi / 2)


def test_run_config_validates_ids_and_round_trips():
    cfg = RunConfig(robots=(RobotInfo(1, bin=0), RobotInfo(2, bin=0), RobotInfo(3, bin=1)), landmarks=(Landmark(9, 1, 2),))
    assert cfg.robots_on_bin(0) == (1, 2)
    assert RunConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ConfigError):
        RunConfig(robots=(RobotInfo(1), RobotInfo(1)))
    with pytest.raises(ConfigError):
        RunConfig(robots=(RobotInfo(1),), landmarks=(Landmark(1, 0, 0),))
    with pytest.raises(ConfigError):
        cfg.robot(7)


def test_merge_events_is_time_ordered_and_stable():
    a = [Odometry(0.0, 1, 0, 0), Odometry(1.0, 1, 0, 0)]
    b = [Odometry(0.0, 2, 0, 0), Odometry(0.5, 2, 0, 0)]
    merged = list(merge_events(a, b))
    assert [(e.t, e.robot) for e in merged] == [(0.0, 1), (0.0, 2), (0.5, 2), (1.0, 1)]


def test_core_does_not_load_plotting_vision_or_serial():
    code = (
        "import sys\n"
        "import swarm_fg, swarm_fg.core.events, swarm_fg.core.convert, swarm_fg.core.estimate, swarm_fg.core.run, swarm_fg.io.log\n"
        "import swarm_fg.models.diffdrive, swarm_fg.models.sensor, swarm_fg.metrics.alignment\n"
        "for m in ('swarm_fg.solvers', 'swarm_fg.solvers.tracker', 'swarm_fg.app.pipeline', 'swarm_fg.init', 'swarm_fg.baseline.ukf', 'swarm_fg.sim'):\n"
        "    __import__(m)\n"
        "bad = [m for m in ('matplotlib', 'cv2', 'serial') if m in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == ""


@pytest.mark.parametrize("module, argv, extra", [
    ("cv2", ["mocap", "frame.png", "--json"], "camera"),
    ("foxglove", ["track", "--replay", "RUN", "--foxglove"], "view"),
])
def test_a_command_without_its_extra_says_which_in_one_line(module, argv, extra, tmp_path, monkeypatch, capsys):
    # the optional extras (pyproject.toml): a None in sys.modules makes the import fail as if the
    # package were not installed
    from swarm_fg.cli.main import main

    (tmp_path / "frame.png").write_bytes(b"")
    if "RUN" in argv:
        from swarm_fg.io.log import write_log
        from swarm_fg.sim import SimSettings, simulate

        run_path = tmp_path / "run.mcap"
        sim = simulate(SimSettings("static", 2, 2.0, seed=1))
        write_log(run_path, sim.config, sim.events)
        argv = [str(run_path) if a == "RUN" else a for a in argv]
    monkeypatch.chdir(tmp_path)
    monkeypatch.setitem(sys.modules, module, None)
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err == f"swarm-fg {argv[0]} needs the {extra} extra: pip install 'swarm-fg[{extra}]'\n"


def test_missing_extra_names_only_the_extras_modules():
    from swarm_fg.cli._extras import missing_extra

    assert missing_extra(ModuleNotFoundError("x", name="distributed.client")) == "sweep"
    assert missing_extra(ModuleNotFoundError("x", name="gtsam")) is None
    assert missing_extra(ImportError("x")) is None
