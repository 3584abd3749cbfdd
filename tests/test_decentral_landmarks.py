"""Landmark mode of the decentralized GBP robots: factors on known points, placement from the
robot's own landmark detections, message damping, the run's own sensor model, radio addresses."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _mrclam_synth import SHARED_MRCLAM, write_run
from test_decentral_gbp import _dense_solve, _numeric_jacobian

from swarm_fg.core.errors import InputError
from swarm_fg.core.events import Detection, Landmark, Odometry, RobotInfo, RunConfig, Scan
from swarm_fg.decentral.factors import BetweenFactor, KnownPointFactor, PriorFactor, RangeBearingFactor, robust_weight
from swarm_fg.decentral.from_log import estimate_decentral, radio_addresses
from swarm_fg.decentral.gbp import GBPNode
from swarm_fg.decentral.gbp_batch import factor_messages, factor_messages_loop
from swarm_fg.decentral.robot import DecentralSettings, RobotEstimator
from swarm_fg.io.mrclam import MRCLAM_ESTIMATOR_DEFAULTS, import_mrclam_run
from swarm_fg.metrics.scoring import evaluate


@pytest.mark.parametrize("seed", range(3))
def test_known_point_factor_jacobian_matches_finite_differences(seed):
    rng = np.random.default_rng(seed)
    f = KnownPointFactor(
        (0,), np.array([2.0, 0.3]), np.eye(2) * 1e-6, rng.normal(size=3) * 0.1, rng.uniform(-3, 3, 2), None
    )
    x = [rng.uniform(-1, 1, 3) * [1, 1, 3]]
    assert np.allclose(f.linearize(x)[0], _numeric_jacobian(f, x), atol=1e-6)


def test_known_point_factor_is_a_range_bearing_factor_to_a_fixed_pose():
    off, pt = np.array([0.1, -0.05, 0.2]), np.array([1.5, 2.0])
    z, info = np.array([2.2, 0.4]), np.diag([100.0, 400.0])
    x = np.array([0.3, -0.2, 0.7])
    j, r, w = KnownPointFactor((0,), z, info, off, pt, 1.0, "cauchy").linearize([x])
    j2, r2, w2 = RangeBearingFactor((0, 1), z, info, off, 1.0, "cauchy").linearize([x, np.r_[pt, 0.0]])
    assert np.allclose(j, j2[:, :3]) and np.allclose(r, r2) and np.allclose(w, w2)


def test_cauchy_weights_and_the_stacked_path_agree_with_the_loop():
    assert robust_weight(0.5, 1.0, "huber") == 1.0
    assert robust_weight(2.0, 1.0, "huber") == pytest.approx(0.5)
    assert robust_weight(2.0, 1.0, "cauchy") == pytest.approx(0.2)
    assert robust_weight(0.5, 1.0, "cauchy") == pytest.approx(0.8)
    node = GBPNode()
    node.add_variable(0, np.zeros(3))
    node.add_variable(1, np.array([1.0, 0.2, 0.1]))
    # a detection far off its prediction: the kernel decides its weight
    for k, kernel in enumerate(("huber", "cauchy")):
        node.add_factor(
            ("d", k), RangeBearingFactor((0, 1), np.array([1.6, 0.5]), np.diag([400.0, 900.0]), np.zeros(3), 1.0, kernel)
        )
    node.add_factor("p", PriorFactor((0,), np.zeros(3), np.eye(3) * 100.0))
    node.iterate(1)
    stacked, loop = factor_messages(node), factor_messages_loop(node)
    for key in loop:
        assert np.allclose(stacked[key].lam, loop[key].lam, rtol=1e-6, atol=1e-9)
    # Cauchy down-weights this outlier more than Huber
    assert np.trace(stacked[(("d", 1), 1)].lam) < 0.5 * np.trace(stacked[(("d", 0), 1)].lam)


def _chain(damping):
    rng = np.random.default_rng(4)
    truth = [np.array([math.cos(0.2 * k), math.sin(0.2 * k), 0.2 * k + math.pi / 2]) for k in range(6)]
    node = GBPNode(damping=damping)
    for k, x in enumerate(truth):
        node.add_variable(k, x + rng.normal(0, [0.1, 0.1, 0.05]))
    factors = [PriorFactor((0,), truth[0] + 0.02, np.eye(3) * 25.0)]
    for k in range(1, 6):
        a, b = truth[k - 1], truth[k]
        c, s = math.cos(a[2]), math.sin(a[2])
        d = np.array([[c, s], [-s, c]]) @ (b[:2] - a[:2])
        factors.append(BetweenFactor((k - 1, k), np.array([d[0] + 0.01, d[1], b[2] - a[2]]), np.diag([1e4, 1e4, 2500.0])))
    for f in factors:
        node.add_factor(id(f), f)
    return node, factors


def test_damping_keeps_the_fixed_point():
    node, factors = _chain(0.5)
    ref, _ = _dense_solve(list(range(6)), factors, dict(node.x0))
    node.iterate(120)
    for k in range(6):
        assert np.allclose(node.x0[k], ref[k], atol=1e-6)


@pytest.fixture(scope="module")
def synthetic_landmark_run(tmp_path_factory):
    folder = write_run(tmp_path_factory.mktemp("mrclam") / "run", duration_s=60.0, meas_noise=(0.02, 0.01, 0.01), seed=1)
    return import_mrclam_run(folder)[0]


def test_landmark_mode_localizes_each_robot_in_the_landmarks_frame(synthetic_landmark_run):
    run = synthetic_landmark_run
    est = estimate_decentral(run, "gbp", landmarks=True)
    assert est.info["mode"] == "landmark"
    assert sorted(est.trajectories) == [1, 2, 3, 4, 5]  # the log's ids, not the radio addresses
    m = evaluate(est, list(run.ground_truth), absolute=True).summary()
    # measured 0.015 m; each robot sees one landmark at a time, which oscillates without damping
    assert m["rmse_absolute_position_error_m"] < 0.03
    for rid, tr in est.trajectories.items():  # a robot reports itself only once placed
        assert tr.t[0] > 2.0, rid


def test_landmark_mode_needs_landmarks_and_gbp(synthetic_landmark_run):
    with pytest.raises(InputError, match="no landmark mode"):
        estimate_decentral(synthetic_landmark_run, "ci", landmarks=True)


def _robot_seeing(points, landmarks):
    """A robot standing still at (1, 0) facing +y, detecting the given landmark ids once a second."""
    r = RobotEstimator(2, landmarks=landmarks, robots=frozenset({2, 3}), settings=DecentralSettings(damping=0.5))
    r.on_odometry(Odometry(0.0, 2, 0.0, 0.0))
    pose = np.array([1.0, 0.0, math.pi / 2])
    for t in range(1, 6):
        r.advance(float(t))
        dets = []
        for j in points:
            x, y, _ = landmarks[j]
            d = np.array([x, y]) - pose[:2]
            b = math.atan2(d[1], d[0]) - pose[2]
            dets.append(Detection(t + 0.1, float(np.hypot(*d)), math.remainder(b, 2 * math.pi), j))
        dets.append(Detection(t + 0.1, 1.0, 0.0, 77))  # neither a robot nor a landmark: dropped
        assert r.on_scan(Scan(t + 0.2, 2, tuple(dets))) == len(points)
        r.step_round()
    return r, pose


def test_a_robot_places_itself_from_two_landmarks_and_not_from_one():
    lms = {20: (3.0, 2.0, 1e-3), 21: (-1.0, 3.0, 1e-3)}
    alone, _ = _robot_seeing([20], lms)
    assert not alone.placed and 2 not in alone.view()
    r, pose = _robot_seeing([20, 21], lms)
    assert r.placed
    _, mean, _ = r.view()[2]
    assert np.allclose(mean[:2], pose[:2], atol=0.02) and abs(mean[2] - pose[2]) < 0.02


def test_settings_from_the_runs_sensor_model():
    s = DecentralSettings.from_estimator_defaults(MRCLAM_ESTIMATOR_DEFAULTS, landmarks=True)
    d = MRCLAM_ESTIMATOR_DEFAULTS
    assert (s.sigma_range_m, s.sigma_range_rel, s.sigma_bearing_rad) == (
        d["sigma_range_m"], d["sigma_range_per_m"], d["sigma_bearing_rad"]
    )
    assert s.robust == "cauchy" and s.huber_k == d["huber_k"] and s.sigma_odo_rel == 0.0
    assert s.sigma_odo_per_sqrt_m == d["odom_sigma_per_sqrt_m"]
    assert s.landmark_range_correlation_s == d["range_correlation_time_s"]
    assert s.covariance_scale == d["covariance_scale_landmarks"]
    assert DecentralSettings.from_estimator_defaults(d).covariance_scale == 1.0
    assert DecentralSettings.from_estimator_defaults(None) == DecentralSettings()
    assert s.damping > 0  # landmark mode damps the messages


def test_radio_addresses_only_when_the_ids_do_not_fit():
    lm = (Landmark(6, 0.0, 0.0), Landmark(7, 1.0, 0.0))
    cfg = RunConfig(robots=tuple(RobotInfo(i) for i in (1, 2, 5)), landmarks=lm)
    robots, landmarks = radio_addresses(cfg)
    assert robots == {1: 2, 2: 3, 5: 4}
    assert set(landmarks.values()).isdisjoint(robots.values()) and sorted(landmarks) == [6, 7]
    assert radio_addresses(RunConfig(robots=tuple(RobotInfo(i) for i in (2, 3)), landmarks=lm)) is None


@pytest.mark.skipif(not (SHARED_MRCLAM / "Barcodes.dat").is_file(), reason="MRCLAM dataset 6 not present")
def test_mrclam_landmark_mode_on_each_robots_own_data():
    run, _ = import_mrclam_run(SHARED_MRCLAM, None, 120.0)
    est = estimate_decentral(run, "gbp", landmarks=True)
    assert sorted(est.trajectories) == [1, 2, 3, 4, 5]
    m = evaluate(est, list(run.ground_truth), absolute=True).summary()
    assert m["mean_absolute_position_error_m"] < MEASURED_MRCLAM_120S_M * 1.15
    assert est.info["bits_per_s_max"] < est.info["budget_bps"]


MEASURED_MRCLAM_120S_M = 0.116  #: mean absolute error of the first 120 s, m (radio seed 0)
