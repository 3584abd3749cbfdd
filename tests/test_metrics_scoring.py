"""Known answers of the metrics: rigid transforms give zero aligned error, offsets give known errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm_fg.core.errors import InputError
from swarm_fg.core.estimate import RobotTrajectory, SwarmEstimate
from swarm_fg.core.events import GroundTruth
from swarm_fg.metrics import evaluate, interpolate_trajectory


def _truth(n_robots: int = 4, duration: float = 10.0, rate: float = 10.0, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration + 1e-9, 1.0 / rate)
    out = {}
    for r in range(1, n_robots + 1):
        c = rng.uniform(-2, 2, 2)
        w = rng.uniform(-0.5, 0.5)
        ph = rng.uniform(-math.pi, math.pi)
        x = c[0] + 0.5 * np.cos(w * t + ph)
        y = c[1] + 0.5 * np.sin(w * t + ph)
        th = np.array([math.remainder(v, 2 * math.pi) for v in (w * t + ph + math.pi / 2)])
        out[r] = (t, np.stack([x, y, th], axis=1))
    return out


def _rigid(angle: float, shift: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Poses (N, 3) moved by a rotation about the origin, then a shift, written out here rather
    than with the module's own apply_se2 (whose defects would then cancel in the tests)."""
    c, s = math.cos(angle), math.sin(angle)
    th = np.array([math.remainder(v, 2 * math.pi) for v in p[:, 2] + angle])
    return np.stack([c * p[:, 0] - s * p[:, 1] + shift[0], s * p[:, 0] + c * p[:, 1] + shift[1], th], axis=1)


def _gt_events(tr):
    return [GroundTruth(float(t[k]), r, *map(float, p[k])) for r, (t, p) in tr.items() for k in range(len(t))]


def _estimate(tr, transform=(0.0, np.zeros(2)), offset=None, method="m", cov=None):
    trajs = {}
    for r, (t, p) in tr.items():
        q = _rigid(transform[0], transform[1], p)
        if offset is not None and r in offset:
            q = q.copy()
            q[:, :2] += offset[r]
        c = None if cov is None else np.repeat(cov[None], len(t), axis=0)
        trajs[r] = RobotTrajectory(r, t.copy(), q, c)
    return SwarmEstimate(method, trajs, runtime_s=1.5)


def test_rigidly_transformed_estimate_has_zero_aligned_error():
    tr = _truth()
    est = _estimate(tr, transform=(2.1, np.array([5.0, -3.0])))
    m = evaluate(est, _gt_events(tr), dt_s=0.5)
    assert len(m.times_s) == 21
    assert m.mean_position_error_m == pytest.approx(0.0, abs=1e-9)
    assert m.max_position_error_m == pytest.approx(0.0, abs=1e-9)
    assert m.mean_heading_error_rad == pytest.approx(0.0, abs=1e-9)
    assert m.mean_pairwise_distance_error_m == pytest.approx(0.0, abs=1e-9)
    assert m.runtime_s == 1.5


def test_known_offset_of_one_robot_gives_known_error():
    # 4 robots, one displaced by d: the best fit moves the centroid by d/4 (rotation stays 0 when
    # the displacement is along the line through the centroid of a symmetric square)
    pts = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
    t = np.arange(0.0, 5.01, 0.1)
    tr = {r + 1: (t, np.tile([pts[r, 0], pts[r, 1], 0.3], (len(t), 1))) for r in range(4)}
    d = 0.4
    direction = pts[0] / np.linalg.norm(pts[0])
    est = _estimate(tr, offset={1: d * direction})
    m = evaluate(est, _gt_events(tr), dt_s=1.0, absolute=True)
    # aligned: the shifted robot's error 3d/4; every other robot d/4
    assert m.per_robot_mean_error_m[1] == pytest.approx(0.75 * d, abs=1e-9)
    for r in (2, 3, 4):
        assert m.per_robot_mean_error_m[r] == pytest.approx(0.25 * d, abs=1e-9)
    assert m.mean_position_error_m == pytest.approx((0.75 + 3 * 0.25) * d / 4, abs=1e-9)
    assert m.rmse_position_error_m == pytest.approx(math.sqrt((0.75**2 + 3 * 0.25**2) / 4) * d, abs=1e-9)
    # absolute (unaligned): only robot 1 is wrong, by d
    assert m.mean_absolute_position_error_m == pytest.approx(d / 4, abs=1e-9)
    # pairwise: 3 of 6 pairs involve robot 1; their lengths change by known amounts
    p1 = pts[0] + d * direction
    expect = np.mean([abs(np.linalg.norm(p1 - pts[j]) - np.linalg.norm(pts[0] - pts[j])) for j in (1, 2, 3)] + [0, 0, 0])
    assert m.mean_pairwise_distance_error_m == pytest.approx(expect, abs=1e-9)


