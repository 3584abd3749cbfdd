"""Range self-calibration: the scaled range/bearing factor (linear and log residuals, offsets,
receiver x beacon product, saturated readings), closed-form scale estimates, and the
``accordion`` scenario that makes the common range scale observable."""

from __future__ import annotations

import math
from types import SimpleNamespace

import gtsam
import numpy as np
import pytest

from swarm_fg.core.events import Detection
from swarm_fg.graph.factors import offset_range_bearing_error
from swarm_fg.graph.selfcal import (
    LOG_RANGE_REFERENCE_M,
    beacon_scale_key,
    is_saturated,
    range_detection_factor,
    range_scale_key,
    read_scales,
    scaled_range_bearing_error,
    scaled_range_bearing_factor,
)
from swarm_fg.solvers import EstimatorSettings


from _jacobians import _numerical, _right  # noqa: E402,F401


def _draw(rng: np.random.Generator):
    xa = np.array([*rng.uniform(-1, 1, 2), rng.uniform(-3, 3)])
    xb = np.array([*rng.uniform(-1, 1, 2), rng.uniform(-3, 3)])
    return xa, xb, 1.0 + rng.uniform(-0.1, 0.1), rng.uniform(0.2, 1.0), rng.uniform(-3, 3)


@pytest.mark.parametrize("log_range", [False, True])
@pytest.mark.parametrize("landmark", [False, True])
@pytest.mark.parametrize("offsets", [False, True])
@pytest.mark.parametrize("seed", [0, 1])
def test_scaled_error_jacobians(seed: int, offsets: bool, landmark: bool, log_range: bool) -> None:
    rng = np.random.default_rng(seed)
    xa, xb, s, r, b = _draw(rng)
    if landmark:
        xb = xb[:2]
    kw = dict(log_range=log_range)
    if offsets:
        kw.update(d_a=rng.normal(0, 0.1, 3), d_b=rng.normal(0, 0.1, 2))
    err, ha, hb, hs = scaled_range_bearing_error(xa, xb, s, r, b, True, **kw)
    assert np.allclose(ha, _numerical(lambda x: scaled_range_bearing_error(x, xb, s, r, b, **kw)[0], xa, True), atol=1e-7)
    assert np.allclose(hb, _numerical(lambda x: scaled_range_bearing_error(xa, x, s, r, b, **kw)[0], xb, not landmark), atol=1e-7)
    assert np.allclose(hs, _numerical(lambda x: scaled_range_bearing_error(xa, xb, x[0], r, b, **kw)[0], np.array([s]), False), atol=1e-7)
    # the range part against the unscaled offset error (the observer/target at the detection time)
    zero3, zero2 = np.zeros(3), np.zeros(2)
    e0, _, _ = offset_range_bearing_error(xa, xb, kw.get("d_a", zero3), kw.get("d_b", zero2), r, b)
    dist = e0[0] + r
    assert err[0] == pytest.approx(math.log(s * dist / r) if log_range else s * dist - r, abs=1e-12)
    assert err[1] == pytest.approx(e0[1], abs=1e-12)


def _values(xa, xb, c, g=None) -> gtsam.Values:
    v = gtsam.Values()
    v.insert(gtsam.symbol("x", 0), gtsam.Pose2(*xa))
    v.insert(gtsam.symbol("x", 1), gtsam.Pose2(*xb))
    v.insert(range_scale_key(0), np.array([c]))
    if g is not None:
        v.insert(beacon_scale_key(1), np.array([g]))
    return v


