"""Rigidity check of direct estimation: which robots one round of observations pins down."""

from __future__ import annotations

import math

import numpy as np

from swarm_fg.init import RelObservation, direct_estimate
from swarm_fg.init.cases import observe, random_poses, reference_free_robots
from swarm_fg.init.rigidity import paper_count_ok, rigid_bodies
from swarm_fg.init.se2 import compose, inverse
from swarm_fg.init.types import observation_arrays


def _rb(p: np.ndarray, i: int, j: int) -> tuple[float, float]:
    dx, dy = p[j, 0] - p[i, 0], p[j, 1] - p[i, 1]
    return math.hypot(dx, dy), math.remainder(math.atan2(dy, dx) - p[i, 2], 2 * math.pi)


def _obs(p: np.ndarray, ids: tuple[int, ...], pairs: list[tuple[int, int]]) -> list[RelObservation]:
    """Exact observations for (observer index, target index) pairs."""
    return [RelObservation(ids[i], ids[j], *_rb(p, i, j)) for i, j in pairs]


def _max_err_in_gauge(res, ids: tuple[int, ...], truth: np.ndarray) -> float:
    ref = compose(inverse(truth[ids.index(res.gauge_robot)]), truth)
    errs = [np.hypot(*(pose[:2] - ref[ids.index(r), :2])) for r, pose in res.poses.items()]
    errs += [np.hypot(*(xy - ref[ids.index(r), :2])) for r, xy in res.position_only.items()]
    return float(max(errs))


def _clusters(seed: int = 3) -> tuple[np.ndarray, tuple[int, ...], list[RelObservation]]:
    """Two 4-robot clusters, every pair inside a cluster mutual, joined by one detection 2 -> 6."""
    rng = np.random.default_rng(seed)
    pa = np.column_stack((rng.uniform(0, 1, (4, 2)), rng.uniform(-3, 3, 4)))
    pb = np.column_stack((rng.uniform(2, 3, (4, 2)), rng.uniform(-3, 3, 4)))
    p = np.vstack((pa, pb))
    ids = tuple(range(1, 9))
    pairs = [(i, j) for i in range(8) for j in range(8) if i != j and (i < 4) == (j < 4)]
    return p, ids, _obs(p, ids, pairs + [(1, 5)])


def test_two_clusters_joined_by_one_one_way_detection_are_not_rigid() -> None:
    p, ids, obs = _clusters()
    res = direct_estimate(ids, obs)
    assert paper_count_ok(8, len({(o.observer, o.target) for o in obs}))  # the count holds ...
    assert res.status == "under_determined"  # ... but the swarm is not determined
    assert res.unconstrained == (5, 6, 7, 8)
    assert set(res.position_only) == {6}  # the observed robot's centre is pinned, its heading is not
    assert set(res.poses) == {1, 2, 3, 4}
    assert _max_err_in_gauge(res, ids, p) < 1e-9
    assert "not rigid" in res.message and "1 free degrees of freedom" in res.message
    assert reference_free_robots(p, ids, tuple(obs)) == (5, 6, 7, 8)
    # the free motion, explicitly: cluster B turned about robot 6 reproduces every measurement
    c, s = math.cos(0.7), math.sin(0.7)
    q = p.copy()
    for k in range(4, 8):
        d = p[k, :2] - p[5, :2]
        q[k, :2] = p[5, :2] + np.array([c * d[0] - s * d[1], s * d[0] + c * d[1]])
        q[k, 2] = p[k, 2] + 0.7
    moved = _obs(q, ids, [(ids.index(o.observer), ids.index(o.target)) for o in obs])
    np.testing.assert_allclose([(o.range_m, o.bearing_rad) for o in moved], [(o.range_m, o.bearing_rad) for o in obs], atol=1e-12)


def test_paper_count_is_two_constraints_per_seen_pair_against_3n_minus_3() -> None:
    """2 sum |M_n| >= 3N - 3 holds at equality and fails one pair below it."""
    assert paper_count_ok(3, 3) and not paper_count_ok(3, 2)  # 6 >= 6, 4 < 6
    assert paper_count_ok(20, 29) and not paper_count_ok(20, 28)  # 58 >= 57, 56 < 57
    assert paper_count_ok(1, 0) and paper_count_ok(2, 2) and not paper_count_ok(2, 1)