def test_missing_truth_is_skipped_not_counted_as_zero():
    tr = _truth(3, duration=10.0)
    # robot 1's truth ends at 4 s (like MRCLAM robot 1); its estimate is wrong by 1 m throughout
    t1, p1 = tr[1]
    tr_short = dict(tr)
    tr_short[1] = (t1[t1 <= 4.0], p1[t1 <= 4.0])
    est = _estimate(tr, offset={1: np.array([1.0, 0.0])})
    m = evaluate(est, _gt_events(tr_short), dt_s=1.0, absolute=True)
    assert len(m.times_s) == 11
    col = m.robot_ids.index(1)
    present = np.isfinite(m.position_error_m[:, col])
    assert present.sum() == 5 and np.all(m.times_s[present] <= 4.0)  # 0..4 s, no extrapolation
    # after 4 s only robots 2 and 3 are compared, both exact
    late = m.times_s > 4.0
    assert np.allclose(m.position_error_m[late][:, [1, 2]], 0.0, atol=1e-9)
    assert np.all(np.isnan(m.position_error_m[late][:, col]))
    assert m.absolute_position_error_m[~late, col] == pytest.approx(np.ones(5))


def test_truth_gap_larger_than_tolerance_is_skipped():
    tr = _truth(2, duration=6.0)
    t, p = tr[2]
    keep = (t < 2.5) | (t > 3.5)
    gt = _gt_events({1: tr[1], 2: (t[keep], p[keep])})
    m = evaluate(_estimate(tr), gt, dt_s=1.0)
    assert 3.0 not in list(m.times_s)  # robot 2 missing -> fewer than 2 robots -> time dropped
    assert len(m.times_s) == 6


def test_nees_of_known_error_and_rotated_covariance():
    # 2 robots, symmetric offsets: aligned errors are exactly those offsets (anti-symmetric)
    t = np.arange(0.0, 3.01, 0.5)
    tr = {1: (t, np.tile([0.0, 0.0, 0.0], (len(t), 1))), 2: (t, np.tile([2.0, 0.0, 0.0], (len(t), 1)))}
    cov = np.diag([0.01, 0.04, 0.1])
    est = _estimate(tr, offset={1: np.array([0.0, 0.1]), 2: np.array([0.0, -0.1])}, cov=cov)
    m = evaluate(est, _gt_events(tr), dt_s=1.0)
    # the best fit is a rotation by +atan(0.1) about the centroid; the aligned error then lies along
    # the pair's axis: |e| = sqrt(1.01) - 1 per robot
    e = math.sqrt(1.01) - 1.0
    assert m.mean_position_error_m == pytest.approx(e, abs=1e-9)
    a = math.atan2(0.1, 1.0)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    S = rot @ cov[:2, :2] @ rot.T
    ev = np.array([e, 0.0])
    single = float(ev @ np.linalg.solve(S, ev))
    assert m.nees_mean == pytest.approx(single, rel=1e-6)
    # 2 robots leave 2N - 3 = 1 degree of freedom after alignment: 2 * (2 single) / 1
    assert m.nees_alignment_corrected == pytest.approx(4 * single, rel=1e-6)


def test_interpolation_wraps_heading_and_stays_inside_span():
    tr = RobotTrajectory(1, np.array([0.0, 1.0]), np.array([[0.0, 0.0, math.pi - 0.1], [1.0, 2.0, -math.pi + 0.1]]))
    pose, cov = interpolate_trajectory(tr, 0.5)
    assert pose[:2] == pytest.approx([0.5, 1.0]) and abs(abs(pose[2]) - math.pi) < 1e-12 and cov is None
    assert interpolate_trajectory(tr, 1.5) is None and interpolate_trajectory(tr, -0.1) is None


def test_bad_inputs_raise_input_error():
    tr = _truth(2, 2.0)
    with pytest.raises(InputError):
        evaluate(_estimate(tr), _gt_events(tr), dt_s=0.0)
    with pytest.raises(InputError):
        evaluate(_estimate(tr), [], dt_s=1.0)


def test_summary_is_json_able():
    import json

    tr = _truth(3, 4.0)
    m = evaluate(_estimate(tr), _gt_events(tr), absolute=True)
    s = json.loads(json.dumps(m.summary()))
    assert s["mean_position_error_m"] == pytest.approx(0.0, abs=1e-9)
    assert s["nees_mean"] is None and s["mean_absolute_position_error_m"] == pytest.approx(0.0, abs=1e-9)


