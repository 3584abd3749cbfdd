"""Whole-log feeding (numpy odometry blocks), the builder's estimate cache and batch LM started
from a fixed-lag causal smoother: each must give what the per-event path gives."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from _core_synth import make_run
from _mrclam_synth import write_run
from swarm_fg.cli.main import main
from swarm_fg.core.errors import InputError
from swarm_fg.core.events import Odometry
from swarm_fg.graph.estimate_cache import EstimateCache
from swarm_fg.graph.odometry import OdometryTrack
from swarm_fg.io.log import read_log
from swarm_fg.core.run import RunLog
from swarm_fg.io.run import read_run
from swarm_fg.metrics import evaluate
from swarm_fg.solvers import EstimatorSettings, estimate_batch, estimate_live
from swarm_fg.solvers.live import IncrementalSmoother
from swarm_fg.solvers.odomcal import smoother_inputs


def test_add_many_integrates_like_add() -> None:
    rng = np.random.default_rng(4)
    t = np.cumsum(rng.uniform(0.005, 0.05, 3000))
    t[1200:] += 0.9  # one piece longer than a covariance sub-step
    v, w = rng.uniform(-0.2, 0.4, 3000), rng.uniform(-1.0, 1.0, 3000)
    w[100:300] = 0.0  # straight pieces
    one, many = OdometryTrack(1), OdometryTrack(1)
    for ti, vi, wi in zip(t, v, w):
        one.add(float(ti), float(vi), float(wi))
    many.add_many(t[:1], v[:1], w[:1])
    many.add_many(t[1:2000], v[1:2000], w[1:2000])
    many.add_many(t[2000:], v[2000:], w[2000:])
    assert len(one) == len(many)
    np.testing.assert_allclose(np.array(many._c), np.array(one._c), atol=1e-11)
    np.testing.assert_allclose(np.array(many._s), np.array(one._s), rtol=1e-10, atol=1e-15)
    for t0, t1 in ((0.5, 30.0), (t[1199] - 0.01, t[1200] + 0.3), (3.0, 3.01), (10.0, float(t[-1]))):
        a, b = one.delta_with_cov(t0, t1), many.delta_with_cov(t0, t1)
        np.testing.assert_allclose(b[0], a[0], atol=1e-10)
        np.testing.assert_allclose(b[1], a[1], rtol=1e-9, atol=1e-15)
        assert b[2] == pytest.approx(a[2]) and b[3] == pytest.approx(a[3])


def test_add_many_keeps_the_replacement_rule() -> None:
    a, b = OdometryTrack(1), OdometryTrack(1)
    for ti, vi in ((0.0, 0.1), (1.0, 0.2), (1.0, 0.3), (2.0, 0.1)):
        a.add(ti, vi, 0.0)
    b.add_many(np.array([0.0, 1.0, 1.0, 2.0]), np.array([0.1, 0.2, 0.3, 0.1]), np.zeros(4))
    assert a.twist_at(1.5) == b.twist_at(1.5) == (0.3, 0.0)
    with pytest.raises(InputError, match="older"):
        b.add_many(np.array([1.5]), np.array([0.0]), np.array([0.0]))


def test_estimate_cache_fetches_once_per_update() -> None:
    solver = {7: np.array([1.0, 2.0, 0.0])}
    calls = []

    def fetch(key):
        calls.append(key)
        return solver.get(key)

    c = EstimateCache(fetch)
    c[7] = np.zeros(3)  # the builder's guess: used until the solver's next update
    c[8] = np.ones(3)
    np.testing.assert_array_equal(c[7], np.zeros(3))
    assert calls == []
    c.invalidate()
    np.testing.assert_array_equal(c[7], solver[7])
    np.testing.assert_array_equal(c[7], solver[7])
    np.testing.assert_array_equal(c[8], np.ones(3))  # not in the solver (marginalised): the last value
    assert calls == [7, 8]
    assert c.get(9) is None and 9 not in c and len(c) == 2
    c.pop(7)
    assert 7 not in c


def _with_gap(run: RunLog, robot: int, t0: float, t1: float) -> RunLog:
    """The run with ``robot``'s odometry silent in (t0, t1): it leaves the graph and comes back."""
    odo = [e for e in run.odometry if not (e.robot == robot and t0 < e.t < t1)]
    return replace(run, odometry=odo)


