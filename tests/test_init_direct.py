"""Direct estimation (method "fg"): exact recovery, gauge, robust loss, inputs, Jacobians."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import least_squares

from swarm_fg.core.errors import InputError
from swarm_fg.init import DirectResult, RelObservation, direct_estimate
from swarm_fg.init.cases import observe, random_poses, random_rigid_cases
from swarm_fg.init.direct import _residuals_and_jacobian, _weights
from swarm_fg.init.se2 import compose, inverse
from swarm_fg.init.types import observation_arrays


def _relative_to(poses: np.ndarray, k: int) -> np.ndarray:
    """Poses (N, 3) expressed in the frame of pose k (the gauge convention)."""
    return compose(inverse(poses[k]), poses)


def _pose_errors(result: DirectResult, ids: tuple[int, ...], truth: np.ndarray) -> tuple[float, float]:
    """Max position (m) and heading (rad) error of the determined robots, in the result's gauge."""
    g = ids.index(result.gauge_robot)
    ref = _relative_to(truth, g)
    pos = head = 0.0
    for rid, pose in result.poses.items():
        k = ids.index(rid)
        pos = max(pos, float(np.hypot(*(pose[:2] - ref[k, :2]))))
        head = max(head, abs(math.remainder(pose[2] - ref[k, 2], 2 * math.pi)))
    return pos, head


def test_random_rigid_noise_free_cases_are_recovered_exactly() -> None:
    cases = random_rigid_cases(40, seed=11, n_min=5, n_max=50)
    hits = 0
    for case in cases:
        res = direct_estimate(case.robot_ids, case.observations)
        pos, head = _pose_errors(res, case.robot_ids, case.true_poses)
        if res.status == "ok" and len(res.poses) == len(case.robot_ids) and pos < 1e-6 and head < 1e-6:
            hits += 1
    assert hits == len(cases)


def test_gauge_is_first_robot_at_origin_and_ids_are_kept() -> None:
    rng = np.random.default_rng(3)
    ids = (7, 3, 11, 5)
    poses = random_poses(rng, 4, 1.0)
    res = direct_estimate(ids, observe(poses, ids))
    assert res.status == "ok" and res.gauge_robot == 7 and res.unconstrained == ()
    assert set(res.poses) == set(ids)
    np.testing.assert_allclose(res.poses[7], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.array([res.poses[i] for i in ids]), _relative_to(poses, 0), atol=1e-9)
    assert res.residual_rms < 1e-9 and res.runtime_s > 0


def test_self_detections_unknown_ids_and_invalid_ranges_are_dropped_and_counted() -> None:
    rng = np.random.default_rng(4)
    ids = (1, 2, 3)
    poses = random_poses(rng, 3, 1.0)
    obs = list(observe(poses, ids))
    extra = [RelObservation(2, 2, 0.05, 0.1), RelObservation(1, 99, 0.5, 0.0), RelObservation(3, 1, float("nan"), 0.0)]
    res = direct_estimate(ids, obs + extra)
    assert res.status == "ok"
    assert res.n_self_detections == 1 and res.n_observations == len(obs)
    assert "1 self-detections dropped" in res.message and "unknown ids" in res.message
    assert _pose_errors(res, ids, poses)[0] < 1e-9


def test_single_robot_and_input_errors() -> None:
    res = direct_estimate([4], [])
    assert res.status == "ok" and set(res.poses) == {4}
    np.testing.assert_allclose(res.poses[4], 0.0, atol=1e-12)
    with pytest.raises(InputError):
        direct_estimate([], [])
    with pytest.raises(InputError):
        direct_estimate([1, 1], [])
    with pytest.raises(InputError):
        direct_estimate([1, 2], [], method="magic")
    with pytest.raises(InputError):
        direct_estimate([1, 2], [], loss="tukey")
    with pytest.raises(InputError):
        direct_estimate([1, 2], [], sigma_range_m=0.0)


def test_cauchy_loss_mostly_ignores_a_blind_spot_range_that_plain_least_squares_follows() -> None:
    rng = np.random.default_rng(8)
    ids = tuple(range(1, 7))
    poses = random_poses(rng, 6, 1.2)
    obs = list(observe(poses, ids))
    k = next(i for i, o in enumerate(obs) if o.observer == 1 and o.target == 2)
    obs[k] = RelObservation(1, 2, obs[k].range_m + 2.0, obs[k].bearing_rad)  # blocked line of sight: far too long
    robust = direct_estimate(ids, obs)
    plain = direct_estimate(ids, obs, loss="linear")
    err_robust = _pose_errors(robust, ids, poses)[0]
    err_plain = _pose_errors(plain, ids, poses)[0]
    # measured over rng seeds 8, 1-4: 0.005..0.015 m (Cauchy), 22..30x less than plain least squares;
    # the redescending loss still pulls a little
    assert robust.status == "ok" and err_robust < 0.02
    assert err_plain > 15 * err_robust