def test_second_detection_between_the_clusters_makes_them_rigid() -> None:
    p, ids, obs = _clusters()
    res = direct_estimate(ids, obs + _obs(p, ids, [(6, 0)]))  # 7 -> 1: a second, distinct pin point
    assert res.status == "ok" and res.unconstrained == ()
    assert _max_err_in_gauge(res, ids, p) < 1e-9
    assert rigid_bodies(8, observation_arrays(ids, obs + _obs(p, ids, [(6, 0)]))).n_bodies == 1


def test_robot_never_seen_or_only_seeing_itself_is_unconstrained() -> None:
    rng = np.random.default_rng(5)
    ids = (1, 2, 3, 4, 5)
    p = random_poses(rng, 5, 1.0)
    obs = [o for o in observe(p, ids) if 4 not in (o.observer, o.target) and 5 not in (o.observer, o.target)]
    obs += [RelObservation(5, 5, 0.02, 0.3)]  # robot 5 sees only its own beacon
    res = direct_estimate(ids, obs)
    assert res.status == "under_determined" and res.unconstrained == (4, 5)
    assert set(res.poses) == {1, 2, 3} and not res.position_only
    assert res.n_self_detections == 1
    assert _max_err_in_gauge(res, ids, p) < 1e-9


def test_robot_seen_but_seeing_nobody_has_position_only() -> None:
    rng = np.random.default_rng(6)
    ids = (1, 2, 3, 4)
    p = random_poses(rng, 4, 1.0)
    obs = [o for o in observe(p, ids) if o.observer != 4]
    res = direct_estimate(ids, obs)
    assert res.status == "under_determined" and res.unconstrained == (4,)
    assert set(res.position_only) == {4} and 4 not in res.poses
    assert _max_err_in_gauge(res, ids, p) < 1e-9


def test_robot_seeing_two_others_but_unseen_is_determined() -> None:
    rng = np.random.default_rng(7)
    ids = (1, 2, 3, 4)
    p = random_poses(rng, 4, 1.0)
    obs = [o for o in observe(p, ids) if o.target != 4]
    res = direct_estimate(ids, obs)
    assert res.status == "ok" and set(res.poses) == set(ids)
    assert _max_err_in_gauge(res, ids, p) < 1e-9


def test_isolated_first_robot_moves_the_gauge() -> None:
    rng = np.random.default_rng(9)
    ids = (1, 2, 3, 4)
    p = random_poses(rng, 4, 1.0)
    obs = [o for o in observe(p, ids) if 1 not in (o.observer, o.target)]
    res = direct_estimate(ids, obs)
    assert res.gauge_robot == 2 and res.unconstrained == (1,)
    np.testing.assert_allclose(res.poses[2], 0.0, atol=1e-12)
    assert "gauge robot 2" in res.message
    assert _max_err_in_gauge(res, ids, p) < 1e-9


def test_one_way_triangle_is_locally_rigid_but_ambiguous() -> None:
    p = np.array([[0.0, 0.0, 0.3], [1.0, 0.2, 2.0], [0.4, 1.1, -1.0]])
    ids = (1, 2, 3)
    obs = _obs(p, ids, [(0, 1), (1, 2), (2, 0)])
    assert reference_free_robots(p, ids, tuple(obs)) == ()  # infinitesimally rigid ...
    # ... but C mirrored about the line A-B, with B's and C's headings turned to match, fits
    # exactly as well (mirroring keeps |BC| and |CA|; A still sees B where it did)
    u = (p[1, :2] - p[0, :2]) / np.linalg.norm(p[1, :2] - p[0, :2])
    d = p[2, :2] - p[0, :2]
    q = p.copy()
    q[2, :2] = p[0, :2] + 2 * (d @ u) * u - d
    q[1, 2] = math.atan2(*(q[2, :2] - q[1, :2])[::-1]) - obs[1].bearing_rad
    q[2, 2] = math.atan2(*(q[0, :2] - q[2, :2])[::-1]) - obs[2].bearing_rad
    mirrored = _obs(q, ids, [(0, 1), (1, 2), (2, 0)])
    np.testing.assert_allclose([(o.range_m, o.bearing_rad) for o in mirrored], [(o.range_m, o.bearing_rad) for o in obs], atol=1e-12)
    assert np.linalg.norm(q[2, :2] - p[2, :2]) > 0.1
    res = direct_estimate(ids, obs)
    assert res.status == "under_determined" and res.ambiguous
    assert res.unconstrained == (2, 3)  # 2's position is fixed by 1's view, its heading is not
    assert "not globally unique" in res.message