@pytest.mark.parametrize("log_range", [False, True])
def test_receiver_beacon_factor_linearization(log_range: bool) -> None:
    """The 4-key factor's whitened Jacobian blocks equal numerical derivatives of its error."""
    rng = np.random.default_rng(7)
    xa, xb, c, r, b = _draw(rng)
    g = 1.03
    ka, kb, kc, kg = gtsam.symbol("x", 0), gtsam.symbol("x", 1), range_scale_key(0), beacon_scale_key(1)
    sr, sb = 0.1, 0.05
    f = scaled_range_bearing_factor(ka, kb, kc, r, b, sr, sb, "none", 1.0, beacon_key=kg, log_range=log_range)
    assert list(f.keys()) == [ka, kb, kc, kg]
    w = np.diag([1.0 / (sr / LOG_RANGE_REFERENCE_M if log_range else sr), 1.0 / sb])
    lin = f.linearize(_values(xa, xb, c, g))
    blocks = np.hsplit(lin.jacobian()[0], [3, 6, 7])
    err = lambda xa_, xb_, c_, g_: scaled_range_bearing_error(xa_, xb_, c_ * g_, r, b, log_range=log_range)[0]
    assert np.allclose(blocks[0], w @ _numerical(lambda x: err(x, xb, c, g), xa, True), atol=1e-6)
    assert np.allclose(blocks[1], w @ _numerical(lambda x: err(xa, x, c, g), xb, True), atol=1e-6)
    assert np.allclose(blocks[2], w @ _numerical(lambda x: err(xa, xb, x[0], g), np.array([c]), False), atol=1e-6)
    assert np.allclose(blocks[3], w @ _numerical(lambda x: err(xa, xb, c, x[0]), np.array([g]), False), atol=1e-6)
    # the product c * g is what the ranges see: swapping the factors changes nothing
    f3 = scaled_range_bearing_factor(ka, kb, kc, r, b, sr, sb, "none", 1.0, beacon_key=kg, log_range=log_range)
    assert f3.error(_values(xa, xb, c, g)) == pytest.approx(f3.error(_values(xa, xb, g, c)), rel=1e-12)


def test_saturated_reading_is_bearing_only() -> None:
    assert is_saturated(2.9, 2.8) and not is_saturated(2.7, 2.8)
    assert not is_saturated(None, 2.8) and not is_saturated(3.0, None)
    ka, kb, kc = gtsam.symbol("x", 0), gtsam.symbol("x", 1), range_scale_key(0)
    xa, xb = np.array([0.0, 0.0, 0.2]), np.array([0.3, 0.1, -1.0])
    f = scaled_range_bearing_factor(ka, kb, kc, 0.9, 0.1, 0.15, 0.05, "none", 1.0, magnitude=2.9, saturation_magnitude=2.8)
    assert isinstance(f, gtsam.BearingFactorPose2) and list(f.keys()) == [ka, kb]
    bearing = math.atan2(0.1, 0.3) - 0.2
    assert f.error(_values(xa, xb, 1.0)) == pytest.approx(0.5 * ((bearing - 0.1) / 0.05) ** 2, rel=1e-9)
    # unsaturated (or magnitude unknown): the scaled factor with the scale key
    for mag in (2.7, None):
        g = scaled_range_bearing_factor(ka, kb, kc, 0.9, 0.1, 0.15, 0.05, "none", 1.0, magnitude=mag, saturation_magnitude=2.8)
        assert isinstance(g, gtsam.CustomFactor) and list(g.keys()) == [ka, kb, kc]


def _scale_optimum(ranges: np.ndarray, dist: float, log_range: bool) -> float:
    """LM optimum of one range scale from ``ranges`` of a pair held at ``dist`` (tight priors)."""
    ka, kb, kc = gtsam.symbol("x", 0), gtsam.symbol("x", 1), range_scale_key(0)
    graph = gtsam.NonlinearFactorGraph()
    tight = gtsam.noiseModel.Diagonal.Sigmas(np.full(3, 1e-9))
    graph.push_back(gtsam.PriorFactorPose2(ka, gtsam.Pose2(0.0, 0.0, 0.0), tight))
    graph.push_back(gtsam.PriorFactorPose2(kb, gtsam.Pose2(dist, 0.0, 0.0), tight))
    for r in ranges:
        graph.push_back(scaled_range_bearing_factor(ka, kb, kc, float(r), 0.0, 0.1, 0.05, "none", 1.0, log_range=log_range))
    v = _values(np.zeros(3), np.array([dist, 0.0, 0.0]), 1.0)
    return float(gtsam.LevenbergMarquardtOptimizer(graph, v).optimize().atVector(kc)[0])


