"""Smoke tests of ``swarm-fg ukf``, ``swarm-fg compare`` and ``swarm-fg demo`` on small runs."""

from __future__ import annotations

import json

import pytest

from swarm_fg.cli.main import main
from swarm_fg.io.log import read_log, write_log

pytest.importorskip("swarm_fg.sim")
from swarm_fg.sim import SimSettings, simulate  # noqa: E402


@pytest.fixture(scope="module")
def run_path(tmp_path_factory):
    sim = simulate(SimSettings("flock", 3, 12.0, seed=4))
    path = tmp_path_factory.mktemp("cli") / "run.mcap"
    write_log(path, sim.config, sim.events)
    return path


@pytest.fixture(scope="module")
def est_path(run_path):
    out = run_path.parent / "est.mcap"
    assert main(["ukf", str(run_path), "--out", str(out), "--no-progress"]) == 0
    return out


def test_ukf_writes_causal_estimates(run_path, est_path):
    log = read_log(est_path)
    assert list(log.estimates) == ["ukf"]
    assert {e.robot for e in log.estimates["ukf"]} == set(read_log(run_path).config.robot_ids)
    assert all(len(e.cov) == 9 for e in log.estimates["ukf"])
    ts = sorted({e.t for e in log.estimates["ukf"]})
    assert ts[-1] - ts[0] > 9.0 and max(b - a for a, b in zip(ts, ts[1:])) <= 0.1 + 1e-6


def test_compare_scores_methods_and_ready_made_estimates(run_path, est_path, tmp_path, capsys):
    from swarm_fg.core.estimate import SwarmEstimate
    from swarm_fg.metrics import evaluate

    rep = tmp_path / "rep"
    assert main(["compare", str(run_path), "--methods", "direct", "--estimates", str(est_path), "--report", str(rep), "--no-progress"]) == 0
    s = json.loads((rep / "summary.json").read_text())
    assert set(s["methods"]) == {"direct", "ukf"}
    # the ready-made estimate is scored exactly like any other
    run = read_log(run_path)
    m = evaluate(SwarmEstimate.from_pose_events("ukf", read_log(est_path).estimates["ukf"]), run.ground_truth)
    assert s["methods"]["ukf"]["mean_position_error_m"] == pytest.approx(m.mean_position_error_m, rel=1e-9)
    # 1.5x this run's 0.0248 m (the same 3-robot, 12 s flock, seeds 3-5: 0.0282, 0.0248, 0.0394 m)
    assert s["methods"]["ukf"]["status"] == "ok" and s["methods"]["ukf"]["mean_position_error_m"] < 0.037
    out = capsys.readouterr().out
    assert "| ukf | ok |" in out and "report.md" in out
    assert (rep / "report.md").exists() and (rep / "error_vs_time.png").exists()


def test_compare_bad_input_is_one_line_error(run_path, tmp_path, capsys):
    assert main(["compare", str(run_path), "--methods", "ukf,kalman", "--report", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "kalman" in err
    assert main(["compare", str(run_path), "--landmarks", "--methods", "direct", "--report", str(tmp_path / "r")]) == 2


def test_demo_runs_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--robots", "3", "--duration", "12", "--methods", "ukf,isam2,direct", "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "| isam2 | ok |" in text and "figures:" in text and "noise calibration:" in text
    s = json.loads((out / "report" / "summary.json").read_text())
    assert s["scenario"] == "flock" and set(s["methods"]) == {"ukf", "isam2", "direct"}
    assert (out / "run.mcap").exists() and (out / "report" / "trajectories.png").exists()
    # the factor graph ran with the calibration of the separate noise-test run, the UKF with the paper's
    from swarm_fg.calibration.files import load_calibration_file

    noise = load_calibration_file(out / "noise_calibration.toml").noise
    # within 1.5x either way of the calibrations of noise-test seeds 1001-1003 (the demo's is 1001):
    # sigma_range 0.0663, 0.0708, 0.0627 m; sigma_bearing 0.0205, 0.0188, 0.0200 rad
    assert 0.0627 / 1.5 < noise["sigma_range_m"] < 0.0708 * 1.5
    assert 0.0188 / 1.5 < noise["sigma_bearing_rad"] < 0.0205 * 1.5
    assert s["settings"]["estimator"]["sigma_range_m"] == pytest.approx(noise["sigma_range_m"])
    assert s["settings"]["estimator"]["huber_k"] == pytest.approx(noise["huber_k"])
    assert s["settings"]["ukf"]["sigma_range_m"] == pytest.approx(0.15)


def test_compare_takes_a_noise_calibration_as_settings(run_path, tmp_path):
    cal = tmp_path / "noise.toml"
    cal.write_text('format = "swarm_fg.calibration/1"\n[noise]\nsigma_range_m = 0.08\nhuber_k = 1.3\n'
                   'sigma_bearing_rad = 0.02\nsigma_range_gaussian_m = 0.14\nn_samples = 100\n')
    rep = tmp_path / "rep"
    assert main(["compare", str(run_path), "--methods", "batch", "--settings", str(cal), "--report", str(rep),
                 "--no-progress"]) == 0
    est = json.loads((rep / "summary.json").read_text())["settings"]["estimator"]
    assert (est["sigma_range_m"], est["huber_k"], est["sigma_bearing_rad"]) == (0.08, 1.3, 0.02)
    bad = tmp_path / "bad.toml"
    bad.write_text("[estimator]\nsigma_rnage_m = 0.1\n")
    assert main(["compare", str(run_path), "--methods", "batch", "--settings", str(bad), "--report", str(rep)]) == 2
    bad.write_text("[noise]\nsigma_range_m = -1\n")
    assert main(["compare", str(run_path), "--methods", "batch", "--settings", str(bad), "--report", str(rep)]) == 2


def test_compare_refuses_a_bad_settings_file_before_reading_the_log(run_path, tmp_path, monkeypatch, capsys):
    import swarm_fg.io.run

    def never(*a, **k):
        raise AssertionError("the log was read")

    monkeypatch.setattr(swarm_fg.io.run, "read_run", never)
    bad = tmp_path / "bad.toml"
    bad.write_text("[noise]\nsigma_range_m = nan\n")
    argv = ["compare", str(run_path), "--methods", "batch", "--settings", str(bad), "--report", str(tmp_path / "r")]
    assert main(argv) == 2
    assert "sigma_range_m" in capsys.readouterr().err
