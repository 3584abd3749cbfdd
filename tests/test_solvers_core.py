"""Batch LM and live iSAM2: exact recovery, live == batch, iSAM2 bookkeeping, anchors, fixed lag."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from _core_synth import aligned_errors, make_run
from swarm_fg.core.errors import ConfigError
from swarm_fg.solvers.tracker import LiveTracker
from swarm_fg.solvers import EstimatorSettings, estimate_batch, estimate_live
from swarm_fg.solvers.live import IncrementalSmoother, world_covariance


@pytest.mark.parametrize("factor", ["keyframe", "compact", "auxiliary", "custom", "keyframe-grid"])
def test_noise_free_run_is_recovered_exactly_by_batch_and_live(factor):
    run, truth = make_run(4, 12.0, seed=1)
    if factor == "keyframe-grid":  # the default; "keyframe" alone is the exact form here
        s = EstimatorSettings(detection_factor="keyframe", target_pose_grid_s=0.5)
    elif factor == "keyframe":
        s = EstimatorSettings(detection_factor="keyframe", target_pose_grid_s=0.0)
    else:
        s = EstimatorSettings(detection_factor=factor)
    for est in (estimate_batch(run, s), estimate_live(run, s)):
        p, h, n = aligned_errors(est, truth)
        assert n >= 9
        assert p < 1e-3 and h < 1e-3  # the brief's bound: 1 mm, 1 mrad
        assert p < 1e-7 and h < 1e-7  # and in fact exact


def test_target_pose_grid_shares_poses_and_keeps_the_accuracy():
    run, truth = make_run(5, 30.0, seed=4, sigma_range_m=0.05, sigma_bearing_rad=0.05)
    exact = EstimatorSettings(live_covariance=False, target_pose_grid_s=0.0)
    grid = replace(exact, target_pose_grid_s=0.5)
    default = replace(exact, target_pose_grid_s=None)  # live: the keyframe interval (1 s)
    never_settled = replace(default, compact_settle_s=1e9)  # the keyframes only after a settle time
    counts, final = {}, {}
    for name, s in (("exact", exact), ("grid", grid), ("default", default), ("never_settled", never_settled)):
        sm = IncrementalSmoother(run.config, s)
        sm.feed_all(run.sensor_events())
        sm.finish()
        counts[name] = (sm.factors_added, sm.builder.counts["used_robot"], sm._isam.getLinearizationPoint().size())
        errors = aligned_errors(sm.causal_estimate(), truth)
        counts[name] += (errors[0],)
        final[name] = sm.smoothed_estimate()
    assert IncrementalSmoother(run.config, default).builder.target_grid_s == 1.0
    # the same detections, fewer target poses (one per robot and 0.5 s instead of one per detection;
    # by default none but the keyframes, after the settle time)
    assert counts["grid"][1] == counts["default"][1] == counts["exact"][1] > 200
    assert counts["grid"][2] < 0.7 * counts["exact"][2]
    assert counts["default"][2] < 0.8 * counts["grid"][2]
    # ... and the live error within 10 % of the exact form's
    assert counts["grid"][3] < 1.1 * counts["exact"][3] + 1e-3
    assert counts["default"][3] < 1.1 * counts["exact"][3] + 1e-3
    # pairs not yet settled after a join use a grid of at most 0.5 s (JOINING_TARGET_GRID_S):
    # never settled = the 0.5 s grid throughout
    assert counts["never_settled"][:3] == counts["grid"][:3]
    for rid, tr in final["grid"].trajectories.items():
        assert np.allclose(final["never_settled"].trajectories[rid].poses, tr.poses, atol=1e-9)
    with pytest.raises(ConfigError, match="target_pose_grid_s"):
        EstimatorSettings(target_pose_grid_s=-1.0)


def test_snap_timing_is_exact_only_when_nothing_moves_during_the_sweep():
    run, truth = make_run(3, 8.0, seed=2, stationary=(1, 2, 3))
    est = estimate_batch(run, EstimatorSettings(timing="snap"))
    p, h, _ = aligned_errors(est, truth)
    assert p < 1e-7 and h < 1e-7
    moving, truth_m = make_run(3, 8.0, seed=2)
    snap = aligned_errors(estimate_batch(moving, EstimatorSettings(timing="snap")), truth_m)
    per_det = aligned_errors(estimate_batch(moving, EstimatorSettings()), truth_m)
    assert per_det[0] < 1e-7 < 1e-3 < snap[0]


@pytest.mark.parametrize("factor, tol", [("keyframe", 1e-4), ("compact", 1e-3), ("keyframe-grid", 1e-3)])
def test_noisy_live_final_equals_batch_solution(factor, tol):
    """Same factors (the sigmas not learned): the full live smoother ends where batch LM does (0.1 mm). With the compact
    detections or the live tracker's default target-pose grid (target motion rotated by the
    heading estimated when added): within 1 mm on 5 cm noise."""
    run, truth = make_run(4, 20.0, seed=3, sigma_range_m=0.05, sigma_bearing_rad=0.05)
    # iSAM2 relinearizes only variables whose delta exceeds the threshold, so where it ends is
    # that converged; a tight one here, so that the comparison is about the factors
    tight = {"relinearize_threshold": 1e-4, "learn_sigmas": False, "learn_sigmas_every_s": 0.0}
    if factor == "keyframe-grid":  # the defaults: the grid live, exact poses in batch
        s = EstimatorSettings(**tight)
    else:
        s = EstimatorSettings(detection_factor=factor, target_pose_grid_s=0.0, **tight)
    batch = estimate_batch(run, s)
    tracker = LiveTracker(run.config, s)
    tracker.feed_all(run.sensor_events())
    tracker.finish()
    smooth = tracker.smoothed_estimate()
    assert set(smooth.trajectories) == set(batch.trajectories) == {1, 2, 3, 4}
    for rid, tr in batch.trajectories.items():
        sm = smooth.trajectories[rid]
        assert np.array_equal(sm.t, tr.t)
        assert np.max(np.abs(sm.poses[:, :2] - tr.poses[:, :2])) < tol
        assert np.max(np.abs(np.remainder(sm.poses[:, 2] - tr.poses[:, 2] + math.pi, 2 * math.pi) - math.pi)) < tol
    assert aligned_errors(batch, truth)[0] < 0.15


def test_isam2_factor_count_equals_factors_added():
    run, _ = make_run(4, 10.0, seed=4, start_times={3: 4.0})
    tracker = LiveTracker(run.config)
    tracker.feed_all(run.sensor_events())
    tracker.finish()
    assert tracker.factors_added > 100
    assert tracker.factor_count == tracker.factors_added == tracker.smoother.builder.factors_added


def test_batch_started_from_live_result_gives_the_same_optimum():
    run, _ = make_run(3, 12.0, seed=5, sigma_range_m=0.05, sigma_bearing_rad=0.05)
    exact = EstimatorSettings(target_pose_grid_s=0.0)  # the same factors whichever the start
    a = estimate_batch(run, exact)
    b = estimate_batch(run, replace(exact, batch_init="live"))
    for rid in a.trajectories:
        assert np.allclose(a.trajectories[rid].poses, b.trajectories[rid].poses, atol=1e-5)
    # by default the live tracker (and batch started from it) uses the target-pose grid: nearly so
    c = estimate_batch(run, EstimatorSettings(batch_init="live"))
    for rid in a.trajectories:
        assert np.allclose(a.trajectories[rid].poses, c.trajectories[rid].poses, atol=2e-3)


def _retract_jacobian(pose) -> np.ndarray:
    """Numerical Jacobian (3, 3) of a Pose2's world (x, y, theta) w.r.t. gtsam's right perturbation."""
    import gtsam

    p0 = gtsam.Pose2(*pose)
    cols = []
    for i in range(3):
        xi = np.zeros(3)
        xi[i] = 1e-7
        p1 = p0.retract(xi)
        cols.append((np.array([p1.x(), p1.y(), p1.theta()]) - np.array([p0.x(), p0.y(), p0.theta()])) / 1e-7)
    return np.column_stack(cols)


def test_world_covariance_is_the_image_of_the_tangent_covariance():
    """world_covariance(theta, C) = J C J^T with J the world-frame derivative of a right
    perturbation (numerical here, independent of the code): at headings where rotating by
    +theta and -theta differ (a quarter turn would not tell them apart)."""
    c_tangent = np.array([[4.0, 0.5, 0.2], [0.5, 1.0, -0.1], [0.2, -0.1, 0.3]]) * 1e-4
    for theta in (0.7, -2.1, math.pi / 2):
        j = _retract_jacobian((0.3, -0.4, theta))
        # 1e-7 finite-difference steps: the Jacobian is good to ~1e-7 relative
        np.testing.assert_allclose(world_covariance(theta, c_tangent), j @ c_tangent @ j.T, rtol=1e-5, atol=1e-12)
    # the long axis along the robot's heading ends up along that heading in the world frame
    c = world_covariance(math.pi / 2, np.diag([4.0, 1.0, 0.1]))
    assert np.allclose(c, np.diag([1.0, 4.0, 0.1]))


def test_batch_covariances_are_world_frame_and_positive():
    """Batch covariances are gtsam's tangent-frame marginals at the LM optimum, rotated into the
    world frame by each keyframe's heading (the frame the metrics and the UKF use)."""
    import gtsam

    from swarm_fg.solvers.batch import build_graph, solve_lm

    run, _ = make_run(3, 8.0, seed=6, sigma_range_m=0.05, sigma_bearing_rad=0.05)
    s = EstimatorSettings()
    est = estimate_batch(run, s)
    builder, graph, initial = build_graph(run, s)
    result, _ = solve_lm(graph, initial, s.batch.batch_max_iterations, s.batch.batch_relative_tolerance)
    marginals = gtsam.Marginals(graph, result)
    headings = []
    for rid, tr in est.trajectories.items():
        assert tr.cov is not None
        for kf, pose, c in zip(builder.keyframes_of(rid), tr.poses, tr.cov):
            assert np.allclose(c, c.T) and np.all(np.linalg.eigvalsh(c) > 0)
            j = _retract_jacobian(pose)
            expected = j @ np.asarray(marginals.marginalCovariance(kf.key)) @ j.T
            # the same deterministic LM on the same graph; 1e-4 covers the numerical Jacobian
            # and any last-digit difference in where LM stopped
            np.testing.assert_allclose(c, expected, rtol=1e-4, atol=1e-12)
            headings.append(pose[2])
    assert np.ptp(np.cos(headings)) > 0.5  # robots face different ways: a frame error would show


