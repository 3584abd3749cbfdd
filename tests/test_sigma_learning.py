"""Batch's sensor sigmas learned from its own detection residuals (swarm_fg.solvers.sigma_learning)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from _shared_runs import shared_run

from swarm_fg.core.errors import ConfigError, EstimationError
from swarm_fg.core.estimate import RobotTrajectory, SwarmEstimate
from swarm_fg.core.run import RunLog
from swarm_fg.graph.settings import EstimatorSettings
from swarm_fg.metrics.scoring import evaluate
from swarm_fg.sim import SimSettings
from swarm_fg.sim.crb_model import bearing_sigma_rad
from swarm_fg.solvers import estimate_batch
from swarm_fg.solvers.sigma_learning import DetectionResiduals, detection_residuals, fit_sigmas


def _residuals(rng, n, a, b, sigma_b, outliers=0.05):
    r = rng.uniform(0.2, 3.0, n)
    e = (a + b * r) * rng.standard_normal(n)
    be = sigma_b * rng.standard_normal(n)
    bad = rng.random(n) < outliers
    e[bad] = rng.uniform(-2.0, 2.0, bad.sum())
    be[bad] = rng.uniform(-np.pi, np.pi, bad.sum())
    return DetectionResiduals(r, e, be)


@pytest.mark.parametrize("a, b", [(0.0, 0.11), (0.05, 0.0), (0.02, 0.05)])
def test_fit_recovers_the_range_and_bearing_model_despite_outliers(a, b):
    rng = np.random.default_rng(3)
    fit = fit_sigmas(_residuals(rng, 20000, a, b, 0.02))
    for r in (0.3, 1.0, 2.5):  # the model's sigma where the data is
        assert fit.sigma_range_m + fit.sigma_range_per_m * r == pytest.approx(a + b * r, rel=0.04)
    assert fit.sigma_bearing_rad == pytest.approx(0.02, rel=0.03)
    assert 0.93 < fit.n_range_inliers / fit.n_detections < 0.97  # the 5 % outliers are out


def test_fit_includes_a_bias_the_estimator_does_not_model():
    rng = np.random.default_rng(4)
    res = _residuals(rng, 20000, 0.05, 0.0, 0.02, outliers=0.0)
    biased = DetectionResiduals(res.range_pred_m, res.range_err_m, res.bearing_err_rad + 0.02)
    assert fit_sigmas(biased).sigma_bearing_rad == pytest.approx(0.02 * np.sqrt(2.0), rel=0.03)


def test_a_range_bias_larger_than_the_spread_counts_as_error():
    rng = np.random.default_rng(5)
    r = rng.uniform(0.2, 3.0, 2000)
    res = DetectionResiduals(r, 0.2 + rng.normal(0.0, 0.01, 2000), rng.normal(0.0, 0.02, 2000))
    fit = fit_sigmas(res)
    assert fit.sigma_range_m + fit.sigma_range_per_m * np.median(r) == pytest.approx(0.2, rel=0.05)
    assert fit.n_range_inliers > 1900


def test_noise_free_residuals_give_the_floors():
    from swarm_fg.solvers.sigma_learning import BEARING_FLOOR_RAD, RANGE_FLOOR_M

    r = np.linspace(0.2, 3.0, 200)
    fit = fit_sigmas(DetectionResiduals(r, np.zeros(200), np.zeros(200)))
    assert fit.sigma_range_m == pytest.approx(RANGE_FLOOR_M, rel=0.02) and fit.sigma_range_per_m < 1e-6
    assert fit.sigma_bearing_rad == BEARING_FLOOR_RAD


def test_fit_refuses_too_few_residuals():
    rng = np.random.default_rng(5)
    with pytest.raises(EstimationError, match="at least 50 detections"):
        fit_sigmas(_residuals(rng, 40, 0.05, 0.0, 0.02))


def _truth_estimate(run: RunLog) -> SwarmEstimate:
    trajs = {}
    for rid in run.config.robot_ids:
        gt = [g for g in run.ground_truth if g.robot == rid]
        t = np.array([g.t for g in gt])
        keep = np.concatenate(([True], np.diff(np.floor(t)) > 0))  # one pose per second
        poses = np.array([(g.x_m, g.y_m, g.theta_rad) for g in gt])[keep]
        trajs[rid] = RobotTrajectory(rid, t[keep], poses)
    return SwarmEstimate("truth", trajs)


def test_residuals_at_the_truth_are_the_simulators_noise():
    """At the true trajectory the fitted model is the simulator's own (log-normal range of
    relative sigma 0.113, bearing 0.0202 rad) up to its beacon spread and wheel slip."""
    settings = SimSettings("flock", 5, 60.0, seed=2)
    sim = shared_run(settings)
    run = RunLog.from_events(sim.config, sim.events)
    res = detection_residuals(run, _truth_estimate(run))
    assert len(res) > 500
    fit = fit_sigmas(res)
    for r in (0.4, 1.0):
        assert fit.sigma_range_m + fit.sigma_range_per_m * r == pytest.approx(settings.sigma_range_rel * r, rel=0.2)
    assert fit.sigma_bearing_rad == pytest.approx(bearing_sigma_rad(settings), rel=0.2)
    # a wrong pose (one robot shifted 0.3 m) shows in the residuals
    est = _truth_estimate(run)
    rid = run.config.robot_ids[0]
    tr = est.trajectories[rid]
    est.trajectories[rid] = replace(tr, poses=tr.poses + np.array([0.3, 0.0, 0.0]))
    assert fit_sigmas(detection_residuals(run, est)).sigma_bearing_rad > 2 * fit.sigma_bearing_rad


def test_self_calibrated_range_scales_are_taken_out_of_the_residuals():
    """A receiver reading 20 % long and a beacon 10 % short, both estimated (``info``): the
    residuals are those of the unscaled run."""
    sim = shared_run(SimSettings("flock", 5, 60.0, seed=2))
    run = RunLog.from_events(sim.config, sim.events)
    rx, bx = run.config.robot_ids[0], run.config.robot_ids[1]
    scaled = [
        replace(
            sc,
            detections=tuple(
                replace(d, range_m=d.range_m * (1.2 if sc.robot == rx else 1.0) * (0.9 if d.target == bx else 1.0))
                for d in sc.detections
            ),
        )
        for sc in run.scans
    ]
    run_scaled = replace(run, scans=scaled)
    truth = _truth_estimate(run)
    plain = detection_residuals(run, truth).range_err_m
    assert np.abs(detection_residuals(run_scaled, truth).range_err_m - plain).max() > 0.05  # the scale errors show
    truth.info.update({"range_scale": {rx: (1.2, 0.01)}, "beacon_scale": {bx: (0.9, 0.01)}})
    assert np.allclose(detection_residuals(run_scaled, truth).range_err_m, plain, atol=1e-9)


@pytest.mark.parametrize("seed", [1, 3])
def test_batch_with_learned_sigmas_is_more_accurate_than_with_the_papers(seed):
    sim = shared_run(SimSettings("flock", 5, 120.0, seed=seed))
    run = RunLog.from_events(sim.config, sim.events)
    paper = EstimatorSettings().with_overrides(initializer="direct", batch_covariance=False, learn_sigmas=False)
    learned = paper.with_overrides(learn_sigmas=True)
    e_paper = estimate_batch(run, paper)
    e_learned = estimate_batch(run, learned)
    (fit,) = e_learned.info["learned_sigmas"]
    assert 0.05 < fit["sigma_range_m"] + fit["sigma_range_per_m"] * 0.6 < 0.09  # about 0.113 x 0.6 m
    assert 0.018 < fit["sigma_bearing_rad"] < 0.035
    rmse = {
        n: evaluate(e, run.ground_truth).rmse_position_error_m for n, e in (("paper", e_paper), ("learned", e_learned))
    }
    assert rmse["learned"] < 0.7 * rmse["paper"]
    assert "learned_sigmas" not in e_paper.info


def test_batch_keeps_the_configured_sigmas_when_too_few_detections(caplog):
    sim = shared_run(SimSettings("flock", 3, 4.0, seed=1))
    run = RunLog.from_events(sim.config, sim.events)
    s = EstimatorSettings().with_overrides(initializer="direct")  # learn_sigmas is the default
    est = estimate_batch(run, s)
    assert est.info["learned_sigmas"] == []
    assert "sensor sigmas not learned" in caplog.text
    assert any(tr.cov is not None for tr in est.trajectories.values())  # the covariances still come


def test_learn_sigmas_passes_is_checked():
    with pytest.raises(ConfigError, match="learn_sigmas_passes"):
        EstimatorSettings().with_overrides(learn_sigmas_passes=0)


def test_mrclam_runs_keep_their_calibrated_sigmas():
    from swarm_fg.io.mrclam import MRCLAM_ESTIMATOR_DEFAULTS

    assert EstimatorSettings().batch.learn_sigmas
    mrclam = EstimatorSettings().with_overrides(**MRCLAM_ESTIMATOR_DEFAULTS)
    assert not mrclam.batch.learn_sigmas and mrclam.isam2.learn_sigmas_every_s == 0.0
    assert EstimatorSettings().isam2.learn_sigmas_every_s > 0


def _live_rmse(run, settings):
    from swarm_fg.solvers import estimate_live

    est = estimate_live(run, settings)
    return est, evaluate(est, run.ground_truth).rmse_position_error_m


@pytest.mark.parametrize("seed", [1, 3])
def test_live_tracker_learns_its_sigmas_online(seed):
    sim = shared_run(SimSettings("flock", 5, 120.0, seed=seed))
    run = RunLog.from_events(sim.config, sim.events)
    paper = EstimatorSettings().with_overrides(initializer="direct", live_covariance=False, learn_sigmas_every_s=0.0)
    est_paper, rmse_paper = _live_rmse(run, paper)
    est, rmse = _live_rmse(run, paper.with_overrides(learn_sigmas_every_s=30.0))
    assert est_paper.info["learned_sigmas"] == []
    fits = est.info["learned_sigmas"]
    times = np.array([f["t_s"] for f in fits])
    assert times[0] < 25 and len(times) >= 4  # as soon as 150 residuals are in, then every 30 s
    assert np.allclose(np.diff(times), 30.0, atol=1.01)
    last = fits[-1]
    assert 0.05 < last["sigma_range_m"] + last["sigma_range_per_m"] * 0.6 < 0.09
    assert 0.015 < last["sigma_bearing_rad"] < 0.03
    assert rmse < 0.8 * rmse_paper


def test_online_sigmas_waits_for_settled_detections_and_keeps_the_newest():
    from swarm_fg.core.events import Detection, Scan
    from swarm_fg.graph.odometry import OdometryTrack
    from swarm_fg.solvers.sigma_learning import OnlineSigmas

    rng = np.random.default_rng(7)
    tracks = {}
    for rid in (1, 2):
        tr = OdometryTrack(rid)
        tr.add_many(np.arange(0.0, 100.0, 0.1), np.zeros(1000), np.zeros(1000))
        tracks[rid] = tr
    kf_t = np.arange(0.0, 100.0, 1.0)
    keyframes = {1: (kf_t, np.zeros((100, 3))), 2: (kf_t, np.tile([1.0, 0.0, 0.0], (100, 1)))}
    online = OnlineSigmas(every_s=10.0, settle_s=2.0, min_residuals=100, keep=100)
    assert not online.due(0.0) and not online.due(1.9) and online.due(2.0)  # settle_s until the first fit
    for t in np.arange(0.5, 40.0, 0.1):  # robot 1 sees robot 2 at 1 m; the range noise halves at 8 s
        sigma_r = 0.1 if t < 8.0 else 0.05
        det = Detection(t, 1.0 + sigma_r * rng.standard_normal(), 0.01 * rng.standard_normal(), 2)
        online.note(Scan(t, 1, (det,)))
    assert online.update(10.0, tracks, keyframes) is None  # 76 settled residuals: too few
    assert not online.due(11.9) and online.due(12.0)
    fit = online.update(20.0, tracks, keyframes)
    assert fit is not None and fit.n_detections == 100  # the newest 100 of 176: all after 8 s
    assert fit.sigma_range_m + fit.sigma_range_per_m == pytest.approx(0.05, rel=0.2)
    assert fit.sigma_bearing_rad == pytest.approx(0.01, rel=0.2)
    assert [t for t, _ in online.fits] == [20.0]
    assert not online.due(29.9) and online.due(30.0)  # then every every_s


def test_batch_and_compare_commands_report_the_learned_sigmas(tmp_path, capsys):
    import json

    from swarm_fg.cli.main import main
    from swarm_fg.io.log import write_log

    sim = shared_run(SimSettings("flock", 5, 60.0, seed=2))
    path = tmp_path / "run.mcap"
    write_log(path, sim.config, sim.events)
    assert main(["batch", str(path), "--out", str(tmp_path / "a.mcap"), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "sensor sigmas learned from the residuals: range" in out and "x range, bearing" in out
    assert main(["batch", str(path), "--out", str(tmp_path / "b.mcap"), "--no-progress", "--no-learn-sigmas"]) == 0
    assert "sensor sigmas" not in capsys.readouterr().out
    assert main(["track", "--replay", str(path), "--no-progress"]) == 0
    assert "sensor sigmas learned from the residuals: range" in capsys.readouterr().out  # the live fit, the last
    short = tmp_path / "short.mcap"
    write_log(short, sim.config, [e for e in sim.events if e.t < 4.0])
    assert main(["track", "--replay", str(short), "--no-progress"]) == 0
    assert "sensor sigmas not learned" in capsys.readouterr().out
    rep = tmp_path / "rep"
    assert main(["compare", str(path), "--methods", "isam2,batch", "--report", str(rep), "--no-progress"]) == 0
    summary = json.loads((rep / "summary.json").read_text())
    assert summary["settings"]["estimator"]["learn_sigmas"] is True
    assert len(summary["methods"]["batch"]["info"]["learned_sigmas"]) == 1
    assert summary["methods"]["isam2"]["info"]["learned_sigmas"]  # the live tracker's online fits
    report = (rep / "report.md").read_text()
    assert "batch sensor sigmas learned from its own residuals" in report
    assert "isam2 sensor sigmas learned from its own residuals (the last of" in report


def test_sigmas_given_on_the_command_line_are_kept_unless_learning_is_asked_for():
    import argparse

    from swarm_fg.cli.batch import estimator_settings

    for typed in ({"sigma_range": 0.05}, {"sigma_bearing": 0.02}):
        kept = estimator_settings(argparse.Namespace(learn_sigmas=None, **typed))
        assert not kept.batch.learn_sigmas and kept.isam2.learn_sigmas_every_s == 0.0
        asked = estimator_settings(argparse.Namespace(learn_sigmas=True, **typed))
        assert asked.batch.learn_sigmas and asked.isam2.learn_sigmas_every_s > 0.0


@pytest.mark.parametrize(
    "flag, run_defaults, batch, live_every",
    [
        (None, None, True, 30.0),
        (False, None, False, 0.0),
        (None, "mrclam", False, 0.0),
        (True, "mrclam", True, 30.0),
    ],
)
def test_learn_sigmas_flag_sets_batch_and_live(flag, run_defaults, batch, live_every):
    import argparse

    from swarm_fg.cli.batch import estimator_settings
    from swarm_fg.io.mrclam import MRCLAM_ESTIMATOR_DEFAULTS

    s = estimator_settings(argparse.Namespace(learn_sigmas=flag), MRCLAM_ESTIMATOR_DEFAULTS if run_defaults else None)
    assert s.batch.learn_sigmas is batch and s.isam2.learn_sigmas_every_s == live_every


def test_batch_started_from_the_live_result_keeps_its_own_sigmas(monkeypatch):
    """The causal smoother that starts batch LM does not learn online: each pass solves with the
    sigmas batch gives it (the configured ones, then the fitted ones)."""
    from swarm_fg.graph.builder import GraphBuilder

    calls = []
    monkeypatch.setattr(GraphBuilder, "set_sensor_noise", lambda self, noise: calls.append(noise))
    sim = shared_run(SimSettings("flock", 5, 60.0, seed=2))
    run = RunLog.from_events(sim.config, sim.events)
    est = estimate_batch(run, EstimatorSettings().with_overrides(initializer="direct", batch_init="live"))
    assert calls == [] and len(est.info["learned_sigmas"]) == 1


def test_batch_reports_progress_once_per_pass_and_keeps_covariances_when_a_later_fit_fails(monkeypatch):
    import swarm_fg.solvers.batch as batch_mod
    from swarm_fg.solvers.batch import progress_passes

    sim = shared_run(SimSettings("flock", 5, 60.0, seed=2))
    run = RunLog.from_events(sim.config, sim.events)
    s = EstimatorSettings().with_overrides(initializer="direct", learn_sigmas_passes=2)
    assert progress_passes(s) == 3 and progress_passes(s.with_overrides(learn_sigmas=False)) == 1
    real_fit, n_fits = batch_mod.fit_sigmas, []

    def fit_once(res):
        n_fits.append(1)
        if len(n_fits) > 1:
            raise EstimationError("too few")
        return real_fit(res)

    monkeypatch.setattr(batch_mod, "fit_sigmas", fit_once)
    seen = []
    est = estimate_batch(run, s, on_progress=seen.append)
    assert len(est.info["learned_sigmas"]) == 1
    assert all(tr.cov is not None for tr in est.trajectories.values())
    assert sum(seen) == 3 * (len(run.odometry) + len(run.scans))


def test_fixed_lag_tracker_predicts_its_detections_before_they_leave_the_window():
    """Under a fixed lag the online fit keeps predicting the settled detections every half lag
    (at most 2 s), so it sees about as many as the full smoother does."""
    from swarm_fg.solvers import estimate_live

    sim = shared_run(SimSettings("flock", 5, 120.0, seed=1))
    run = RunLog.from_events(sim.config, sim.events)
    s = EstimatorSettings().with_overrides(initializer="direct", live_covariance=False)
    full = estimate_live(run, s).info["learned_sigmas"][-1]
    lag = estimate_live(run, s.with_overrides(fixed_lag_s=6.0)).info["learned_sigmas"][-1]
    assert lag["t_s"] == pytest.approx(full["t_s"], abs=3.0)
    assert lag["n_detections"] > 0.85 * full["n_detections"]


def test_a_run_whose_detections_name_no_target_is_solved_once_and_says_so(monkeypatch, caplog):
    import swarm_fg.solvers.batch as batch

    sim = shared_run(SimSettings("waypoints", 4, 20.0, seed=1, n_bins=2))  # frequency reuse: unnamed detections
    run = RunLog.from_events(sim.config, sim.events)
    solves, progress = [], []
    once = batch._estimate_batch_once
    monkeypatch.setattr(batch, "_estimate_batch_once", lambda *a, **k: solves.append(1) or once(*a, **k))
    s = EstimatorSettings().with_overrides(initializer="direct", association="gated")
    est = estimate_batch(run, s, on_progress=progress.append)
    assert len(solves) == 1 and est.info["learned_sigmas"] == []
    assert "sensor sigmas not learned" in caplog.text
    one_pass: list[int] = []
    estimate_batch(run, s.with_overrides(learn_sigmas=False), on_progress=one_pass.append)
    assert sum(progress) == batch.progress_passes(s) * sum(one_pass) > 0  # the bar still ends full


def test_batch_writes_the_learned_sigmas_where_the_next_run_starts(tmp_path, capsys):
    from swarm_fg.calibration.files import load_calibration_file
    from swarm_fg.cli.batch import estimator_settings
    from swarm_fg.cli.main import main
    from swarm_fg.io.log import write_log

    sim = shared_run(SimSettings("flock", 5, 60.0, seed=2))
    path = tmp_path / "run.mcap"
    write_log(path, sim.config, sim.events)
    cal = tmp_path / "cal.toml"
    assert main(["batch", str(path), "--out", str(tmp_path / "a.mcap"), "--no-progress", "--write-calibration", str(cal)]) == 0
    noise = load_calibration_file(cal).noise
    assert 0.05 < noise["sigma_range_m"] + 0.6 * noise["sigma_range_per_m"] < 0.09 and noise["sigma_bearing_rad"] < 0.05
    import argparse

    start = estimator_settings(argparse.Namespace(settings=str(cal), learn_sigmas=None))
    assert start.noise.sigma_range_per_m == pytest.approx(noise["sigma_range_per_m"])
    assert start.noise.sigma_bearing_rad == pytest.approx(noise["sigma_bearing_rad"])
    assert start.batch.learn_sigmas  # a start: the next run learns on from there
    capsys.readouterr()
    args = ["batch", str(path), "--out", str(tmp_path / "b.mcap"), "--write-calibration", str(tmp_path / "c.toml")]
    assert main([*args, "--no-learn-sigmas"]) == 2
    assert "--write-calibration needs" in capsys.readouterr().err and not (tmp_path / "b.mcap").exists()
