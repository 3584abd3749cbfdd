"""The paper's UKF baseline on synthetic runs with known answers, and on the simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm_fg.baseline.ukf import UKFSettings, estimate_ukf
from swarm_fg.core.errors import EstimationError, InputError
from swarm_fg.core.events import Detection, GroundTruth, Landmark, Odometry, RobotInfo, RunConfig, Scan
from swarm_fg.core.run import RunLog
from swarm_fg.metrics import evaluate
from swarm_fg.metrics.alignment import apply_se2
from swarm_fg.models.diffdrive import integrate_twist
from swarm_fg.models.sensor import predict_range_bearing

FINE_S = 1.0 / 300.0


class _Init:
    """Stand-in for a DirectResult (tests only)."""

    def __init__(self, poses: dict, unconstrained: tuple = (), status: str = "ok") -> None:
        self.poses, self.unconstrained, self.status, self.message = poses, unconstrained, status, "stand-in"


def _synthetic(n: int = 4, duration: float = 20.0, seed: int = 0, landmarks: tuple = (), extra=None):
    """Robots on constant-twist arcs; exact odometry (30 Hz) and exact detections at their own times."""
    rng = np.random.default_rng(seed)
    ids = list(range(1, n + 1))
    pose = {r: np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-math.pi, math.pi)]) for r in ids}
    twist = {r: (0.03 + 0.03 * rng.random(), rng.uniform(-0.4, 0.4)) for r in ids}
    steps = int(round(duration / FINE_S))
    truth = {r: np.zeros((steps + 1, 3)) for r in ids}
    for k in range(steps + 1):
        for r in ids:
            truth[r][k] = pose[r]
            pose[r] = integrate_twist(pose[r], *twist[r], FINE_S)
    config = RunConfig(tuple(RobotInfo(r, bin=i) for i, r in enumerate(ids)), landmarks=landmarks, source="synthetic")
    odo = [Odometry(round(k / 30.0, 9), r, *twist[r]) for r in ids for k in range(int(duration * 30))]
    scans = []
    lm_xy = {lm.id: np.array([lm.x_m, lm.y_m]) for lm in landmarks}
    for k in range(1, int(duration)):
        for j, r in enumerate(ids):
            t_arr = k + 0.01 * j
            dets = []
            for m_i, m in enumerate(ids + list(lm_xy)):
                if m == r:
                    continue
                td = round((t_arr - 0.9 + 0.8 * (m_i + 0.5) / (n + len(lm_xy))) / FINE_S) * FINE_S
                target = truth[m][int(round(td / FINE_S))][:2] if m in truth else lm_xy[m]
                rr, bb = predict_range_bearing(truth[r][int(round(td / FINE_S))], target)
                dets.append(Detection(td, rr, bb, m, m_i))
            if extra is not None:
                dets += extra(r, t_arr)
            scans.append(Scan(t_arr, r, tuple(dets)))
    gt = [GroundTruth(k * FINE_S, r, *map(float, truth[r][k])) for k in range(0, steps + 1, 30) for r in ids]
    odo.sort(key=lambda e: (e.t, e.robot))
    return RunLog(config, odo, scans, gt), truth


def _init_at(truth: dict, t_ref: float, gauge=(0.7, np.array([3.0, -2.0])), drop: tuple = ()):
    """Truth poses at t_ref in an arbitrary frame (the initialiser's gauge is arbitrary too)."""
    k = int(round(t_ref / FINE_S))
    poses = {r: apply_se2(gauge[0], gauge[1], truth[r][k][None])[0] for r in truth if r not in drop}
    return t_ref, _Init(poses, unconstrained=drop)


_TIGHT = dict(process_sigma_xy_m=1e-5, process_sigma_theta_rad=1e-5, initial_sigma_xy_m=1e-3, initial_sigma_theta_rad=1e-3)


def test_noise_free_run_is_recovered_exactly_up_to_the_gauge():
    """Exact odometry and detections, tight noise settings: the filters stay on the truth."""
    run, truth = _synthetic(3, 12.0)
    est = estimate_ukf(run, UKFSettings(alpha=0.1, **_TIGHT), initial=_init_at(truth, 1.5))
    m = evaluate(est, run.ground_truth)
    # wider sigma points: measured max 0.8e-7..2.8e-7 m, mean heading 1.5e-8..4.4e-8 rad over _synthetic seeds 0-4
    assert m.max_position_error_m < 4e-7 and m.mean_heading_error_rad < 6e-8
    # the paper's alpha = 1e-5 (weights ~1e10) loses a little to cancellation: measured 3.2e-4..4.3e-4 m, seeds 0-4
    paper_alpha = evaluate(estimate_ukf(run, UKFSettings(**_TIGHT), initial=_init_at(truth, 1.5)), run.ground_truth)
    assert paper_alpha.max_position_error_m < 6e-4


def test_paper_settings_track_a_noise_free_run():
    run, truth = _synthetic(4, 20.0)
    est = estimate_ukf(run, initial=_init_at(truth, 1.5))
    m = evaluate(est, run.ground_truth)
    assert est.method == "ukf" and est.info["diverged"] is False
    assert est.info["updates"] == 4 * 18 and est.info["detections_used"] == 4 * 18 * 3
    # the paper's heading process noise (0.03 rad per 1/30 s step) bends the predicted mean
    # (E[cos theta] < cos E[theta]); the scans hold the error to millimetres.
    # measured over _synthetic seeds 0-4: max 3.1e-3..6.0e-3 m, mean heading 0.5e-3..2.4e-3 rad
    assert m.max_position_error_m < 8e-3
    assert m.mean_heading_error_rad < 3.5e-3
    # causal output every 0.1 s from t_ref, world-frame covariances
    tr = est.trajectories[1]
    assert tr.t[0] == pytest.approx(1.5) and np.allclose(np.diff(tr.t)[:-1], 0.1, atol=1e-6)
    assert tr.cov.shape == (len(tr.t), 3, 3) and np.all(np.linalg.eigvalsh(tr.cov) > 0)


def test_detection_times_matter_for_a_moving_swarm():
    """Each detection at its own sample time beats the whole sweep at its arrival, heading above all."""
    run, truth = _synthetic(3, 12.0)
    exact = evaluate(estimate_ukf(run, initial=_init_at(truth, 1.5)), run.ground_truth)
    snapped = evaluate(estimate_ukf(run, UKFSettings(use_detection_times=False), initial=_init_at(truth, 1.5)), run.ground_truth)
    # measured over _synthetic seeds 0-4: exact mean heading error 0.4e-3..1.6e-3 rad and 21..300x
    # less than snapped; mean position error 1.2e-3..2.9e-3 m and 1.4..11x less than snapped
    assert exact.mean_heading_error_rad < 2.4e-3
    assert snapped.mean_heading_error_rad > 14 * exact.mean_heading_error_rad
    assert exact.mean_position_error_m < 4.4e-3
    assert snapped.mean_position_error_m > exact.mean_position_error_m


def test_self_ambiguous_unknown_and_invalid_detections_are_dropped_and_counted():
    def extra(r, t):
        return [Detection(t - 0.5, 0.2, 0.1, r, None), Detection(t - 0.4, 0.5, 0.3, None, 2),
                Detection(t - 0.3, 0.5, 0.3, 99, None), Detection(t - 0.2, float("nan"), 0.0, 1 if r != 1 else 2, 0)]

    run, truth = _synthetic(3, 12.0, extra=extra)
    clean, _ = _synthetic(3, 12.0)
    est = estimate_ukf(run, initial=_init_at(truth, 1.5))
    ref = estimate_ukf(clean, initial=_init_at(truth, 1.5))
    n_scans = 3 * 10
    d = est.info["dropped"]
    assert (d["self"], d["ambiguous"], d["unknown_target"], d["invalid"]) == (n_scans, n_scans, n_scans, n_scans)
    assert est.info["detections_used"] == ref.info["detections_used"]
    assert np.allclose(est.trajectories[2].poses, ref.trajectories[2].poses)


def test_unconstrained_robot_joins_when_seen_and_seeing():
    run, truth = _synthetic(4, 14.0, seed=2)
    est = estimate_ukf(run, initial=_init_at(truth, 1.5, drop=(3,)))
    assert "3" in est.info["joined_late"] and est.info["never_initialised"] == []
    assert est.trajectories[3].t[0] > 1.5
    m = evaluate(est, run.ground_truth, t_start_s=8.0)
    assert m.per_robot_mean_error_m[3] < 0.01  # measured 0.6e-3..6.9e-3 m over _synthetic seeds 0-4


def test_garbage_detections_never_crash_and_are_reported():
    def extra(r, t):
        return [Detection(t - 0.1, 1e6, 3.0, 1 if r != 1 else 2, 0), Detection(t - 0.1, 1e-9, -3.0, 2 if r != 2 else 3, 1)]

    run, truth = _synthetic(3, 10.0, extra=extra)
    est = estimate_ukf(run, initial=_init_at(truth, 1.5))
    assert set(est.trajectories) == {1, 2, 3}
    for tr in est.trajectories.values():
        assert np.all(np.isfinite(tr.poses)) and np.all(np.isfinite(tr.cov))
    assert isinstance(est.info["diverged"], bool) and "faults" in est.info


def test_landmark_mode_starts_each_robot_from_two_landmarks_in_the_anchor_frame():
    lms = (Landmark(101, 2.0, 0.0), Landmark(102, -1.5, 1.5), Landmark(103, 0.0, -2.0))
    run, truth = _synthetic(3, 12.0, landmarks=lms)
    est = estimate_ukf(run)  # no direct estimation needed: the anchors fix the frame
    assert est.info["landmark_frame"] is True and est.info["init_status"] == "landmarks"
    assert sorted(est.info["joined_late"]) == ["1", "2", "3"] and est.info["never_initialised"] == []
    m = evaluate(est, run.ground_truth, absolute=True)
    # the first fix ignores the (exact) odometry curvature only through the UT: millimetres.
    # measured over _synthetic seeds 0-4: mean 1.8e-3..2.9e-3 m, max 3.5e-3..8.5e-3 m
    assert m.mean_absolute_position_error_m < 4.3e-3 and m.max_position_error_m < 0.0125
    assert est.info["dropped"]["landmark_before_fix"] == 3 * 3  # each robot's first scan
    rel = estimate_ukf(run, UKFSettings(use_landmarks=False), initial=_init_at(truth, 1.5))
    assert rel.info["dropped"]["landmark_unused"] == 3 * 10 * 3
    # an arbitrary gauge is metres off the anchors' frame: measured 3.3..4.1 m over _synthetic seeds 0-4
    assert evaluate(rel, run.ground_truth, absolute=True).mean_absolute_position_error_m > 2.2


def test_no_initialisation_is_an_estimation_error():
    run, truth = _synthetic(3, 5.0)
    with pytest.raises(EstimationError):
        estimate_ukf(run, initial=(1.0, _Init({}, unconstrained=(1, 2, 3), status="under_determined")))
    with pytest.raises(InputError):
        UKFSettings(sigma_range_m=0.0)


def test_tracks_the_simulated_flock_with_direct_estimation_start():
    pytest.importorskip("swarm_fg.sim")
    from swarm_fg.sim import SimSettings, simulate

    sim = simulate(SimSettings("flock", 3, 25.0, seed=3))
    run = RunLog.from_events(sim.config, sim.events)
    est = estimate_ukf(run)
    m = evaluate(est, run.ground_truth)
    assert est.info["init_status"] == "ok"
    assert est.info["dropped"]["self"] > 0  # the simulated hardware sees its own beacon
    # this run (seed 3): mean position 0.0196 m, heading 0.0132 rad. Over seeds 0-4: 0.018-0.151 m (seed 0
    # starts from a poor direct estimate the UKF takes the whole run to work off), 0.013-0.037 rad; the
    # fixed seed is deterministic up to float rounding, so the bound sits at 1.5x this run's error
    assert m.mean_position_error_m < 0.03 and m.mean_heading_error_rad < 0.02
    assert len(m.times_s) >= 21


def test_range_sigma_grows_with_range_when_asked(monkeypatch):
    from swarm_fg.baseline import angle_ukf

    seen = []
    original = angle_ukf.AngleAwareUKF.update

    def spy(self, z, R, hx, mask, **kw):
        seen.append((np.array(z), np.array(R)))
        return original(self, z, R, hx, mask, **kw)

    monkeypatch.setattr(angle_ukf.AngleAwareUKF, "update", spy)
    run, truth = _synthetic(3, 4.0)
    estimate_ukf(run, UKFSettings(sigma_range_m=0.03, sigma_range_per_m=0.5, sigma_bearing_rad=0.01), initial=_init_at(truth, 1.5))
    z, R = seen[0]
    assert np.allclose(np.diag(R)[0::2], (0.03 + 0.5 * z[0::2]) ** 2)
    assert np.allclose(np.diag(R)[1::2], 0.01**2)
    assert np.count_nonzero(R - np.diag(np.diag(R))) == 0