def test_four_robot_one_way_cycle_has_one_free_dof() -> None:
    rng = np.random.default_rng(12)
    ids = (1, 2, 3, 4)
    p = random_poses(rng, 4, 1.0)
    obs = _obs(p, ids, [(0, 1), (1, 2), (2, 3), (3, 0)])
    res = direct_estimate(ids, obs)
    assert res.status == "under_determined"
    assert "1 free degrees of freedom" in res.message
    assert set(res.unconstrained) == set(reference_free_robots(p, ids, tuple(obs)))


def test_unconstrained_robots_agree_with_the_full_jacobian_oracle() -> None:
    rng = np.random.default_rng(5)
    checked = nonrigid = 0
    for _ in range(60):
        n = int(rng.integers(3, 12))
        field = math.sqrt(n * math.pi / 3.0)
        p = random_poses(rng, n, field)
        ids = tuple(range(10, 10 + n))
        obs = observe(p, ids, 1.0, rng, p_miss=0.3)
        res = direct_estimate(ids, obs)
        if res.ambiguous:
            continue  # the oracle is infinitesimal only
        ref = reference_free_robots(p, ids, obs, gauge=res.gauge_robot)
        assert set(ref) == set(res.unconstrained)
        if res.poses and len(res.poses) + len(res.position_only) > 1:
            assert _max_err_in_gauge(res, ids, p) < 1e-6
        checked += 1
        nonrigid += bool(ref)
    assert checked >= 50 and nonrigid >= 20


def _four_clusters(seed: int) -> tuple[np.ndarray, tuple[int, ...], list[RelObservation]]:
    """Four 3-robot clusters (mutual inside), every pair of clusters joined by one one-way detection."""
    rng = np.random.default_rng(seed)
    centres = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 3.0], [0.0, 3.0]])
    p = np.vstack([np.column_stack((c + rng.uniform(-0.4, 0.4, (3, 2)), rng.uniform(-3, 3, 3))) for c in centres])
    ids = tuple(range(1, 13))
    pairs = [(i, j) for i in range(12) for j in range(12) if i != j and i // 3 == j // 3]
    for a in range(4):
        for b in range(a + 1, 4):
            pairs.append((3 * a + int(rng.integers(3)), 3 * b + int(rng.integers(3))))
    return p, ids, _obs(p, ids, pairs)


def test_bodies_rigid_only_through_a_cycle_of_single_pins_are_solved_by_the_quotient() -> None:
    for seed in (0, 4):  # six pins at distinct robots: rigid and unique
        p, ids, obs = _four_clusters(seed)
        assert rigid_bodies(12, observation_arrays(ids, obs)).n_bodies == 4  # no exact merge applies
        res = direct_estimate(ids, obs)
        assert res.status == "ok" and not res.ambiguous
        assert _max_err_in_gauge(res, ids, p) < 1e-6


def test_bodies_rigid_through_a_triangle_of_single_pins_are_ambiguous() -> None:
    # seed 2: two of the six pins land on robots already pinned, leaving a triangle of bodies
    # (clusters 1+2 merged through shared pins, 3, 4): rigid infinitesimally, two mirror solutions
    p, ids, obs = _four_clusters(2)
    assert reference_free_robots(p, ids, tuple(obs)) == ()
    res = direct_estimate(ids, obs)
    assert res.status == "under_determined" and res.ambiguous
    assert set(res.unconstrained) == {7, 8, 9, 10, 11, 12}
    assert set(res.poses) == {1, 2, 3, 4, 5, 6} and _max_err_in_gauge(res, ids, p) < 1e-6
