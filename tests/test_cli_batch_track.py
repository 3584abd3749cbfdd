"""Smoke tests of ``swarm-fg batch`` and ``swarm-fg track --replay`` on a small synthetic log."""

from __future__ import annotations

import math

import numpy as np
import pytest

from _core_synth import make_run
from swarm_fg.cli.main import main
from swarm_fg.io.export import read_tum
from swarm_fg.io.log import read_log, write_log


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    run, truth = make_run(3, 8.0, seed=21, sigma_range_m=0.02, sigma_bearing_rad=0.02)
    path = tmp_path_factory.mktemp("cli") / "run.mcap"
    write_log(path, run.config, list(run.all_events()))
    return path, run


def test_batch_writes_estimates_csv_and_tum(run_file, tmp_path, capsys):
    path, run = run_file
    out = tmp_path / "est.mcap"
    assert (
        main(
            [
                "batch",
                str(path),
                "--out",
                str(out),
                "--csv",
                str(tmp_path / "csv"),
                "--tum",
                str(tmp_path / "tum"),
                "--no-progress",
            ]
        )
        == 0
    )
    line = capsys.readouterr().out.splitlines()[0]
    assert line.startswith("batch: 3 robots,") and "keyframes" in line and "factors" in line and "runtime" in line
    est = read_log(out)
    assert est.config.robot_ids == run.config.robot_ids
    poses = est.estimates["batch"]
    assert len(poses) == 3 * 9 and all(len(p.cov) == 9 for p in poses)
    rows = (tmp_path / "csv" / "batch.csv").read_text().splitlines()
    assert rows[0].startswith("t_s,robot,x_m,y_m,theta_rad,cov_xx") and len(rows) == 1 + len(poses)
    tum = read_tum(tmp_path / "tum" / "batch_robot2.tum")
    mine = sorted((p for p in poses if p.robot == 2), key=lambda p: p.t)
    assert len(tum) == len(mine)
    for (t, x, y, th), p in zip(tum, mine):
        assert t == pytest.approx(p.t, abs=1e-6) and x == pytest.approx(p.x_m, abs=1e-6)
        assert math.remainder(th - p.theta_rad, 2 * math.pi) == pytest.approx(0.0, abs=1e-6)


def test_track_replay_writes_the_causal_estimate(run_file, tmp_path, capsys):
    path, _ = run_file
    out = tmp_path / "live.mcap"
    assert main(["track", "--replay", str(path), "--out", str(out), "--no-progress"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("track:"))
    assert line.startswith("track: 3 robots,") and "latency median" in line and "p95" in line
    live = read_log(out).estimates["isam2"]
    assert len(live) >= 3 * 5
    times = sorted({p.t for p in live})
    assert np.all(np.diff(times) > 0.5)  # one set of poses per keyframe update


def test_track_fixed_lag_and_settings_file(run_file, tmp_path, capsys):
    path, _ = run_file
    cfg = tmp_path / "est.toml"
    cfg.write_text('[estimator]\nsigma_range_m = 0.05\nrobust = "cauchy"\n')
    assert main(["track", "--replay", str(path), "--fixed-lag", "3", "--settings", str(cfg), "--no-progress"]) == 0
    assert "3 robots" in capsys.readouterr().out


def test_track_defaults_to_a_fixed_lag_live_and_the_full_smoother_on_replay(run_file, capsys):
    """A live session (--port) gets the bounded 3 s lag unless --full; a replay of a finite recording
    gets the full smoother unless --fixed-lag."""
    import argparse

    from swarm_fg.cli.track import track_lag_s
    from swarm_fg.solvers import EstimatorSettings

    def live(**kw):
        return argparse.Namespace(**{"fixed_lag": None, "full": False, "replay": None, "port": "/dev/x", **kw})

    s = EstimatorSettings()
    assert track_lag_s(live(), s) == 3.0
    assert track_lag_s(live(full=True), s) is None
    assert track_lag_s(live(), s.with_overrides(keyframe_interval_s=2.0)) == 4.0  # at least two keyframe intervals
    assert track_lag_s(live(fixed_lag=5.0), s) == 5.0
    path, _ = run_file
    assert main(["track", "--replay", str(path), "--no-progress"]) == 0
    assert "full smoother," in capsys.readouterr().out
    assert main(["track", "--replay", str(path), "--fixed-lag", "3", "--no-progress"]) == 0
    assert "fixed lag 3 s," in capsys.readouterr().out
    assert main(["track", "--replay", str(path), "--full", "--fixed-lag", "3", "--no-progress"]) == 2
    assert "not allowed with" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, code",
    [
        (["track"], 2),
        (["track", "--replay", "x.mcap", "--port", "/dev/ttyUSB9"], 2),
        (["batch", "/nonexistent/run.mcap", "--out", "e.mcap"], 2),
        (["track", "--port", "/dev/ttyUSB9"], 2),
    ],
)
def test_bad_invocations_fail_with_one_line(argv, code, capsys):
    assert main(argv) == code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error" in err[0]


def test_bad_settings_file_is_a_config_error(run_file, tmp_path, capsys):
    path, _ = run_file
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[estimator]\nrobust = "welsch"\n')
    assert main(["batch", str(path), "--out", str(tmp_path / "e.mcap"), "--settings", str(cfg)]) == 2
    assert "robust" in capsys.readouterr().err


def test_target_grid_flag(run_file, tmp_path, capsys):
    import argparse

    from swarm_fg.cli.batch import estimator_settings

    assert estimator_settings(argparse.Namespace(target_grid=0.5)).detections.target_pose_grid_s == 0.5
    assert (
        estimator_settings(argparse.Namespace()).detections.target_pose_grid_s is None
    )  # auto: 0.5 s live, 0 in batch
    path, _ = run_file
    assert main(["track", "--replay", str(path), "--fixed-lag", "3", "--target-grid", "0.5", "--no-progress"]) == 0
    assert "3 robots" in capsys.readouterr().out
    assert main(["batch", str(path), "--out", str(tmp_path / "e.mcap"), "--target-grid", "-1"]) == 2
    assert "--target-grid: must be >= 0" in capsys.readouterr().err