@pytest.mark.parametrize("lag", [None, 4.0])
def test_feed_log_gives_the_updates_of_feed_all(lag) -> None:
    run, _ = make_run(n_robots=4, duration_s=40.0, seed=3, sigma_range_m=0.05, sigma_bearing_rad=0.03)
    run = _with_gap(run, 3, 18.0, 22.0)
    s = EstimatorSettings(live_covariance=False, use_landmarks=False, odometry_scale_online=True,
                          odometry_scale_online_window_s=20.0, fixed_lag_s=lag)
    a, b = IncrementalSmoother(run.config, s), IncrementalSmoother(run.config, s)
    a.feed_all(run.sensor_events())
    a.finish()
    seen = []
    b.feed_log(run.odometry_by_robot(), run.scans, seen.append)
    b.finish()
    assert sum(seen) == len(run.odometry) + len(run.scans)
    assert [r.t for r in a.results] == [r.t for r in b.results] and len(a.results) > 30
    assert a.builder.counts == b.builder.counts and a.builder.counts["odometry_gaps"] >= 0
    assert a.factors_added == b.factors_added
    worst = max(float(np.max(np.abs(ra.poses[k] - rb.poses[k]))) for ra, rb in zip(a.results, b.results) for k in ra.poses)
    assert worst < 1e-6
    assert a.odometry_scale.history
    sa, sb = a.odometry_scale.summary(), b.odometry_scale.summary()
    assert sa.keys() == sb.keys()
    for rid in sa:
        assert sb[rid] == pytest.approx(sa[rid], abs=1e-7)  # the poses agree to 1e-6; the fitted scales to ~2e-9


def test_fixed_lag_scale_loop_sees_keyframes_that_left_the_window() -> None:
    run, _ = make_run(n_robots=3, duration_s=40.0, seed=1, sigma_range_m=0.05, sigma_bearing_rad=0.03)
    s = EstimatorSettings(live_covariance=False, use_landmarks=False, fixed_lag_s=4.0, odometry_scale_online=True,
                          odometry_scale_online_window_s=20.0)
    sm = IncrementalSmoother(run.config, s)
    sm.feed_all(run.sensor_events())
    inputs = smoother_inputs(sm)
    isam = sm._smoother.isam
    from swarm_fg.graph.factors import pose_key

    for rid, (kf_t, pose, _) in inputs.items():
        old = [k for k, tk in enumerate(kf_t) if sm.builder.t_last_tick - 20.0 < tk < sm.builder.t_last_tick - 8.0]
        assert old and all(not isam.valueExists(pose_key(rid, k)) for k in old)  # marginalised ...
        assert all(pose(k) is not None for k in old)  # ... but the loop still has their estimates


def test_batch_from_a_fixed_lag_start_with_anchors_seen_again() -> None:
    lms = ((101, 3.0, 0.0), (102, -3.0, 1.0))
    run, truth = make_run(n_robots=3, duration_s=40.0, seed=2, sigma_range_m=0.05, sigma_bearing_rad=0.03,
                          landmarks=lms)
    base = EstimatorSettings(use_landmarks=True, batch_init="live", batch_covariance=False, live_covariance=False)
    full = estimate_batch(run, base)
    lagged = estimate_batch(run, replace(base, batch_init_lag_s=4.0))  # anchors leave the 4 s window and return
    # the same detections (none arrived later than the lag), each anchor once with one prior ...
    assert lagged.info["counts"] == full.info["counts"] and lagged.info["counts"]["dropped_outside_lag"] == 0
    # ... optimised from another start: the same optimum
    err_full = evaluate(full, run.ground_truth, absolute=True).mean_absolute_position_error_m
    err_lag = evaluate(lagged, run.ground_truth, absolute=True).mean_absolute_position_error_m
    assert err_lag == pytest.approx(err_full, abs=1e-3)
    for rid, tr in full.trajectories.items():
        np.testing.assert_allclose(lagged.trajectories[rid].poses[:, :2], tr.poses[:, :2], atol=2e-3)


