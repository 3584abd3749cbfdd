"""window_marginals (fixed-lag live covariances by partial elimination) against gtsam's own
marginals: poses and points, robust factors, a linear marginal prior; bad input."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from swarm_fg.solvers import live as live_module
from swarm_fg.solvers import EstimatorSettings
from swarm_fg.solvers.live import IncrementalSmoother
from swarm_fg.solvers.marginals import window_marginals

from _core_synth import make_run


def _small_graph() -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """A chain of 4 poses with a prior, range/bearing to a point, one Huber factor."""
    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    g.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(0, 0, 0), gtsam.noiseModel.Diagonal.Sigmas([0.1, 0.1, 0.05])))
    for i in range(3):
        g.add(gtsam.BetweenFactorPose2(i, i + 1, gtsam.Pose2(1.0, 0.1, 0.2),
                                       gtsam.noiseModel.Diagonal.Sigmas([0.05, 0.02, 0.03])))
    huber = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(1.345),
                                           gtsam.noiseModel.Diagonal.Sigmas([0.02, 0.1]))
    for i in range(4):
        g.add(gtsam.BearingRangeFactor2D(i, 10, gtsam.Rot2(0.3 * i), 2.0 + 0.1 * i, huber))
    for i in range(4):
        v.insert(i, gtsam.Pose2(1.0 * i, 0.1 * i, 0.2 * i))
    v.insert(10, gtsam.Point2(2.0, 1.0))
    return g, v


def test_equals_gtsam_marginals_for_poses_and_points() -> None:
    g, v = _small_graph()
    reference = gtsam.Marginals(g, v)
    for keys in ([3], [3, 1], [10, 2], [0, 1, 2, 3, 10]):
        got = window_marginals(g, v, keys)
        assert [c.shape for c in got] == [(2, 2) if k == 10 else (3, 3) for k in keys]
        for k, c in zip(keys, got):
            np.testing.assert_allclose(c, reference.marginalCovariance(k), rtol=1e-9, atol=1e-14)
            np.testing.assert_array_equal(c, c.T)


def test_with_a_linear_marginal_prior_and_empty_slots() -> None:
    """What a fixed-lag window holds: a LinearContainerFactor left by marginalisation, and the
    empty slots that removed factors leave."""
    g, v = _small_graph()
    isam = gtsam.ISAM2()
    isam.update(g, v)
    keys = gtsam.KeyList()
    keys.push_back(0)
    isam.marginalizeLeaves(keys)
    factors, point = isam.getFactorsUnsafe(), isam.getLinearizationPoint()
    assert any(factors.at(i) is None for i in range(factors.size()))
    got = window_marginals(factors, point, [3, 10])
    np.testing.assert_allclose(got[0], isam.marginalCovariance(3), rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(got[1], isam.marginalCovariance(10), rtol=1e-9, atol=1e-14)


def test_bad_input() -> None:
    g, v = _small_graph()
    assert window_marginals(g, v, []) == []
    with pytest.raises(ValueError, match="distinct"):
        window_marginals(g, v, [1, 1])
    # a pose nothing constrains: its information is zero
    v.insert(20, gtsam.Pose2())
    g.add(gtsam.BetweenFactorPose2(20, 21, gtsam.Pose2(), gtsam.noiseModel.Isotropic.Sigma(3, 0.1)))
    v.insert(21, gtsam.Pose2())
    with pytest.raises(RuntimeError, match="positive definite|singular"):
        window_marginals(g, v, [20])


def test_fixed_lag_live_covariances_come_from_it(monkeypatch) -> None:
    run, _ = make_run(n_robots=4, duration_s=12.0, seed=1)
    calls = []

    def spy(factors, point, keys):
        calls.append(len(keys))
        return window_marginals(factors, point, keys)

    monkeypatch.setattr(live_module, "window_marginals", spy)
    sm = IncrementalSmoother(run.config, EstimatorSettings(fixed_lag_s=4.0, use_landmarks=False))
    for e in sorted(list(run.odometry) + list(run.scans), key=lambda e: e.t):
        sm.feed(e)
    assert calls and max(calls) == 4
    last = sm.results[-1]
    assert len(last.covs) == 4
    for cov in last.covs.values():
        assert np.all(np.isfinite(cov)) and np.all(np.linalg.eigvalsh(cov) > 0)
