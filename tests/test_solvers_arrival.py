"""Building scans' factors as they arrive (``build_on_arrival``): the same factors, counts and
live poses as building everything at the tick, with the work moved out of the tick."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import swarm_fg.solvers.live as live_mod
from _core_synth import make_run
from swarm_fg.core.events import Scan
from swarm_fg.solvers.tracker import LiveTracker
from swarm_fg.solvers import EstimatorSettings
from swarm_fg.solvers.live import IncrementalSmoother


def _gappy_run(landmarks=()):
    """6 robots; robot 6 starts at 12 s (joins late), robot 3's odometry is silent in 18-22 s."""
    run, _ = make_run(n_robots=6, duration_s=40.0, seed=5, sigma_range_m=0.05, sigma_bearing_rad=0.03,
                      start_times={6: 12.0}, landmarks=landmarks)
    odo = [e for e in run.odometry if not (e.robot == 3 and 18.0 < e.t < 22.0)]
    return replace(run, odometry=odo)


def _sim_run():
    """A simulated 8-robot flock (turning, varying speeds, sweeps with per-detection times)."""
    from swarm_fg.core.run import RunLog
    from swarm_fg.sim import SimSettings, simulate

    res = simulate(SimSettings("flock", 8, 30.0, seed=4))
    return RunLog.from_events(res.config, res.events)


def _run_both(run, settings):
    out = []
    for on in (False, True):
        sm = IncrementalSmoother(run.config, replace(settings, build_on_arrival=on))
        sm.feed_all(run.sensor_events())
        sm.finish()
        out.append(sm)
    return out


VARIANTS = {
    "full": {},
    "lag": {"fixed_lag_s": 4.0},
    "compact": {"fixed_lag_s": 4.0, "detection_factor": "compact"},
    "auxiliary": {"detection_factor": "auxiliary"},
    "snap": {"fixed_lag_s": 4.0, "timing": "snap"},
    "landmarks": {"fixed_lag_s": 4.0, "use_landmarks": True},
    "scale loop": {"fixed_lag_s": 4.0, "odometry_scale_online": True, "odometry_scale_online_window_s": 20.0},
}


@pytest.mark.parametrize("batch", [1, 8])
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_arrival_building_gives_the_tick_s_factors(variant, batch, monkeypatch) -> None:
    monkeypatch.setattr(live_mod, "ARRIVAL_BATCH_DETECTIONS", batch)
    lms = ((101, 3.0, 0.5), (102, -2.0, 2.0)) if variant == "landmarks" else ()
    run = _gappy_run(lms)
    s = EstimatorSettings(live_covariance=False, use_landmarks=False).with_overrides(**VARIANTS[variant])
    at_tick, on_arrival = _run_both(run, s)
    n_scans = len(run.scans)
    assert at_tick.builder.scans_built_on_arrival == 0
    # about half the scans are built ahead of their tick here: not those seeing robot 6 before it
    # joins, nor those whose detections are later than the target's last odometry sample (10 Hz)
    assert on_arrival.builder.scans_built_on_arrival > (0.4 if batch == 1 else 0.25) * n_scans
    assert on_arrival.arrival_build_cpu_s > 0.0 and on_arrival.info()["arrival_build_cpu_s"] > 0.0
    assert on_arrival.builder.counts == at_tick.builder.counts
    assert on_arrival.builder.counts["detections_total"] == sum(len(sc.detections) for sc in run.scans)
    assert on_arrival.factors_added == at_tick.factors_added
    assert [r.t for r in on_arrival.results] == [r.t for r in at_tick.results] and len(at_tick.results) > 30
    worst = max(float(np.max(np.abs(a.poses[k] - b.poses[k])))
                for a, b in zip(at_tick.results, on_arrival.results) for k in a.poses)
    assert worst < 1e-6
    assert set(on_arrival.results[-1].poses) == set(range(1, 7))
    # the keyframes were built ahead of their ticks too (not robot 3's around its silence)
    n_kf = sum(len(r.kf_t) for r in on_arrival.builder.robots.values())
    assert at_tick.builder.keyframes_prepared == 0
    assert on_arrival.builder.keyframes_prepared > 0.7 * n_kf


