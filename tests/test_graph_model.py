"""Odometry integration and covariance, the offset range/bearing factor, robot placement."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from swarm_fg.core.errors import InputError

from swarm_fg.graph.factors import (
    between_factor,
    landmark_key,
    offset_range_bearing_error,
    pose_key,
    range_bearing_factor,
)
from swarm_fg.graph.odometry import OdometryNoiseParams, OdometryTrack, adjoint_inverse, compose_delta
from swarm_fg.graph.placement import PlacementObservation, place_robot
from swarm_fg.models.diffdrive import between, integrate_twist


def _track(rng, n=40, dt=0.1, noise=None):
    tr = OdometryTrack(1, noise or OdometryNoiseParams(0.03, 0.05, 0.05, 0.01, 2e-3, 2e-3))
    twists = []
    for k in range(n):
        v, w = rng.uniform(-0.1, 0.2), rng.uniform(-1.0, 1.0)
        if k % 7 == 3:
            w = 0.0
        tr.add(k * dt, v, w)
        twists.append((k * dt, v, w))
    return tr, twists


def _integrate(twists, t0, t1):
    """Reference: step through the twist list with models.diffdrive."""
    pose = np.zeros(3)
    times = [t for t, _, _ in twists] + [math.inf]
    for i, (ts, v, w) in enumerate(twists):
        a, b = max(ts, t0), min(times[i + 1], t1)
        if b > a:
            pose = integrate_twist(pose, v, w, b - a)
    return pose


def test_delta_matches_exact_arc_integration_and_inverts():
    rng = np.random.default_rng(0)
    tr, twists = _track(rng)
    for t0, t1 in [(0.0, 3.9), (0.05, 0.07), (1.23, 2.71), (2.0, 5.0)]:
        d = np.array(tr.delta(t0, t1))
        ref = _integrate(twists, t0, t1)
        assert np.allclose(d, ref, atol=1e-12)
        back = compose_delta(d, tr.delta(t1, t0))
        assert np.allclose(back, 0.0, atol=1e-12)


def _reference_cov(tr, twists, t0, t1):
    """Sequential propagation Sigma <- Ad(d^-1) Sigma Ad(d^-1)^T + Q, same sub-steps (0.25 s)."""
    p = tr.noise
    times = [t for t, _, _ in twists] + [math.inf]
    cov = np.zeros((3, 3))
    for i, (ts, v, w) in enumerate(twists):
        a, b = max(ts, t0), min(times[i + 1], t1)
        if b <= a:
            continue
        n = max(1, math.ceil((b - a) / 0.25))
        h = (b - a) / n
        step = integrate_twist(np.zeros(3), v, w, h)
        ad = gtsam.Pose2(*step).inverse().AdjointMap()
        q = np.diag([p.sigma_per_sqrt_m**2 * abs(v) * h + p.sigma_per_sqrt_s_m**2 * h] * 2
                    + [p.sigma_rad_per_sqrt_rad**2 * abs(w) * h + p.sigma_rad_per_sqrt_m**2 * abs(v) * h])
        for _ in range(n):
            cov = ad @ cov @ ad.T + q
    return cov + np.diag([p.floor_m**2, p.floor_m**2, p.floor_rad**2])


def test_covariance_equals_sequential_propagation_through_every_composition():
    rng = np.random.default_rng(1)
    tr, twists = _track(rng)
    for t0, t1 in [(0.0, 3.9), (0.05, 0.07), (1.23, 2.71), (0.3, 0.3)]:
        d, cov, dist, turn = tr.delta_with_cov(t0, t1)
        ref = _reference_cov(tr, twists, t0, t1)
        assert np.allclose(cov, ref, rtol=1e-9, atol=1e-14)
        assert np.all(np.linalg.eigvalsh(cov) > 0)
        assert dist >= 0 and turn >= 0


def test_covariance_grows_with_distance_and_turn():
    tr = OdometryTrack(1)
    tr.add(0.0, 0.1, 0.0)
    c1 = tr.delta_with_cov(0.0, 1.0)[1]
    c2 = tr.delta_with_cov(0.0, 4.0)[1]
    assert c2[0, 0] > c1[0, 0] and c2[1, 1] > c1[1, 1] and c2[2, 2] > c1[2, 2]
    # driving straight, heading noise makes the lateral variance grow faster than the longitudinal
    assert c2[1, 1] > c2[0, 0]
    spin = OdometryTrack(2)
    spin.add(0.0, 0.0, 1.0)
    assert spin.delta_with_cov(0.0, 2.0)[1][2, 2] > spin.delta_with_cov(0.0, 1.0)[1][2, 2]


def test_adjoint_inverse_matches_gtsam():
    d = (0.3, -0.2, 1.1)
    assert np.allclose(adjoint_inverse(d), gtsam.Pose2(*d).inverse().AdjointMap())


def test_odometry_before_first_sample_and_out_of_order_raise():
    tr = OdometryTrack(1)
    tr.add(1.0, 0.1, 0.0)
    with pytest.raises(ValueError):
        tr.delta(0.5, 1.5)
    with pytest.raises(InputError, match="time order"):
        tr.add(0.5, 0.0, 0.0)


def _values(keys_poses):
    v = gtsam.Values()
    for k, p in keys_poses:
        v.insert(k, gtsam.Pose2(*p) if len(p) == 3 else np.asarray(p, dtype=float))
    return v


@pytest.mark.parametrize("landmark", [False, True])
def test_custom_factor_jacobians_equal_numerical_derivatives(landmark):
    rng = np.random.default_rng(2)
    ka = pose_key(1, 4)
    kb = landmark_key(7) if landmark else pose_key(2, 9)
    for _ in range(5):
        xa = rng.uniform(-2, 2, 3)
        xb = rng.uniform(-2, 2, 2 if landmark else 3)
        da, db = rng.uniform(-0.2, 0.2, 3), rng.uniform(-0.2, 0.2, 3)
        f = range_bearing_factor(ka, kb, da, db, 1.0, 0.3, 0.1, 0.2, "none", 1.0, is_landmark=landmark)
        v = _values([(ka, xa), (kb, xb)])
        a, _ = f.linearize(v).jacobian()
        h = a * np.array([[0.1], [0.2]])  # un-whiten
        e0 = f.unwhitenedError(v)
        cols = []
        for key, n in ((ka, 3), (kb, len(xb))):
            for i in range(n):
                step = np.zeros(n)
                step[i] = 1e-6
                vv = gtsam.Values(v)
                if n == 3:
                    vv.update(key, v.atPose2(key).retract(step))
                else:
                    vv.update(key, v.atPoint2(key) + step)
                de = f.unwhitenedError(vv) - e0
                de[1] = math.remainder(de[1], 2 * math.pi)
                cols.append(de / 1e-6)
        assert np.allclose(h, np.column_stack(cols), atol=1e-5)


def test_offset_factor_error_is_range_bearing_at_the_detection_time():
    xa, xb = np.array([0.5, -0.3, 0.4]), np.array([1.4, 0.8, -2.0])
    da, db = np.array([0.1, 0.02, 0.3]), np.array([-0.05, 0.04, 0.2])
    pa = compose_delta(xa, da)
    pb = compose_delta(xb, db)
    rel = between(np.array(pa), np.array([pb[0], pb[1], 0.0]))
    r, b = math.hypot(rel[0], rel[1]), math.atan2(rel[1], rel[0])
    err, _, _ = offset_range_bearing_error(xa, xb, da, db[:2], r, b)
    assert np.allclose(err, 0.0, atol=1e-12)


def test_zero_offsets_use_the_builtin_factor_with_the_same_error():
    ka, kb = pose_key(1, 0), pose_key(2, 0)
    v = _values([(ka, (0.1, 0.2, 0.3)), (kb, (1.0, -0.5, 2.0))])
    built = range_bearing_factor(ka, kb, np.zeros(3), np.zeros(3), 1.2, 0.1, 0.15, 0.15, "huber", 1.345)
    custom = range_bearing_factor(ka, kb, np.array([1e-9, 0, 0]), np.zeros(3), 1.2, 0.1, 0.15, 0.15, "huber", 1.345)
    assert isinstance(built, gtsam.BearingRangeFactorPose2) and isinstance(custom, gtsam.CustomFactor)
    assert built.error(v) == pytest.approx(custom.error(v), rel=1e-6)


def test_between_factor_is_zero_on_its_own_measurement():
    ka, kb = pose_key(3, 0), pose_key(3, 1)
    d = np.array([0.2, 0.05, 0.4])
    f = between_factor(ka, kb, d, np.diag([1e-4, 1e-4, 1e-4]), "huber", 3.0)
    v = _values([(ka, (1.0, 2.0, -0.5)), (kb, compose_delta((1.0, 2.0, -0.5), d))])
    assert f.error(v) == pytest.approx(0.0, abs=1e-18)


def _obs(kind, known, offset, truth):
    """An exact observation of the placed robot whose true reference pose is ``truth``."""
    x_det = np.array(compose_delta(truth, offset))
    if kind == "seen_by":
        rel = between(known, np.array([x_det[0], x_det[1], 0.0]))
    else:
        rel = between(x_det, np.array([known[0], known[1], 0.0]))
    return PlacementObservation(kind, np.asarray(known), np.asarray(offset), math.hypot(rel[0], rel[1]),
                                math.atan2(rel[1], rel[0]), 0.15, 0.15)


def test_placement_recovers_pose_from_mutual_detection_and_rejects_one_sided_single():
    truth = np.array([1.0, -0.5, 2.5])
    a = np.array([0.0, 0.0, 0.3])
    o1 = _obs("seen_by", a, np.zeros(3), truth)
    o2 = _obs("sees", a[:2], np.array([0.02, 0.0, 0.05]), truth)
    res = place_robot([o1, o2])
    assert res.ok and np.allclose(res.pose, truth, atol=1e-9)
    # the same robot seen twice from one place without moving: its heading is free
    res = place_robot([o1, _obs("seen_by", a, np.zeros(3), truth)])
    assert not res.ok
    # two landmarks seen: determined
    res = place_robot([_obs("sees", np.array([2.0, 1.0]), np.zeros(3), truth),
                       _obs("sees", np.array([-1.0, 3.0]), np.array([0.01, 0.0, 0.1]), truth)])
    assert res.ok and np.allclose(res.pose, truth, atol=1e-9)


def test_placement_residual_jacobian_equals_numerical_derivative():
    from swarm_fg.graph.placement import _Batch, _residuals

    rng = np.random.default_rng(3)
    truth = np.array([0.7, 0.2, -1.0])
    obs = []
    for i in range(6):
        off = rng.uniform(-0.3, 0.3, 3)
        if i % 2:
            obs.append(_obs("seen_by", rng.uniform(-2, 2, 3), off, truth))
        else:
            obs.append(_obs("sees", rng.uniform(-2, 2, 2), off, truth))
    batch = _Batch(obs)
    x = truth + np.array([0.05, -0.03, 0.1])
    r0, j = _residuals(x, batch, True)
    for i in range(3):
        step = np.zeros(3)
        step[i] = 1e-7
        xp = np.array(compose_delta(x, step))  # right perturbation (first order)
        num = (_residuals(xp, batch, False)[0] - r0) / 1e-7
        assert np.allclose(j[:, i], num, atol=1e-4)


def test_placement_refines_its_starts_together_as_it_would_one_by_one():
    """The batched residuals, Jacobians and Gauss-Newton (all starting guesses in one numpy pass)
    give each start what it gets alone, including starts that stop at different iterations."""
    from swarm_fg.graph.placement import _Batch, _gauss_newton, _residuals

    rng = np.random.default_rng(8)
    truth = np.array([-0.4, 1.1, 2.5])
    obs = [_obs("seen_by" if i % 3 else "sees", rng.uniform(-2, 2, 3 if i % 3 else 2), rng.uniform(-0.3, 0.3, 3), truth)
           for i in range(7)]
    obs[2] = PlacementObservation(obs[2].kind, obs[2].known, obs[2].offset, obs[2].range_m + 1.5, obs[2].bearing_rad,
                                  obs[2].sigma_range_m, obs[2].sigma_bearing_rad)  # an outlier: Huber weights < 1
    batch = _Batch(obs)
    starts = np.array([truth + [0.3, -0.2, 0.4], truth + [0.0, 0.0, 3.0], truth, truth + [1.0, 1.0, -1.0]])
    res, jac = _residuals(starts, batch, True)
    for m, x in enumerate(starts):
        r1, j1 = _residuals(x, batch, True)
        assert np.allclose(res[m], r1, rtol=0, atol=1e-12) and np.allclose(jac[m], j1, rtol=0, atol=1e-12)
    xs, costs = _gauss_newton(starts, batch, 1.345)
    for m, x in enumerate(starts):
        x1, c1 = _gauss_newton(x[None], batch, 1.345)
        assert np.allclose(xs[m], x1[0], atol=1e-12) and costs[m] == pytest.approx(c1[0], abs=1e-12)
    assert np.allclose(xs[2], truth, atol=0.05) and costs[2] == pytest.approx(min(costs), abs=1e-9)


def test_keyframe_range_bearing_is_exact_in_the_mean_and_first_order_in_the_noise():
    """A detection taken at P = X * d, re-expressed from X: the same target point, and the
    covariance of the re-expressed (bearing, range) matches Monte Carlo of the measurement and
    offset noise."""
    from swarm_fg.graph.factors import keyframe_range_bearing

    rng = np.random.default_rng(5)
    d = np.array([0.04, -0.01, 0.12])
    d_cov = np.diag([1e-5, 4e-6, 2.5e-5])
    r, b, sr, sb = 0.62, -0.7, 0.03, 0.02
    r2, b2, cov = keyframe_range_bearing(d, d_cov, r, b, sr, sb)
    target_in_p = np.array([r * math.cos(b), r * math.sin(b)])
    q = gtsam.Pose2(*d).transformFrom(target_in_p)
    assert r2 == pytest.approx(np.hypot(*q), abs=1e-12)
    assert b2 == pytest.approx(math.atan2(q[1], q[0]), abs=1e-12)
    n = 40000
    chol = np.linalg.cholesky(d_cov)
    samples = np.empty((n, 2))
    for i in range(n):
        xi = chol @ rng.standard_normal(3)
        dp = gtsam.Pose2(*d).compose(gtsam.Pose2.Expmap(xi))
        ri, bi = r + sr * rng.standard_normal(), b + sb * rng.standard_normal()
        qi = dp.transformFrom(np.array([ri * math.cos(bi), ri * math.sin(bi)]))
        samples[i] = (math.atan2(qi[1], qi[0]), np.hypot(*qi))
    mc = np.cov(samples.T)
    assert np.allclose(cov, mc, rtol=0.05, atol=2e-6)
    assert abs(cov[0, 1]) > 1e-6  # correlated: the frame change mixes range and bearing


def test_keyframe_factor_error_is_zero_at_the_truth_and_matches_the_offset_factor():
    from swarm_fg.graph.factors import keyframe_range_bearing_factor

    x_a = gtsam.Pose2(0.3, -0.2, 0.8)
    d = np.array([0.05, 0.01, -0.2])
    target = gtsam.Pose2(0.9, 0.4, -1.0)
    p_det = x_a.compose(gtsam.Pose2(*d))
    local = p_det.transformTo(np.array([target.x(), target.y()]))
    r, b = float(np.hypot(*local)), float(math.atan2(local[1], local[0]))
    values = gtsam.Values()
    values.insert(pose_key(1, 0), x_a)
    values.insert(pose_key(2, 0), target)
    f = keyframe_range_bearing_factor(pose_key(1, 0), pose_key(2, 0), d, None, r, b, 0.1, 0.1, "huber", 1.345)
    assert f.error(values) < 1e-20
    # a perturbed target: whitened error (first order) equals the offset factor's
    values.update(pose_key(2, 0), gtsam.Pose2(0.92, 0.39, -1.0))
    from swarm_fg.graph.factors import range_bearing_factor

    g = range_bearing_factor(pose_key(1, 0), pose_key(2, 0), d, np.zeros(3), r, b, 0.1, 0.1, "none", 1.345)
    f_plain = keyframe_range_bearing_factor(pose_key(1, 0), pose_key(2, 0), d, None, r, b, 0.1, 0.1, "none", 1.345)
    assert f_plain.error(values) == pytest.approx(g.error(values), rel=0.02)


def _range_outlier_factor_error(kernel: str, k: float, whitened: float) -> float:
    """Loss of a bearing/range factor whose range residual is ``whitened`` sigmas (bearing exact)."""
    from swarm_fg.graph.factors import bearing_range_factor

    sigma_r, sigma_b = 0.1, 0.05
    ka, kb = pose_key(1, 0), pose_key(2, 0)
    f = bearing_range_factor(ka, kb, 0.0, 1.0, np.diag([sigma_b**2, sigma_r**2]), kernel, k)
    return f.error(_values([(ka, (0.0, 0.0, 0.0)), (kb, (1.0 + whitened * sigma_r, 0.0, 0.3))]))


@pytest.mark.parametrize("k", [0.8, 1.345, 2.0])
def test_huber_kernel_uses_its_own_threshold(k):
    """With Huber threshold ``k`` (whitened units) a detection's loss is quadratic up to k sigmas
    and k|e| - k^2/2 beyond it (gtsam's Huber loss); without a kernel it stays e^2/2; Cauchy
    is k^2/2 log(1 + (e/k)^2). Closed forms, so float tolerances only."""
    for e in (0.5, 5.0):
        huber = 0.5 * e * e if e <= k else k * e - 0.5 * k * k
        assert _range_outlier_factor_error("huber", k, e) == pytest.approx(huber, rel=1e-9)
        assert _range_outlier_factor_error("none", k, e) == pytest.approx(0.5 * e * e, rel=1e-9)
        cauchy = 0.5 * k * k * math.log1p((e / k) ** 2)
        assert _range_outlier_factor_error("cauchy", k, e) == pytest.approx(cauchy, rel=1e-9)
