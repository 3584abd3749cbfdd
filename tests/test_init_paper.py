"""The paper's direct estimation (SLSQP from zeros) and its objective."""

from __future__ import annotations

import numpy as np

from swarm_fg.init import direct_estimate
from swarm_fg.init.cases import observe, random_poses
from swarm_fg.init.paper import PX_PER_M, paper_objective
from swarm_fg.init.se2 import compose, inverse


def _dense(poses: np.ndarray, ids: tuple[int, ...], obs) -> tuple[np.ndarray, np.ndarray]:
    n = len(ids)
    d = np.zeros((n, n, 2))
    mask = np.zeros((n, n), bool)
    for o in obs:
        i, j = ids.index(o.observer), ids.index(o.target)
        d[i, j] = PX_PER_M * o.range_m * np.array([np.cos(o.bearing_rad), np.sin(o.bearing_rad)])
        mask[i, j] = True
    return d, mask


def test_objective_is_zero_at_the_truth_and_gauge_invariant_and_positive_elsewhere() -> None:
    rng = np.random.default_rng(1)
    ids = (1, 2, 3, 4, 5)
    poses = random_poses(rng, 5, 1.0)
    obs = observe(poses, ids, 0.9)
    d, mask = _dense(poses, ids, obs)
    px = poses.copy()
    px[:, :2] *= PX_PER_M
    assert paper_objective(px.reshape(-1), d, mask) < 1e-18
    moved = compose(np.array([40.0, -12.0, 1.1]), px)  # any rigid motion of the whole swarm
    assert paper_objective(moved.reshape(-1), d, mask) < 1e-16
    bumped = px.copy()
    bumped[2, 0] += 1.0  # 1 px
    assert paper_objective(bumped.reshape(-1), d, mask) > 0.5


def test_slsqp_from_zero_solves_a_small_all_visible_swarm() -> None:
    rng = np.random.default_rng(3)
    ids = (1, 2, 3, 4)
    poses = random_poses(rng, 4, 1.0)
    res = direct_estimate(ids, observe(poses, ids), method="paper")
    assert res.method == "paper" and res.status == "ok" and set(res.poses) == set(ids)
    ref = compose(inverse(poses[0]), poses)
    est = np.array([res.poses[i] for i in ids])
    # SLSQP's default ftol (1e-6 px^2): measured 1.7e-8..2.1e-7 m, 6.5e-8..6.9e-7 rad over rng seeds 3, 1, 2, 4, 5
    np.testing.assert_allclose(est[:, :2], ref[:, :2], rtol=0.0, atol=3e-7)
    assert np.abs(np.remainder(est[:, 2] - ref[:, 2] + np.pi, 2 * np.pi) - np.pi).max() < 1e-6
    np.testing.assert_allclose(res.poses[1], 0.0, atol=1e-12)


def test_paper_count_failure_is_reported() -> None:
    rng = np.random.default_rng(4)
    ids = (1, 2, 3, 4)
    poses = random_poses(rng, 4, 1.0)
    obs = [o for o in observe(poses, ids) if o.observer == 1 and o.target in (2, 3)]
    res = direct_estimate(ids, obs, method="paper")
    assert res.status == "under_determined" and res.unconstrained == (4,)
    assert "count fails" in res.message
