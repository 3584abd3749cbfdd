"""Live tracking over a serial pseudo-terminal at real time, both protocols, with moving robots:
the estimate's aligned error against the simulator's ground truth, and every detection's sample
time as the host decoded it against the simulator's true sample time.

The virtual gateway plays a precomputed run at its own pace (``speed=1``: the robots' clocks and
sweeps run at host speed, so the estimates can be judged). Host times and simulation times differ
by the moment playback began; it is measured from the scans (median of host minus simulated
arrival) and taken off the estimates before scoring.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from swarm_fg.core.convert import bearing_to_firmware_direction, wrap_angle
from swarm_fg.core.estimate import RobotTrajectory, SwarmEstimate
from swarm_fg.core.events import Command, GroundTruth, Scan
from swarm_fg.io.log import read_log
from swarm_fg.io.serial_transport import SerialSource, write_registry
from swarm_fg.metrics import evaluate
from swarm_fg.app.pipeline import run_source
from swarm_fg.solvers.tracker import LiveTracker
from swarm_fg.protocol.servo_sweep import SAMPLE_PERIOD_S, SAMPLES_PER_HALF_SWEEP
from swarm_fg.sim import SimSettings, simulate
from swarm_fg.sim.virtual_gateway import PtyGateway

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs a pseudo-terminal")

DURATION_S = 10.0


def _of(events, cls):
    return [e for e in events if isinstance(e, cls)]


def _first_sweep_forward(run) -> dict[int, bool]:
    """Per robot: whether its first reported half-sweep ran forward."""
    out: dict[int, bool] = {}
    for s in _of(run.events, Scan):
        out.setdefault(s.robot, _sweep_forward(run, s))
    return out


def _pair_scans(sim_scans, host_scans):
    """The i-th scan of each robot on both sides, as (simulated, host) pairs."""
    by_robot: dict[int, list] = {}
    for s in host_scans:
        by_robot.setdefault(s.robot, []).append(s)
    pairs = []
    count: dict[int, int] = {}
    for s in sim_scans:
        i = count.get(s.robot, 0)
        count[s.robot] = i + 1
        pairs.append((s, by_robot[s.robot][i]))
    return pairs


def _shifted(est: SwarmEstimate, dt: float) -> SwarmEstimate:
    return SwarmEstimate(est.method, {r: RobotTrajectory(r, tr.t - dt, tr.poses, tr.cov) for r, tr in est.trajectories.items()},
                         est.runtime_s, est.info)


def _score(run, est: SwarmEstimate, host_scans) -> tuple[float, float]:
    """(mean aligned position error m, host - simulation time offset s)."""
    pairs = _pair_scans(_of(run.events, Scan), host_scans)
    offset = float(np.median([h.t - s.t for s, h in pairs]))
    m = evaluate(_shifted(est, offset), _of(run.events, GroundTruth), dt_s=0.5)
    return m.mean_position_error_m, offset


def _sweep_forward(run, scan: Scan) -> bool:
    """Whether the simulator's half-sweep of ``scan`` ran forward (robots alternate from their boot phase)."""
    k0 = round((scan.t_start - run.config.params["sweep_phase_s"][str(scan.robot)]) / SAMPLE_PERIOD_S)
    return (k0 // SAMPLES_PER_HALF_SWEEP) % 2 == 0


def _sample_time_errors(run, host_scans, skip=lambda scan, det: False) -> np.ndarray:
    """|host - simulated| time of every detection after its sweep's start (the host clock's offset
    cancels), each matched to the host's detection of its bin nearest in bearing (legacy sends whole
    degrees); ``skip(sim_scan, sim_detection)`` leaves some out."""
    errs = []
    for s, h in _pair_scans(_of(run.events, Scan), host_scans):
        assert len(h.detections) == len(s.detections)
        for d in s.detections:
            if skip(s, d):
                continue
            gap, mine = min((abs(wrap_angle(x.bearing_rad - d.bearing_rad)), x) for x in h.detections if x.bin == d.bin)
            assert gap < np.radians(0.6)
            errs.append(abs((mine.t - h.t_start) - (d.t - s.t_start)))
    return np.array(errs)


def _closer(gw: PtyGateway) -> threading.Thread:
    def finish():
        gw.join(DURATION_S + 60)
        time.sleep(0.5)
        gw.close()  # the device goes away: the session ends

    t = threading.Thread(target=finish, daemon=True)
    t.start()
    return t


@pytest.fixture(scope="module")
def v2_live(tmp_path_factory):
    run = simulate(SimSettings("flock", 4, DURATION_S, seed=2))
    tmp = tmp_path_factory.mktemp("live_v2")
    reg = tmp / "robots.toml"
    write_registry(run.config, reg)
    record = tmp / "rec.mcap"
    gw = PtyGateway(run.config, run.events, "v2", speed=1.0)
    gw.start()
    proc = subprocess.Popen(
        [sys.executable, "-m", "swarm_fg.cli.main", "track", "--port", gw.device_path, "--robots", str(reg),
         "--protocol", "v2", "--record", str(record), "--no-progress"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    closer = _closer(gw)
    out, err = proc.communicate(timeout=DURATION_S + 120)
    closer.join(10)
    assert proc.returncode == 0, err
    return run, read_log(record)


@pytest.fixture(scope="module")
def legacy_live():
    # legacy robots report no odometry: the host derives it from the DRIVE commands it sends, so this host
    # sends the run's commands (rotating in place: one per robot, at the start). The host cannot tell the
    # direction of a robot's first half-sweep either: seed 3's robots all report a forward one first, as it
    # assumes. Rotating robots make a detection's time matter (0.36 rad/s: a half-sweep's error is 0.37 rad).
    run = simulate(SimSettings("rotating", 4, DURATION_S, seed=3))
    assert all(_first_sweep_forward(run).values())
    commands = _of(run.events, Command)
    assert {c.t for c in commands} == {0.0}
    tracker = LiveTracker(run.config)  # ready before the port opens: every chunk is read (and stamped) on arrival
    gw = PtyGateway(run.config, run.events, "legacy", speed=1.0)
    src = SerialSource(gw.device_path, run.config, "legacy")
    for c in commands:
        src.send(c)
    gw.start()
    _closer(gw)
    scans = []

    class _Keep:
        def write(self, e):
            if isinstance(e, Scan):
                scans.append(e)

    try:
        run_source(src, tracker, _Keep())
        est = tracker.finish()
    finally:
        src.close()
        tracker.close()
    return run, est, scans


def test_v2_live_estimate_is_accurate_against_the_truth(v2_live):
    """`swarm-fg track --port --protocol v2` on a 4-robot flock (leader driven, followers in AUTO, the
    robots' own odometry reports): the recorded causal estimate's mean aligned error."""
    run, log = v2_live
    assert len(log.scans) == len(_of(run.events, Scan))
    est = SwarmEstimate.from_pose_events("isam2", log.estimates["isam2"])
    err, offset = _score(run, est, log.scans)
    print(f"v2 live: mean aligned error {err:.4f} m (offset {offset:.3f} s)")
    # measured 0.0068 m over 3 runs (the same events fed directly: 0.0072); before the port opened after the
    # tracker's set-up, frames buffered during it were stamped late and gave 0.0086-0.0108. Wrong wheels or
    # units put it far above.
    assert err < 0.011


def test_v2_live_detections_keep_their_own_sample_times(v2_live):
    """Each recorded detection's time after its sweep's start equals the simulator's to within the v2
    fields' 1 us resolution (sweep start and sample offset each rounded): per-detection sample times
    survive the gateway, the pty and the live decoder."""
    run, log = v2_live
    errs = _sample_time_errors(run, log.scans)
    print(f"v2 live: {len(errs)} detections, worst sample time error {errs.max() * 1e6:.2f} us")
    assert len(errs) > 50 and errs.max() < 3e-6  # measured 0.33-0.67 us


def test_legacy_live_estimate_is_accurate_against_the_truth(legacy_live):
    """The live tracker on a legacy pty session of 4 robots rotating in place, odometry derived from the
    DRIVE commands this host sent: the causal estimate's mean aligned error."""
    run, est, scans = legacy_live
    assert len(scans) == len(_of(run.events, Scan))
    err, offset = _score(run, est, scans)
    print(f"legacy live: mean aligned error {err:.4f} m (offset {offset:.3f} s)")
    # measured 0.0056 m over 4 runs (12 s runs with two busy processes alongside: 0.0052-0.0056; the
    # simulator's own events fed directly: 0.0055; every half-sweep timed as forward: 0.0142)
    assert err < 0.0085


def test_legacy_live_detections_are_timed_at_their_sweep_sample(legacy_live):
    """Target lists carry no times: the host times each detection from its direction, the half-sweep's
    direction (alternating) and the arrival. After the sweep's start every one equals the simulator's
    sample time to within half a sample period (a 2-degree row is one 11.6 ms sample)."""
    run, _, scans = legacy_live
    # the original firmware's peak search reads direction 270 from row 0, which a backward half-sweep does not
    # refresh (the host times it a half-sweep earlier); the simulator samples it fresh, as the v2 firmware does
    stale = lambda s, d: bearing_to_firmware_direction(d.bearing_rad) == 270 and not _sweep_forward(run, s)
    errs = _sample_time_errors(run, scans, skip=stale)
    print(f"legacy live: {len(errs)} detections, worst sample time error {errs.max() * 1e6:.2f} us")
    assert len(errs) > 50 and errs.max() < SAMPLE_PERIOD_S / 2  # measured: below 1e-8 s
