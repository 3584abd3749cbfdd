"""Runs without ground truth are runs: an MRCLAM folder without its RobotN_Groundtruth.dat files
imports (saying so), the estimators and export run on it, compare reports the estimates
unscored, or refuses in one line with --require-truth."""

from __future__ import annotations

import json

import pytest

from swarm_fg.cli.main import main
from swarm_fg.io.log import read_log

from _mrclam_synth import write_run


@pytest.fixture(scope="module")
def no_truth(tmp_path_factory):
    d = tmp_path_factory.mktemp("notruth")
    folder = write_run(d / "run", duration_s=20.0)
    for k in range(1, 6):
        (folder / f"Robot{k}_Groundtruth.dat").unlink()
    return d, folder


def test_import_says_it_has_no_truth(no_truth, capsys):
    d, folder = no_truth
    assert main(["import", "mrclam", str(folder), "--out", str(d / "run.mcap"), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "no ground truth" in out and "Robot1_Groundtruth.dat" in out
    log = read_log(d / "run.mcap")
    assert not log.ground_truth and log.odometry and log.scans
    assert log.config.params["truth_missing"] == [1, 2, 3, 4, 5]


def test_estimators_export_and_compare_run_without_truth(no_truth, tmp_path, capsys):
    d, folder = no_truth
    run = d / "run.mcap"
    if not run.exists():
        assert main(["import", "mrclam", str(folder), "--out", str(run), "--no-progress"]) == 0
    assert main(["batch", str(folder), "--out", str(tmp_path / "b.mcap"), "--no-progress"]) == 0
    assert main(["track", "--replay", str(run), "--out", str(tmp_path / "t.mcap"), "--no-progress"]) == 0
    assert main(["ukf", str(run), "--out", str(tmp_path / "u.mcap"), "--no-progress", "--landmarks"]) == 0
    assert main(["export", str(tmp_path / "t.mcap"), "--tum", str(tmp_path / "tum"), "--csv", str(tmp_path / "csv")]) == 0
    assert not any(p.name.startswith("truth") for p in (tmp_path / "tum").iterdir())
    capsys.readouterr()
    assert main(["compare", str(run), "--methods", "batch", "--landmarks", "--estimates",
                 str(tmp_path / "tum"), "--report", str(tmp_path / "rep"), "--no-progress"]) == 0
    s = json.loads((tmp_path / "rep" / "summary.json").read_text())["methods"]
    assert set(s) == {"batch", "isam2"}  # the UKF's log holds no poses on this short synthetic run
    assert not read_log(tmp_path / "u.mcap").estimates.get("ukf")
    for m in s.values():
        assert m["status"] == "unscored" and m["mean_position_error_m"] is None
    assert "not scored" in capsys.readouterr().out
    assert main(["compare", str(run), "--methods", "ukf", "--landmarks", "--require-truth",
                 "--report", str(tmp_path / "rep2"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no ground truth" in err[0]
