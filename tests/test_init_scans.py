"""initialize_from_scans: the earliest window of scans that determines the swarm."""

from __future__ import annotations

import numpy as np
import pytest

from swarm_fg.core.errors import InputError
from swarm_fg.core.events import Detection, GroundTruth, Landmark, RobotInfo, RunConfig, Scan
from swarm_fg.init import initialize_from_scans, observations_from_scans
from swarm_fg.init.cases import observe, random_poses
from swarm_fg.init.se2 import compose, inverse
from swarm_fg.metrics.alignment import aligned_position_errors


def _config(ids: tuple[int, ...], landmarks: tuple[Landmark, ...] = ()) -> RunConfig:
    return RunConfig(robots=tuple(RobotInfo(i, bin=k) for k, i in enumerate(ids)), landmarks=landmarks)


def _scans(poses: np.ndarray, ids: tuple[int, ...], t0: float, period: float = 0.2) -> list[Scan]:
    """One scan per robot, in id order, ``period`` apart, with exact detections."""
    obs = observe(poses, ids)
    out = []
    for k, rid in enumerate(ids):
        t = t0 + k * period
        dets = tuple(Detection(t - 0.1, o.range_m, o.bearing_rad, o.target, bin=ids.index(o.target)) for o in obs if o.observer == rid)
        out.append(Scan(t, rid, dets))
    return out


def test_window_ends_at_the_first_scan_that_determines_everyone() -> None:
    rng = np.random.default_rng(1)
    ids = (2, 3, 4, 5)
    poses = random_poses(rng, 4, 1.0)
    lm = Landmark(50, 0.3, 0.3)
    scans = _scans(poses, ids, t0=10.0)
    # noise the robots would also report: a self-detection, a landmark, an unidentified peak
    scans[0] = Scan(scans[0].t, 2, scans[0].detections + (Detection(9.9, 0.05, 0.2, 2), Detection(9.9, 0.4, 1.0, 50), Detection(9.9, 0.7, -1.0, None)))
    scans += _scans(poses, ids, t0=11.0)  # a second round, not needed
    t_ref, res = initialize_from_scans(_config(ids, (lm,)), scans)
    assert res.status == "ok" and t_ref == pytest.approx(10.6)  # the 4th robot's first scan
    assert res.n_self_detections == 1 and res.n_observations == 12
    est = np.array([res.poses[i] for i in ids])
    np.testing.assert_allclose(est, compose(inverse(poses[0]), poses), atol=1e-9)
    assert len(observations_from_scans(_config(ids, (lm,)), scans)) == 24


def test_robot_never_seen_does_not_hold_the_others_back() -> None:
    # robot 9 is in the registry but neither sees nor is seen: the first round that determines 1-3 is used
    # (before, the whole 10 s window was waited for and blended), and 9 is listed unconstrained
    rng = np.random.default_rng(2)
    ids = (1, 2, 3)
    poses = random_poses(rng, 3, 1.0)
    scans = _scans(poses, ids, t0=0.0) + _scans(poses, ids, t0=5.0) + _scans(poses, ids, t0=20.0)
    config = _config(ids + (9,))
    t_ref, res = initialize_from_scans(config, scans, max_window_s=10.0)
    assert res.status == "under_determined" and res.unconstrained == (9,) and "[9] neither saw" in res.message
    assert t_ref == pytest.approx(0.4)  # the third robot's first scan
    assert set(res.poses) == set(ids)
    np.testing.assert_allclose(np.array([res.poses[i] for i in ids]), compose(inverse(poses[0]), poses), atol=1e-9)


def test_robot_seen_only_late_in_the_window_is_still_waited_for() -> None:
    rng = np.random.default_rng(2)
    ids = (1, 2, 3, 4)
    poses = random_poses(rng, 4, 1.0)
    early = [s for s in _scans(poses, ids, t0=0.0) if s.robot != 4]
    early = [Scan(s.t, s.robot, tuple(d for d in s.detections if d.target != 4)) for s in early]
    scans = early + _scans(poses, ids, t0=5.0)
    t_ref, res = initialize_from_scans(_config(ids), scans, max_window_s=10.0)
    assert res.status == "ok" and t_ref == pytest.approx(5.6)


def test_no_scans_is_an_input_error() -> None:
    with pytest.raises(InputError):
        initialize_from_scans(_config((1, 2)), [])
    with pytest.raises(InputError):
        initialize_from_scans(_config((1, 2)), [Scan(0.0, 1)], max_window_s=-1.0)


def test_simulated_static_swarm_noise_free_is_recovered() -> None:
    sim = pytest.importorskip("swarm_fg.sim")
    res = sim.simulate(sim.SimSettings(scenario="static", robots=5, duration_s=4.0, seed=3, noise=False))
    scans = [e for e in res.events if isinstance(e, Scan)]
    truth = {}
    for e in res.events:
        if isinstance(e, GroundTruth):
            truth.setdefault(e.robot, np.array([e.x_m, e.y_m, e.theta_rad]))
    t_ref, out = initialize_from_scans(res.config, scans)
    # one round suffices: measured 0.34..0.72 s after the first scan over SimSettings seeds 3, 1, 2, 4, 5
    assert out.status == "ok" and t_ref - scans[0].t < 1.1
    ids = res.config.robot_ids
    pos, head = aligned_position_errors(np.array([out.poses[i] for i in ids]), np.array([truth[i] for i in ids]))
    assert pos.max() < 1e-12 and head.max() < 1e-12  # rounding: measured <= 8.9e-16 over seeds 3, 1, 2, 4, 5
