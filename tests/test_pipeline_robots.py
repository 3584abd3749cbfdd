"""Robots that join late, leave, are never seen or see only themselves (live and batch)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from _core_synth import aligned_errors, make_run
from swarm_fg.core.events import Detection, Scan
from swarm_fg.core.run import RunLog
from swarm_fg.core.live_update import LiveUpdate
from swarm_fg.app.pipeline import EstimateLogSink
from swarm_fg.solvers.tracker import LiveTracker
from swarm_fg.solvers import EstimatorSettings, estimate_batch, estimate_live


def _both(run):
    return estimate_batch(run), estimate_live(run)


def test_late_joiner_is_placed_after_it_starts_and_estimate_stays_exact():
    run, truth = make_run(4, 14.0, seed=3, start_times={4: 6.0})
    for est in _both(run):
        assert set(est.trajectories) == {1, 2, 3, 4}
        assert est.trajectories[4].t[0] >= 6.0
        assert est.trajectories[1].t[0] < 3.0
        p, h, n = aligned_errors(est, truth)
        assert n >= 10 and p < 1e-6 and h < 1e-6


def test_robot_that_leaves_stops_and_its_later_detections_are_dropped():
    run, truth = make_run(4, 14.0, seed=4, end_times={2: 7.0})
    s = EstimatorSettings(max_extrapolation_s=0.5)
    batch, live = estimate_batch(run, s), estimate_live(run, s)
    for est in (batch, live):
        assert set(est.trajectories) == {1, 2, 3, 4}
        assert est.trajectories[2].t[-1] <= 7.5 + 1e-9
        assert est.trajectories[1].t[-1] >= 13.0
        p, h, _ = aligned_errors(est, truth)
        assert p < 1e-6 and h < 1e-6
    # scans of robot 2 after it left, and others' detections of it, reference poses that do not exist
    assert batch.info["counts"]["dropped_after_odometry"] > 0


def test_robot_never_seen_and_never_scanning_is_left_out():
    run, truth = make_run(4, 10.0, seed=5, blind=(3,), no_scans=(3,))
    for est in _both(run):
        assert set(est.trajectories) == {1, 2, 4}
        assert 3 in est.info["robots_not_placed"]
        p, h, _ = aligned_errors(est, truth)
        assert p < 1e-6 and h < 1e-6


def test_robot_never_seen_but_scanning_is_placed_from_its_own_detections():
    run, truth = make_run(4, 10.0, seed=6, blind=(3,))
    for est in _both(run):
        assert set(est.trajectories) == {1, 2, 3, 4}
        p, h, _ = aligned_errors(est, truth)
        assert p < 1e-6 and h < 1e-6


def test_robot_that_sees_only_itself_is_dropped_and_counted():
    run, truth = make_run(4, 10.0, seed=7, blind=(2,), self_only=(2,))
    for est in _both(run):
        assert 2 not in est.trajectories
        assert est.info["counts"]["dropped_self"] > 0
        p, h, _ = aligned_errors(est, truth)
        assert p < 1e-6 and h < 1e-6


def test_only_self_detections_give_an_empty_estimate_without_error():
    run, _ = make_run(2, 5.0, seed=8, self_only=(1, 2))
    for est in _both(run):
        assert est.trajectories == {}
        assert est.info["counts"]["dropped_self"] > 0


def test_ambiguous_and_unknown_targets_are_dropped_and_counted():
    run, truth = make_run(3, 8.0, seed=9)
    extra = [Scan(s.t, s.robot, s.detections + (Detection(s.t - 0.1, 0.5, 0.2, None, bin=0),
                                                   Detection(s.t - 0.1, 0.5, 0.2, 99)), s.t_start) for s in run.scans]
    run2 = RunLog(config=run.config, odometry=run.odometry, scans=extra)
    est = estimate_batch(run2)
    assert est.info["counts"]["dropped_ambiguous_identity"] == len(run.scans)
    assert est.info["counts"]["dropped_unknown_target"] == len(run.scans)
    p, h, _ = aligned_errors(est, truth)
    assert p < 1e-6 and h < 1e-6


class _Collect:
    def __init__(self) -> None:
        self.updates: list[LiveUpdate] = []
        self.closed = False

    def on_update(self, update: LiveUpdate) -> None:
        self.updates.append(update)

    def close(self) -> None:
        self.closed = True


class _Broken:
    def on_update(self, update: LiveUpdate) -> None:
        raise RuntimeError("window closed")

    def close(self) -> None:
        pass


def test_sinks_get_one_update_per_tick_and_a_broken_sink_does_not_stop_tracking():
    run, _ = make_run(3, 6.0, seed=10)
    sink = _Collect()
    tracker = LiveTracker(run.config, EstimatorSettings(), sinks=[_Broken(), sink])
    for e in run.all_events():
        tracker.feed(e)
    est = tracker.finish()
    tracker.close()
    assert sink.closed
    assert len(sink.updates) == len(est.info["update_times_s"]) >= 4
    u = sink.updates[-1]
    assert set(u.poses) == {1, 2, 3} and set(u.covs) == {1, 2, 3}
    assert u.truth and u.status["latency_s"] >= 0 and len(u.outliers) == len(u.detections)
    assert all(np.allclose(c, c.T) and np.all(np.linalg.eigvalsh(c) > 0) for c in u.covs.values())


def test_estimate_log_sink_writes_pose_estimates(tmp_path):
    from swarm_fg.io.log import LogWriter, read_log

    run, _ = make_run(3, 5.0, seed=11)
    path = tmp_path / "est.mcap"
    with LogWriter(path, run.config) as w:
        sink = EstimateLogSink(w)
        tracker = LiveTracker(run.config, sinks=[sink])
        tracker.feed_all(run.sensor_events())
        est = tracker.finish()
    back = read_log(path)
    n = sum(len(tr.t) for tr in est.trajectories.values())
    assert len(back.estimates["isam2"]) == n == sink.written
