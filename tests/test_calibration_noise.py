"""Noise characterisation: robust statistics, Huber's k, synthetic logs, the simulator's noise_test."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from swarm_fg.calibration.noise import characterise_noise, huber_minimax_k, pair_samples, robust_sigma
from swarm_fg.cli.main import main
from swarm_fg.core.convert import wrap_angle
from swarm_fg.core.events import Detection, GroundTruth, Odometry, RobotInfo, RunConfig, Scan
from swarm_fg.io.log import read_log, write_log
from swarm_fg.core.run import RunLog
from swarm_fg.solvers import EstimatorSettings


def test_robust_sigma_is_unbiased_on_gaussian_and_ignores_outliers():
    """The clipped sigma of a Gaussian sample is unbiased (the truncated-normal correction is
    1.4 % at 3 sigma, well outside the sampling spread of 200k samples) and 10 % gross outliers
    do not move it."""
    rng = np.random.default_rng(11)
    x = rng.normal(2.0, 0.5, 200_000)
    st = robust_sigma(x)
    assert st.sigma == pytest.approx(0.5, rel=0.005)  # seeds 0-19: within 0.35 % (without the correction: 1.1-1.9 % low)
    assert st.center == pytest.approx(2.0, abs=0.0035)  # seeds 0-19: within 0.0022
    y = np.concatenate([x, rng.uniform(6.0, 12.0, 20_000)])
    st2 = robust_sigma(y)
    assert st2.sigma == pytest.approx(0.5, rel=0.005)  # seeds 0-19: within 0.35 %
    assert st2.n_outliers >= 20_000


def test_huber_minimax_k_matches_hubers_table():
    # Huber (1964) / Huber & Ronchetti Table 4.1: eps -> k
    for eps, k in [(0.01, 1.945), (0.05, 1.399), (0.10, 1.140), (0.20, 0.862)]:
        assert huber_minimax_k(eps) == pytest.approx(k, abs=2e-3)


def _synthetic_run(rng, n_scans=400, d=0.61, sigma_r=0.07, sigma_b=0.03, outlier_share=0.08, with_truth=True,
                   omega=math.radians(20.0)):
    """Robot 2 static at the origin; robot 3 at (d, 0) rotating in place; robot 3 observes robot 2.

    Robot 3's heading is omega * t, so the true bearing to robot 2 is pi - omega * t.
    """
    cfg = RunConfig(robots=(RobotInfo(2, bin=0), RobotInfo(3, bin=1)), source="test")
    scans, gts, odo = [], [], [Odometry(0.0, 3, 0.0, omega), Odometry(0.0, 2, 0.0, 0.0)]
    for k in range(n_scans):
        t = 1.0 + k * 1.04
        true_b = wrap_angle(math.pi - omega * t)
        r = d + rng.normal(0.0, sigma_r)
        if rng.uniform() < outlier_share:
            r = rng.uniform(0.95, 1.6)
        dets = (Detection(t, r, wrap_angle(true_b + rng.normal(0.0, sigma_b)), 2, 0),
                Detection(t + 0.2, 0.05, 0.0, 3, 1))  # a self-detection: never counted
        scans.append(Scan(t + 0.5, 3, dets))
    if with_truth:
        for k in range(int(n_scans * 1.04) + 3):
            t = float(k)
            gts += [GroundTruth(t, 2, 0.0, 0.0, 0.0), GroundTruth(t, 3, d, 0.0, wrap_angle(omega * t))]
    return cfg, scans, gts, odo


@pytest.mark.parametrize("with_truth", [True, False])
def test_synthetic_log_recovers_sigmas(with_truth):
    rng = np.random.default_rng(5)
    cfg, scans, gts, odo = _synthetic_run(rng, with_truth=with_truth)
    run = RunLog(config=cfg, odometry=odo, scans=scans, ground_truth=gts)
    ps = pair_samples(run)
    assert (ps.observer, ps.target) == (3, 2)
    assert ps.bearing_reference == ("ground_truth" if with_truth else "odometry")
    nc = characterise_noise(ps.range_m, 0.61, ps.bearing_rad, ps.true_bearing_rad, ps.bearing_reference)
    assert nc.n_samples == 400
    # seeds 0-11 (400 scans): range sigma within 4.2 %, bearing within 6.8 %, outlier share within 0.025
    assert nc.sigma_range_robust_m == pytest.approx(0.07, rel=0.065)
    assert nc.sigma_bearing_rad == pytest.approx(0.03, rel=0.10)
    assert nc.outlier_fraction == pytest.approx(0.08, abs=0.03)
    assert nc.sigma_range_all_m > 2 * nc.sigma_range_robust_m
    assert nc.huber_minimax_k == pytest.approx(huber_minimax_k(nc.outlier_fraction))
    # the width recommended is that of the estimator's default kernel
    assert nc.recommended_robust == EstimatorSettings().noise.robust
    assert nc.recommended_huber_k == pytest.approx(
        nc.huber_minimax_k if nc.recommended_robust == "huber" else EstimatorSettings().noise.huber_k)
    # the paper's fixed rule (ranges above 0.9 m are outliers) finds the same core
    fixed = characterise_noise(ps.range_m, 0.61, outlier_threshold_m=0.9)
    assert fixed.sigma_range_robust_m == pytest.approx(0.07, rel=0.08)  # seeds 0-11: within 5.3 %
    assert fixed.sigma_bearing_rad is None and fixed.bearing_reference == "none"


def test_noise_cli_json_plot_and_out(tmp_path, capsys):
    rng = np.random.default_rng(6)
    cfg, scans, gts, odo = _synthetic_run(rng, n_scans=150)
    log = tmp_path / "noise.mcap"
    write_log(log, cfg, [*odo, *scans, *gts])
    fig, out = tmp_path / "hist.png", tmp_path / "noise.toml"
    assert main(["calibrate", "noise", str(log), "--distance", "0.61", "--plot", str(fig), "--json",
                 "--out", str(out)]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["observer"] == 3 and res["target"] == 2
    assert res["recommended"]["sigma_range_m"] == pytest.approx(0.07, rel=0.15)  # 150 scans, seeds 0-11: within 11 %
    assert fig.stat().st_size > 10_000
    from swarm_fg.calibration.files import load_calibration_file

    assert load_calibration_file(out).noise["sigma_range_m"] == pytest.approx(res["recommended"]["sigma_range_m"])
    assert main(["calibrate", "noise", str(log), "--observer", "2"]) == 2  # robot 2 never observes
    assert main(["calibrate", "noise", str(log)]) == 0  # distance from the ground truth
    assert "recommended" in capsys.readouterr().out


def test_simulated_noise_test_recovers_simulator_sigmas(tmp_path):
    sim = pytest.importorskip("swarm_fg.sim")
    jitter = math.radians(3.0)
    settings = sim.SimSettings(scenario="noise_test", robots=2, duration_s=400.0, seed=3,
                               sigma_bearing_jitter_rad=jitter)
    res = sim.simulate(settings)
    log = tmp_path / "nt.mcap"
    write_log(log, res.config, res.events)
    run = read_log(log)
    for observer, target in [(2, 3), (3, 2)]:
        ps = pair_samples(run, observer, target)
        assert ps.bearing_reference == "ground_truth"
        nc = characterise_noise(ps.range_m, ps.true_range_m, ps.bearing_rad, ps.true_bearing_rad, ps.bearing_reference)
        assert nc.n_samples > 300
        # simulator: implied range = d * exp(sigma_range_rel * N(0,1)); bearing = jitter + 2-degree quantisation
        expected_range = settings.sigma_range_rel * nc.true_distance_m
        expected_bearing = math.sqrt(jitter**2 + math.radians(2.0) ** 2 / 12.0)
        # seeds 1-5, both pairs: range sigma within 8.1 %, bearing within 7.4 % (seed 3 is the worst of both)
        assert nc.sigma_range_robust_m == pytest.approx(expected_range, rel=0.10)
        assert nc.sigma_bearing_rad == pytest.approx(expected_bearing, rel=0.10)
        # outliers: the standoff blind spots only occur looking at the rotating robot
    assert res.stats["outliers"] > 0


def test_bearing_sigma_keeps_both_modes_of_an_alternating_sweep():
    """Bearing errors with two modes (the sweep's two directions, +-0.9 deg) plus 2 % gross
    outliers: the recommended sigma is the spread of both modes, not one mode's."""
    import numpy as np

    from swarm_fg.calibration.noise import characterise_noise, spread_sigma

    rng = np.random.default_rng(3)
    n = 600
    modes = np.where(rng.random(n) < 0.5, -1.0, 1.0) * np.radians(0.9)
    b_err = modes + rng.normal(0.0, np.radians(0.3), n)
    gross = rng.random(n) < 0.02
    b_err[gross] += np.radians(rng.uniform(20, 40, gross.sum()))
    true_std = float(np.std(b_err[~gross], ddof=1))
    sigma, dropped = spread_sigma(b_err)
    assert abs(sigma - true_std) < 0.05 * true_std
    assert dropped == gross.sum()
    ref = rng.uniform(-3, 3, n)
    nc = characterise_noise(0.61 + rng.normal(0, 0.07, n), 0.61, ref + b_err, ref)
    assert abs(nc.recommended_sigma_bearing_rad - true_std) < 0.05 * true_std


def test_bearing_sigma_of_quantised_errors_keeps_the_neighbouring_step():
    """Directions come on the sweep's 2-degree grid: a short run's errors can sit mostly on one
    step, with a smaller group one step away. The IQR then spans the one step only and once
    called the neighbouring group outliers (0.0014 rad recommended, against ~0.02)."""
    import numpy as np

    from swarm_fg.calibration.noise import SWEEP_DIRECTION_STEP_RAD, characterise_noise, spread_sigma

    rng = np.random.default_rng(5)
    n = 30
    step = np.r_[np.zeros(25), np.ones(5)]  # 5 in 6 on the true step, the rest one step up
    b_err = step * SWEEP_DIRECTION_STEP_RAD + rng.normal(0.0, np.radians(0.08), n)
    b_err[:2] += np.radians(30.0)  # two gross outliers still go
    sigma, dropped = spread_sigma(b_err, resolution=SWEEP_DIRECTION_STEP_RAD)
    assert dropped == 2 and sigma == pytest.approx(float(np.std(b_err[2:], ddof=1)))
    ref = rng.uniform(-3, 3, n)
    nc = characterise_noise(0.61 + rng.normal(0, 0.07, n), 0.61, ref + b_err, ref)
    assert nc.recommended_sigma_bearing_rad > 0.01
    # without the resolution floor the neighbouring step is dropped
    assert spread_sigma(b_err)[1] > 2


def test_ranges_that_do_not_vary_are_refused_and_non_finite_ones_left_out():
    import numpy as np

    from swarm_fg.calibration.noise import characterise_noise
    from swarm_fg.core.errors import CalibrationError

    with pytest.raises(CalibrationError, match="do not vary"):
        characterise_noise(np.full(50, 0.61), 0.61)
    with pytest.raises(CalibrationError, match="spread"):
        characterise_noise(np.r_[np.full(40, 0.61), np.linspace(0.3, 0.9, 10)], 0.61)
    rng = np.random.default_rng(1)
    r = 0.61 + rng.normal(0, 0.05, 200)
    ref = characterise_noise(r, 0.61)
    r_nan = np.r_[r, np.nan, np.inf]
    got = characterise_noise(r_nan, 0.61)
    assert got.n_samples == 200 and got.sigma_range_robust_m == pytest.approx(ref.sigma_range_robust_m)


def test_noise_out_onto_a_range_calibration_keeps_its_laws(tmp_path, capsys):
    from swarm_fg.calibration.files import CalibrationFile, load_calibration_file, save_calibration

    rng = np.random.default_rng(6)
    cfg, scans, gts, odo = _synthetic_run(rng, n_scans=150)
    log = tmp_path / "noise.mcap"
    write_log(log, cfg, [*odo, *scans, *gts])
    cal = tmp_path / "cal.toml"
    ranges = {3: {"range_a": 0.3, "range_b": -1.9}}
    save_calibration(cal, CalibrationFile(meta={"tool": "swarm-fg calibrate range"}, robots=ranges))
    assert main(["calibrate", "noise", str(log), "--distance", "0.61", "--out", str(cal)]) == 0
    assert "its robots kept" in capsys.readouterr().out
    both = load_calibration_file(cal)
    assert both.robots[3]["range_a"] == pytest.approx(0.3) and both.robots[3]["range_b"] == pytest.approx(-1.9)
    assert both.noise["sigma_range_m"] > 0


def test_settings_refuse_a_calibration_without_noise_and_booleans_as_numbers(tmp_path):
    from swarm_fg.calibration.files import CalibrationFile, save_calibration
    from swarm_fg.cli.batch import settings_file_overrides
    from swarm_fg.core.errors import ConfigError

    ranges = tmp_path / "ranges.toml"
    save_calibration(ranges, CalibrationFile(robots={3: {"range_a": 0.3, "range_b": -1.9}}))
    with pytest.raises(ConfigError, match="without a \\[noise\\] table"):
        settings_file_overrides(str(ranges))
    typed = tmp_path / "bool.toml"
    typed.write_text("[noise]\nsigma_range_m = true\n")
    with pytest.raises(ConfigError, match="sigma_range_m must be a positive number"):
        settings_file_overrides(str(typed))


def test_a_distance_the_ground_truth_contradicts_is_refused(tmp_path, capsys):
    rng = np.random.default_rng(6)
    cfg, scans, gts, odo = _synthetic_run(rng, n_scans=150)
    log = tmp_path / "noise.mcap"
    write_log(log, cfg, [*odo, *scans, *gts])
    for distance in ("61", "0.9"):  # centimetres typed as metres; another distance
        assert main(["calibrate", "noise", str(log), "--distance", distance]) != 0
        assert "disagrees with the log's ground truth" in capsys.readouterr().err
    assert main(["calibrate", "noise", str(log), "--distance", "0.61"]) == 0
    from swarm_fg.sim import SimSettings, simulate

    moving = tmp_path / "flock.mcap"
    sim = simulate(SimSettings("flock", 2, 20.0, seed=1))
    write_log(moving, sim.config, sim.events)
    assert main(["calibrate", "noise", str(moving), "--distance", "0.61"]) != 0
    assert "not the noise test's fixed distance" in capsys.readouterr().err