def test_scale_optimum_closed_forms_under_lognormal_noise() -> None:
    """Log residuals: the scale is the geometric mean ratio (unbiased for log-normal noise);
    linear residuals: the arithmetic mean ratio, biased by exp(sigma^2 / 2)."""
    rng = np.random.default_rng(11)
    s, dist, sigma = 1.04, 0.7, 0.113
    noise = rng.normal(0.0, sigma, 400)
    ranges = s * dist * np.exp(noise)
    assert _scale_optimum(ranges, dist, True) == pytest.approx(s * math.exp(noise.mean()), rel=1e-7)
    assert _scale_optimum(ranges, dist, False) == pytest.approx(ranges.mean() / dist, rel=1e-7)
    assert ranges.mean() / dist / (s * math.exp(noise.mean())) == pytest.approx(math.exp(sigma**2 / 2), abs=2e-3)


class _Inc:
    def __init__(self) -> None:
        self.values = gtsam.Values()
        self.factors = gtsam.NonlinearFactorGraph()
        self.key_times: dict[int, float] = {}


@pytest.mark.parametrize("model", ["receiver", "receiver_beacon"])
def test_range_detection_factor_variables(model: str) -> None:
    s = EstimatorSettings(self_calibrate_range=True, range_scale_model=model, robust="none", saturation_magnitude=2.8)
    inc, keys = _Inc(), set()
    det = Detection(t=1.0, range_m=0.6, bearing_rad=0.2, target=3, magnitude=1.0)
    ka, kb = gtsam.symbol("x", 0), gtsam.symbol("x", 1)
    f1 = range_detection_factor(s.selfcal, s.noise, keys, None, inc, 1.0, 2, 3, ka, kb, det, 0.15, 0.15)
    f2 = range_detection_factor(s.selfcal, s.noise, keys, None, inc, 2.0, 2, 3, ka, kb, det, 0.15, 0.15)
    expected = [range_scale_key(2)] + ([beacon_scale_key(3)] if model == "receiver_beacon" else [])
    assert list(f1.keys()) == [ka, kb, *expected] and list(f2.keys()) == list(f1.keys())
    assert sorted(keys) == sorted(expected)
    assert inc.factors.size() == len(expected)  # one prior per variable, however many detections
    assert all(inc.key_times[k] == 2.0 for k in expected)
    # a landmark's "beacon" has no factor
    lm = range_detection_factor(s.selfcal, s.noise, keys, None, inc, 3.0, 2, None, ka, gtsam.symbol("l", 1), det, 0.15, 0.15)
    assert list(lm.keys())[2:] == [range_scale_key(2)]
    # a saturated reading: bearing only
    sat = Detection(t=1.0, range_m=0.4, bearing_rad=0.2, target=3, magnitude=2.9)
    assert isinstance(range_detection_factor(s.selfcal, s.noise, keys, None, inc, 4.0, 2, 3, ka, kb, sat, 0.15, 0.15), gtsam.BearingFactorPose2)


def test_read_scales_reports_beacons_only_when_estimated() -> None:
    vals = {range_scale_key(2): np.array([1.02])}
    args = (lambda k: k in vals, lambda k: vals[k], lambda k: np.array([[1e-4]]))
    assert "beacon_scale" not in read_scales([2, 3], *args)
    vals[beacon_scale_key(3)] = np.array([0.98])
    out = read_scales([2, 3], *args)
    assert out["beacon_scale"] == {3: (0.98, pytest.approx(0.01))}
    assert out["range_scale"] == {2: (1.02, pytest.approx(0.01))}


def _sim(scenario: str, noise: bool, duration_s: float = 40.0, robots: int = 3):
    from swarm_fg.sim import SimSettings, simulate

    return simulate(SimSettings(scenario, robots, duration_s, seed=3, noise=noise, range_scale_error=0.05))


