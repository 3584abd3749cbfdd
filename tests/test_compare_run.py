"""The comparison on a short simulated log: every method scored, thresholds, failures shown."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from swarm_fg.app.compare import METHODS, compare_run, detection_census, estimate_direct_rounds, parse_methods
from swarm_fg.core.errors import InputError
from swarm_fg.core.estimate import RobotTrajectory, SwarmEstimate
from swarm_fg.io.log import read_log, write_log
from swarm_fg.core.run import RunLog

pytest.importorskip("swarm_fg.sim")
from swarm_fg.sim import SimSettings, simulate  # noqa: E402


@pytest.fixture(scope="module")
def short_log(tmp_path_factory) -> RunLog:
    sim = simulate(SimSettings("flock", 4, 30.0, seed=2))
    path = tmp_path_factory.mktemp("cmp") / "run.mcap"
    write_log(path, sim.config, sim.events)
    return read_log(path)


@pytest.fixture(scope="module")
def comparison(short_log):
    return compare_run(short_log, METHODS)


def test_every_method_is_scored_below_thresholds(comparison):
    s = comparison.summary()
    assert list(s["methods"]) == list(METHODS) and s["mode"] == "relative"
    for name, d in s["methods"].items():
        assert d["status"] == "ok", (name, d["message"])
        for key in ("mean_position_error_m", "rmse_position_error_m", "p95_position_error_m", "mean_heading_error_rad", "runtime_s"):
            assert d[key] is not None and d[key] >= 0.0, (name, key)
        assert d["rmse_position_error_m"] >= d["mean_position_error_m"]
        assert "mean_absolute_position_error_m" not in d
    m = s["methods"]
    # this run (seed 2) with compare's defaults (the paper's sigmas for every method; batch
    # re-solves with sigmas fitted to its own residuals, the live tracker re-fits them as it goes);
    # errors at most 1.5x and NEES within 1.5x either way of what was measured on it. The same run
    # over seeds 1-5 (mean error m, NEES; the default Cauchy kernel): isam2 0.0100/0.24,
    # 0.0075/0.42, 0.0176/4.61, 0.0111/0.25, 0.0120/0.34; batch 0.0119/1.99, 0.0116/5.63,
    # 0.0062/1.86, 0.0048/1.28, 0.0045/0.66 (the learned sigmas cost
    # batch accuracy on seeds 1 and 2 of this 30 s run: 0.0050 and 0.0030 with the paper's; over
    # eight 60 s runs they gain on every one, tests/test_sigma_learning.py); ukf 0.0160/1.26,
    # 0.0208/3.39, 0.0343/7.64, 0.0349/6.10, 0.0203/3.67; direct 0.0342-0.0414
    for name, err, nees in (("isam2", 0.0075, 0.422), ("batch", 0.0116, 5.63), ("ukf", 0.0208, 3.385),
                            ("direct", 0.0342, None)):
        assert m[name]["mean_position_error_m"] < 1.5 * err, (name, m[name]["mean_position_error_m"])
        if nees is None:
            assert m[name]["nees_mean"] is None  # direct estimation gives no covariance
        else:
            assert nees / 1.5 < m[name]["nees_mean"] < 1.5 * nees, (name, m[name]["nees_mean"])
    # the smoothers beat the UKF: error ratio at most 1.5x the one measured here (batch/ukf 0.56,
    # isam2/ukf 0.36; over seeds 1-5 batch 0.14-0.74, isam2 0.32-0.62)
    assert m["batch"]["mean_position_error_m"] < 0.84 * m["ukf"]["mean_position_error_m"]
    assert m["isam2"]["mean_position_error_m"] < 0.54 * m["ukf"]["mean_position_error_m"]
    assert s["initialisation"]["status"] == "ok"
    # the factor graph starts from the same direct estimate as the UKF
    assert s["settings"]["estimator"]["initializer"] == "direct"
    assert s["detections"]["self"] > 0 and s["detections"]["robot_to_robot"] > 0
    json.dumps(s)  # JSON-able as written


def test_failed_and_diverged_methods_are_shown_not_hidden(short_log, monkeypatch):
    import swarm_fg.app.compare as compare

    def broken(run, settings=None):
        raise RuntimeError("Indeterminant linear system detected")

    monkeypatch.setattr(compare, "estimate_batch", broken)
    truth_t = np.array([g.t for g in short_log.ground_truth if g.robot == short_log.config.robot_ids[0]])
    wild = {rid: RobotTrajectory(rid, truth_t, np.column_stack([np.random.default_rng(rid).normal(0, 5, (len(truth_t), 2)), np.zeros(len(truth_t))]))
            for rid in short_log.config.robot_ids}
    c = compare_run(short_log, ("batch", "direct"), estimates={"wild": SwarmEstimate("wild", wild)})
    assert c.results["batch"].status == "failed" and "Indeterminant" in c.results["batch"].message
    assert c.results["wild"].status == "diverged" and "p95" in c.results["wild"].message
    assert c.results["direct"].status == "ok"
    s = c.summary()
    assert s["methods"]["batch"]["mean_position_error_m"] is None


def test_direct_rounds_are_dated_at_round_ends(short_log):
    est = estimate_direct_rounds(short_log)
    assert est.info["rounds"] >= 25 and est.info["ok"] >= 0.8 * est.info["rounds"]
    t = next(iter(est.trajectories.values())).t
    assert np.all(np.diff(t) > 0.9 * est.info["round_s"] - 1e-9)


def test_inputs_are_checked(short_log):
    with pytest.raises(InputError):
        parse_methods("ukf,kalman")
    assert parse_methods(" ukf , batch ") == ("ukf", "batch")
    with pytest.raises(InputError):
        compare_run(short_log, ("ukf",), landmarks=True)  # no anchors in this run
    no_truth = RunLog(short_log.config, short_log.odometry, short_log.scans, [])
    with pytest.raises(InputError, match="no ground truth"):
        compare_run(no_truth, ("direct",), require_truth=True)
    unscored = compare_run(no_truth, ("direct",))  # estimated, reported without scores
    assert unscored.results["direct"].status == "unscored" and unscored.results["direct"].metrics is None
    census = detection_census(short_log, use_landmarks=False)
    assert census["total"] == sum(len(s.detections) for s in short_log.scans)
    assert census["total"] == sum(v for k, v in census.items() if k != "total")


def test_report_files_and_table(comparison, tmp_path):
    from swarm_fg.viz.report import FIGURES, markdown_table, write_report

    paths = write_report(comparison, tmp_path / "rep")
    s = json.loads(paths["summary"].read_text())
    assert set(s["methods"]) == set(METHODS)
    for f in FIGURES:
        assert (tmp_path / "rep" / f).stat().st_size > 5000
    md = paths["report"].read_text()
    assert "| ukf | ok |" in md and "error_vs_time.png" in md
    table = markdown_table(s)
    assert table.count("\n") == 1 + len(METHODS)
    ukf = s["methods"]["ukf"]["mean_position_error_m"]
    assert f"{ukf:.3f}" in table
    assert math.isfinite(ukf)
