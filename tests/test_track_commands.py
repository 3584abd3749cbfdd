"""Commands through a live `swarm-fg track --port` session (issue 25): `swarm-fg send` to a running
session, scripts, safe ends and the dead-man timeout, against the simulator's pty gateway."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from swarm_fg.cli.main import main
from swarm_fg.core.events import Command, Odometry, RawSerial
from swarm_fg.io.control_socket import request, socket_path
from swarm_fg.io.log import read_log
from swarm_fg.io.serial_transport import write_registry
from swarm_fg.protocol import legacy, v2
from swarm_fg.sim import SimSettings, simulate
from swarm_fg.sim.virtual_gateway import PtyGateway

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs a pseudo-terminal")

CLI = [sys.executable, "-m", "swarm_fg.cli.main"]


class _Gateway:
    """An in-process pty gateway (5 robots, ids 2..6) that notes the wall time each host command arrives."""

    def __init__(self, tmp_path, protocol: str, duration_s: float = 40.0) -> None:
        run = simulate(SimSettings("flock", 5, duration_s, seed=3))
        self.registry = tmp_path / "robots.toml"
        write_registry(run.config, self.registry)
        self.gw = PtyGateway(run.config, run.events, protocol, speed=1.0)
        self.received: list[tuple[float, Command]] = []
        answer = self.gw._answer

        def noting(data: bytes) -> list[bytes]:
            n = len(self.gw.commands_received)
            out = answer(data)
            now = time.monotonic()
            self.received += [(now, c) for c in self.gw.commands_received[n:]]
            return out

        self.gw._answer = noting
        self.gw.start()

    @property
    def device(self) -> str:
        return self.gw.device_path

    def close(self) -> None:
        self.gw.close()


def _track(gw: _Gateway, tmp_path, protocol: str, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(CLI + ["track", "--port", gw.device, "--robots", str(gw.registry), "--protocol", protocol,
                                   "--record", str(tmp_path / "rec.mcap"), "--no-progress", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_session(device: str, proc: subprocess.Popen, timeout_s: float = 60.0) -> None:
    end = time.time() + timeout_s
    while time.time() < end:
        assert proc.poll() is None, proc.communicate()
        if socket_path(device).exists() and (request(device, {"action": "ping"}) or {}).get("ok"):
            return
        time.sleep(0.1)
    raise AssertionError("the session's control socket never answered")


def _end(proc: subprocess.Popen, sig=None) -> tuple[str, str]:
    import signal

    proc.send_signal(sig or signal.SIGINT)
    return proc.communicate(timeout=60)


@pytest.mark.parametrize("protocol", ["legacy", "v2"])
def test_send_goes_through_the_running_session_and_is_recorded(tmp_path, capsys, protocol):
    gw = _Gateway(tmp_path, protocol)
    try:
        track = _track(gw, tmp_path, protocol)
        _wait_for_session(gw.device, track)
        time.sleep(1.0)
        lat = []
        for right, left in ((200, 200), (150, 100), (0, 0), (120, 120)):
            t_issued = time.monotonic()
            assert main(["send", "--port", gw.device, "--protocol", protocol, "drive", "3", str(right), str(left)]) == 0
            assert "sent through the session" in capsys.readouterr().out
            end = time.monotonic() + 2.0
            got: list = []
            while not got and time.monotonic() < end:
                got = [(t, c) for t, c in gw.received if c.robot == 3 and c.name == "drive" and c.right_speed == right
                       and t >= t_issued]
                time.sleep(0.001)
            assert got, gw.received
            lat.append(got[0][0] - t_issued)
            time.sleep(0.5)
        print(f"{protocol}: send -> gateway latency ms: {np.round(np.array(lat) * 1e3, 1)}")
        # a new send process hands the command to the session without the gateway's imports (numpy, serial)
        probe = ("import sys; from swarm_fg.cli.main import main; rc = main(sys.argv[1:]); "
                 "print('heavy', sorted(m for m in ('numpy', 'serial', 'gtsam') if m in sys.modules)); sys.exit(rc)")
        res = subprocess.run([sys.executable, "-c", probe, "send", "--port", gw.device, "--protocol", protocol,
                              "drive", "3", "120", "120"], capture_output=True, text=True, timeout=60)
        assert res.returncode == 0 and "heavy []" in res.stdout, (res.stdout, res.stderr)
        time.sleep(0.5)
        # a robot the session does not know, and bad values: one line, nothing sent
        n = len(gw.received)
        assert main(["send", "--port", gw.device, "--protocol", protocol, "drive", "9", "100", "100"]) == 2
        err = capsys.readouterr().err.strip()
        assert "robot 9 is not in this session's registry" in err and len(err.splitlines()) == 1
        assert main(["send", "--port", gw.device, "--protocol", protocol, "drive", "3", "5000", "0"]) == 2
        assert len(capsys.readouterr().err.strip().splitlines()) == 1
        other = "v2" if protocol == "legacy" else "legacy"
        assert main(["send", "--port", gw.device, "--protocol", other, "stop", "3"]) == 2
        assert f"speaks {protocol}" in capsys.readouterr().err
        if protocol == "legacy":  # a second session on the port is refused in one line, without touching it
            second = subprocess.run(CLI + ["track", "--port", gw.device, "--robots", str(gw.registry), "--no-progress"],
                                    capture_output=True, text=True, timeout=60)
            assert second.returncode != 0 and "another swarm-fg session owns" in second.stderr
            assert len(second.stderr.strip().splitlines()) == 1
        assert len(gw.received) == n
        time.sleep(1.0)
        out, err = _end(track)
    finally:
        if track.poll() is None:
            track.kill()
        gw.close()
    assert track.returncode == 130, err
    assert "session end (interrupted): sent stop to robots [3]" in err and "Traceback" not in err
    assert not socket_path(gw.device).exists()
    log = read_log(tmp_path / "rec.mcap")
    cmds = [c for c in log.commands if c.robot == 3]
    assert [(c.name, c.right_speed, c.left_speed) for c in cmds] == [
        ("drive", 200, 200), ("drive", 150, 100), ("drive", 0, 0), ("drive", 120, 120), ("drive", 120, 120),
        ("stop", 0, 0)]
    tx = [r for r in log.raw_serial if r.direction == "tx"]
    assert len(tx) >= 5
    if protocol == "legacy":  # the odometry each command implies, at its time, in the recording
        from swarm_fg.core.convert import speed_units_to_wheel_mps, wheel_speeds_to_twist

        at = {o.t: o for o in log.odometry if o.robot == 3}
        for c in cmds:  # the odometry a command implies starts at the command's time
            v, w = wheel_speeds_to_twist(speed_units_to_wheel_mps(c.left_speed), speed_units_to_wheel_mps(c.right_speed), 0.11)
            assert at[c.t].v_mps == pytest.approx(v) and at[c.t].omega_radps == pytest.approx(w)
        assert [c for _, c in gw.received if c.robot == 3][-1].name == "drive"  # legacy stop = DRIVE 0 0
    else:
        assert [c for _, c in gw.received if c.robot == 3][-1].name == "stop"
    assert max(lat) < 0.5  # (a loose bound under test load; benchmarks/bench_session.py measures it)


def test_send_without_a_session_opens_the_port(tmp_path, capsys):
    gw = _Gateway(tmp_path, "legacy", duration_s=5.0)
    try:
        assert main(["send", "--port", gw.device, "drive", "4", "100", "100"]) == 0
        assert "sent (legacy robots do not acknowledge)" in capsys.readouterr().out
        time.sleep(0.3)
        assert any(c.robot == 4 and c.name == "drive" for _, c in gw.received)
    finally:
        gw.close()


@pytest.mark.parametrize("protocol", ["legacy", "v2"])
def test_a_script_runs_and_the_session_ends_with_every_robot_stopped(tmp_path, protocol):
    script = tmp_path / "s.toml"
    script.write_text('duration_s = 4.0\n'
                      '[[step]]\nt_s = 0.5\ncommand = "drive"\nrobot = 2\nargs = { right = 200, left = 200 }\n'
                      '[[step]]\nt_s = 1.0\ncommand = "drive"\nrobot = 4\nargs = { right = 100, left = -100 }\n'
                      '[[step]]\nt_s = 2.0\ncommand = "auto"\nrobot = 5\n')
    gw = _Gateway(tmp_path, protocol)
    try:
        track = _track(gw, tmp_path, protocol, "--script", str(script))
        out, err = track.communicate(timeout=90)
    finally:
        gw.close()
    assert track.returncode == 0, err
    assert "session end (script done): sent stop to robots [2, 4, 5]" in err
    log = read_log(tmp_path / "rec.mcap")
    names = [(c.robot, c.name) for c in log.commands]
    assert names == [(2, "drive"), (4, "drive"), (5, "auto"), (2, "stop"), (4, "stop"), (5, "stop")]
    t = [c.t for c in log.commands]
    assert t[1] - t[0] == pytest.approx(0.5, abs=0.05) and t[2] - t[0] == pytest.approx(1.5, abs=0.05)
    assert {c.robot for _, c in gw.received} == {2, 4, 5}


def test_the_dead_man_stops_the_moving_robots(tmp_path, capsys):
    gw = _Gateway(tmp_path, "legacy")
    try:
        track = _track(gw, tmp_path, "legacy", "--dead-man", "1.5")
        _wait_for_session(gw.device, track)
        assert main(["send", "--port", gw.device, "drive", "6", "100", "100"]) == 0
        time.sleep(3.0)
        out, err = _end(track)
    finally:
        if track.poll() is None:
            track.kill()
        gw.close()
    assert "dead-man: no command or operator for 1.5 s; sent stop to robots [6]" in err
    cmds = [(c.robot, c.name) for c in read_log(tmp_path / "rec.mcap").commands]
    assert cmds[:2] == [(6, "drive"), (6, "stop")]


_MANOEUVRE = ('duration_s = 14.0\n'
              '[[step]]\nt_s = 0.0\ncommand = "drive"\nrobot = 0\nargs = { right = 150, left = 150 }\n'
              '[[step]]\nt_s = 6.0\ncommand = "drive"\nrobot = 0\nargs = { right = 100, left = -100 }\n'
              '[[step]]\nt_s = 11.0\ncommand = "stop"\nrobot = 0\n')
_SEND_AT_S, _SEND = 3.0, (4, 200, 120)  # a send call during the script: robot 4 onto an arc
# the first command at once: before the robots' first frames reach the host (the gateway's answer to it
# was stamped ahead of playback until 2026-12-22, 0.02-0.07 m)


@pytest.mark.parametrize("protocol", ["legacy", "v2"])
def test_robots_moved_only_through_the_session_are_tracked_against_the_truth(tmp_path, capsys, protocol):
    """5 robots moved only by what the session sends (a script, and one `swarm-fg send` call), the
    simulator's truth made from the same commands (the scripted scenario): the recorded live estimate's
    aligned error, and every command in the recording with (legacy) the odometry it implies."""
    from swarm_fg.app.script import load_script, sim_steps
    from swarm_fg.core.estimate import SwarmEstimate
    from swarm_fg.core.events import GroundTruth, Scan
    from swarm_fg.metrics import evaluate

    path = tmp_path / "m.toml"
    path.write_text(_MANOEUVRE)
    steps = sim_steps(load_script(path)) + ((_SEND_AT_S,) + _SEND,)
    run = simulate(SimSettings("scripted", 5, 16.0, seed=3, drive_steps=steps))  # direct feed: 0.012 m
    write_registry(run.config, tmp_path / "robots.toml")
    gw = PtyGateway(run.config, run.events, protocol, speed=1.0)
    gw.start()
    try:
        track = subprocess.Popen(CLI + ["track", "--port", gw.device_path, "--robots", str(tmp_path / "robots.toml"),
                                        "--protocol", protocol, "--record", str(tmp_path / "rec.mcap"), "--no-progress",
                                        "--script", str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        while not gw.reader_connected():
            assert track.poll() is None, track.communicate()
            time.sleep(0.002)
        t_open = time.monotonic()
        while time.monotonic() < t_open + _SEND_AT_S:
            time.sleep(0.002)
        assert main(["send", "--port", gw.device_path, "--protocol", protocol, "drive", *map(str, _SEND)]) == 0
        out, err = track.communicate(timeout=90)
    finally:
        gw.close()
    assert track.returncode == 0, err
    assert "session end (script done): sent stop to robots [2, 3, 4, 5, 6]" in err
    log = read_log(tmp_path / "rec.mcap")
    sent = [(c.robot, c.name, c.right_speed, c.left_speed) for c in log.commands]
    assert sent[:3] == [(0, "drive", 150, 150), (4, "drive", 200, 120), (0, "drive", 100, -100)]
    assert sent[3][:2] == (0, "stop") and sorted(sent[4:]) == [(r, "stop", 0, 0) for r in (2, 3, 4, 5, 6)]
    tx = [r for r in log.raw_serial if r.direction == "tx"]
    assert len(tx) >= len(sent)
    if protocol == "legacy":
        from swarm_fg.core.convert import speed_units_to_wheel_mps, wheel_speeds_to_twist

        for c in log.commands:
            for r in ((2, 3, 4, 5, 6) if c.robot == 0 else (c.robot,)):
                o = [o for o in log.odometry if o.robot == r and 0 <= o.t - c.t < 1e-3]  # (one robot after another: nudged apart)
                right, left = (c.right_speed, c.left_speed) if c.name == "drive" else (0, 0)
                v, w = wheel_speeds_to_twist(speed_units_to_wheel_mps(left), speed_units_to_wheel_mps(right), 0.11)
                assert o and o[0].v_mps == pytest.approx(v) and o[0].omega_radps == pytest.approx(w), (c, r, o)
    sim_scans = [e for e in run.events if isinstance(e, Scan)]
    pairs = {}
    for s in sim_scans:
        pairs.setdefault(s.robot, []).append(s)
    host = {}
    for s in log.scans:
        host.setdefault(s.robot, []).append(s)
    offset = float(np.median([h.t - s.t for r in pairs for s, h in zip(pairs[r], host.get(r, []))]))
    est = SwarmEstimate.from_pose_events("isam2", log.estimates["isam2"])
    from swarm_fg.core.estimate import RobotTrajectory

    est = SwarmEstimate(est.method, {r: RobotTrajectory(r, tr.t - offset, tr.poses, tr.cov)
                                     for r, tr in est.trajectories.items()}, est.runtime_s, est.info)
    err_m = evaluate(est, [e for e in run.events if isinstance(e, GroundTruth)], dt_s=0.5).mean_position_error_m
    print(f"{protocol}: 5 robots moved through the session, live aligned error {err_m:.4f} m (offset {offset * 1e3:.1f} ms)")

    assert err_m < 0.03


def test_shipped_scripts_load_and_bad_scripts_are_one_line_errors(tmp_path, capsys):
    from swarm_fg.app.script import load_script, sim_steps, shipped_scripts
    from swarm_fg.app.session import CommandSession

    config = simulate(SimSettings("static", 5, 1.0, seed=1)).config
    check = CommandSession(None, config).check
    shipped = shipped_scripts()
    assert set(shipped) == {"line", "circle", "rotate", "flock-auto"}
    for name, path in shipped.items():
        script = load_script(path, check=check)
        assert script.steps and script.duration_s >= script.steps[-1].t_s
        assert len(sim_steps(script)) == len(script.steps)
    write_registry(config, tmp_path / "robots.toml")
    for text, why in (('[[step]]\nt_s = 0\ncommand = "drive"\nrobot = 9\nargs = { right = 1, left = 1 }\n', "robot 9"),
                      ('[[step]]\nt_s = 0\ncommand = "drive"\nrobot = 2\nargs = { right = 5000, left = 1 }\n', "speed"),
                      ('[[step]]\nt_s = -1\ncommand = "stop"\nrobot = 2\n', "t_s"),
                      ('[[step]]\nt_s = 0\ncommand = "fly"\nrobot = 2\n', "command")):
        (tmp_path / "bad.toml").write_text(text)
        assert main(["track", "--port", str(tmp_path / "no-tty"), "--robots", str(tmp_path / "robots.toml"),
                     "--script", str(tmp_path / "bad.toml")]) == 2
        err = capsys.readouterr().err.strip()
        assert why in err and len(err.splitlines()) == 1, err