@pytest.mark.parametrize("model", ["variable", "constant"])
def test_anchors_give_the_absolute_frame_exactly(model):
    lms = ((101, 2.0, 2.0), (102, -2.0, 1.5), (103, 0.5, -2.5))
    run, truth = make_run(3, 8.0, seed=7, landmarks=lms)
    s = EstimatorSettings(landmark_model=model)
    for est in (estimate_batch(run, s), estimate_live(run, s)):
        assert est.info["reference_robot"] is None  # gauge from the anchors
        assert est.info["counts"]["used_landmark"] > 0
        for rid, tr in est.trajectories.items():
            for t, pose in zip(tr.t, tr.poses):
                j = int(np.argmin(np.abs(truth[rid][:, 0] - t)))
                assert np.allclose(pose[:2], truth[rid][j, 1:3], atol=1e-6)
    rel = estimate_batch(run, EstimatorSettings(use_landmarks=False))
    assert rel.info["counts"]["dropped_landmark_unused"] > 0 and rel.info["reference_robot"] is not None


def test_fixed_lag_mode_bounds_the_graph_and_stays_exact():
    run, truth = make_run(3, 30.0, seed=8)
    s = EstimatorSettings(fixed_lag_s=4.0)
    sm = IncrementalSmoother(run.config, s)
    sm.feed_all(run.sensor_events())
    sm.finish()
    full = IncrementalSmoother(run.config, EstimatorSettings())
    full.feed_all(run.sensor_events())
    full.finish()
    assert sm.factor_count < 0.5 * full.factor_count
    est = sm.causal_estimate()
    p, h, n = aligned_errors(est, truth)
    assert n >= 28 and p < 1e-6 and h < 1e-6