@pytest.mark.parametrize("lag", [None, 8.0])
def test_batch_initialisation_with_fewer_larger_updates(lag) -> None:
    run, _ = make_run(n_robots=4, duration_s=40.0, seed=6, sigma_range_m=0.05, sigma_bearing_rad=0.03)
    s = EstimatorSettings(live_covariance=False, use_landmarks=False, fixed_lag_s=lag)
    every, grouped = IncrementalSmoother(run.config, s), IncrementalSmoother(run.config, s, update_interval_s=3.0)
    for sm in (every, grouped):
        sm.feed_log(run.odometry_by_robot(), run.scans)
        sm.finish()
    # the same factors reach the smoother, in a third of the updates (the last one at finish)
    assert grouped.factors_added == every.factors_added and grouped.builder.counts == every.builder.counts
    assert every.updates > 30 and abs(grouped.updates - every.updates / 3) <= 2
    assert [r.t for r in grouped.results] == sorted(r.t for r in grouped.results)
    assert all(b.t - a.t >= 3.0 - 1e-6 for a, b in zip(grouped.results, grouped.results[1:-1]))
    # batch LM from either start reaches the same optimum
    base = EstimatorSettings(use_landmarks=False, batch_init="live", batch_covariance=False, live_covariance=False,
                             batch_init_lag_s=lag)
    a = estimate_batch(run, replace(base, batch_init_update_interval_s=0.0))
    b = estimate_batch(run, replace(base, batch_init_update_interval_s=3.0))
    assert a.info["counts"] == b.info["counts"]
    for rid, tr in a.trajectories.items():
        np.testing.assert_allclose(b.trajectories[rid].poses[:, :2], tr.poses[:, :2], atol=1e-3)


def test_lazy_events_are_built_once_on_first_use() -> None:
    from swarm_fg.core.run import LazyEvents

    built = []

    def build():
        built.append(1)
        return [Odometry(float(i), 1, 0.1, 0.0) for i in range(3)]

    lazy = LazyEvents(3, build)
    assert len(lazy) == 3 and lazy and not built  # length and truth without building
    assert lazy[1].t == 1.0 and [e.t for e in lazy] == [0.0, 1.0, 2.0] and lazy[-1].t == 2.0
    assert lazy == build()[:] and built == [1, 1]  # one build for the lazy list (the other is the comparison's)
    assert not LazyEvents(0, list)
    import pickle

    assert pickle.loads(pickle.dumps(LazyEvents(3, build))) == build()  # as a plain list
    with pytest.raises(AssertionError, match="announced 5"):
        list(LazyEvents(5, build))


def test_estimate_live_without_sinks_feeds_the_whole_log() -> None:
    run, _ = make_run(n_robots=3, duration_s=20.0, seed=5, sigma_range_m=0.05, sigma_bearing_rad=0.03)
    s = EstimatorSettings(live_covariance=False, use_landmarks=False)
    est = estimate_live(run, s)
    sm = IncrementalSmoother(run.config, s)
    sm.feed_all(run.sensor_events())
    sm.finish()
    ref = sm.causal_estimate()
    for rid, tr in ref.trajectories.items():
        np.testing.assert_allclose(est.trajectories[rid].poses, tr.poses, atol=1e-6)


def test_batch_reads_an_mrclam_folder_directly(tmp_path, capsys) -> None:
    folder = write_run(tmp_path / "run", duration_s=20.0, meas_noise=(0.02, 0.01, 0.0), seed=1)
    run = read_run(folder)
    assert run.config.landmarks and run.odometry and run.scans and run.ground_truth
    assert isinstance(run.odometry[0], Odometry)
    out = tmp_path / "est.mcap"
    assert main(["batch", str(folder), "--out", str(out), "--no-progress"]) == 0
    assert capsys.readouterr().out.startswith("batch: 4 robots")  # robot 2 of the synthetic run is never placed
    assert read_log(out).estimates["batch"]
    assert main(["batch", str(tmp_path / "missing"), "--out", str(out), "--no-progress"]) != 0


