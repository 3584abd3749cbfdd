"""Frequency reuse: candidate scoring, the max-mixture factor, and association on a small
ambiguous simulated run (correctness judged with the simulator's truth)."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from swarm_fg.core.events import Detection, Scan
from swarm_fg.graph.association import Associator, AmbiguousDetection, max_mixture_error, max_mixture_factor, score_candidates
from swarm_fg.solvers import EstimatorSettings


def test_score_candidates_closed_form() -> None:
    obs = np.array([0.0, 0.0, math.pi / 2])  # facing +y
    cands = {5: np.array([0.0, 0.5]), 7: np.array([0.5, 0.0]), 9: None}
    d2, prob = score_candidates(obs, cands, 0.5, 0.0, 0.1, 0.1, 0.0, 13.8)
    assert d2[5] == pytest.approx(0.0, abs=1e-12)
    # candidate 7 is at bearing -pi/2, range 0.5: d2 = (pi/2 / 0.1)^2
    assert d2[7] == pytest.approx((math.pi / 2 / 0.1) ** 2)
    assert math.isinf(d2[9])
    null = math.exp(-0.5 * 13.8)
    assert prob[5] == pytest.approx(1.0 / (1.0 + 2 * null + math.exp(-0.5 * d2[7])))
    assert sum(prob.values()) < 1.0  # the rest is the null hypothesis


def test_associator_decides_and_counts() -> None:
    a = Associator("gated", 0.1, 0.1)
    det = Detection(1.0, 0.5, 0.0, None, bin=1)
    a.add(AmbiguousDetection(1.0, 2, (5, 7), det))
    a.add(AmbiguousDetection(1.0, 2, (5, 7), Detection(1.0, 2.0, 2.5, None, bin=1)))  # fits nobody
    poses = {2: np.array([0.0, 0.0, math.pi / 2]), 5: np.array([0.0, 0.5, 0.0]), 7: np.array([0.5, 0.0, 0.0])}
    decs = a.resolve(2.0, lambda rid, t: poses.get(rid))
    assert [d.status for d in decs] == ["assigned", "rejected"]
    assert decs[0].target == 5 and decs[0].confidence > 0.99
    s = a.summary()
    assert s["assigned"] == 1 and s["rejected"] == 1 and s["waiting"] == 0


def test_associator_waits_for_unknown_observer() -> None:
    a = Associator("gated", 0.1, 0.1, max_wait_s=5.0)
    a.add(AmbiguousDetection(1.0, 2, (5, 7), Detection(1.0, 0.5, 0.0, None, bin=1)))
    assert a.resolve(2.0, lambda rid, t: None) == []
    assert [d.status for d in a.resolve(7.0, lambda rid, t: None)] == ["unresolved"]


def _right(x, d):
    p = gtsam.Pose2(*x).compose(gtsam.Pose2.Expmap(d))
    return np.array([p.x(), p.y(), p.theta()])


def test_max_mixture_picks_best_component_with_exact_jacobians() -> None:
    xa = np.array([0.1, -0.2, 0.4])
    good = np.array([0.1 + 0.5 * math.cos(0.7), -0.2 + 0.5 * math.sin(0.7), 1.0])  # bearing 0.3, range 0.5
    bad = np.array([-0.6, 0.4, 0.0])
    i, e, ha, hbs = max_mixture_error(xa, [bad, good], 0.5, 0.3, 0.15, 0.15, True)
    assert i == 1 and np.allclose(e, 0.0, atol=1e-12)
    assert np.allclose(hbs[0], 0.0)
    eps = 1e-6
    for k in range(3):
        d = np.zeros(3)
        d[k] = eps
        num_a = (max_mixture_error(_right(xa, d), [bad, good], 0.5, 0.3, 0.15, 0.15)[1]
                 - max_mixture_error(_right(xa, -d), [bad, good], 0.5, 0.3, 0.15, 0.15)[1]) / (2 * eps)
        num_b = (max_mixture_error(xa, [bad, _right(good, d)], 0.5, 0.3, 0.15, 0.15)[1]
                 - max_mixture_error(xa, [bad, _right(good, -d)], 0.5, 0.3, 0.15, 0.15)[1]) / (2 * eps)
        assert np.allclose(ha[:, k], num_a, atol=1e-7)
        assert np.allclose(hbs[1][:, k], num_b, atol=1e-7)
    # as a gtsam factor: zero error at the good hypothesis
    keys = [gtsam.symbol("x", i) for i in range(3)]
    v = gtsam.Values()
    for k, p in zip(keys, (xa, bad, good)):
        v.insert(k, gtsam.Pose2(*p))
    f = max_mixture_factor(keys[0], keys[1:], 0.5, 0.3, 0.15, 0.15, "none", 1.0)
    assert f.error(v) == pytest.approx(0.0, abs=1e-20)


@pytest.fixture(scope="module")
def reuse_run():
    from swarm_fg.sim import SimSettings, simulate
    from swarm_fg.core.run import RunLog

    sim = simulate(SimSettings("waypoints", 6, 40.0, seed=1, n_bins=3))
    truth = {}
    rows = iter(sim.truth["detections"])
    for e in sim.events:
        if isinstance(e, Scan):
            for d in e.detections:
                truth[id(d)] = next(rows)
    return sim, RunLog.from_events(sim.config, sim.events), truth


def test_given_mode_drops_ambiguous_detections(reuse_run) -> None:
    from swarm_fg.graph.builder import GraphBuilder

    sim, run, _ = reuse_run
    b = GraphBuilder(run.config, EstimatorSettings())
    for e in run.sensor_events():
        for t in b.due_ticks(e.t):
            b.tick(t)
        b.feed(e)
    b.finish_tick()
    assert b.counts["dropped_ambiguous_identity"] == b.counts["detections_total"] > 0
    assert b.connected_robots() == []


def test_gated_association_on_ambiguous_run(reuse_run) -> None:
    from swarm_fg.metrics import evaluate
    from swarm_fg.solvers.live import IncrementalSmoother

    sim, run, truth = reuse_run
    sm = IncrementalSmoother(run.config, EstimatorSettings(association="gated"))
    sm.feed_all(run.sensor_events())
    sm.finish()
    est = sm.causal_estimate()
    ok = wrong = 0
    for dec in sm.builder.associator.decisions:
        if dec.status in ("assigned", "placed"):
            tr = truth[id(dec.item.det)]
            if dec.target == int(tr["target"]) and not tr["self"]:
                ok += 1
            else:
                wrong += 1
    assert ok > 500
    assert ok / (ok + wrong) >= 0.98
    assert est.info["robots_not_placed"] == []
    # seeds 1-3 of this run: mean confidence 0.997, 0.995, 0.995; mean error 0.0118, 0.0123, 0.0100 m
    assert est.info["association"]["mean_confidence"] > 0.99
    assert evaluate(est, run.ground_truth).mean_position_error_m < 0.0185  # 1.5x the worst of seeds 1-3