def _irregular_odometry_run():
    """The gappy run with robot 2's odometry sampled irregularly just before some ticks: a
    keyframe built ahead at one sample goes stale at the next (whose own interval then says
    more samples are due before the tick), and robot 4's last sample before some ticks has its
    twist replaced (a second sample at the same time)."""
    run = _gappy_run()
    extra = []
    for tick in range(3, 38, 2):
        held = max((e for e in run.odometry if e.robot == 2 and e.t < tick - 0.05), key=lambda e: e.t)
        extra.append(replace(held, t=tick - 0.05, v_mps=held.v_mps + 0.02))
        extra.append(replace(held, t=tick - 0.049, v_mps=held.v_mps + 0.04, omega_radps=held.omega_radps - 0.05))
        last4 = max((e for e in run.odometry if e.robot == 4 and e.t < tick), key=lambda e: e.t)
        extra.append(replace(last4, omega_radps=last4.omega_radps + 0.1))
    return replace(run, odometry=sorted(run.odometry + extra, key=lambda e: e.t))


@pytest.mark.parametrize("lag", [None, 4.0])
def test_keyframes_built_ahead_are_rebuilt_when_stale(lag) -> None:
    run = _irregular_odometry_run()
    at_tick, on_arrival = _run_both(run, EstimatorSettings(live_covariance=False, fixed_lag_s=lag))
    worst = max(float(np.max(np.abs(a.poses[k] - b.poses[k])))
                for a, b in zip(at_tick.results, on_arrival.results) for k in a.poses)
    assert worst < 1e-6 and len(at_tick.results) > 30
    assert on_arrival.factors_added == at_tick.factors_added
    assert on_arrival.builder.counts == at_tick.builder.counts
    n_kf = sum(len(r.kf_t) for r in on_arrival.builder.robots.values())
    assert 0.5 * n_kf < on_arrival.builder.keyframes_prepared < n_kf - 30  # some went stale


def test_a_scan_at_the_last_tick_s_time_is_not_lost() -> None:
    run, _ = make_run(n_robots=3, duration_s=12.0, seed=2, sigma_range_m=0.05, sigma_bearing_rad=0.03)
    events = [e for e in run.sensor_events() if e.t <= 10.0]
    t_last_tick = 10.0  # ticks every 1 s from the first event at 0
    src = next(sc for sc in reversed(run.scans) if sc.t < t_last_tick and sc.detections)
    late = Scan(t_last_tick, src.robot, tuple(replace(d, t=t_last_tick - 0.1) for d in src.detections))
    events = [e for e in events if e.t < t_last_tick] + [late]
    for on in (False, True):
        sm = IncrementalSmoother(run.config, EstimatorSettings(live_covariance=False, build_on_arrival=on))
        sm.feed_all(events)
        assert sm.builder.t_last_tick == pytest.approx(t_last_tick)
        sm.finish()
        n_det = sum(len(e.detections) for e in events if isinstance(e, Scan))
        assert sm.builder.counts["detections_total"] == n_det
        assert sm.builder.counts["used_robot"] > 0


class _Sink:
    def __init__(self) -> None:
        self.updates = []

    def on_update(self, update) -> None:
        self.updates.append(update)

    def close(self) -> None:
        pass


def test_outlier_flags_only_for_a_tracker_with_sinks() -> None:
    run, _ = make_run(n_robots=4, duration_s=15.0, seed=1, sigma_range_m=0.05, sigma_bearing_rad=0.03)
    sink = _Sink()
    viewed, bare = LiveTracker(run.config, sinks=[sink]), LiveTracker(run.config)
    for tr in (viewed, bare):
        tr.feed_all(run.sensor_events())
        tr.finish()
    with_dets = [u for u in sink.updates if u.detections]
    assert with_dets and all(len(u.outliers) == len(u.detections) for u in with_dets)
    assert bare.smoother.flag_outliers is False
    # the estimate is the same either way
    a, b = viewed.smoother.results[-1].poses, bare.smoother.results[-1].poses
    assert all(np.allclose(a[k], b[k]) for k in a)


@pytest.mark.parametrize("lag", [None, 3.0])
def test_arrival_building_on_a_simulated_flock(lag, monkeypatch) -> None:
    monkeypatch.setattr(live_mod, "ARRIVAL_BATCH_DETECTIONS", 4)
    run = _sim_run()
    s = EstimatorSettings(live_covariance=False, fixed_lag_s=lag)
    at_tick, on_arrival = _run_both(run, s)
    assert on_arrival.builder.scans_built_on_arrival > 0.7 * len(run.scans)
    assert on_arrival.builder.counts == at_tick.builder.counts and at_tick.builder.counts["used_robot"] > 500
    worst = max(float(np.max(np.abs(a.poses[k] - b.poses[k])))
                for a, b in zip(at_tick.results, on_arrival.results) for k in a.poses)
    assert worst < 1e-6 and len(at_tick.results) >= 29
