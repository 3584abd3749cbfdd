"""``swarm-fg export`` and ``compare --estimates`` on TUM / CSV files: a round trip gives the same
scores as the log, evo's TUM reader takes the files, and rows that cannot be matched are named."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from swarm_fg.cli.main import main
from swarm_fg.io.log import read_log, write_log

pytest.importorskip("swarm_fg.sim")
from swarm_fg.sim import SimSettings, simulate  # noqa: E402

SCORES = ("mean_position_error_m", "rmse_position_error_m", "p95_position_error_m")


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """A 3-robot run, and one log holding it with its ukf and batch estimates."""
    d = tmp_path_factory.mktemp("export")
    sim = simulate(SimSettings("flock", 3, 12.0, seed=4))
    run = d / "run.mcap"
    write_log(run, sim.config, sim.events)
    assert main(["ukf", str(run), "--out", str(d / "ukf.mcap"), "--no-progress"]) == 0
    assert main(["batch", str(run), "--out", str(d / "batch.mcap"), "--no-progress"]) == 0
    est = [e for p in ("ukf.mcap", "batch.mcap") for evs in read_log(d / p).estimates.values() for e in evs]
    full = d / "full.mcap"
    write_log(full, sim.config, [*sim.events, *est])
    return d, run, full


def _summary(rep) -> dict:
    return json.loads((rep / "summary.json").read_text())["methods"]


def test_export_writes_every_channel_and_truth(logs, capsys):
    d, _run, full = logs
    assert main(["export", str(full), "--tum", str(d / "tum"), "--csv", str(d / "csv")]) == 0
    names = sorted(p.name for p in (d / "tum").iterdir())
    ids = read_log(full).config.robot_ids
    assert names == sorted(f"{m}_robot{r}.tum" for m in ("batch", "truth", "ukf") for r in ids)
    assert sorted(p.name for p in (d / "csv").iterdir()) == [n[:-3] + "csv" for n in names]
    head = (d / "csv" / f"ukf_robot{ids[0]}.csv").read_text().splitlines()
    assert head[0].startswith("t_s,robot,x_m,y_m,theta_rad,cov_xx") and all(head[1].split(","))  # covariance given
    assert "export: truth: 3 robots" in capsys.readouterr().out
    # --method picks channels; an unknown one is refused in one line
    assert main(["export", str(full), "--tum", str(d / "only"), "--method", "truth"]) == 0
    assert {p.name.split("_")[0] for p in (d / "only").iterdir()} == {"truth"}
    assert main(["export", str(full), "--tum", str(d / "x"), "--method", "kalman"]) == 2
    assert "holds no 'kalman' estimate" in capsys.readouterr().err
    assert main(["export", str(full)]) == 2


def test_round_trip_scores_match_the_log(logs, tmp_path):
    d, run, full = logs
    assert main(["export", str(full), "--tum", str(tmp_path / "tum"), "--csv", str(tmp_path / "csv")]) == 0
    assert main(["compare", str(run), "--methods", "none", "--estimates", str(full), "--report", str(tmp_path / "r0"),
                 "--no-progress"]) == 0
    assert main(["compare", str(run), "--methods", "none", "--estimates", str(tmp_path / "tum"), str(tmp_path / "csv"),
                 "--report", str(tmp_path / "r1"), "--no-progress"]) == 0
    ref, got = _summary(tmp_path / "r0"), _summary(tmp_path / "r1")
    assert set(got) == {"ukf", "batch", "ukf@csv", "batch@csv"}  # truth_robot<id> files are not estimates
    for m in ("ukf", "batch"):
        for name in (m, f"{m}@csv"):
            assert got[name]["status"] == "ok"
            for k in SCORES:
                assert got[name][k] == pytest.approx(ref[m][k], abs=1e-6)
            assert got[name]["mean_heading_error_rad"] == pytest.approx(ref[m]["mean_heading_error_rad"], abs=1e-6)
        # the CSV carries the covariance: the same NEES; TUM has none
        assert got[f"{m}@csv"]["nees_mean"] == pytest.approx(ref[m]["nees_mean"], rel=1e-5)
        assert got[m]["nees_mean"] is None


def _evo_read_tum(path):
    """evo's ``file_interface.read_tum_trajectory_file`` (evo 1.x) and the checks of its
    ``PoseTrajectory3D``: space-separated rows of 8 numbers, '#' comments, increasing stamps,
    unit quaternions stored x y z w."""
    rows = [ln.split(" ") for ln in path.read_text().splitlines() if ln and not ln.startswith("#")]
    assert rows and all(len(r) == 8 for r in rows), "TUM trajectory files must have 8 entries per row"
    mat = np.array(rows).astype(float)
    stamps, xyz, quat = mat[:, 0], mat[:, 1:4], np.roll(mat[:, 4:], 1, axis=1)  # w x y z
    assert np.all(np.diff(stamps) > 0), "timestamps are not monotonically increasing"
    assert np.allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-9)
    return stamps, xyz, quat


def test_evo_reads_an_exported_truth_estimate_pair(logs, tmp_path):
    d, _run, full = logs
    assert main(["export", str(full), "--tum", str(tmp_path)]) == 0
    rid = read_log(full).config.robot_ids[0]
    ref = _evo_read_tum(tmp_path / f"truth_robot{rid}.tum")
    est = _evo_read_tum(tmp_path / f"batch_robot{rid}.tum")
    # evo_ape associates stamps within 0.01 s: every estimate time has a truth sample
    near = np.abs(est[0][:, None] - ref[0][None, :]).min(axis=1)
    assert np.all(near < 0.01)
    # the heading comes back from the quaternion
    log = read_log(full)
    b = sorted((e for e in log.estimates["batch"] if e.robot == rid), key=lambda e: e.t)
    yaw = 2 * np.arctan2(est[2][:, 3], est[2][:, 0])
    assert np.allclose(np.angle(np.exp(1j * (yaw - [e.theta_rad for e in b]))), 0, atol=1e-9)
    try:
        from evo.tools import file_interface
    except ImportError:
        return  # evo is not a dependency: the reader above is its format
    traj = file_interface.read_tum_trajectory_file(str(tmp_path / f"batch_robot{rid}.tum"))
    assert traj.num_poses == len(b)


def test_unix_times_and_unmatched_rows(logs, tmp_path, capsys):
    d, run, full = logs
    log = read_log(run)
    assert main(["export", str(full), "--csv", str(tmp_path / "csv"), "--method", "batch"]) == 0
    epoch = 1.7e9
    cfg = replace(log.config, params={**log.config.params, "epoch_unix_s": epoch})
    run_u = tmp_path / "run_unix.mcap"
    write_log(run_u, cfg, [*log.odometry, *log.scans, *log.ground_truth])
    # one CSV of all robots in Unix time, plus rows that match nothing
    lines = []
    for f in sorted((tmp_path / "csv").iterdir()):
        rows = f.read_text().splitlines()
        lines += rows[1:]
        header = rows[0]
    out = [header]
    for ln in lines:
        v = ln.split(",")
        v[0] = f"{float(v[0]) + epoch:.6f}"
        out.append(",".join(v))
    out.append(",".join([f"{epoch + 500:.6f}", str(log.config.robot_ids[0]), "0", "0", "0"] + [""] * 9))
    out.append(",".join([f"{epoch + 1:.6f}", "99", "0", "0", "0"] + [""] * 9))
    (tmp_path / "mine.csv").write_text("\n".join(out) + "\n")
    capsys.readouterr()
    assert main(["compare", str(run_u), "--methods", "none", "--estimates", str(tmp_path / "mine.csv"),
                 "--estimate-time", "unix", "--report", str(tmp_path / "r"), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "mine: 2 of" in text and "robot 99: 1 rows (not a robot of the run)" in text
    assert "outside the run's time" in text
    assert main(["compare", str(run), "--methods", "none", "--estimates", str(full), "--report", str(tmp_path / "r0"),
                 "--no-progress"]) == 0
    got, ref = _summary(tmp_path / "r")["mine"], _summary(tmp_path / "r0")["batch"]
    for k in SCORES:
        assert got[k] == pytest.approx(ref[k], abs=1e-6)
    # Unix times on a run that states no epoch, and run times read as Unix: refused in one line
    capsys.readouterr()
    assert main(["compare", str(run), "--methods", "none", "--estimates", str(tmp_path / "mine.csv"),
                 "--estimate-time", "unix", "--report", str(tmp_path / "r2"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "epoch_unix_s" in err
    assert main(["compare", str(run), "--methods", "none", "--estimates", str(tmp_path / "mine.csv"),
                 "--report", str(tmp_path / "r3"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--estimate-time unix" in err


def test_bad_trajectory_files_are_one_line_errors(logs, tmp_path, capsys):
    _d, run, _full = logs
    cases = {"a_robot1.tum": "1 2 3\n", "b.tum": "0 0 0 0 0 0 0 1\n", "c.csv": "t_s,x_m,y_m,theta_rad\n0,0,0,0\n",
             "d_robot2.csv": "t_s,x_m,y_m\n0,0,0\n", "e_robot2.csv": "t_s,x_m,y_m,theta_rad\n0,nan,0,0\n",
             "f_robot2.csv": "t_s,x_m,y_m,theta_rad\n0,x,0,0\n"}
    for name, text in cases.items():
        (tmp_path / name).write_text(text)
        capsys.readouterr()
        assert main(["compare", str(run), "--methods", "none", "--estimates", str(tmp_path / name),
                     "--report", str(tmp_path / "r"), "--no-progress"]) == 2, name
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and name in err, (name, err)


def test_self_calibration_scales_are_exported(logs, tmp_path, capsys):
    _d, run, _full = logs
    est = tmp_path / "sc.mcap"
    assert main(["batch", str(run), "--out", str(est), "--self-calibrate", "both", "--no-progress"]) == 0
    info = read_log(est).config.params["self_calibration"]["batch"]
    assert main(["export", str(est), "--csv", str(tmp_path / "csv")]) == 0
    rows = (tmp_path / "csv" / "batch_scales.csv").read_text().splitlines()
    assert rows[0] == "robot,quantity,value,sigma"
    ids = read_log(run).config.robot_ids
    assert len(rows) == 1 + 3 * len(ids)  # range, forward and angular odometry scale per robot
    r, q, v, s = rows[1].split(",")
    assert q == "range_scale" and float(v) == pytest.approx(info["range_scale"][r][0], rel=1e-8)
    # the scales file beside the trajectories is no estimate to score
    assert main(["compare", str(run), "--methods", "none", "--estimates", str(tmp_path / "csv"),
                 "--report", str(tmp_path / "r"), "--no-progress"]) == 0
    assert set(_summary(tmp_path / "r")) == {"batch"}