@pytest.mark.parametrize("lag", [2.0, 3.0])
def test_fixed_lag_uses_every_detection_younger_than_the_lag(lag):
    """A detection is used while its observer's and target's keyframes are in the window, i.e. no
    older than the lag at the update that adds it. A simulated flock's scans reach the tracker up to
    ~2 s after their first detection (the ~1 s sweep plus the wait for the tick): a 3 s lag uses all
    that the full smoother does, a 2 s lag (the shortest allowed) all but a few, and both place every
    robot. (Before 2026-12-14 22:30 UTC the builder kept one keyframe interval in hand: a 3 s lag
    left out the detections older than 2 s, and a 2 s lag placed no robot at all.)"""
    from swarm_fg.core.events import GroundTruth, Odometry, Scan
    from swarm_fg.metrics import evaluate
    from swarm_fg.sim import SimSettings, simulate

    res = simulate(SimSettings("flock", 8, 30.0, seed=3))
    events = [e for e in res.events if isinstance(e, (Odometry, Scan))]
    truth = [e for e in res.events if isinstance(e, GroundTruth)]
    out = {}
    for name, s in (("full", EstimatorSettings(live_covariance=False)),
                    ("lag", EstimatorSettings(live_covariance=False, fixed_lag_s=lag))):
        tracker = LiveTracker(res.config, s)
        tracker.feed_all(events)
        est = tracker.finish()
        out[name] = (tracker.smoother.builder.counts, est, evaluate(est, truth).mean_position_error_m)
    full, lagged = out["full"][0], out["lag"][0]
    assert full["used_robot"] > 800 and full["dropped_outside_lag"] == 0
    if lag >= 3.0:
        assert lagged["used_robot"] == full["used_robot"] and lagged["dropped_outside_lag"] == 0
    else:
        assert lagged["used_robot"] + lagged["dropped_outside_lag"] == full["used_robot"]
        assert 0 < lagged["dropped_outside_lag"] < 0.03 * full["used_robot"]
    assert set(out["lag"][1].trajectories) == set(out["full"][1].trajectories) == set(range(2, 10))
    assert out["lag"][2] < 1.2 * out["full"][2]


