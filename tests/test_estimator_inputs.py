"""Bad values and orders in a run given through the API: dropped and counted, or one clear error."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from _core_synth import make_run
from swarm_fg.baseline.ukf import estimate_ukf
from swarm_fg.core.errors import InputError
from swarm_fg.metrics import evaluate
from swarm_fg.solvers import estimate_batch, estimate_live


def _spoil_detection(run, **bad):
    """The run with the first detection of its 5th scan given the values ``bad``."""
    scans = list(run.scans)
    s = scans[5]
    scans[5] = replace(s, detections=(replace(s.detections[0], **bad),) + s.detections[1:])
    return replace(run, scans=scans)


def _spoil_odometry(run, **bad):
    odo = list(run.odometry)
    odo[40] = replace(odo[40], **bad)
    return replace(run, odometry=odo)


@pytest.mark.parametrize("bad", [{"range_m": math.nan}, {"bearing_rad": math.inf}, {"t": math.nan}, {"range_m": 0.0}])
def test_an_invalid_detection_is_dropped_and_counted(bad):
    run, _ = make_run(n_robots=3, duration_s=12.0, seed=2, sigma_range_m=0.03, sigma_bearing_rad=0.02)
    spoiled = _spoil_detection(run, **bad)
    for estimate in (estimate_batch, estimate_live):
        ref, est = estimate(run), estimate(spoiled)
        assert est.info["counts"]["dropped_invalid"] == 1
        assert all(tr.cov is not None and np.isfinite(tr.poses).all() for tr in est.trajectories.values())
        # one detection fewer of ~200: spoiled / intact error over seeds 2-4 batch 1.04-1.14, live
        # 1.03-1.47 (a 1-5 mm solution moves by a fraction of a mm); 2.2 = 1.5x the worst ratio
        assert evaluate(est, run.ground_truth).mean_position_error_m < 2.2 * evaluate(ref, run.ground_truth).mean_position_error_m
    assert estimate_ukf(spoiled).info["dropped"]["invalid"] == 1


@pytest.mark.parametrize("bad", [{"v_mps": math.nan}, {"omega_radps": math.inf}])
def test_invalid_odometry_is_dropped_and_counted(bad):
    run, _ = make_run(n_robots=3, duration_s=12.0, seed=2, sigma_range_m=0.03, sigma_bearing_rad=0.02)
    spoiled = _spoil_odometry(run, **bad)
    for estimate in (estimate_batch, estimate_live):
        est = estimate(spoiled)
        assert est.info["counts"]["odometry_invalid"] == 1
        assert all(np.isfinite(tr.poses).all() for tr in est.trajectories.values())
    ukf = estimate_ukf(spoiled)
    assert ukf.info["odometry_invalid"] == 1 and all(np.isfinite(tr.poses).all() for tr in ukf.trajectories.values())


def test_streams_out_of_time_order_are_a_clear_error():
    run, _ = make_run(n_robots=3, duration_s=8.0, seed=2)
    by_robot = replace(run, odometry=sorted(run.odometry, key=lambda e: (e.robot, e.t)))
    with pytest.raises(InputError, match="not in time order"):
        estimate_batch(by_robot)
    scans_by_robot = replace(run, scans=sorted(run.scans, key=lambda s: (s.robot, s.t)))
    with pytest.raises(InputError, match="not in time order"):
        estimate_live(scans_by_robot)
    odo = list(run.odometry)
    own = [i for i, e in enumerate(odo) if e.robot == odo[0].robot]
    odo[own[3]], odo[own[4]] = odo[own[4]], odo[own[3]]
    with pytest.raises(InputError):
        estimate_live(replace(run, odometry=odo))


def test_the_ukf_stops_estimating_a_robot_whose_odometry_ended():
    run, _ = make_run(n_robots=3, duration_s=14.0, seed=2, end_times={2: 7.0})
    t_last = max(e.t for e in run.odometry if e.robot == 2)
    ukf = estimate_ukf(run)
    assert ukf.trajectories[2].t[-1] <= t_last + 1.5 + 1e-6
    assert ukf.trajectories[1].t[-1] > 13.0  # the others go on
