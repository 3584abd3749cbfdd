"""A live session scored against the run that fed it: ``simulate --serial-pty`` plays a 5-robot flock,
``track --port`` tracks it with the registry the simulator wrote (which names the run), and
``compare SIM.mcap --estimates REC.mcap`` scores the session on the run's time, in both protocols;
the guard against scoring another run's estimate stays."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from dataclasses import replace

import pytest

from swarm_fg.app.estimate_logs import check_same_run, fed_by, session_time_offset
from swarm_fg.cli.main import main
from swarm_fg.core.errors import InputError
from swarm_fg.core.run import RunLog
from swarm_fg.io.log import read_log
from swarm_fg.io.serial_transport import load_registry, write_registry

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs a pseudo-terminal")

CLI = [sys.executable, "-m", "swarm_fg.cli.main"]


def _live_session(tmp_path, protocol: str):
    """(sim log, recorded session log) of a 10 s, 5-robot flock played over the pty at real time."""
    sim, rec = tmp_path / "sim.mcap", tmp_path / "rec.mcap"
    gw = subprocess.Popen([*CLI, "simulate", "--scenario", "flock", "--robots", "5", "--duration", "10", "--seed", "2",
                           "--out", str(sim), "--serial-pty", "--protocol", protocol, "--no-progress"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        device = None
        deadline = time.monotonic() + 60
        while device is None and time.monotonic() < deadline:
            line = gw.stdout.readline()
            if not line:
                break
            m = re.search(r"serial pty: (\S+)", line)
            device = m.group(1) if m else None
        assert device, gw.stderr.read()
        track = subprocess.run([*CLI, "track", "--port", device, "--robots", str(tmp_path / "sim.robots.toml"),
                                "--protocol", protocol, "--record", str(rec), "--no-progress"],
                               capture_output=True, text=True, timeout=120)
        assert track.returncode == 0, track.stderr
        gw.wait(timeout=30)
    finally:
        if gw.poll() is None:
            gw.kill()
            gw.wait()
    return sim, rec


@pytest.mark.parametrize("protocol, bound_m", [("v2", 0.03), ("legacy", 0.1)])
def test_compare_scores_a_live_pty_session_against_the_simulator_truth(tmp_path, protocol, bound_m):
    sim, rec = _live_session(tmp_path, protocol)
    session = read_log(rec)
    assert session.config.source == "serial" and session.config.params["fed_by"]["seed"] == 2
    assert main(["compare", str(sim), "--methods", "none", "--estimates", str(rec), "--report", str(tmp_path / "rep"),
                 "--no-progress"]) == 0
    m = json.loads((tmp_path / "rep" / "summary.json").read_text())["methods"]["isam2"]
    assert m["status"] == "ok"
    # v2 measured 0.011 m (the robots' own odometry); legacy 0.035 m (no odometry from AUTO followers)
    assert m["mean_position_error_m"] < bound_m
    tm = m["info"]["time_map"]
    assert "scans paired" in tm["from"] and 0 <= tm["offset_s"] < 1.0  # playback starts as the port opens


def test_the_same_run_guard_stays(tmp_path):
    from swarm_fg.sim import SimSettings, simulate

    run = simulate(SimSettings("flock", 3, 4.0, seed=2))
    reg = tmp_path / "robots.toml"
    write_registry(run.config, reg)
    session = load_registry(reg)
    assert session.params["fed_by"] == {"source": "sim", "scenario": "flock", "seed": 2, "duration_s": 4.0}
    assert fed_by(session, run.config)
    check_same_run("rec.mcap", session, run.config)  # accepted
    for other in (replace(run.config, seed=3), replace(run.config, scenario="line"), replace(run.config, duration_s=5.0)):
        assert not fed_by(session, other)
        with pytest.raises(InputError, match="live session fed by a run with"):
            check_same_run("rec.mcap", session, other)
    plain = replace(session, params={})  # a registry that names no run: refused as before
    with pytest.raises(InputError, match="source 'serial', this run has source 'sim'"):
        check_same_run("rec.mcap", plain, run.config)
    # without the session's scans (track --out only) the host clock starts with the playback
    assert session_time_offset(RunLog(session), RunLog.from_events(run.config, run.events))["offset_s"] == 0.0