def test_fixed_lag_robot_returning_after_a_long_gap_joins_again():
    run, truth = make_run(3, 30.0, seed=9, end_times={2: 8.0})
    late, _ = make_run(3, 30.0, seed=9, start_times={2: 20.0})
    odo = sorted([o for o in run.odometry] + [o for o in late.odometry if o.robot == 2 and o.t >= 20.0], key=lambda o: o.t)
    from swarm_fg.core.run import RunLog
    gap_run = RunLog(config=run.config, odometry=odo, scans=run.scans)
    est = estimate_live(gap_run, EstimatorSettings(fixed_lag_s=4.0, max_extrapolation_s=0.5))
    t2 = est.trajectories[2].t
    assert t2.min() < 8.6 and t2.max() > 25.0 and not np.any((t2 > 9.0) & (t2 < 20.0))
    p, h, _ = aligned_errors(est, truth)
    assert p < 1e-6 and h < 1e-6


def test_live_info_has_latency_per_update():
    run, _ = make_run(3, 6.0, seed=10)
    est = estimate_live(run)
    lat = est.info["latency_s"]
    assert len(lat) == len(est.info["update_times_s"]) >= 5 and all(x >= 0 for x in lat)


def test_settings_reject_bad_values():
    with pytest.raises(ConfigError):
        EstimatorSettings(robust="welsch")
    with pytest.raises(ConfigError):
        EstimatorSettings(timing="late")
    with pytest.raises(ConfigError):
        EstimatorSettings(fixed_lag_s=0.5)
    with pytest.raises(ConfigError):
        EstimatorSettings().with_overrides(sigma_rang_m=1.0)
    assert EstimatorSettings().with_overrides(huber_k=2.0, sigma_range_m=None).noise.huber_k == 2.0


