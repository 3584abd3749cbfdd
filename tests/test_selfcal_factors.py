"""Self-calibration factors: analytic Jacobians vs numerical ones, the scaled-odometry model vs
exact integration, and scale recovery on small noise-free moving runs."""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest

from swarm_fg.core.events import Odometry
from swarm_fg.graph.odometry import OdometryTrack
from swarm_fg.graph.selfcal import (
    integrate_scaled,
    odometry_scale_jacobian,
    odometry_scale_key,
    range_scale_key,
    scaled_between_error,
    scaled_between_factor,
    scaled_range_bearing_error,
    scaled_range_bearing_factor,
)
from swarm_fg.solvers import EstimatorSettings, estimate_batch


from _jacobians import _numerical, _right  # noqa: E402,F401


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_scaled_range_bearing_jacobians(seed: int) -> None:
    rng = np.random.default_rng(seed)
    xa = np.array([*rng.uniform(-1, 1, 2), rng.uniform(-3, 3)])
    xb = np.array([*rng.uniform(-1, 1, 2), rng.uniform(-3, 3)])
    s, r, b = 1.0 + rng.uniform(-0.1, 0.1), rng.uniform(0.2, 1.0), rng.uniform(-3, 3)
    _, ha, hb, hs = scaled_range_bearing_error(xa, xb, s, r, b, True)
    assert np.allclose(ha, _numerical(lambda x: scaled_range_bearing_error(x, xb, s, r, b)[0], xa, True), atol=1e-7)
    assert np.allclose(hb, _numerical(lambda x: scaled_range_bearing_error(xa, x, s, r, b)[0], xb, True), atol=1e-7)
    assert np.allclose(hs, _numerical(lambda x: scaled_range_bearing_error(xa, xb, x[0], r, b)[0], np.array([s]), False), atol=1e-7)
    # the error is scale * true range - measured range
    e, *_ = scaled_range_bearing_error(xa, xb, s, r, b)
    assert e[0] == pytest.approx(s * np.hypot(*(xb[:2] - xa[:2])) - r)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_scaled_between_jacobians(seed: int) -> None:
    rng = np.random.default_rng(seed)
    x0 = np.array([*rng.uniform(-1, 1, 2), rng.uniform(-3, 3)])
    x1 = np.array([*rng.uniform(-1, 1, 2), rng.uniform(-3, 3)])
    d0 = rng.normal(0, 0.1, 3)
    jac = rng.normal(0, 0.05, (3, 2))
    sv = 1.0 + rng.uniform(-0.1, 0.1, 2)
    _, h0, h1, hs = scaled_between_error(x0, x1, sv, d0, jac, True)
    assert np.allclose(h0, _numerical(lambda x: scaled_between_error(x, x1, sv, d0, jac)[0], x0, True), atol=1e-7)
    assert np.allclose(h1, _numerical(lambda x: scaled_between_error(x0, x, sv, d0, jac)[0], x1, True), atol=1e-7)
    assert np.allclose(hs, _numerical(lambda x: scaled_between_error(x0, x1, x, d0, jac)[0], sv, False), atol=1e-7)


def test_scaled_between_matches_builtin_at_unit_scale() -> None:
    rng = np.random.default_rng(3)
    x0, x1, d0 = rng.normal(size=3), rng.normal(size=3), rng.normal(0, 0.1, 3)
    cov = np.diag([1e-4, 2e-4, 3e-4])
    k0, k1, ks = gtsam.symbol("x", 0), gtsam.symbol("x", 1), odometry_scale_key(0)
    v = gtsam.Values()
    v.insert(k0, gtsam.Pose2(*x0))
    v.insert(k1, gtsam.Pose2(*x1))
    v.insert(ks, np.ones(2))
    ours = scaled_between_factor(k0, k1, ks, d0, rng.normal(size=(3, 2)), cov)
    ref = gtsam.BetweenFactorPose2(k0, k1, gtsam.Pose2(*d0), gtsam.noiseModel.Gaussian.Covariance(cov))
    assert ours.error(v) == pytest.approx(ref.error(v), rel=1e-9)