def test_mrclam_run_import_equals_the_event_import(tmp_path) -> None:
    from swarm_fg.core.events import GroundTruth, Scan
    from swarm_fg.io.mrclam import import_mrclam, import_mrclam_run

    folder = write_run(tmp_path / "run", duration_s=15.0, meas_noise=(0.02, 0.01, 0.0), seed=2)
    for start, duration in ((None, None), (2.5, 6.0)):
        config, events, _ = import_mrclam(folder, start, duration)
        run, _ = import_mrclam_run(folder, start, duration)
        # odometry and truth wait as columns until something reads them as events
        assert "not built yet" in repr(run.odometry) and "not built yet" in repr(run.ground_truth)
        assert len(run.odometry) == sum(isinstance(e, Odometry) for e in events)
        assert run.config == config
        assert run.odometry == [e for e in events if isinstance(e, Odometry)]
        assert run.scans == [e for e in events if isinstance(e, Scan)]
        assert run.ground_truth == [e for e in events if isinstance(e, GroundTruth)]
        given = run.odometry_by_robot()
        fresh = replace(run).odometry_by_robot()  # a copy recomputes the columns from the events
        assert given.keys() == fresh.keys()
        for rid in given:
            for a, b in zip(given[rid], fresh[rid]):
                np.testing.assert_array_equal(a, b)


def test_vectorised_offsets_and_polar_forms_equal_the_scalar_ones() -> None:
    from swarm_fg.graph.factors import keyframe_range_bearing, keyframe_range_bearings
    from swarm_fg.graph.odometry import OdometryNoiseParams, deltas_with_cov

    rng = np.random.default_rng(1)
    tracks = []
    for rid, noise in ((1, None), (2, OdometryNoiseParams(0.01, 0.02, 0.03, 0.001, 1e-3, 1e-3))):
        tr = OdometryTrack(rid, noise)
        t = np.cumsum(rng.uniform(0.01, 0.1, 400))
        t[250:] += 0.8  # a piece longer than a sub-step: the scalar path
        tr.add_many(t, rng.uniform(-0.2, 0.4, 400), rng.uniform(-1.0, 1.0, 400))
        tracks.append((tr, t))
    queries = []
    for _ in range(150):
        tr, t = tracks[int(rng.integers(2))]
        t0 = float(rng.uniform(t[0], t[-1] - 1.0))
        queries.append((tr, t0, t0 + float(rng.choice([0.0, rng.uniform(0.0, 1.2)]))))
    d, c = deltas_with_cov(queries)
    d_few, c_few = deltas_with_cov(queries[:5])  # few queries: the scalar loop, the same layout
    np.testing.assert_allclose(d_few, d[:5], atol=1e-12)
    np.testing.assert_allclose(c_few, c[:5], atol=1e-14 * np.max(np.abs(c[:5])))
    for k, (tr, t0, t1) in enumerate(queries):
        dd, cc, _, _ = tr.delta_with_cov(t0, t1)
        np.testing.assert_allclose(d[k], dd, atol=1e-12)
        np.testing.assert_allclose(c[k], cc, atol=1e-14 * np.max(np.abs(cc)))
    n = 60
    d_a = rng.normal(0.0, 0.3, (n, 3))
    cov_a = np.array([np.diag(rng.uniform(1e-5, 1e-3, 3)) for _ in range(n)])
    cov_a[0] = 0.0
    r, b = rng.uniform(0.5, 3.0, n), rng.uniform(-3.0, 3.0, n)
    sr, sb = rng.uniform(0.05, 0.2, n), rng.uniform(0.01, 0.1, n)
    sh = rng.normal(0.0, 0.1, (n, 2))
    sh_cov = np.array([np.diag(rng.uniform(1e-5, 1e-3, 2)) for _ in range(n)])
    rr, bb, cc, zero = keyframe_range_bearings(d_a, cov_a, r, b, sr, sb, sh, sh_cov)
    assert not zero.any()
    for k in range(n):
        r1, b1, c1 = keyframe_range_bearing(d_a[k], cov_a[k] if k else None, r[k], b[k], sr[k], sb[k], tuple(sh[k]), sh_cov[k])
        assert rr[k] == pytest.approx(r1, abs=1e-12) and bb[k] == pytest.approx(b1, abs=1e-12)
        np.testing.assert_allclose(cc[k], c1, atol=1e-15)
    # a target at the keyframe's own position is flagged (the scalar form raises)
    _, _, _, z = keyframe_range_bearings(np.array([[1.0, 0.0, 0.0]]), np.zeros((1, 3, 3)), np.array([1.0]),
                                         np.array([math.pi]), np.ones(1), np.ones(1), np.zeros((1, 2)), np.zeros((1, 2, 2)))
    assert z[0]