def test_direct_initializer_starts_the_graph_and_the_solution_is_still_exact():
    pytest.importorskip("swarm_fg.init")
    run, truth = make_run(4, 10.0, seed=11)
    s = EstimatorSettings(initializer="direct")
    batch = estimate_batch(run, s)
    assert set(batch.trajectories) == {1, 2, 3, 4}
    p, h, _ = aligned_errors(batch, truth)
    assert p < 1e-6 and h < 1e-6
    for factor, grid, tol in (("keyframe", 0.0, 1e-5), ("keyframe", None, 1e-4), ("compact", None, 1e-4)):
        # compact live detections and the live tracker's default target-pose grid: the direct
        # initializer's start is approximate, and the target motion is rotated by the heading
        # estimated then (offset x heading error, ~5e-5 m)
        # (a tight relinearization threshold: iSAM2's end point is only as converged as that)
        tracker = LiveTracker(run.config, replace(s, detection_factor=factor, target_pose_grid_s=grid,
                                                  relinearize_threshold=1e-4))
        tracker.feed_all(run.sensor_events())
        tracker.finish()
        p, h, _ = aligned_errors(tracker.smoothed_estimate(), truth)
        assert p < tol and h < tol


def test_keyframe_detections_need_fewer_variables_and_agree_with_auxiliary_poses():
    """The default folds the observer's offset into the measurement: about one variable less per
    detection, and (first-order equivalent noise) the same solution as the auxiliary poses."""
    run, truth = make_run(4, 20.0, seed=3, sigma_range_m=0.05, sigma_bearing_rad=0.05)
    kf = estimate_batch(run, EstimatorSettings(detection_factor="keyframe", batch_covariance=False))
    aux = estimate_batch(run, EstimatorSettings(detection_factor="auxiliary", batch_covariance=False))
    n_det = kf.info["counts"]["used_robot"]
    assert n_det > 100
    from swarm_fg.solvers.batch import build_graph

    _, _, v_kf = build_graph(run, EstimatorSettings(detection_factor="keyframe"))
    _, _, v_aux = build_graph(run, EstimatorSettings(detection_factor="auxiliary"))
    assert v_aux.size() - v_kf.size() > 0.9 * n_det
    diffs = [np.max(np.abs(kf.trajectories[r].poses[:, :2] - aux.trajectories[r].poses[:, :2])) for r in kf.trajectories]
    assert max(diffs) < 5e-3  # 5 mm, against 5 cm measurement noise
    e_kf, e_aux = aligned_errors(kf, truth)[0], aligned_errors(aux, truth)[0]
    assert abs(e_kf - e_aux) < 0.1 * e_aux


@pytest.mark.parametrize("seed", [1, 2])
def test_new_keyframes_start_at_the_previous_estimate_composed_with_odometry(seed):
    """A new keyframe's initial value is the previous keyframe's estimate composed with the
    odometry since (in batch and in the live tracker, whose keyframes are mostly built ahead
    of their tick): with exact measurements every factor is then satisfied by the initial
    values before any solve. Measured graph error (gtsam's 0.5 x squared whitened residuals)
    over seeds 1-3: 7e-25 to 1e-24 batch, 1.5e-24 to 2.4e-23 live; below 1e-12 means every
    whitened residual is below ~1e-6 (float rounding of the compositions, not a tolerance for
    a wrong start, which costs orders of magnitude more)."""
    from swarm_fg.solvers.batch import build_graph

    run, _ = make_run(4, 12.0, seed=seed)
    _, graph, initial = build_graph(run, EstimatorSettings(target_pose_grid_s=0.0))
    assert graph.size() > 300 and graph.error(initial) < 1e-12
    sm = IncrementalSmoother(run.config, EstimatorSettings(live_covariance=False), keep_graph=True)
    sm.feed_all(run.sensor_events())
    sm.finish()
    assert sm.builder.keyframes_prepared > 30
    assert sm.all_factors.size() > 190 and sm.all_factors.error(sm.all_values) < 1e-12
