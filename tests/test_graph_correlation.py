"""The per-pair variance factor for measurement errors correlated in time (swarm_fg.graph.correlation)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm_fg.core.errors import ConfigError
from swarm_fg.graph.correlation import PairCorrelation, variance_factor
from swarm_fg.solvers import EstimatorSettings


def test_variance_factor_known_answers():
    # q = exp(-0.25 / 4.5) = 0.94596...; f = (1 + q) / (1 - q) for share 1
    q = math.exp(-0.25 / 4.5)
    assert variance_factor(0.25, 4.5) == pytest.approx((1 + q) / (1 - q), rel=1e-12)
    assert variance_factor(0.25, 4.5) == pytest.approx(36.009, abs=1e-3)
    # share 0.5, tau 1 s, 0.25 s apart: 1 + 2 * 0.5 * q / (1 - q), q = exp(-0.25)
    assert variance_factor(0.25, 1.0, 0.5) == pytest.approx(4.5208, abs=1e-4)
    # white errors, the pair's first detection, a long gap
    assert variance_factor(0.25, 0.0) == 1.0
    assert variance_factor(0.25, 4.5, 0.0) == 1.0
    assert variance_factor(None, 4.5) == 1.0
    assert variance_factor(200.0, 4.5) == pytest.approx(1.0, abs=1e-15)


def test_variance_factor_is_the_mean_variance_of_an_ar1_series():
    """N evenly spaced detections with factor f each carry (for large N) the information about a
    constant that the AR(1)-correlated series holds: Var(mean) = sigma^2 / N * f."""
    tau, dt, n = 2.0, 0.25, 4000
    q = math.exp(-dt / tau)
    lags = np.arange(n)
    rho = q**lags
    # exact variance of the mean of n unit-variance AR(1) samples
    var_mean = (n + 2.0 * np.sum((n - lags[1:]) * rho[1:])) / n**2
    assert var_mean * n == pytest.approx(variance_factor(dt, tau), rel=0.01)


def test_pair_correlation_tracks_each_pair_separately():
    pc = PairCorrelation(2.0, 1.0, 1.0, 0.5)
    assert pc.sigma_factors(1, 7, 10.0) == (1.0, 1.0)  # first of pair (1, 7)
    assert pc.sigma_factors(1, 8, 10.1) == (1.0, 1.0)  # first of pair (1, 8)
    assert pc.sigma_factors(2, 7, 10.2) == (1.0, 1.0)  # first of pair (2, 7)
    fr, fb = pc.sigma_factors(1, 7, 10.5)
    assert fr == pytest.approx(math.sqrt(variance_factor(0.5, 2.0)))
    assert fb == pytest.approx(math.sqrt(variance_factor(0.5, 1.0, 0.5)))
    assert fr > fb > 1.0
    fr2, _ = pc.sigma_factors(1, 7, 30.5)  # 20 s later: nearly white again
    assert fr2 == pytest.approx(1.0, abs=1e-4)
    off = PairCorrelation(0.0, 1.0, 0.0, 1.0)
    assert not off.enabled and off.sigma_factors(1, 7, 0.0) == off.sigma_factors(1, 7, 0.1) == (1.0, 1.0)


def test_settings_reject_a_share_outside_0_1_and_negative_times():
    with pytest.raises(ConfigError, match="range_correlated_share"):
        EstimatorSettings(range_correlated_share=1.5)
    with pytest.raises(ConfigError, match="bearing_correlation_time_s"):
        EstimatorSettings(bearing_correlation_time_s=-1.0)


def _landmark_sigmas(tmp_path, **overrides):
    """(range sigma, bearing sigma) of every landmark detection factor of a synthetic MRCLAM run
    (landmarks seen 4 times a second), in the graph's order; anchors as constants, whose factor
    keeps the measurement's own sigmas (plus the anchor's 3e-4 m)."""
    from _mrclam_synth import write_run

    from swarm_fg.core.run import RunLog
    from swarm_fg.io.mrclam import import_mrclam
    from swarm_fg.solvers.batch import _build_graph

    config, events, _ = import_mrclam(write_run(tmp_path / "run", duration_s=30.0))
    run = RunLog.from_events(config, events)
    s = EstimatorSettings(
        sigma_range_m=0.03, sigma_range_per_m=0.03, sigma_bearing_rad=0.01, landmark_model="constant", **overrides
    )
    _, graph, _, index = _build_graph(run, s)
    return np.array([graph.at(i).noiseModel().noise().sigmas() for i in index])


def test_repeated_landmark_detections_get_the_inflated_range_sigma(tmp_path):
    """The builder gives a landmark detection 0.25 s after its pair's previous one the range sigma
    times sqrt(variance_factor(0.25, tau)), its pair's first detection the base sigma, and leaves
    the bearing sigma alone; with the model off every detection keeps the base sigmas."""
    white = _landmark_sigmas(tmp_path)
    model = _landmark_sigmas(tmp_path, range_correlation_time_s=3.2, correlation_landmarks_only=True)
    assert white.shape == model.shape and len(white) > 50
    np.testing.assert_allclose(model[:, 1], white[:, 1], rtol=1e-12)
    ratio = model[:, 0] / white[:, 0]
    repeat = math.sqrt(variance_factor(0.25, 3.2))  # 5.06
    assert ratio.max() == pytest.approx(repeat, rel=1e-3)
    assert ratio.min() == pytest.approx(1.0, abs=1e-6)
    assert np.mean(np.isclose(ratio, repeat, rtol=1e-3)) > 0.8  # most detections follow their pair's previous one