def test_grouped_fixed_lag_updates_keep_every_referenced_key_in_the_window() -> None:
    """With several ticks per update (batch initialisation), a factor may only reference keys
    that survive the update adding it: a key marginalised by that very update would leave the
    window at its initial guess, and batch LM would start from that. A robot first seen after
    driving unseen for longer than the lag joins with keyframes back to the lag floor, which is
    where it happened (MRCLAM dataset 6: robot 4; relative batch 0.0599 instead of 0.0564 m)."""
    run, _ = make_run(n_robots=4, duration_s=40.0, seed=6, sigma_range_m=0.05, sigma_bearing_rad=0.03)
    unseen_until = 20.0  # robot 4 drives from the start, nobody sees it (nor it anyone) before 20 s
    scans = [replace(sc, detections=tuple(d for d in sc.detections if sc.t >= unseen_until or 4 not in (sc.robot, d.target)))
             for sc in run.scans]
    late = RunLog(config=run.config, odometry=run.odometry, scans=scans)
    s = EstimatorSettings(live_covariance=False, use_landmarks=False, fixed_lag_s=8.0)
    sm = IncrementalSmoother(late.config, s, update_interval_s=3.0)
    assert sm.builder.update_delay_s == pytest.approx(2.0)
    referenced_then_gone = []
    apply = sm._apply

    def checked_apply(inc, *args):
        keys = {k for i in range(inc.factors.size()) if inc.factors.at(i) is not None for k in inc.factors.at(i).keys()}
        out = apply(inc, *args)
        referenced_then_gone.extend(k for k in keys if not sm._smoother.isam.valueExists(k))
        return out

    sm._apply = checked_apply
    sm.feed_log(late.odometry_by_robot(), late.scans)
    sm.finish()
    assert 4 in sm.builder.connected_robots() and sm.builder.robots[4].joined_at >= unseen_until
    assert sm.builder.robots[4].first_in_graph > 0  # it joined at the lag floor, not at its first keyframe
    assert referenced_then_gone == []


def _shifted(run: RunLog, dt: float) -> RunLog:
    """The same run with every time moved by ``dt`` s."""
    scans = [replace(s, t=s.t + dt, t_start=None if s.t_start is None else s.t_start + dt,
                     detections=tuple(replace(d, t=d.t + dt) for d in s.detections)) for s in run.scans]
    return replace(run, odometry=[replace(e, t=e.t + dt) for e in run.odometry], scans=scans,
                   ground_truth=[replace(g, t=g.t + dt) for g in run.ground_truth])


@pytest.mark.parametrize("offset_s", [1e7, 1.7e9])
def test_whole_log_feed_of_a_run_on_a_unix_clock(offset_s) -> None:
    # the 1e-9 s tolerance is below the float spacing of such times; the feed once made no progress there
    import threading

    run, _ = make_run(n_robots=3, duration_s=12.0, seed=5, sigma_range_m=0.05, sigma_bearing_rad=0.03)
    ref = estimate_live(run)
    out: dict = {}
    worker = threading.Thread(target=lambda: out.update(est=estimate_live(_shifted(run, offset_s))), daemon=True)
    worker.start()
    worker.join(120.0)
    assert "est" in out, "estimate_live did not finish"
    est = out["est"]
    assert set(est.trajectories) == set(ref.trajectories)
    for rid, tr in ref.trajectories.items():
        got = est.trajectories[rid]
        assert len(got.t) == len(tr.t)
        assert np.allclose(np.asarray(got.t) - offset_s, tr.t, atol=1e-6)
        assert np.allclose(got.poses, tr.poses, atol=1e-3)
