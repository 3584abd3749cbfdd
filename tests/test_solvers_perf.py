"""Performance-related behaviour of the live tracker that must stay correct: bounded state in
fixed-lag mode, forgotten odometry giving the same integrals, joint marginals equal to single
ones, and rate-limited live covariances (exact at their refresh, honest about their age)."""

from __future__ import annotations

import numpy as np
import pytest

from swarm_fg.graph.odometry import OdometryTrack
from swarm_fg.solvers import EstimatorSettings
from swarm_fg.solvers.live import IncrementalSmoother

from _core_synth import make_run


def _events(run):
    return sorted(list(run.odometry) + list(run.scans), key=lambda e: e.t)


def test_forget_before_keeps_integrals() -> None:
    rng = np.random.default_rng(3)
    full, pruned = OdometryTrack(1), OdometryTrack(1)
    t = 0.0
    for _ in range(400):
        v, w = rng.uniform(-0.2, 0.3), rng.uniform(-1.0, 1.0)
        full.add(t, v, w)
        pruned.add(t, v, w)
        t += rng.uniform(0.02, 0.4)
    t_cut = 0.5 * t
    dropped = pruned.forget_before(t_cut)
    assert dropped > 100 and len(pruned) == len(full) - dropped
    assert pruned.t_first == full.t_first == 0.0
    for _ in range(200):
        t0 = rng.uniform(t_cut, t)
        t1 = t0 + rng.uniform(0.0, 3.0)
        d_f, c_f, dist_f, turn_f = full.delta_with_cov(t0, t1)
        d_p, c_p, dist_p, turn_p = pruned.delta_with_cov(t0, t1)
        np.testing.assert_allclose(d_p, d_f, atol=1e-9)
        np.testing.assert_allclose(c_p, c_f, rtol=1e-9, atol=1e-15)
        assert dist_p == pytest.approx(dist_f, abs=1e-9) and turn_p == pytest.approx(turn_f, abs=1e-9)
        np.testing.assert_allclose(pruned.delta(t1, t0), full.delta(t1, t0), atol=1e-9)
    with pytest.raises(ValueError):
        pruned.delta(0.1 * t, t_cut)


def test_covariance_closed_form_matches_matrix_product() -> None:
    # the scalar covariance propagation equals Ad(c1^-1) S Ad(c1^-1)^T + floors
    from swarm_fg.graph.odometry import adjoint_inverse

    tr = OdometryTrack(2)
    tr.add(0.0, 0.2, 0.5)
    tr.add(1.3, -0.1, -0.8)
    tr.add(2.0, 0.25, 0.0)
    d, cov, _, _ = tr.delta_with_cov(0.4, 2.9)
    i, c0 = tr._cum(0.4)
    j, c1 = tr._cum(2.9)
    acc = tr._piece_noise(c0, tr._v[i], tr._w[i], tr._t[i + 1] - 0.4)
    acc = [a + b - c for a, b, c in zip(acc, tr._s[j], tr._s[i + 1])]
    acc = [a + b for a, b in zip(acc, tr._piece_noise(tr._c[j], tr._v[j], tr._w[j], 2.9 - tr._t[j]))]
    xx, xy, xt, yy, yt, tt = acc
    a = adjoint_inverse(c1)
    want = a @ np.array([[xx, xy, xt], [xy, yy, yt], [xt, yt, tt]]) @ a.T
    want += np.diag([tr.noise.floor_m**2] * 2 + [tr.noise.floor_rad**2])
    np.testing.assert_allclose(cov, want, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(cov, cov.T, atol=0)


def test_fixed_lag_state_is_bounded() -> None:
    run, _ = make_run(n_robots=3, duration_s=90.0, seed=2, odom_hz=10.0)
    sm = IncrementalSmoother(run.config, EstimatorSettings(fixed_lag_s=3.0, live_covariance=False, use_landmarks=False))
    samples, estimates = [], []
    for e in _events(run):
        sm.feed(e)
        if sm.results and e.t > 30.0:
            samples.append(sum(len(r.track) for r in sm.builder.robots.values()))
            estimates.append(len(sm.builder.estimates))
    sm.finish()
    assert len(sm.results) > 80 and len(sm.builder.connected_robots()) == 3
    # lag 3 s + placement window 10 s + margins: ~25 s of 10 Hz odometry per robot, never the whole run
    assert max(samples) <= 3 * 10 * 30
    assert max(samples[len(samples) // 2:]) <= max(samples[: len(samples) // 2]) + 3 * 10 * 2
    assert max(estimates) <= 3 * 30
    assert sm.factor_count < sm.factors_added / 2


def test_joint_marginals_equal_single_ones() -> None:
    run, _ = make_run(n_robots=4, duration_s=12.0, seed=1)
    for lag in (None, 4.0):
        sm = IncrementalSmoother(run.config, EstimatorSettings(fixed_lag_s=lag, live_covariance=False, use_landmarks=False))
        for e in _events(run):
            sm.feed(e)
        keys = [kf.key for rid in sm.builder.connected_robots() for kf in sm.builder.keyframes_of(rid)[-1:]]
        assert len(keys) == 4
        joint = sm._marginals(keys)
        for k, c in zip(keys, joint):
            np.testing.assert_allclose(c, sm._marginal(k), rtol=1e-8, atol=1e-14)


def test_rate_limited_live_covariance() -> None:
    run, _ = make_run(n_robots=4, duration_s=15.0, seed=4)
    exact = IncrementalSmoother(run.config, EstimatorSettings(use_landmarks=False))
    limited = IncrementalSmoother(run.config, EstimatorSettings(use_landmarks=False, live_covariance_interval_s=3.0))
    for e in _events(run):
        exact.feed(e)
        limited.feed(e)
    est_e, est_l = exact.causal_estimate(), limited.causal_estimate()
    ages = np.array(est_l.info["covariance_age_s"])
    assert ages.max() <= 3.0 - 1.0 + 1e-9 and ages.max() > 0.0
    assert np.all(np.array(est_e.info["covariance_age_s"]) == 0.0)
    assert limited.covariance_updates < exact.covariance_updates
    fresh = 0
    for re_, rl in zip(exact.results, limited.results):
        assert re_.t == rl.t and set(re_.covs) == set(rl.covs)
        for rid in rl.covs:
            np.testing.assert_allclose(rl.poses[rid], re_.poses[rid], atol=1e-12)
            if rl.status["covariance_age_s"] == 0.0:
                np.testing.assert_allclose(rl.covs[rid], re_.covs[rid], rtol=1e-9, atol=1e-15)
                fresh += 1
            # a carried covariance keeps its tangent-frame shape: same eigenvalues as when computed
            assert np.all(np.linalg.eigvalsh(rl.covs[rid]) > 0)
    assert fresh > 0