def _true_distances(sim) -> np.ndarray:
    from swarm_fg.core.events import GroundTruth

    gt = [e for e in sim.events if isinstance(e, GroundTruth)]
    ids = sim.config.robot_ids
    by_t: dict[float, dict[int, GroundTruth]] = {}
    for g in gt:
        by_t.setdefault(round(g.t, 6), {})[g.robot] = g
    out = []
    for row in by_t.values():
        if all(r in row for r in ids[:2]):
            a, b = row[ids[0]], row[ids[1]]
            out.append(math.hypot(a.x_m - b.x_m, a.y_m - b.y_m))
    return np.array(out)


def test_accordion_changes_neighbour_distances_line_does_not() -> None:
    acc = _true_distances(_sim("accordion", noise=False))
    line = _true_distances(_sim("line", noise=False))
    # neighbours 0.5 m apart, opening by one leg each way: 10 s x 2 x 3.16 cm/s = 0.63 m
    assert acc.min() == pytest.approx(0.5, abs=0.01)
    assert acc.max() == pytest.approx(math.hypot(0.5, 0.63), abs=0.02)
    assert np.ptp(line) < 1e-9


def test_accordion_range_scales_recovered_noise_free() -> None:
    from swarm_fg.core.run import RunLog
    from swarm_fg.solvers import estimate_batch

    sim = _sim("accordion", noise=False, duration_s=30.0)
    est = estimate_batch(RunLog.from_events(sim.config, sim.events), EstimatorSettings(
        self_calibrate_range=True, range_scale_log=True, odom_sigma_per_sqrt_m=1e-3, odom_sigma_rad_per_sqrt_rad=1e-3,
        odom_sigma_rad_per_sqrt_m=1e-3, sigma_range_m=0.01, sigma_bearing_rad=0.01))
    truth = dict(zip(sim.config.robot_ids, sim.truth["hardware"].range_scale))
    got = est.info["range_scale"]
    assert set(got) == set(truth)
    for rid, (value, sigma) in got.items():
        # measured on this noise-free run (the sigmas learned from it at their floors): scale
        # errors up to 1.5e-4, sigmas 0.0038-0.0039
        assert value == pytest.approx(truth[rid], abs=2.3e-4)
        assert 0.0038 / 1.5 < sigma < 0.0039 * 1.5


def test_updated_calibration_writes_pair_laws_for_beacons() -> None:
    from swarm_fg.core.events import RobotInfo, RunConfig
    from swarm_fg.graph.selfcal import updated_calibration

    cfg = RunConfig(robots=(RobotInfo(2, range_a=0.1, range_b=-1.9), RobotInfo(3, range_a=0.12, range_b=-1.95)))
    cal = updated_calibration(cfg, {"range_scale": {2: (1.05, 0.01), 3: (0.98, 0.01)}, "beacon_scale": {3: (1.02, 0.02)}})
    assert set(cal.pairs) == {(2, 3)}  # a receiver never sees its own beacon as a target
    law = cal.pairs[(2, 3)]
    assert law["range_scale_estimated"] == pytest.approx(1.05 * 1.02)
    # the magnitude the pair law maps to distance d reads s * g * d through the old law
    d, a, b = 0.7, 0.1, -1.9
    m = law["range_a"] * d ** law["range_b"]
    assert (m / a) ** (1 / b) == pytest.approx(1.05 * 1.02 * d, rel=1e-12)
    assert updated_calibration(cfg, {"range_scale": {2: (1.05, 0.01)}}).pairs == {}


def test_live_tracker_runs_with_beacon_factors_and_outlier_flags() -> None:
    """The live tracker's outlier flags read every key a detection factor touches: a beacon
    factor ('b') is a vector, not a pose (it raised in gtsam before)."""
    from swarm_fg.core.run import RunLog
    from swarm_fg.sim import SimSettings, simulate
    from swarm_fg.solvers import estimate_live

    sim = simulate(SimSettings("flock", 4, 15.0, seed=1))
    run = RunLog.from_events(sim.config, sim.events)
    s = EstimatorSettings().with_overrides(self_calibrate_range=True, range_scale_model="receiver_beacon")
    est = estimate_live(run, s)
    assert len(est.trajectories) == 4
