"""End to end: simulator on a pseudo-terminal -> ``swarm-fg track --port`` -> estimates, both
protocols; for v2 the live estimate equals ``swarm-fg track --replay`` of the recorded log."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from swarm_fg.io.log import read_log
from swarm_fg.io.serial_transport import write_registry
from swarm_fg.sim.virtual_gateway import PtyGateway


def _run(protocol: str):
    from swarm_fg.sim import SimSettings, simulate

    # legacy robots report no odometry: it comes from this host's commands, and the simulated
    # run's commands were not sent by the tracker; so legacy gets robots that stay put (as they
    # boot), v2 robots drive circles and report what they execute
    return simulate(SimSettings("circle" if protocol == "v2" else "static", 3, 10.0, seed=5))


def _live(run, protocol: str, tmp_path):
    reg = tmp_path / "robots.toml"
    write_registry(run.config, reg)
    record = tmp_path / f"live_{protocol}.mcap"
    gw = PtyGateway(run.config, run.events, protocol, speed=5.0)  # plays once track has opened the port
    gw.start()
    proc = subprocess.Popen(
        [sys.executable, "-m", "swarm_fg.cli.main", "track", "--port", gw.device_path, "--robots", str(reg),
         "--protocol", protocol, "--record", str(record), "--no-progress"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def finish():
        gw.join(120)
        time.sleep(0.5)
        gw.close()  # the device goes away: track ends its session

    closer = threading.Thread(target=finish, daemon=True)
    closer.start()
    out, err = proc.communicate(timeout=180)
    closer.join(10)
    assert proc.returncode == 0, err
    return record, out


def _estimates(path):
    est = read_log(path).estimates.get("isam2", [])
    return np.array([(e.t, e.robot, e.x_m, e.y_m, e.theta_rad) for e in est])


@pytest.mark.parametrize("protocol", ["v2", "legacy"])
def test_simulator_pty_to_live_tracking(protocol, tmp_path):
    run = _run(protocol)
    record, out = _live(run, protocol, tmp_path)
    log = read_log(record)
    assert log.raw_serial and all(r.protocol == protocol for r in log.raw_serial)
    assert len(log.scans) == sum(1 for e in run.events if type(e).__name__ == "Scan")
    live = _estimates(record)
    assert len(live) > 0 and set(live[:, 1].astype(int)) <= set(run.config.robot_ids)
    assert np.all(np.isfinite(live[:, 2:]))
    if protocol == "v2":
        assert len(log.odometry) > 0  # robots report odometry
        replay_out = tmp_path / "replay.mcap"
        from swarm_fg.cli.main import main  # in-process: the live session above is the command's subprocess run

        assert main(["track", "--replay", str(record), "--out", str(replay_out), "--no-progress"]) == 0
        replay = _estimates(replay_out)
        assert replay.shape == live.shape
        np.testing.assert_allclose(replay, live, rtol=0, atol=1e-9)
