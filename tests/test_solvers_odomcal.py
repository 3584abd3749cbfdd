"""Online odometry-scale outer loop (swarm_fg.solvers.odomcal): closed-form updates on synthetic
trajectories, and the live smoother recovering a simulated odometry bias."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from swarm_fg.core.events import GroundTruth, Odometry, Scan
from swarm_fg.solvers import EstimatorSettings
from swarm_fg.solvers.odomcal import OdometryScaleSettings, OnlineOdometryScale, from_settings


def _straight(t: float, v: float) -> np.ndarray:
    return np.array([v * t, 0.0, 0.0])


def _spin(t: float, w: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.remainder(w * t, 2 * math.pi)])


def _inputs(cal: OnlineOdometryScale, bias: float, t_end: float):
    """Robot 1 drives straight at 0.2 m/s, robot 2 spins at 0.3 rad/s; the smoothed keyframes are
    the truth; the odometry the graph was given is ``bias`` times the truth, times the current scale."""
    kf_t = [float(k) for k in range(int(t_end) + 1)]
    a1, _ = cal.scale_of(1)
    _, b2 = cal.scale_of(2)
    return {
        1: (kf_t, lambda k: _straight(kf_t[k], 0.2), lambda t0, t1: (a1 * bias * 0.2 * (t1 - t0), 0.0, 0.0)),
        2: (kf_t, lambda k: _spin(kf_t[k], 0.3), lambda t0, t1: (0.0, 0.0, b2 * bias * 0.3 * (t1 - t0))),
    }


def test_apply_scales_the_twist():
    cal = OnlineOdometryScale(scales={3: (0.9, 1.1)})
    e = cal.apply(Odometry(t=1.0, robot=3, v_mps=0.2, omega_radps=-0.5))
    assert e.v_mps == pytest.approx(0.18) and e.omega_radps == pytest.approx(-0.55) and e.t == 1.0
    other = Odometry(t=1.0, robot=4, v_mps=0.2, omega_radps=0.1)
    assert cal.apply(other) is other  # scale 1: unchanged


def test_one_update_is_the_ratio_to_the_power_of_the_gain():
    gain = 0.5
    cal = OnlineOdometryScale(OdometryScaleSettings(gain=gain, max_step=1.0, window_s=60.0, settle_s=5.0, chord_s=5.0,
                                                    min_distance_m=1.0, min_turn_rad=1.0))
    cal.update(100.0, _inputs(cal, 1.1, 100.0))
    a1, b1 = cal.scale_of(1)
    a2, b2 = cal.scale_of(2)
    assert a1 == pytest.approx(1.1 ** -gain, rel=1e-9)
    assert b1 == 1.0  # robot 1 did not turn: its angular scale is not touched
    assert b2 == pytest.approx(1.1 ** -gain, rel=1e-9)
    assert a2 == 1.0  # robot 2 did not drive
    assert [row[1] for row in cal.history] == [1, 2]


def test_the_loop_converges_to_the_inverse_bias_and_steps_are_limited():
    cal = OnlineOdometryScale(OdometryScaleSettings(gain=0.5, max_step=0.02, min_distance_m=1.0, min_turn_rad=1.0))
    t = 100.0
    cal.update(t, _inputs(cal, 1.1, t))
    assert cal.scale_of(1)[0] == pytest.approx(0.98)  # limited to 2 % per update
    for _ in range(60):
        t += 10.0
        cal.update(t, _inputs(cal, 1.1, t))
    assert cal.scale_of(1)[0] == pytest.approx(1 / 1.1, rel=1e-3)
    assert cal.scale_of(2)[1] == pytest.approx(1 / 1.1, rel=1e-3)


def test_omega_bias_is_recovered_beside_the_scale():
    # robot 2 turns at 0.3 rad/s half the time and stands still the other half; its odometry
    # reports 1.1 x omega + 0.02 rad/s: the least-squares fit separates scale and offset
    def truth_th(t):
        return 0.3 * min(t % 20.0, 10.0) + 0.3 * 10.0 * (t // 20.0)

    cal = OnlineOdometryScale(OdometryScaleSettings(gain=1.0, max_step=1.0, min_turn_rad=1.0, estimate_omega_bias=True,
                                                    max_omega_bias_radps=0.05))
    kf_t = [float(k) for k in range(101)]

    def given(t0, t1):
        _, b = cal.scale_of(2)
        c = cal.omega_bias.get(2, 0.0)
        raw = 1.1 * (truth_th(t1) - truth_th(t0)) + 0.02 * (t1 - t0)  # what the robot reports
        return (0.0, 0.0, b * raw + c * (t1 - t0))  # after the current correction

    robots = {2: (kf_t, lambda k: np.array([0.0, 0.0, math.remainder(truth_th(kf_t[k]), 2 * math.pi)]), given)}
    for _ in range(30):
        cal.update(100.0, robots)
    # fixed point: b * 1.1 = 1 and b * 0.02 + c = 0
    assert cal.scale_of(2)[1] == pytest.approx(1 / 1.1, rel=1e-3)
    assert cal.omega_bias[2] == pytest.approx(-0.02 / 1.1, abs=2e-4)


def test_settings_switch_it_on_and_validate():
    assert from_settings(EstimatorSettings().selfcal) is None
    cal = from_settings(EstimatorSettings(odometry_scale_online=True, odometry_scale_online_gain=0.2,
                                          odometry_scale_online_window_s=90.0).selfcal)
    assert cal.settings.gain == 0.2 and cal.settings.window_s == 90.0
    from swarm_fg.core.errors import ConfigError

    with pytest.raises(ConfigError):
        EstimatorSettings(odometry_scale_online_gain=1.5)


def test_live_smoother_estimates_a_simulated_odometry_bias():
    """Exact measurements (the paper's sigmas kept), odometry 8 % too long in v and omega: the loop
    pulls the scales towards 1/1.08; with exact odometry it leaves them within 1 % of 1."""
    from swarm_fg.sim import SimSettings, simulate
    from swarm_fg.solvers.live import IncrementalSmoother

    sim = simulate(SimSettings("waypoints", 3, 120.0, seed=3, noise=False))
    for bias in (1.08, 1.0):
        events = [dataclasses.replace(e, v_mps=e.v_mps * bias, omega_radps=e.omega_radps * bias)
                  if isinstance(e, Odometry) else e for e in sim.events if isinstance(e, (Odometry, Scan))]
        sm = IncrementalSmoother(
            sim.config, EstimatorSettings(live_covariance=False, odometry_scale_online=True, learn_sigmas_every_s=0.0)
        )
        sm.odometry_scale = OnlineOdometryScale(OdometryScaleSettings(gain=1.0, max_step=0.05, window_s=30.0,
                                                                      min_distance_m=0.5, min_turn_rad=1.0))
        for e in events:
            sm.feed(e)
        sm.finish()
        est = sm.causal_estimate()
        final = est.info["odometry_scale_online"]["final"]
        assert len(final) == 3
        angular = np.array([v[1] for v in final.values()])
        if bias == 1.0:
            assert np.all(np.abs(angular - 1.0) < 0.01), final
        else:
            # at least two thirds of the way from 1 to 1/1.08 = 0.926
            assert np.all(angular < 1.0 - (2 / 3) * (1.0 - 1 / 1.08)), final
            assert np.all(angular > 0.9), final
        assert all(isinstance(row[0], float) for row in est.info["odometry_scale_online"]["history"])
    assert any(isinstance(e, GroundTruth) for e in sim.events)