def test_gauge_frame_nees_of_known_offset():
    # the estimate is the truth in another frame (gauge: robot 1's first pose), robot 3 is off by
    # a known vector in that frame: its gauge-frame NEES is e^T S^-1 e, the others' is 0
    tr = _truth(4, duration=5.0)
    cov = np.diag([0.01, 0.04, 0.1])
    est = _estimate(tr, transform=(2.1, np.array([5.0, -3.0])), offset={3: np.array([0.03, -0.04])}, cov=cov)
    est.info["reference_robot"] = 1
    m = evaluate(est, _gt_events(tr), dt_s=1.0)
    expected = 0.03**2 / 0.01 + 0.04**2 / 0.04
    col = m.robot_ids.index(3)
    assert m.gauge_nees[:, col] == pytest.approx(np.full(len(m.times_s), expected), rel=1e-9)
    others = [j for j, r in enumerate(m.robot_ids) if r != 3]
    assert m.gauge_nees[:, others] == pytest.approx(np.zeros((len(m.times_s), 3)), abs=1e-12)
    assert m.nees_mean == pytest.approx(expected / 4, rel=1e-9)
    assert m.nees_gauge_mean == m.nees_mean and m.nees_aligned_mean != pytest.approx(m.nees_mean)
    s = m.summary()
    assert s["nees_kind"] == "gauge" and s["nees_aligned_mean"] == pytest.approx(m.nees_aligned_mean)


def test_gauge_frame_nees_is_two_for_consistent_errors_and_absent_without_gauge():
    rng = np.random.default_rng(7)
    tr = _truth(6, duration=200.0, rate=1.0)
    S = np.array([[0.02, 0.005], [0.005, 0.01]])
    L = np.linalg.cholesky(S)
    cov = np.zeros((3, 3))
    cov[:2, :2] = S
    cov[2, 2] = 0.1
    trajs = {}
    for r, (t, p) in tr.items():
        q = _rigid(0.7, np.array([1.0, 2.0]), p)
        if r != 1:  # the gauge robot's first pose is exact by construction
            q[:, :2] += rng.standard_normal((len(t), 2)) @ L.T
        trajs[r] = RobotTrajectory(r, t.copy(), q, np.repeat(cov[None], len(t), axis=0))
    est = SwarmEstimate("m", trajs, info={"reference_robot": 1})
    m = evaluate(est, _gt_events(tr), dt_s=1.0)
    others = [j for j, r in enumerate(m.robot_ids) if r != 1]
    v = m.gauge_nees[:, others]
    assert np.mean(v) == pytest.approx(2.0, abs=0.15)  # chi-square(2) mean of 1000 samples: noise seeds 0-19 within 0.127
    plain = evaluate(SwarmEstimate("m", trajs), _gt_events(tr), dt_s=1.0)
    assert plain.gauge_nees is None and plain.summary()["nees_kind"] == "aligned"
    assert plain.nees_mean == pytest.approx(plain.nees_aligned_mean)


def test_min_robots_one_scores_a_single_robot_in_absolute_mode():
    import warnings

    tr = _truth(n_robots=1)
    est = _estimate(tr, offset={1: np.array([0.3, 0.4])})
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "mean of empty slice"
        m = evaluate(est, _gt_events(tr), absolute=True, min_robots=1)
    assert len(m.times_s) == 11
    assert m.mean_absolute_position_error_m == pytest.approx(0.5)
    assert np.isnan(m.pairwise_distance_error_m).all()
    assert len(evaluate(est, _gt_events(tr)).times_s) == 0  # the default still needs a pair


def test_estimate_is_compared_at_the_truth_samples_own_time():
    """Truth sampled off the evaluation grid (every 0.07 s; evaluation every 1 s): each robot's
    estimate is interpolated at the time of the truth sample it is compared with, not at the
    evaluation time, so an exact estimate of robots moving at 1 m/s scores zero (taking it 0.02 s
    off would give ~0.01 m)."""
    t_truth = np.arange(0.0, 10.0, 0.07)
    t_est = np.arange(0.0, 10.0 + 1e-9, 0.01)
    vel = {1: (1.0, 0.0), 2: (0.0, 1.0), 3: (0.0, 0.0)}

    def poses(r, t):
        return np.stack([vel[r][0] * t + r, vel[r][1] * t, np.full(len(t), 0.2 * r)], axis=1)

    truth = [GroundTruth(float(t), r, *map(float, p)) for r in vel for t, p in zip(t_truth, poses(r, t_truth))]
    est = SwarmEstimate("m", {r: RobotTrajectory(r, t_est, poses(r, t_est)) for r in vel})
    m = evaluate(est, truth, dt_s=1.0, absolute=True)
    assert len(m.times_s) == 10
    assert m.max_position_error_m == pytest.approx(0.0, abs=1e-9)
    assert m.mean_absolute_position_error_m == pytest.approx(0.0, abs=1e-9)
