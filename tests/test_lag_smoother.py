"""The fixed-lag smoother with marginalisation as its own step (swarm_fg.solvers.lag_smoother)."""

from __future__ import annotations

import gtsam
import numpy as np
from swarm_fg.solvers import EstimatorSettings
from swarm_fg.solvers.lag_smoother import InlineLagSmoother, SplitLagSmoother, lag_smoother
from swarm_fg.solvers.live import IncrementalSmoother

from _core_synth import make_run

LAG_S = 2.5


def _params() -> gtsam.ISAM2Params:
    p = gtsam.ISAM2Params()
    p.findUnusedFactorSlots = True
    return p


def _chain_step(k: int, rng: np.random.Generator):
    """Step k of a linear problem: two Point2 tracks (keys 1000+k, 2000+k), each with a noisy
    between factor from step k-1 and a cross measurement between them (all linear, so
    marginalisation is exact and a fixed-lag estimate of the newest keys equals the full one)."""
    f, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    noise = gtsam.noiseModel.Isotropic.Sigma(2, 0.1)
    for base in (1000, 2000):
        key = base + k
        v.insert(key, rng.normal(size=2))
        if k == 0:
            f.push_back(gtsam.PriorFactorPoint2(key, np.zeros(2), noise))
        else:
            f.push_back(
                gtsam.BetweenFactorPoint2(base + k - 1, key, np.array([1.0, 0.2]) + 0.1 * rng.normal(size=2), noise)
            )
    f.push_back(gtsam.BetweenFactorPoint2(1000 + k, 2000 + k, np.array([0.0, 1.0]) + 0.1 * rng.normal(size=2), noise))
    return f, v


def test_marginalise_keeps_the_window_and_the_linear_solution() -> None:
    rng = np.random.default_rng(4)
    lag = SplitLagSmoother(LAG_S, _params())
    full = gtsam.ISAM2(_params())
    for k in range(12):
        f, v = _chain_step(k, rng)
        lag.update(f, v, {1000 + k: float(k), 2000 + k: float(k)})
        full.update(f, v)
        if k == 7:  # before any marginalisation of this step, the window holds everything since the last one
            assert lag.value_exists(1000 + 4)
        gone = lag.marginalize()
        assert gone == (2 if k >= 3 else 0)  # keys older than k - 2.5 s leave: two a step from k = 3 on
    held = [k for k in range(12) if lag.value_exists(1000 + k)]
    assert held == [9, 10, 11]
    assert all(lag.value_exists(2000 + k) for k in held) and not lag.value_exists(2000 + 8)
    assert lag.size() == 6
    est, ref = lag.calculate_estimate(), full.calculateEstimate()
    for key in (1011, 2011, 1010, 2009):
        np.testing.assert_allclose(est.atPoint2(key), ref.atPoint2(key), atol=1e-9)
    assert lag.marginalize() == 0  # nothing older than the window is left


def test_inline_marginalisation_holds_the_same_window_and_solution() -> None:
    rng_a, rng_b = np.random.default_rng(4), np.random.default_rng(4)
    split, inline = lag_smoother(LAG_S, _params(), True), lag_smoother(LAG_S, _params(), False)
    assert isinstance(split, SplitLagSmoother) and isinstance(inline, InlineLagSmoother)
    for k in range(10):
        times = {1000 + k: float(k), 2000 + k: float(k)}
        split.update(*_chain_step(k, rng_a), times)
        split.marginalize()
        inline.update(*_chain_step(k, rng_b), times)
        assert inline.marginalize() == 0
    held = [k for k in range(10) if inline.value_exists(1000 + k)]
    assert held == [k for k in range(10) if split.value_exists(1000 + k)] == [7, 8, 9]
    assert inline.size() == split.size() == 6 and inline.factor_count() > 0
    a, b = split.calculate_estimate(), inline.calculate_estimate()
    np.testing.assert_allclose(a.atPoint2(1009), b.atPoint2(1009), atol=1e-9)


def test_a_refreshed_timestamp_keeps_a_key_in_the_window() -> None:
    rng = np.random.default_rng(1)
    lag = SplitLagSmoother(LAG_S, _params())
    for k in range(8):
        f, v = _chain_step(k, rng)
        times = {1000 + k: float(k), 2000 + k: float(k)}
        if k > 0:
            times[2000] = float(k)  # track 2's first key seen again at every step, like a landmark
        lag.update(f, v, times)
        lag.marginalize()
    assert lag.value_exists(2000) and not lag.value_exists(1000) and not lag.value_exists(2001)


def test_live_fixed_lag_window_stays_bounded_and_matches_the_full_smoother() -> None:
    run, _ = make_run(n_robots=3, duration_s=40.0, seed=2, sigma_range_m=0.05, sigma_bearing_rad=0.03)
    base = dict(live_covariance=False, use_landmarks=False)
    lagged = IncrementalSmoother(run.config, EstimatorSettings(fixed_lag_s=3.0, **base))
    full = IncrementalSmoother(run.config, EstimatorSettings(**base))
    sizes = []
    for e in run.sensor_events():
        n0 = lagged.updates
        lagged.feed(e)
        full.feed(e)
        if lagged.updates > n0:
            sizes.append(lagged._smoother.size())
    assert lagged.updates > 30 and lagged.marginalize_cpu_s > 0.0
    # after the start-up (placement's variables), 3 robots x 4 keyframes (3 s lag, 1 s keyframes, the
    # update's new one): the window does not grow with the run (measured: 12 from t = 9 s on)
    assert max(sizes[10:]) <= 3 * 4 + 3
    worst = max(
        float(np.max(np.abs(a.poses[r][:2] - b.poses[r][:2])))
        for a, b in zip(lagged.results, full.results)
        for r in a.poses
    )
    assert worst < 0.02  # the live estimate of a 3 s window is the full smoother's to ~1 cm (measured 2e-3 m)


def test_the_window_floor_follows_the_newest_timestamp() -> None:
    rng = np.random.default_rng(0)
    lag = SplitLagSmoother(LAG_S, _params())
    f, v = _chain_step(0, rng)
    lag.update(f, v, {1000: 10.0, 2000: 10.0})
    f, v = _chain_step(1, rng)
    lag.update(f, v, {1001: 11.0, 2001: 11.0})
    assert lag.leaving() == []  # 10 s is inside 11 - 2.5 s
    f, v = _chain_step(2, rng)
    lag.update(f, v, {1002: 13.0, 2002: 13.0})
    assert sorted(lag.leaving()) == [1000, 2000]
    f, v = _chain_step(3, rng)
    lag.update(f, v, {1003: 12.0, 2003: 12.0})  # an older timestamp does not move the floor back
    assert sorted(lag.leaving()) == [1000, 2000]