def test_noisy_estimate_is_close() -> None:
    """Ten robots, 1.5 m sensing range, 2 cm / 2 degree noise: centimetres and a few degrees."""
    rng = np.random.default_rng(21)
    ids = tuple(range(1, 11))
    poses = random_poses(rng, 10, 2.0)
    obs = observe(poses, ids, 1.5, rng, sigma_range_m=0.02, sigma_bearing_rad=math.radians(2.0))
    res = direct_estimate(ids, obs, sigma_range_m=0.02, sigma_bearing_rad=math.radians(2.0))
    pos, head = _pose_errors(res, ids, poses)
    # measured over rng seeds 21, 1-4: max position 0.018..0.027 m, max heading 0.017..0.041 rad,
    # residual RMS 0.033..0.037 m
    assert res.status == "ok" and pos < 0.04 and head < 0.06
    assert 0.025 < res.residual_rms < 0.055


def _least_squares_fit(ids, obs, sigma_range_m: float, sigma_bearing_rad: float, range_weighted: bool, start: np.ndarray) -> np.ndarray:
    """Poses (N, 3), first robot fixed at 0, minimising the whitened local-frame displacement errors.

    Each error ``R(theta_n)^T (p_m - p_n) - range (cos, sin)(bearing)`` is split along the ray
    (divided by sigma_range) and across it (divided by range * sigma_bearing when
    ``range_weighted``, by sigma_bearing alone otherwise). Independent of swarm_fg.init's solver.
    """
    idx = {r: i for i, r in enumerate(ids)}
    oi = np.array([idx[o.observer] for o in obs])
    oj = np.array([idx[o.target] for o in obs])
    r = np.array([o.range_m for o in obs])
    b = np.array([o.bearing_rad for o in obs])
    w_across = 1.0 / (sigma_bearing_rad * (r if range_weighted else np.ones_like(r)))

    def residuals(x: np.ndarray) -> np.ndarray:
        p = np.vstack([np.zeros(3), x.reshape(-1, 3)])
        d = p[oj, :2] - p[oi, :2]
        c, s = np.cos(p[oi, 2]), np.sin(p[oi, 2])
        ex = c * d[:, 0] + s * d[:, 1] - r * np.cos(b)
        ey = -s * d[:, 0] + c * d[:, 1] - r * np.sin(b)
        along = np.cos(b) * ex + np.sin(b) * ey
        across = -np.sin(b) * ex + np.cos(b) * ey
        return np.concatenate([along / sigma_range_m, across * w_across])

    sol = least_squares(residuals, start[1:].ravel(), xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return np.vstack([np.zeros(3), sol.x.reshape(-1, 3)])


def test_bearing_residual_is_weighted_by_range() -> None:
    """The fit weights each bearing error by 1/(range sigma_bearing): it lands on that least-squares
    optimum, centimetres away from the optimum of range-blind bearing weights."""
    rng = np.random.default_rng(0)
    ids = (1, 2, 3, 4, 5)
    # a close group (0.2-0.3 m apart) and two robots 2-3 m away: ranges differ by 10x
    poses = np.array([[0.0, 0.0, 0.3], [0.25, 0.1, 2.0], [0.1, 0.3, -1.0], [2.5, 0.4, 1.2], [2.2, -1.5, -2.5]])
    poses[:, :2] += rng.normal(0.0, 0.05, (5, 2))
    sr, sb = 0.02, 0.05
    obs = observe(poses, ids, math.inf, rng, sigma_range_m=sr, sigma_bearing_rad=sb)
    assert min(o.range_m for o in obs) > 0.05  # no range below the code's weight floor
    res = direct_estimate(ids, obs, sigma_range_m=sr, sigma_bearing_rad=sb, loss="linear")
    got = np.array([res.poses[i] for i in ids])
    start = _relative_to(poses, 0)
    weighted = _least_squares_fit(ids, obs, sr, sb, True, start)
    blind = _least_squares_fit(ids, obs, sr, sb, False, start)
    # the two optima are 1.2..4.8 cm apart over rng seeds 0-4 (3.2 cm here); the code is within 2.4e-7 of the weighted one
    assert np.abs(weighted - blind).max() > 0.008
    np.testing.assert_allclose(got, weighted, rtol=0.0, atol=1e-5)  # the solvers' convergence, not rounding


def test_residual_jacobian_matches_numerical_derivative() -> None:
    rng = np.random.default_rng(2)
    ids = (1, 2, 3, 4)
    poses = random_poses(rng, 4, 1.0)
    obs_arr = observation_arrays(ids, observe(poses, ids, rng=rng, sigma_range_m=0.05, sigma_bearing_rad=0.1))
    weights = _weights(obs_arr, 0.1, 0.1)
    use = np.ones(len(obs_arr), bool)
    x = poses + rng.normal(0, 0.1, poses.shape)
    res, jac = _residuals_and_jacobian(x, obs_arr, weights, use)
    num = np.zeros((res.size, x.size))
    h = 1e-6
    for c in range(x.size):
        xp, xm = x.copy().reshape(-1), x.copy().reshape(-1)
        xp[c] += h
        xm[c] -= h
        rp = _residuals_and_jacobian(xp.reshape(-1, 3), obs_arr, weights, use, jac=False)[0]
        rm = _residuals_and_jacobian(xm.reshape(-1, 3), obs_arr, weights, use, jac=False)[0]
        num[:, c] = (rp - rm) / (2 * h)
    np.testing.assert_allclose(jac.toarray(), num, atol=1e-6)
