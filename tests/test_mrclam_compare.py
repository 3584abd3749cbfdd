"""A short window of dataset 6 through the whole comparison: import -> log -> UKF, iSAM2, batch.

The window (300-420 s) is outside the sensor model's calibration window (0-120 s); estimator
settings are the run's MRCLAM defaults. The run is deterministic, so each limit sits ~10 %
above the error measured on this window (the whole-run targets of issue 7, relative live <=
0.10 m / batch <= 0.06 m, landmark live <= 0.10 m / batch <= 0.075 m, are for 900 s; a cold-
started 120 s window weighs its first, unconverged seconds ~7x more). The odometry's timing,
which these errors hardly see, is checked by tests/test_mrclam_odometry.py.
"""

from __future__ import annotations

import math

import pytest

from _mrclam_synth import SHARED_MRCLAM
from swarm_fg.io.log import read_log, write_log
from swarm_fg.io.mrclam import MRCLAM_CALIBRATION_WINDOW_S, import_mrclam

pytestmark = pytest.mark.skipif(not (SHARED_MRCLAM / "Barcodes.dat").is_file(), reason="MRCLAM dataset 6 not present")

WINDOW = (300.0, 120.0)
#: mean position error limits, m (landmark: absolute; relative: aligned), ~1.1x what was measured
LIMITS = {
    # measured 0.1004 / 0.0634 / 0.144; batch 0.0692 without the landmark range-correlation model
    # (graph.correlation, MRCLAM default), so its limit sits between the two
    "landmark": {"isam2": 0.11, "batch": 0.066, "ukf": 0.16},
    "relative": {"isam2": 0.135, "batch": 0.102},  # measured 0.1234 / 0.0926 (UKF diverges: 0.271)
}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    assert WINDOW[0] >= MRCLAM_CALIBRATION_WINDOW_S[1]
    config, events, _ = import_mrclam(SHARED_MRCLAM, *WINDOW)
    path = tmp_path_factory.mktemp("mrclam") / "window.mcap"
    write_log(path, config, events, blocks=True)
    return read_log(path)


def _settings(run):
    from swarm_fg.solvers import EstimatorSettings

    return EstimatorSettings().with_overrides(**run.config.params["estimator_defaults"])


@pytest.mark.parametrize("mode", ["landmark", "relative"])
def test_factor_graph_errors_stay_at_the_measured_level_and_beat_the_ukf(run, mode):
    """iSAM2 and batch place all five robots within ~10 % of the error measured on this window,
    batch below live and live below the paper's UKF (in landmark mode the UKF, too, stays near
    its measured error)."""
    from swarm_fg.app.compare import compare_run

    cmp = compare_run(run, ("ukf", "isam2", "batch"), landmarks=(mode == "landmark"), estimator_settings=_settings(run))
    res = cmp.results
    err = {}
    for name in ("isam2", "batch"):
        assert res[name].status == "ok", res[name].message
        m = res[name].metrics
        assert set(m.robot_ids) == {1, 2, 3, 4, 5}
        err[name] = m.mean_absolute_position_error_m if mode == "landmark" else m.mean_position_error_m
        assert math.isfinite(err[name])
        assert err[name] <= LIMITS[mode][name], (mode, name, err[name])
    assert err["batch"] < err["isam2"]  # smoothing with the future beats the causal estimate
    # the paper's UKF runs too; diverged or not, it is reported, and the live factor graph beats it
    ukf = res["ukf"]
    assert ukf.status in ("ok", "diverged"), ukf.message
    u = ukf.metrics.mean_absolute_position_error_m if mode == "landmark" else ukf.metrics.mean_position_error_m
    assert err["isam2"] < u
    if mode == "landmark":
        assert u <= LIMITS[mode]["ukf"], u
    if mode == "relative":
        # the MRCLAM defaults switch on the online odometry-scale loop (swarm_fg.solvers.odomcal):
        # every robot's scales are estimated and stay within bounds (120 s from a cold start is
        # too short for them to settle: on the whole run they do, see docs/mrclam.md)
        info = res["isam2"].estimate.info["odometry_scale_online"]
        final = info["final"]
        assert set(final) == {1, 2, 3, 4, 5}
        assert all(0.8 <= a <= 1.2 and 0.8 <= b <= 1.2 for a, b in final.values())
        assert {row[1] for row in info["history"]} == {1, 2, 3, 4, 5}


def test_direct_initialisation_mid_run_places_only_robots_their_own_detections_determine(run):
    """At 300 s the first scans pin robots 3 and 5 only through robot 2, whose heading they leave
    free: the graph must not take 3 and 5 before robot 2's detections can join them (iSAM2 then
    fails, indeterminate); every robot is placed later."""
    from dataclasses import replace

    from swarm_fg.solvers import estimate_live

    s = replace(_settings(run), use_landmarks=False, initializer="direct", odometry_scale_online=False)
    short = type(run)(config=run.config, odometry=[o for o in run.odometry if o.t < 40.0],
                      scans=[sc for sc in run.scans if sc.t < 40.0])
    est = estimate_live(short, s)
    assert set(est.trajectories) == {1, 2, 3, 4, 5}


def test_compact_detections_wait_for_joined_robots_to_settle():
    """Dataset 6's first seconds, relative mode: robot 3 joins on detections of robot 1 alone,
    which the compact form (target heading frozen) cannot tie down; compact detections start a
    few seconds (compact_settle_s) after both robots joined, so the live tracker runs through and agrees with
    the exact keyframe form."""
    from swarm_fg.core.run import RunLog
    from swarm_fg.metrics import evaluate
    from swarm_fg.solvers import EstimatorSettings, estimate_live

    config, events, _ = import_mrclam(SHARED_MRCLAM, 0.0, 40.0)
    run = RunLog.from_events(config, events)
    base = EstimatorSettings().with_overrides(**config.params["estimator_defaults"]).with_overrides(
        use_landmarks=False, initializer="direct", odometry_scale_online=False)
    from swarm_fg.core.events import GroundTruth

    truth = [e for e in events if isinstance(e, GroundTruth)]
    err = {}
    for factor in ("compact", "keyframe"):
        est = estimate_live(run, base.with_overrides(detection_factor=factor))
        assert set(est.trajectories) == {1, 2, 3, 4, 5}
        err[factor] = evaluate(est, truth).mean_position_error_m
    assert err["keyframe"] < 0.07, err  # measured 0.0636 m
    assert abs(err["compact"] - err["keyframe"]) < 0.1 * err["keyframe"], err  # measured 0.0610 vs 0.0636 m (4 %)
