"""The scripted simulator plays a script's auto and set-consts steps, not only drive and stop: robots
in AUTO run the on-board flocking with the constants set-consts gave them, so a session running the
shipped flock-auto script is reproducible against the simulator's pty gateway."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from swarm_fg.app.script import load_script, script_path, sim_steps
from swarm_fg.core.errors import InputError
from swarm_fg.core.events import Command, GroundTruth, Scan
from swarm_fg.sim import SimSettings, simulate


def _final_positions(run) -> dict[int, np.ndarray]:
    pos = {}
    for g in run.events:
        if isinstance(g, GroundTruth):
            pos[g.robot] = np.array([g.x_m, g.y_m])
    return pos


def _mean_nearest_m(run) -> float:
    p = np.array(list(_final_positions(run).values()))
    d = np.hypot(*(p[:, None] - p[None]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    return float(d.min(axis=1).mean())


def test_auto_robots_flock_and_set_consts_sets_their_spacing():
    def run_with(separation_cm: float):
        steps = ((0.0, 0, "set-consts", {"target_separation_cm": separation_cm}), (0.0, 0, "auto"), (40.0, 0, 0, 0))
        return simulate(SimSettings("scripted", 5, 42.0, seed=3, drive_steps=steps, noise=False))

    near_run = run_with(30.0)
    near, far = _mean_nearest_m(near_run), _mean_nearest_m(run_with(70.0))
    # measured 2026-12-22: 0.454 m vs 0.699 m
    assert far - near > 0.15, (near, far)
    cmds = [(c.robot, c.name) for c in near_run.events if isinstance(c, Command) and c.t == 0.0]
    assert {(r, "auto") for r in range(2, 7)} <= set(cmds) and {(r, "set_consts") for r in range(2, 7)} <= set(cmds)


def test_flock_auto_script_moves_the_followers():
    run = simulate(SimSettings("scripted", 5, 22.0, seed=3, drive_steps=sim_steps(load_script(script_path("flock-auto")))))
    first = {}
    for g in run.events:
        if isinstance(g, GroundTruth):
            first.setdefault(g.robot, np.array([g.x_m, g.y_m]))
    moved = {r: float(np.linalg.norm(p - first[r])) for r, p in _final_positions(run).items()}
    # measured 2026-12-22: the leader 0.80 m, followers 0.14-0.30 m (without auto: 0)
    assert moved[2] > 0.5 and all(moved[r] > 0.07 for r in (3, 4, 5, 6)), moved


def test_set_consts_of_other_fields_is_refused():
    with pytest.raises(InputError, match="behaviour constants only"):
        simulate(SimSettings("scripted", 3, 2.0, seed=1, drive_steps=((0.0, 0, "set-consts", {"freq_hz": 900}),)))


@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs a pseudo-terminal")
@pytest.mark.parametrize("protocol", ["legacy", "v2"])
def test_flock_auto_session_against_the_simulator_matches_its_truth(tmp_path, protocol):
    """`track --script flock-auto` against the pty gateway of the same script's scripted run: the live
    estimate's aligned error against the simulator's truth (legacy: the host emulates the followers'
    behaviour from their target lists and DUMPed constants)."""
    from swarm_fg.core.estimate import RobotTrajectory, SwarmEstimate
    from swarm_fg.io.log import read_log
    from swarm_fg.io.serial_transport import write_registry
    from swarm_fg.metrics import evaluate
    from swarm_fg.sim.virtual_gateway import PtyGateway

    run = simulate(SimSettings("scripted", 5, 24.0, seed=3, drive_steps=sim_steps(load_script(script_path("flock-auto")))))
    write_registry(run.config, tmp_path / "robots.toml")
    gw = PtyGateway(run.config, run.events, protocol, speed=1.0)
    gw.start()
    try:
        track = subprocess.run(
            [sys.executable, "-m", "swarm_fg.cli.main", "track", "--port", gw.device_path, "--robots",
             str(tmp_path / "robots.toml"), "--protocol", protocol, "--record", str(tmp_path / "rec.mcap"),
             "--no-progress", "--script", "flock-auto"], capture_output=True, text=True, timeout=120)
    finally:
        gw.close()
    assert track.returncode == 0, track.stderr
    log = read_log(tmp_path / "rec.mcap")
    assert [(c.robot, c.name) for c in log.commands[:4]] == [(r, "auto") for r in (3, 4, 5, 6)]
    sim_scans: dict[int, list[Scan]] = {}
    for s in run.events:
        if isinstance(s, Scan):
            sim_scans.setdefault(s.robot, []).append(s)
    host: dict[int, list[Scan]] = {}
    for s in log.scans:
        host.setdefault(s.robot, []).append(s)
    offset = float(np.median([h.t - s.t for r in sim_scans for s, h in zip(sim_scans[r], host.get(r, []))]))
    est = SwarmEstimate.from_pose_events("isam2", log.estimates["isam2"])
    est = SwarmEstimate(est.method, {r: RobotTrajectory(r, tr.t - offset, tr.poses, tr.cov)
                                     for r, tr in est.trajectories.items()}, est.runtime_s, est.info)
    err = evaluate(est, [e for e in run.events if isinstance(e, GroundTruth)], dt_s=0.5).mean_position_error_m
    print(f"{protocol}: flock-auto through the session, live aligned error {err:.4f} m")
    assert err < 0.03  # issue 25's target