def test_scaled_range_factor_matches_builtin_at_unit_scale() -> None:
    ka, kb, ks = gtsam.symbol("x", 0), gtsam.symbol("x", 1), range_scale_key(0)
    v = gtsam.Values()
    v.insert(ka, gtsam.Pose2(0.1, 0.2, 0.3))
    v.insert(kb, gtsam.Pose2(0.7, -0.1, 1.0))
    v.insert(ks, np.ones(1))
    ours = scaled_range_bearing_factor(ka, kb, ks, 0.5, -0.3, 0.15, 0.15, "none", 1.0)
    ref = gtsam.BearingRangeFactorPose2(ka, kb, gtsam.Rot2(-0.3), 0.5, gtsam.noiseModel.Diagonal.Sigmas(np.array([0.15, 0.15])))
    assert ours.error(v) == pytest.approx(ref.error(v), rel=1e-9)


def test_odometry_scale_linear_model_close_to_exact() -> None:
    rng = np.random.default_rng(4)
    tr = OdometryTrack(1)
    for i in range(40):
        tr.add(i / 30.0, 0.03 + 0.01 * rng.standard_normal(), 0.35 * rng.standard_normal())
    d0, jac = odometry_scale_jacobian(tr, 0.05, 1.2)
    assert np.allclose(d0, tr.delta(0.05, 1.2), atol=1e-12)
    exact = integrate_scaled(tr, 0.05, 1.2, 1.05, 0.95)
    assert np.allclose(exact, d0 + jac @ np.array([0.05, -0.05]), atol=1e-5)
    # forward scale alone is exactly linear
    assert np.allclose(integrate_scaled(tr, 0.05, 1.2, 1.1, 1.0), d0 + jac @ np.array([0.1, 0.0]), atol=1e-12)


def _moving_run(range_scale_error: float = 0.0, robots: int = 3, duration_s: float = 30.0):
    from swarm_fg.sim import SimSettings, simulate
    from swarm_fg.core.run import RunLog

    sim = simulate(SimSettings("waypoints", robots, duration_s, seed=5, noise=False, range_scale_error=range_scale_error))
    return sim, RunLog.from_events(sim.config, sim.events)


def test_range_scale_recovered_noise_free() -> None:
    sim, run = _moving_run(range_scale_error=0.05)
    # exact odometry: trust it (metric scale comes from it)
    est = estimate_batch(run, EstimatorSettings(self_calibrate_range=True, odom_sigma_per_sqrt_m=1e-3,
                                                odom_sigma_rad_per_sqrt_rad=1e-3, odom_sigma_rad_per_sqrt_m=1e-3,
                                                sigma_range_m=0.01, sigma_bearing_rad=0.01))
    truth = dict(zip(sim.config.robot_ids, sim.truth["hardware"].range_scale))
    got = est.info["range_scale"]
    assert set(got) == set(truth)
    for rid, (value, sigma) in got.items():
        # measured on this noise-free run: scale errors up to 2.8e-4, sigmas 0.0063-0.0069
        assert value == pytest.approx(truth[rid], abs=4.2e-4)
        assert 0.0063 / 1.5 < sigma < 0.0069 * 1.5


def test_odometry_scale_recovered_noise_free() -> None:
    sim, run = _moving_run()
    scale = {rid: (1.06 - 0.03 * i, 0.96 + 0.03 * i) for i, rid in enumerate(sim.config.robot_ids)}
    # the odometry reports speeds too small by these factors: the estimator must find them
    run.odometry = [dataclasses.replace(o, v_mps=o.v_mps / scale[o.robot][0], omega_radps=o.omega_radps / scale[o.robot][1],
                                        v_left_mps=None, v_right_mps=None) for o in run.odometry]
    # exact data apart from the injected scale: tight noise models, so the scale takes the slack
    est = estimate_batch(run, EstimatorSettings(self_calibrate_odometry=True, odom_sigma_per_sqrt_m=1e-3,
                                                odom_sigma_rad_per_sqrt_rad=1e-3, odom_sigma_rad_per_sqrt_m=1e-3,
                                                sigma_range_m=0.01, sigma_bearing_rad=0.01))
    for rid, row in est.info["odometry_scale"].items():
        # measured: errors up to 4.2e-3 (the bound is 1.2x that)
        assert row[0] == pytest.approx(scale[rid][0], abs=5e-3)
        assert row[2] == pytest.approx(scale[rid][1], abs=5e-3)


def test_default_settings_add_no_scale_variables() -> None:
    _, run = _moving_run(duration_s=10.0)
    est = estimate_batch(run, EstimatorSettings(batch_covariance=False))
    assert "range_scale" not in est.info and "odometry_scale" not in est.info

